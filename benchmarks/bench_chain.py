"""Benchmark: wall time of every notebook of the chain, executed headlessly with papermill.

Runs :func:`cavilib.chain.run_chain` for one params file into a temporary folder (or ``--out``)
and prints a table: per notebook the wall time seen by the chain's progress callback, the
execution time papermill records in the executed notebook's metadata, its slowest cell, and
the split of the wall time into twin time (rendering and the twin's parts, counted by
:mod:`cavilib.synth._timing` in the kernel and its worker processes; summed over workers, so
with a pool it can exceed the wall time) and analysis time (the rest).

Usage:
    python benchmarks/bench_chain.py                       # params/ci.yaml, every step
    python benchmarks/bench_chain.py --params params/condition_A.yaml   # paper scale
    python benchmarks/bench_chain.py --only 05-06 --out runs_bench --keep
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cavilib.chain import run_chain  # noqa: E402
from cavilib.params import load  # noqa: E402


def notebook_times(path: Path) -> dict:
    """papermill's total and slowest cell [s] from an executed notebook's metadata."""
    nb = nbformat.read(path, as_version=4)
    total = nb.metadata.get("papermill", {}).get("duration")
    cells = [(c.metadata.get("papermill", {}).get("duration") or 0.0, c.source.strip().splitlines())
             for c in nb.cells if c.cell_type == "code"]
    dur, src = max(cells, key=lambda c: c[0]) if cells else (0.0, [""])
    first = next((ln for ln in src if ln and not ln.startswith("#")), src[0] if src else "")
    return {"papermill_s": total, "slowest_cell_s": dur, "slowest_cell": first[:48]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=str(ROOT / "params" / "ci.yaml"))
    ap.add_argument("--only", default=None, help='notebooks, e.g. "01,02" or "03-06"')
    ap.add_argument("--out", default=None, help="parent of the run folder (default: a temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary run folder")
    args = ap.parse_args(argv)

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="cavilib_bench_"))
    marks = []
    clock = Path(tempfile.mkdtemp(prefix="cavilib_twin_")) / "twin_times.jsonl"
    clock.touch()
    os.environ["CAVILIB_TWIN_TIMES"] = str(clock)     # inherited by the kernels and workers
    seen = [0]

    def twin_since_last() -> float:
        """Twin seconds reported by processes that exited since the last call."""
        lines = clock.read_text().splitlines()
        new, seen[0] = lines[seen[0]:], len(lines)
        return sum(json.loads(ln)["twin_s"] for ln in new if ln.strip())

    def progress(line: str):
        if line.lstrip().startswith("[") or line.startswith("data:"):
            time.sleep(0.5)                          # let the last kernel's exit hook write
            twin.append(twin_since_last())
        marks.append((time.perf_counter(), line))
    twin = []

    t0 = time.perf_counter()
    error = None
    try:
        run_chain(args.params, only=args.only, out=out, progress=progress)
    except Exception as exc:  # noqa: BLE001 - report what ran, then the failure
        error = exc
    total = time.perf_counter() - t0
    run_dir = load(args.params).run_dir(out)
    steps = [(t, ln.split("]", 1)[1].split()[0]) for t, ln in marks if ln.lstrip().startswith("[")]
    ends = [t for t, ln in marks if ln.lstrip().startswith("done in")]
    print(f"params: {args.params}   run folder: {run_dir}")
    twin.append(twin_since_last())
    twin_nb = twin[1:]                               # twin[k + 1]: written during notebook k
    print(f"{'notebook':<36} {'wall [s]':>9} {'twin [s]':>9} {'analysis [s]':>12} "
          f"{'papermill [s]':>13} {'slowest cell [s]':>16}  slowest cell")
    tot_twin = 0.0
    for k, (a, name) in enumerate(steps):
        if k >= len(ends):
            print(f"{name:<36} {'failed':>9}")
            continue
        t = notebook_times(run_dir / name)
        pm = f"{t['papermill_s']:.1f}" if t["papermill_s"] is not None else "-"
        wall = ends[k] - a
        tw = twin_nb[k] if k < len(twin_nb) else float("nan")
        tot_twin += tw
        print(f"{name:<36} {wall:>9.1f} {tw:>9.1f} {max(wall - tw, 0.0):>12.1f} {pm:>13} "
              f"{t['slowest_cell_s']:>16.1f}  {t['slowest_cell']}")
    print(f"{'total':<36} {total:>9.1f} {tot_twin:>9.1f} {max(total - tot_twin, 0.0):>12.1f}")
    if not args.out and not args.keep:
        shutil.rmtree(out, ignore_errors=True)
    if error is not None:
        print(f"chain failed: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
