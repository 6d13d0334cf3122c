"""Pattern images of the twin at atmospheric pressure and under vacuum (paper §3.3).

Evacuating the tunnel to set the cavitation number makes the window bulge inwards (a clamped
plate under ``p_atm - p_inf``, see :func:`cavilib.synth.rig.window_for_condition`), which changes
the refraction and warps the images. §3.3 corrects this with one homography per camera fitted to
pattern corners seen in a pair of images of the same board pose, one taken at atmospheric
pressure and one under vacuum, and tests it on a fresh set of such pairs; the full 3-D error is
then checked on stereo pattern images taken under vacuum. This part of the twin makes all three:

``fit``
    ``twin.dewarp.n_fit`` board poses, each rendered in both cameras through the atmospheric
    window (``atm``) and through the bulged window (``vacuum``): pairs for fitting H.
``test``
    ``twin.dewarp.n_test`` fresh poses rendered the same way: pairs for the residual check.
``stereo``
    ``twin.dewarp.n_stereo_test`` poses rendered in both cameras under vacuum only.

The board is the twin's dewarp board (``twin.dewarp.inner_corners`` x ``twin.dewarp.square_mm``,
by default 13 x 9 inner corners of 5 mm: larger than the 9 x 6 calibration board, so each image
gives more corners over more of the field, which the homography needs), held nearly
fronto-parallel (tilt up to ``twin.dewarp.max_tilt_deg``). Every image is a separate exposure:
its own lighting field and sensor noise, drawn from a generator seeded by
``[seed, part tag, set, state, camera, index]``, so any image is reproducible on its own.

Files (under ``<twin>/dewarp/``): ``<set>/<state>/<cam>/NNN.png`` (``stereo/vacuum/<cam>/``
for the stereo set), ``truth.npz`` (true corner pixels per set, state and camera, and the board
poses) and ``truth.json`` (rig, both windows, pressures, board, set sizes).
"""
from __future__ import annotations

import hashlib
import logging

import numpy as np

from ..io import write_json, write_npz, write_png
from ..optics import tunnel_pressure_pa
from .pattern import render_board, sample_board_poses, true_corner_pixels
from ._timing import twin_time
from .cache import (condition_window, is_current, mark_current, part_dir,
                    part_rng, twin_key, twin_rig)

__all__ = ["ensure_dewarp", "vacuum_state", "dewarp_poses", "true_corners", "SETS", "STATES"]

log = logging.getLogger(__name__)

SETS = ("fit", "test", "stereo")
STATES = ("atm", "vacuum")
_CAMS = ("cam1", "cam2")


def vacuum_state(params, rig=None) -> dict:
    """The condition's vacuum: free-stream pressure, pressure difference on the window, bulge.

    Returns
    -------
    dict
        ``p_inf_pa`` (Eq. 1, from sigma_v) [Pa], ``delta_p_pa`` = p_atm - p_inf [Pa],
        ``bulge_mm`` the window's central deflection (negative: into the tunnel; None without
        refraction) [mm], ``window_atm`` / ``window_vacuum`` (:class:`cavilib.optics.Window`
        or None).
    """
    rig = rig or twin_rig(params)
    c, f = params.condition, params.fluid
    p_inf = tunnel_pressure_pa(c.sigma_v, velocity_m_s=c.velocity_m_s, rho_kg_m3=f.rho_kg_m3,
                               p_vapour_pa=f.p_vapour_pa)
    wv = condition_window(params, rig)
    return {"p_inf_pa": float(p_inf), "delta_p_pa": float(f.p_atm_pa - p_inf),
            "bulge_mm": None if wv is None else float(wv.bulge_mm),
            "window_atm": rig.window, "window_vacuum": wv}


def _image_rng(params, set_i: int, state_i: int, cam_i: int, i: int) -> np.random.Generator:
    tag = int(hashlib.sha256(b"dewarp").hexdigest()[:8], 16)
    return np.random.default_rng([params.seed, tag, set_i, state_i, cam_i, i])


def _layout(params) -> tuple[dict, dict, tuple, float]:
    td = params.twin.dewarp
    counts = {"fit": td.n_fit, "test": td.n_test, "stereo": td.n_stereo_test}
    states = {"fit": STATES, "test": STATES, "stereo": ("vacuum",)}
    return counts, states, tuple(td.inner_corners), float(td.square_mm)


def dewarp_poses(params, rig=None) -> dict:
    """The board poses of the three sets, {set: [BoardPose]} (deterministic in the params).

    Poses are drawn so that the board is seen by both cameras through the atmospheric window (the
    bulge moves the image by a fraction of a pixel, well inside ``sample_board_poses``' margin).
    """
    rig = rig or twin_rig(params)
    counts, _, ic, sq = _layout(params)
    rng = part_rng(params, "dewarp")
    return {s: sample_board_poses(counts[s], [rig.cam1, rig.cam2], rig.window, rng=rng,
                                  inner_corners=ic, square_mm=sq,
                                  max_tilt_deg=params.twin.dewarp.max_tilt_deg)
            for s in SETS}


def true_corners(params, *, rig=None, poses=None) -> dict:
    """Exact corner pixels of every dewarp image through the true optics, without rendering.

    Returns
    -------
    dict
        ``"<set>_<state>_<cam>_corners_px"``: (n_images, n_corners, 2) ndarray [px], corners in
        the board's row-major order (:func:`cavilib.synth.pattern.board_corners_mm`).
    """
    rig = rig or twin_rig(params)
    poses = poses or dewarp_poses(params, rig)
    _, states, ic, sq = _layout(params)
    vac = vacuum_state(params, rig)
    windows = {"atm": vac["window_atm"], "vacuum": vac["window_vacuum"]}
    out = {}
    for s in SETS:
        for state in states[s]:
            for cam in (rig.cam1, rig.cam2):
                out[f"{s}_{state}_{cam.name}_corners_px"] = np.asarray(
                    [true_corner_pixels(p, cam, windows[state], inner_corners=ic, square_mm=sq)
                     for p in poses[s]])
    return out


@twin_time
def ensure_dewarp(params, twin_dir) -> dict:
    """Atmospheric/vacuum pattern pairs and vacuum stereo pairs of the condition (see module doc).

    Cached: regenerated only when the params that shape it change (``twin_key``).

    Parameters
    ----------
    params : cavilib.params.Params
    twin_dir : path
        The run's twin folder (``runs/<condition>/twin``).

    Returns
    -------
    dict
        ``images``: {"fit"|"test": {"atm"|"vacuum": {cam: [paths]}}, "stereo": {"vacuum":
        {cam: [paths]}}}; ``truth`` (truth.npz path); ``truth_json``; ``board``
        {"inner_corners", "square_mm"}.
    """
    folder = part_dir(params, twin_dir, "dewarp")
    key = twin_key(params, "dewarp")
    counts, states, ic, sq = _layout(params)
    paths = {s: {st: {c: [folder / s / st / c / f"{i:03d}.png" for i in range(counts[s])]
                      for c in _CAMS} for st in states[s]} for s in SETS}
    out = {"images": paths, "truth": folder / "truth.npz", "truth_json": folder / "truth.json",
           "board": {"inner_corners": list(ic), "square_mm": sq}}
    if is_current(folder, key):
        return out
    rig = twin_rig(params)
    vac = vacuum_state(params, rig)
    windows = {"atm": vac["window_atm"], "vacuum": vac["window_vacuum"]}
    poses = dewarp_poses(params, rig)
    # one camera and window state at a time, so each ray table is traced once
    for cam_i, cam in enumerate((rig.cam1, rig.cam2)):
        for state_i, state in enumerate(STATES):
            for set_i, s in enumerate(SETS):
                if state not in states[s]:
                    continue
                for i, pose in enumerate(poses[s]):
                    img = render_board(pose, cam, windows[state],
                                       rng=_image_rng(params, set_i, state_i, cam_i, i),
                                       inner_corners=ic, square_mm=sq,
                                       ss=params.twin.supersample)
                    write_png(paths[s][state][cam.name][i], img)
    truth = true_corners(params, rig=rig, poses=poses)
    for s in SETS:
        truth[f"{s}_pose_origin_mm"] = np.array([p.origin_mm for p in poses[s]])
        truth[f"{s}_pose_R"] = np.array([p.R for p in poses[s]])
    write_npz(folder / "truth.npz", **truth)
    write_json(folder / "truth.json", {
        "rig": rig.to_dict(),
        "window_atm": None if windows["atm"] is None else windows["atm"].to_dict(),
        "window_vacuum": None if windows["vacuum"] is None else windows["vacuum"].to_dict(),
        "p_inf_pa": vac["p_inf_pa"], "delta_p_pa": vac["delta_p_pa"], "bulge_mm": vac["bulge_mm"],
        "inner_corners": list(ic), "square_mm": sq, "sets": counts})
    mark_current(folder, key)
    log.info("twin dewarp part: %s", counts)
    return out
