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
* Corner order (documented normalisation): a chessboard with ``n_cols != n_rows`` is found by OpenCV
  either in the board order or in the reversed one (a 180 degree ambiguity). :func:`detect_corners`
  reverses the list when the vector from the first to the last corner points against
  ``reference_direction`` (default ``(1, 0)``: the first corner is the one on the image's left), so
  the two cameras of a stereo pair agree as long as neither sees the board rotated by ~90 degrees
  with respect to that direction. Square boards (4-fold ambiguity) are rejected.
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
        Half-size of the ``cornerSubPix`` window [px]; None picks 0.35 of the smallest
        corner spacing, clipped to [2, 11] px.
    fallback : bool
        Try the SB detector when the classic one fails.
    reference_direction : (float, float)
        Image direction (x, y) [px] along which the list of corners must run (first -> last);
        the order is reversed otherwise. See the module notes.

    Returns
    -------
    (N, 2) ndarray or None
        Corners (x, y) = (col, row) [px], in :func:`board_object_points` order; None when no board
        is found.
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
        return _normalise_order(c.reshape(-1, 2).astype(float), reference_direction) if ok \
            else None
    ok, c = cv2.findChessboardCorners(
        gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok and fallback:
        ok, c = cv2.findChessboardCornersSB(gray, size, flags=sb_flags)
    if ok:
        c = c.reshape(-1, 2).astype(np.float32)
        if subpix_window is None:
            grid = c.reshape(nr, nc, 2)
            dx = np.linalg.norm(np.diff(grid, axis=1), axis=2).min()
            dy = np.linalg.norm(np.diff(grid, axis=0), axis=2).min()
            win = int(np.clip(np.floor(0.35 * min(dx, dy)), 2, 11))
        else:
            win = int(subpix_window)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        c = cv2.cornerSubPix(gray, c.reshape(-1, 1, 2), (win, win), (-1, -1), crit)
        corners = c.reshape(-1, 2).astype(float)
    if corners is None:
        return None
    return _normalise_order(corners, reference_direction)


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


def detect_in_files(sources, *, inner_corners=(9, 6), method: str = "classic",
                    subpix_window=None, fallback: bool = True, reference_direction=(1.0, 0.0),
                    names=("cam1", "cam2"), min_pairs: int = MIN_PAIRS) -> dict:
    """Detect the chessboard in the stereo image sets of both cameras.

    Images are paired by sorted filename (the k-th image of camera 1 with the k-th of camera 2).
    A pair is usable when the board is found in both images.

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

    Returns
    -------
    dict
        ``px1``, ``px2``: lists of (N, 2) corner arrays [px] of the usable pairs; ``table``: a
        DataFrame with one row per pair (``pair``, ``file1``, ``file2``, ``found1``, ``found2``,
        ``used``); ``missing``: {name: [files where the board was not found]}; ``n_missing``:
        {name: count}; ``image_size``: (width, height) [px]; ``pairs``: indices of the usable
        pairs.

    Raises
    ------
    InputError
        Unreadable file; different image counts or sizes; no board in any image of a camera;
        fewer than ``min_pairs`` usable pairs.
    """
    if len(sources) != 2:
        raise InputError(f"sources must hold the images of 2 cameras, got {len(sources)}")
    _check_inner(inner_corners)
    (f1, w1), (f2, w2) = (_list_images(s, n) for s, n in zip(sources, names))
    if len(f1) != len(f2):
        raise InputError(f"stereo pairing by sorted filename needs as many images in each camera: "
                         f"{len(f1)} in {w1} ({names[0]}) but {len(f2)} in {w2} ({names[1]}); "
                         "remove the unpaired images")
    found = {}
    sizes = set()
    for name, files, where in ((names[0], f1, w1), (names[1], f2, w2)):
        res = []
        for p in files:
            img = _read_gray(p)
            sizes.add((img.shape[1], img.shape[0]))
            res.append(detect_corners(img, inner_corners=inner_corners, method=method,
                                      subpix_window=subpix_window, fallback=fallback,
                                      reference_direction=reference_direction))
        found[name] = res
        miss = [p for p, c in zip(files, res) if c is None]
        if len(miss) == len(files):
            nc, nr = _check_inner(inner_corners)
            raise InputError(f"no chessboard of {nc}x{nr} inner corners found in {len(miss)} of "
                             f"{len(files)} images of {name} ({where}): first {miss[0]}; check "
                             "`calibration.board.inner_corners`")
        if miss:
            log.warning("%s: board not found in %d of %d images (first %s)", name, len(miss),
                        len(files), miss[0])
    if len(sizes) != 1:
        raise InputError(f"calibration images have different sizes {sorted(sizes)}; all images "
                         "of both cameras must have the same size")
    r1, r2 = found[names[0]], found[names[1]]
    table = pd.DataFrame({"pair": np.arange(len(f1)), "file1": [str(p) for p in f1],
                          "file2": [str(p) for p in f2],
                          "found1": [c is not None for c in r1],
                          "found2": [c is not None for c in r2]})
    table["used"] = table["found1"] & table["found2"]
    pairs = np.nonzero(table["used"].to_numpy())[0]
    if len(pairs) < min_pairs:
        raise InputError(f"only {len(pairs)} stereo pairs with the board found in both cameras "
                         f"({w1}, {w2}); at least {min_pairs} are needed (>= 20 advised)")
    return {"px1": [r1[i] for i in pairs], "px2": [r2[i] for i in pairs], "table": table,
            "missing": {names[0]: [str(p) for p, c in zip(f1, r1) if c is None],
                        names[1]: [str(p) for p, c in zip(f2, r2) if c is None]},
            "n_missing": {names[0]: int(sum(c is None for c in r1)),
                          names[1]: int(sum(c is None for c in r2))},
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
                "F": np.asarray(self.F).tolist(), "stereo_intrinsics": self.stereo_intrinsics}

    @classmethod
    def from_dict(cls, d: dict) -> "StereoCalibration":
        return cls(cam1=Camera.from_dict(d["cam1"]), cam2=Camera.from_dict(d["cam2"]),
                   rms_px=tuple(float(v) for v in d["rms_px"]),
                   per_image_rms_px=np.asarray(d["per_image_rms_px"], float).reshape(-1, 2),
                   stereo_rms_px=float(d["stereo_rms_px"]), model=int(d["model"]),
                   flags=int(d["flags"]), n_pairs=int(d["n_pairs"]),
                   E=np.asarray(d["E"], float), F=np.asarray(d["F"], float),
                   stereo_intrinsics=d.get("stereo_intrinsics", "refine"))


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
            srms, K1, D1, K2, D2, R, T, E, F = cv2.stereoCalibrate(
                objs, p1, p2, mono[0][1].copy(), mono[0][2].copy(), mono[1][1].copy(),
                mono[1][2].copy(), (w, h), flags=sflags, criteria=crit)
        except cv2.error as exc:
            raise InputError(f"stereo calibration failed ({exc.err}); check that the corners of "
                             "each pair are in the same order in both cameras") from None
    cam1 = Camera(K=K1, dist=D1, R=np.eye(3), T=np.zeros(3), image_size=(w, h), name="cam1")
    cam2 = Camera(K=K2, dist=D2, R=R, T=np.asarray(T).ravel(), image_size=(w, h), name="cam2")
    return StereoCalibration(cam1=cam1, cam2=cam2, rms_px=(float(mono[0][0]), float(mono[1][0])),
                             per_image_rms_px=np.column_stack([mono[0][3], mono[1][3]]),
                             stereo_rms_px=float(srms), model=m.id, flags=int(sflags),
                             n_pairs=len(objs), E=np.asarray(E, float), F=np.asarray(F, float),
                             stereo_intrinsics=stereo_intrinsics)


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
            "skewness": g, "kurtosis": k, "outlier_share": out_share,
            "outlier_threshold_mm": float(thr), "bimodality": float(bc)}


# --------------------------------------------------------------------------------------------
# Model ranking
# --------------------------------------------------------------------------------------------

def rank_models(stats_by_model: dict, *, max_outlier_share: float = 0.05,
                bimodality_threshold: float = BIMODALITY_THRESHOLD,
                rel_tol: float = 0.05) -> pd.DataFrame:
    """Rank distortion models by their held-out error distributions (§3.2).

    Rule (the mean alone is not enough):

    1. A model is *disqualified* when its distribution is bimodal (Sarle's coefficient
       > ``bimodality_threshold``, 5/9 by default) or outlier-heavy (``outlier_share`` >
       ``max_outlier_share``, 5 % by default). Triangulation errors are heteroscedastic (pairs
       aligned with the viewing depth, far and tilted boards err more), so even a sound
       calibration has a heavy-tailed distribution: on the digital twin 1-3 % of the errors lie
       beyond 5 robust sigmas for every model; a share above 5 % marks a defective tail.
    2. Qualified models are ranked by the RMS error ``score_mm = sqrt(mean^2 + std^2)``, which
       charges a bias and a spread alike.
    3. Among the qualified models whose score is within ``rel_tol`` (5 %) of the best, the one with
       the fewest distortion coefficients is *selected* (parsimony: extra terms that do not
       improve held-out accuracy only fit noise); ties on coefficients go to the better score.

    If no model qualifies, all are ranked by score and the selection is made among all of them,
    with a warning logged.

    Parameters
    ----------
    stats_by_model : dict
        {model number: :func:`heldout_statistics` dict}.

    Returns
    -------
    DataFrame
        Sorted by ``rank`` (1 best): ``model``, ``name``, ``n_coeffs``, ``mean_mm``, ``std_mm``,
        ``score_mm``, ``bimodality``, ``outlier_share``, ``bimodal``, ``outlier_heavy``,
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
                     "score_mm": float(np.hypot(s["mean_mm"], s["std_mm"])),
                     "bimodality": s["bimodality"], "outlier_share": s["outlier_share"]})
    df = pd.DataFrame(rows)
    df["bimodal"] = df["bimodality"] > bimodality_threshold
    df["outlier_heavy"] = df["outlier_share"] > max_outlier_share
    df["qualified"] = ~(df["bimodal"] | df["outlier_heavy"])
    df = df.sort_values(["qualified", "score_mm", "n_coeffs"], ascending=[False, True, True])
    df["rank"] = np.arange(1, len(df) + 1)
    pool = df[df["qualified"]]
    if pool.empty:
        log.warning("rank_models: no model passes the bimodality/outlier checks; selecting by "
                    "score among all models")
        pool = df
    best = pool["score_mm"].min()
    near = pool[pool["score_mm"] <= best * (1.0 + rel_tol)]
    chosen = near.sort_values(["n_coeffs", "score_mm"]).iloc[0]["model"]
    df["selected"] = df["model"] == chosen
    return df.reset_index(drop=True)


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
