"""The foil surface: NACA geometry, laser-dot detection, pose fit and the measurement grid (§3.4, §3.5.1).

The hydrofoil is machined to a known NACA 4-digit section, but its supports strain under load, so its
pose in the tunnel is measured (§3.4, Fig. 6): laser dots are detected in both stereo cameras
(:func:`detect_dots`), paired by :mod:`cavilib.matching`, triangulated, and the rigid pose of the known
section is fitted to the cloud (:func:`fit_naca_pose`). The fitted surface is sampled into a grid whose
points carry the area elements of §3.5.1 (:func:`surface_grid`) used by the shape-by-silhouette.

Frames
------
* Body frame [mm]: leading edge at the origin, x along the chord, y spanwise, z towards the suction
  (upper) side, which faces the cameras. The nominal pose makes it the world frame.
* :class:`FoilPose` maps body points to world points: ``X = R(rx, ry, rz) @ x_body + offset``,
  i.e. small rotations about the leading edge, then a translation.
"""
from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.interpolate import LSQBivariateSpline
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from .errors import InputError

__all__ = [
    "parse_naca", "naca_half_thickness", "naca_section", "naca_arc_length_mm", "naca_x_c_of_arc",
    "FoilPose",
    "foil_surface_points", "foil_normal_distance", "detect_dots", "detect_dots_video",
    "fit_naca_pose", "SmoothSurface", "fit_smoothing_surface", "surface_grid",
    "smoothing_surface_grid", "grid_area_elements", "surface_rms_to_truth", "pose_error",
    "save_surface", "load_surface", "SURFACE_KEYS", "register_rigid", "nearest_rotation",
    "align_and_fit", "spline_surface_grid",
]

log = logging.getLogger(__name__)

_A = (0.2969, -0.1260, -0.3516, 0.2843)
_A4_CLOSED, _A4_OPEN = -0.1036, -0.1015
_MAD = 1.4826  # MAD -> standard deviation for Gaussian data

SURFACE_KEYS = ("points_mm", "area_mm2", "x_c", "grid_shape", "normals")


# --------------------------------------------------------------------------------------------
# NACA geometry
# --------------------------------------------------------------------------------------------

def _check_xc(x_c, name="x_c") -> np.ndarray:
    x = np.asarray(x_c, dtype=float)
    if not np.all(np.isfinite(x)) or np.any(x < 0) or np.any(x > 1):
        raise InputError(f"{name} must be chord fractions in [0, 1]; got values in "
                         f"[{np.nanmin(x) if x.size else 0}, {np.nanmax(x) if x.size else 0}]")
    return x


def _check_t(t):
    if not (0 < t < 1):
        raise InputError(f"thickness ratio t must be in (0, 1) (0.15 for NACA 0015), as a NACA "
                         f"4-digit code gives it; got {t}")


def parse_naca(code) -> tuple[float, float, float]:
    """The NACA 4-digit code, parsed once for every user (the foil fit, the twin, the panels).

    Parameters
    ----------
    code : str
        Four digits, e.g. ``"0015"`` or ``"NACA 2412"``.

    Returns
    -------
    (m, p, t) : maximum camber, its chordwise position and the maximum thickness, as chord
    fractions [-].

    Raises
    ------
    InputError
        Not four digits, thickness 00, or a camber without its position (or the reverse).

    Examples
    --------
    >>> parse_naca("0015")
    (0.0, 0.0, 0.15)
    >>> parse_naca("NACA 2412")
    (0.02, 0.4, 0.12)
    """
    digits = str(code).strip().upper().removeprefix("NACA").strip()
    if len(digits) != 4 or not digits.isdigit():
        raise InputError(f"naca code {code!r}: expected four digits such as '0015'")
    m, p, t = int(digits[0]) / 100.0, int(digits[1]) / 10.0, int(digits[2:]) / 100.0
    if t <= 0:
        raise InputError(f"naca code {code!r}: the thickness digits must be > 00")
    if (m > 0) != (p > 0):
        raise InputError(f"naca code {code!r}: camber and its position must both be zero or not")
    return m, p, t


def naca_half_thickness(x_c, t: float = 0.15, *, closed_te: bool = True):
    """NACA 4-digit half-thickness y_t / c at chord fractions ``x_c``.

    ``y_t = 5 t (0.2969 sqrt(x) - 0.1260 x - 0.3516 x^2 + 0.2843 x^3 + a4 x^4)``, with
    ``a4 = -0.1036`` (closed trailing edge) or ``-0.1015`` (the original, open one).

    Parameters
    ----------
    x_c : array_like
        Chord fractions in [0, 1] [-].
    t : float
        Maximum thickness / chord [-] (0.15 for NACA 0015).
    closed_te : bool
        Use the closed-trailing-edge coefficient.

    Returns
    -------
    ndarray
        Half-thickness / chord [-].

    Examples
    --------
    The maximum of NACA 0015 is 0.15 c in all (0.075 c a side) at x/c = 0.30:

    >>> import numpy as np
    >>> x = np.linspace(0.0, 1.0, 100001)
    >>> yt = naca_half_thickness(x, 0.15)
    >>> round(2 * float(yt.max()), 4), round(float(x[yt.argmax()]), 2)
    (0.15, 0.3)
    """
    x = _check_xc(x_c)
    _check_t(t)
    a4 = _A4_CLOSED if closed_te else _A4_OPEN
    return 5.0 * t * (_A[0] * np.sqrt(x) + x * (_A[1] + x * (_A[2] + x * (_A[3] + x * a4))))


def _sqrt_x_slope(x, t, a4):
    """sqrt(x) * d(y_t)/dx, finite at the leading edge [-]."""
    s = np.sqrt(x)
    return 5.0 * t * (0.5 * _A[0] + s * (_A[1] + x * (2 * _A[2] + x * (3 * _A[3] + x * 4 * a4))))


def naca_section(x_c, *, t: float = 0.15, chord_mm: float = 200.0, side: str = "upper",
                 closed_te: bool = True):
    """Surface height of a symmetric NACA 4-digit section [mm].

    Parameters
    ----------
    x_c : array_like
        Chord fractions in [0, 1] [-].
    t : float
        Thickness ratio [-].
    chord_mm : float
        Chord [mm].
    side : {"upper", "lower"}
        Suction side (+z, facing the cameras) or pressure side (-z).

    Returns
    -------
    ndarray
        z [mm] in the body frame.
    """
    if side not in ("upper", "lower"):
        raise InputError(f"naca_section: side must be 'upper' or 'lower', got {side!r}")
    sign = 1.0 if side == "upper" else -1.0
    return sign * chord_mm * naca_half_thickness(x_c, t, closed_te=closed_te)


#: nodes of the cosine-spaced polyline behind the arc length (within 1e-8 of the exact
#: integral over the chord, 4e-6 mm anywhere on a 200 mm chord)
_ARC_NODES = 6001


@lru_cache(maxsize=8)
def _arc_table(chord_mm: float, t: float, closed_te: bool):
    beta = np.linspace(0.0, np.pi, _ARC_NODES)
    x = 0.5 * (1.0 - np.cos(beta))
    z = naca_section(x, t=t, chord_mm=chord_mm, closed_te=closed_te)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x) * chord_mm, np.diff(z)))])
    for a in (x, s):
        a.setflags(write=False)
    return x, s


def naca_arc_length_mm(x0_c=0.0, x1_c=1.0, *, t: float = 0.15, chord_mm: float = 200.0,
                       closed_te: bool = True):
    """Arc length of the upper surface between two chord fractions [mm] (vectorised).

    From a cosine-spaced polyline of the section (dense at both ends), tabulated once per
    chord and thickness; chord fractions outside [0, 1] are clamped to the ends.

    Parameters
    ----------
    x0_c, x1_c : float or array_like
        Chord fractions [-] (broadcast together).
    t : float
        Thickness ratio [-] (:func:`parse_naca`).
    chord_mm : float
        Chord [mm].
    closed_te : bool
        Closed trailing edge.

    Returns
    -------
    float or ndarray
        Arc length from ``x0_c`` to ``x1_c`` [mm] (negative when x1_c < x0_c).

    Examples
    --------
    >>> round(float(naca_arc_length_mm(0.0, 1.0)), 4)       # NACA 0015, 200 mm chord
    205.7004
    """
    _check_t(t)
    x, s = _arc_table(float(chord_mm), float(t), bool(closed_te))
    return np.interp(np.asarray(x1_c, float), x, s) - np.interp(np.asarray(x0_c, float), x, s)


def naca_x_c_of_arc(s_mm, *, t: float = 0.15, chord_mm: float = 200.0, closed_te: bool = True):
    """Inverse of :func:`naca_arc_length_mm` from the leading edge: the chord fraction at arc
    length ``s_mm`` [mm] along the upper surface [-] (clamped to [0, 1])."""
    _check_t(t)
    x, s = _arc_table(float(chord_mm), float(t), bool(closed_te))
    return np.interp(np.asarray(s_mm, float), s, x)


# --------------------------------------------------------------------------------------------
# Pose
# --------------------------------------------------------------------------------------------

def _rot(rx_deg, ry_deg, rz_deg) -> np.ndarray:
    ax, ay, az = np.deg2rad([rx_deg, ry_deg, rz_deg])
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True)
class FoilPose:
    """Rigid pose of the foil: body -> world, ``X = R @ x + offset_mm``.

    Attributes
    ----------
    offset_mm : (3,) ndarray
        Position of the leading edge in the world [mm].
    angles_deg : (3,) ndarray
        Rotations (rx, ry, rz) about the world axes through the leading edge [deg], composed as
        ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``; ry > 0 pitches the trailing edge down (towards -z).
    """

    offset_mm: np.ndarray = (0.0, 0.0, 0.0)
    angles_deg: np.ndarray = (0.0, 0.0, 0.0)

    def __post_init__(self):
        o = np.asarray(self.offset_mm, dtype=float).reshape(-1)
        a = np.asarray(self.angles_deg, dtype=float).reshape(-1)
        if o.shape != (3,) or a.shape != (3,) or not (np.all(np.isfinite(o))
                                                      and np.all(np.isfinite(a))):
            raise InputError("FoilPose: offset_mm and angles_deg must be 3 finite numbers each")
        o.flags.writeable = False
        a.flags.writeable = False
        object.__setattr__(self, "offset_mm", o)
        object.__setattr__(self, "angles_deg", a)

    @property
    def matrix(self) -> np.ndarray:
        """Rotation body -> world (3, 3)."""
        return _rot(*self.angles_deg)

    @classmethod
    def from_matrix(cls, R, offset_mm) -> "FoilPose":
        """Pose from a rotation matrix (decomposed as Rz Ry Rx) and an offset [mm]."""
        R = np.asarray(R, dtype=float)
        ry = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
        rx = np.arctan2(R[2, 1], R[2, 2])
        rz = np.arctan2(R[1, 0], R[0, 0])
        return cls(offset_mm, np.rad2deg([rx, ry, rz]))

    def apply(self, points) -> np.ndarray:
        """Body points (N, 3) [mm] -> world points (N, 3) [mm]."""
        p = _as_points3(points, "points")
        return p @ self.matrix.T + self.offset_mm

    def to_body(self, points) -> np.ndarray:
        """World points (N, 3) [mm] -> body points (N, 3) [mm] (the inverse of :meth:`apply`)."""
        p = _as_points3(points, "points")
        return (p - self.offset_mm) @ self.matrix

    def inverse(self) -> "FoilPose":
        """The pose mapping world -> body."""
        R = self.matrix
        return FoilPose.from_matrix(R.T, -R.T @ self.offset_mm)

    @property
    def span_axis(self) -> np.ndarray:
        """Unit spanwise direction of the foil in the world [-]."""
        return self.matrix[:, 1]

    def to_dict(self) -> dict:
        return {"offset_mm": self.offset_mm.tolist(), "angles_deg": self.angles_deg.tolist()}

    def __eq__(self, other):
        return (isinstance(other, FoilPose) and np.array_equal(self.offset_mm, other.offset_mm)
                and np.array_equal(self.angles_deg, other.angles_deg))

    def __hash__(self):
        return hash((tuple(self.offset_mm), tuple(self.angles_deg)))


def _as_points3(points, name) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.size == 3:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name} must be an (N, 3) array of points [mm]; got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name} contains NaN or inf; drop failed triangulations first")
    return p


def foil_surface_points(x_c, y_mm, pose: FoilPose | None = None, *, t: float = 0.15,
                        chord_mm: float = 200.0, closed_te: bool = True) -> np.ndarray:
    """World points of the suction (upper, +z) side for a rigid pose.

    Parameters
    ----------
    x_c : array_like
        Chord fractions [-]; broadcast against ``y_mm``.
    y_mm : array_like
        Spanwise body coordinates [mm].
    pose : FoilPose or None
        None is the nominal pose.

    Returns
    -------
    (N, 3) ndarray of world points [mm], N the broadcast size.
    """
    x, y = np.broadcast_arrays(np.asarray(x_c, float), np.asarray(y_mm, float))
    x, y = x.ravel(), y.ravel()
    z = naca_section(x, t=t, chord_mm=chord_mm, closed_te=closed_te)
    body = np.column_stack([x * chord_mm, y, z])
    return (pose or FoilPose()).apply(body)


@lru_cache(maxsize=8)
def _upper_polyline(t: float, chord_mm: float, closed_te: bool, n: int = 6001):
    beta = np.linspace(0.0, np.pi, n)
    xc = 0.5 * (1.0 - np.cos(beta))  # cosine spacing: dense at both edges
    P = np.column_stack([xc * chord_mm, naca_section(xc, t=t, chord_mm=chord_mm,
                                                     closed_te=closed_te)])
    return P, cKDTree(P)


def _signed_distance_xz(q: np.ndarray, t, chord_mm, closed_te) -> np.ndarray:
    """Signed distance of body (x, z) points to the upper section (+ outside the foil) [mm]."""
    P, tree = _upper_polyline(float(t), float(chord_mm), bool(closed_te))
    _, k = tree.query(q)
    best_d = np.full(len(q), np.inf)
    best_s = np.zeros(len(q))
    for a_idx in (np.clip(k - 1, 0, len(P) - 2), np.clip(k, 0, len(P) - 2)):  # two segments
        a, b = P[a_idx], P[a_idx + 1]
        ab = b - a
        s = np.clip(np.sum((q - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        foot = a + s[:, None] * ab
        d = np.linalg.norm(q - foot, axis=1)
        side = np.sign(-(q[:, 0] - a[:, 0]) * ab[:, 1] + (q[:, 1] - a[:, 1]) * ab[:, 0])
        better = d < best_d
        best_d = np.where(better, d, best_d)
        best_s = np.where(better, side, best_s)
    return best_d * np.where(best_s == 0, 1.0, best_s)


def foil_normal_distance(points_mm, pose: FoilPose | None = None, *, t: float = 0.15,
                         chord_mm: float = 200.0, closed_te: bool = True) -> np.ndarray:
    """Signed normal distance of world points to the foil's upper surface [mm].

    Positive outside the foil (towards the cameras). Exact to ~1e-5 mm for points within a few
    millimetres of the surface (distance to a 6001-vertex cosine-spaced polyline of the section).

    Parameters
    ----------
    points_mm : (N, 3) array_like
        World points [mm].
    pose : FoilPose or None
        Pose of the foil (None: nominal).

    Returns
    -------
    (N,) ndarray [mm]
    """
    q = (pose or FoilPose()).to_body(points_mm)
    return _signed_distance_xz(q[:, [0, 2]], t, chord_mm, closed_te)


# --------------------------------------------------------------------------------------------
# Laser-dot detection
# --------------------------------------------------------------------------------------------

def _as_image(image, name="image") -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2 or a.size == 0:
        raise InputError(f"{name} must be a 2-D grey image (rows, cols); got shape {a.shape}. "
                         "Convert colour frames to grey (e.g. the red channel for a red laser)")
    return a.astype(np.float32)


def detect_dots(image, *, background=None, method: str = "tophat", tophat_px: int = 15,
                threshold: float | None = None, k_mad: float = 8.0, max_dots: int = 20,
                min_area_px: int = 2, max_area_px: int = 400,
                max_eccentricity: float = 0.9, centroid_level: float = 0.2) -> pd.DataFrame:
    """Detect bright laser dots and their sub-pixel centroids.

    1. Contrast enhancement: white top-hat (image minus its morphological opening by a disc of
       ``tophat_px``, which keeps bright features smaller than the disc) or subtraction of a
       median background image.
    2. Threshold at ``threshold`` or, by default, at the robust level ``median + k_mad * 1.4826 *
       MAD`` of the enhanced image (the standard deviation of the enhanced image if its MAD is 0).
    3. 8-connected components; keep compact spots: ``min_area_px <= area <= max_area_px`` and
       eccentricity ``sqrt(1 - l2 / l1) <= max_eccentricity`` from the weighted second moments
       (a glare streak has eccentricity near 1); then the ``max_dots`` brightest by peak.
    4. Centroid weighted by ``enhanced - level`` over the component, with the pedestal
       ``level = max(threshold, centroid_level * peak)``: weights vanish at the edge, so the
       centroid is insensitive to which boundary pixels pass the threshold and to the residual
       background texture (speckle) under the dot's tails.

    Parameters
    ----------
    image : (rows, cols) array_like
        Grey frame.
    background : (rows, cols) array_like, optional
        Median background frame for ``method="background"``.
    method : {"tophat", "background"}
    tophat_px : int
        Diameter of the top-hat disc [px]; larger than a dot, smaller than the glare blobs.
    threshold : float, optional
        Absolute threshold on the enhanced image [grey levels].
    k_mad : float
        Robust threshold multiplier [-].
    max_dots : int
        Keep at most this many dots (brightest first).
    min_area_px, max_area_px : int
        Accepted component areas [px].
    max_eccentricity : float
        Reject components more elongated than this [-].
    centroid_level : float
        Pedestal of the centroid weights as a fraction of the dot's peak [-].

    Returns
    -------
    DataFrame
        Columns ``x_px``, ``y_px`` (col, row centroid [px]), ``peak`` (maximum enhanced value),
        ``area_px`` [px], ``eccentricity`` [-], sorted by decreasing ``peak``.
    """
    img = _as_image(image)
    if method == "tophat":
        if int(tophat_px) < 3:
            raise InputError(f"detect_dots: tophat_px must be >= 3 px, got {tophat_px}")
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(tophat_px), int(tophat_px)))
        enh = cv2.morphologyEx(img, cv2.MORPH_TOPHAT, ker)
    elif method == "background":
        if background is None:
            raise InputError("detect_dots: method='background' needs background= (e.g. the "
                             "median of the video's frames)")
        bg = _as_image(background, "background")
        if bg.shape != img.shape:
            raise InputError(f"detect_dots: background shape {bg.shape} != image shape {img.shape}")
        enh = np.maximum(img - bg, 0.0)
    else:
        raise InputError(f"detect_dots: method must be 'tophat' or 'background', got {method!r}")

    if threshold is None:
        med = float(np.median(enh))
        sigma = _MAD * float(np.median(np.abs(enh - med)))
        if sigma <= 0:
            sigma = float(enh.std())
        thr = med + k_mad * sigma
    else:
        thr = float(threshold)
    cols = ["x_px", "y_px", "peak", "area_px", "eccentricity"]
    mask = (enh > thr).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return pd.DataFrame({c: np.zeros(0) for c in cols})

    rr, cc = np.nonzero(mask)
    lab = labels[rr, cc]
    val = enh[rr, cc].astype(float)
    peak = np.zeros(n)
    np.maximum.at(peak, lab, val)
    level = np.maximum(thr, float(centroid_level) * peak)
    w = np.maximum(val - level[lab], 0.0)
    W = np.bincount(lab, w, minlength=n)
    W[0] = 1.0
    cx = np.bincount(lab, w * cc, minlength=n) / W
    cy = np.bincount(lab, w * rr, minlength=n) / W
    dx, dy = cc - cx[lab], rr - cy[lab]
    mxx = np.bincount(lab, w * dx * dx, minlength=n) / W
    myy = np.bincount(lab, w * dy * dy, minlength=n) / W
    mxy = np.bincount(lab, w * dx * dy, minlength=n) / W
    half_tr = 0.5 * (mxx + myy)
    root = np.sqrt(np.maximum(0.25 * (mxx - myy) ** 2 + mxy ** 2, 0.0))
    l1, l2 = half_tr + root, np.maximum(half_tr - root, 0.0)
    ecc = np.sqrt(np.clip(1.0 - np.divide(l2, l1, out=np.ones_like(l1), where=l1 > 0), 0, 1))
    area = stats[:, cv2.CC_STAT_AREA]

    keep = np.arange(n) > 0
    keep &= (area >= min_area_px) & (area <= max_area_px) & (ecc <= max_eccentricity)
    idx = np.nonzero(keep)[0]
    idx = idx[np.argsort(-peak[idx], kind="stable")][: int(max_dots)]
    return pd.DataFrame({"x_px": cx[idx], "y_px": cy[idx], "peak": peak[idx],
                         "area_px": area[idx].astype(int), "eccentricity": ecc[idx]})


def detect_dots_video(frames, **kwargs) -> pd.DataFrame:
    """Run :func:`detect_dots` over an iterable of frames.

    Parameters
    ----------
    frames : iterable of (rows, cols) arrays
        Frames in order (a generator streams a long video without loading it).
    **kwargs
        Options of :func:`detect_dots`.

    Returns
    -------
    DataFrame
        The columns of :func:`detect_dots` plus ``frame`` (0-based index in the iterable).
        ``df.attrs["n_frames"]`` and ``df.attrs["n_frames_without_dots"]`` count the frames and
        those in which no dot was found.
    """
    parts, n_frames, n_empty = [], 0, 0
    for k, frame in enumerate(frames):  # per-frame work, independent: fine in a pool
        d = detect_dots(frame, **kwargs)
        n_frames += 1
        if len(d) == 0:
            n_empty += 1
            continue
        parts.append(d.assign(frame=k))
    if parts:
        out = pd.concat(parts, ignore_index=True)
    else:
        out = pd.DataFrame({c: np.zeros(0) for c in
                            ["x_px", "y_px", "peak", "area_px", "eccentricity"]}).assign(
            frame=np.zeros(0, int))
    out = out[["frame", "x_px", "y_px", "peak", "area_px", "eccentricity"]]
    out.attrs["n_frames"] = n_frames
    out.attrs["n_frames_without_dots"] = n_empty
    if n_empty:
        log.info("detect_dots_video: no dot in %d of %d frames", n_empty, n_frames)
    return out


# --------------------------------------------------------------------------------------------
# Surface fits
# --------------------------------------------------------------------------------------------

def _pose_from_params(p, dof):
    if dof == 3:
        return FoilPose((p[0], 0.0, p[1]), (0.0, p[2], 0.0))
    return FoilPose((p[0], 0.0, p[1]), (p[2], p[3], p[4]))


def _robust_sigma(r, floor):
    med = np.median(r)
    return med, max(_MAD * float(np.median(np.abs(r - med))), floor)


def fit_naca_pose(points_mm, *, t: float = 0.15, chord_mm: float = 200.0, robust: bool = True,
                  dof: int = 5, closed_te: bool = True, initial: FoilPose | None = None,
                  outlier_k: float = 3.5, sigma_floor_mm: float = 0.005,
                  loss_scale_mm: float = 0.1, max_rounds: int = 4):
    """Fit the rigid pose of the known NACA upper surface to triangulated points.

    Why a rigid fit: the foil is machined, so its shape is known and only its pose is uncertain
    (strain of the supports, §3.4). Fitting the pose smooths the noisy cloud with five or three
    parameters: it cannot overfit the noise and it extrapolates correctly where dots are sparse.
    When the shape is *not* known (a deformed or unknown body), use :func:`fit_smoothing_surface`.

    The residual is the signed normal distance to the section (:func:`foil_normal_distance`),
    minimised by ``scipy.optimize.least_squares``. The section is invariant along the span, so a
    spanwise translation is unobservable and is fixed to zero (``offset_mm[1] = 0``).

    Robust procedure (``robust=True``):

    1. a first fit from ``initial`` with the ``soft_l1`` loss, scale ``loss_scale_mm``;
    2. MAD rejection: points with ``|r - median(r)| > outlier_k * sigma`` are outliers, with
       ``sigma = max(1.4826 * MAD(r), sigma_floor_mm)`` (3.5 sigma keeps 99.95 % of Gaussian
       noise);
    3. refit on the inliers with ``soft_l1`` scaled to ``2 sigma``; repeat 2-3 until the inlier
       set stops changing (at most ``max_rounds``).

    Parameters
    ----------
    points_mm : (N, 3) array_like
        Triangulated world points on the upper surface [mm].
    t, chord_mm, closed_te
        The section (thickness ratio [-], chord [mm]).
    robust : bool
        Robust loss and MAD outlier rejection; False is a plain least-squares fit of all points.
    dof : {5, 3}
        5: offsets x, z and rotations rx, ry, rz; 3: offsets x, z and pitch ry (a 2-D fit).
    initial : FoilPose, optional
        Starting pose (default nominal); the spanwise offset is ignored.

    Returns
    -------
    pose : FoilPose
    residuals_mm : (N,) ndarray
        Signed normal distance of every input point (outliers included) to the fitted
        surface [mm].
    """
    p = _as_points3(points_mm, "points_mm")
    if dof not in (3, 5):
        raise InputError(f"fit_naca_pose: dof must be 5 or 3, got {dof}")
    n_min = max(10, 3 * dof)
    if len(p) < n_min:
        raise InputError(f"fit_naca_pose: {len(p)} points; a {dof}-parameter pose fit needs at "
                         f"least {n_min}. Collect more laser-dot matches")
    init = initial or FoilPose()
    x0 = (np.r_[init.offset_mm[[0, 2]], init.angles_deg[1]] if dof == 3
          else np.r_[init.offset_mm[[0, 2]], init.angles_deg])

    def resid(params, pts):
        return foil_normal_distance(pts, _pose_from_params(params, dof), t=t,
                                    chord_mm=chord_mm, closed_te=closed_te)

    def solve(x_start, pts, loss, scale):
        return least_squares(resid, x_start, args=(pts,), loss=loss, f_scale=scale,
                             x_scale="jac", method="trf", xtol=1e-12, ftol=1e-12,
                             gtol=1e-12).x

    if not robust:
        x = solve(x0, p, "linear", 1.0)
    else:
        x = solve(x0, p, "soft_l1", loss_scale_mm)
        inl = np.ones(len(p), bool)
        for _ in range(max_rounds):
            r = resid(x, p)
            med, sig = _robust_sigma(r[inl], sigma_floor_mm)
            new = np.abs(r - med) <= outlier_k * sig
            if new.sum() < n_min:
                raise InputError(f"fit_naca_pose: only {int(new.sum())} points survive outlier "
                                 "rejection; the cloud does not look like the foil surface")
            changed = not np.array_equal(new, inl)
            inl = new
            x = solve(x, p[inl], "soft_l1", 2.0 * sig)
            if not changed:
                break
    pose = _pose_from_params(x, dof)
    return pose, resid(x, p)


@dataclass(frozen=True)
class SmoothSurface:
    """A smoothing-spline surface z(x, y) in world coordinates [mm].

    Attributes
    ----------
    spline : scipy.interpolate.LSQBivariateSpline
    x_range_mm, y_range_mm : tuple of float
        Extent of the data [mm]; evaluation outside it is extrapolation.
    inliers : (N,) ndarray of bool
        Points kept by the outlier rejection.
    """

    spline: object
    x_range_mm: tuple
    y_range_mm: tuple
    inliers: np.ndarray

    def z(self, x_mm, y_mm) -> np.ndarray:
        """Height z [mm] at world (x, y) [mm] (broadcast, pointwise)."""
        x, y = np.broadcast_arrays(np.asarray(x_mm, float), np.asarray(y_mm, float))
        return self.spline.ev(x.ravel(), y.ravel()).reshape(x.shape)

    def gradient(self, x_mm, y_mm):
        """(dz/dx, dz/dy) [-] at world (x, y) [mm]."""
        x, y = np.broadcast_arrays(np.asarray(x_mm, float), np.asarray(y_mm, float))
        gx = self.spline.ev(x.ravel(), y.ravel(), dx=1).reshape(x.shape)
        gy = self.spline.ev(x.ravel(), y.ravel(), dy=1).reshape(x.shape)
        return gx, gy


def fit_smoothing_surface(points_mm, *, knot_spacing_mm=(20.0, 20.0), kx: int = 3, ky: int = 3,
                          robust: bool = True, outlier_k: float = 3.5,
                          sigma_floor_mm: float = 0.005, max_rounds: int = 3):
    """Fit a smoothing (regression) spline z(x, y) to a point cloud, for a surface of unknown shape.

    The alternative to :func:`fit_naca_pose` when the section is not known. A least-squares
    bicubic spline with interior knots every ``knot_spacing_mm`` (``LSQBivariateSpline``): the knot
    spacing sets the smoothing (fewer knots, smoother), deterministically and without the knot
    search of ``SmoothBivariateSpline``, which fails on dense noisy clouds. Being a height field,
    it cannot follow the vertical tangent at a leading edge; points there carry larger residuals
    than with the rigid fit, so fit the region away from the leading edge.

    Parameters
    ----------
    points_mm : (N, 3) array_like
        World points [mm].
    knot_spacing_mm : (float, float)
        Interior knot spacing along x and y [mm].
    kx, ky : int
        Spline degrees.
    robust : bool
        Reject points beyond ``outlier_k`` robust sigmas (``max(1.4826 MAD, sigma_floor_mm)``)
        of the previous fit and refit, until the inlier set is stable (``max_rounds``).

    Returns
    -------
    surface : SmoothSurface
    residuals_mm : (N,) ndarray
        ``z - surface.z(x, y)`` for every input point [mm] (vertical residuals).
    """
    p = _as_points3(points_mm, "points_mm")
    n_min = (kx + 1) * (ky + 1) + 1
    if len(p) < n_min:
        raise InputError(f"fit_smoothing_surface: {len(p)} points; a degree ({kx}, {ky}) spline "
                         f"needs at least {n_min}")
    sx, sy = (float(v) for v in knot_spacing_mm)
    if sx <= 0 or sy <= 0:
        raise InputError(f"fit_smoothing_surface: knot_spacing_mm must be > 0, got {knot_spacing_mm}")
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    tx = np.linspace(lo[0], hi[0], max(int(round((hi[0] - lo[0]) / sx)), 1) + 1)[1:-1]
    ty = np.linspace(lo[1], hi[1], max(int(round((hi[1] - lo[1]) / sy)), 1) + 1)[1:-1]
    bbox = [lo[0], hi[0], lo[1], hi[1]]

    def fit(mask):
        q = p[mask]
        try:
            return LSQBivariateSpline(q[:, 0], q[:, 1], q[:, 2], tx, ty, kx=kx, ky=ky, bbox=bbox)
        except ValueError as exc:
            raise InputError(f"fit_smoothing_surface: spline fit failed ({exc}); use a larger "
                             "knot_spacing_mm or more points") from exc

    inl = np.ones(len(p), bool)
    spl = fit(inl)
    if robust:
        for _ in range(max_rounds):
            r = p[:, 2] - spl.ev(p[:, 0], p[:, 1])
            med, sig = _robust_sigma(r[inl], sigma_floor_mm)
            new = np.abs(r - med) <= outlier_k * sig
            if new.sum() < n_min:
                raise InputError("fit_smoothing_surface: too few points survive outlier "
                                 "rejection")
            changed = not np.array_equal(new, inl)
            inl = new
            spl = fit(inl)
            if not changed:
                break
    surf = SmoothSurface(spl, (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])), inl)
    return surf, p[:, 2] - spl.ev(p[:, 0], p[:, 1])


# --------------------------------------------------------------------------------------------
# Surface grid with area elements (§3.5.1)
# --------------------------------------------------------------------------------------------

def _half_lengths(P: np.ndarray, axis: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(P, axis=axis), axis=-1)
    first = np.take(seg, [0], axis=axis)
    last = np.take(seg, [-1], axis=axis)
    inner = np.take(seg, range(seg.shape[axis] - 1), axis=axis) + np.take(
        seg, range(1, seg.shape[axis]), axis=axis)
    return 0.5 * np.concatenate([first, inner, last], axis=axis)


def grid_area_elements(grid_points_mm) -> np.ndarray:
    """Area elements of a structured surface grid (§3.5.1) [mm2].

    Each point's element is the product of the half-distances, measured on the 3-D surface, to
    its neighbours along the two grid directions, ``(|P[i+1] - P[i]| + |P[i] - P[i-1]|) / 2``;
    an edge point uses its one neighbour (``|P[1] - P[0]| / 2``). Along each grid line the
    half-lengths add up to the polyline length, so the elements sum to the patch area for an
    orthogonal grid.

    Parameters
    ----------
    grid_points_mm : (ny, nx, 3) array_like
        Grid points [mm], x (chordwise) along the second axis.

    Returns
    -------
    (ny, nx) ndarray [mm2]
    """
    P = np.asarray(grid_points_mm, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] < 2 or P.shape[1] < 2:
        raise InputError(f"grid_area_elements: need an (ny, nx, 3) grid with ny, nx >= 2; got "
                         f"shape {P.shape}")
    return _half_lengths(P, 1) * _half_lengths(P, 0)


def _axis_samples(lo, hi, step, name):
    if not (hi > lo) or step <= 0:
        raise InputError(f"surface_grid: {name} must be increasing with a positive step; got "
                         f"({lo}, {hi}) step {step}")
    n = int(round((hi - lo) / step)) + 1
    return np.linspace(lo, hi, max(n, 2))


def _grid_dict(P, normals, x_c):
    ny, nx = P.shape[:2]
    return {"points_mm": P.reshape(-1, 3), "area_mm2": grid_area_elements(P).ravel(),
            "x_c": np.asarray(x_c, float).ravel(), "grid_shape": (ny, nx),
            "normals": normals.reshape(-1, 3)}


def surface_grid(pose: FoilPose | None = None, *, x_range_c=(0.0, 1.0), y_range_mm=(-40.0, 40.0),
                 dx_mm: float = 0.2, dy_mm: float = 0.2, t: float = 0.15,
                 chord_mm: float = 200.0, closed_te: bool = True) -> dict:
    """Sample the fitted foil surface into the measurement grid of the shape-by-silhouette.

    Parameters
    ----------
    pose : FoilPose or None
        Measured pose (None: nominal).
    x_range_c : (float, float)
        Chordwise extent as chord fractions from the (measured) leading edge [-].
    y_range_mm : (float, float)
        Spanwise extent in the body frame [mm].
    dx_mm, dy_mm : float
        Grid steps along the chord line and the span [mm] (adjusted to fit the range exactly).
    t, chord_mm, closed_te
        The section.

    Returns
    -------
    dict
        ``points_mm`` (N, 3) world points [mm]; ``area_mm2`` (N,) area elements (§3.5.1,
        :func:`grid_area_elements`) [mm2]; ``x_c`` (N,) distance from the measured leading edge
        along the chord line / chord [-]; ``grid_shape`` (ny, nx); ``normals`` (N, 3) outward unit
        normals; ``pose`` the pose. Points are ordered row-major (span index, chord index).
    """
    x0, x1 = (float(v) for v in x_range_c)
    _check_xc([x0, x1], "x_range_c")
    _check_t(t)
    xc = _axis_samples(x0, x1, dx_mm / chord_mm, "x_range_c")
    y = _axis_samples(float(y_range_mm[0]), float(y_range_mm[1]), dy_mm, "y_range_mm")
    X, Y = np.meshgrid(xc, y)  # (ny, nx)
    Z = naca_section(X, t=t, chord_mm=chord_mm, closed_te=closed_te)
    pose = pose or FoilPose()
    R = pose.matrix
    body = np.stack([X * chord_mm, Y, Z], axis=-1)
    P = body @ R.T + pose.offset_mm
    a4 = _A4_CLOSED if closed_te else _A4_OPEN
    g = _sqrt_x_slope(X, t, a4)  # normal ~ (-y_t', 0, 1) * sqrt(x), finite at the LE
    nb = np.stack([-g, np.zeros_like(g), np.sqrt(X)], axis=-1)
    nb /= np.linalg.norm(nb, axis=-1, keepdims=True)
    out = _grid_dict(P, nb @ R.T, X)
    out["pose"] = pose
    return out


def smoothing_surface_grid(surface: SmoothSurface, *, x_le_mm: float, chord_mm: float = 200.0,
                           x_range_mm=None, y_range_mm=None, dx_mm: float = 0.2,
                           dy_mm: float = 0.2) -> dict:
    """The grid of :func:`surface_grid` for a :class:`SmoothSurface` (unknown shape).

    Parameters
    ----------
    surface : SmoothSurface
    x_le_mm : float
        World x of the leading edge [mm], for ``x_c = (x - x_le_mm) / chord_mm``.
    x_range_mm, y_range_mm : (float, float), optional
        World extent [mm]; default the extent of the fitted data.

    Returns
    -------
    dict with the keys of :func:`surface_grid` (without ``pose``).
    """
    xr = surface.x_range_mm if x_range_mm is None else x_range_mm
    yr = surface.y_range_mm if y_range_mm is None else y_range_mm
    x = _axis_samples(float(xr[0]), float(xr[1]), dx_mm, "x_range_mm")
    y = _axis_samples(float(yr[0]), float(yr[1]), dy_mm, "y_range_mm")
    X, Y = np.meshgrid(x, y)
    Z = surface.z(X, Y)
    gx, gy = surface.gradient(X, Y)
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return _grid_dict(np.stack([X, Y, Z], axis=-1), n, (X - x_le_mm) / chord_mm)


def surface_rms_to_truth(grid_points, true_pose: FoilPose, *, t: float = 0.15,
                         chord_mm: float = 200.0, closed_te: bool = True) -> float:
    """RMS normal distance of surface points to the true foil surface [mm]."""
    d = foil_normal_distance(grid_points, true_pose, t=t, chord_mm=chord_mm, closed_te=closed_te)
    return float(np.sqrt(np.mean(d ** 2)))


def pose_error(fitted: FoilPose, true: FoilPose, *, ignore_span: bool = True) -> dict:
    """Offset and rotation error of a fitted pose.

    Parameters
    ----------
    fitted, true : FoilPose
    ignore_span : bool
        Drop the component of the offset error along the true span axis, which a surface fit
        cannot observe (the section is extruded along the span).

    Returns
    -------
    dict
        ``offset_mm``: norm of the offset error [mm]; ``angle_deg``: angle of the rotation
        ``R_fit R_true^T`` [deg].
    """
    d = fitted.offset_mm - true.offset_mm
    if ignore_span:
        a = true.span_axis
        d = d - (d @ a) * a
    Rd = fitted.matrix @ true.matrix.T
    ang = np.degrees(np.arccos(np.clip((np.trace(Rd) - 1.0) / 2.0, -1.0, 1.0)))
    return {"offset_mm": float(np.linalg.norm(d)), "angle_deg": float(ang)}


# --------------------------------------------------------------------------------------------
# foil_surface.npz
# --------------------------------------------------------------------------------------------

def save_surface(path, grid: dict, *, provenance: dict) -> Path:
    """Write a surface grid to ``foil_surface.npz`` atomically.

    Parameters
    ----------
    path : str or Path
        Target file (conventionally ``runs/<condition>/data/foil_surface.npz``).
    grid : dict
        As returned by :func:`surface_grid` (keys ``points_mm``, ``area_mm2``, ``x_c``,
        ``grid_shape``, ``normals``; an optional ``pose`` is stored as ``pose_offset_mm`` and
        ``pose_angles_deg``).
    provenance : dict
        JSON-serialisable record (params hash, versions, seed, inputs), stored as a JSON string.

    Returns
    -------
    Path
    """
    path = Path(path)
    missing = [k for k in SURFACE_KEYS if k not in grid]
    if missing:
        raise InputError(f"save_surface: grid lacks key {missing[0]!r}; pass the dict from "
                         "surface_grid")
    try:
        prov = json.dumps(provenance, sort_keys=True, default=str)
    except (TypeError, ValueError) as exc:
        raise InputError(f"save_surface: provenance is not JSON-serialisable: {exc}") from exc
    arrays = {"points_mm": np.asarray(grid["points_mm"], float),
              "area_mm2": np.asarray(grid["area_mm2"], float),
              "x_c": np.asarray(grid["x_c"], float),
              "grid_shape": np.asarray(grid["grid_shape"], np.int64),
              "normals": np.asarray(grid["normals"], float),
              "provenance": np.array(prov)}
    if isinstance(grid.get("pose"), FoilPose):
        arrays["pose_offset_mm"] = grid["pose"].offset_mm
        arrays["pose_angles_deg"] = grid["pose"].angles_deg
    _validate_surface(arrays, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        from .io import shareable
        shareable(tmp)  # mkstemp makes 0600 files: give the umask's permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _validate_surface(d, path):
    for k in SURFACE_KEYS:
        if k not in d:
            raise InputError(f"{path}: key {k!r} is missing; regenerate the file with "
                             "cavilib.foil.save_surface")
    pts = np.asarray(d["points_mm"])
    n = len(pts)
    shape = tuple(int(v) for v in np.asarray(d["grid_shape"]).ravel())
    checks = [("points_mm", pts.shape == (n, 3)),
              ("area_mm2", np.asarray(d["area_mm2"]).shape == (n,)),
              ("x_c", np.asarray(d["x_c"]).shape == (n,)),
              ("normals", np.asarray(d["normals"]).shape == (n, 3)),
              ("grid_shape", len(shape) == 2 and shape[0] * shape[1] == n)]
    for key, ok in checks:
        if not ok:
            raise InputError(f"{path}: key {key!r} has the wrong shape for {n} points "
                             f"(grid_shape {shape}); regenerate the file")
    if np.any(np.asarray(d["area_mm2"]) < 0) or not np.all(np.isfinite(pts)):
        raise InputError(f"{path}: negative area elements or non-finite points")


def load_surface(path) -> dict:
    """Read and validate a ``foil_surface.npz`` written by :func:`save_surface`.

    Returns
    -------
    dict
        ``points_mm``, ``area_mm2``, ``x_c``, ``grid_shape`` (tuple), ``normals``, ``provenance``
        (dict), and ``pose`` (FoilPose) if it was stored.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such surface file; run the foil notebook (03) first")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc}); regenerate it") from exc
    _validate_surface(d, path)
    out = {k: d[k] for k in SURFACE_KEYS}
    out["grid_shape"] = tuple(int(v) for v in d["grid_shape"].ravel())
    try:
        out["provenance"] = json.loads(str(d["provenance"])) if "provenance" in d else {}
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: key 'provenance' is not valid JSON ({exc})") from exc
    if "pose_offset_mm" in d and "pose_angles_deg" in d:
        out["pose"] = FoilPose(d["pose_offset_mm"], d["pose_angles_deg"])
    return out


# --------------------------------------------------------------------------------------------
# Rigid registration and the fit of a cloud in an arbitrary frame (the calibrated frame)
# --------------------------------------------------------------------------------------------

def register_rigid(a, b):
    """The rigid motion best mapping points ``a`` onto ``b`` (Kabsch, least squares).

    Parameters
    ----------
    a, b : (N, 3) ndarray
        Corresponding points [mm], N >= 3 not collinear.

    Returns
    -------
    R : (3, 3) ndarray
        Proper rotation.
    t : (3,) ndarray
        Translation [mm]: ``R @ a_i + t`` is nearest ``b_i``.
    rms : float
        RMS distance |R a + t - b| [mm].

    Examples
    --------
    >>> import numpy as np
    >>> a = np.array([[0., 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    >>> Rz = np.array([[0., -1, 0], [1, 0, 0], [0, 0, 1]])       # 90 deg about z
    >>> R, t, rms = register_rigid(a, a @ Rz.T + [1.0, 2.0, 3.0])
    >>> bool(np.allclose(R, Rz)), np.round(t, 9).tolist(), rms < 1e-12
    (True, [1.0, 2.0, 3.0], True)
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape or len(a) < 3:
        raise InputError(f"register_rigid: `a` and `b` must be (N, 3) arrays of the same shape "
                         f"with N >= 3; got {a.shape} and {b.shape}")
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    t = cb - R @ ca
    rms = float(np.sqrt(np.mean(np.sum((a @ R.T + t - b) ** 2, axis=1))))
    return R, t, rms


def nearest_rotation(M) -> np.ndarray:
    """The proper rotation nearest a 3 x 3 matrix (Frobenius norm, by SVD)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, float))
    return U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def _coarse_le(q, chord_mm, t):
    """Score leading-edge positions of a cloud aligned to rough foil axes.

    For candidate LE positions u0 the residual ``w - naca(u - u0)`` is fitted by a line (height
    and pitch); returns (median |residual|, u0, z0, slope) of the best.
    """
    u, w = q[:, 0], q[:, 2]
    u0s = np.arange(u.min() - 25.0, u.min() + 25.0, 0.5)
    best = (np.inf, 0.0, 0.0, 0.0)
    for u0 in u0s:  # 100 candidates, each vectorised over the points
        x = (u - u0) / chord_mm
        ok = (x >= 0) & (x <= 1)
        if ok.sum() < 0.8 * len(u):
            continue
        r = w[ok] - naca_section(x[ok], t=t, chord_mm=chord_mm)
        A = np.column_stack([np.ones(ok.sum()), u[ok] - u0])
        coef, *_ = np.linalg.lstsq(A, r, rcond=None)
        score = float(np.median(np.abs(r - A @ coef)))
        if score < best[0]:
            best = (score, float(u0), float(coef[0]), float(coef[1]))
    return best


def align_and_fit(points, *, chord_mm: float = 200.0, t: float = 0.15, viewpoint=(0.0, 0.0, 0.0),
                  method: str = "naca_pose", outlier_k: float = 3.5):
    """Fit the foil to a cloud expressed in an arbitrary frame (the calibrated camera-1 frame).

    :func:`fit_naca_pose` expects the body frame to be roughly the world frame (it fixes the
    spanwise offset, which is unobservable, to zero). So the cloud is first brought to a rough
    foil frame: principal axes (the normal is the axis of least spread, oriented towards
    ``viewpoint``, the camera); the chordwise axis is whichever of the four in-plane directions
    best matches the NACA section (coarse search of the leading edge, the height and the pitch);
    the span origin is the middle of the cloud. The pose is then fitted there (5 dof, robust)
    and composed back into the input frame.

    Parameters
    ----------
    points : (N, 3) ndarray
        Triangulated surface points [mm], N >= 15.
    chord_mm : float
        Chord [mm].
    t : float
        Thickness ratio of the symmetric section [-].
    viewpoint : (3,) array_like
        A point on the measured side (the camera centre) [mm].
    method : {"naca_pose", "spline"}
        The known section's pose only, or also a smoothing spline in the body frame.
    outlier_k : float
        MAD rejection threshold [robust sigmas].

    Returns
    -------
    pose : FoilPose
        Body -> input frame.
    residuals_mm : (N,) ndarray
        Signed normal distance of every point to the fitted surface [mm].
    inlier : (N,) ndarray of bool
        Points kept by the MAD rejection (``outlier_k`` robust sigmas).
    extra : dict
        ``spline`` (SmoothSurface in the body frame) and ``data_range_mm`` for
        ``method="spline"``.

    Raises
    ------
    InputError
        Fewer than 15 points, or no leading-edge position fits the section.
    """
    p = np.asarray(points, float)
    if len(p) < 15:
        raise InputError(f"foil fit: only {len(p)} triangulated laser dots; at least 15 are needed "
                         "(more frames, or check the matching tolerances `foil.matching`)")
    c = np.median(p, axis=0)
    X = p - c
    _, _, Vt = np.linalg.svd(X - X.mean(0), full_matrices=False)
    e3 = Vt[2] * (1.0 if (np.asarray(viewpoint) - c) @ Vt[2] > 0 else -1.0)
    best = None
    for e1 in (Vt[0], -Vt[0], Vt[1], -Vt[1]):
        e2 = np.cross(e3, e1)
        B = np.vstack([e1, e2, e3])  # rows: aligned axes in the input frame
        q = X @ B.T
        score, u0, z0, slope = _coarse_le(q, chord_mm, t)
        if best is None or score < best[0]:
            best = (score, B, u0, z0, slope, q)
    score, B, u0, z0, slope, q = best
    if not np.isfinite(score):
        raise InputError("foil fit: the triangulated dots do not look like a NACA upper surface "
                         "(no leading-edge position fits); check the calibration and matching")
    lo, hi = np.percentile(q[:, 1], [1, 99])
    shift = np.array([u0, 0.5 * (lo + hi), z0])
    qa = q - shift
    init = FoilPose((0.0, 0.0, 0.0), (0.0, -np.degrees(np.arctan(slope)), 0.0))
    pose_a, res = fit_naca_pose(qa, t=t, chord_mm=chord_mm, dof=5, initial=init,
                                outlier_k=outlier_k)
    med = np.median(res)
    sig = max(_MAD * np.median(np.abs(res - med)), 0.005)
    inl = np.abs(res - med) <= outlier_k * sig
    # compose: x_in = B^T (x_a + shift) + c,  x_a = R_a x_body + o_a
    R = B.T @ pose_a.matrix
    o = B.T @ (pose_a.offset_mm + shift) + c
    pose = FoilPose.from_matrix(nearest_rotation(R), o)
    extra = {}
    if method == "spline":
        body = pose.to_body(p)
        # knots no closer than 20 mm and with ~20 points per knot cell: a sparse cloud gets a
        # stiffer spline rather than wild coefficients where it has no data
        ext = np.ptp(body[inl, :2], axis=0)
        spacing = max(20.0, float(np.sqrt(ext[0] * ext[1] * 20.0 / max(inl.sum(), 1))))
        surf, _ = fit_smoothing_surface(body[inl], knot_spacing_mm=(spacing, spacing),
                                        outlier_k=outlier_k)
        lo, hi = np.percentile(body[inl, :2], [2, 98], axis=0)
        extra["data_range_mm"] = (lo, hi)
        extra["spline"] = surf
        res = body[:, 2] - surf.z(body[:, 0], body[:, 1])
        inl2 = inl.copy()
        inl2[np.nonzero(inl)[0][~surf.inliers]] = False
        inl = inl2
    return pose, res, inl, extra


def spline_surface_grid(surface: SmoothSurface, pose: FoilPose, *, chord_mm: float,
                        x_range_c, y_range_mm, dx_mm: float, dy_mm: float, data_range_mm):
    """The grid of a body-frame smoothing spline, in the pose's frame, restricted to the data.

    The x / y ranges are cut to where the dots are (``data_range_mm`` = (lo, hi) of the body
    x, y [mm], e.g. their 2-98 % extent): a spline is not extrapolated.

    Returns
    -------
    dict as :func:`smoothing_surface_grid`, points and normals mapped by ``pose``.
    """
    lo, hi = data_range_mm
    lo_x = max(x_range_c[0] * chord_mm, lo[0])
    hi_x = min(x_range_c[1] * chord_mm, hi[0])
    lo_y = max(y_range_mm[0], lo[1])
    hi_y = min(y_range_mm[1], hi[1])
    g = smoothing_surface_grid(surface, x_le_mm=0.0, chord_mm=chord_mm, x_range_mm=(lo_x, hi_x),
                               y_range_mm=(lo_y, hi_y), dx_mm=dx_mm, dy_mm=dy_mm)
    g["points_mm"] = pose.apply(g["points_mm"])
    g["normals"] = g["normals"] @ pose.matrix.T
    return g
