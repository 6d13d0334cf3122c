"""Image dewarping: vacuum -> atmospheric homographies (paper §3.3, Eq. 4).

Under vacuum the tunnel window bulges and the images deform. With ``m'`` the pattern corners seen
at atmospheric pressure and ``m`` the same corners under vacuum (same camera, same pattern pose),
the paper fits a homography

    m = H · m'                                                              (Eq. 4)

so that a vacuum image can be remapped into the atmospheric geometry for which the calibration
holds. This module fits ``H`` (least squares or RANSAC), reports the residuals before and after,
maps points back (``m' = H⁻¹ m``), and builds ``cv2.remap`` lookup maps once so that every frame
of a video is dewarped (optionally together with lens undistortion) by one ``remap`` call.

Conventions: pixels are (x, y) = (column, row) as in OpenCV; image sizes are (width, height);
images are arrays of shape (rows, cols[, channels]).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

import pandas as pd

from . import calibration as cal
from .errors import InputError, ParamsError
from .io import read_image
from .matching import estimate_homography_between_cameras, undistorted_pixels
from .optics import Camera, distort_normalized

__all__ = [
    "HomographyResiduals", "RemapMaps", "fit_homography", "apply_homography", "dewarp_points",
    "homography_residuals", "dewarp_map", "undistort_dewarp_map", "dewarp_image",
    "detect_board", "detect_pairs", "board_corner_deviation", "fit_dewarp",
    "reprojection_check", "camera_to_camera_homography", "residual_rows", "ESTIMATORS",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HomographyResiduals:
    """Point residuals of a dewarping homography.

    Attributes
    ----------
    before_px : (N,) ndarray
        |m - m'|, the displacement the vacuum caused, per corner [px].
    after_px : (N,) ndarray
        |m - H m'|, what is left after the homography, per corner [px].
    inliers : (N,) ndarray of bool
        Corners used by the fit (all True for least squares).
    """

    before_px: np.ndarray
    after_px: np.ndarray
    inliers: np.ndarray

    @property
    def mean_before_px(self) -> float:
        """Mean displacement before dewarping [px]."""
        return float(np.mean(self.before_px))

    @property
    def max_before_px(self) -> float:
        """Largest displacement before dewarping [px]."""
        return float(np.max(self.before_px))

    @property
    def mean_after_px(self) -> float:
        """Mean residual after dewarping, over the inliers [px]."""
        return float(np.mean(self.after_px[self.inliers]))

    @property
    def max_after_px(self) -> float:
        """Largest residual after dewarping, over the inliers [px]."""
        return float(np.max(self.after_px[self.inliers]))

    @property
    def n_inliers(self) -> int:
        """Number of corners the fit kept."""
        return int(np.count_nonzero(self.inliers))

    def to_dict(self) -> dict:
        """The summary numbers (mean / max before and after [px], inlier count)."""
        return {"mean_before_px": self.mean_before_px, "max_before_px": self.max_before_px,
                "mean_after_px": self.mean_after_px, "max_after_px": self.max_after_px,
                "n_inliers": self.n_inliers, "n_points": int(len(self.before_px))}


@dataclass(frozen=True)
class RemapMaps:
    """Lookup maps for ``cv2.remap``, built once and reused for every frame.

    Attributes
    ----------
    map_x, map_y : (rows, cols) float32 ndarray
        Source column / row [px] sampled by each output pixel.
    src_size : tuple of int
        (width, height) of the images the maps must be applied to [px].
    """

    map_x: np.ndarray
    map_y: np.ndarray
    src_size: tuple

    @property
    def out_size(self) -> tuple:
        """(width, height) of the remapped images [px]."""
        return (int(self.map_x.shape[1]), int(self.map_x.shape[0]))


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

def _as_points(px, name: str) -> np.ndarray:
    a = np.asarray(px, dtype=float)
    if a.ndim == 3 and a.shape[1] == 1:  # OpenCV's (N, 1, 2)
        a = a[:, 0, :]
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"`{name}` must be an (N, 2) array of pixels (x, y); got shape "
                         f"{np.shape(px)}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"`{name}` contains NaN or infinite coordinates; drop undetected corners "
                         "before fitting")
    return a


def _as_homography(H, name: str = "H") -> np.ndarray:
    H = np.asarray(H, dtype=float)
    if H.shape != (3, 3) or not np.all(np.isfinite(H)):
        raise InputError(f"`{name}` must be a finite 3x3 homography; got shape {H.shape}")
    if abs(np.linalg.det(H)) < 1e-12 * max(1.0, np.abs(H).max() ** 3):
        raise InputError(f"`{name}` is singular and cannot be inverted; refit it from more "
                         "well-spread corners")
    return H


def _as_size(image_size, name: str = "image_size") -> tuple:
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise InputError(f"`{name}` must be (width, height) in pixels; "
                         f"got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise InputError(f"`{name}` must be positive (width, height); got {image_size!r}")
    return (w, h)


def apply_homography(px, H) -> np.ndarray:
    """Apply a homography to pixels: ``m = H · m'`` in homogeneous coordinates.

    Parameters
    ----------
    px : (N, 2) ndarray
        Pixels (x, y) = (col, row) [px].
    H : (3, 3) ndarray
        Homography.

    Returns
    -------
    (N, 2) ndarray of mapped pixels [px].
    """
    p = _as_points(px, "px")
    H = np.asarray(H, dtype=float)
    q = p @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:3]


# --------------------------------------------------------------------------------------------
# fitting
# --------------------------------------------------------------------------------------------

def homography_residuals(m_atm, m_vac, H, *, inliers=None) -> HomographyResiduals:
    """Residuals of a homography on (possibly held-out) corner pairs.

    Parameters
    ----------
    m_atm : (N, 2) ndarray
        Corners at atmospheric pressure m' [px].
    m_vac : (N, 2) ndarray
        The same corners under vacuum m [px].
    H : (3, 3) ndarray
        Homography with m = H m'.
    inliers : (N,) bool ndarray, optional
        Mask of the corners to summarise (default all).

    Returns
    -------
    HomographyResiduals
    """
    a = _as_points(m_atm, "m_atm")
    v = _as_points(m_vac, "m_vac")
    if a.shape != v.shape:
        raise InputError(f"`m_atm` has {len(a)} corners but `m_vac` has {len(v)}; pass the same "
                         "corners in the same order")
    H = _as_homography(H)
    before = np.linalg.norm(v - a, axis=1)
    after = np.linalg.norm(v - apply_homography(a, H), axis=1)
    mask = np.ones(len(a), bool) if inliers is None else np.asarray(inliers, bool).reshape(-1)
    if mask.shape != (len(a),) or not mask.any():
        raise InputError("`inliers` must be a non-empty boolean mask with one entry per corner")
    return HomographyResiduals(before_px=before, after_px=after, inliers=mask)


def fit_homography(m_atm, m_vac, *, method: str = "ransac", ransac_threshold_px: float = 1.0,
                   max_iters: int = 5000, confidence: float = 0.999):
    """Fit the dewarping homography ``m = H · m'`` (Eq. 4) from matched pattern corners.

    Parameters
    ----------
    m_atm : (N, 2) ndarray
        Pattern corners m' at atmospheric pressure [px], (x, y) = (col, row).
    m_vac : (N, 2) ndarray
        The same corners m under vacuum, same order [px].
    method : {"ransac", "lstsq"}
        ``"lstsq"``: all corners, normalised DLT refined by Levenberg-Marquardt on the
        reprojection error (``cv2.findHomography(method=0)``). ``"ransac"``: ``cv2.RANSAC``
        rejects gross outliers (mis-detected corners), then refines on the inliers.
    ransac_threshold_px : float
        RANSAC inlier threshold on |m - H m'| [px].
    max_iters : int
        RANSAC iterations.
    confidence : float
        RANSAC confidence, in (0, 1).

    Returns
    -------
    H : (3, 3) ndarray
        Homography normalised to H[2, 2] = 1.
    residuals : HomographyResiduals
        |m - m'| and |m - H m'| per corner [px], the inlier mask, means and maxima.

    Raises
    ------
    InputError
        Fewer than 4 corner pairs, mismatched arrays, or a degenerate (e.g. collinear) set.
    ParamsError
        Unknown ``method`` or a non-positive threshold.
    """
    a = _as_points(m_atm, "m_atm")
    v = _as_points(m_vac, "m_vac")
    if a.shape != v.shape:
        raise InputError(f"`m_atm` has {len(a)} corners but `m_vac` has {len(v)}; pass the same "
                         "corners in the same order")
    if len(a) < 4:
        raise InputError(f"a homography needs at least 4 matched corners; got {len(a)} in "
                         "`m_atm`/`m_vac` — detect the pattern in both images first")
    if method == "lstsq":
        flag = 0
    elif method == "ransac":
        flag = cv2.RANSAC
        if not ransac_threshold_px > 0:
            raise ParamsError(f"`ransac_threshold_px` must be > 0 px; got {ransac_threshold_px}")
    else:
        raise ParamsError(f"`method` must be 'ransac' or 'lstsq'; got {method!r}")
    H, mask = cv2.findHomography(a.reshape(-1, 1, 2), v.reshape(-1, 1, 2), method=flag,
                                 ransacReprojThreshold=float(ransac_threshold_px),
                                 maxIters=int(max_iters), confidence=float(confidence))
    if H is None or not np.all(np.isfinite(H)) or abs(H[2, 2]) < 1e-15:
        raise InputError(f"no homography could be fitted to the {len(a)} corners (are they "
                         "collinear or all coincident?); use a pattern that fills the view")
    H = H / H[2, 2]
    inliers = np.ones(len(a), bool) if mask is None else mask.reshape(-1).astype(bool)
    if method == "lstsq":
        inliers[:] = True
    res = homography_residuals(a, v, H, inliers=inliers)
    log.debug("homography fit (%s): %d/%d inliers, mean residual %.4f px -> %.4f px", method,
              res.n_inliers, len(a), res.mean_before_px, res.mean_after_px)
    return H, res


def dewarp_points(px, H) -> np.ndarray:
    """Map vacuum pixels back to atmospheric geometry, ``m' = H⁻¹ m``.

    Parameters
    ----------
    px : (N, 2) ndarray
        Pixels in the vacuum image, (x, y) = (col, row) [px].
    H : (3, 3) ndarray
        Dewarping homography with m = H m' (from :func:`fit_homography`).

    Returns
    -------
    (N, 2) ndarray of pixels in the atmospheric geometry [px].
    """
    H = _as_homography(H)
    return apply_homography(px, np.linalg.inv(H))


# --------------------------------------------------------------------------------------------
# image remapping
# --------------------------------------------------------------------------------------------

def _pixel_grid(image_size):
    w, h = image_size
    xs, ys = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def dewarp_map(H, image_size, *, src_size=None) -> RemapMaps:
    """Lookup maps that remap a vacuum image into the atmospheric geometry.

    Output pixel m' samples the vacuum image at H · m', so ``dewarp_image(vac, maps)`` is the
    image the camera would have seen at atmospheric pressure.

    Parameters
    ----------
    H : (3, 3) ndarray
        Dewarping homography with m = H m'.
    image_size : tuple of int
        (width, height) of the output image [px].
    src_size : tuple of int, optional
        (width, height) of the vacuum images the maps will be applied to (default
        ``image_size``).

    Returns
    -------
    RemapMaps
        float32 maps for ``cv2.remap``.
    """
    H = _as_homography(H)
    size = _as_size(image_size)
    src = size if src_size is None else _as_size(src_size, "src_size")
    q = apply_homography(_pixel_grid(size), H)
    w, h = size
    return RemapMaps(map_x=q[:, 0].reshape(h, w).astype(np.float32),
                     map_y=q[:, 1].reshape(h, w).astype(np.float32), src_size=src)


def undistort_dewarp_map(camera: Camera, H, image_size=None, *, src_size=None) -> RemapMaps:
    """Lookup maps that undistort and dewarp a vacuum image in one ``remap``.

    The output is the ideal pinhole image in atmospheric geometry: output pixel p (ideal, with
    the camera's K and no distortion) -> normalised ``K⁻¹ p`` -> the camera's distortion gives
    the atmospheric raw pixel m' -> the vacuum raw pixel H · m' is sampled. Images corrected this
    way can be used directly with the pinhole model (``Camera`` with zero distortion), as the paper
    does before the shape-by-silhouette step (§3.5.1).

    Parameters
    ----------
    camera : Camera
        The calibrated camera (calibration valid at atmospheric pressure).
    H : (3, 3) ndarray or None
        Dewarping homography with m = H m'; None means no dewarping (undistortion only).
    image_size : tuple of int, optional
        (width, height) of the output image [px]; default ``camera.image_size``.
    src_size : tuple of int, optional
        (width, height) of the input images [px]; default ``camera.image_size``.

    Returns
    -------
    RemapMaps
    """
    if not isinstance(camera, Camera):
        raise InputError(f"`camera` must be a cavilib.optics.Camera; got {type(camera).__name__}")
    Hm = np.eye(3) if H is None else _as_homography(H)
    size = _as_size(camera.image_size if image_size is None else image_size)
    src = _as_size(camera.image_size if src_size is None else src_size, "src_size")
    grid = _pixel_grid(size)
    Kinv = np.linalg.inv(camera.K)
    xy = grid @ Kinv[:2, :2].T + Kinv[:2, 2]  # K is affine (last row 0 0 1)
    m_atm = distort_normalized(xy, camera)
    q = apply_homography(m_atm, Hm)
    w, h = size
    return RemapMaps(map_x=q[:, 0].reshape(h, w).astype(np.float32),
                     map_y=q[:, 1].reshape(h, w).astype(np.float32), src_size=src)


def dewarp_image(image, maps: RemapMaps, *, interpolation: int = cv2.INTER_LINEAR,
                 border_value: float = 0.0) -> np.ndarray:
    """Remap one image with prebuilt maps (:func:`dewarp_map`, :func:`undistort_dewarp_map`).

    Parameters
    ----------
    image : (rows, cols[, channels]) ndarray
        A vacuum image of size ``maps.src_size``.
    maps : RemapMaps
    interpolation : int
        OpenCV interpolation flag (default bilinear).
    border_value : float
        Value of output pixels that sample outside the input image.

    Returns
    -------
    ndarray of shape (out rows, out cols[, channels]), same dtype as ``image``.

    Raises
    ------
    InputError
        The image size differs from the one the maps were built for.
    """
    if not isinstance(maps, RemapMaps):
        raise InputError("`maps` must come from dewarp_map() or undistort_dewarp_map()")
    img = np.asarray(image)
    if img.ndim not in (2, 3):
        raise InputError(f"`image` must be (rows, cols) or (rows, cols, channels); got shape "
                         f"{img.shape}")
    w, h = maps.src_size
    if img.shape[:2] != (h, w):
        raise InputError(f"`image` is {img.shape[1]}x{img.shape[0]} px (width x height) but the "
                         f"maps were built for {w}x{h}; rebuild the maps with "
                         "src_size=(width, height) of these images")
    if img.dtype == bool:
        raise InputError("`image` is boolean; convert it to uint8 before remapping")
    return cv2.remap(img, maps.map_x, maps.map_y, interpolation=interpolation,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)


# --------------------------------------------------------------------------------------------
# pattern pairs, the fit of Eq. 4 and its checks (paper §3.3, Table 3)
# --------------------------------------------------------------------------------------------

#: the estimators of Eq. 4 fitted side by side
ESTIMATORS = ("ransac", "lstsq")


def _read_sized(path, size: list) -> np.ndarray:
    img = read_image(path)
    s = (int(img.shape[1]), int(img.shape[0]))
    if not size:
        size.append(s)
    elif s != size[0]:
        raise InputError(f"{path}: image is {s[0]}x{s[1]} px but the other dewarp images are "
                         f"{size[0][0]}x{size[0][1]} px (width x height); every pattern image of "
                         "both cameras must come from the same sensor size")
    return img


def detect_board(path, inner_corners, size: list, *, required: bool, subpix_window=None):
    """Chessboard corners of one image file (board order) [px], or None when not found.

    ``size`` is the shared [(width, height)] of the images seen so far (filled on the first);
    ``required``: raise :class:`InputError` naming the file when the board is not found.
    """
    c = cal.detect_corners(_read_sized(path, size), inner_corners=inner_corners,
                           subpix_window=subpix_window)
    if c is None and required:
        nc, nr = inner_corners
        raise InputError(f"{path}: no chessboard of {nc}x{nr} inner corners found; every dewarp "
                         "pattern image must show the whole board (check the file, or "
                         "`calibration.board.inner_corners`)")
    return c


def detect_pairs(atm_files, vac_files, *, inner_corners, size: list | None = None,
                 camera: str = "cam1", corner_tol: float = cal.CORNER_TOL_SQUARES,
                 dropped: list | None = None, subpix_window=None) -> tuple[list, list]:
    """Corners of atmospheric/vacuum pairs of one camera, matched corner by corner.

    Parameters
    ----------
    atm_files, vac_files : list of path
        The k-th atmospheric image and the k-th vacuum image show the same board pose.
    inner_corners : (int, int)
    size : list, optional
        Shared [(width, height)] of the images seen so far (filled on the first image); every
        image must have this size.
    camera : str
        Label used in messages.
    corner_tol : float
        Per-corner check (:func:`cavilib.calibration.corner_model_residuals`): a pair with a
        corner further than this from the board model [squares] is dropped.
    dropped : list, optional
        Filled with one line per dropped pair (files and reason).

    Returns
    -------
    m_atm, m_vac : lists of (N, 2) ndarray [px]

    Raises
    ------
    InputError
        Unequal counts, the board not found in an image, images of different size, or corners of
        a pair that do not correspond (different board poses).
    """
    size = [] if size is None else size
    if len(atm_files) != len(vac_files):
        raise InputError(f"{camera}: {len(atm_files)} atmospheric but {len(vac_files)} vacuum "
                         "images; pairs are matched by frame number or sorted file name")
    m_atm, m_vac = [], []
    for fa, fv in zip(atm_files, vac_files):
        a = detect_board(fa, inner_corners, size, required=True, subpix_window=subpix_window)
        v = detect_board(fv, inner_corners, size, required=True, subpix_window=subpix_window)
        spacing = float(np.median(np.linalg.norm(np.diff(a, axis=0), axis=1)))
        if np.median(np.linalg.norm(v - a, axis=1)) > 0.25 * spacing:
            if np.median(np.linalg.norm(v[::-1] - a, axis=1)) <= 0.25 * spacing:
                v = v[::-1].copy()
            else:
                raise InputError(f"{camera}: the corners of {fa} and {fv} are more than a quarter "
                                 "square apart; an atmospheric/vacuum pair must show the same "
                                 "board pose (check the file names: pairs are matched by frame "
                                 "number)")
        worst = max(board_corner_deviation(a, inner_corners), board_corner_deviation(v, inner_corners))
        if worst > corner_tol:
            msg = (f"{fa.name if hasattr(fa, 'name') else fa} / "
                   f"{fv.name if hasattr(fv, 'name') else fv}: a corner lies {worst:.2f} squares "
                   f"from the board model (> {corner_tol}); pair dropped")
            log.warning("%s: %s", camera, msg)
            if dropped is not None:
                dropped.append(f"{camera}: {msg}")
            continue
        m_atm.append(a)
        m_vac.append(v)
    if not m_atm:
        raise InputError(f"{camera}: every atmospheric/vacuum pair failed the per-corner check "
                         f"(first {atm_files[0]}); check the images or raise "
                         "`calibration.corners.max_model_squares`")
    return m_atm, m_vac


def board_corner_deviation(c, inner_corners) -> float:
    """Worst corner's distance from the board model, in median square spacings [-]."""
    nc, nr = inner_corners
    g = np.asarray(c, float).reshape(nr, nc, 2)
    spacing = float(np.median(np.r_[np.linalg.norm(np.diff(g, axis=1), axis=2).ravel(),
                                    np.linalg.norm(np.diff(g, axis=0), axis=2).ravel()]))
    return float(cal.corner_model_residuals(c, inner_corners).max()) / spacing


def fit_dewarp(m_atm, m_vac, *, camera: str = "cam1", ransac_threshold_px: float = 1.0) -> dict:
    """Fit Eq. 4, m = H m', to all corners of a camera's fit pairs, by RANSAC and least squares.

    Parameters
    ----------
    m_atm, m_vac : list of (N, 2) ndarray, or (N, 2) ndarray
        Atmospheric corners m' and vacuum corners m [px], same order.
    camera : str
        Label used in messages.
    ransac_threshold_px : float
        RANSAC inlier threshold [px].

    Returns
    -------
    dict
        {"ransac"|"lstsq": (H, HomographyResiduals)}.
    """
    a = np.vstack(m_atm) if isinstance(m_atm, (list, tuple)) else np.asarray(m_atm, float)
    v = np.vstack(m_vac) if isinstance(m_vac, (list, tuple)) else np.asarray(m_vac, float)
    if len(a) < 4 or len(v) < 4:
        raise InputError(f"{camera}: only {min(len(a), len(v))} matched corners in the dewarp fit "
                         "pairs; the homography of Eq. 4 needs at least 4 (give pattern images "
                         "where the board is found, `dewarp.images`)")
    if a.shape != v.shape:
        raise InputError(f"{camera}: {len(a)} atmospheric corners but {len(v)} vacuum corners")
    return {m: fit_homography(a, v, method=m, ransac_threshold_px=ransac_threshold_px)
            for m in ESTIMATORS}


def _table3_stats(errors: pd.DataFrame, square_mm: float) -> dict:
    s = cal.heldout_statistics(errors)
    return {"mean_mm": s["mean_abs_mm"], "max_mm": s["max_mm"],
            "mean_pct": 100.0 * s["mean_abs_mm"] / square_mm, "max_pct": s["max_pct"],
            "mean_signed_mm": s["mean_mm"], "std_mm": s["std_mm"], "n": s["n"]}


def reprojection_check(calib, H: dict, px1_list, px2_list, *, inner_corners,
                       square_mm: float) -> tuple[dict, dict]:
    """The total reprojection rows of Table 3: held-out errors with and without dewarping.

    Parameters
    ----------
    calib : StereoCalibration
        Calibration valid at atmospheric pressure (stage 01).
    H : dict
        {"cam1": H1, "cam2": H2} with m = H m'.
    px1_list, px2_list : list of (N, 2) ndarray
        Corners of stereo pattern pairs taken under vacuum [px], board order.
    inner_corners : (int, int)
    square_mm : float
        Square of the board [mm].

    Returns
    -------
    stats : dict
        {"with_dewarp"|"without_dewarp": {mean_mm (mean |e|), max_mm (max |e|), mean_pct,
        max_pct, mean_signed_mm, std_mm, n}}.
    errors : dict
        {"with_dewarp"|"without_dewarp": DataFrame of adjacent-corner errors}.
    """
    obj = cal.board_object_points(inner_corners, square_mm)
    d1 = [dewarp_points(p, H["cam1"]) for p in px1_list]
    d2 = [dewarp_points(p, H["cam2"]) for p in px2_list]
    errors = {"with_dewarp": cal.heldout_errors(calib, obj, d1, d2, square_mm=square_mm),
              "without_dewarp": cal.heldout_errors(calib, obj, px1_list, px2_list,
                                                   square_mm=square_mm)}
    return {k: _table3_stats(e, square_mm) for k, e in errors.items()}, errors


def camera_to_camera_homography(calib, H: dict, px1_list, px2_list, *,
                                ransac_px: float = 10.0) -> tuple[np.ndarray, dict]:
    """The rough homography ideal cam1 px -> ideal cam2 px used to match points (§3.4).

    Corners of the vacuum stereo pairs are dewarped (m' = H⁻¹ m) and undistorted to ideal pinhole
    pixels of the calibrated cameras (K [undistort(m'), 1]), then ``cv2.findHomography`` (RANSAC,
    ``ransac_px``) maps camera 1 onto camera 2. The pattern moves through a volume, so no single
    homography is exact: the transfer residuals are reported with it.

    Returns
    -------
    H12 : (3, 3) ndarray
    report : dict
        ``n_points``, ``n_inliers``, ``median_transfer_px``, ``p95_transfer_px``,
        ``max_transfer_px`` (over all points).
    """
    q1 = np.vstack([undistorted_pixels(dewarp_points(p, H["cam1"]), calib.cam1) for p in px1_list])
    q2 = np.vstack([undistorted_pixels(dewarp_points(p, H["cam2"]), calib.cam2) for p in px2_list])
    if len(q1) < 4:
        raise InputError(f"only {len(q1)} stereo corners under vacuum; the camera-to-camera "
                         "homography needs at least 4")
    H12, inl = estimate_homography_between_cameras(q1, q2, ransac_px=ransac_px,
                                                   return_inliers=True)
    t = np.hstack([q1, np.ones((len(q1), 1))]) @ H12.T
    d = np.linalg.norm(t[:, :2] / t[:, 2:3] - q2, axis=1)
    return H12, {"n_points": int(len(q1)), "n_inliers": int(inl.sum()),
                 "median_transfer_px": float(np.median(d)),
                 "p95_transfer_px": float(np.percentile(d, 95)), "max_transfer_px": float(d.max()),
                 "ransac_px": float(ransac_px)}


def residual_rows(camera, set_name, estimator, m_atm_list, m_vac_list, H, inliers=None):
    """One row per corner: the displacement m - m' before and m - H m' after dewarping [px]."""
    a, v = np.vstack(m_atm_list), np.vstack(m_vac_list)
    pair = np.concatenate([np.full(len(x), k) for k, x in enumerate(m_atm_list)])
    Ha = np.hstack([a, np.ones((len(a), 1))]) @ H.T
    Ha = Ha[:, :2] / Ha[:, 2:3]
    before, after = v - a, v - Ha
    return pd.DataFrame({
        "camera": camera, "set": set_name, "estimator": estimator, "pair": pair,
        "x_px": a[:, 0], "y_px": a[:, 1], "dx_before_px": before[:, 0],
        "dy_before_px": before[:, 1], "dx_after_px": after[:, 0], "dy_after_px": after[:, 1],
        "before_px": np.linalg.norm(before, axis=1), "after_px": np.linalg.norm(after, axis=1),
        "inlier": np.ones(len(a), bool) if inliers is None else inliers})
