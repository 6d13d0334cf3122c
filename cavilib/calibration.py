"""Stereo calibration: chessboard detection, the 8 distortion models (Table 2), held-out statistics.

The paper (§3.2) calibrates the stereo pair on one set of chessboard images and tests it on a
second, held-out set: the corners of each held-out pair are triangulated and every distance between
adjacent corners is compared with the true square size. The distribution of these errors (not only
its mean: its spread, its shape and its outliers) selects the distortion model among the 8
combinations of Table 2.

Conventions
-----------
* ``inner_corners = (n_cols, n_rows)`` is OpenCV's ``patternSize``: inner corners per board row and
  per board column. Board points are listed row-major (x fastest), as OpenCV returns them.
* The calibrated world frame is camera 1's frame: ``cam1.R = I``, ``cam1.T = 0``; ``cam2.R, cam2.T``
  are OpenCV's stereo ``R, T`` (``X2 = R X1 + T``) [mm].
* Corner order, right by construction: :func:`detect_corners` labels the corners as the physical
  board, not along an image direction: a right-handed grid whose first square (between corners
  0, 1, n_cols and n_cols + 1) is dark. A board whose ``n_cols + n_rows`` is odd (9 x 6) has
  different colours at its two ends, so every view of it gets the same labels whatever its turn
  in the image. A board that a half turn maps onto itself (8 x 6, :func:`board_is_symmetric`)
  is ordered along ``reference_direction`` and then per stereo pair (the second view runs as the
  first); :func:`orient_pairs` checks every pair against the epipolar geometry of all pairs and
  re-orients or refuses it. ChArUco boards (:func:`detect_charuco`) are labelled by their
  markers. Square boards (4-fold ambiguity) are rejected.
* Pairing: the two images of a pair share the frame number in their names
  (:func:`cavilib.io.pair_stereo_files`); pairs whose views disagree are named and dropped.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy import stats as _sps

from .errors import InputError, ParamsError
from .optics import Camera, triangulate

__all__ = [
    "DISTORTION_MODELS", "DistortionModel", "StereoCalibration", "board_object_points",
    "detect_corners", "detect_in_files", "calibrate_stereo", "heldout_errors",
    "heldout_statistics", "rank_models", "select_model", "save_calibration", "load_calibration",
    "export_opencv_yaml", "MIN_PAIRS", "BIMODALITY_THRESHOLD", "OUTLIER_MAD_FACTOR",
    "board_is_symmetric", "subpix_window_px", "corner_model_residuals", "orient_pairs",
    "reject_outlier_pairs", "model_spread_pct", "calibration_verdict", "VERDICT_LIMITS",
    "CORNER_TOL_SQUARES", "EPIPOLAR_TOL_PX", "OUTLIER_PAIR_K", "OUTLIER_PAIR_FLOOR_PX",
    "detect_charuco", "charuco_object_points", "split_pairs", "broken_statistics",
]

log = logging.getLogger(__name__)

#: Fewest usable stereo pairs accepted. Zhang's planar method needs 3 views for the 5 pinhole
#: intrinsics; one more view is asked for so that the stereo extrinsics are over-determined.
#: This is a floor, not a recommendation: the paper uses 50 pairs and >= 20 are advisable.
MIN_PAIRS = 4
#: Sarle's bimodality coefficient of the uniform distribution; above it a distribution is
#: called bimodal (a normal one has 1/3).
BIMODALITY_THRESHOLD = 5.0 / 9.0
#: Robust outlier rule: |e - median| > OUTLIER_MAD_FACTOR * 1.4826 * MAD (5 robust sigmas).
OUTLIER_MAD_FACTOR = 5.0
#: Outlier pairs (:func:`reject_outlier_pairs`): rejected above k x the median pair error, never
#: below the floor [px].
OUTLIER_PAIR_K = 3.0
OUTLIER_PAIR_FLOOR_PX = 0.5
#: Per-corner check: a corner further than this many local square spacings from the board model
#: (:func:`corner_model_residuals`) drops its pair. Sound corners lie within ~0.05 squares on
#: OpenCV's real sample set; a corner caught on a neighbouring edge is 0.3-0.5 squares off.
CORNER_TOL_SQUARES = 0.1
#: Epipolar check (:func:`orient_pairs`): floor of the refusal threshold [px] and the multiple of
#: the median pair distance above which a pair is refused.
EPIPOLAR_TOL_PX = 3.0
EPIPOLAR_K = 5.0
_IMAGE_EXT = {".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm", ".ppm"}
_FORMAT = "cavilib.calibration/1"


# --------------------------------------------------------------------------------------------
# Distortion models (Table 2)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DistortionModel:
    """One combination of Table 2.

    Attributes
    ----------
    id : int
        Model number 1..8 of Table 2.
    name : str
        Readable name, e.g. ``"polynomial+rational"``.
    flags : int
        OpenCV calibration flags enabling the extra terms.
    n_coeffs : int
        Number of distortion coefficients it estimates (polynomial 5, +3 rational, +4 thin
        prism, +2 tilted).
    n_dist : int
        Length of the OpenCV distortion vector it needs (5, 8, 12 or 14).
    """

    id: int
    name: str
    flags: int
    n_coeffs: int
    n_dist: int


def _make_models() -> dict:
    parts = {"rational": (cv2.CALIB_RATIONAL_MODEL, 3),
             "thin_prism": (cv2.CALIB_THIN_PRISM_MODEL, 4), "tilted": (cv2.CALIB_TILTED_MODEL, 2)}
    combos = {1: (), 2: ("rational",), 3: ("thin_prism",), 4: ("tilted",),
              5: ("rational", "thin_prism"), 6: ("thin_prism", "tilted"),
              7: ("rational", "tilted"), 8: ("rational", "thin_prism", "tilted")}
    out = {}
    for mid, extra in combos.items():
        flags = 0
        n = 5
        for p in extra:
            flags |= parts[p][0]
            n += parts[p][1]
        n_dist = 14 if "tilted" in extra else 12 if "thin_prism" in extra else \
            8 if "rational" in extra else 5
        out[mid] = DistortionModel(mid, "+".join(("polynomial",) + extra), flags, n, n_dist)
    return out


#: The 8 distortion-model combinations of Table 2, keyed by model number.
DISTORTION_MODELS: dict[int, DistortionModel] = _make_models()


def _model(model) -> DistortionModel:
    if isinstance(model, DistortionModel):
        return model
    try:
        return DISTORTION_MODELS[int(model)]
    except (KeyError, TypeError, ValueError):
        raise ParamsError(f"model={model!r}: the distortion model must be one of 1..8 (Table 2); "
                          "check `calibration.models` (and `calibration.select`)") from None


# --------------------------------------------------------------------------------------------
# Board and detection
# --------------------------------------------------------------------------------------------

def _check_inner(inner_corners) -> tuple[int, int]:
    try:
        nc, nr = (int(v) for v in inner_corners)
    except (TypeError, ValueError):
        raise ParamsError(f"inner_corners={inner_corners!r} must be two integers (cols, rows); "
                          "check `calibration.board.inner_corners`") from None
    if nc < 2 or nr < 2:
        raise ParamsError(f"inner_corners={inner_corners!r}: need at least 2x2 inner corners; "
                          "check `calibration.board.inner_corners`")
    return nc, nr


def board_object_points(inner_corners=(9, 6), square_mm: float = 5.0) -> np.ndarray:
    """Inner-corner coordinates of a chessboard in its own frame.

    Parameters
    ----------
    inner_corners : (int, int)
        Inner corners per row and per column (OpenCV's ``patternSize``) [-].
    square_mm : float
        Side of a square [mm].

    Returns
    -------
    (N, 3) ndarray
        Board points [mm], z = 0, row-major (x fastest), N = n_cols * n_rows.
    """
    nc, nr = _check_inner(inner_corners)
    if not np.isfinite(square_mm) or square_mm <= 0:
        raise ParamsError(f"square_mm={square_mm!r} must be positive; check "
                          "`calibration.board.square_mm`")
    gx, gy = np.meshgrid(np.arange(nc, dtype=float), np.arange(nr, dtype=float))
    return np.column_stack([gx.ravel(), gy.ravel(), np.zeros(nc * nr)]) * [square_mm, square_mm, 1]


def _to_gray8(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[..., 0]
        elif img.shape[2] in (3, 4):
            img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY if img.shape[2] == 3
                               else cv2.COLOR_BGRA2GRAY)
        else:
            raise InputError(f"image has shape {img.shape}: expected (rows, cols) or "
                             "(rows, cols, 3|4)")
    if img.ndim != 2:
        raise InputError(f"image has shape {img.shape}: expected a 2-D grey image")
    if img.dtype != np.uint8:
        f = img.astype(float)
        lo, hi = np.nanmin(f), np.nanmax(f)
        img = np.zeros(f.shape, np.uint8) if hi <= lo else \
            np.clip((f - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _normalise_order(c: np.ndarray, reference_direction) -> np.ndarray:
    ref = np.asarray(reference_direction, float)
    if float(np.dot(c[-1] - c[0], ref)) < 0:
        return c[::-1].copy()
    return c


def board_is_symmetric(inner_corners) -> bool:
    """True when a 180 degree turn maps the chessboard onto itself, colours included.

    A board of ``(n_cols, n_rows)`` inner corners has ``(n_cols + 1) x (n_rows + 1)`` squares; the
    turn swaps the colours of the squares when ``n_cols + n_rows`` is odd (e.g. 9 x 6), so the
    colours tell the two orders apart. When it is even (e.g. 8 x 6) they do not, and a stereo pair
    must be oriented from the other view (:func:`orient_pairs`).
    """
    nc, nr = _check_inner(inner_corners)
    return (nc + nr) % 2 == 0


def subpix_window_px(corners: np.ndarray, inner_corners) -> int:
    """Half-size of the ``cornerSubPix`` window sized to the board in this image [px].

    0.35 of the smallest adjacent-corner spacing (where the board is most foreshortened),
    rounded and clipped to [3, 11] px. Measured against the truth: on the twin's rendered boards the corner error is 0.121 px rms (0.128 px with the
    former floor rounding), on OpenCV's real sample set the per-camera reprojection error is
    0.177 / 0.181 px; windows of 0.45 of the spacing reach the blur of the neighbouring edges on
    the real JPEGs (0.35 px), and a quarter of the spacing is noisier on the twin (0.141 px).
    ``calibration.corners.subpix_window_px`` overrides it.
    """
    nc, nr = _check_inner(inner_corners)
    g = np.asarray(corners, float).reshape(nr, nc, 2)
    d = np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=2).ravel(),
                        np.linalg.norm(np.diff(g, axis=0), axis=2).ravel()])
    return int(np.clip(np.rint(0.35 * d.min()), 3, 11))


def _board_order(gray: np.ndarray, c: np.ndarray, nc: int, nr: int, reference_direction):
    """Label the corners as the physical board: right-handed grid, dark square at the origin.

    1. Handedness: a board seen from its front has (corner 1 - corner 0) x (corner n_cols -
       corner 0) > 0 in image coordinates (y down); a mirrored list is flipped row-wise.
    2. The 180 degree ambiguity: the squares whose first corner has an even (row + col) are dark
       in the board's own order (the convention of ``cavilib.synth``); when they are brighter than
       the others the list is reversed. Symmetric boards (:func:`board_is_symmetric`) fall back to
       ``reference_direction``.
    """
    g = c.reshape(nr, nc, 2)
    a, b = g[0, 1] - g[0, 0], g[1, 0] - g[0, 0]
    if a[0] * b[1] - a[1] * b[0] < 0:
        g = g[::-1]
    c = g.reshape(-1, 2)
    if (nc + nr) % 2 == 0:
        return _normalise_order(c, reference_direction)
    centres = 0.25 * (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:])
    spacing = max(2.0, 0.25 * float(np.median(np.linalg.norm(np.diff(g, axis=1), axis=2))))
    k = int(np.clip(2 * np.floor(spacing / 2) + 1, 3, 15))
    smooth = cv2.blur(gray, (k, k))
    cx = np.clip(np.rint(centres[..., 0]).astype(int), 0, gray.shape[1] - 1)
    cy = np.clip(np.rint(centres[..., 1]).astype(int), 0, gray.shape[0] - 1)
    val = smooth[cy, cx].astype(float)
    rr, cc = np.meshgrid(np.arange(nr - 1), np.arange(nc - 1), indexing="ij")
    even = (rr + cc) % 2 == 0
    if val[even].mean() > val[~even].mean():
        return c[::-1].copy()
    return c.copy()


def corner_model_residuals(corners, inner_corners, *, ids=None) -> np.ndarray:
    """Distance of each corner from a smooth model of the board's image [px].

    The model maps board coordinates to the image by a homography (the plane in perspective)
    followed by a cubic polynomial correction (lens distortion over the board), both fitted by least
    squares with two rounds that leave out the corners beyond 3 robust sigmas. A corner that
    ``cornerSubPix`` pulled onto a wrong feature stands out by several pixels; a sound corner
    lies within a few tenths.

    Parameters
    ----------
    corners : (N, 2) ndarray
        Corners [px], in :func:`board_object_points` order.
    inner_corners : (int, int)
    ids : (N,) int, optional
        Board corner numbers of ``corners`` when they are a subset (ChArUco); default all.

    Returns
    -------
    (N,) ndarray
        Residual of each corner [px].
    """
    nc, nr = _check_inner(inner_corners)
    c = np.asarray(corners, float)
    obj = board_object_points((nc, nr), 1.0)[:, :2]
    if ids is not None:
        obj = obj[np.asarray(ids, int)]
    keep = np.ones(len(c), bool)
    res = np.zeros(len(c))
    for _ in range(3):
        H, _ = cv2.findHomography(obj[keep], c[keep], 0)
        if H is None:
            return np.full(len(c), np.inf)
        pred = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
        u, v = (obj[:, 0] - obj[:, 0].mean()) / nc, (obj[:, 1] - obj[:, 1].mean()) / nr
        A = np.column_stack([u ** i * v ** j for i in range(4) for j in range(4 - i)])
        coef, *_ = np.linalg.lstsq(A[keep], (c - pred)[keep], rcond=None)
        res = np.linalg.norm(c - pred - A @ coef, axis=1)
        sig = 1.4826 * np.median(res[keep]) + 1e-3
        new = res < max(3.0 * sig, 0.05)
        if np.array_equal(new, keep) or new.sum() < min(12, len(c)):
            break
        keep = new
    return res


def detect_corners(image, *, inner_corners=(9, 6), method: str = "classic",
                   subpix_window=None, fallback: bool = True,
                   reference_direction=(1.0, 0.0)) -> np.ndarray | None:
    """Find the inner corners of a chessboard in one image, to sub-pixel accuracy.

    Parameters
    ----------
    image : (rows, cols) or (rows, cols, 3) ndarray
        The image; non-8-bit images are stretched to 8 bits for detection.
    inner_corners : (int, int)
        Inner corners per row and per column (OpenCV's ``patternSize``).
    method : {"classic", "sb"}
        ``"classic"``: ``findChessboardCorners`` (or, if it fails and ``fallback``,
        ``findChessboardCornersSB``), then ``cornerSubPix``. ``"sb"``: the sector-based
        detector ``findChessboardCornersSB`` (``CALIB_CB_ACCURACY``) and its own sub-pixel
        estimate only (see ``benchmarks/bench_calibration.py`` for the accuracy of both).
    subpix_window : int or None
        Half-size of the ``cornerSubPix`` window [px]; None sizes it to the board's squares in
        this image (:func:`subpix_window_px`).
    fallback : bool
        Try the SB detector when the classic one fails.
    reference_direction : (float, float)
        Only for boards whose colours do not fix the order (:func:`board_is_symmetric`): image
        direction (x, y) [px] along which the list of corners must run (first -> last).

    Returns
    -------
    (N, 2) ndarray or None
        Corners (x, y) = (col, row) [px], in :func:`board_object_points` order of the physical
        board (see :func:`_board_order`); None when no board is found.
    """
    nc, nr = _check_inner(inner_corners)
    if nc == nr:
        raise ParamsError(f"inner_corners={inner_corners!r}: a square board has an ambiguous "
                          "orientation; use a board with different numbers of inner corners "
                          "per row and column (`calibration.board.inner_corners`)")
    if method not in ("classic", "sb"):
        raise ParamsError(f"method={method!r}: choose 'classic' or 'sb'")
    gray = _to_gray8(image)
    size = (nc, nr)
    sb_flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY  # no NORMALIZE: it amplifies noise
    corners = None
    if method == "sb":
        ok, c = cv2.findChessboardCornersSB(gray, size, flags=sb_flags)
        return _board_order(gray, c.reshape(-1, 2).astype(float), nc, nr,
                            reference_direction) if ok else None
    ok, c = cv2.findChessboardCorners(
        gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok and fallback:
        ok, c = cv2.findChessboardCornersSB(gray, size, flags=sb_flags)
    if ok:
        c = c.reshape(-1, 2).astype(np.float32)
        win = subpix_window_px(c, (nc, nr)) if subpix_window is None else int(subpix_window)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        c = cv2.cornerSubPix(gray, c.reshape(-1, 1, 2), (win, win), (-1, -1), crit)
        corners = c.reshape(-1, 2).astype(float)
    if corners is None:
        return None
    return _board_order(gray, corners, nc, nr, reference_direction)


def _charuco_board(inner_corners, square_mm: float, marker_mm: float, dictionary: str):
    nc, nr = _check_inner(inner_corners)
    if not hasattr(cv2, "aruco") or not hasattr(cv2.aruco, "CharucoDetector"):
        raise ParamsError("`calibration.board.type: charuco` needs OpenCV >= 4.7 with the aruco "
                          "module (opencv-contrib or opencv >= 4.7)")
    code = getattr(cv2.aruco, str(dictionary), None)
    if not isinstance(code, int):
        raise ParamsError(f"calibration.board.dictionary={dictionary!r} is not an ArUco "
                          "dictionary of OpenCV (e.g. DICT_4X4_50, DICT_5X5_100)")
    if not 0 < marker_mm < square_mm:
        raise ParamsError(f"calibration.board.marker_mm={marker_mm!r} must be between 0 and the "
                          f"square ({square_mm} mm)")
    return cv2.aruco.CharucoBoard((nc + 1, nr + 1), float(square_mm), float(marker_mm),
                                  cv2.aruco.getPredefinedDictionary(code))


def charuco_object_points(inner_corners, square_mm: float, ids) -> np.ndarray:
    """Board points [mm] of ChArUco corner ``ids`` (id k is inner corner k of
    :func:`board_object_points`, row-major), shape (len(ids), 3)."""
    return board_object_points(inner_corners, square_mm)[np.asarray(ids, int)]


def detect_charuco(image, *, inner_corners=(9, 6), square_mm: float = 5.0,
                   marker_mm: float = 3.5, dictionary: str = "DICT_4X4_50",
                   min_corners: int = 8) -> tuple[np.ndarray, np.ndarray] | None:
    """Find the chessboard corners of a ChArUco board by their ArUco markers.

    Each corner is identified by the markers around it, so the order is unambiguous in every view
    and a partly hidden board still gives labelled corners.

    Parameters
    ----------
    image : 2-D or colour ndarray
    inner_corners : (int, int)
        Inner chessboard corners (columns, rows): the board has one square more each way.
    square_mm, marker_mm : float
        Sides of a square and of a marker [mm].
    dictionary : str
        OpenCV ArUco dictionary name, e.g. ``"DICT_4X4_50"``.
    min_corners : int
        Fewest corners accepted [-].

    Returns
    -------
    (ids, corners) or None
        ``ids`` (k,) int: inner-corner numbers (row-major, :func:`board_object_points` order);
        ``corners`` (k, 2) [px]; None when fewer than ``min_corners`` corners are found.
    """
    board = _charuco_board(inner_corners, square_mm, marker_mm, dictionary)
    cc, ci, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(_to_gray8(image))
    if ci is None or len(ci) < min_corners:
        return None
    ids = ci.ravel().astype(int)
    order = np.argsort(ids)
    return ids[order], cc.reshape(-1, 2).astype(float)[order]


def _list_images(source, label: str) -> tuple[list[Path], str]:
    if isinstance(source, (str, os.PathLike)) and Path(source).is_dir():
        files = sorted(p for p in Path(source).iterdir() if p.suffix.lower() in _IMAGE_EXT)
        where = str(source)
    elif isinstance(source, (str, os.PathLike)):
        raise InputError(f"{label}: folder {source} does not exist; check the calibration image "
                         "folders")
    else:
        files = sorted(Path(p) for p in source)
        where = str(files[0].parent) if files else label
    if not files:
        raise InputError(f"{label}: no images ({', '.join(sorted(_IMAGE_EXT))}) in {where}")
    return files, where


def _read_gray(path: Path) -> np.ndarray:
    buf = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    if buf is None:
        raise InputError(f"calibration image {path} does not exist")
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
    if img is None:
        raise InputError(f"calibration image {path} cannot be read (corrupt or not an image); "
                         "replace or remove it")
    return img


def _pair_epipolar_px(F: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Median symmetric distance of corresponding corners to each other's epipolar lines [px]."""
    x1 = np.column_stack([a, np.ones(len(a))])
    x2 = np.column_stack([b, np.ones(len(b))])
    l2, l1 = x1 @ F.T, x2 @ F
    num = np.abs(np.sum(x2 * l2, axis=1))
    d = 0.5 * num * (1.0 / np.maximum(np.hypot(l2[:, 0], l2[:, 1]), 1e-12)
                     + 1.0 / np.maximum(np.hypot(l1[:, 0], l1[:, 1]), 1e-12))
    return float(np.median(d))


def orient_pairs(px1_list, px2_list, *, tol_px: float = EPIPOLAR_TOL_PX,
                 k_median: float = EPIPOLAR_K, allow_flip: bool = True) -> dict:
    """Check each stereo pair against the epipolar geometry of all pairs; re-orient or refuse.

    One fundamental matrix is fitted to the corners of all pairs together (least median of
    squares, so that a minority of wrong pairs does not bias it). For each pair the median
    epipolar distance of its corners is computed as given and with the second view's list
    reversed (the 180 degree ambiguity of a chessboard): the second view is re-oriented when the
    reversed list fits clearly better (half the distance or less), and the pair is refused when
    neither order fits (above ``max(tol_px, k_median x the median over pairs)``, or above
    ``tol_px`` when the median pair itself exceeds it): its images are not two views of one board
    pose.

    Parameters
    ----------
    px1_list, px2_list : list of (N, 2) ndarray
        Corners of each pair in camera 1 and camera 2 [px], board order.
    tol_px : float
        Floor of the refusal threshold [px] (lens distortion bends epipolar lines by a few px).
    k_median : float
        Multiple of the median pair distance above which a pair is refused [-].
    allow_flip : bool
        Consider the reversed second view (False for ChArUco corners, labelled by their ids).

    Returns
    -------
    dict
        ``px2``: the second views, re-oriented where needed (new arrays; inputs untouched);
        ``epipolar_px`` (n,): median epipolar distance of each pair after orientation [px];
        ``reoriented`` (n,) bool; ``ok`` (n,) bool; ``threshold_px``; ``F`` (3, 3) or None
        (fewer than 3 pairs: no check, every pair ok).
    """
    n = len(px1_list)
    px2 = [np.asarray(q, float).copy() for q in px2_list]
    if n < 3:
        return {"px2": px2, "epipolar_px": np.full(n, np.nan), "reoriented": np.zeros(n, bool),
                "ok": np.ones(n, bool), "threshold_px": float("nan"), "F": None}
    a = np.vstack([np.asarray(p, float) for p in px1_list])
    b = np.vstack(px2)
    F, _ = cv2.findFundamentalMat(a, b, cv2.FM_LMEDS, 3.0, 0.999)
    if F is None or F.shape[0] < 3:
        raise InputError("the stereo pairs admit no epipolar geometry (degenerate corner sets); "
                         "check that the two folders hold views of the same board poses")
    F = F[:3]
    d = np.array([_pair_epipolar_px(F, np.asarray(p, float), q) for p, q in zip(px1_list, px2)])
    d_rev = np.array([_pair_epipolar_px(F, np.asarray(p, float), q[::-1])
                      for p, q in zip(px1_list, px2)])
    best = np.minimum(d, d_rev) if allow_flip else d
    med = float(np.median(best))
    # a set whose typical pair misses its epipolar lines is not a set of stereo pairs: the
    # relative threshold must not grow with it
    thr = float(max(tol_px, k_median * med)) if med <= tol_px else float(tol_px)
    flip = (d_rev <= 0.5 * d) & (d_rev <= thr) & allow_flip
    for k in np.nonzero(flip)[0]:
        px2[k] = px2[k][::-1].copy()
    dist = np.where(flip, d_rev, d)
    return {"px2": px2, "epipolar_px": dist, "reoriented": flip, "ok": dist <= thr,
            "threshold_px": thr, "F": F}


def detect_in_files(sources, *, inner_corners=(9, 6), method: str = "classic",
                    subpix_window=None, fallback: bool = True, reference_direction=(1.0, 0.0),
                    names=("cam1", "cam2"), min_pairs: int = MIN_PAIRS,
                    corner_tol: float = CORNER_TOL_SQUARES,
                    epipolar_tol_px: float = EPIPOLAR_TOL_PX, board_type: str = "chessboard",
                    charuco: dict | None = None) -> dict:
    """Detect the chessboard in the stereo image sets of both cameras and check every pair.

    1. Pairing: by the frame number in the file names (:func:`cavilib.io.pair_stereo_files`;
       ``000.jpg`` with ``img0.jpg``), or by sorted name when the names carry no common numbers.
    2. Corners of each image (:func:`detect_corners`: labelled as the physical board), then the
       per-corner check: an image whose worst corner lies more than ``corner_tol`` squares from
       the board model (:func:`corner_model_residuals`) drops its pair.
    3. Symmetric boards (:func:`board_is_symmetric`) are oriented per pair: the second view runs
       the same way as the first. Then the epipolar check of all pairs (:func:`orient_pairs`)
       re-orients a second view that is reversed and refuses pairs whose views do not belong
       together. When more than half of the pairs are refused the pairing itself is wrong and an
       error names them.

    Parameters
    ----------
    sources : (folder or list of paths, folder or list of paths)
        The images of camera 1 and camera 2: a folder (all image files in it) or a list of files.
    inner_corners, method, subpix_window, fallback, reference_direction
        Passed to :func:`detect_corners`.
    names : (str, str)
        Camera labels used in the messages.
    min_pairs : int
        Fewest usable pairs accepted (default :data:`MIN_PAIRS`).
    corner_tol : float
        Per-corner check: largest distance from the board model, in local square spacings [-].
    epipolar_tol_px : float
        Floor of the epipolar refusal threshold [px] (:func:`orient_pairs`).
    board_type : {"chessboard", "charuco"}
        A ChArUco board (:func:`detect_charuco`) labels its corners by their markers; a pair
        uses the corners seen in both views (at least 8).
    charuco : dict, optional
        ``square_mm``, ``marker_mm``, ``dictionary`` of a ChArUco board.

    Returns
    -------
    dict
        ``px1``, ``px2``: lists of (N, 2) corner arrays [px] of the usable pairs; ``ids``: list
        of the board corner numbers of each pair (all corners of a chessboard); ``table``: a
        DataFrame with one row per pair (``pair``, ``key``, ``file1``, ``file2``, ``found1``,
        ``found2``, ``corner_residual1_sq``, ``corner_residual2_sq`` (worst corner's distance from the board
        model [squares]), ``epipolar_px``,
        ``reoriented``, ``used``, ``reason``); ``dropped``: [{file1, file2, reason}] of the pairs
        not used; ``missing``: {name: [files where the board was not found]}; ``n_missing``:
        {name: count}; ``unpaired``: {name: [files without a partner]}; ``pairing``: how the
        files were paired; ``image_size``: (width, height) [px]; ``pairs``: indices of the usable
        pairs (rows of ``table``).

    Raises
    ------
    InputError
        Unreadable file; unpairable image sets or sizes; no board in any image of a camera;
        most pairs refused by the epipolar check; fewer than ``min_pairs`` usable pairs.
    """
    from .io import pair_stereo_files
    if len(sources) != 2:
        raise InputError(f"sources must hold the images of 2 cameras, got {len(sources)}")
    nc, nr = _check_inner(inner_corners)
    (f1, w1), (f2, w2) = (_list_images(s, n) for s, n in zip(sources, names))
    paired = pair_stereo_files(f1, f2, names=names)
    f1, f2 = paired["files1"], paired["files2"]
    for nm in names:
        if paired["unpaired"][nm]:
            log.warning("%s: %d images without a partner in the other camera (first %s)", nm,
                        len(paired["unpaired"][nm]), paired["unpaired"][nm][0])
    found, resid = {}, {}
    sizes = set()
    for name, files, where in ((names[0], f1, w1), (names[1], f2, w2)):
        res, rr = [], []
        for p in files:
            img = _read_gray(p)
            sizes.add((img.shape[1], img.shape[0]))
            if board_type == "charuco":
                got = detect_charuco(img, inner_corners=inner_corners, **(charuco or {}))
                ids, c = (None, None) if got is None else got
            else:
                c = detect_corners(img, inner_corners=inner_corners, method=method,
                                   subpix_window=subpix_window, fallback=fallback,
                                   reference_direction=reference_direction)
                ids = np.arange(nc * nr)
            res.append(None if c is None else (ids, c))
            if c is None:
                rr.append(np.nan)
            else:
                sq = np.linalg.norm(np.diff(board_object_points(inner_corners, 1.0)[ids, :2],
                                            axis=0), axis=1)
                step = np.linalg.norm(np.diff(c, axis=0), axis=1)[np.abs(sq - 1) < 1e-9]
                spacing = float(np.median(step)) if len(step) else 1.0
                rr.append(float(corner_model_residuals(c, inner_corners, ids=ids).max())
                          / spacing)
        found[name], resid[name] = res, np.array(rr)
        miss = [p for p, c in zip(files, res) if c is None]
        if len(miss) == len(files):
            raise InputError(f"no chessboard of {nc}x{nr} inner corners found in {len(miss)} of "
                             f"{len(files)} images of {name} ({where}): first {miss[0]}; check "
                             "`calibration.board.inner_corners`")
        if miss:
            log.warning("%s: board not found in %d of %d images (first %s)", name, len(miss),
                        len(files), miss[0])
    if len(sizes) != 1:
        raise InputError(f"calibration images have different sizes {sorted(sizes)}; all images "
                         "of both cameras must have the same size")
    n = len(f1)
    r1, r2, pair_ids = [None] * n, [None] * n, [None] * n
    few = np.zeros(n, bool)
    for k, (a, b) in enumerate(zip(found[names[0]], found[names[1]])):
        if a is None or b is None:
            r1[k] = None if a is None else a[1]
            r2[k] = None if b is None else b[1]
            continue
        common, ia, ib = np.intersect1d(a[0], b[0], return_indices=True)
        r1[k], r2[k], pair_ids[k] = a[1][ia], b[1][ib], common
        few[k] = len(common) < 8
    table = pd.DataFrame({"pair": np.arange(n), "key": paired["keys"],
                          "file1": [str(p) for p in f1], "file2": [str(p) for p in f2],
                          "found1": [c is not None for c in r1],
                          "found2": [c is not None for c in r2]})
    table["corner_residual1_sq"] = resid[names[0]]
    table["corner_residual2_sq"] = resid[names[1]]
    reason = np.array([""] * n, dtype=object)
    for k in range(n):
        if r1[k] is None or r2[k] is None:
            reason[k] = "board not found in " + " and ".join(
                nm for nm, c in zip(names, (r1[k], r2[k])) if c is None)
        elif few[k]:
            reason[k] = f"only {len(pair_ids[k])} ChArUco corners seen in both views (< 8)"
        elif max(resid[names[0]][k], resid[names[1]][k]) > corner_tol:
            bad = [nm for nm in names if resid[nm][k] > corner_tol]
            reason[k] = (f"a corner of {' and '.join(bad)} lies "
                         f"{max(resid[names[0]][k], resid[names[1]][k]):.2f} squares from the "
                         f"board model (> {corner_tol})")
    cand = np.nonzero(reason == "")[0]
    if board_type != "charuco" and board_is_symmetric(inner_corners):
        for k in cand:
            if float(np.dot(r1[k][-1] - r1[k][0], r2[k][-1] - r2[k][0])) < 0:
                r2[k] = r2[k][::-1].copy()
    table["epipolar_px"] = np.nan
    table["reoriented"] = False
    chk = orient_pairs([r1[k] for k in cand], [r2[k] for k in cand], tol_px=epipolar_tol_px,
                       allow_flip=board_type != "charuco")
    for j, k in enumerate(cand):
        r2[k] = chk["px2"][j]
        table.loc[k, "epipolar_px"] = chk["epipolar_px"][j]
        table.loc[k, "reoriented"] = bool(chk["reoriented"][j])
        if not chk["ok"][j]:
            reason[k] = (f"epipolar check: corners {chk['epipolar_px'][j]:.1f} px from the "
                         f"epipolar lines of the other pairs (> {chk['threshold_px']:.1f} px); "
                         "the two images do not show the same board pose")
        elif chk["reoriented"][j]:
            log.warning("%s / %s: second view re-oriented (its corner list ran the other way)",
                        f1[k], f2[k])
    refused = [k for j, k in enumerate(cand) if not chk["ok"][j]]
    if len(cand) >= 3 and len(refused) > len(cand) / 2:
        listed = "; ".join(f"{f1[k].name} + {f2[k].name}" for k in refused[:6])
        raise InputError(f"{len(refused)} of {len(cand)} stereo pairs fail the epipolar check "
                         f"(their two images do not show the same board pose): {listed}"
                         f"{' ...' if len(refused) > 6 else ''}. The images are paired by "
                         f"{paired['by']} ({w1}, {w2}); name the two images of a pair with the "
                         "same frame number, or give file lists in pair order (for lenses whose "
                         "distortion bends epipolar lines by more than "
                         f"{epipolar_tol_px:g} px, raise `calibration.pairs.epipolar_tol_px`)")
    table["used"] = reason == ""
    table["reason"] = reason
    pairs = np.nonzero(table["used"].to_numpy())[0]
    dropped = [{"file1": table.loc[k, "file1"], "file2": table.loc[k, "file2"],
                "reason": table.loc[k, "reason"]} for k in np.nonzero(~table["used"].to_numpy())[0]]
    for d in dropped:
        if not d["reason"].startswith("board not found"):
            log.warning("pair %s / %s dropped: %s", d["file1"], d["file2"], d["reason"])
    if len(pairs) < min_pairs:
        raise InputError(f"only {len(pairs)} stereo pairs with the board found and checked in "
                         f"both cameras ({w1}, {w2}); at least {min_pairs} are needed (>= 20 "
                         "advised)" + (f"; dropped: {dropped[0]['file1']}: {dropped[0]['reason']}"
                                       if dropped else ""))
    return {"px1": [r1[i] for i in pairs], "px2": [r2[i] for i in pairs],
            "ids": [pair_ids[i] for i in pairs], "table": table,
            "dropped": dropped,
            "missing": {names[0]: [str(p) for p, c in zip(f1, r1) if c is None],
                        names[1]: [str(p) for p, c in zip(f2, r2) if c is None]},
            "n_missing": {names[0]: int(sum(c is None for c in r1)),
                          names[1]: int(sum(c is None for c in r2))},
            "unpaired": paired["unpaired"], "pairing": paired["by"],
            "image_size": next(iter(sizes)), "pairs": pairs}


# --------------------------------------------------------------------------------------------
# Stereo calibration
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A calibrated stereo pair.

    Attributes
    ----------
    cam1, cam2 : Camera
        The cameras; the world frame is camera 1's frame (``cam1.R = I``, ``cam1.T = 0``) [mm].
    rms_px : (float, float)
        Overall RMS reprojection error of each camera's own calibration [px].
    per_image_rms_px : (n_pairs, 2) ndarray
        RMS reprojection error of each calibration image, per camera [px].
    stereo_rms_px : float
        RMS reprojection error of the stereo calibration [px].
    model : int
        Distortion model number (Table 2).
    flags : int
        OpenCV flags passed to ``stereoCalibrate``.
    n_pairs : int
        Number of stereo pairs used.
    E, F : (3, 3) ndarray
        Essential and fundamental matrices of ``stereoCalibrate`` (F for undistorted pixels).
    stereo_intrinsics : str
        ``"refine"`` or ``"fix"``.
    per_pair_rms_px : (n_pairs, 2) ndarray or None
        RMS reprojection error of each pair in each camera after the stereo calibration [px].
    """

    cam1: Camera
    cam2: Camera
    rms_px: tuple
    per_image_rms_px: np.ndarray
    stereo_rms_px: float
    model: int
    flags: int
    n_pairs: int
    E: np.ndarray
    F: np.ndarray
    stereo_intrinsics: str = "refine"
    per_pair_rms_px: np.ndarray | None = None

    @property
    def model_name(self) -> str:
        return DISTORTION_MODELS[self.model].name

    @property
    def baseline_mm(self) -> float:
        """Distance between the camera centres [mm]."""
        return float(np.linalg.norm(self.cam2.T))

    def to_dict(self) -> dict:
        return {"cam1": self.cam1.to_dict(), "cam2": self.cam2.to_dict(),
                "rms_px": [float(v) for v in self.rms_px],
                "per_image_rms_px": np.asarray(self.per_image_rms_px).tolist(),
                "stereo_rms_px": float(self.stereo_rms_px), "model": int(self.model),
                "model_name": self.model_name, "flags": int(self.flags),
                "n_pairs": int(self.n_pairs), "E": np.asarray(self.E).tolist(),
                "F": np.asarray(self.F).tolist(), "stereo_intrinsics": self.stereo_intrinsics,
                "per_pair_rms_px": None if self.per_pair_rms_px is None
                else np.asarray(self.per_pair_rms_px).tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "StereoCalibration":
        return cls(cam1=Camera.from_dict(d["cam1"]), cam2=Camera.from_dict(d["cam2"]),
                   rms_px=tuple(float(v) for v in d["rms_px"]),
                   per_image_rms_px=np.asarray(d["per_image_rms_px"], float).reshape(-1, 2),
                   stereo_rms_px=float(d["stereo_rms_px"]), model=int(d["model"]),
                   flags=int(d["flags"]), n_pairs=int(d["n_pairs"]),
                   E=np.asarray(d["E"], float), F=np.asarray(d["F"], float),
                   stereo_intrinsics=d.get("stereo_intrinsics", "refine"),
                   per_pair_rms_px=None if d.get("per_pair_rms_px") is None
                   else np.asarray(d["per_pair_rms_px"], float).reshape(-1, 2))


@contextlib.contextmanager
def _single_thread():
    """OpenCV's Schur-complement engine sums views in parallel in a scheduling-dependent order;
    one thread makes the calibration bit-reproducible (the notebooks rely on it)."""
    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(n)


def _check_views(obj_points_list, px_lists, names) -> tuple[list, list]:
    n = len(px_lists[0])
    if isinstance(obj_points_list, np.ndarray) and obj_points_list.ndim == 2:
        obj_points_list = [obj_points_list] * n
    if any(len(p) != n for p in px_lists) or len(obj_points_list) != n:
        raise InputError(f"obj_points_list, px1_list, px2_list must have one entry per pair: "
                         f"got {len(obj_points_list)}, "
                         + ", ".join(str(len(p)) for p in px_lists))
    if n < MIN_PAIRS:
        raise InputError(f"{n} calibration pairs given; at least {MIN_PAIRS} are needed "
                         "(>= 20 advised)")
    objs = []
    pxs = [[] for _ in px_lists]
    for i in range(n):
        o = np.asarray(obj_points_list[i], float)
        if o.ndim != 2 or o.shape[1] != 3 or len(o) < 4:
            raise InputError(f"obj_points_list[{i}] has shape {o.shape}; expected (N>=4, 3) [mm]")
        if not np.isfinite(o).all():
            raise InputError(f"obj_points_list[{i}] holds non-finite values")
        objs.append(o.reshape(-1, 1, 3).astype(np.float32))
        for k, (pl, nm) in enumerate(zip(px_lists, names)):
            p = np.asarray(pl[i], float) if pl[i] is not None else None
            if p is None or p.shape != (len(o), 2) or not np.isfinite(p).all():
                raise InputError(f"{nm}[{i}] must be a finite ({len(o)}, 2) pixel array matching "
                                 f"obj_points_list[{i}], got "
                                 f"{None if p is None else p.shape}")
            pxs[k].append(p.reshape(-1, 1, 2).astype(np.float32))
    return objs, pxs


def calibrate_stereo(obj_points_list, px1_list, px2_list, image_size, *, model=1,
                     stereo_intrinsics: str = "refine", max_iter: int = 100,
                     eps: float = 1e-9) -> StereoCalibration:
    """Calibrate two cameras and their relative pose from chessboard views (§3.2).

    Each camera is first calibrated on its own (``cv2.calibrateCameraExtended``, giving the
    per-image RMS); ``cv2.stereoCalibrate`` then estimates R, T (and, with ``"refine"``, refines
    both cameras' intrinsics jointly, ``CALIB_USE_INTRINSIC_GUESS``; with ``"fix"``, keeps them,
    ``CALIB_FIX_INTRINSIC``).

    Parameters
    ----------
    obj_points_list : list of (N, 3) ndarray, or one (N, 3) ndarray
        Board points per pair [mm] (one array means the same board in every pair).
    px1_list, px2_list : list of (N, 2) ndarray
        Corners in camera 1 and camera 2 [px], same order as the board points.
    image_size : (int, int)
        (width, height) [px].
    model : int
        Distortion model 1..8 (:data:`DISTORTION_MODELS`, Table 2).
    stereo_intrinsics : {"refine", "fix"}
    max_iter, eps : int, float
        Levenberg-Marquardt stopping rule (iterations, relative parameter change).

    Returns
    -------
    StereoCalibration

    Examples
    --------
    Two pinhole cameras 60 mm apart see a 9 x 6 board in twelve poses; the calibration
    recovers the baseline and the focal length:

    >>> import cv2
    >>> import numpy as np
    >>> from cavilib.optics import Camera, project_points
    >>> K = np.array([[800.0, 0, 320], [0, 800.0, 200], [0, 0, 1]])
    >>> cam1 = Camera(K, np.zeros(14), np.eye(3), np.zeros(3), (640, 400))
    >>> cam2 = Camera(K, np.zeros(14), np.eye(3), np.array([-60.0, 0, 0]), (640, 400))
    >>> obj = board_object_points((9, 6), 5.0)
    >>> rng = np.random.default_rng(0)
    >>> px1, px2 = [], []
    >>> for k in range(12):
    ...     R = cv2.Rodrigues(rng.uniform(-0.4, 0.4, 3))[0]
    ...     X = (obj - obj.mean(0)) @ R.T + [30.0 + rng.uniform(-5, 5), rng.uniform(-5, 5), 250.0]
    ...     px1.append(project_points(X, cam1))
    ...     px2.append(project_points(X, cam2))
    >>> calib = calibrate_stereo(obj, px1, px2, (640, 400), model=1)
    >>> round(calib.baseline_mm, 2), round(float(calib.cam1.K[0, 0]), 1)
    (60.0, 800.0)
    """
    m = _model(model)
    if stereo_intrinsics not in ("refine", "fix"):
        raise ParamsError(f"stereo_intrinsics={stereo_intrinsics!r}: choose 'refine' or 'fix'")
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise InputError(f"image_size={image_size!r} must be (width, height) [px]") from None
    if w <= 0 or h <= 0:
        raise InputError(f"image_size={image_size!r} must be positive (width, height) [px]")
    objs, (p1, p2) = _check_views(obj_points_list, [px1_list, px2_list], ["px1_list", "px2_list"])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(max_iter), float(eps))
    mono = []
    with _single_thread():
        for pts in (p1, p2):
            try:
                rms, K, D, _, _, _, _, per_view = cv2.calibrateCameraExtended(
                    objs, pts, (w, h), None, None, flags=m.flags, criteria=crit)
            except cv2.error as exc:
                raise InputError(f"camera calibration failed ({exc.err}); check the corner "
                                 "order and the board geometry") from None
            mono.append((rms, K, D, np.asarray(per_view, float).ravel()))
        sflags = m.flags | (cv2.CALIB_USE_INTRINSIC_GUESS if stereo_intrinsics == "refine"
                            else cv2.CALIB_FIX_INTRINSIC)
        try:
            srms, K1, D1, K2, D2, R, T, E, F, _, _, per_pair = cv2.stereoCalibrateExtended(
                objs, p1, p2, mono[0][1].copy(), mono[0][2].copy(), mono[1][1].copy(),
                mono[1][2].copy(), (w, h), None, None, flags=sflags, criteria=crit)
        except cv2.error as exc:
            raise InputError(f"stereo calibration failed ({exc.err}); check that the corners of "
                             "each pair are in the same order in both cameras") from None
    cam1 = Camera(K=K1, dist=D1, R=np.eye(3), T=np.zeros(3), image_size=(w, h), name="cam1")
    cam2 = Camera(K=K2, dist=D2, R=R, T=np.asarray(T).ravel(), image_size=(w, h), name="cam2")
    return StereoCalibration(cam1=cam1, cam2=cam2, rms_px=(float(mono[0][0]), float(mono[1][0])),
                             per_image_rms_px=np.column_stack([mono[0][3], mono[1][3]]),
                             stereo_rms_px=float(srms), model=m.id, flags=int(sflags),
                             n_pairs=len(objs), E=np.asarray(E, float), F=np.asarray(F, float),
                             stereo_intrinsics=stereo_intrinsics,
                             per_pair_rms_px=np.asarray(per_pair, float).reshape(-1, 2))


def reject_outlier_pairs(obj_points_list, px1_list, px2_list, image_size, *,
                         k_median: float = OUTLIER_PAIR_K, floor_px: float = OUTLIER_PAIR_FLOOR_PX,
                         max_rounds: int = 3, model=1,
                         stereo_intrinsics: str = "refine") -> dict:
    """Reject the stereo pairs whose reprojection error stands out, and recalibrate.

    The pairs are calibrated together (:func:`calibrate_stereo`); a pair whose RMS reprojection
    error (both cameras, ``sqrt((e1^2 + e2^2) / 2)``) exceeds ``max(floor_px, k_median x median)``
    is rejected and the rest recalibrated, for at most ``max_rounds`` rounds and never below
    :data:`MIN_PAIRS` pairs (MATLAB's calibrator leaves this to the eye of the user on its bar
    chart; here it is a rule, and the pairs it rejects are listed).

    Parameters
    ----------
    obj_points_list : list of (N, 3) ndarray, or one (N, 3) ndarray
        Board points per pair [mm].
    px1_list, px2_list : list of (N, 2) ndarray
        Corners [px].
    image_size : (int, int)
        (width, height) [px].
    k_median : float
        Rejection threshold as a multiple of the median pair error [-]; 0 disables rejection.
    floor_px : float
        Pairs below this error are never rejected [px].
    max_rounds : int
        Rounds of rejection and recalibration.
    model, stereo_intrinsics
        As in :func:`calibrate_stereo`.

    Returns
    -------
    dict
        ``keep`` (n,) bool; ``error_px`` (n,): each pair's error in the last calibration that
        contained it [px]; ``threshold_px``: the last threshold [px]; ``calibration``: the
        calibration of the kept pairs; ``rounds``: rounds that rejected something.
    """
    n = len(px1_list)
    objs = [obj_points_list] * n if isinstance(obj_points_list, np.ndarray) and \
        obj_points_list.ndim == 2 else list(obj_points_list)
    keep = np.ones(n, bool)
    err = np.full(n, np.nan)
    rounds, thr = 0, float("nan")
    while True:
        idx = np.nonzero(keep)[0]
        c = calibrate_stereo([objs[i] for i in idx], [px1_list[i] for i in idx],
                             [px2_list[i] for i in idx], image_size, model=model,
                             stereo_intrinsics=stereo_intrinsics)
        e = np.sqrt(np.mean(np.asarray(c.per_pair_rms_px) ** 2, axis=1))
        err[idx] = e
        thr = float(max(floor_px, k_median * np.median(e)))
        bad = (e > thr) if k_median > 0 else np.zeros(len(e), bool)
        if not bad.any() or rounds >= max_rounds or len(idx) - bad.sum() < MIN_PAIRS:
            return {"keep": keep, "error_px": err, "threshold_px": thr, "calibration": c,
                    "rounds": rounds}
        keep[idx[bad]] = False
        rounds += 1


# --------------------------------------------------------------------------------------------
# Held-out triangulation errors and their statistics
# --------------------------------------------------------------------------------------------

def _adjacent_pairs(obj: np.ndarray, square_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index pairs (i, j) of board points one square apart along board x or y, and the axis."""
    g = np.rint(obj[:, :2] / square_mm).astype(np.int64)
    if np.abs(obj[:, :2] - g * square_mm).max() > 1e-6 * square_mm + 1e-9:
        raise InputError("obj_points are not on a grid of square_mm; check "
                         "`calibration.board.square_mm`")
    g -= g.min(axis=0)
    span = g.max() + 2
    key = g[:, 0] * span + g[:, 1]
    order = np.argsort(key)
    skey = key[order]
    ii, jj, ax = [], [], []
    for axis, off in ((0, span), (1, 1)):
        target = key + off
        pos = np.clip(np.searchsorted(skey, target), 0, len(skey) - 1)
        hit = skey[pos] == target
        ii.append(np.nonzero(hit)[0])
        jj.append(order[pos[hit]])
        ax.append(np.full(hit.sum(), axis))
    return np.concatenate(ii), np.concatenate(jj), np.concatenate(ax)


def heldout_errors(calib: StereoCalibration, obj_points, px1_list, px2_list, *,
                   square_mm: float) -> pd.DataFrame:
    """Triangulation errors of adjacent-corner distances on held-out stereo pairs (§3.2).

    The corners of each held-out pair are triangulated with the calibrated cameras and every
    distance between corners adjacent along a board row or column is compared with the square.

    Parameters
    ----------
    calib : StereoCalibration
    obj_points : (N, 3) ndarray or list of them
        Board points [mm] (only used to know which corners are adjacent).
    px1_list, px2_list : list of (N, 2) ndarray
        Held-out corners in camera 1 and camera 2 [px].
    square_mm : float
        True side of a square [mm].

    Returns
    -------
    DataFrame
        One row per adjacent pair: ``image`` (index in the held-out lists), ``i``, ``j`` (corner
        indices), ``axis`` (0 along board x, 1 along y), ``distance_mm``, ``error_mm``
        (measured - true), ``error_pct`` (100 error / square).
    """
    if not np.isfinite(square_mm) or square_mm <= 0:
        raise ParamsError(f"square_mm={square_mm!r} must be positive; check "
                          "`calibration.board.square_mm`")
    n = len(px1_list)
    if n == 0 or len(px2_list) != n:
        raise InputError(f"heldout_errors: px1_list has {n} pairs and px2_list {len(px2_list)}; "
                         "need the same, non-zero number")
    objs = [obj_points] * n if isinstance(obj_points, np.ndarray) and obj_points.ndim == 2 \
        else list(obj_points)
    if len(objs) != n:
        raise InputError(f"heldout_errors: {len(objs)} obj_points arrays for {n} pairs")
    sizes = []
    for k in range(n):
        a, b = np.asarray(px1_list[k], float), np.asarray(px2_list[k], float)
        if a.shape != (len(objs[k]), 2) or b.shape != a.shape:
            raise InputError(f"heldout pair {k}: corner arrays {a.shape} / {b.shape} do not match "
                             f"the {len(objs[k])} board points")
        sizes.append(len(a))
    X = triangulate(np.concatenate([np.asarray(p, float) for p in px1_list]),
                    np.concatenate([np.asarray(p, float) for p in px2_list]),
                    calib.cam1, calib.cam2)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    frames = []
    for k in range(n):
        i, j, ax = _adjacent_pairs(np.asarray(objs[k], float), square_mm)
        d = np.linalg.norm(X[starts[k] + i] - X[starts[k] + j], axis=1)
        frames.append(pd.DataFrame({"image": k, "i": i, "j": j, "axis": ax, "distance_mm": d}))
    out = pd.concat(frames, ignore_index=True)
    out["error_mm"] = out["distance_mm"] - square_mm
    out["error_pct"] = 100.0 * out["error_mm"] / square_mm
    return out


def heldout_statistics(errors, *, square_mm: float | None = None) -> dict:
    """Statistics of a held-out error distribution (the quantities of §3.2 and Fig. 5).

    Parameters
    ----------
    errors : DataFrame from :func:`heldout_errors`, or 1-D array of errors [mm]
    square_mm : float, optional
        True square side [mm]; needed for the percentages when ``errors`` is a bare array.

    Returns
    -------
    dict
        ``n``; ``mean_mm``, ``std_mm`` (ddof=1), ``max_mm`` (max |e|), ``mean_abs_mm`` [mm];
        ``mean_pct``, ``max_pct`` (max |e|) [%]; ``skewness`` and ``kurtosis`` (excess), both
        bias-corrected [-]; ``outlier_share`` [-], the fraction with
        |e - median| > 5 * 1.4826 * MAD; ``bimodality`` [-], Sarle's coefficient
        (g^2 + 1) / (k + 3 (n - 1)^2 / ((n - 2)(n - 3))) (1/3 normal, 5/9 uniform).
    """
    if isinstance(errors, pd.DataFrame):
        if "error_mm" not in errors:
            raise InputError("heldout_statistics: the DataFrame needs an 'error_mm' column")
        e = errors["error_mm"].to_numpy(float)
        pct = errors["error_pct"].to_numpy(float) if "error_pct" in errors else \
            100.0 * e / square_mm if square_mm else None
        if pct is None:
            raise InputError("heldout_statistics: the DataFrame has no 'error_pct' column; "
                             "give square_mm [mm]")
    else:
        e = np.asarray(errors, float).ravel()
        if square_mm is None or not np.isfinite(square_mm) or square_mm <= 0:
            raise InputError("heldout_statistics: give square_mm > 0 [mm] with a bare error "
                             "array (or pass the DataFrame of heldout_errors)")
        pct = 100.0 * e / square_mm
    n = e.size
    if n < 4:
        raise InputError(f"heldout_statistics: {n} errors; at least 4 are needed for the "
                         "moments")
    if not np.isfinite(e).all():
        raise InputError("heldout_statistics: the errors hold non-finite values (a failed "
                         "triangulation?)")
    g = float(_sps.skew(e, bias=False))
    k = float(_sps.kurtosis(e, fisher=True, bias=False))
    med = np.median(e)
    mad = np.median(np.abs(e - med))
    thr = OUTLIER_MAD_FACTOR * 1.4826 * mad
    out_share = float(np.mean(np.abs(e - med) > thr)) if mad > 0 else 0.0
    bc = (g ** 2 + 1.0) / (k + 3.0 * (n - 1) ** 2 / ((n - 2) * (n - 3)))
    return {"n": int(n), "mean_mm": float(e.mean()), "std_mm": float(e.std(ddof=1)),
            "max_mm": float(np.abs(e).max()), "mean_abs_mm": float(np.abs(e).mean()),
            "mean_pct": float(pct.mean()), "max_pct": float(np.abs(pct).max()),
            "mean_abs_pct": float(np.abs(pct).mean()),
            "skewness": g, "kurtosis": k, "outlier_share": out_share,
            "outlier_threshold_mm": float(thr), "bimodality": float(bc)}


# --------------------------------------------------------------------------------------------
# Model ranking
# --------------------------------------------------------------------------------------------

def rank_models(stats_by_model: dict, *, max_outlier_share: float = 0.05,
                bimodality_threshold: float = BIMODALITY_THRESHOLD,
                rel_tol: float = 0.05, shape_floor_pct: float = 2.0,
                max_mean_abs_pct: float = 5.0, max_error_pct: float = 50.0,
                size_factor: float = 3.0) -> pd.DataFrame:
    """Rank distortion models by the size and the shape of their held-out errors (§3.2).

    Rule (the mean alone is not enough, and neither is the shape):

    1. *Size.* A model is disqualified as ``too_large`` when its mean |error| exceeds
       ``max_mean_abs_pct`` (5 %) of the square, when its largest error exceeds ``max_error_pct``
       (50 %: an adjacent-corner distance off by half a square is a broken calibration), or when
       its RMS error is more than ``size_factor`` (3) times the best model's.
    2. *Shape.* A model is disqualified when its distribution is bimodal (Sarle's coefficient
       > ``bimodality_threshold``, 5/9) or outlier-heavy (``outlier_share`` > ``max_outlier_share``,
       5 %) -- but only when its errors are large enough for the shape to matter (largest error
       above ``shape_floor_pct``, 2 % of the square): a distribution that stays within a few
       hundredths of the square is not refused for its tail. Triangulation errors are
       heteroscedastic (pairs aligned with the viewing depth, far and tilted boards err more), so
       even a sound calibration has a heavy-tailed distribution: on the digital twin 1-3 % of the
       errors lie beyond 5 robust sigmas for every model; a share above 5 % marks a defective tail.
    3. Qualified models are scored by the RMS error ``score_mm = sqrt(mean^2 + std^2)``, which
       charges a bias and a spread alike; among those within ``rel_tol`` (5 %) of the best, the
       one with the fewest distortion coefficients is *selected* (parsimony: extra terms that do
       not improve held-out accuracy only fit noise); ties on coefficients go to the better score.

    ``rank`` follows the rule: the selected model is rank 1, then the other qualified models by
    score, then the disqualified ones by score. If no model qualifies, all are ranked by score and
    the selection is made among all of them (``qualified`` stays False for all: the verdict of
    :func:`calibration_verdict` reports it).

    Parameters
    ----------
    stats_by_model : dict
        {model number: :func:`heldout_statistics` dict}.

    Returns
    -------
    DataFrame
        Sorted by ``rank`` (1 = selected): ``model``, ``name``, ``n_coeffs``, ``mean_mm``,
        ``std_mm``, ``mean_abs_mm``, ``max_mm``, ``mean_abs_pct``, ``max_pct``, ``score_mm``,
        ``bimodality``, ``outlier_share``, ``too_large``, ``bimodal``, ``outlier_heavy``,
        ``qualified``, ``rank``, ``selected``.
    """
    if not stats_by_model:
        raise InputError("rank_models: no model statistics given")
    rows = []
    for mid, s in stats_by_model.items():
        m = _model(mid)
        rows.append({"model": m.id, "name": m.name, "n_coeffs": m.n_coeffs,
                     "mean_mm": s["mean_mm"], "std_mm": s["std_mm"],
                     "mean_abs_mm": s["mean_abs_mm"], "max_mm": s["max_mm"],
                     "mean_abs_pct": s.get("mean_abs_pct", np.nan),
                     "max_pct": s.get("max_pct", np.nan),
                     "score_mm": float(np.hypot(s["mean_mm"], s["std_mm"])),
                     "bimodality": s["bimodality"], "outlier_share": s["outlier_share"]})
    df = pd.DataFrame(rows)
    best_all = df["score_mm"].min()
    df["too_large"] = ((df["mean_abs_pct"] > max_mean_abs_pct) | (df["max_pct"] > max_error_pct)
                       | (df["score_mm"] > size_factor * best_all))
    matters = ~(df["max_pct"] <= shape_floor_pct)  # unknown size (nan): the shape counts
    df["bimodal"] = df["bimodality"] > bimodality_threshold
    df["outlier_heavy"] = df["outlier_share"] > max_outlier_share
    df["qualified"] = ~(df["too_large"] | ((df["bimodal"] | df["outlier_heavy"]) & matters))
    pool = df[df["qualified"]]
    if pool.empty:
        log.warning("rank_models: no model passes the size/bimodality/outlier checks; selecting "
                    "by score among all models")
        pool = df
    best = pool["score_mm"].min()
    near = pool[pool["score_mm"] <= best * (1.0 + rel_tol)]
    chosen = near.sort_values(["n_coeffs", "score_mm"]).iloc[0]["model"]
    df["selected"] = df["model"] == chosen
    df = df.sort_values(["selected", "qualified", "score_mm", "n_coeffs"],
                        ascending=[False, False, True, True])
    df["rank"] = np.arange(1, len(df) + 1)
    return df.reset_index(drop=True)


#: Limits of :func:`calibration_verdict`: (ok up to, poor up to); beyond the second: failed.
VERDICT_LIMITS = {"stereo_rms_px": (1.0, 3.0), "heldout_mean_abs_pct": (2.0, 5.0),
                  "heldout_max_pct": (15.0, 50.0), "model_spread_pct": (1.0, 5.0),
                  "dropped_share": (0.25, 0.5)}


def model_spread_pct(calibrations: dict, ranking: pd.DataFrame) -> float:
    """How far the qualified models' baselines stray from the selected model's [%].

    The largest relative difference of the baseline, over the qualified models (all models when
    none qualifies), with respect to the selected model. Models that fit the same images equally
    well but disagree on the distance between the cameras mean the images do not pin the rig
    down (a broken correspondence gave 96 mm with one split and 1502 mm with another). Focal
    lengths are not graded: behind a window the models trade focal length against distortion
    by a few per cent (the twin: 1-2 %) with the same held-out accuracy.
    """
    sel = int(ranking.loc[ranking["selected"], "model"].iloc[0])
    q = ranking.loc[ranking["qualified"], "model"] if ranking["qualified"].any() \
        else ranking["model"]
    ref = calibrations[sel]

    def params(c):
        return np.array([c.baseline_mm])
    p0 = params(ref)
    d = [np.max(np.abs(params(calibrations[int(m)]) / p0 - 1.0)) for m in q if int(m) in calibrations]
    return float(100.0 * max(d)) if d else 0.0


def calibration_verdict(*, stereo_rms_px: float, heldout: dict, ranking: pd.DataFrame,
                        model_spread: float, n_pairs: int, n_dropped: int,
                        limits: dict | None = None) -> dict:
    """ok / poor / failed: the one-word answer to "can I use this calibration?".

    Each measure is graded against :data:`VERDICT_LIMITS` (ok up to the first limit, poor up to
    the second, failed beyond); the verdict is the worst grade, and ``poor`` at least when no
    distortion model passes the ranking rule. Measures: the stereo RMS reprojection error [px];
    the held-out mean |error| and largest |error| of the selected model [% of the square]; the
    spread of the qualified models' baselines (:func:`model_spread_pct`) [%]; the share of the
    detected pairs that had to be dropped or rejected [-].

    Returns
    -------
    dict
        ``verdict``; ``reasons``: one line per measure that is not ok; ``measures``: the values.
    """
    lim = {**VERDICT_LIMITS, **(limits or {})}
    total = n_pairs + n_dropped
    measures = {"stereo_rms_px": float(stereo_rms_px),
                "heldout_mean_abs_pct": float(heldout["mean_abs_pct"]),
                "heldout_max_pct": float(heldout["max_pct"]),
                "model_spread_pct": float(model_spread),
                "dropped_share": float(n_dropped / total) if total else 0.0}
    text = {"stereo_rms_px": "stereo reprojection error {v:.3g} px",
            "heldout_mean_abs_pct": "held-out mean |error| {v:.3g} % of the square",
            "heldout_max_pct": "largest held-out error {v:.3g} % of the square",
            "model_spread_pct": "the distortion models disagree on the baseline by {v:.3g} %",
            "dropped_share": "{v:.0%} of the detected pairs dropped or rejected"}
    grade = {"ok": 0, "poor": 1, "failed": 2}
    worst, reasons = 0, []
    for k, v in measures.items():
        lo, hi = lim[k]
        g = 0 if v <= lo else 1 if v <= hi else 2
        if not np.isfinite(v):
            g = 2
        if g:
            reasons.append(text[k].format(v=v) + f" ({'poor' if g == 1 else 'failed'}: ok up to "
                           f"{lo:g}, poor up to {hi:g})")
        worst = max(worst, g)
    if not ranking["qualified"].any():
        worst = max(worst, 1)
        reasons.append("no distortion model passes the ranking rule (size, bimodality, outliers)")
    verdict = [k for k, g in grade.items() if g == worst][0]
    return {"verdict": verdict, "reasons": reasons, "measures": measures}


def select_model(ranking: pd.DataFrame, override=None) -> int:
    """The model to use: ``override`` (``calibration.select`` in the params) or the ranked choice.

    Parameters
    ----------
    ranking : DataFrame from :func:`rank_models`
    override : int or None
        A model number forced by the user; it must be one of the ranked models.

    Returns
    -------
    int
        Model number (Table 2).
    """
    if override is not None:
        m = _model(override).id
        if m not in set(ranking["model"]):
            raise ParamsError(f"calibration.select={override!r} was not among the calibrated "
                              f"models {sorted(ranking['model'])} (`calibration.models`); "
                              "add it there or drop `calibration.select`")
        return m
    sel = ranking.loc[ranking["selected"], "model"]
    if len(sel) != 1:
        raise InputError("select_model: the ranking has no single selected model; build it with "
                         "rank_models")
    return int(sel.iloc[0])


# --------------------------------------------------------------------------------------------
# Save / load / export
# --------------------------------------------------------------------------------------------

def _atomic_target(path) -> tuple[Path, Path]:
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}",
                               dir=path.parent)
    os.close(fd)
    from .io import shareable
    shareable(tmp)  # mkstemp makes 0600 files: give the umask's permissions
    return path, Path(tmp)


def save_calibration(calib: StereoCalibration, path_json, *, provenance: dict) -> Path:
    """Write a calibration as JSON, atomically (temporary file in the same folder, then rename).

    Parameters
    ----------
    calib : StereoCalibration
    path_json : path
    provenance : dict
        JSON-serialisable provenance (params hash, versions, commit, input checksums, seed).

    Returns
    -------
    Path of the written file.
    """
    if not isinstance(provenance, dict):
        raise InputError("save_calibration: provenance must be a dict")
    doc = {"format": _FORMAT, "calibration": calib.to_dict(), "provenance": provenance}
    try:
        text = json.dumps(doc, indent=1)
    except TypeError as exc:
        raise InputError(f"save_calibration: provenance is not JSON-serialisable ({exc})") from None
    path, tmp = _atomic_target(path_json)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def load_calibration(path_json, *, with_provenance: bool = False):
    """Read a calibration written by :func:`save_calibration`.

    Returns
    -------
    StereoCalibration, or (StereoCalibration, provenance dict) when ``with_provenance``.
    """
    path = Path(path_json)
    if not path.is_file():
        raise InputError(f"calibration file {path} does not exist; run the calibration notebook "
                         "first")
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != _FORMAT:
            raise KeyError("format")
        calib = StereoCalibration.from_dict(doc["calibration"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"calibration file {path} is not a cavilib calibration ({exc!r}); "
                         "re-run the calibration") from None
    return (calib, doc.get("provenance", {})) if with_provenance else calib


def export_opencv_yaml(calib: StereoCalibration, path_yml) -> Path:
    """Export the calibration in OpenCV FileStorage YAML (K1, D1, K2, D2, R, T, E, F, image_size).

    D1, D2 have the model's length (5, 8, 12 or 14); ``image_size`` is [width, height] [px];
    T is in mm. Written atomically.
    """
    path, tmp = _atomic_target(path_yml)
    n = DISTORTION_MODELS[calib.model].n_dist
    try:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise InputError(f"cannot open {path} for writing")
        fs.write("K1", calib.cam1.K)
        fs.write("D1", calib.cam1.dist[:n].reshape(1, -1))
        fs.write("K2", calib.cam2.K)
        fs.write("D2", calib.cam2.dist[:n].reshape(1, -1))
        fs.write("R", calib.cam2.R)
        fs.write("T", calib.cam2.T.reshape(3, 1))
        fs.write("E", np.asarray(calib.E, float))
        fs.write("F", np.asarray(calib.F, float))
        fs.write("image_size", np.asarray(calib.cam1.image_size, np.int32).reshape(1, 2))
        fs.write("model", int(calib.model))
        fs.release()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def split_pairs(n: int, fraction: float, *, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random split of ``n`` checked pairs into calibration and held-out pairs.

    ``round(fraction * n)`` pairs (at least 1, at most n - 1) calibrate, by a permutation of
    ``default_rng(seed)``; when that leaves fewer than :data:`MIN_PAIRS`, the first
    ``MIN_PAIRS`` of the same permutation calibrate instead.

    Returns
    -------
    (calibration indices, held-out indices), each sorted.
    """
    order = np.random.default_rng(seed).permutation(n)
    k = min(max(1, int(round(fraction * n))), n - 1)
    if k < MIN_PAIRS:
        k = MIN_PAIRS
    return np.sort(order[:k]), np.sort(order[k:])


def broken_statistics(n: int) -> dict:
    """Held-out statistics of a calibration whose triangulation fails (non-finite points): every
    size infinite, so the ranking rule refuses it and the verdict fails."""
    inf = float("inf")
    return {"n": n, "mean_mm": inf, "std_mm": inf, "max_mm": inf, "mean_abs_mm": inf,
            "mean_pct": inf, "mean_abs_pct": inf, "max_pct": inf, "skewness": float("nan"),
            "kurtosis": float("nan"), "outlier_share": 1.0, "outlier_threshold_mm": float("nan"),
            "bimodality": float("nan")}
