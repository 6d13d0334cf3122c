"""Executors on stage 05's detection: serial vs a 2-worker process pool on the twin's fast video.

``detect_frames`` sends (start, stop) ranges of 50 fast frames and ships the frame source and the
segmenter's options once per worker (``run_frames(setup=)``); each worker renders (twin) and
segments its frames. Wall times on this machine as it is (say how loaded it was when quoting
them): the ratio is meaningful only with idle cores.

Usage: python benchmarks/bench_executor.py [--params params/condition_A.yaml] [--frames 400]
       [--twin-dir DIR]
"""
import argparse
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import pandas as pd  # noqa: E402

from cavilib.params import load  # noqa: E402
from cavilib.stages import bubbles as stage  # noqa: E402
from cavilib.stages._common import context  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=str(ROOT / "params/condition_A.yaml"))
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--twin-dir", default=None, help="an existing twin folder (its foil views)")
    ap.add_argument("--out", default=None,
                    help="run folder parent (default: a new temporary folder)")
    args = ap.parse_args()
    p = load(args.params)
    args.out = args.out or tempfile.mkdtemp(prefix="cavilib_bench_executor_")
    run = pathlib.Path(args.out) / p.condition.name
    run.mkdir(parents=True, exist_ok=True)
    if args.twin_dir and not (run / "twin").exists():
        os.symlink(os.path.abspath(args.twin_dir), run / "twin")
    src = stage.fast_source(context(p, args.out))[0]
    src[0]                                    # the foil view, built or read once
    rows, out = [], {}
    for kind in ("serial", "process"):
        t0 = time.perf_counter()
        out[kind] = stage.detect_frames(src, p, n_frames=args.frames,
                                        executor={"kind": kind, "workers": 2})
        rows.append({"executor": kind, "frames": args.frames,
                     "wall_s": time.perf_counter() - t0})
    df = pd.DataFrame(rows)
    df["frames_per_s"] = df["frames"] / df["wall_s"]
    print(df.to_string(index=False, float_format="{:.2f}".format))
    print(f"speed-up on 2 workers: {df.wall_s[0] / df.wall_s[1]:.2f}x; load average "
          f"{os.getloadavg()[0]:.1f}; identical detections: "
          f"{out['serial'].equals(out['process'])}")


if __name__ == "__main__":
    main()
