"""Stage 04 speed: frames per second of segmentation, matching and silhouette, and the executor's
speed-up on 2 workers. Runs on the refraction-free ci twin (inputs built in memory).

    .venv/bin/python benchmarks/bench_cavities.py [n_frames]
"""
from __future__ import annotations

import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cavilib.dewarp import dewarp_image  # noqa: E402
from cavilib.foil import surface_grid  # noqa: E402
from cavilib.matching import match_points  # noqa: E402
from cavilib.params import load  # noqa: E402
from cavilib.segment import consistent_margin, filter_objects, sample_margin  # noqa: E402
from cavilib.silhouette import (cavity_areas, joint_edge_labels, project_surface,  # noqa: E402
                                relabel_in_order)
from cavilib.stages import cavities as S  # noqa: E402
from cavilib.stages._common import context  # noqa: E402
from cavilib.synth.campaign import twin_rig  # noqa: E402
from cavilib.synth.foilpose import true_foil_pose  # noqa: E402


def inputs(p):
    rig = twin_rig(p)
    c1, c2 = rig.cam1, rig.cam2
    R1, T1 = c1.R, c1.T
    cal = SimpleNamespace(cam1=c1.with_(R=np.eye(3), T=np.zeros(3)),
                          cam2=c2.with_(R=c2.R @ R1.T, T=c2.T - c2.R @ R1.T @ T1))
    g = dict(surface_grid(true_foil_pose(p), x_range_c=(0.0, 0.85), y_range_mm=(-40, 40),
                          dx_mm=0.4, dy_mm=0.4))
    g["points_mm"] = g["points_mm"] @ R1.T + T1
    a, b = project_surface(g["points_mm"][::97], cal.cam1), project_surface(g["points_mm"][::97], cal.cam2)
    ok = np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)
    H12, _ = cv2.findHomography(a[ok], b[ok], 0)
    return cal, {"H": None, "H_cam1_to_cam2": H12}, g


def main(n=8):
    p = load(ROOT / "params/ci.yaml", twin__refraction=False, twin__bubbles__n_frames=n,
             cavities__chunk_frames=max(1, n // 4))
    cal, dw, g = inputs(p)
    ctx = context(p, tempfile.mkdtemp())
    job = S.make_job(ctx, calibration=cal, dewarp=dw, surface=g)
    t0 = time.perf_counter()
    st = S.frame_setup(job)
    t_setup = time.perf_counter() - t0
    frames = [[st.src[k].render(i)[0] for k in range(2)] for i in range(n)]
    t = {"correct": 0.0, "segment+filter": 0.0, "matching": 0.0, "silhouette": 0.0}
    for i, (a, b) in enumerate(frames):
        t0 = time.perf_counter()
        ca, cb = dewarp_image(a, st.geometry.maps[0]), dewarp_image(b, st.geometry.maps[1])
        t1 = time.perf_counter()
        labs, margins, kept = [], [], []
        for k, c in enumerate((ca, cb)):
            lab_all, props, mg = S.segment_view(c, st, k)
            o = st.options
            kp, _ = filter_objects(props, z_max=o.z_max, ransac=o.ransac,
                                   drop_border=o.drop_border, max_elongation=o.max_elongation,
                                   ransac_tol=o.ransac_tol, seed=[0, i, k])
            kp = kp.sort_values("label").reset_index(drop=True)
            lab = relabel_in_order(lab_all, kp["label"].to_numpy(np.int64))   # kept: 1..n
            labs.append(lab)
            margins.append(consistent_margin(lab, mg))
            kept.append(kp)
        t2 = time.perf_counter()
        idx, _ = match_points(kept[0][["x_px", "y_px"]].to_numpy(),
                              kept[1][["x_px", "y_px"]].to_numpy(), F=st.geometry.F, H=job.H12)
        idx = np.asarray(idx, np.int64).reshape(-1, 2)
        t3 = time.perf_counter()
        # as the stage: sub-pixel margins sampled at the projected points, one joint edge
        (c1, m1), (c2, m2) = (sample_margin(lab, mg, pr.px)
                              for lab, mg, pr in zip(labs, margins, st.geometry.projections))
        pl1, pl2 = joint_edge_labels(c1, m1, c2, m2)
        pp = st.geometry.point_projection
        cavity_areas(pl1[None, :].astype(np.int32), pl2[None, :].astype(np.int32), idx + 1, pp, pp,
                     g["area_mm2"], g["x_c"], g["points_mm"])
        t4 = time.perf_counter()
        for k, dt in zip(t, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            t[k] += dt
    print(f"setup (maps, surface projection x2, truth coordinates): {t_setup:.2f} s")
    print(f"{'step':<18}{'ms / stereo frame':>20}{'stereo frames / s':>20}")
    for k, v in t.items():
        print(f"{k:<18}{1e3 * v / n:>20.1f}{n / max(v, 1e-9):>20.1f}")
    runs = {}
    out = tempfile.mkdtemp()     # one run folder, as in the chain: the twin's disk caches
    for kind in ("serial", "process"):   # (foil views, references) are made once, then read
        q = dataclasses.replace(p, executor=dataclasses.replace(p.executor, kind=kind, workers=2))
        c = context(q, out)
        t0 = time.perf_counter()
        S.run(c, calibration=cal, dewarp=dw, surface=g, progress=False)
        runs[kind] = time.perf_counter() - t0
    print(f"\nfull stage (render + measure + truth), {n} frames:")
    print(f"{'executor':<18}{'wall s':>10}{'frames / s':>12}")
    for k, v in runs.items():
        print(f"{k:<18}{v:>10.2f}{n / v:>12.2f}")
    print(f"speed-up on 2 workers: {runs['serial'] / runs['process']:.2f}x (the setup is built "
          "once in the parent and shipped once to each worker; each worker starts Python and "
          f"reads the foil views memory-mapped from the run's disk cache); load average "
          f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 8)
