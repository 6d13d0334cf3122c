"""Modified shape-by-silhouette: cavity areas on the foil surface (paper §3.5.1).

The reconstructed foil surface is a set of points, each carrying a rectangular area element.
A surface point belongs to a matched cavity when its projection falls inside that cavity's
segmented region in *both* stereo images; the cavity's area is the sum of the area elements of
its points (the paper neglects thickness and volume: cavities are thin and close to the wall).

As in the paper, the images are corrected beforehand (lens undistortion and vacuum dewarping,
see :func:`cavilib.dewarp.undistort_dewarp_map`), so the projection here is the plain pinhole
model ``K [R | T]`` of the calibrated camera with its distortion set to zero. This avoids
inverting the dewarping homography and the distortion model for every point.

Each camera's projection is computed ONCE (:func:`surface_projection`) and reused for every
frame; per frame, :func:`cavity_areas` only gathers labels at precomputed pixel indices and sums
by ``np.bincount`` — no loops over points, pixels or cavities.

Conventions: pixels (x, y) = (col, row); a point's pixel is the one whose centre is nearest,
``col = floor(x + 0.5)``; label images have shape (rows, cols), 0 is background.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from .errors import InputError
from .optics import N_DIST, Camera, project_points

__all__ = ["SurfaceProjection", "project_surface", "surface_projection", "point_cavity_index",
           "silhouette_mask", "cavity_areas", "joint_edge_labels", "foil_mask", "outlier_kind",
           "rescue_flagged", "relabel_in_order", "stereo_objects", "object_columns",
           "resolution_element_mm2", "CAVITY_COLUMNS"]

log = logging.getLogger(__name__)

CAVITY_COLUMNS = ["cavity", "label1", "label2", "area_mm2", "x_c", "centroid_x_mm",
                  "centroid_y_mm", "centroid_z_mm", "n_points"]


@dataclass(frozen=True)
class SurfaceProjection:
    """Where the foil's surface points fall in one (corrected) camera image.

    Attributes
    ----------
    px : (N, 2) ndarray
        Projected pixel coordinates (x, y) = (col, row) [px].
    flat_index : (N,) int64 ndarray
        ``row * cols + col`` of the nearest pixel, or -1 for points outside the image or
        behind the camera.
    image_shape : tuple of int
        (rows, cols) of the label images this projection applies to.
    name : str
        Camera label.
    """

    px: np.ndarray
    flat_index: np.ndarray
    image_shape: tuple
    name: str = "cam"
    _in_image: np.ndarray = field(init=False, repr=False, compare=False)
    _safe_index: np.ndarray = field(init=False, repr=False, compare=False)
    _all_in: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        flat = np.asarray(self.flat_index, dtype=np.int64).reshape(-1)
        rows, cols = (int(v) for v in self.image_shape)
        if np.any(flat >= rows * cols):
            raise InputError("`flat_index` points beyond the image; build it with "
                             "surface_projection()")
        inside = flat >= 0
        safe = np.where(inside, flat, 0)  # a valid address for every point, masked afterwards
        for arr in (flat, inside, safe):
            arr.setflags(write=False)
        object.__setattr__(self, "flat_index", flat)
        object.__setattr__(self, "image_shape", (rows, cols))
        object.__setattr__(self, "_in_image", inside)
        object.__setattr__(self, "_safe_index", safe)
        object.__setattr__(self, "_all_in", bool(inside.all()))

    @property
    def in_image(self) -> np.ndarray:
        """(N,) bool: the point projects inside the image."""
        return self._in_image

    @property
    def n_points(self) -> int:
        """Number of surface points."""
        return int(self.flat_index.shape[0])

    @property
    def rows(self) -> np.ndarray:
        """(N,) row index of each point's pixel (-1 outside)."""
        return np.where(self.in_image, self.flat_index // self.image_shape[1], -1)

    @property
    def cols(self) -> np.ndarray:
        """(N,) column index of each point's pixel (-1 outside)."""
        return np.where(self.in_image, self.flat_index % self.image_shape[1], -1)


def _as_surface(points_mm) -> np.ndarray:
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"`points_mm` must be an (N, 3) array of surface points [mm]; got shape "
                         f"{p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("`points_mm` contains NaN or infinite coordinates; drop them from the "
                         "surface grid")
    return p


def project_surface(points_mm, camera: Camera, *, image_size=None) -> np.ndarray:
    """Project surface points into the corrected (undistorted, dewarped) image of a camera.

    Uses :func:`cavilib.optics.project_points` with a copy of ``camera`` whose distortion is
    zero: the images are corrected before the silhouette step, so only K [R | T] applies.

    Parameters
    ----------
    points_mm : (N, 3) ndarray
        Surface points in the world frame [mm].
    camera : Camera
        The calibrated camera (its distortion coefficients are ignored).
    image_size : tuple of int, optional
        (width, height) [px]; default ``camera.image_size``. Only checked here.

    Returns
    -------
    (N, 2) ndarray of pixels (x, y) = (col, row) [px]; points behind the camera are NaN.
    """
    if not isinstance(camera, Camera):
        raise InputError(f"`camera` must be a cavilib.optics.Camera; got {type(camera).__name__}")
    _size(camera, image_size)
    p = _as_surface(points_mm)
    pin = camera.with_(dist=np.zeros(N_DIST))
    px = project_points(p, pin)
    z_cam = p @ camera.R[2] + camera.T[2]
    px[z_cam <= 0] = np.nan
    return px


def _size(camera, image_size):
    size = camera.image_size if image_size is None else image_size
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise InputError(f"`image_size` must be (width, height) in px; got {size!r}") from None
    if w <= 0 or h <= 0:
        raise InputError(f"`image_size` must be positive; got {size!r}")
    return w, h


def surface_projection(points_mm, camera: Camera, *, image_size=None) -> SurfaceProjection:
    """Project the surface once into a camera and precompute its pixel indices.

    Parameters
    ----------
    points_mm : (N, 3) ndarray
        Surface points [mm].
    camera : Camera
        Calibrated camera; projected by the pinhole model only (see :func:`project_surface`).
    image_size : tuple of int, optional
        (width, height) of the corrected label images [px]; default ``camera.image_size``.

    Returns
    -------
    SurfaceProjection
    """
    px = project_surface(points_mm, camera, image_size=image_size)
    w, h = _size(camera, image_size)
    with np.errstate(invalid="ignore"):
        c = np.floor(px[:, 0] + 0.5)
        r = np.floor(px[:, 1] + 0.5)
        inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)  # NaN compares False
    flat = np.full(len(px), -1, dtype=np.int64)
    flat[inside] = r[inside].astype(np.int64) * w + c[inside].astype(np.int64)
    n_out = int(np.count_nonzero(~inside))
    if n_out:
        log.info("%s: %d of %d surface points project outside the %dx%d image", camera.name,
                 n_out, len(px), w, h)
    return SurfaceProjection(px=px, flat_index=flat, image_shape=(h, w), name=camera.name)


# --------------------------------------------------------------------------------------------
# per-frame membership
# --------------------------------------------------------------------------------------------

def _check_labels(labels, proj: SurfaceProjection, name: str) -> np.ndarray:
    if not isinstance(proj, SurfaceProjection):
        raise InputError(f"the projection for `{name}` must be a SurfaceProjection from "
                         "surface_projection()")
    lab = np.asarray(labels)
    if lab.shape != tuple(proj.image_shape):
        raise InputError(f"`{name}` has shape {lab.shape} but the surface was projected for "
                         f"images of shape {tuple(proj.image_shape)} (rows, cols) of camera "
                         f"{proj.name!r}; use corrected images of that size or re-project")
    if not np.issubdtype(lab.dtype, np.integer):
        raise InputError(f"`{name}` must be an integer label image (0 = background); got dtype "
                         f"{lab.dtype}")
    return lab.reshape(-1)


def _labels_at(lab_flat, proj: SurfaceProjection, name: str, subset=None) -> np.ndarray:
    """Labels under the points (all, or the point indices ``subset``), 0 outside the image."""
    if subset is None:
        v = lab_flat.take(proj._safe_index)
        if not proj._all_in:
            v[~proj._in_image] = 0
    else:
        v = lab_flat.take(proj._safe_index[subset])
        if not proj._all_in:
            v[~proj._in_image[subset]] = 0
    if v.size and np.issubdtype(v.dtype, np.signedinteger) and v.min() < 0:
        raise InputError(f"`{name}` has negative labels; labels must be >= 0 (0 = background)")
    return v


def _as_pairs(pairs) -> np.ndarray:
    p = np.asarray(pairs, dtype=np.int64) if len(pairs) else np.zeros((0, 2), np.int64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"`pairs` must be a list of (label1, label2) tuples; got shape {p.shape}")
    if np.any(p <= 0):
        raise InputError("`pairs` contains label 0 or a negative label; 0 is background and "
                         "cannot be matched")
    if len(np.unique(p, axis=0)) != len(p):
        raise InputError("`pairs` contains the same (label1, label2) pair twice; pass each "
                         "match once")
    return p


def _matched_points(labels1, labels2, pairs, surf_idx1, surf_idx2):
    """(point indices, cavity index of each) for the points inside a matched pair."""
    if not isinstance(surf_idx1, SurfaceProjection) or not isinstance(surf_idx2,
                                                                       SurfaceProjection):
        raise InputError("`surf_idx1` and `surf_idx2` must be SurfaceProjection objects from "
                         "surface_projection()")
    if surf_idx1.n_points != surf_idx2.n_points:
        raise InputError(f"`surf_idx1` has {surf_idx1.n_points} points but `surf_idx2` has "
                         f"{surf_idx2.n_points}; project the same surface into both cameras")
    f1 = _check_labels(labels1, surf_idx1, "labels1")
    f2 = _check_labels(labels2, surf_idx2, "labels2")
    p = _as_pairs(pairs)
    l1 = _labels_at(f1, surf_idx1, "labels1")
    if len(p) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), p
    cand = np.flatnonzero(l1)                 # inside some region in camera 1
    l2 = _labels_at(f2, surf_idx2, "labels2", cand).astype(np.int64)
    keep = l2 > 0                             # ... and in camera 2
    cand, l2 = cand[keep], l2[keep]
    a1 = l1[cand].astype(np.int64)
    base = int(max(l2.max(initial=0), p[:, 1].max())) + 1
    pair_code = p[:, 0] * base + p[:, 1]
    order = np.argsort(pair_code)
    sorted_code = pair_code[order]
    code = a1 * base + l2
    pos = np.minimum(np.searchsorted(sorted_code, code), len(sorted_code) - 1)
    hit = sorted_code[pos] == code
    return cand[hit], order[pos[hit]], p


def joint_edge_labels(labels1, margin1, labels2, margin2, *, rule: str = "mean"):
    """Decide, per surface point, whether it lies inside the cavity edge seen by both views.

    The inputs are per-point values sampled at the projected positions in each corrected
    image (:func:`cavilib.segment.sample_margin`): a candidate label (0 = no object within a
    pixel) and the sub-pixel edge margin (> 0 inside, about linear in the distance across the
    edge, saturating at +-1).

    ``rule="intersection"`` is the paper's silhouette: inside where both margins are > 0. Each
    view's edge carries its own location noise (s.d. s), and the intersection keeps the inner
    of the two edges, E[min(e1, e2)] = -s/sqrt(pi) = -0.56 s: every cavity loses a strip of its
    perimeter, a bias of -2 to -3 % for the 1-10 mm2 cavities of condition A on the twin.
    ``rule="mean"`` (default) places the edge once from both views: inside where
    ``margin1 + margin2 > 0``, with a candidate label in each view. Where both margins are
    linear across the edge band this zero lies at a weighted mean of the two edge positions,
    unbiased whatever the weights; the carving that removes what only one view sees is kept,
    because a point more than about a pixel outside either view has no candidate label there.

    Parameters
    ----------
    labels1, labels2 : (N,) int ndarray
        Candidate label of each point in camera 1 / 2.
    margin1, margin2 : (N,) float ndarray
        Edge margin of each point in camera 1 / 2 [-].
    rule : {"mean", "intersection"}
        Joint edge (default) or the plain intersection of the two sub-pixel silhouettes.

    Returns
    -------
    (labels1, labels2) : (N,) int64 ndarrays, 0 where the point is outside.
    """
    l1 = np.asarray(labels1, dtype=np.int64).reshape(-1)
    l2 = np.asarray(labels2, dtype=np.int64).reshape(-1)
    m1 = np.asarray(margin1, dtype=float).reshape(-1)
    m2 = np.asarray(margin2, dtype=float).reshape(-1)
    if not (len(l1) == len(l2) == len(m1) == len(m2)):
        raise InputError(f"joint_edge_labels: labels and margins must have one entry per point; "
                         f"got {len(l1)}, {len(m1)}, {len(l2)}, {len(m2)}")
    if rule == "mean":
        inside = (l1 > 0) & (l2 > 0) & (m1 + m2 > 0)
    elif rule == "intersection":
        inside = (l1 > 0) & (l2 > 0) & (m1 > 0) & (m2 > 0)
    else:
        raise InputError(f"joint_edge_labels: rule={rule!r}; use 'mean' (one edge from both "
                         "views) or 'intersection' (the paper's silhouette)")
    return np.where(inside, l1, 0), np.where(inside, l2, 0)


def point_cavity_index(labels1, labels2, pairs, surf_idx1: SurfaceProjection,
                       surf_idx2: SurfaceProjection) -> np.ndarray:
    """Index into ``pairs`` of the matched cavity each surface point belongs to.

    Parameters
    ----------
    labels1, labels2 : (rows, cols) integer ndarray
        Label images of the corrected stereo frame (0 = background).
    pairs : sequence of (int, int)
        Matched labels ``[(l1, l2), ...]``; cavity k is the region inside l1 in camera 1 and
        inside l2 in camera 2.
    surf_idx1, surf_idx2 : SurfaceProjection
        The surface projected into camera 1 and 2.

    Returns
    -------
    (N,) int64 ndarray: the cavity index k, or -1 for points outside every matched cavity
    (background in either view, unmatched labels, or outside an image).
    """
    idx, cav, _ = _matched_points(labels1, labels2, pairs, surf_idx1, surf_idx2)
    k = np.full(surf_idx1.n_points, -1, dtype=np.int64)
    k[idx] = cav
    return k


def silhouette_mask(labels1, labels2, pairs, surf_idx1: SurfaceProjection,
                    surf_idx2: SurfaceProjection) -> np.ndarray:
    """Per-point membership of any matched cavity in one stereo frame.

    Same arguments as :func:`point_cavity_index`.

    Returns
    -------
    (N,) bool ndarray: True where the surface point lies in a matched cavity (for figures and
    for :func:`cavilib.stats.occupancy_update`).
    """
    return point_cavity_index(labels1, labels2, pairs, surf_idx1, surf_idx2) >= 0


def cavity_areas(labels1, labels2, pairs, surf_idx1: SurfaceProjection,
                 surf_idx2: SurfaceProjection, area_mm2, x_c, points_mm, *,
                 keep_empty: bool = False) -> pd.DataFrame:
    """Areas and centroids of the matched cavities of one stereo frame on the foil surface.

    Parameters
    ----------
    labels1, labels2 : (rows, cols) integer ndarray
        Label images of the corrected (undistorted, dewarped) stereo frame, 0 = background.
    pairs : sequence of (int, int)
        Matched labels ``[(l1, l2), ...]``; labels absent from ``pairs`` are ignored.
    surf_idx1, surf_idx2 : SurfaceProjection
        The surface projected once into camera 1 and 2 (:func:`surface_projection`).
    area_mm2 : (N,) ndarray
        Area element of each surface point [mm2].
    x_c : (N,) ndarray
        Chordwise coordinate of each surface point [chord fraction].
    points_mm : (N, 3) ndarray
        Surface points [mm] (for the centroids).
    keep_empty : bool
        Keep matched pairs that cover no surface point (area 0, centroid NaN). Default: drop
        them (they are logged).

    Returns
    -------
    DataFrame, one row per matched cavity with columns
        ``cavity`` (index into ``pairs``), ``label1``, ``label2``, ``area_mm2`` [mm2],
        ``x_c`` (area-weighted centroid [chord fraction]), ``centroid_x_mm``,
        ``centroid_y_mm``, ``centroid_z_mm`` (area-weighted [mm]), ``n_points``.

    Examples
    --------
    Six surface points of 0.5 mm2 each, seen by two 1 x 6 px views; one cavity covers points
    1-4 in camera 1 and points 2-5 in camera 2, so three points (2, 3, 4) are inside both:

    >>> import numpy as np
    >>> proj = SurfaceProjection(px=np.zeros((6, 2)), flat_index=np.arange(6),
    ...                          image_shape=(1, 6))
    >>> lab1 = np.array([[0, 1, 1, 1, 1, 0]]); lab2 = np.array([[0, 0, 7, 7, 7, 7]])
    >>> pts = np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)])
    >>> cav = cavity_areas(lab1, lab2, [(1, 7)], proj, proj, np.full(6, 0.5),
    ...                    np.linspace(0.0, 0.5, 6), pts)
    >>> cav[["label1", "label2", "area_mm2", "n_points", "centroid_x_mm"]].to_dict("records")
    [{'label1': 1, 'label2': 7, 'area_mm2': 1.5, 'n_points': 3, 'centroid_x_mm': 3.0}]
    """
    idx, ks, p = _matched_points(labels1, labels2, pairs, surf_idx1, surf_idx2)
    n = surf_idx1.n_points
    a = np.asarray(area_mm2, dtype=float).reshape(-1)
    xc = np.asarray(x_c, dtype=float).reshape(-1)
    pts = np.asarray(points_mm, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"`points_mm` must be an (N, 3) array of surface points [mm]; got shape "
                         f"{pts.shape}")
    for name, arr in (("area_mm2", a), ("x_c", xc), ("points_mm", pts)):
        if len(arr) != n:
            raise InputError(f"`{name}` has {len(arr)} entries but the surface projection has "
                             f"{n} points; pass the arrays of the same surface grid")
    # only the covered points enter the sums, so only they are checked (cheap per frame)
    ws, xs, ps = a[idx], xc[idx], pts[idx]
    if not (np.all(np.isfinite(ws)) and np.all(ws >= 0)):
        raise InputError("`area_mm2` must be finite and >= 0 [mm2]")
    if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ps))):
        raise InputError("`x_c` or `points_mm` contains NaN or infinite values")
    m = len(p)
    area = np.bincount(ks, weights=ws, minlength=m)
    count = np.bincount(ks, minlength=m)
    sums = [np.bincount(ks, weights=ws * v, minlength=m)
            for v in (xs, ps[:, 0], ps[:, 1], ps[:, 2])]
    with np.errstate(invalid="ignore", divide="ignore"):
        cents = [s_ / area for s_ in sums]
    df = pd.DataFrame({
        "cavity": np.arange(m, dtype=np.int64), "label1": p[:, 0], "label2": p[:, 1],
        "area_mm2": area, "x_c": cents[0], "centroid_x_mm": cents[1], "centroid_y_mm": cents[2],
        "centroid_z_mm": cents[3], "n_points": count.astype(np.int64)}, columns=CAVITY_COLUMNS)
    if not keep_empty:
        empty = (count == 0) | (area <= 0)
        if empty.any():
            log.debug("%d matched pairs cover no surface point and are dropped", int(empty.sum()))
        df = df.loc[~empty].reset_index(drop=True)
    return df


# --------------------------------------------------------------------------------------------
# the foil in the image, flagged objects (paper §3.5.1: which outliers are cavitation)
# --------------------------------------------------------------------------------------------

def foil_mask(px, *, grid_shape, image_shape) -> np.ndarray:
    """Pixels inside the outline of the projected surface grid (the foil in the image).

    Parameters
    ----------
    px : (N, 2) ndarray
        Projected pixels (x, y) of the grid's points, row-major over ``grid_shape`` [px]
        (``SurfaceProjection.px``); non-finite points are left out of the outline.
    grid_shape : (int, int)
        (rows, cols) of the surface grid, rows * cols = N.
    image_shape : (int, int)
        (rows, cols) of the image [px].

    Returns
    -------
    (rows, cols) bool ndarray: True inside the polygon of the grid's border points.
    """
    rows, cols = (int(v) for v in image_shape)
    shape = tuple(int(v) for v in grid_shape)
    p = np.asarray(px, float)
    if p.shape != (shape[0] * shape[1], 2):
        raise InputError(f"foil_mask: `px` has shape {p.shape} but `grid_shape` {shape} needs "
                         f"({shape[0] * shape[1]}, 2); pass the projection of the same grid")
    g = p.reshape(shape + (2,))
    ring = np.concatenate([g[0, :], g[1:, -1], g[-1, -2::-1], g[-2:0:-1, 0]])
    ring = ring[np.all(np.isfinite(ring), axis=1)]
    mask = np.zeros((rows, cols), np.uint8)
    if len(ring) >= 3:
        lim = 4.0 * max(rows, cols)
        cv2.fillPoly(mask, [np.round(np.clip(ring, -lim, lim)).astype(np.int32)], 1)
    return mask.astype(bool)


def outlier_kind(flagged: pd.DataFrame, *, z_max: float) -> np.ndarray:
    """The kind of each flagged object kept as cavitation: size / shape outlier or border-cut.

    Parameters
    ----------
    flagged : DataFrame
        Flagged objects with ``reason`` (e.g. ``"border"``, ``"zscore+ransac"``) and
        ``z_log_area`` (size z-score, NaN where not computed), as from
        :func:`cavilib.segment.filter_objects`.
    z_max : float
        The size z-score threshold of the filter [-].

    Returns
    -------
    (M,) object ndarray: ``"cavity"`` for objects flagged only for touching the image border
    (unless their size score is itself above ``z_max``), ``"agglomerate"`` otherwise.
    """
    if not len(flagged):
        return np.zeros(0, dtype=object)
    r = flagged["reason"].astype(str).to_numpy()
    z = flagged["z_log_area"].to_numpy(float)
    only_border = (r == "border") & ~(np.nan_to_num(z, nan=0.0) > z_max)
    return np.where(only_border, "cavity", "agglomerate").astype(object)


def rescue_flagged(labels, kept_labels, flagged_labels, pairs, *, flat_index, visible,
                   foil_masks, min_surface_fraction: float, min_shared_points: int,
                   min_shared_fraction: float) -> tuple[list, np.ndarray]:
    """Flagged objects that are cavitation on the foil: stereo-matched and on the surface.

    A flagged object (size z-score / RANSAC / elongated / border) is kept iff (a) its pixels
    lie on the projected foil in its view (share >= ``min_surface_fraction``: reflections on
    the window and the region off the foil fail) and (b) it has a partner in the other view
    covering the same foil area: the surface points inside both objects (the points are the
    calibrated geometry, so this is the homography + the epipolar constraint applied to every
    point of the object, robust for extended or border-cut objects whose centroids do not
    correspond) are >= ``min_shared_fraction`` of the smaller object's points and >=
    ``min_shared_points``; mutual best partners, one-to-one. Partners are the objects left
    unmatched by the centroid matching (flagged or kept), at least one side flagged.

    Parameters
    ----------
    labels : (label image 1, label image 2)
        Every segmented object of each corrected view, (rows, cols) int, 0 = background.
    kept_labels, flagged_labels : (array 1, array 2)
        Labels of the kept (single-cavity) objects, in increasing order, and of the flagged
        objects of each view.
    pairs : (K, 2) int ndarray
        The centroid matches as row indices into ``kept_labels`` (cam1, cam2).
    flat_index : (flat index 1, flat index 2)
        ``SurfaceProjection.flat_index`` of the surface points in each view.
    visible : (N,) bool ndarray
        Surface points inside both images.
    foil_masks : (mask 1, mask 2)
        :func:`foil_mask` of each view.
    min_surface_fraction, min_shared_points, min_shared_fraction
        The thresholds above ([-], [points], [-]).

    Returns
    -------
    rescued : [array 1, array 2]
        Per view, the flagged labels rescued (increasing).
    rescued_pairs : (M, 2) int64 ndarray
        The rescued stereo objects as (label 1, label 2), by increasing label 1.

    Examples
    --------
    One flagged object in each view covering the same four surface points:

    >>> import numpy as np
    >>> lab = np.zeros((1, 6), np.int32); lab[0, 1:5] = 1
    >>> flat = np.arange(6); mask = np.ones((1, 6), bool); vis = np.ones(6, bool)
    >>> none = np.zeros(0, np.int64)
    >>> r, pr = rescue_flagged((lab, lab), (none, none), (np.array([1]), np.array([1])),
    ...                        np.zeros((0, 2), np.int64), flat_index=(flat, flat), visible=vis,
    ...                        foil_masks=(mask, mask), min_surface_fraction=0.5,
    ...                        min_shared_points=3, min_shared_fraction=0.5)
    >>> pr.tolist(), [v.tolist() for v in r]
    ([[1, 1]], [[1], [1]])
    """
    both = np.asarray(visible, bool)
    empty = ([np.zeros(0, np.int64), np.zeros(0, np.int64)], np.zeros((0, 2), np.int64))
    kept_labels = [np.asarray(k, np.int64).reshape(-1) for k in kept_labels]
    flagged_labels = [np.asarray(f, np.int64).reshape(-1) for f in flagged_labels]
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    if not (len(flagged_labels[0]) or len(flagged_labels[1])):
        return empty
    samp, ok_obj, is_flag = [], [], []
    for k in range(2):
        lab = np.asarray(labels[k])
        nl = int(max([lab.max()] + [d.max() for d in (kept_labels[k], flagged_labels[k])
                                    if len(d)])) + 1
        s = np.zeros(len(both), np.int64)
        s[both] = lab.ravel()[np.asarray(flat_index[k], np.int64)[both]]
        samp.append(s)
        area = np.bincount(lab.ravel(), minlength=nl).astype(float)
        on = np.bincount(lab[np.asarray(foil_masks[k], bool)], minlength=nl).astype(float)
        frac = on / np.maximum(area, 1.0)
        flag = np.zeros(nl, bool)
        flag[flagged_labels[k]] = True
        avail = flag.copy()
        avail[kept_labels[k]] = True
        avail[kept_labels[k][pairs[:, k]]] = False
        avail[0] = False
        ok_obj.append(avail & (frac >= min_surface_fraction))
        is_flag.append(flag)
    s1, s2 = samp
    sel = (s1 > 0) & (s2 > 0)
    if not sel.any():
        return empty
    n1 = np.bincount(s1[s1 > 0], minlength=len(ok_obj[0]))
    n2 = np.bincount(s2[s2 > 0], minlength=len(ok_obj[1]))
    m2 = len(ok_obj[1])
    code, cnt = np.unique(s1[sel] * m2 + s2[sel], return_counts=True)
    l1, l2 = code // m2, code % m2
    good = (ok_obj[0][l1] & ok_obj[1][l2] & (is_flag[0][l1] | is_flag[1][l2])
            & (cnt >= min_shared_points)
            & (cnt >= min_shared_fraction * np.minimum(n1[l1], n2[l2])))
    df = pd.DataFrame({"l1": l1[good], "l2": l2[good], "n": cnt[good]})
    if not len(df):
        return empty
    df = df.sort_values(["n", "l1", "l2"], ascending=[False, True, True], kind="stable")
    best1 = df.drop_duplicates("l1")            # each object's best partner, then mutual
    best2 = df.drop_duplicates("l2")
    mutual = best1.merge(best2, on=["l1", "l2", "n"]).sort_values("l1")
    pr_ = mutual[["l1", "l2"]].to_numpy(np.int64)
    out = [np.setdiff1d(np.unique(pr_[:, k]), kept_labels[k]).astype(np.int64) for k in range(2)]
    return out, pr_


def relabel_in_order(labels, order) -> np.ndarray:
    """Label image with the old labels ``order`` renumbered 1..len(order), others 0.

    Parameters
    ----------
    labels : (rows, cols) int ndarray
        Label image (0 = background).
    order : (K,) int ndarray
        Old labels in their new order (new label of ``order[j]`` is j + 1).

    Returns
    -------
    (rows, cols) int32 ndarray (input unchanged).
    """
    lab = np.asarray(labels)
    order = np.asarray(order, np.int64).reshape(-1)
    lut = np.zeros(int(max(lab.max(initial=0), order.max() if len(order) else 0)) + 1, np.int32)
    lut[order] = np.arange(1, len(order) + 1, dtype=np.int32)
    return np.take(lut, lab)                     # a gather (faster than lut[lab])


def stereo_objects(labels, kept, flagged, pairs, rescued, rescued_pairs, *, z_max: float):
    """The objects of both views after the rescue: kept cavities, then the rescued ones.

    Parameters
    ----------
    labels : (label image 1, label image 2)
        Every segmented object of each view.
    kept, flagged : (DataFrame 1, DataFrame 2)
        The filter's single cavities (sorted by ``label``) and flagged objects (``reason``,
        ``z_log_area``) of each view, as from :func:`cavilib.segment.filter_objects`.
    pairs : (K, 2) int ndarray
        Centroid matches as row indices into ``kept``.
    rescued, rescued_pairs
        :func:`rescue_flagged`'s output.
    z_max : float
        The filter's size z-score threshold (:func:`outlier_kind`).

    Returns
    -------
    objects : [DataFrame 1, DataFrame 2]
        Per view the kept rows (``kind="cavity"``) then the rescued ones (their
        :func:`outlier_kind`); row j is the new label j + 1.
    labels : [image 1, image 2]
        The label images renumbered accordingly (others 0).
    pairs : (K + M, 2) int64 ndarray
        Every stereo pair in new labels: the centroid matches, then the rescued pairs.
    """
    objs, labs, new_of = [], [], []
    for k in range(2):
        kk = kept[k].assign(kind="cavity", reason="")
        fl = flagged[k].assign(kind=outlier_kind(flagged[k], z_max=z_max))
        extra = (fl.set_index("label").loc[rescued[k]].reset_index() if len(rescued[k])
                 else fl.iloc[:0])
        obj = pd.concat([kk, extra], ignore_index=True)
        order = obj["label"].to_numpy(np.int64)
        labs.append(relabel_in_order(labels[k], order))
        objs.append(obj)
        new_of.append(dict(zip(order.tolist(), range(1, len(order) + 1))))
    out = np.asarray(pairs, np.int64).reshape(-1, 2) + 1   # kept objects: 1..k in label order
    if len(rescued_pairs):
        rp = np.array([[new_of[0][a], new_of[1][b]] for a, b in rescued_pairs], np.int64)
        out = np.concatenate([out, rp]) if len(out) else rp
    return objs, labs, out


def object_columns(cavities: pd.DataFrame, objects) -> pd.DataFrame:
    """Per-view object columns of a cavity table (from :func:`cavity_areas` on the labels of
    :func:`stereo_objects`): ``area1_px``, ``area2_px``, ``kind`` ("agglomerate" when either
    view's object is one) and ``touches_border`` (either view's object touches the image edge).
    Returns a new table."""
    cav = cavities.copy()
    o1, o2 = objects
    r1 = cav["label1"].to_numpy(np.int64) - 1 if len(cav) else np.zeros(0, np.int64)
    r2 = cav["label2"].to_numpy(np.int64) - 1 if len(cav) else np.zeros(0, np.int64)
    cav["area1_px"] = o1["area_px"].to_numpy()[r1]
    cav["area2_px"] = o2["area_px"].to_numpy()[r2]
    agg = (o1["kind"].to_numpy(object)[r1] == "agglomerate") | \
          (o2["kind"].to_numpy(object)[r2] == "agglomerate")
    cav["kind"] = np.where(agg, "agglomerate", "cavity").astype(object)
    cav["touches_border"] = (o1["touches_border"].to_numpy(bool)[r1]
                             | o2["touches_border"].to_numpy(bool)[r2])
    return cav


def resolution_element_mm2(px, grid_shape, area_mm2, visible) -> float | None:
    """The foil area imaged by one pixel [mm²] (Table 3's resolution element).

    Per cell of the surface grid, the cell's area on the foil over the area of its image (the
    quadrilateral of its four projected corners) [px²], median over the cells whose corners are
    all ``visible``. Independent of the grid's spacing (unlike the area per distinct pixel hit,
    which a grid coarser than the pixels caps at the grid element).

    Parameters
    ----------
    px : (N, 2) ndarray
        Projected grid points [px], row-major over ``grid_shape``.
    grid_shape : (int, int)
    area_mm2 : (N,) ndarray
        Area element of each point [mm²].
    visible : (N,) bool ndarray

    Returns
    -------
    float or None (no visible cell).
    """
    ny, nx = grid_shape
    if ny < 2 or nx < 2:
        return None
    P = np.asarray(px, float).reshape(ny, nx, 2)
    A = np.asarray(area_mm2, float).reshape(ny, nx)
    V = np.asarray(visible, bool).reshape(ny, nx)
    a, b, c, d = P[:-1, :-1], P[:-1, 1:], P[1:, 1:], P[1:, :-1]
    u, v = c - a, d - b
    img = 0.5 * np.abs(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])   # quadrilateral [px²]
    cell = 0.25 * (A[:-1, :-1] + A[:-1, 1:] + A[1:, 1:] + A[1:, :-1])
    ok = V[:-1, :-1] & V[:-1, 1:] & V[1:, 1:] & V[1:, :-1] & (img > 0)
    return float(np.median(cell[ok] / img[ok])) if ok.any() else None
