"""The twin's campaign: every dataset of a condition, written to ``runs/<condition>/twin/``.

Each part (calibration patterns, vacuum patterns, laser video, bubble video, fast video) is made
on demand by the stage that reads it and cached: a part is regenerated only when the params that
shape it (the ``twin`` section, the condition, the seed) change. Ground truth is written beside
each dataset; only tests, summaries and validation cells read it.
"""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from ..io import read_json, write_json, write_npz, write_png
from ..optics import Window
from .pattern import render_board, sample_board_poses, true_corner_pixels
from .rig import TwinRig, make_rig, window_for_condition
from ._timing import twin_time

__all__ = ["twin_rig", "condition_window", "twin_key", "TWIN_VERSION", "PART_KEYS",
           "ensure_calibration", "part_dir", "is_current", "mark_current", "generate_all", "PARTS"]

log = logging.getLogger(__name__)


def twin_rig(params) -> TwinRig:
    """The twin's true rig for a params object (atmospheric window)."""
    tw = params.twin
    w = tw.window
    window = Window(z_water_mm=w.z_water_mm, thickness_mm=w.thickness_mm, n_pmma=w.n_pmma,
                    n_water=w.n_water, panel_mm=tuple(w.panel_mm), center_mm=tuple(w.center_mm))
    return make_rig(image_size=tuple(tw.image_size), fast_image_size=tuple(tw.fast_image_size),
                    refraction=tw.refraction, window=window, seed=tw.lens_seed)


def condition_window(params, rig: TwinRig | None = None) -> Window | None:
    """The window bulged by the condition's vacuum (None when refraction is off)."""
    rig = rig or twin_rig(params)
    if rig.window is None:
        return None
    f, c, w = params.fluid, params.condition, params.twin.window
    return window_for_condition(rig.window, sigma_v=c.sigma_v, velocity_m_s=c.velocity_m_s,
                                rho_kg_m3=f.rho_kg_m3, p_vapour_pa=f.p_vapour_pa,
                                youngs_modulus_pa=w.youngs_modulus_gpa * 1e9, poisson=w.poisson,
                                p_atm_pa=f.p_atm_pa)


#: Version of the twin's rendering code: bump it whenever a change to cavilib/synth alters what
#: a part renders, so every cached part made by the old code is rebuilt.
TWIN_VERSION = 6

# the true rig (cameras, lenses, window at atmospheric pressure) and the rendering resolution
_RIG = ("twin.image_size", "twin.fast_image_size", "twin.refraction", "twin.lens_seed",
        "twin.window", "twin.supersample")
#: The params values that shape each twin part (dotted paths into ``params.to_dict()``); a part
#: is keyed on exactly these, so e.g. ``twin.bubbles.n_frames`` does not re-render the boards.
PART_KEYS = {
    "calibration": _RIG + ("seed", "twin.calibration", "calibration.board.type",
                           "calibration.board.inner_corners", "calibration.board.square_mm"),
    "dewarp": _RIG + ("seed", "twin.dewarp", "condition", "fluid"),
    "laser": _RIG + ("seed", "twin.laser", "condition", "fluid", "foil.chord_mm", "foil.naca"),
    "bubbles": _RIG + ("seed", "twin.bubbles", "condition", "fluid", "foil"),
    "fast": _RIG + ("seed", "twin.bubbles", "condition", "fluid", "foil"),
}
_DEFAULT_KEYS = ("twin", "seed", "condition", "fluid")


def _pick(d: dict, path: str):
    for k in path.split("."):
        d = d[k]
    return d


def twin_key(params, part: str, *extra) -> str:
    """Hash of everything that shapes a twin part: the params values of ``PART_KEYS[part]``
    (the whole ``twin`` section, condition, fluid and seed for another part), the ``extra``
    values the part adds, and :data:`TWIN_VERSION`."""
    d = params.to_dict()
    shaped = {k: _pick(d, k) for k in PART_KEYS.get(part, _DEFAULT_KEYS)}
    blob = json.dumps({"part": part, "version": TWIN_VERSION, "params": shaped,
                       "extra": [str(e) for e in extra]}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def part_dir(params, twin_dir, part: str) -> Path:
    return Path(twin_dir) / part


def is_current(folder: Path, key: str) -> bool:
    stamp = Path(folder) / "twin_key.json"
    if not stamp.is_file():
        return False
    try:
        return read_json(stamp).get("key") == key
    except Exception:
        return False


def mark_current(folder: Path, key: str) -> None:
    """Write the part's key last, so a half-made part is never taken as complete."""
    write_json(Path(folder) / "twin_key.json", {"key": key})


def _rng(params, part: str) -> np.random.Generator:
    tag = int(hashlib.sha256(part.encode()).hexdigest()[:8], 16)
    return np.random.default_rng([params.seed, tag])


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
        rng = _rng(params, "calibration")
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


PARTS = {"calibration": ensure_calibration}

from .vacuum import ensure_dewarp  # noqa: E402  (vacuum.py uses the helpers above)
PARTS["dewarp"] = ensure_dewarp
from .laser import ensure_laser  # noqa: E402
PARTS["laser"] = ensure_laser
from .bubbles import ensure_bubbles  # noqa: E402
PARTS["bubbles"] = ensure_bubbles
from .fastcam import ensure_fast  # noqa: E402
PARTS["fast"] = ensure_fast


def generate_all(params, out=None) -> dict:
    """Generate every twin part of a condition; returns {part: folder}."""
    from ..chain import stage_dirs
    twin_dir = stage_dirs(params.run_dir(out))["twin"]
    result = {}
    for name, fn in PARTS.items():
        fn(params, twin_dir)
        result[name] = twin_dir / name
    return result
