"""cavilib: run the notebook chain, make the digital twin, check params files, list keys, index runs."""
from __future__ import annotations

import argparse
import shutil
import sys
import textwrap
from pathlib import Path

from .errors import CavilibError, InterruptedRun

__all__ = ["main"]


def _cmd_run(args):
    from .chain import run_chain
    for p in args.params:
        run_chain(p, only=args.only, out=args.out)
    if args.index:
        from .report import write_index
        print(f"index: {write_index(args.out or _default_runs(args.params[0]))}")


def _default_runs(params_path):
    from .params import load
    return load(params_path).run_dir().parent


def _cmd_twin(args):
    from .params import load
    from .synth.campaign import generate_all
    p = load(args.params)
    for name, path in generate_all(p, out=args.out).items():
        print(f"{name}: {path}")


def _cmd_check(args):
    from .chain import STEPS, runnable_steps
    from .errors import ParamsError
    from .params import load
    titles = {s.key: s.notebook for s in STEPS}
    for path in args.params:
        p = load(path)
        steps = runnable_steps(p)
        if not p.is_twin and all(v is not None for v in steps.values()):
            raise ParamsError(f"{path}: `source: files` but no inputs are given, so no notebook can "
                              "run; set e.g. `calibration.images: {cam1: glob, cam2: glob}` (see "
                              "environment.md, 'Pointing the suite at your own data'), or "
                              "`source: twin`")
        print(f"{path}: ok (condition {p.condition.name}, sigma_v = {p.condition.sigma_v:.4f}, "
              f"source {p.source})")
        video = p.bubbles.video
        if video and str(video).lower().endswith(".cine"):
            import glob
            from .cine import read_cine_header
            h = read_cine_header(sorted(glob.glob(video))[0])
            dec = f", every {h['decimation']}th of {h['frame_rate_recorded']:.0f} fps" if h["decimation"] > 1 else ""
            print(f"  bubbles.video: Phantom .cine, {h['n_frames']} frames of {h['width']} x "
                  f"{h['height']} px, {h['bit_depth']}-bit, {h['frame_rate']:.6g} fps{dec}; "
                  f"bubbles.fps = {p.bubbles.fps:.6g}")
        can = [k for k, v in steps.items() if v is None]
        print(f"  can run: {', '.join(can) if can else 'none'}")
        for key, missing in steps.items():
            if missing is not None:
                print(f"  cannot run {titles[key]}: needs {missing}")


def _short(text: str, width: int) -> str:
    return text if len(text) <= width else text[:width - 3] + "..."


def _cmd_keys(args):
    from .params import keys_table
    rows = [r for r in keys_table() if r[0].startswith(args.prefix or "")]
    if not rows:
        from .errors import ParamsError
        raise ParamsError(f"cavilib keys: no key starts with {args.prefix!r}; top-level sections: "
                          + ", ".join(sorted({r[0].split('.')[0] for r in keys_table()})))
    rows = [(k, _short(t.replace("NoneType", "None"), 16), _short(d, 20), doc)
            for k, t, d, doc in rows]
    wk, wt, wd = (max(len(r[i]) for r in rows + [("key", "type", "default", "")]) for i in range(3))
    indent = wk + wt + wd + 6
    width = max(shutil.get_terminal_size((120, 20)).columns, indent + 30)
    print(f"{'key':<{wk}}  {'type':<{wt}}  {'default':<{wd}}  meaning")
    for key, tp, default, doc in rows:
        lines = textwrap.wrap(doc, width - indent) or [""]
        print(f"{key:<{wk}}  {tp:<{wt}}  {default:<{wd}}  {lines[0]}")
        for more in lines[1:]:
            print(" " * indent + more)


def _cmd_index(args):
    from .report import write_index
    print(write_index(args.runs))


def _sub(sub, name, help, examples, func):
    p = sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".",
                       epilog="examples:\n" + textwrap.indent(textwrap.dedent(examples).strip(), "  "),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=func)
    return p


def _parser() -> argparse.ArgumentParser:
    from . import __version__
    ap = argparse.ArgumentParser(
        prog="cavilib", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=textwrap.dedent("""\
            examples:
              cavilib run params/ci.yaml --index     the tiny twin, a first look (make demo)
              cavilib check my.yaml                  which notebooks my.yaml can run
              cavilib keys bubbles.tracking          the tracking keys, defaults and meanings
              cavilib COMMAND -h                     help and examples of one command"""))
    ap.add_argument("--version", action="version", version=f"cavilib {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    r = _sub(sub, "run", "execute the notebook chain with papermill", """
        cavilib run params/ci.yaml --index          tiny twin, then runs/index.md
        cavilib run params/condition_A.yaml --only 03-06
        cavilib run params/condition_B.yaml params/condition_A.yaml --out /scratch/runs
        CAVILIB_RUNS=/scratch/runs cavilib run my.yaml   (the same as --out)""", _cmd_run)
    r.add_argument("params", nargs="+", help="params YAML file(s), one per condition")
    r.add_argument("--only", metavar="NN", help="notebooks to run, e.g. 01,02 or 03-06 (default: all "
                   "that apply to the condition)")
    r.add_argument("--out", metavar="DIR", help="parent folder of the run folders: results go to "
                   "DIR/<condition.name>/ (default: $CAVILIB_RUNS if set, else runs/ beside the "
                   "params file's folder, e.g. params/ci.yaml -> runs/ci/)")
    r.add_argument("--index", action="store_true", help="afterwards write index.md in the parent "
                   "folder of the run folders (DIR/index.md with --out, else e.g. runs/index.md), "
                   "linking every executed notebook and figure")
    t = _sub(sub, "twin", "generate the digital-twin campaign of a condition", """
        cavilib twin params/ci.yaml                 writes runs/ci/twin/
        cavilib twin params/condition_A.yaml --out /scratch/runs""", _cmd_twin)
    t.add_argument("params", help="params YAML file of the condition (its twin section sizes "
                   "the campaign)")
    t.add_argument("--out", metavar="DIR", help="parent folder of the run folders: the twin goes to "
                   "DIR/<condition.name>/twin/ (default: $CAVILIB_RUNS if set, else runs/ beside "
                   "the params file's folder)")
    c = _sub(sub, "check", "validate params files and say which notebooks they can run", """
        cavilib check params/ci.yaml
        cavilib check my.yaml                       with source: files, what each notebook misses""",
             _cmd_check)
    c.add_argument("params", nargs="+", help="params YAML file(s)")
    k = _sub(sub, "keys", "list params keys with their type, default and meaning", """
        cavilib keys                                every key
        cavilib keys calibration.board              the keys under calibration.board
        cavilib keys bubbles.fps""", _cmd_keys)
    k.add_argument("prefix", nargs="?", default="", metavar="PREFIX",
                   help="show only keys starting with this, e.g. bubbles or cavities.segment")
    i = _sub(sub, "index", "write an index of the executed notebooks and figures", """
        cavilib index                               writes runs/index.md
        cavilib index /scratch/runs""", _cmd_index)
    i.add_argument("runs", nargs="?", default="runs", metavar="RUNS_DIR",
                   help="parent folder of the run folders (default: runs); writes RUNS_DIR/index.md")
    return ap


def main(argv=None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    return _guarded(args.func, args)


class _Terminated(BaseException):
    """SIGTERM outside the chain's own handling."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _guarded(func, args) -> int:
    """Run a command: a user's mistake or a fault is one line on stderr and a non-zero exit
    (2: error, 130/143: SIGINT/SIGTERM), never a traceback."""
    import signal
    import threading
    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        func(args)
    except InterruptedRun as exc:
        print(f"cavilib: {' '.join(str(exc).split())}", file=sys.stderr)
        return exc.exit_code
    except CavilibError as exc:
        print(f"cavilib: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cavilib: interrupted (SIGINT)", file=sys.stderr)
        return 130
    except _Terminated:
        print("cavilib: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except OSError as exc:
        print(f"cavilib: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    return 0


if __name__ == "__main__":
    sys.exit(main())
