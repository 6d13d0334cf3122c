"""The twin's bubble world (§3.5, §4.1): travelling Keller–Miksis wall bubbles on the foil.

One *bubble world* per condition covers the whole recording (``twin.bubbles.n_frames`` stereo
frames at ``stereo_fps``) and is shared by every camera of the rig: the stereo pair of notebook 04
and the fast camera of notebook 05 film the same bubbles.

Physics
-------
* Nuclei are released by a Poisson process over the imaged span (the surface grid's spanwise range
  plus a margin) near the leading edge, ``x0_c ~ U(0.035, 0.07)`` (the paper's onset band,
  §4.1.1: where the bubbles are first seen), with log-normal radii
  (``twin.bubbles.R0_mm``, ``R0_spread``). Each one lives by the twin's own bubble physics,
  :func:`cavilib.synth.bubble_physics.travelling_lives` (Keller–Miksis with liquid
  compressibility, a gas whose polytropic exponent moves from isothermal to adiabatic with the
  thermal Péclet number plus Prosperetti's thermal damping, the image-bubble correction of the
  wall, slip against the local flow): *not* the Rayleigh–Plesset model of :mod:`cavilib.rp` that
  notebook 06 fits (this package does not import it). The pressure is ``Cp(x)`` of
  :mod:`cavilib.aero` at the condition's cavitation number (:func:`cavilib.fluid.effective_sigma`
  with ``rp.sigma_mode``) plus a turbulent pressure fluctuation ``N(0, 0.007)`` per bubble
  (clipped at 2.5 sigma).
* Convection: the local surface speed times ``1 - SLIP`` (the bubble lags the flow) times a
  per-bubble factor ``N(1, 0.05)``, inside the integration (the bubble feels the faster or slower
  pressure drop).
* Rebounds: after its first collapse the bubble rebounds as a *cloud* of fragments (§4.1.1,
  Franc & Michel 2004) that keeps the share ``_REBOUND_ENERGY`` of the energy the spherical
  model returns to its rebound (the asymmetric collapse on the wall spends the rest), so the
  model's rebound is scaled by ``_REBOUND_ENERGY**(1/3)`` in radius and duration (Rayleigh
  scaling, :func:`_wall_life`); this sets where condition A's rebounds end (paper: up to 43 % of
  the chord; the twin's ~0.50, see notebook 04). Its footprint covers ``_CLOUD_SPREAD`` times the projected area of the
  sphere with the rebound's vapour volume, stretched spanwise, and its life ends at the collapse
  that ends this first rebound (the cloud disintegrates): at most one rebound per bubble, the
  truth against which notebook 06 counts them.
* Footprints on the wall are not circles: an ellipse in the surface's intrinsic coordinates
  (arc length ``s`` from the leading edge, span ``y``; the extruded surface is developable, so
  areas there are true surface areas) with small boundary harmonics, slightly flattened
  chordwise, and stretched spanwise towards collapse (§4.1.4). Its area is the model's
  ``pi R**2`` exactly: ``a b (1 + sum c_k**2 / 2) = R**2``.
* Free bubbles (``kind='free'``, a share ``twin.bubbles.free_fraction`` of the nuclei) travel 1–5
  mm off the wall without growing much: they are seen in the images (small bright spheres) but
  have no footprint on the surface.
* Denser conditions: the release rate grows as sigma_ratio falls (default
  ``rate_per_s = 0``: ``_BASE_RATE * exp(_RATE_SLOPE * (0.97 - sigma_ratio))``), so neighbouring
  bubbles overlap and coalesce (B). Below ``twin.bubbles.sheet_below_ratio`` (condition C, §4.1.3)
  a single large agglomerate (``kind='agglomerate'``) covers the chord between a jagged,
  time-varying upstream edge around 22 % and a shedding downstream edge around 70 %; single
  bubbles upstream are absorbed when they reach it. Each shedding period detaches a spanwise
  cavitating vortex from the downstream edge (:func:`_shed_bands`), convected at
  ``_SHED_SPEED`` times the surface speed; a Rankine core swirling at ``_SHED_SWIRL * V`` stays
  below the vapour pressure while ``sigma + Cp(x) < 2 _SHED_SWIRL**2``, so the vortices vanish
  where the pressure recovery reaches that (paper: at most 78 % of the chord). They belong to
  the agglomerate (same id) in the truth.

Images
------
:func:`render_frame` works for any camera of the rig: each supersampled pixel's water-side ray is
intersected once with the true foil (:func:`foil_view`, cached per camera, window, pose and
supersampling), which gives its surface coordinates ``(s, y)``. Per frame, only the pixels in each
bubble's bounding box are evaluated. Appearance: a diffuse grey foil with the strobes' uneven
lighting; bubbles front-lit: a bright rim up to the footprint edge, a core slightly darker than
the foil, a specular highlight, so that no single grey-level threshold segments them; free
bubbles as small bright blobs; the sensor model of :func:`imaging.sensor_image` finishes it.

The videos are lazy, deterministic frame sources (:class:`BubbleVideo`, :func:`stereo_video`):
frame ``i`` of camera index ``c`` is rendered on demand with ``default_rng([seed, tag, c, i])``.
Only the small tables (bubbles, paths) are written to ``twin/bubbles/``. Reference (background)
frames: :func:`render_reference` / :meth:`BubbleVideo.reference` render the same foil, optics,
light (with its frame-to-frame flicker) and sensor with no bubbles, each with its own noise; the
median of a few is what stage 04's classical segmenter subtracts (``cavities.twin_reference_frames``).
"""
from __future__ import annotations

import hashlib
import logging
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from .. import aero
from ..fluid import Fluid, effective_sigma, fluid_from_params
from . import bubble_physics
from ..foil import FoilPose, naca_arc_length_mm, naca_section, naca_x_c_of_arc, parse_naca
from ..io import read_json, read_table, write_json, write_table
from ..optics import Camera, Window
from .foilpose import foil_hits, true_foil_pose
from .imaging import _key as _ray_key
from .imaging import RayTable, block_mean, expose_pixels, lighting_field, ray_table
from ._timing import twin_time
from .cache import condition_window, is_current, mark_current, twin_key, twin_rig, TWIN_VERSION

__all__ = ["BubbleWorld", "FoilView", "BubbleVideo", "bubble_world", "states_at", "foil_view",
           "render_frame", "render_reference", "set_view_cache", "truth_footprints", "footprint_index_sy", "true_cavities",
           "surface_sy", "surface_true_sy", "stereo_video", "fast_video", "ensure_bubbles", "default_rate_per_s",
           "arc_length_mm", "x_c_of_arc", "PATH_DT_S", "BUBBLE_COLUMNS", "PATH_COLUMNS",
           "STATE_COLUMNS", "KIND_SINGLE", "KIND_FREE", "KIND_AGGLOMERATE"]

log = logging.getLogger(__name__)

KIND_SINGLE, KIND_FREE, KIND_AGGLOMERATE = "single", "free", "agglomerate"
PATH_DT_S = 1.0 / 11000.0          # the fast camera's frame period (§2)
BUBBLE_COLUMNS = ["bubble_id", "kind", "t_release_s", "x0_c", "y_mm", "R0_mm", "sigma",
                  "speed_factor", "z_off_mm", "aspect0", "elong_collapse", "c2", "c3", "c4",
                  "phi2", "phi3", "phi4", "t_max_s", "t_collapse_s", "t_end_s", "path_start",
                  "path_n"]
PATH_COLUMNS = ["bubble_id", "t_s", "x_c", "x_mm", "y_mm", "R_mm", "area_mm2", "a_mm", "b_mm",
                "z_off_mm"]
STATE_COLUMNS = ["bubble_id", "kind", "x_mm", "y_mm", "x_c", "a_mm", "b_mm", "R_mm", "area_mm2",
                 "z_off_mm"]

# twin constants (not in the paper; plausible, documented values)
_BASE_RATE = 8000.0        # nuclei per second over the imaged span at sigma_ratio 0.97
_RATE_SLOPE = 10.0         # d ln(rate) / d(-sigma_ratio)
_SIGMA_TURB = 0.007        # turbulent spread of the local cavitation number [-]
_SPEED_SPREAD = 0.05       # spread of the convection speed factor [-]
_X0_RANGE_C = (0.035, 0.07)  # where the nuclei reach the wall and are first seen (§4.1.1:
                             # "cavitation origin occurs between 3 % and 7 % of the chord"; the
                             # footprint's upstream edge lies ~0.002 c ahead of its centre)
_X_END_C = 0.62
_CLOUD_SPREAD = 1.5        # footprint of the rebound cloud / the sphere's of its vapour volume
_REBOUND_ENERGY = 0.4       # share of the model rebound's energy the cloud keeps (see _wall_life);
                           # twin constant: rebound radius ~0.5 R_max, A's rebounds end ~0.42-0.50
_SHED_SWIRL = 0.44         # swirl speed at a shed vortex's core edge / V (Rankine core, see _sheet_for);
                           # twin constant: with C's sigma the vortices end at the paper's 78 %
_SHED_SPEED = 0.7          # convection speed of the shed vortices / the local surface speed [-]
_SHED_SKEW_PER_MM = 0.003  # shedding phase change along the span [periods/mm]: the shed vortices are
                           # spanwise (§4.1.3, "primary spanwise vortices"), skewed by a quarter
                           # period over the imaged span (0.02 made them run oblique)
_SPAN_MARGIN_MM = 8.0
_ALBEDO = 0.34             # diffuse foil
_TUNNEL_DARK = 0.05
_CELL_MM = 0.5             # cells of the (s, y) -> pixel bounding-box lookup
_FREE_STRIDE = 6           # coarse sample stride of the free bubbles' first pass
_CHORD_MM = 200.0
_THICK = 0.15
_MODEL_VERSION = 8         # bump when the world's model changes: invalidates cached twin tables


def _tag(name: str) -> int:
    return int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)


# --------------------------------------------------------------------------------------------
# surface-intrinsic coordinates
# --------------------------------------------------------------------------------------------

def arc_length_mm(x_c, *, chord_mm: float = _CHORD_MM, t: float = _THICK) -> np.ndarray:
    """Arc length of the upper surface from the leading edge to chord fraction ``x_c`` [mm]
    (:func:`cavilib.foil.naca_arc_length_mm`; the world's ``chord_mm`` and ``t`` come from
    ``foil.chord_mm`` and ``foil.naca``)."""
    return naca_arc_length_mm(0.0, x_c, chord_mm=chord_mm, t=t)


def x_c_of_arc(s_mm, *, chord_mm: float = _CHORD_MM, t: float = _THICK) -> np.ndarray:
    """Inverse of :func:`arc_length_mm`: chord fraction at arc length ``s_mm`` [-]."""
    return naca_x_c_of_arc(s_mm, chord_mm=chord_mm, t=t)


def _foil_shape(params) -> dict:
    """``chord_mm`` and thickness ``t`` of the params' foil (``foil.chord_mm``, ``foil.naca``)."""
    return {"chord_mm": float(params.foil.chord_mm), "t": parse_naca(params.foil.naca)[2]}


def _body_normal(x_c, t: float = _THICK, chord_mm: float = _CHORD_MM) -> np.ndarray:
    h = 1e-5
    xc = np.clip(np.asarray(x_c, float), h, 1 - h)
    slope = (naca_section(xc + h, t=t, chord_mm=chord_mm)
             - naca_section(xc - h, t=t, chord_mm=chord_mm)) / (2 * h * chord_mm)
    n = np.stack([-slope, np.zeros_like(slope), np.ones_like(slope)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def surface_sy(points_mm_world, pose: FoilPose, *, chord_mm: float = _CHORD_MM,
               t: float = _THICK) -> tuple[np.ndarray, np.ndarray]:
    """Surface coordinates (arc length s [mm], span y [mm]) of world points on the true foil."""
    p = np.asarray(points_mm_world, float).reshape(-1, 3)
    body = (p - pose.offset_mm) @ pose.matrix
    return arc_length_mm(body[:, 0] / chord_mm, chord_mm=chord_mm, t=t), body[:, 1]


def surface_true_sy(params, cams, H, points_mm, projections):
    """True surface coordinates of measured surface points, seen through the cameras (twin only).

    A measured surface point (in the calibration frame) projects to an ideal pixel of each
    corrected image; that pixel is taken back to the raw vacuum image (the calibrated distortion,
    then ``H``), whose ray through the TRUE optics (lens, bulged window) hits the true foil at
    some (s, y). The mean of the two cameras' hits is the point's true location: what a perfect
    segmentation would assign to it. Used to match measured cavities to the true ones.

    Returns
    -------
    (s_mm, y_mm) : two (N,) ndarrays (NaN where a point is outside either image), and the domain
    (s0, s1, y0, y1) [mm] of the points seen by both cameras.
    """
    from ..dewarp import apply_homography
    from ..optics import distort_normalized, pixel_rays, trace_to_water
    rig = twin_rig(params)
    win = condition_window(params, rig)
    pose = true_foil_pose(params)
    shape = _foil_shape(params)
    true_cams = (rig.cam1, rig.cam2)
    n = len(points_mm)
    acc_s, acc_y = np.zeros(n), np.zeros(n)
    ok_all = np.ones(n, bool)
    for k in range(2):
        pr = projections[k]
        ok = pr.in_image & np.all(np.isfinite(pr.px), axis=1)
        ok_all &= ok
        px = np.where(ok[:, None], pr.px, 0.0)
        Kinv = np.linalg.inv(cams[k].K)
        xy = px @ Kinv[:2, :2].T + Kinv[:2, 2]
        m_atm = distort_normalized(xy, cams[k])
        m = m_atm if H is None else apply_homography(m_atm, H[k])
        o, d = pixel_rays(m, true_cams[k])
        o, d = trace_to_water(o, d, win)
        hit, _, _ = foil_hits(o, d, pose, **shape)
        ok_all &= np.all(np.isfinite(hit), axis=1)
        s, y = surface_sy(np.nan_to_num(hit.astype(np.float64)), pose, **shape)
        acc_s += s
        acc_y += y
    s, y = acc_s / 2, acc_y / 2
    s[~ok_all] = np.nan
    y[~ok_all] = np.nan
    dom = ((float(np.nanmin(s)), float(np.nanmax(s)), float(np.nanmin(y)), float(np.nanmax(y)))
           if ok_all.any() else (0.0, 0.0, 0.0, 0.0))
    return (s, y), dom


# --------------------------------------------------------------------------------------------
# the sheet (agglomerate) of condition C
# --------------------------------------------------------------------------------------------

def _sheet_params(rng: np.random.Generator) -> dict:
    """Edge modes of the agglomerate: spanwise wavelengths, temporal frequencies, amplitudes."""
    nu, nd = 7, 5
    lam_u = np.concatenate([rng.uniform(18, 45, 3), rng.uniform(4, 9, nu - 3)])
    amp_u = np.concatenate([rng.uniform(1.0, 1.8, 3), rng.uniform(0.3, 0.7, nu - 3)])
    lam_d = rng.uniform(10, 40, nd)
    amp_d = rng.uniform(0.5, 1.1, nd)
    return {"k_u": 2 * np.pi / lam_u, "a_u": amp_u, "w_u": 2 * np.pi * rng.uniform(15, 60, nu),
            "p_u": rng.uniform(0, 2 * np.pi, nu),
            "k_d": 2 * np.pi / lam_d, "a_d": amp_d, "w_d": 2 * np.pi * rng.uniform(10, 40, nd),
            "p_d": rng.uniform(0, 2 * np.pi, nd),
            "f_shed": rng.uniform(45, 65), "shed_mm": 3.0, "p_shed": rng.uniform(0, 1)}


def _sheet_edges(sheet: dict, y_mm, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Upstream and downstream edge of the agglomerate at span ``y`` and time ``t`` [mm of s]."""
    y, t = np.broadcast_arrays(np.asarray(y_mm, float), np.asarray(t_s, float))
    t1 = t[..., None]
    y1 = y[..., None]
    up = sheet["s_up"] + np.sum(sheet["a_u"] * np.sin(sheet["k_u"] * y1 + sheet["w_u"] * t1
                                                       + sheet["p_u"]), axis=-1)
    phase = (sheet["f_shed"] * t + sheet["p_shed"] + _SHED_SKEW_PER_MM * y) % 1.0
    dn = (sheet["s_dn"] + np.sum(sheet["a_d"] * np.sin(sheet["k_d"] * y1 + sheet["w_d"] * t1
                                                       + sheet["p_d"]), axis=-1)
          + sheet["shed_mm"] * (phase - 0.5))
    return up, np.maximum(dn, up + 1.0)


def _shed_bands(sheet: dict, y_mm, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-length [mm of s] of the vortex shed last at span ``y``, at time ``t``.

    Each period of the downstream edge's shedding (``f_shed``) detaches its last ``shed_mm``
    as a spanwise cavitating vortex (§4.1.3: the re-entrant jet breaks the outer structure and
    sheds vortices). It is convected at ``u_shed`` from the edge and shrinks as it enters the
    pressure recovery, ``h = h0 sqrt((s_end - c) / (s_end - c0))``, vanishing where its core
    reaches the vapour pressure (``s_end``, see :func:`_sheet_for`). Half-length 0: no vortex.
    """
    y, t = np.broadcast_arrays(np.asarray(y_mm, float), np.asarray(t_s, float))
    base = sheet["s_dn"] + np.sum(sheet["a_d"] * np.sin(sheet["k_d"] * y[..., None]
                                                       + sheet["w_d"] * t[..., None]
                                                       + sheet["p_d"]), axis=-1)
    age = ((sheet["f_shed"] * t + sheet["p_shed"] + _SHED_SKEW_PER_MM * y) % 1.0) / sheet["f_shed"]
    c = base + sheet["u_shed_mm_s"] * age
    room = sheet["s_shed_end"] - base
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(room > 0, (sheet["s_shed_end"] - c) / room, 0.0)
    h = 0.5 * sheet["shed_mm"] * np.sqrt(np.clip(frac, 0.0, 1.0))
    return c, h


def _sheet_inside(sheet: dict, s_mm, y_mm, t_s) -> np.ndarray:
    """Points (s, y) inside the agglomerate or its shed vortex at ``t_s`` (bool)."""
    up, dn = _sheet_edges(sheet, y_mm, t_s)
    c, h = _shed_bands(sheet, y_mm, t_s)
    return ((s_mm > up) & (s_mm < dn)) | (np.abs(s_mm - c) < h)


# --------------------------------------------------------------------------------------------
# the world
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BubbleWorld:
    """Every bubble of a condition's recording.

    Attributes
    ----------
    bubbles : DataFrame
        One row per bubble (:data:`BUBBLE_COLUMNS`): ``bubble_id``, ``kind`` ('single' | 'free' |
        'agglomerate'), ``t_release_s`` [s], ``x0_c`` [-], ``y_mm`` (spanwise body coordinate)
        [mm], ``R0_mm`` [mm], ``sigma`` [-], ``speed_factor`` [-], ``z_off_mm`` (0 on the wall)
        [mm], shape parameters ``aspect0`` (chordwise / spanwise axis before the maximum),
        ``elong_collapse`` (spanwise stretch at collapse), boundary harmonics ``c2..c4`` /
        ``phi2..phi4``, model events ``t_max_s``, ``t_collapse_s``, ``t_end_s`` [s] and the
        bubble's rows in ``path`` (``path_start``, ``path_n``).
    path : DataFrame
        One row per bubble and time step of ``PATH_DT_S`` (:data:`PATH_COLUMNS`): ``t_s``,
        ``x_c``, ``x_mm`` (body chordwise coordinate), ``y_mm``, ``R_mm`` (equivalent radius of
        the footprint), ``area_mm2`` (true footprint area on the surface), ``a_mm`` / ``b_mm``
        (footprint semi-axes along the surface chordwise / spanwise), ``z_off_mm``.
    pose : FoilPose
        The true foil pose (shared with the laser twin).
    duration_s : float
        Length of the recording [s].
    sigma_eff : float
        Cavitation number driving the model bubbles [-].
    sheet : dict or None
        Edge model of the agglomerate (condition C), else None.
    span_mm : (float, float)
        Spanwise range in which nuclei are released [mm].
    chord_mm, t : float
        The foil's chord [mm] and thickness ratio [-] (``foil.chord_mm``, ``foil.naca``).
    """

    bubbles: pd.DataFrame
    path: pd.DataFrame
    pose: FoilPose
    duration_s: float
    sigma_eff: float
    sheet: dict | None = None
    span_mm: tuple = (-48.0, 48.0)
    seed: int = 0
    chord_mm: float = _CHORD_MM
    t: float = _THICK
    _arrays: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        p = self.path
        arr = {c: p[c].to_numpy(np.float64) for c in PATH_COLUMNS if c != "bubble_id"}
        b = self.bubbles
        arr["start"] = b["path_start"].to_numpy(np.int64)
        arr["n"] = b["path_n"].to_numpy(np.int64)
        arr["t0"] = b["t_release_s"].to_numpy(np.float64)
        arr["kind"] = b["kind"].to_numpy(object)
        arr["id"] = b["bubble_id"].to_numpy(np.int64)
        shape = b[["aspect0", "c2", "c3", "c4", "phi2", "phi3", "phi4"]].to_numpy(np.float64)
        arr["shape"] = shape
        self._arrays.update(arr)


def default_rate_per_s(sigma_ratio: float) -> float:
    """Nuclei released per second over the imaged span for a condition [1/s] (twin default)."""
    return float(_BASE_RATE * np.exp(_RATE_SLOPE * (0.97 - float(sigma_ratio))))


def _cp_and_sigma(params):
    a = params.aero
    if a.source == "table" and a.table:
        table = aero.load_cp_table(a.table)
    else:
        table = aero.pressure_distribution(params.foil.naca, params.condition.alpha_deg,
                                           n_panels=a.n_panels)
    cp = aero.cp_function(table, side="upper")
    cpm, _ = aero.cp_min(table)
    c = params.condition
    sig = effective_sigma(c.sigma_ratio, c.sigma_vi, cpm, mode=params.rp.sigma_mode)
    return cp, sig


def _fluid(params) -> Fluid:
    return fluid_from_params(params)


_WORLD_CACHE: dict = {}


def _world_key(params) -> str:
    d = params.to_dict()
    return twin_key(params, "bubbles", _MODEL_VERSION, d["stereo_fps"], d["aero"], d["rp"],
                    d["foil"]["surface"])


@twin_time
def bubble_world(params, *, twin_dir=None) -> BubbleWorld:
    """The bubble world of a condition (cached in memory; read from / written to
    ``twin_dir/bubbles`` when given and current).

    Parameters
    ----------
    params : Params
        Uses ``twin.bubbles``, ``condition``, ``fluid``, ``aero``, ``rp``, ``stereo_fps``,
        ``seed`` and ``foil.surface.y_range_mm`` (the imaged span).
    twin_dir : path, optional
        The run's twin folder; the tables are cached there.

    Returns
    -------
    BubbleWorld
    """
    key = _world_key(params)
    if key in _WORLD_CACHE:
        return _WORLD_CACHE[key]
    world = None
    if twin_dir is not None:
        folder = Path(twin_dir) / "bubbles"
        if is_current(folder, key):
            try:
                world = _load_world(params, folder)
            except Exception:  # noqa: BLE001 - a damaged cache is simply rebuilt
                world = None
    if world is None:
        world = _make_world(params)
        if twin_dir is not None:
            _save_world(world, Path(twin_dir) / "bubbles", key)
    if len(_WORLD_CACHE) > 4:
        _WORLD_CACHE.pop(next(iter(_WORLD_CACHE)))
    _WORLD_CACHE[key] = world
    return world


def _save_world(world: BubbleWorld, folder: Path, key: str) -> None:
    write_table(folder / "bubbles.parquet", world.bubbles)
    write_table(folder / "path.parquet", world.path)
    mark_current(folder, key)


def _load_world(params, folder: Path) -> BubbleWorld:
    bubbles = read_table(folder / "bubbles.parquet")
    path = read_table(folder / "path.parquet")
    _, sig = _cp_and_sigma(params)
    return _assemble(params, bubbles, path, sig)


def _sheet_for(params, rng=None):
    tb = params.twin.bubbles
    if params.condition.sigma_ratio > tb.sheet_below_ratio:
        return None
    rng = rng or np.random.default_rng([params.seed, _tag("bubbles-sheet")])
    sheet = _sheet_params(rng)
    shape = _foil_shape(params)
    sheet["s_up"] = float(arc_length_mm(0.22, **shape))
    sheet["s_dn"] = float(arc_length_mm(0.70, **shape))
    # shed vortices (§4.1.3): a Rankine vortex whose core edge swirls at _SHED_SWIRL * V has a
    # core pressure 2 _SHED_SWIRL**2 q below its surroundings; it stays cavitating while
    # sigma + Cp(x) < 2 _SHED_SWIRL**2 and collapses where the recovery lifts its core above
    # the vapour pressure. It travels at _SHED_SPEED times the surface speed there.
    cp, sig = _cp_and_sigma(params)
    xs = np.linspace(0.70, 0.99, 2901)
    above = np.flatnonzero(sig + cp(xs) >= 2.0 * _SHED_SWIRL ** 2)
    x_end = float(xs[above[0]]) if above.size else float(xs[-1])
    sheet["x_shed_end"] = x_end
    sheet["s_shed_end"] = float(arc_length_mm(x_end, **shape))
    sheet["u_shed_mm_s"] = float(1e3 * _SHED_SPEED * params.condition.velocity_m_s
                                 * np.sqrt(max(1.0 - float(cp(np.array([0.70]))[0]), 0.0)))
    return sheet


def _assemble(params, bubbles, path, sig) -> BubbleWorld:
    tb = params.twin.bubbles
    duration = tb.n_frames / params.stereo_fps
    y0, y1 = params.foil.surface.y_range_mm
    return BubbleWorld(bubbles=bubbles, path=path, pose=true_foil_pose(params),
                       duration_s=float(duration), sigma_eff=float(sig), sheet=_sheet_for(params),
                       span_mm=(float(y0) - _SPAN_MARGIN_MM, float(y1) + _SPAN_MARGIN_MM),
                       seed=int(params.seed), **_foil_shape(params))


def _wall_life(t_km, x_km, R_km, t_col, dt):
    """Sample a wall bubble's Keller-Miksis life on the path grid, with its cloudy rebound.

    Up to the first collapse ``t_col`` [s] the path is the model's. The rebound is a cloud of
    fragments (§4.1.1, Franc & Michel 2004): the asymmetric collapse on the wall (re-entrant
    micro-jet, fragmentation, the shear that twists the bubble) spends most of the energy that
    the spherical model returns to its rebound. The cloud keeps the share ``_REBOUND_ENERGY`` of
    that energy; as the rebound is an inertial (Rayleigh) oscillation, whose radius scales with
    the cube root of its energy ``p R**3`` and whose duration with its radius at the same
    pressure, the model's rebound is scaled by ``k = _REBOUND_ENERGY**(1/3)`` in radius *and*
    time (``R(t_col + tau) = k R_KM(t_col + tau / k)``) while the cloud keeps travelling with the
    flow (``x`` of the model at the same time). Its footprint covers ``_CLOUD_SPREAD`` times the
    sphere's; the life ends when the rebound collapses.

    Returns
    -------
    (tk, xk, Rk) : ndarrays
        Time since release [s], x/c [-] and equivalent footprint radius [mm] every ``dt``.
    """
    if not np.isfinite(t_col):
        tk = np.arange(0.0, t_km[-1], dt)
        if tk.size < 2:
            tk = np.array([0.0, dt])
        return tk, np.interp(tk, t_km, x_km), np.interp(tk, t_km, R_km)
    k = _REBOUND_ENERGY ** (1.0 / 3.0)
    t_end = t_col + k * max(float(t_km[-1]) - t_col, 0.0)
    tk = np.arange(0.0, t_end, dt)
    if tk.size < 2:
        tk = np.array([0.0, dt])
    xk = np.interp(tk, t_km, x_km)
    reb = tk > t_col
    t_model = np.where(reb, t_col + (tk - t_col) / k, tk)
    Rk = np.interp(t_model, t_km, R_km)
    Rk = np.where(reb, np.sqrt(_CLOUD_SPREAD) * k * Rk, Rk)
    return tk, xk, Rk


def _make_world(params) -> BubbleWorld:
    tb = params.twin.bubbles
    c = params.condition
    rng = np.random.default_rng([params.seed, _tag("bubbles-world")])
    cp, sig = _cp_and_sigma(params)
    fluid = _fluid(params)
    V = c.velocity_m_s
    chord_m = params.foil.chord_mm * 1e-3
    duration = tb.n_frames / params.stereo_fps
    y0, y1 = params.foil.surface.y_range_mm
    span = (float(y0) - _SPAN_MARGIN_MM, float(y1) + _SPAN_MARGIN_MM)
    rate = tb.rate_per_s if tb.rate_per_s > 0 else default_rate_per_s(c.sigma_ratio)
    lead = 0.014                     # a bubble's lifetime [s]: the field is full at t = 0
    t_lo, t_hi = -lead, duration
    n = int(rng.poisson(rate * (t_hi - t_lo)))
    n = max(n, 1)
    t_rel = np.sort(rng.uniform(t_lo, t_hi, n))
    x0 = rng.uniform(*_X0_RANGE_C, n)
    y = rng.uniform(span[0], span[1], n)
    R0 = tb.R0_mm * np.exp(tb.R0_spread * rng.standard_normal(n))
    sig_b = sig + _SIGMA_TURB * np.clip(rng.standard_normal(n), -2.5, 2.5)
    f_speed = np.clip(1.0 + _SPEED_SPREAD * rng.standard_normal(n), 0.8, 1.2)
    free = rng.random(n) < tb.free_fraction
    z_off = np.where(free, rng.uniform(1.0, 5.0, n), 0.0)
    aspect0 = np.clip(rng.normal(0.9, 0.05, n), 0.75, 1.05)
    elong = np.clip(rng.normal(0.55, 0.08, n), 0.35, 0.8)
    harm = np.abs(rng.normal(0.0, 0.035, (n, 3)))
    phis = rng.uniform(0, 2 * np.pi, (n, 3))
    sheet = _sheet_for(params)

    # -- wall bubbles: the twin's Keller-Miksis wall bubbles, all at once. The nucleus is in
    # equilibrium at the stagnation point (its gas content, as the nuclei that reach the wall pass
    # it) and its life on the wall starts when it reaches its release position x0_c.
    wall = np.flatnonzero(~free)
    tabs = {}
    ev = {}
    if wall.size:
        tab = bubble_physics.travelling_lives(
            R0[wall] * 1e-3, sigma=sig_b[wall], velocity=V, cp=cp, chord=chord_m, x0_c=0.0,
            x_end_c=_X_END_C, speed_factor=f_speed[wall], fluid=fluid, dt_max_s=0.5 * PATH_DT_S)
        evs = bubble_physics.life_events(tab)
        bcol = tab["bubble"].to_numpy()
        starts = np.searchsorted(bcol, np.arange(wall.size), side="left")
        stops = np.searchsorted(bcol, np.arange(wall.size), side="right")
        tt, xx, RR = (tab[k].to_numpy() for k in ("t_s", "x_c", "R_m"))
        t_max_all = evs["t_max_s"].to_numpy()
        t_col_all = evs["t_collapse_s"].to_numpy()
        for j, i in enumerate(wall):
            sl = slice(starts[j], stops[j])
            t_on = float(np.interp(x0[i], xx[sl], tt[sl]))
            keep = tt[sl] > t_on
            tabs[i] = (np.r_[0.0, tt[sl][keep] - t_on], np.r_[x0[i], xx[sl][keep]],
                       np.r_[np.interp(t_on, tt[sl], RR[sl]), RR[sl][keep]] * 1e3)
            ev[i] = (t_max_all[j] - t_on, t_col_all[j] - t_on)

    rows_b, paths = [], []
    start = 0
    dt = PATH_DT_S
    for i in range(n):     # per-bubble bookkeeping (a few hundred to a few thousand objects)
        kind = KIND_FREE if free[i] else KIND_SINGLE
        if free[i]:
            # a free bubble: convected at the local speed a few mm off the wall, nearly inert
            life = rng.uniform(0.003, 0.008)
            tk = np.arange(0.0, life, dt)
            xk = np.empty_like(tk)
            xk[0] = x0[i] + rng.uniform(0.0, 0.2)
            u = V * np.sqrt(np.maximum(1.0 - cp(xk[0]), 0.05 ** 2)) * f_speed[i]
            xk = xk[0] + np.cumsum(np.r_[0.0, np.full(tk.size - 1, u * dt)]) / chord_m
            Rk = R0[i] * (1.0 + 0.6 * np.clip(tk / 0.002, 0, 1)) * 1.5
            t_max = t_col = np.nan
        else:
            t_km, x_km, R_km = tabs[i]
            t_max, t_col = ev[i]
            tk, xk, Rk = _wall_life(t_km, x_km, R_km, t_col, dt)
            if sheet is not None:
                # absorbed by the agglomerate when the bubble's front reaches its upstream edge
                up, _ = _sheet_edges(sheet, np.full(tk.size, y[i]), t_rel[i] + tk)
                front = arc_length_mm(xk, **_foil_shape(params)) + Rk
                hit = np.flatnonzero(front >= up)
                if hit.size:
                    tk, xk, Rk = tk[:hit[0] + 1], xk[:hit[0] + 1], Rk[:hit[0] + 1]
                    if tk.size < 2:
                        tk, xk, Rk = np.r_[tk, tk + dt], np.r_[xk, xk], np.r_[Rk, Rk]
        # footprint axes: flattened chordwise before the maximum, stretched spanwise to collapse
        if free[i]:
            ratio = np.ones_like(tk)
        else:
            ph = np.clip((tk - t_max) / max(t_col - t_max, 1e-6), 0.0, 1.0) if np.isfinite(
                t_col) and np.isfinite(t_max) else np.zeros_like(tk)
            ratio = aspect0[i] * (1.0 - (1.0 - elong[i]) * ph)
            ratio = np.where(tk > t_col, aspect0[i] * elong[i] * 1.1, ratio) if np.isfinite(
                t_col) else ratio
        kfac = 1.0 + 0.5 * np.sum(harm[i] ** 2) if not free[i] else 1.0
        a = Rk * np.sqrt(ratio / kfac)
        b = Rk / np.sqrt(ratio * kfac)
        area = np.pi * Rk ** 2 if not free[i] else np.zeros_like(Rk)
        m = tk.size
        paths.append(np.column_stack([np.full(m, i), t_rel[i] + tk, xk, xk * params.foil.chord_mm,
                                      np.full(m, y[i]), Rk, area, a, b, np.full(m, z_off[i])]))
        rows_b.append((i, kind, t_rel[i], x0[i], y[i], R0[i], sig_b[i], f_speed[i], z_off[i],
                       aspect0[i], elong[i], *harm[i], *phis[i], t_rel[i] + t_max,
                       t_rel[i] + t_col, t_rel[i] + tk[-1], start, m))
        start += m
    if sheet is not None:
        i = n
        tk = np.arange(t_lo, t_hi + dt, dt)
        ys = np.linspace(y0, y1, 81)
        up, dn = _sheet_edges(sheet, ys[None, :].repeat(tk.size, 0), tk[:, None])
        _, h_shed = _shed_bands(sheet, ys[None, :].repeat(tk.size, 0), tk[:, None])
        length = dn - up + 2.0 * h_shed
        area = np.trapezoid(length, ys, axis=1)
        cen = x_c_of_arc(0.5 * (up + dn).mean(axis=1), **_foil_shape(params))
        m = tk.size
        a = 0.5 * length.mean(axis=1)
        b = np.full(m, 0.5 * (y1 - y0))
        paths.append(np.column_stack([np.full(m, i), tk, cen, cen * params.foil.chord_mm,
                                      np.full(m, 0.5 * (y0 + y1)), np.sqrt(area / np.pi), area, a,
                                      b, np.zeros(m)]))
        rows_b.append((i, KIND_AGGLOMERATE, t_lo, 0.22, 0.5 * (y0 + y1), 0.0, sig, 1.0, 0.0, 1.0,
                       1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.nan, np.nan, tk[-1], start, m))
    bubbles = pd.DataFrame(rows_b, columns=BUBBLE_COLUMNS).astype(
        {"bubble_id": np.int64, "path_start": np.int64, "path_n": np.int64})
    path = pd.DataFrame(np.vstack(paths), columns=PATH_COLUMNS).astype({"bubble_id": np.int64})
    log.info("bubble world: %d bubbles (%d free), %d path rows, sigma_eff %.4f", len(bubbles),
             int(free.sum()), len(path), sig)
    return _assemble(params, bubbles, path, sig)


# --------------------------------------------------------------------------------------------
# states at a time
# --------------------------------------------------------------------------------------------

def _alive(world: BubbleWorld, t_s: float):
    A = world._arrays
    kf = (float(t_s) - A["t0"]) / PATH_DT_S
    alive = (kf >= 0) & (kf <= A["n"] - 1)
    idx = np.flatnonzero(alive)
    k = np.minimum(np.floor(kf[idx]).astype(np.int64), A["n"][idx] - 2)
    k = np.maximum(k, 0)
    frac = np.clip(kf[idx] - k, 0.0, 1.0)
    r0 = A["start"][idx] + k
    return idx, r0, frac


def _states(world: BubbleWorld, t_s: float) -> dict:
    """:func:`states_at` as a dict of arrays (no DataFrame: the renderer's per-frame path)."""
    A = world._arrays
    idx, r0, frac = _alive(world, t_s)
    out = {"bubble_id": A["id"][idx], "kind": A["kind"][idx]}
    for c in ("x_mm", "y_mm", "x_c", "a_mm", "b_mm", "R_mm", "area_mm2", "z_off_mm"):
        v = A[c]
        out[c] = v[r0] * (1 - frac) + v[r0 + 1] * frac
    return out


def states_at(world: BubbleWorld, t_s: float) -> pd.DataFrame:
    """The bubbles alive at time ``t_s``, interpolated on the path grid.

    Returns
    -------
    DataFrame with :data:`STATE_COLUMNS`: ``bubble_id``, ``kind``, ``x_mm``, ``y_mm`` (foil body
    coordinates of the footprint centre [mm]), ``x_c``, ``a_mm``, ``b_mm`` (footprint semi-axes
    along the surface, chordwise and spanwise [mm]), ``R_mm`` (equivalent radius [mm]),
    ``area_mm2`` (true footprint area [mm2]; 0 for free bubbles), ``z_off_mm``.
    """
    return pd.DataFrame(_states(world, t_s), columns=STATE_COLUMNS)


# --------------------------------------------------------------------------------------------
# footprints on the surface
# --------------------------------------------------------------------------------------------

def _shape_rows(world, ids):
    return world._arrays["shape"][ids]


def _inside_q(s, y, st, shape, *, chord_mm: float = _CHORD_MM, t: float = _THICK,
              s_c: float | None = None):
    """Normalised radius q (inside where q < 1) of points (s, y) for one footprint state
    (``s_c``: the footprint centre's arc length [mm], computed from ``st["x_c"]`` if None)."""
    # in the precision of (s, y) (float32 for the foil views): Python floats keep it
    if s_c is None:
        s_c = float(arc_length_mm(st["x_c"], chord_mm=chord_mm, t=t))
    s_c = float(s_c)
    u = (s - s_c) / float(st["a_mm"])
    v = (y - float(st["y_mm"])) / float(st["b_mm"])
    r = np.hypot(u, v)
    _, c2, c3, c4, p2, p3, p4 = (float(c) for c in shape)
    # rho <= 1 + |c2| + |c3| + |c4|: points farther out are outside (q >= 1) whatever their
    # angle, so the angular terms are evaluated only within that radius (when rho > 0)
    bound = 1.0 + abs(c2) + abs(c3) + abs(c4)
    if bound < 2.0:
        q = r / bound
        sel = np.flatnonzero(r < bound)
        uu, vv, rr = u.ravel()[sel], v.ravel()[sel], r.ravel()[sel]
    else:
        q, sel, uu, vv, rr = None, None, u, v, r
    # cos(k th + p) = cos(k th) cos p - sin(k th) sin p, with cos/sin(k th) from the angle
    # addition formulas (no arctan2 and trigonometry per point; th = 0 at the centre)
    pos = rr > 0
    co = np.where(pos, uu / np.where(pos, rr, 1.0), 1.0)
    si = np.where(pos, vv / np.where(pos, rr, 1.0), 0.0)
    co2, si2 = co * co - si * si, 2.0 * co * si
    co3, si3 = co2 * co - si2 * si, si2 * co + co2 * si
    co4, si4 = co2 * co2 - si2 * si2, 2.0 * co2 * si2
    cs = [float(f(ph)) for ph in (p2, p3, p4) for f in (np.cos, np.sin)]  # Python floats
    rho = (1.0 + c2 * (co2 * cs[0] - si2 * cs[1])
           + c3 * (co3 * cs[2] - si3 * cs[3])
           + c4 * (co4 * cs[4] - si4 * cs[5]))
    if q is None:
        return rr / rho, u, v
    q.ravel()[sel] = rr / rho
    return q, u, v


def footprint_index_sy(world: BubbleWorld, t_s: float, s_mm, y_mm, *, states=None) -> np.ndarray:
    """Bubble id of the footprint covering each surface point (s, y) at ``t_s``, or -1.

    Parameters
    ----------
    s_mm, y_mm : (N,) ndarray
        Surface coordinates: arc length from the leading edge, span (body frame) [mm].

    Returns
    -------
    (N,) int64 ndarray of bubble ids (-1: no footprint). Free bubbles have no footprint.
    """
    s = np.asarray(s_mm, float).reshape(-1)
    y = np.asarray(y_mm, float).reshape(-1)
    out = np.full(s.size, -1, np.int64)
    st = states_at(world, t_s) if states is None else states
    if world.sheet is not None and (st["kind"] == KIND_AGGLOMERATE).any():
        bid = int(st.loc[st["kind"] == KIND_AGGLOMERATE, "bubble_id"].iloc[0])
        out[_sheet_inside(world.sheet, s, y, t_s)] = bid
    wall = st[st["kind"] == KIND_SINGLE]
    if not len(wall):
        return out
    order = np.argsort(s)
    ss = s[order]
    for row in wall.itertuples(index=False):     # a few dozen bubbles; each on its s-window
        r = max(row.a_mm, row.b_mm) * 1.2
        s_c = float(arc_length_mm(row.x_c, chord_mm=world.chord_mm, t=world.t))
        lo, hi = np.searchsorted(ss, [s_c - r, s_c + r])
        if hi <= lo:
            continue
        sel = order[lo:hi]
        sel = sel[np.abs(y[sel] - row.y_mm) <= r]
        if not sel.size:
            continue
        q, _, _ = _inside_q(s[sel], y[sel], row._asdict(), _shape_rows(world, row.bubble_id),
                            chord_mm=world.chord_mm, t=world.t)
        out[sel[q < 1.0]] = row.bubble_id
    return out


def truth_footprints(world: BubbleWorld, t_s: float, surface_points_mm_world) -> np.ndarray:
    """Bubble id whose true footprint contains each world surface point at ``t_s`` (-1: none).

    Parameters
    ----------
    surface_points_mm_world : (N, 3) ndarray
        Points on the true foil in the twin's world frame [mm].
    """
    s, y = surface_sy(surface_points_mm_world, world.pose, chord_mm=world.chord_mm, t=world.t)
    return footprint_index_sy(world, t_s, s, y)


def true_cavities(world: BubbleWorld, t_s: float, *, res_mm: float = 0.15,
                  s_range_mm=(0.0, 180.0), y_range_mm=None):
    """True cavities at ``t_s``: connected groups of overlapping footprints (coalescence).

    Footprints are painted on a raster of the surface coordinates (s, y) at ``res_mm``; a true
    cavity is a connected component. Its area is the exact footprint area for an isolated
    bubble, and the raster's for a group (or the clipped sheet).

    Returns
    -------
    groups : DataFrame
        One row per true cavity: ``true_cavity``, ``n_bubbles``, ``area_mm2`` [mm2],
        ``s0_mm, s1_mm, y0_mm, y1_mm`` (bounding box on the surface [mm]), ``x_c`` (centroid),
        ``kind`` ('single', 'agglomerate' if it holds several bubbles or the sheet).
    bubble_to_cavity : dict
        bubble id -> true cavity index.
    """
    yr = world.span_mm if y_range_mm is None else y_range_mm
    st = states_at(world, t_s)
    ns = int(np.ceil((s_range_mm[1] - s_range_mm[0]) / res_mm))
    ny = int(np.ceil((yr[1] - yr[0]) / res_mm))
    lab = np.zeros((ny, ns), np.int32)
    sv = s_range_mm[0] + (np.arange(ns) + 0.5) * res_mm
    yv = yr[0] + (np.arange(ny) + 0.5) * res_mm
    ids = st["bubble_id"].to_numpy()
    if world.sheet is not None and (st["kind"] == KIND_AGGLOMERATE).any():
        m = _sheet_inside(world.sheet, sv[None, :], yv[:, None], t_s)
        bid = int(st.loc[st["kind"] == KIND_AGGLOMERATE, "bubble_id"].iloc[0])
        lab[m] = bid + 1
    wall = st[st["kind"] == KIND_SINGLE]
    for row in wall.itertuples(index=False):
        r = max(row.a_mm, row.b_mm) * 1.2
        s_c = float(arc_length_mm(row.x_c, chord_mm=world.chord_mm, t=world.t))
        i0, i1 = np.searchsorted(sv, [s_c - r, s_c + r])
        j0, j1 = np.searchsorted(yv, [row.y_mm - r, row.y_mm + r])
        if i1 <= i0 or j1 <= j0:
            continue
        S, Y = np.meshgrid(sv[i0:i1], yv[j0:j1])
        q, _, _ = _inside_q(S, Y, row._asdict(), _shape_rows(world, row.bubble_id),
                            chord_mm=world.chord_mm, t=world.t)
        patch = lab[j0:j1, i0:i1]
        patch[q < 1.0] = row.bubble_id + 1
    fg = (lab > 0).astype(np.uint8)
    n_cc, cc = cv2.connectedComponents(fg, connectivity=8, ltype=cv2.CV_32S)
    cols = ["true_cavity", "n_bubbles", "area_mm2", "s0_mm", "s1_mm", "y0_mm", "y1_mm", "x_c",
            "kind"]
    if n_cc <= 1:
        return pd.DataFrame(columns=cols), {}
    # which component each visible bubble belongs to (a bubble may be fully hidden: skip it)
    flat_cc = cc.ravel()
    flat_lab = lab.ravel()
    sel = np.flatnonzero(flat_lab)
    code = np.unique((flat_lab[sel].astype(np.int64) - 1) * n_cc + flat_cc[sel])
    pairs = np.column_stack([code // n_cc, code % n_cc])
    b2c = {int(b): int(c) - 1 for b, c in pairs}
    counts = np.bincount(flat_cc, minlength=n_cc)[1:]
    nb = np.bincount(pairs[:, 1], minlength=n_cc)[1:]
    area = counts * res_mm ** 2
    # exact area for isolated single bubbles
    st_idx = {int(b): k for k, b in enumerate(ids)}
    kinds = st["kind"].to_numpy()
    areas_exact = st["area_mm2"].to_numpy()
    kind_c = np.full(n_cc - 1, KIND_SINGLE, dtype=object)
    for b, c in b2c.items():
        k = st_idx[b]
        if nb[c] == 1 and kinds[k] == KIND_SINGLE:
            area[c] = areas_exact[k]
        if nb[c] > 1 or kinds[k] == KIND_AGGLOMERATE:
            kind_c[c] = KIND_AGGLOMERATE
    stats = cv2.connectedComponentsWithStats(fg, connectivity=8, ltype=cv2.CV_32S)[2][1:]
    sx = np.bincount(flat_cc[sel], weights=sv[sel % ns], minlength=n_cc)[1:] / np.maximum(counts, 1)
    groups = pd.DataFrame({
        "true_cavity": np.arange(n_cc - 1), "n_bubbles": nb, "area_mm2": area,
        "s0_mm": s_range_mm[0] + stats[:, 0] * res_mm,
        "s1_mm": s_range_mm[0] + (stats[:, 0] + stats[:, 2]) * res_mm,
        "y0_mm": yr[0] + stats[:, 1] * res_mm, "y1_mm": yr[0] + (stats[:, 1] + stats[:, 3]) * res_mm,
        "x_c": x_c_of_arc(sx, chord_mm=world.chord_mm, t=world.t), "kind": kind_c})
    return groups, b2c


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FoilView:
    """Per-supersampled-pixel view of the true foil from one camera (computed once).

    ``s_mm``, ``y_mm``: surface coordinates of the ray's hit (NaN: the ray misses the foil);
    ``cos_inc``: cosine of incidence; ``background``: the foil's radiance (supersampled);
    ``cell_box``: (n_s_cells, n_y_cells, 4) pixel bounding boxes (r0, r1, c0, c1) of the
    supersampled pixels in each 2 mm cell of (s, y); ``lighting``: the strobes' field.
    """

    s_mm: np.ndarray
    y_mm: np.ndarray
    cos_inc: np.ndarray
    background: np.ndarray
    cell_box: np.ndarray
    y0_cell_mm: float
    lighting: np.ndarray
    ss: int
    image_size: tuple
    table: object


_VIEW_CACHE: dict = {}


def foil_view(camera: Camera, window: Window | None, pose: FoilPose, ss: int = 2, *,
              chord_mm: float = _CHORD_MM, t: float = _THICK) -> FoilView:
    """The foil seen by ``camera`` through ``window``: per-pixel surface coordinates (cached).

    Uses :func:`cavilib.synth.imaging.ray_table` and
    :func:`cavilib.synth.foilpose.foil_hits` once per camera, window, pose, ``ss`` and foil
    (``chord_mm`` [mm], thickness ratio ``t``).
    """
    key = (_ray_key(camera, window, ss), hash(pose), float(chord_mm), float(t))
    if key in _VIEW_CACHE:
        return _VIEW_CACHE[key]
    disk = _view_dir(camera, window, pose, ss, (float(chord_mm), float(t)))
    view = _load_view(disk) if disk is not None else None
    if view is not None:
        _remember_view(key, view)
        return view
    table = ray_table(camera, window, ss=ss)
    hit, x_c, cos_inc = foil_hits(table.origin, table.direction, pose, t=t, chord_mm=chord_mm)
    H, W = x_c.shape
    ok = np.isfinite(x_c)
    body = (hit.reshape(-1, 3).astype(np.float64) - pose.offset_mm) @ pose.matrix
    s = np.where(ok.ravel(), arc_length_mm(np.nan_to_num(x_c.ravel()), chord_mm=chord_mm, t=t),
                 np.nan)
    y = np.where(ok.ravel(), body[:, 1], np.nan)
    s = s.reshape(H, W).astype(np.float32)
    y = y.reshape(H, W).astype(np.float32)
    # faint machining texture (fixed), Lambertian shading; dark tunnel past the section
    texture = 1.0 + 0.03 * np.sin(0.33 * np.nan_to_num(s)) * np.cos(0.05 * np.nan_to_num(y))
    cosv = np.nan_to_num(cos_inc, nan=0.0)
    bg = np.where(ok, _ALBEDO * (0.55 + 0.45 * cosv) * texture, _TUNNEL_DARK).astype(np.float32)
    # bounding boxes of the supersampled pixels in each (s, y) cell
    y0 = float(np.nanmin(y)) if ok.any() else 0.0
    cs = np.where(ok, np.floor(np.nan_to_num(s) / _CELL_MM), -1).astype(np.int64)
    cy = np.where(ok, np.floor((np.nan_to_num(y) - y0) / _CELL_MM), -1).astype(np.int64)
    ns, ny = int(cs.max()) + 2, int(cy.max()) + 2
    box = np.empty((ns * ny, 4), np.int64)
    box[:, 0], box[:, 1], box[:, 2], box[:, 3] = H, -1, W, -1
    rr, cc = np.mgrid[0:H, 0:W]
    flat = (cs * ny + cy)[ok]
    np.minimum.at(box[:, 0], flat, rr[ok])
    np.maximum.at(box[:, 1], flat, rr[ok])
    np.minimum.at(box[:, 2], flat, cc[ok])
    np.maximum.at(box[:, 3], flat, cc[ok])
    rng = np.random.default_rng([_tag("bubbles-light"), _tag(camera.name)])
    light = lighting_field(camera.image_size, rng=rng, strength=0.3)
    view = FoilView(s, y, cos_inc, bg, box.reshape(ns, ny, 4), y0, light, ss,
                    tuple(camera.image_size), table)
    if disk is not None:
        _save_view(disk, view)
    _remember_view(key, view)
    return view


def _remember_view(key, view) -> None:
    if len(_VIEW_CACHE) > 4:
        _VIEW_CACHE.pop(next(iter(_VIEW_CACHE)))
    _VIEW_CACHE[key] = view


#: Folder of the on-disk cache of foil views (set by :func:`set_view_cache`; None = memory only).
_VIEW_DISK: dict = {"dir": None}
_VIEW_ARRAYS = ("s_mm", "y_mm", "cos_inc", "background", "cell_box", "lighting")


def set_view_cache(folder) -> None:
    """Cache the foil views (per-pixel ray tables and surface coordinates, the costliest part of
    the twin's setup) on disk under ``folder``, memory-mapped when read back, so that every
    notebook and every worker process of a run builds each view at most once. None: only the
    in-process cache."""
    _VIEW_DISK["dir"] = None if folder is None else Path(folder)


def _view_dir(camera, window, pose, ss, foil=(_CHORD_MM, _THICK)):
    if _VIEW_DISK["dir"] is None:
        return None
    blob = repr((camera.K.tobytes(), camera.dist.tobytes(), camera.R.tobytes(),
                 camera.T.tobytes(), tuple(camera.image_size), camera.name, repr(window),
                 int(ss), np.asarray(pose.offset_mm, float).tobytes(),
                 np.asarray(pose.angles_deg, float).tobytes(), TWIN_VERSION, _CELL_MM)
                + (() if tuple(foil) == (_CHORD_MM, _THICK) else (tuple(foil),)))
    return _VIEW_DISK["dir"] / f"foilview_{hashlib.sha256(blob.encode()).hexdigest()[:16]}"


def _load_view(folder: Path):
    meta = folder / "meta.json"
    if not meta.is_file():
        return None
    try:
        m = read_json(meta)
        # memory-mapped, seen as plain arrays (no memmap bookkeeping on every slice)
        a = {k: np.asarray(np.load(folder / f"{k}.npy", mmap_mode="r")) for k in _VIEW_ARRAYS}
        table = RayTable(np.asarray(np.load(folder / "origin.npy", mmap_mode="r")),
                         np.asarray(np.load(folder / "direction.npy", mmap_mode="r")),
                         int(m["ss"]), tuple(m["table_image_size"]))
        return FoilView(a["s_mm"], a["y_mm"], a["cos_inc"], a["background"], a["cell_box"],
                        float(m["y0_cell_mm"]), a["lighting"], int(m["ss"]),
                        tuple(m["image_size"]), table)
    except (OSError, ValueError, KeyError):      # a damaged cache entry is simply rebuilt
        return None


def _save_view(folder: Path, view) -> None:
    import os
    import shutil
    import tempfile
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=".tmp_" + folder.name))
    try:
        for k in _VIEW_ARRAYS:
            np.save(tmp / f"{k}.npy", np.asarray(getattr(view, k)))
        np.save(tmp / "origin.npy", view.table.origin)
        np.save(tmp / "direction.npy", view.table.direction)
        write_json(tmp / "meta.json", {"ss": view.ss, "y0_cell_mm": view.y0_cell_mm,
                                       "image_size": list(view.image_size),
                                       "table_image_size": list(view.table.image_size)})
        os.replace(tmp, folder)                # atomic; another process may have won the race
    except OSError:
        pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _box(view: FoilView, s_lo, s_hi, y_lo, y_hi):
    """Pixel bounding box (r0, r1, c0, c1), exclusive ends, of the cells covering a patch."""
    ns, ny = view.cell_box.shape[:2]
    i0 = min(max(math.floor(s_lo / _CELL_MM), 0), ns)
    i1 = min(max(math.floor(s_hi / _CELL_MM) + 1, 0), ns)
    j0 = min(max(math.floor((y_lo - view.y0_cell_mm) / _CELL_MM), 0), ny)
    j1 = min(max(math.floor((y_hi - view.y0_cell_mm) / _CELL_MM) + 1, 0), ny)
    if i1 <= i0 or j1 <= j0:
        return None
    b = view.cell_box[i0:i1, j0:j1].reshape(-1, 4)
    lo, hi = b.min(axis=0), b.max(axis=0)
    r0, r1, c0, c1 = int(lo[0]), int(hi[1]), int(lo[2]), int(hi[3])
    if r1 < r0 or c1 < c0:
        return None
    return r0, r1 + 1, c0, c1 + 1


def _bubble_radiance(q, u, v, bg):
    """Front-lit bubble: core darker than the foil, bright rim up to the edge, a highlight."""
    rim = np.clip((q - 0.55) / 0.3, 0.0, 1.0) ** 1.5     # brightest in the outer ring
    core = bg * 0.8
    hl = np.exp(-((u + 0.32) ** 2 + (v + 0.28) ** 2) / 0.012)
    return core + (0.62 - core) * rim + 0.55 * hl


def _sheet_radiance(s, y, t_s, bg, seed):
    """The agglomerate: bright, mottled cloud with streaks."""
    k = 0.7 + 0.3 * np.sin(0.9 * s + 0.4 * y + 2e3 * t_s + seed) * np.cos(1.7 * y - 0.5 * s)
    return np.clip(0.45 + 0.2 * k, 0.0, 1.0)


@twin_time
def render_frame(world: BubbleWorld, t_s: float, camera: Camera, window: Window | None, *,
                 rng: np.random.Generator, ss: int = 2, foil: FoilView | None = None,
                 noise: dict | None = None):
    """Render the bubbles at ``t_s`` in any camera of the rig.

    Parameters
    ----------
    world : BubbleWorld
    t_s : float
        Time [s].
    camera : Camera
        A true camera of the rig (stereo or fast).
    window : Window or None
        The window in its state for the condition (``campaign.condition_window``).
    rng : numpy.random.Generator
        Noise of this frame.
    ss : int
        Supersampling per axis.
    foil : FoilView, optional
        A precomputed :func:`foil_view` (else it is taken from the cache).

    Returns
    -------
    image : (rows, cols) uint8
    truth_labels : (rows, cols) int32
        0 background, ``bubble_id + 1`` where the bubble's footprint is the visible surface
        (majority of the pixel's samples), ``-(bubble_id + 1)`` where a free bubble (off the
        wall, not on the surface) hides it.
    """
    view = foil if foil is not None else foil_view(camera, window, world.pose, ss,
                                                   chord_mm=world.chord_mm, t=world.t)
    ss = view.ss
    # only the boxes that hold a bubble differ from the static background: they are painted
    # into persistent work buffers (the background and zero labels, restored afterwards), and
    # only they are integrated to pixels and their labels downsampled
    rad, lab, base = _work_buffers(view)
    dirty: list = []
    try:
        _paint(world, t_s, view, rad, lab, dirty)
        pix = base.copy()
        labels = np.zeros(base.shape, np.int32)
        for r0, r1, c0, c1 in dirty:
            sl = np.s_[r0 // ss:r1 // ss, c0 // ss:c1 // ss]
            pix[sl] = block_mean(rad[r0:r1, c0:c1], ss)
            labels[sl] = _downsample_labels(lab[r0:r1, c0:c1], ss, origin=(r0 // ss, c0 // ss))
    finally:
        for r0, r1, c0, c1 in dirty:
            rad[r0:r1, c0:c1] = view.background[r0:r1, c0:c1]
            lab[r0:r1, c0:c1] = 0
    return _expose(view, pix, rng, noise), labels


#: Per foil view and thread: the supersampled work buffers (radiance = background, labels = 0
#: between frames) and the pixel-integrated background. Per thread, so that frames rendered
#: concurrently (e.g. a Dask worker with several threads) never share a buffer.
_WORK: dict = {}


def _work_buffers(view: FoilView):
    key = (id(view), threading.get_ident())
    entry = _WORK.get(key)
    if entry is None or entry[0] is not view:
        if len(_WORK) > 4:
            _WORK.pop(next(iter(_WORK)))
        bg = np.asarray(view.background, np.float32)
        entry = (view, bg.copy(), np.zeros(bg.shape, np.int32), block_mean(bg, view.ss))
        _WORK[key] = entry
    return entry[1:]


def _aligned(box, ss, shape):
    """A supersampled box (r0, r1, c0, c1) grown to whole ss x ss pixel blocks."""
    r0, r1, c0, c1 = box
    H, W = (shape[0] // ss) * ss, (shape[1] // ss) * ss
    return ((r0 // ss) * ss, min(-(-r1 // ss) * ss, H), (c0 // ss) * ss,
            min(-(-c1 // ss) * ss, W))


def _paint(world, t_s, view, rad, lab, dirty):
    """Paint the sheet, the wall bubbles and the free bubbles at ``t_s`` into ``rad`` / ``lab``
    (supersampled), appending each painted box (pixel-block aligned) to ``dirty`` before it is
    painted."""
    ss = view.ss
    st = _states(world, t_s)
    kind = st["kind"]
    agg = np.flatnonzero(kind == KIND_AGGLOMERATE)
    if world.sheet is not None and agg.size:
        bid = int(st["bubble_id"][agg[0]])
        lo, hi = _sheet_s_bounds(world.sheet)
        y_all = (view.y0_cell_mm, view.y0_cell_mm + view.cell_box.shape[1] * _CELL_MM)
        box = _box(view, lo, hi, *y_all)
        if box is not None:
            r0, _, c0, _ = box
            S = view.s_mm[box[0]:box[1], box[2]:box[3]]
            with np.errstate(invalid="ignore"):
                rr, cc = np.nonzero((S > lo) & (S < hi))     # NaN (no foil): outside
            s = S[rr, cc]
            rr, cc = rr + r0, cc + c0
            y = view.y_mm[rr, cc]
            m = _sheet_inside(world.sheet, s, y, t_s)
            if m.any():
                rr, cc = rr[m], cc[m]
                dirty.append(_aligned((int(rr.min()), int(rr.max()) + 1, int(cc.min()),
                                       int(cc.max()) + 1), ss, rad.shape))
                rad[rr, cc] = _sheet_radiance(s[m], y[m], t_s, rad[rr, cc], world.seed)
                lab[rr, cc] = bid + 1
    shape_all = world._arrays["shape"]
    sel = np.flatnonzero(kind == KIND_SINGLE)
    if sel.size:
        ids = st["bubble_id"][sel]
        shp = shape_all[ids]
        # q < 1 needs |s - s_c| < a * bound and |y - y_c| < b * bound (bound = 1 + |c2| + |c3|
        # + |c4| >= rho): the box of exactly that (s, y) rectangle holds every inside sample
        bound = 1.0 + np.abs(shp[:, 1:4]).sum(axis=1)
        s_cs = arc_length_mm(st["x_c"][sel], chord_mm=world.chord_mm, t=world.t)
        a_mm, b_mm, yc = st["a_mm"][sel], st["b_mm"][sel], st["y_mm"][sel]
        ra, rb = a_mm * bound, b_mm * bound
        for k in range(sel.size):
            box = _box(view, s_cs[k] - ra[k], s_cs[k] + ra[k], yc[k] - rb[k], yc[k] + rb[k])
            if box is None:
                continue
            r0, r1, c0, c1 = box
            S = view.s_mm[r0:r1, c0:c1]
            Y = view.y_mm[r0:r1, c0:c1]
            row = {"a_mm": a_mm[k], "b_mm": b_mm[k], "y_mm": yc[k]}
            with np.errstate(invalid="ignore"):
                q, u, v = _inside_q(S, Y, row, shp[k], chord_mm=world.chord_mm, t=world.t,
                                    s_c=s_cs[k])
                inside = q < 1.0
            if not inside.any():
                continue
            dirty.append(_aligned(box, ss, rad.shape))
            patch = rad[r0:r1, c0:c1]
            patch[inside] = _bubble_radiance(q[inside], u[inside], v[inside], patch[inside])
            lab[r0:r1, c0:c1][inside] = ids[k] + 1
    sel = np.flatnonzero(kind == KIND_FREE)
    if sel.size:
        _render_free(world, {c: v[sel] for c, v in st.items()}, view, rad, lab, dirty)


def _sheet_s_bounds(sheet: dict) -> tuple[float, float]:
    """Arc lengths [mm] between which every point of the agglomerate and its shed vortices
    lies at any time (the edges' mean positions plus the sums of their modes' amplitudes, the
    shedding's excursion, the vortices' end of travel)."""
    half = 0.5 * sheet["shed_mm"]
    au, ad = float(np.abs(sheet["a_u"]).sum()), float(np.abs(sheet["a_d"]).sum())
    lo = min(sheet["s_up"] - au, sheet["s_dn"] - ad - half)
    hi = max(sheet["s_dn"] + ad + half, sheet["s_up"] + au + 1.0, sheet["s_shed_end"] + half)
    return float(lo) - 1e-3, float(hi) + 1e-3


def _expose(view: FoilView, pix: np.ndarray, rng: np.random.Generator, noise: dict | None):
    """The sensor image of a pixel-integrated radiance: the strobes' light with its
    frame-to-frame flicker (a global gain ``N(1, 0.015)``), blur, shot and read noise."""
    return expose_pixels(pix, rng=rng, lighting=view.lighting * rng.normal(1.0, 0.015),
                         blur_px=0.6, **(noise or {}))


@twin_time
def render_reference(camera: Camera, window: Window | None, pose: FoilPose, *,
                     rng: np.random.Generator, ss: int = 2, foil: FoilView | None = None,
                     noise: dict | None = None, chord_mm: float = _CHORD_MM,
                     t: float = _THICK) -> np.ndarray:
    """One frame of the foil WITHOUT bubbles (a reference / background frame).

    The same optics, foil, light (with its flicker) and sensor as :func:`render_frame`, so the
    median of a few of them is what an experimenter records before the run with the flow
    below inception at the run's tunnel pressure (same window bulge, same strobes). Returns the
    (rows, cols) uint8 image.
    """
    view = foil if foil is not None else foil_view(camera, window, pose, ss, chord_mm=chord_mm,
                                                   t=t)
    return _expose(view, _work_buffers(view)[2], rng, noise)


def _render_free(world, free, view, rad, lab, dirty):
    """Free bubbles: bright spheres 1-5 mm off the wall (ray-sphere intersection).

    A sphere's samples are found in two passes over the (s, y) box around its foot (wide, for
    the parallax of a sphere off the wall): the closest approach to the centre of the rays of
    every ``_FREE_STRIDE``-th sample, which bounds where the sphere can be (between a sample
    and its nearest coarse sample the closest-approach distance changes by at most
    ``L sqrt(2) (k - 1)``, ``L`` the largest change per sample on the coarse grid; the coarse
    rays within ``R + 2 L k`` are kept), then the exact test on the samples around those only.
    The closest-approach vector ``w = oc - (oc . d) d`` (``oc`` from the centre to the ray's
    origin, unit ``d``) keeps float32 exact to ~1e-4 mm where ``(oc . d)**2 - |oc|**2``
    would cancel.
    """
    pose = world.pose
    o_all, d_all = view.table.origin, view.table.direction
    k = _FREE_STRIDE
    x_c = free["x_c"]
    nb = _body_normal(x_c, t=world.t, chord_mm=world.chord_mm)
    zb = naca_section(x_c, t=world.t, chord_mm=world.chord_mm)
    R_mm = free["R_mm"]
    z_off = free["z_off_mm"]
    cb = (np.column_stack([free["x_mm"], free["y_mm"], zb])
          + nb * (z_off + R_mm)[:, None])
    centres = (cb @ pose.matrix.T + pose.offset_mm).astype(np.float32)
    s_cs = arc_length_mm(x_c, chord_mm=world.chord_mm, t=world.t)
    margins = z_off * 1.2 + 2 * R_mm + 1.0
    y_cs = free["y_mm"]
    ids = free["bubble_id"]
    for j in range(len(ids)):
        m, R = margins[j], float(R_mm[j])
        box = _box(view, s_cs[j] - m, s_cs[j] + m, y_cs[j] - m, y_cs[j] + m)
        if box is None:
            continue
        r0, r1, c0, c1 = box
        w = _closest_approach(o_all[r0:r1:k, c0:c1:k], d_all[r0:r1:k, c0:c1:k], centres[j])
        dist = _norm(w)
        # the largest change of w per coarse step (k samples), along rows and columns
        lip = max([float(_norm(np.diff(w, axis=ax)).max()) for ax in (0, 1)
                   if w.shape[ax] > 1] or [0.0])
        near = dist < R + 2.0 * lip
        if not near.any():
            continue
        rows = np.flatnonzero(near.any(axis=1))
        cols = np.flatnonzero(near.any(axis=0))
        f0, f1 = max(r0, r0 + (rows[0] - 1) * k), min(r1, r0 + (rows[-1] + 1) * k + 1)
        g0, g1 = max(c0, c0 + (cols[0] - 1) * k), min(c1, c0 + (cols[-1] + 1) * k + 1)
        w = _closest_approach(o_all[f0:f1, g0:g1], d_all[f0:f1, g0:g1], centres[j])
        disc = np.float32(R * R) - np.einsum("...i,...i->...", w, w)
        hit = disc > 0
        if not hit.any():
            continue
        depth = np.sqrt(disc[hit]) / np.float32(R)   # 1 at the centre, 0 at the limb
        dirty.append(_aligned((f0, f1, g0, g1), view.ss, rad.shape))
        rad[f0:f1, g0:g1][hit] = 0.35 + 0.5 * np.sqrt(depth)
        lab[f0:f1, g0:g1][hit] = -(ids[j] + 1)


def _norm(w):
    """Euclidean norm over the last axis."""
    return np.sqrt(np.einsum("...i,...i->...", w, w))


def _closest_approach(o, d, c):
    """Vector from ``c`` to the closest point of each ray (origins ``o``, unit directions
    ``d``, (..., 3) float32) [mm]."""
    oc = o - c
    return oc - np.einsum("...i,...i->...", oc, d)[..., None] * d


def _downsample_labels(lab, ss, *, origin=(0, 0)):
    """Pixel labels from supersampled labels: labelled if more than half the samples are.

    A pixel covered by exactly half its samples (possible for even ``ss``) is a tie; ties are
    broken by a checkerboard of pixels so that the truth is unbiased on average. Counting every
    tie as inside would put the true outline ~0.25 px outside the footprint at ``ss = 2`` (every
    pixel whose covered fraction is between 1/4 and 3/4 along an axis-aligned edge is a tie).
    ``origin`` (row, col) [px] places ``lab`` in the full image (the checkerboard's parity), so
    that a box downsampled alone gives the pixels of the whole image's downsampling.
    """
    h, w = lab.shape[0] // ss, lab.shape[1] // ss
    cover = np.zeros((h, w), np.int32)
    first = np.zeros((h, w), np.int32)
    # the label of the block's first non-zero sample in row-major order (blocks hold 1 label
    # nearly always): strided slices from the last sample to the first, the earliest wins
    for k in range(ss * ss - 1, -1, -1):
        sub = lab[k // ss:h * ss:ss, k % ss:w * ss:ss]
        nz = sub != 0
        cover += nz
        np.copyto(first, sub, where=nz)
    n = ss * ss
    inside = cover * 2 > n
    if n % 2 == 0:
        tie = cover * 2 == n
        odd = (int(origin[0]) + int(origin[1])) % 2   # ties inside where r + c is even only
        tie[1 - odd::2, 0::2] = False
        tie[odd::2, 1::2] = False
        inside |= tie
    first[~inside] = 0
    return first


# --------------------------------------------------------------------------------------------
# videos
# --------------------------------------------------------------------------------------------

class BubbleVideo:
    """A lazy, deterministic bubble video of one camera (a FrameSource-like object).

    ``len(video)`` frames; ``video[i]`` renders frame i at ``t = t0 + i / fps`` with
    ``default_rng([seed, tag, cam_index, i])``; ``video.truth(i)`` the truth labels of that frame.
    """

    def __init__(self, params, world: BubbleWorld, camera: Camera, window: Window | None, *,
                 cam_index: int, fps: float, n_frames: int, part: str = "bubbles", t0_s: float = 0.0,
                 cache_dir=None):
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.params = params
        self.world = world
        self.camera = camera
        self.window = window
        self.cam_index = int(cam_index)
        self.fps = float(fps)
        self.n = int(n_frames)
        self.part = part
        self.t0_s = float(t0_s)
        self.ss = int(params.twin.supersample)
        self._tag = _tag(f"{part}-frames")
        # the on-disk cache of foil views this video reads (set_view_cache): a copy unpickled in
        # a worker process reads the views memory-mapped from there instead of tracing them
        self.view_dir = _VIEW_DISK["dir"]

    def __setstate__(self, state):
        self.__dict__.update(state)
        if self.__dict__.get("view_dir") is not None and _VIEW_DISK["dir"] is None:
            set_view_cache(self.view_dir)

    def __len__(self) -> int:
        return self.n

    def time_s(self, i: int) -> float:
        """Time of frame i [s]."""
        return self.t0_s + int(i) / self.fps

    def name(self, i: int) -> str:
        return f"twin:{self.part}/{self.camera.name}[{int(i)}]"

    def render(self, i: int):
        """(image, truth_labels) of frame i."""
        if not 0 <= int(i) < self.n:
            raise IndexError(i)
        rng = np.random.default_rng([self.params.seed, self._tag, self.cam_index, int(i)])
        return render_frame(self.world, self.time_s(i), self.camera, self.window, rng=rng,
                            ss=self.ss)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.render(i)[0]

    def truth(self, i: int) -> np.ndarray:
        return self.render(i)[1]

    def chunks(self, size: int = 64, *, start: int = 0, stop: int | None = None):
        """Yield (first index, (n, rows, cols) stack) blocks of consecutive frames."""
        from ..io import frame_chunks
        return frame_chunks(self, size, start=start, stop=stop)

    def reference_frame(self, j: int) -> np.ndarray:
        """Bubble-free reference frame j of this camera (:func:`render_reference`), rendered with
        ``default_rng([seed, tag('<part>-reference'), cam_index, j])``: its own noise and flicker."""
        rng = np.random.default_rng([self.params.seed, _tag(f"{self.part}-reference"),
                                     self.cam_index, int(j)])
        return render_reference(self.camera, self.window, self.world.pose, rng=rng, ss=self.ss,
                                chord_mm=self.world.chord_mm, t=self.world.t)

    def reference(self, n_frames: int = 8) -> np.ndarray:
        """The twin's reference background: the per-pixel median of ``n_frames`` bubble-free
        frames (:meth:`reference_frame`) as float32 [counts] (it keeps the residual noise of
        the median, ~1.25 / sqrt(n) of a frame's, and the same optics)."""
        if int(n_frames) < 1:
            raise ValueError(f"n_frames = {n_frames}; need >= 1")
        path = None
        if self.cache_dir is not None:      # rendered once per params, read by every worker
            key = twin_key(self.params, "bubbles", "reference", self.part, self.cam_index,
                           int(n_frames), self.ss)
            path = self.cache_dir / f"reference_{self.part}_{self.camera.name}_{key}.npy"
            if path.is_file():
                try:
                    return np.load(path).astype(np.float32, copy=False)
                except (OSError, ValueError):   # a damaged cache file is simply rebuilt
                    pass
        stack = np.stack([self.reference_frame(j) for j in range(int(n_frames))])
        ref = np.median(stack, axis=0).astype(np.float32)
        if path is not None:
            import os
            import tempfile
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npy.tmp")
            with os.fdopen(fd, "wb") as fh:
                np.save(fh, ref)
            os.replace(tmp, path)           # atomic: a reader never sees half a file
        return ref


def stereo_video(params, world: BubbleWorld | None = None, *, twin_dir=None):
    """The stereo pair's bubble videos (cam1, cam2) at ``stereo_fps``: lazy frame sources."""
    world = world or bubble_world(params, twin_dir=twin_dir)
    rig = twin_rig(params)
    win = condition_window(params, rig)
    n = params.twin.bubbles.n_frames
    cache = None if twin_dir is None else Path(twin_dir) / "bubbles"
    if twin_dir is not None:
        set_view_cache(Path(twin_dir) / "views")
    return tuple(BubbleVideo(params, world, cam, win, cam_index=k, fps=params.stereo_fps,
                             n_frames=n, cache_dir=cache)
                 for k, cam in enumerate((rig.cam1, rig.cam2)))


def fast_video(params, world: BubbleWorld | None = None, *, twin_dir=None) -> BubbleVideo:
    """The fast camera's bubble video at ``bubbles.fps`` (frame 10 k is stereo frame k)."""
    world = world or bubble_world(params, twin_dir=twin_dir)
    rig = twin_rig(params)
    win = condition_window(params, rig)
    n = params.twin.bubbles.n_fast_frames or 10 * params.twin.bubbles.n_frames
    if twin_dir is not None:
        set_view_cache(Path(twin_dir) / "views")
    return BubbleVideo(params, world, rig.fast, win, cam_index=2, fps=params.bubbles.fps,
                       n_frames=n, part="bubbles-fast",
                       cache_dir=None if twin_dir is None else Path(twin_dir) / "bubbles")


def ensure_bubbles(params, twin_dir) -> dict:
    """The twin part ``bubbles``: writes ``twin/bubbles/bubbles.parquet`` and ``path.parquet``."""
    bubble_world(params, twin_dir=twin_dir)
    folder = Path(twin_dir) / "bubbles"
    return {"bubbles": folder / "bubbles.parquet", "path": folder / "path.parquet"}
