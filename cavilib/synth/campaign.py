"""The twin's campaign: every dataset of a condition, written to ``runs/<condition>/twin/``.

Each part (calibration patterns, vacuum patterns, laser video, bubble video, fast video) is made
on demand by the stage that reads it and cached: a part is regenerated only when the params that
shape it (the ``twin`` section, the condition, the seed) change. Ground truth is written beside
each dataset; only tests, summaries and validation cells read it.
"""
from __future__ import annotations

import logging

import numpy as np

from ..io import write_json, write_npz, write_png
from ._timing import twin_time
from .bubbles import ensure_bubbles
from .cache import (PART_KEYS, TWIN_VERSION, condition_window, is_current, mark_current,
                    part_dir, part_rng, twin_key, twin_rig)
from .fastcam import ensure_fast
from .laser import ensure_laser
from .pattern import render_board, sample_board_poses, true_corner_pixels
from .vacuum import ensure_dewarp

__all__ = ["twin_rig", "condition_window", "twin_key", "TWIN_VERSION", "PART_KEYS",
           "ensure_calibration", "part_dir", "is_current", "mark_current", "generate_all", "PARTS"]

log = logging.getLogger(__name__)


@twin_time
def ensure_calibration(params, twin_dir) -> dict:
    """Calibration and held-out pattern pairs (§3.2: two sets of 50 images per camera).

    Returns
    -------
    dict with ``images`` {set: {cam: [paths]}} and ``truth`` (path of truth.npz).
    """
    folder = part_dir(params, twin_dir, "calibration")
    key = twin_key(params, "calibration")
    tc = params.twin.calibration
    board = params.calibration.board
    sets = {"calib": tc.n_calibration, "test": tc.n_test}
    paths = {s: {c: [folder / s / c / f"{i:03d}.png" for i in range(n)] for c in ("cam1", "cam2")}
             for s, n in sets.items()}
    if not is_current(folder, key):
        rig = twin_rig(params)
        rng = part_rng(params, "calibration")
        cams = [rig.cam1, rig.cam2]
        poses = sample_board_poses(sum(sets.values()), cams, rig.window, rng=rng,
                                   inner_corners=board.inner_corners, square_mm=board.square_mm,
                                   max_tilt_deg=tc.max_tilt_deg)
        truth = {}
        k = 0
        for s, n in sets.items():
            corners = {c: [] for c in ("cam1", "cam2")}
            for i in range(n):
                for cam in cams:
                    img = render_board(poses[k], cam, rig.window, rng=rng,
                                       inner_corners=board.inner_corners,
                                       square_mm=board.square_mm, ss=params.twin.supersample)
                    write_png(paths[s][cam.name][i], img)
                    corners[cam.name].append(true_corner_pixels(
                        poses[k], cam, rig.window, inner_corners=board.inner_corners,
                        square_mm=board.square_mm))
                k += 1
            for c in corners:
                truth[f"{s}_{c}_corners_px"] = np.asarray(corners[c])
        truth["pose_origin_mm"] = np.array([p.origin_mm for p in poses])
        truth["pose_R"] = np.array([p.R for p in poses])
        write_npz(folder / "truth.npz", **truth)
        write_json(folder / "truth.json", {"rig": rig.to_dict(),
                                           "inner_corners": list(board.inner_corners),
                                           "square_mm": board.square_mm,
                                           "sets": sets})
        mark_current(folder, key)
    return {"images": paths, "truth": folder / "truth.npz", "truth_json": folder / "truth.json"}


PARTS = {"calibration": ensure_calibration, "dewarp": ensure_dewarp, "laser": ensure_laser,
         "bubbles": ensure_bubbles, "fast": ensure_fast}


def generate_all(params, out=None) -> dict:
    """Generate every twin part of a condition; returns {part: folder}."""
    from ..chain import stage_dirs
    twin_dir = stage_dirs(params.run_dir(out))["twin"]
    result = {}
    for name, fn in PARTS.items():
        fn(params, twin_dir)
        result[name] = twin_dir / name
    return result
