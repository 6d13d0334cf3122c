"""Benchmark of chessboard corner detection: classic + cornerSubPix versus findChessboardCornersSB.

Renders 9x6 chessboards (5 mm squares) at random poses into 1280x800 images with an analytic,
blurred, noisy renderer whose true corners are known exactly, then times each detector and
measures its error against the truth. Prints a table.

    .venv/bin/python benchmarks/bench_calibration.py [--n 40] [--noise 1.5] [--seed 0]
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import pandas as pd

from cavilib.calibration import board_object_points, detect_corners
from cavilib.synth.analytic import analytic_board

INNER = (9, 6)
SQUARE = 5.0
SIZE = (1280, 800)


def render(H, *, size=SIZE, blur_px=0.8, noise=1.5, rng):
    """Blurred chessboard through homography H (board mm -> px) with exact corners."""
    return analytic_board(H, size=size, inner_corners=INNER, square_mm=SQUARE, blur_px=blur_px,
                          noise=noise, rng=rng)


def random_homography(rng, f=2400.0):
    """A board 380-520 mm away, tilted up to 35 deg, turned up to 20 deg in plane."""
    K = np.array([[f, 0, SIZE[0] / 2], [0, f, SIZE[1] / 2], [0, 0, 1]])
    ax = np.r_[rng.normal(size=2), 0.0]
    ax /= np.linalg.norm(ax)
    R = cv2.Rodrigues(ax * np.deg2rad(rng.uniform(0, 35)))[0] @ \
        cv2.Rodrigues(np.array([0, 0, np.deg2rad(rng.uniform(-20, 20))]))[0]
    c = board_object_points(INNER, SQUARE).mean(0)
    t = np.array([rng.uniform(-60, 60), rng.uniform(-35, 35), rng.uniform(380, 520)]) - R @ c
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def main(n=40, noise=1.5, seed=0):
    rng = np.random.default_rng(seed)
    b = board_object_points(INNER, SQUARE)[:, :2].reshape(-1, 1, 2)
    cases = []
    for _ in range(n):
        H = random_homography(rng)
        truth = cv2.perspectiveTransform(b, H).reshape(-1, 2)
        cases.append((render(H, noise=noise, rng=rng), truth))
    rows = []
    for label, kw in (("classic+cornerSubPix", {"method": "classic", "fallback": False}),
                      ("findChessboardCornersSB", {"method": "sb"})):
        errs, times, found = [], [], 0
        for img, truth in cases:
            t0 = time.perf_counter()
            c = detect_corners(img, inner_corners=INNER, **kw)
            times.append(time.perf_counter() - t0)
            if c is not None:
                found += 1
                errs.append(np.linalg.norm(c - truth, axis=1))
        e = np.concatenate(errs) if errs else np.array([np.nan])
        rows.append({"detector": label, "found": f"{found}/{n}",
                     "ms_per_image": 1e3 * np.median(times), "rms_err_px": np.sqrt(np.mean(e ** 2)),
                     "p95_err_px": np.quantile(e, 0.95), "max_err_px": e.max()})
    table = pd.DataFrame(rows)
    print(f"{n} rendered {SIZE[0]}x{SIZE[1]} images, 9x6 board, noise {noise} grey levels, "
          f"blur 0.8 px, cv2 {cv2.__version__}, {cv2.getNumThreads()} threads")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    return table


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--noise", type=float, default=1.5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.n, a.noise, a.seed)
