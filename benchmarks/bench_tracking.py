"""Benchmark: cavilib.tracking.link against trackpy.link (NearestVelocityPredict + memory).

Synthetic fast-camera detections of bubbles convected left to right with per-bubble speeds,
slight spanwise drift, position noise and random drop-outs; truth ids are known. Both linkers
get the same detections, gate and memory; one run each. Prints a table of detections per second
and completeness / purity / id switches against truth (definitions in
``cavilib.tracking.tracking_scores``).

Usage: python benchmarks/bench_tracking.py [--frames 300] [--per-frame 500] [--seed 0]
"""
import argparse
import time

import numpy as np
import pandas as pd

from cavilib.tracking import link, tracking_scores


def synth_detections(n_frames, per_frame, seed, *, width=4000.0, height=2000.0,
                     noise_px=0.5, dropout=0.05):
    rng = np.random.default_rng(seed)
    mean_life = 40.0
    n_bub = int(per_frame * (n_frames + mean_life) / mean_life)
    birth = rng.integers(-int(mean_life), n_frames, n_bub)
    lifetime = rng.integers(20, 61, n_bub)
    speed = rng.normal(12.0, 3.0, n_bub).clip(3.0, 25.0)       # [px/frame] ~ 8 m/s
    drift = rng.normal(0.0, 0.5, n_bub)
    x0 = rng.uniform(0, width - 60 * 25.0, n_bub)
    y0 = rng.uniform(0, height, n_bub)
    k = np.concatenate([np.arange(L) for L in lifetime])
    bid = np.repeat(np.arange(n_bub), lifetime)
    f = birth[bid] + k
    x = x0[bid] + speed[bid] * k + rng.normal(0, noise_px, k.size)
    y = y0[bid] + drift[bid] * k + rng.normal(0, noise_px, k.size)
    # equivalent radius 1.5 .. 4 px, growing then shrinking over the life, +-0.3 px edge noise
    r = 1.5 + 2.5 * np.sin(np.pi * (k + 0.5) / lifetime[bid]) + rng.normal(0, 0.3, k.size)
    area = np.pi * np.maximum(r, 0.8) ** 2
    keep = (f >= 0) & (f < n_frames) & (rng.random(k.size) > dropout)
    return pd.DataFrame({"frame": f[keep], "x": x[keep], "y": y[keep], "area_px": area[keep],
                         "truth": bid[keep]})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--per-frame", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--search", type=float, default=8.0)
    ap.add_argument("--memory", type=int, default=3)
    a = ap.parse_args()
    det = synth_detections(a.frames, a.per_frame, a.seed)
    n = len(det)
    print(f"{n} detections, {a.frames} frames (~{n / a.frames:.0f}/frame), "
          f"{det['truth'].nunique()} true bubbles, gate {a.search} px, memory {a.memory}")
    rows = []
    t0 = time.perf_counter()
    tr = link(det, search_range_px=a.search, memory=a.memory, initial_velocity_px=(12.0, 0.0),
              fill_gaps=False)
    dt = time.perf_counter() - t0
    s = tracking_scores(tr, "truth")
    rows.append(("cavilib.tracking.link", n / dt, s.completeness, s.purity, s.id_switches,
                 s.n_tracks))
    # the stage's options: size-scaled gate, area-ratio check with slack, velocity kept
    # across area jumps (params.bubbles.tracking)
    t0 = time.perf_counter()
    tr = link(det, search_range_px=a.search, memory=a.memory, initial_velocity_px=(12.0, 0.0),
              fill_gaps=False, area_column="area_px", gate_min_px=4.0, gate_radius_factor=1.5,
              max_area_ratio=4.0, radius_slack_px=1.0, velocity_area_jump=0.5)
    dt = time.perf_counter() - t0
    s = tracking_scores(tr, "truth")
    rows.append(("cavilib.tracking.link (sized gate, area checks)", n / dt, s.completeness,
                 s.purity, s.id_switches, s.n_tracks))
    try:
        import logging
        import trackpy
        from trackpy.predict import NearestVelocityPredict
        trackpy.quiet()
        logging.getLogger("trackpy").setLevel(logging.WARNING)
        # same prior as cavilib's initial_velocity_px: the first frame's bubbles at 12 px/frame
        f0 = det[det["frame"] == det["frame"].min()]
        pred = NearestVelocityPredict(
            initial_guess_positions=f0[["y", "x"]].to_numpy(),
            initial_guess_vels=np.tile([0.0, 12.0], (len(f0), 1)), pos_columns=["y", "x"])
        t0 = time.perf_counter()
        tp = pred.link_df(det, a.search, memory=a.memory, pos_columns=["y", "x"])
        dt = time.perf_counter() - t0
        s = tracking_scores(tp, "truth", id_column="particle")
        rows.append((f"trackpy {trackpy.__version__} link+NearestVelocityPredict", n / dt,
                     s.completeness, s.purity, s.id_switches, s.n_tracks))
    except Exception as exc:  # report, do not hide, a trackpy failure
        rows.append((f"trackpy failed: {type(exc).__name__}: {exc}"[:60], np.nan, np.nan,
                     np.nan, -1, -1))
    table = pd.DataFrame(rows, columns=["linker", "detections/s", "completeness", "purity",
                                        "id_switches", "n_tracks"])
    print(table.to_string(index=False, float_format=lambda v: f"{v:,.4g}"))


if __name__ == "__main__":
    main()
