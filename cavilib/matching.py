"""Stereo correspondence by the epipolar constraint and a camera-to-camera homography (§3.4, §3.5.1).

The same filter pairs laser dots for the foil surface (§3.4, Fig. 6) and bubble centroids for the
cavity areas (§3.5.1):

1. **Epipolar constraint.** A point ``x1`` in camera 1 can only match points of camera 2 near its
   epipolar line ``F x1``. The distance used is symmetric, ``max(d(x2, F x1), d(x1, F^T x2))``
   [px], so swapping the cameras (``F -> F.T``) keeps the same candidates.
2. **Homography filter.** A rough homography ``H`` (``x2 ~ H x1``, e.g. the one induced by the chord
   plane or fitted to earlier matches) predicts where ``x1`` lands in camera 2. Among the epipolar
   candidates, those farther than ``homography_tol_px`` from the prediction are dropped; the cost of
   the rest is the symmetric transfer distance ``max(|x2 - H x1|, |x1 - H^-1 x2|)`` [px]. The
   homography "only requires low precision" (§3.4): it disambiguates points along the epipolar line.
3. **One-to-one.** Conflicts (two points wanting the same partner) are resolved by a minimum-cost
   assignment (``scipy.optimize.linear_sum_assignment``) inside each connected group of candidates,
   or by keeping mutual best matches only.

If the homography is poor (most points that have epipolar candidates lose all of them to the
homography filter), a :class:`CavilibWarning` is issued and the choice falls back to the candidate
nearest to the epipolar line, so matching degrades gracefully instead of returning nothing.

All points are *undistorted* pixels (x, y) = (col, row) of the pinhole model in which ``F`` and ``H``
are expressed. :func:`match_points_cameras` undistorts raw pixels with the calibrated cameras.
"""
from __future__ import annotations

import logging
import warnings

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import InputError
from .optics import Camera, fundamental_matrix, undistort_points

try:  # a project-wide warning class, if the errors module defines one
    from .errors import CavilibWarning  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - depends on errors.py
    class CavilibWarning(UserWarning):
        """A recoverable problem: the result is usable but degraded (e.g. a poor homography)."""

__all__ = [
    "CavilibWarning", "match_points", "match_points_cameras", "epipolar_distance_matrix",
    "transfer_distances", "plane_homography", "estimate_homography_between_cameras",
    "refine_homography", "mismatch_rate", "undistorted_pixels", "match_frames",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# Input checks and small geometry helpers
# --------------------------------------------------------------------------------------------

def _as_points(pts, name: str) -> np.ndarray:
    a = np.asarray(pts, dtype=float)
    if a.ndim == 1 and a.size == 0:
        return np.zeros((0, 2))
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name} must be an (N, 2) array of pixels (x, y); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} contains NaN or inf; drop undetected points before matching")
    return a


def _as_matrix3(m, name: str) -> np.ndarray:
    a = np.asarray(m, dtype=float)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be a finite 3x3 matrix; got shape {a.shape}")
    return a


def _homog(p: np.ndarray) -> np.ndarray:
    return np.hstack([p, np.ones((len(p), 1))])


def _apply_h(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = _homog(p) @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q[:, :2] / q[:, 2:3]
    return np.where(np.isfinite(out), out, np.inf)


def _line_distance(lines: np.ndarray, pts_h: np.ndarray) -> np.ndarray:
    """|l . x| / |(a, b)| for every line (rows) and point (columns) [px]."""
    norm = np.hypot(lines[:, 0], lines[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.abs(lines @ pts_h.T) / norm[:, None]
    return np.where(np.isfinite(d), d, np.inf)


def epipolar_distance_matrix(pts1, pts2, F) -> np.ndarray:
    """Symmetric point-to-epipolar-line distances between all points of two cameras.

    Parameters
    ----------
    pts1 : (N1, 2) array_like
        Undistorted pixels (x, y) in camera 1 [px].
    pts2 : (N2, 2) array_like
        Undistorted pixels (x, y) in camera 2 [px].
    F : (3, 3) array_like
        Fundamental matrix with ``x2^T F x1 = 0``.

    Returns
    -------
    (N1, N2) ndarray
        ``max(d(x2_j, F x1_i), d(x1_i, F^T x2_j))`` [px]; inf where a line is undefined.
    """
    p1 = _as_points(pts1, "pts1")
    p2 = _as_points(pts2, "pts2")
    F = _as_matrix3(F, "F")
    h1, h2 = _homog(p1), _homog(p2)
    d_in2 = _line_distance(h1 @ F.T, h2)          # lines F x1 in camera 2
    d_in1 = _line_distance(h2 @ F, h1).T          # lines F^T x2 in camera 1
    return np.maximum(d_in2, d_in1)


def transfer_distances(pts1, pts2, H, *, H_inv=None) -> np.ndarray:
    """Symmetric transfer distance ``max(|x2 - H x1|, |x1 - H^-1 x2|)`` of paired points [px].

    Parameters
    ----------
    pts1, pts2 : (N, 2) array_like
        Paired undistorted pixels [px].
    H : (3, 3) array_like
        Homography camera 1 -> camera 2.

    Returns
    -------
    (N,) ndarray [px]
    """
    p1 = _as_points(pts1, "pts1")
    p2 = _as_points(pts2, "pts2")
    if len(p1) != len(p2):
        raise InputError(f"transfer_distances: {len(p1)} points in pts1 but {len(p2)} in pts2")
    H = _as_matrix3(H, "H")
    Hi = np.linalg.inv(H) if H_inv is None else H_inv
    fwd = np.linalg.norm(p2 - _apply_h(H, p1), axis=1)
    bwd = np.linalg.norm(p1 - _apply_h(Hi, p2), axis=1)
    with np.errstate(invalid="ignore"):
        out = np.maximum(fwd, bwd)
    return np.where(np.isfinite(out), out, np.inf)


def undistorted_pixels(px, camera: Camera) -> np.ndarray:
    """Raw pixels -> undistorted pinhole pixels ``K [x_n, y_n, 1]`` of the same camera [px]."""
    n = undistort_points(np.asarray(px, float).reshape(-1, 2), camera)
    return _homog(n) @ camera.K.T[:, :2] if len(n) else np.zeros((0, 2))


def plane_homography(cam1: Camera, cam2: Camera, *, z_mm: float = 0.0) -> np.ndarray:
    """Homography between the undistorted pixels of two cameras induced by the plane z = z_mm.

    Exact for points on that plane (e.g. the chord plane, z = 0) and a rough predictor for points
    near it, which is all the homography filter needs.

    Returns
    -------
    (3, 3) ndarray
        ``H`` with ``x2 ~ H x1``, normalised to ``H[2, 2] = 1``.
    """
    def plane_to_image(cam):
        P = cam.P
        return np.column_stack([P[:, 0], P[:, 1], P[:, 2] * z_mm + P[:, 3]])

    G1, G2 = plane_to_image(cam1), plane_to_image(cam2)
    if abs(np.linalg.det(G1)) < 1e-12 * np.linalg.norm(G1) ** 3:
        raise InputError(f"plane_homography: camera 1 sees the plane z = {z_mm} mm edge-on")
    H = G2 @ np.linalg.inv(G1)
    return H / H[2, 2]


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------

def _epipolar_candidates(p1, p2, F, tol, block_size):
    """Sparse candidate list (i, j, d_epi) of all pairs within ``tol`` of the epipolar lines."""
    h1, h2 = _homog(p1), _homog(p2)
    lines1_all = h2 @ F  # lines in camera 1 for each point of camera 2
    ii, jj, dd = [], [], []
    for start in range(0, len(p1), block_size):  # loop over blocks, not points
        b = slice(start, start + block_size)
        d = np.maximum(_line_distance(h1[b] @ F.T, h2), _line_distance(lines1_all, h1[b]).T)
        i, j = np.nonzero(d <= tol)
        ii.append(i + start)
        jj.append(j)
        dd.append(d[i, j])
    if not ii:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    return np.concatenate(ii), np.concatenate(jj), np.concatenate(dd)


def _best_per(key, cost, other):
    """Index into the edge list of the lowest-cost edge for each distinct ``key``."""
    order = np.lexsort((other, cost, key))
    k = key[order]
    first = np.ones(len(k), bool)
    first[1:] = k[1:] != k[:-1]
    return order[first]


def _resolve_one_to_one(i, j, cost, n1, n2, resolve):
    """Choose a one-to-one subset of candidate edges; returns indices into the edge list."""
    if len(i) == 0:
        return np.zeros(0, int)
    if resolve == "mutual":
        best_i = _best_per(i, cost, j)
        best_j = _best_per(j, cost, i)
        return np.intersect1d(best_i, best_j)
    # minimum-cost assignment inside each connected group of candidates
    adj = coo_matrix((np.ones(len(i)), (i, j + n1)), shape=(n1 + n2, n1 + n2))
    _, labels = connected_components(adj, directed=False)
    comp = labels[i]
    counts = np.bincount(comp, minlength=labels.max() + 1)
    single = counts[comp] == 1
    keep = [np.nonzero(single)[0]]
    multi = np.nonzero(~single)[0]
    if multi.size:
        multi = multi[np.argsort(comp[multi], kind="stable")]
        splits = np.nonzero(np.diff(comp[multi]))[0] + 1
        for edges in np.split(multi, splits):  # one small dense problem per conflict group
            ru, ri = np.unique(i[edges], return_inverse=True)
            cu, ci = np.unique(j[edges], return_inverse=True)
            big = 10.0 * (float(np.sum(cost[edges])) + 1.0)
            C = np.full((len(ru), len(cu)), big)
            E = np.full((len(ru), len(cu)), -1)
            C[ri, ci] = cost[edges]
            E[ri, ci] = edges
            r, c = linear_sum_assignment(C)
            e = E[r, c]
            keep.append(e[e >= 0])
    return np.sort(np.concatenate(keep))


def match_points(pts1, pts2, *, F, H=None, epipolar_tol_px: float = 2.0,
                 homography_tol_px: float = 20.0, one_to_one: bool = True,
                 resolve: str = "assignment", max_lost_fraction: float = 0.5,
                 min_points_for_check: int = 4, block_size: int = 1024):
    """Match points of two cameras by the epipolar constraint and a homography filter.

    Parameters
    ----------
    pts1 : (N1, 2) array_like
        Undistorted pixels (x, y) = (col, row) in camera 1 [px].
    pts2 : (N2, 2) array_like
        Undistorted pixels in camera 2 [px].
    F : (3, 3) array_like
        Fundamental matrix, ``x2^T F x1 = 0`` (e.g. :func:`cavilib.optics.fundamental_matrix`).
    H : (3, 3) array_like or None
        Rough homography camera 1 -> camera 2, ``x2 ~ H x1``. None: epipolar distance only.
    epipolar_tol_px : float
        Tolerance on the symmetric epipolar distance [px].
    homography_tol_px : float
        Tolerance on the symmetric transfer distance to the homography's prediction [px].
    one_to_one : bool
        Enforce that each point is used at most once. If False, every point of camera 1 takes
        its best candidate (not symmetric under swapping the cameras).
    resolve : {"assignment", "mutual"}
        How to enforce one-to-one: minimum total cost inside each group of conflicting
        candidates (Hungarian algorithm), or keep only mutual best candidates.
    max_lost_fraction : float
        The homography is judged poor when more than this fraction of the points (of both
        cameras) that have epipolar candidates lose all of them to the homography filter; then a
        :class:`CavilibWarning` is issued and the nearest-to-epipolar-line choice is used.
    min_points_for_check : int
        The poor-homography check needs at least this many points with epipolar candidates.
    block_size : int
        Rows of ``pts1`` per block of the pairwise distance computation (memory ~
        ``block_size * N2 * 8`` bytes per array).

    Returns
    -------
    pairs : (M, 2) ndarray of int
        Index into ``pts1`` and into ``pts2`` of each match, sorted by the first column.
    report : dict
        ``n_candidates`` (N1 * N2), ``removed_epipolar``, ``removed_homography``,
        ``removed_one_to_one``, ``n_matches`` (these add up), ``homography_ok``,
        ``fallback_epipolar`` (bool), ``lost_fraction`` and ``median_transfer_px`` (median
        transfer distance of the matches, nan-free: None when there are no matches or no H),
        ``median_epipolar_px``.

    Notes
    -----
    Every step is symmetric in the two cameras, so ``match_points(pts2, pts1, F=F.T,
    H=inv(H))`` returns the same pairs with the columns swapped (for ``resolve`` either way and
    ``one_to_one=True``, up to exact ties).
    """
    p1 = _as_points(pts1, "pts1")
    p2 = _as_points(pts2, "pts2")
    F = _as_matrix3(F, "F")
    if resolve not in ("assignment", "mutual"):
        raise InputError(f"match_points: resolve must be 'assignment' or 'mutual', got {resolve!r}")
    if not (epipolar_tol_px > 0 and homography_tol_px > 0):
        raise InputError("match_points: epipolar_tol_px and homography_tol_px must be > 0 [px]")
    n1, n2 = len(p1), len(p2)
    report = {"n_candidates": n1 * n2, "removed_epipolar": n1 * n2, "removed_homography": 0,
              "removed_one_to_one": 0, "n_matches": 0, "homography_ok": H is not None,
              "fallback_epipolar": False, "lost_fraction": 0.0, "median_transfer_px": None,
              "median_epipolar_px": None}
    if n1 == 0 or n2 == 0:
        return np.zeros((0, 2), int), report

    i, j, d_epi = _epipolar_candidates(p1, p2, F, float(epipolar_tol_px), int(block_size))
    report["removed_epipolar"] = n1 * n2 - len(i)

    if H is not None:
        H = _as_matrix3(H, "H")
        try:
            H_inv = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            raise InputError("match_points: H is singular; pass a camera-to-camera homography "
                             "(e.g. plane_homography or estimate_homography_between_cameras)")
        d_h = transfer_distances(p1[i], p2[j], H, H_inv=H_inv)
        ok_h = d_h <= homography_tol_px
        # points (of either camera) that had epipolar candidates but lost them all to H
        had = np.union1d(i, j + n1)
        kept = np.union1d(i[ok_h], j[ok_h] + n1)
        lost = 1.0 - len(kept) / len(had) if len(had) else 0.0
        report["lost_fraction"] = float(lost)
        poor = len(had) >= min_points_for_check and lost > max_lost_fraction
        if poor:
            warnings.warn(
                f"match_points: the homography is poor: {lost:.0%} of the points with epipolar "
                f"candidates have none within homography_tol_px={homography_tol_px} px of its "
                "prediction; falling back to the candidate nearest to the epipolar line. Refine "
                "H (refine_homography) or raise homography_tol_px.", CavilibWarning, stacklevel=2)
            report["homography_ok"] = False
            report["fallback_epipolar"] = True
            cost = d_epi
        else:
            report["removed_homography"] = int(np.count_nonzero(~ok_h))
            i, j, d_epi, d_h = i[ok_h], j[ok_h], d_epi[ok_h], d_h[ok_h]
            cost = d_h
    else:
        d_h = None
        cost = d_epi

    if one_to_one:
        sel = _resolve_one_to_one(i, j, cost, n1, n2, resolve)
    else:
        sel = np.sort(_best_per(i, cost, j)) if len(i) else np.zeros(0, int)
    report["removed_one_to_one"] = int(len(i) - len(sel))
    report["n_matches"] = int(len(sel))
    pairs = np.column_stack([i[sel], j[sel]]).astype(int)
    order = np.argsort(pairs[:, 0], kind="stable")
    pairs = pairs[order]
    if len(sel):
        report["median_epipolar_px"] = float(np.median(d_epi[sel]))
        if d_h is not None:
            report["median_transfer_px"] = float(np.median(d_h[sel]))
    log.debug("match_points: %s", report)
    return pairs, report


def match_points_cameras(pts1, pts2, cam1: Camera, cam2: Camera, *, H=None, **kwargs):
    """:func:`match_points` on raw (distorted) pixels of two calibrated cameras.

    The pixels are undistorted with each camera's model (:func:`undistorted_pixels`) and ``F``
    is built from the cameras with :func:`cavilib.optics.fundamental_matrix`.

    Parameters
    ----------
    pts1, pts2 : (N, 2) array_like
        Raw pixels (x, y) in camera 1 and 2 [px].
    cam1, cam2 : Camera
    H : (3, 3) array_like or None
        Homography between the *undistorted* pixels (e.g. :func:`plane_homography`).
    **kwargs
        Options of :func:`match_points`.

    Returns
    -------
    pairs, report : as :func:`match_points`.
    """
    u1 = undistorted_pixels(_as_points(pts1, "pts1"), cam1)
    u2 = undistorted_pixels(_as_points(pts2, "pts2"), cam2)
    return match_points(u1, u2, F=fundamental_matrix(cam1, cam2), H=H, **kwargs)


# --------------------------------------------------------------------------------------------
# Homographies between the cameras
# --------------------------------------------------------------------------------------------

def estimate_homography_between_cameras(pts1, pts2, *, ransac_px: float = 3.0,
                                        return_inliers: bool = False):
    """Fit the camera-to-camera homography ``x2 ~ H x1`` to corresponding points (RANSAC).

    Parameters
    ----------
    pts1, pts2 : (N, 2) array_like
        Corresponding undistorted pixels, N >= 4 [px].
    ransac_px : float
        RANSAC reprojection threshold [px].
    return_inliers : bool
        Also return the (N,) boolean inlier mask.

    Returns
    -------
    H : (3, 3) ndarray, normalised to ``H[2, 2] = 1``; and the inlier mask if asked.
    """
    p1 = _as_points(pts1, "pts1")
    p2 = _as_points(pts2, "pts2")
    if len(p1) != len(p2):
        raise InputError(f"estimate_homography_between_cameras: {len(p1)} points in pts1 but "
                         f"{len(p2)} in pts2; pass corresponding points")
    if len(p1) < 4:
        raise InputError(f"estimate_homography_between_cameras: {len(p1)} correspondences, "
                         "need at least 4")
    H, mask = cv2.findHomography(p1.reshape(-1, 1, 2), p2.reshape(-1, 1, 2), cv2.RANSAC,
                                 float(ransac_px))
    if H is None:
        raise InputError("estimate_homography_between_cameras: no homography found (points "
                         "collinear or too few inliers); check the correspondences")
    H = H / H[2, 2]
    if return_inliers:
        return H, mask.ravel().astype(bool)
    return H


def refine_homography(pts1, pts2, pairs, *, ransac_px: float = 3.0) -> np.ndarray:
    """Re-fit the homography to the matches of a frame (or of many frames stacked).

    Parameters
    ----------
    pts1, pts2 : (N1, 2), (N2, 2) array_like
        Undistorted pixels [px].
    pairs : (M, 2) array_like of int
        Matches from :func:`match_points`, M >= 4.

    Returns
    -------
    (3, 3) ndarray
    """
    p1 = _as_points(pts1, "pts1")
    p2 = _as_points(pts2, "pts2")
    pr = np.asarray(pairs, dtype=int).reshape(-1, 2)
    if np.any(pr < 0) or np.any(pr[:, 0] >= len(p1)) or np.any(pr[:, 1] >= len(p2)):
        raise InputError("refine_homography: pairs index outside pts1 / pts2")
    return estimate_homography_between_cameras(p1[pr[:, 0]], p2[pr[:, 1]], ransac_px=ransac_px)


def mismatch_rate(pairs, truth_ids1, truth_ids2) -> float:
    """Fraction of matches whose two points carry different true ids.

    Parameters
    ----------
    pairs : (M, 2) array_like of int
        Matches (index into camera 1, index into camera 2).
    truth_ids1, truth_ids2 : (N1,), (N2,) array_like of int
        True object id of each point; a negative id marks a point without a true partner
        (a distractor), so any match involving it is a mismatch.

    Returns
    -------
    float
        Mismatches / M; 0.0 when there are no matches.
    """
    pr = np.asarray(pairs, dtype=int).reshape(-1, 2)
    t1 = np.asarray(truth_ids1).ravel()
    t2 = np.asarray(truth_ids2).ravel()
    if len(pr) == 0:
        return 0.0
    if np.any(pr < 0) or np.any(pr[:, 0] >= len(t1)) or np.any(pr[:, 1] >= len(t2)):
        raise InputError("mismatch_rate: pairs index outside truth_ids1 / truth_ids2")
    a, b = t1[pr[:, 0]], t2[pr[:, 1]]
    bad = (a != b) | (a < 0) | (b < 0)
    return float(np.mean(bad))


#: the summed counts of :func:`match_frames`' report
MATCH_REPORT_KEYS = ("n_candidates", "removed_epipolar", "removed_homography",
                     "removed_one_to_one", "n_matches")


def match_frames(frames1, pts1, frames2, pts2, *, F, H=None, epipolar_tol_px: float = 2.0,
                 homography_tol_px: float = 40.0):
    """:func:`match_points` frame by frame, for point sets that hold a few points per frame
    (the laser dots of §3.4): candidates only within a frame.

    Parameters
    ----------
    frames1, frames2 : (N1,), (N2,) int ndarray
        Frame of each point of camera 1 / 2.
    pts1, pts2 : (N1, 2), (N2, 2) ndarray
        Ideal (undistorted) pixels [px].
    F, H, epipolar_tol_px, homography_tol_px
        As :func:`match_points` (one camera-to-camera homography for every frame).

    Returns
    -------
    matches : DataFrame
        ``frame``, ``i1``, ``i2`` (row numbers into the point sets).
    report : dict
        The summed per-frame counts (:data:`MATCH_REPORT_KEYS`), ``n_frames_matched``,
        ``n_frames_fallback`` (frames whose homography was judged poor and matched by the
        epipolar constraint alone) and ``median_transfer_px`` (median over the frames).
    """
    u1, u2 = np.asarray(pts1, float), np.asarray(pts2, float)
    g1 = {f: np.asarray(ix) for f, ix in pd.Series(frames1).groupby(frames1).indices.items()}
    g2 = {f: np.asarray(ix) for f, ix in pd.Series(frames2).groupby(frames2).indices.items()}
    tot = dict.fromkeys(MATCH_REPORT_KEYS, 0)
    fallback, transfer, rows = 0, [], []
    frames = sorted(set(g1) & set(g2))
    for f in frames:  # a few points per frame: one small problem each
        a, b = g1[f], g2[f]
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always")
            pairs, rep = match_points(u1[a], u2[b], F=F, H=H, epipolar_tol_px=epipolar_tol_px,
                                      homography_tol_px=homography_tol_px)
        fallback += int(rep["fallback_epipolar"])
        for key in MATCH_REPORT_KEYS:
            tot[key] += int(rep[key])
        if len(pairs):
            rows.append(np.column_stack([np.full(len(pairs), f), a[pairs[:, 0]], b[pairs[:, 1]]]))
            if rep["median_transfer_px"] is not None:
                transfer.append(rep["median_transfer_px"])
    m = (pd.DataFrame(np.vstack(rows), columns=["frame", "i1", "i2"]) if rows
         else pd.DataFrame({"frame": [], "i1": [], "i2": []}, dtype=int))
    report = {**tot, "n_frames_matched": len(frames), "n_frames_fallback": fallback,
              "median_transfer_px": float(np.median(transfer)) if transfer else None}
    return m, report
