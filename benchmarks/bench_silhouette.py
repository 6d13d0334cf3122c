"""Benchmark: cavilib.silhouette.cavity_areas throughput (frames per second).

A flat foil patch sampled at 0.2 mm (about 400k surface points) seen by a synthetic pinhole stereo
pair; each frame holds ~50 elliptical cavities rendered as label images in both cameras (labels
shuffled independently per camera, all matched). The projection is computed once; the timed
loop is the per-frame work only. For reference, a naive per-cavity baseline (one boolean mask
per matched pair over all points) is timed on the same frames and must give the same areas.

Usage: python benchmarks/bench_silhouette.py [--points 400000] [--cavities 50] [--frames 20]
"""
import argparse
import time

import cv2
import numpy as np
import pandas as pd

from cavilib.optics import Camera, look_at, project_points
from cavilib.silhouette import cavity_areas, surface_projection

SIZE = (2048, 1536)


def cameras(center):
    K = np.array([[7000.0, 0, SIZE[0] / 2], [0, 7000.0, SIZE[1] / 2], [0, 0, 1]])
    out = []
    for i, c in enumerate([(-100.0, 0.0, 700.0), (100.0, 10.0, 700.0)]):
        R, T = look_at(np.add(c, [center[0], center[1], 0.0]), (center[0], center[1], 0.0))
        out.append(Camera(K=K, dist=np.zeros(5), R=R, T=T, image_size=SIZE, name=f"cam{i + 1}"))
    return out


def surface(n_points, spacing=0.2):
    side = int(np.sqrt(n_points))
    xs = np.arange(side) * spacing
    ys = (np.arange(side) - side / 2) * spacing
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    return pts, np.full(len(pts), spacing ** 2), pts[:, 0] / 200.0


def frame(rng, cams, extent, n_cav):
    cx = rng.uniform(extent[0] + 4, extent[1] - 4, n_cav)
    cy = rng.uniform(extent[2] + 4, extent[3] - 4, n_cav)
    a = rng.uniform(0.8, 3.0, n_cav)
    b = a * rng.uniform(0.6, 1.0, n_cav)
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    labs, perms = [], []
    for cam in cams:
        perm = rng.permutation(n_cav) + 1
        img = np.zeros((SIZE[1], SIZE[0]), np.int32)
        for k in range(n_cav):  # rendering only, not timed
            bd = np.stack([cx[k] + a[k] * np.cos(t), cy[k] + b[k] * np.sin(t), 0 * t], axis=1)
            poly = np.round(project_points(bd, cam) * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.fillPoly(img, [poly], int(perm[k]), shift=4)
        labs.append(img)
        perms.append(perm)
    pairs = list(zip(perms[0].tolist(), perms[1].tolist()))
    return labs[0], labs[1], pairs


def naive(l1, l2, pairs, p1, p2, area):
    a1 = l1.reshape(-1)[p1.flat_index]
    a2 = l2.reshape(-1)[p2.flat_index]
    return np.array([area[(a1 == i) & (a2 == j)].sum() for i, j in pairs])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=400_000)
    ap.add_argument("--cavities", type=int, default=50)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    pts, area, x_c = surface(args.points)
    ext = (pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max())
    cams = cameras(((ext[0] + ext[1]) / 2, 0.0))
    t0 = time.perf_counter()
    p1, p2 = (surface_projection(pts, c) for c in cams)
    t_proj = time.perf_counter() - t0
    assert p1.in_image.all() and p2.in_image.all()
    frames = [frame(rng, cams, ext, args.cavities) for _ in range(args.frames)]

    t0 = time.perf_counter()
    tables = [cavity_areas(l1, l2, pr, p1, p2, area, x_c, pts) for l1, l2, pr in frames]
    t_vec = time.perf_counter() - t0
    t0 = time.perf_counter()
    base = [naive(l1, l2, pr, p1, p2, area) for l1, l2, pr in frames]
    t_naive = time.perf_counter() - t0
    for tab, b in zip(tables, base):
        full = np.zeros(len(b))
        full[tab["cavity"].to_numpy()] = tab["area_mm2"].to_numpy()
        np.testing.assert_allclose(full, b, rtol=1e-12)
    n_cav = np.mean([len(t) for t in tables])
    rows = [
        {"method": "cavity_areas (bincount)", "frames/s": args.frames / t_vec,
         "ms/frame": 1e3 * t_vec / args.frames},
        {"method": "naive per-cavity masks", "frames/s": args.frames / t_naive,
         "ms/frame": 1e3 * t_naive / args.frames},
    ]
    print(f"surface points: {len(pts)}   image: {SIZE[0]}x{SIZE[1]} px   "
          f"cavities/frame: {n_cav:.1f}   frames: {args.frames}")
    print(f"one-off projection of the surface into both cameras: {t_proj * 1e3:.0f} ms")
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda v: f"{v:.2f}"))


if __name__ == "__main__":
    main()
