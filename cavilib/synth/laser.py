"""The twin's laser-dot video (§3.4, Fig. 6): a few laser dots swept over the displaced foil.

The NACA section sits at its support-strain pose (:func:`cavilib.synth.foilpose.true_foil_pose`)
and is filmed by the stereo pair through the window bulged by the condition's vacuum
(:func:`cavilib.synth.campaign.condition_window`). Image formation is physical and cheap:

* once per camera, every supersampled pixel's water-side ray (:func:`imaging.ray_table`) is
  intersected with the true foil surface (bracketing bisection polished by Newton steps on the ray
  parameter, in the foil body frame; vectorised): the hit map gives the background (a diffuse
  grey surface with Lambertian shading and a faint machining texture; the tunnel behind the
  section is dark) and the occlusion test of every dot;
* per frame, each dot adds a Gaussian spot *on the surface* (its width in millimetres, so the
  spot is foreshortened and refracted exactly as the foil is) with fully developed speckle, only
  in a small patch of supersampled pixels around its projection; the sensor model
  (:func:`imaging.sensor_image`: blur, uneven lighting, shot and read noise) finishes the frame.

Distractors, all in the truth table: a fixed glare streak on the window in each camera, laser
light reflected by the polished foil onto the window's underside (a dim, defocused spot seen by
both cameras but 45-60 mm off the surface), specular glints seen by one camera only, dots outside
one camera's view, and frames in which the pointer is off.

The videos are lazy, deterministic frame sources (:class:`LaserVideo`): frame ``i`` of camera
``c`` is rendered on demand with ``default_rng([seed, tag, c, i])``, identical every time; only
the truth (one row per spot and frame) is written, as Parquet, to ``twin/laser/``.
"""
from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..foil import FoilPose, naca_section, parse_naca
from ..io import read_json, read_table, write_json, write_table
from ..optics import project_through_window
from .foilpose import true_foil_pose
from .imaging import lighting_field, ray_table, sensor_image
from ._timing import twin_time
from .cache import condition_window, is_current, mark_current, part_dir, twin_key, twin_rig

__all__ = ["LaserVideo", "LaserScene", "ensure_laser", "laser_scene", "foil_hit_map",
           "pointer_paths", "TRUTH_COLUMNS", "KIND_DOT", "KIND_REFLECTION", "KIND_GLINT"]

log = logging.getLogger(__name__)

KIND_DOT, KIND_REFLECTION, KIND_GLINT = "dot", "reflection", "glint"
TRUTH_COLUMNS = ["frame", "dot_id", "kind", "x_mm", "y_mm", "z_mm", "amplitude", "sigma_mm",
                 "visible_cam1", "visible_cam2", "x1_px", "y1_px", "x2_px", "y2_px"]

# physical constants of the twin's laser and surface (not in the paper; plausible values)
_SPOT_SIGMA_MM = 0.35          # 1/e^2 radius ~ 0.7 mm: a focused red pointer on a matte foil
_SPECKLE_CONTRAST = 0.6        # of the intensity at one supersample (before pixel integration)
_ALBEDO = 0.30                 # diffuse grey foil
_TUNNEL_DARK = 0.06            # what is seen past the section
_P_EMPTY = 0.03                # frames with the pointer off
_P_REFLECTION = 0.15           # frames with a reflected spot on the window
_P_GLINT = 0.12                # frames with a glint seen by one camera only
_REFLECTION_GAP_MM = 0.5       # the reflected spot sits this far below the window's water side
_CHORD_RANGE_C = (0.005, 0.93)
_SPAN_RANGE_MM = (-66.0, 66.0)


def _tag(name: str) -> int:
    return int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)


# --------------------------------------------------------------------------------------------
# Geometry: rays against the true foil
# --------------------------------------------------------------------------------------------

def foil_hit_map(origin, direction, pose: FoilPose, *, chord_mm: float = 200.0, t: float = 0.15,
                 n_bisect: int = 14, n_newton: int = 3, rows_per_block: int = 256):
    """Intersect rays with the upper (suction) surface of the foil at ``pose``.

    Each ray is taken to the body frame and the root of ``f(s) = z(s) - z_naca(x(s))`` is
    bracketed between the planes ``z_body = 1.2 t c`` (above the section) and ``z_body = 0`` (the
    chord plane), bisected, then polished by Newton steps kept inside the bracket. A ray that
    crosses the chord plane outside ``0 <= x <= chord`` misses the upper surface.

    Parameters
    ----------
    origin, direction : (rows, cols, 3) ndarray
        Water-side rays in the tunnel frame [mm] / [-] (e.g. a :class:`RayTable`).
    pose : FoilPose
        True pose of the foil.

    Returns
    -------
    hit_body : (rows, cols, 3) float32 ndarray
        Hit points in the body frame [mm] (NaN where the ray misses).
    cos_view : (rows, cols) float32 ndarray
        Cosine between the outward normal and the reversed ray (0 where it misses) [-].
    """
    R = pose.matrix
    off = pose.offset_mm
    h, w = origin.shape[:2]
    hit = np.full((h, w, 3), np.nan, np.float32)
    cosv = np.zeros((h, w), np.float32)
    z_top = 1.2 * t * chord_mm * 0.5 + 1.0
    a4 = -0.1036
    for r0 in range(0, h, rows_per_block):  # blocks of rows bound the memory, not a pixel loop
        o = (origin[r0:r0 + rows_per_block].reshape(-1, 3).astype(np.float64) - off) @ R
        d = direction[r0:r0 + rows_per_block].reshape(-1, 3).astype(np.float64) @ R
        dz = np.where(np.abs(d[:, 2]) < 1e-9, -1e-9, d[:, 2])
        s_lo = (z_top - o[:, 2]) / dz
        s_hi = (0.0 - o[:, 2]) / dz
        x_hi = o[:, 0] + s_hi * d[:, 0]
        ok = (x_hi >= 0.0) & (x_hi <= chord_mm) & (s_hi > 0)

        def f(s):
            x = np.clip(o[:, 0] + s * d[:, 0], 0.0, chord_mm)
            return o[:, 2] + s * d[:, 2] - naca_section(x / chord_mm, t=t, chord_mm=chord_mm)

        for _ in range(n_bisect):
            mid = 0.5 * (s_lo + s_hi)
            above = f(mid) > 0
            s_lo = np.where(above, mid, s_lo)
            s_hi = np.where(above, s_hi, mid)
        s = 0.5 * (s_lo + s_hi)
        for _ in range(n_newton):
            x = np.clip(o[:, 0] + s * d[:, 0], 1e-9, chord_mm)
            xc = x / chord_mm
            sq = np.sqrt(xc)
            slope = 5 * t * (0.5 * 0.2969 / sq - 0.1260 - 2 * 0.3516 * xc + 3 * 0.2843 * xc ** 2
                             + 4 * a4 * xc ** 3)  # d z_naca / d x (both in chord units)
            fp = d[:, 2] - slope * d[:, 0]
            step = f(s) / np.where(np.abs(fp) < 1e-12, 1e-12, fp)
            s = np.clip(s - step, s_lo, s_hi)
        p = o + s[:, None] * d
        xc = np.clip(p[:, 0] / chord_mm, 1e-9, 1.0)
        g = 5 * t * (0.5 * 0.2969 + np.sqrt(xc) * (-0.1260 + xc * (-2 * 0.3516 + xc * (
            3 * 0.2843 + xc * 4 * a4))))  # sqrt(x) * slope, finite at the LE
        n = np.stack([-g, np.zeros_like(g), np.sqrt(xc)], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        c = np.clip(-(n * d).sum(axis=1), 0.0, 1.0)
        p[~ok] = np.nan
        c[~ok] = 0.0
        rows = min(rows_per_block, h - r0)
        hit[r0:r0 + rows] = p.reshape(rows, w, 3)
        cosv[r0:r0 + rows] = c.reshape(rows, w)
    return hit, cosv


# --------------------------------------------------------------------------------------------
# The pointer paths (the truth)
# --------------------------------------------------------------------------------------------

def _smooth_triangle(phase, sharp=0.97):
    """Triangle wave in [0, 1] with rounded turning points (a hand sweeping back and forth)."""
    return 0.5 + np.arcsin(sharp * np.sin(2 * np.pi * phase)) / (2 * np.arcsin(sharp))


def pointer_paths(n_frames: int, n_dots: int, *, rng: np.random.Generator,
                  chord_range_c=_CHORD_RANGE_C, span_range_mm=_SPAN_RANGE_MM):
    """Smooth random sweeps of ``n_dots`` laser dots over the foil, one position per frame.

    Each dot follows a rounded triangle wave in chord and in span with random incommensurate
    frequencies (more cycles for longer videos, so that the speed stays a few mm per frame at
    paper length) plus a slow wobble, which covers the visible surface uniformly.

    Returns
    -------
    x_c, y_mm : (n_frames, n_dots) ndarrays
        Chord fraction [-] and body spanwise coordinate [mm].
    """
    tt = np.arange(n_frames)[:, None] / max(n_frames, 1)
    scale = max(1.0, n_frames / 400.0)
    fx = rng.uniform(1.6, 3.4, n_dots) * scale
    fy = rng.uniform(2.3, 4.7, n_dots) * scale
    px, py, pw = rng.uniform(0, 1, (3, n_dots))
    fw = rng.uniform(0.5, 1.5, n_dots)
    u = _smooth_triangle(fx * tt + px + 0.03 * np.sin(2 * np.pi * (fw * tt + pw)))
    v = _smooth_triangle(fy * tt + py + 0.03 * np.cos(2 * np.pi * (fw * tt + pw)))
    x_c = chord_range_c[0] + (chord_range_c[1] - chord_range_c[0]) * u
    y = span_range_mm[0] + (span_range_mm[1] - span_range_mm[0]) * v
    return x_c, y


def _surface_body(x_c, y_mm, chord_mm, t):
    x_c = np.asarray(x_c, float).ravel()
    return np.column_stack([x_c * chord_mm, np.asarray(y_mm, float).ravel(),
                            naca_section(x_c, t=t, chord_mm=chord_mm)])


def _surface_normal_body(x_c, t):
    xc = np.clip(np.asarray(x_c, float), 1e-9, 1.0)
    g = 5 * t * (0.5 * 0.2969 + np.sqrt(xc) * (-0.1260 + xc * (-2 * 0.3516 + xc * (
        3 * 0.2843 + xc * 4 * -0.1036))))
    n = np.stack([-g, np.zeros_like(g), np.sqrt(xc)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


# --------------------------------------------------------------------------------------------
# The scene (cached per process)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LaserScene:
    """What every frame of the laser video shares: hit maps, backgrounds, glare, the truth."""

    key: str
    cameras: tuple          # true cameras (cam1, cam2)
    window: object          # the vacuum window (or None)
    pose: FoilPose          # true foil pose (tunnel frame)
    ss: int
    hits: tuple             # per camera (rows*ss, cols*ss, 3) float32 body hit points (NaN: miss)
    backgrounds: tuple      # per camera (rows, cols) float32 radiance at sensor resolution
    lighting: tuple         # per camera (rows, cols) float32 lighting field
    truth: pd.DataFrame
    seed: int
    chord_mm: float
    t: float


_SCENES: dict = {}


def _background(hit, cosv, ss, rng, chord_mm):
    """Diffuse grey foil (Lambert, faint machining texture), dark tunnel behind, box-averaged."""
    miss = ~np.isfinite(hit[..., 0])
    x = np.nan_to_num(hit[..., 0])
    y = np.nan_to_num(hit[..., 1])
    k1, k2 = rng.uniform(0.25, 0.45, 2)
    p1, p2 = rng.uniform(0, 2 * np.pi, 2)
    texture = (1.0 + 0.04 * np.sin(k1 * x + p1) * np.cos(0.07 * y + p2)
               + 0.03 * np.sin(k2 * (x + 0.5 * y) + p2))
    rad = _ALBEDO * (0.55 + 0.45 * cosv) * texture
    rad = np.where(miss, _TUNNEL_DARK, rad).astype(np.float32)
    h, w = rad.shape[0] // ss, rad.shape[1] // ss
    return rad.reshape(h, ss, w, ss).mean(axis=(1, 3))


def _glare(image_size, rng):
    """A bright elongated streak fixed in the image (glare of the strobe on the window)."""
    w, h = image_size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    c = np.array([rng.uniform(0.15, 0.85) * w, rng.uniform(0.15, 0.85) * h])
    ang = rng.uniform(-0.6, 0.6)
    u = np.array([np.cos(ang), np.sin(ang)])
    half = 0.12 * w
    dx, dy = xx - c[0], yy - c[1]
    along = dx * u[0] + dy * u[1]
    across = -dx * u[1] + dy * u[0]
    prof = np.exp(-0.5 * (across / 1.3) ** 2) * np.clip(1.0 - (np.abs(along) / half) ** 4, 0, 1)
    return (0.55 * prof).astype(np.float32)


@twin_time
def laser_scene(params) -> LaserScene:
    """Build (or reuse) the scene of the laser video for ``params`` (truth, hit maps, backgrounds)."""
    key = twin_key(params, "laser")
    if key in _SCENES:
        return _SCENES[key]
    rig = twin_rig(params)
    window = condition_window(params, rig)
    pose = true_foil_pose(params)
    chord, t = params.foil.chord_mm, parse_naca(params.foil.naca)[2]
    ss = params.twin.supersample
    rng_bg = np.random.default_rng([params.seed, _tag("laser-background")])
    cams = (rig.cam1, rig.cam2)
    hits, bgs, lights = [], [], []
    for cam in cams:
        table = ray_table(cam, window, ss=ss)
        hit, cosv = foil_hit_map(table.origin, table.direction, pose, chord_mm=chord, t=t)
        bg = _background(hit, cosv, ss, rng_bg, chord) + _glare(cam.image_size, rng_bg)
        hits.append(hit)
        bgs.append(bg)
        lights.append(lighting_field(cam.image_size, rng=rng_bg, strength=0.25))
    scene = LaserScene(key, cams, window, pose, ss, tuple(hits), tuple(bgs), tuple(lights),
                       pd.DataFrame(columns=TRUTH_COLUMNS), params.seed, chord, t)
    if len(_SCENES) > 2:
        _SCENES.pop(next(iter(_SCENES)))
    _SCENES[key] = scene
    return scene


def _visible(scene: LaserScene, k: int, pts_tunnel, px, *, tol_mm: float = 1.0):
    """In the image (2 px margin) and not occluded: the pixel's ray hits the foil at the point."""
    cam = scene.cameras[k]
    w, h = cam.image_size
    inside = ((px[:, 0] >= 2) & (px[:, 0] <= w - 3) & (px[:, 1] >= 2) & (px[:, 1] <= h - 3)
              & np.all(np.isfinite(px), axis=1))
    ss = scene.ss
    hit = scene.hits[k]
    col = np.clip(np.round((px[:, 0] + 0.5) * ss - 0.5).astype(int), 0, hit.shape[1] - 1)
    row = np.clip(np.round((px[:, 1] + 0.5) * ss - 0.5).astype(int), 0, hit.shape[0] - 1)
    body = scene.pose.to_body(pts_tunnel)
    d = np.linalg.norm(hit[row, col].astype(float) - body, axis=1)
    return inside & np.isfinite(d) & (d < tol_mm)


def _project(scene, k, pts):
    return project_through_window(pts, scene.cameras[k], scene.window)


def make_truth(params, scene: LaserScene) -> pd.DataFrame:
    """The truth table: one row per spot (dot, reflection, glint) and frame."""
    tl = params.twin.laser
    rng = np.random.default_rng([params.seed, _tag("laser-truth")])
    n, K = tl.n_frames, tl.dots_per_frame
    chord, t = scene.chord_mm, scene.t
    x_c, y = pointer_paths(n, K, rng=rng)
    on = rng.random(n) >= _P_EMPTY
    if n >= 10 and on.all():  # always show the "pointer off" case in a real-length video
        on[rng.integers(n)] = False
    frames = np.repeat(np.arange(n), K)
    ids = np.tile(np.arange(K), n)
    keep = np.repeat(on, K)
    body = _surface_body(x_c.ravel(), y.ravel(), chord, t)
    amp = rng.uniform(0.45, 0.8, n * K)
    rows = [pd.DataFrame({"frame": frames, "dot_id": ids, "kind": KIND_DOT,
                          "bx": body[:, 0], "by": body[:, 1], "bz": body[:, 2],
                          "amplitude": amp, "sigma_mm": _SPOT_SIGMA_MM})[keep]]
    # reflections: the beam (from a pointer up-stream and to the side) reflected specularly by
    # the foil onto the window's underside
    refl_frames = np.nonzero(on & (rng.random(n) < _P_REFLECTION))[0]
    if len(refl_frames):
        which = rng.integers(0, K, len(refl_frames))
        idx = refl_frames * K + which
        b = np.array([0.35, 0.25, -1.0])
        b /= np.linalg.norm(b)
        nb = _surface_normal_body(x_c.ravel()[idx], t)
        r = b - 2 * (nb @ b)[:, None] * nb
        r[:, 2] = np.abs(r[:, 2])
        z_target = (scene.window.z_water_mm if scene.window is not None else 60.0) \
            - _REFLECTION_GAP_MM
        start = scene.pose.apply(body[idx])
        r_t = r @ scene.pose.matrix.T
        s = (z_target - start[:, 2]) / np.maximum(r_t[:, 2], 0.2)
        p = scene.pose.to_body(start + s[:, None] * r_t)
        rows.append(pd.DataFrame({"frame": refl_frames, "dot_id": 1000 + which,
                                  "kind": KIND_REFLECTION, "bx": p[:, 0], "by": p[:, 1],
                                  "bz": p[:, 2], "amplitude": rng.uniform(0.15, 0.3, len(idx)),
                                  "sigma_mm": 3.0 * _SPOT_SIGMA_MM}))
    # glints: specular spots on the foil seen by one camera only
    gl_frames = np.nonzero(rng.random(n) < _P_GLINT)[0]
    if len(gl_frames):
        gx = rng.uniform(0.05, 0.85, len(gl_frames))
        gy = rng.uniform(-45.0, 45.0, len(gl_frames))
        gb = _surface_body(gx, gy, chord, t)
        rows.append(pd.DataFrame({"frame": gl_frames, "dot_id": -1 - rng.integers(0, 2, len(gl_frames)),
                                  "kind": KIND_GLINT, "bx": gb[:, 0], "by": gb[:, 1],
                                  "bz": gb[:, 2], "amplitude": rng.uniform(0.4, 0.7, len(gl_frames)),
                                  "sigma_mm": 0.7 * _SPOT_SIGMA_MM}))
    df = pd.concat(rows, ignore_index=True)
    pts = scene.pose.apply(df[["bx", "by", "bz"]].to_numpy())
    df["x_mm"], df["y_mm"], df["z_mm"] = pts[:, 0], pts[:, 1], pts[:, 2]
    for k in (0, 1):
        px = _project(scene, k, pts)
        vis = _visible(scene, k, pts, px)
        refl = (df["kind"] == KIND_REFLECTION).to_numpy()
        w, h = scene.cameras[k].image_size
        vis[refl] = ((px[refl, 0] >= 2) & (px[refl, 0] <= w - 3) & (px[refl, 1] >= 2)
                     & (px[refl, 1] <= h - 3))
        glint = (df["kind"] == KIND_GLINT).to_numpy()
        # a glint's id -1 / -2 names the one camera that sees it
        vis[glint] &= (-1 - df["dot_id"].to_numpy()[glint]) == k
        df[f"x{k + 1}_px"], df[f"y{k + 1}_px"] = px[:, 0], px[:, 1]
        df[f"visible_cam{k + 1}"] = vis
    df = df.sort_values(["frame", "kind", "dot_id"], kind="stable").reset_index(drop=True)
    return df[TRUTH_COLUMNS + ["bx", "by", "bz"]]


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------

def _spot_patch(scene: LaserScene, k: int, row, rng):
    """Add one spot's contribution (box-averaged) into a sensor-resolution patch."""
    ss = scene.ss
    cam = scene.cameras[k]
    w, h = cam.image_size
    px = np.array([row.x1_px, row.y1_px]) if k == 0 else np.array([row.x2_px, row.y2_px])
    sigma = float(row.sigma_mm)
    # spot radius in pixels from the local scale (K / distance, refraction ~ +35 %)
    dist = np.linalg.norm(np.array([row.x_mm, row.y_mm, row.z_mm]) - cam.center)
    rad_px = int(np.ceil(4.0 * sigma * cam.K[0, 0] / dist * 1.5)) + 2
    c0, c1 = int(np.floor(px[0])) - rad_px, int(np.floor(px[0])) + rad_px + 1
    r0, r1 = int(np.floor(px[1])) - rad_px, int(np.floor(px[1])) + rad_px + 1
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, w), min(r1, h)
    if c1 <= c0 or r1 <= r0:
        return None
    center = np.array([row.bx, row.by, row.bz], np.float32)
    if row.kind == KIND_REFLECTION:  # not on the foil: a defocused spot in the image plane
        yy, xx = np.mgrid[r0 * ss:r1 * ss, c0 * ss:c1 * ss].astype(np.float32)
        xx, yy = (xx + 0.5) / ss - 0.5, (yy + 0.5) / ss - 0.5
        s_px = sigma * cam.K[0, 0] / dist * 1.3
        val = np.exp(-0.5 * ((xx - px[0]) ** 2 + (yy - px[1]) ** 2) / s_px ** 2)
    else:
        hit = scene.hits[k][r0 * ss:r1 * ss, c0 * ss:c1 * ss]
        d2 = np.sum((hit - center) ** 2, axis=-1)
        val = np.where(np.isfinite(d2), np.exp(-0.5 * np.nan_to_num(d2, nan=1e9) / sigma ** 2), 0.0)
    speckle = rng.exponential(1.0, val.shape)
    val = float(row.amplitude) * val * (1.0 - _SPECKLE_CONTRAST + _SPECKLE_CONTRAST * speckle)
    hh, ww = (r1 - r0), (c1 - c0)
    return (r0, r1, c0, c1), val.reshape(hh, ss, ww, ss).mean(axis=(1, 3)).astype(np.float32)


@twin_time
def render_frame(scene: LaserScene, k: int, i: int, truth_frame: pd.DataFrame) -> np.ndarray:
    """Frame ``i`` of camera ``k`` (0 or 1) as a uint8 image (deterministic)."""
    rng = np.random.default_rng([scene.seed, _tag("laser-frames"), k, i])
    rad = scene.backgrounds[k].copy()
    vis = truth_frame[truth_frame[f"visible_cam{k + 1}"].to_numpy()]
    for row in vis.itertuples(index=False):  # a few spots per frame
        out = _spot_patch(scene, k, row, rng)
        if out is not None:
            (r0, r1, c0, c1), patch = out
            rad[r0:r1, c0:c1] += patch
    return sensor_image(rad, 1, rng=rng, lighting=scene.lighting[k], blur_px=0.6)


class LaserVideo:
    """A lazy, deterministic laser-dot video of one twin camera (a frame source).

    ``len(video)`` frames; ``video[i]`` renders frame ``i`` (uint8, (rows, cols)); ``name(i)``
    labels it; ``chunks(size)`` streams (start, stack) blocks like :class:`cavilib.io.FrameSource`.
    """

    def __init__(self, params, cam_index: int, truth: pd.DataFrame):
        if cam_index not in (0, 1):
            raise ValueError("cam_index must be 0 (cam1) or 1 (cam2)")
        self._params = params
        self.cam_index = cam_index
        self.camera_name = f"cam{cam_index + 1}"
        self._n = int(params.twin.laser.n_frames)
        self._truth = truth
        self._by_frame = {f: g for f, g in truth.groupby("frame", sort=True)}
        self._empty = truth.iloc[0:0]
        self.spec = f"twin:laser/{self.camera_name}"

    @property
    def scene(self) -> LaserScene:
        return laser_scene(self._params)

    def __len__(self) -> int:
        return self._n

    def name(self, i: int) -> str:
        return f"{self.spec}[{i:05d}]"

    def __getitem__(self, i: int) -> np.ndarray:
        if not -self._n <= i < self._n:
            raise IndexError(i)
        i %= self._n
        return render_frame(self.scene, self.cam_index, i, self._by_frame.get(i, self._empty))

    def chunks(self, size: int = 64, *, start: int = 0, stop: int | None = None):
        """Yield (first index, (n, rows, cols) stack) blocks of consecutive frames."""
        from ..io import frame_chunks
        return frame_chunks(self, size, start=start, stop=stop)


@twin_time
def ensure_laser(params, twin_dir) -> dict:
    """The laser-dot twin of a condition: truth on disk, videos as lazy frame sources.

    Returns
    -------
    dict
        ``videos`` {"cam1": LaserVideo, "cam2": LaserVideo}, ``truth`` (path of truth.parquet),
        ``truth_json`` (true pose, rig, window), ``pose`` (the true FoilPose, tunnel frame).
    """
    folder = part_dir(params, twin_dir, "laser")
    key = twin_key(params, "laser")
    truth_path = folder / "truth.parquet"
    json_path = folder / "truth.json"
    pose = true_foil_pose(params)
    if is_current(folder, key) and truth_path.is_file():
        truth = read_table(truth_path)
    else:
        scene = laser_scene(params)
        truth = make_truth(params, scene)
        write_table(truth_path, truth)
        rig = twin_rig(params)
        window = condition_window(params, rig)
        write_json(json_path, {"pose": pose.to_dict(), "rig": rig.to_dict(),
                               "window_vacuum": None if window is None else window.to_dict(),
                               "n_frames": params.twin.laser.n_frames,
                               "dots_per_frame": params.twin.laser.dots_per_frame,
                               "chord_mm": params.foil.chord_mm, "naca": params.foil.naca,
                               "spot_sigma_mm": _SPOT_SIGMA_MM})
        mark_current(folder, key)
    videos = {f"cam{k + 1}": LaserVideo(params, k, truth) for k in (0, 1)}
    return {"videos": videos, "truth": truth_path, "truth_json": json_path, "pose": pose,
            "folder": Path(folder)}


def read_truth(twin_dir) -> tuple[pd.DataFrame, FoilPose]:
    """The laser truth table and the true pose written by :func:`ensure_laser`."""
    folder = Path(twin_dir) / "laser"
    meta = read_json(folder / "truth.json", what="laser twin truth")
    pose = FoilPose(meta["pose"]["offset_mm"], meta["pose"]["angles_deg"])
    return read_table(folder / "truth.parquet"), pose
