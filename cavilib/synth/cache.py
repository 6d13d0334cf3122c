"""The twin's disk cache: the true rig, the cache keys of the twin's parts and their stamps.

Every twin part (``campaign``, ``vacuum``, ``laser``, ``bubbles``, ``fastcam``) imports these
helpers from here at the top of its module, so no module of :mod:`cavilib.synth` imports
another mid-file. A part is regenerated only when the params that shape it
(:data:`PART_KEYS`) or :data:`TWIN_VERSION` change.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..io import read_json, write_json
from ..optics import Window
from .rig import TwinRig, make_rig, window_for_condition

__all__ = ["twin_rig", "condition_window", "twin_key", "TWIN_VERSION", "PART_KEYS", "part_dir",
           "is_current", "mark_current", "part_rng"]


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
TWIN_VERSION = 8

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


def part_rng(params, part: str) -> np.random.Generator:
    """The seeded generator of a twin part (the run's seed and the part's name)."""
    tag = int(hashlib.sha256(part.encode()).hexdigest()[:8], 16)
    return np.random.default_rng([params.seed, tag])


