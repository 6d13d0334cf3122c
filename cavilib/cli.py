"""The ``cavilib`` command: run the chain, make the twin, check params, list keys, index runs."""
from __future__ import annotations

import argparse
import sys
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
    from .params import load
    for path in args.params:
        p = load(path)
        print(f"{path}: ok (condition {p.condition.name}, sigma_v = {p.condition.sigma_v:.4f}, source {p.source})")


def _cmd_keys(args):
    from .params import keys_table
    rows = keys_table()
    width = max(len(r[0]) for r in rows)
    for key, tp, default, doc in rows:
        print(f"{key:<{width}}  {default:<22} {doc}")


def _cmd_index(args):
    from .report import write_index
    print(write_index(args.runs))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="cavilib", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="execute the notebook chain with papermill")
    r.add_argument("params", nargs="+", help="params YAML file(s), one per condition")
    r.add_argument("--only", help="notebooks to run, e.g. 01,02 or 03-06")
    r.add_argument("--out", help="parent folder of the run folders (default runs/)")
    r.add_argument("--index", action="store_true", help="write runs/index.md afterwards")
    r.set_defaults(func=_cmd_run)
    t = sub.add_parser("twin", help="generate the digital-twin campaign of a condition")
    t.add_argument("params")
    t.add_argument("--out", help="parent folder of the run folders (default runs/)")
    t.set_defaults(func=_cmd_twin)
    c = sub.add_parser("check", help="validate params files")
    c.add_argument("params", nargs="+")
    c.set_defaults(func=_cmd_check)
    k = sub.add_parser("keys", help="list every params key with its default and meaning")
    k.set_defaults(func=_cmd_keys)
    i = sub.add_parser("index", help="write an index of the executed notebooks and figures")
    i.add_argument("runs", nargs="?", default="runs")
    i.set_defaults(func=_cmd_index)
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
