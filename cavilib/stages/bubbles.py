"""Stage 05: time-resolved single-bubble dynamics from the fast camera (paper §3.5.2, §4.2).

Maps the params onto library calls:

1. **Detections.** Every fast frame is segmented (``bubbles.segment``) and measured
   (:func:`cavilib.segment.regionprops_table`) -> ``data/detections.parquet``.
2. **Tracking** (§3.5.2). :func:`cavilib.tracking.link` with the last-displacement predictor,
   ``memory`` and gap rows; :func:`cavilib.tracking.classify_tracks` flags merges, splits and short
   lives; tracks that touch the image border (a bubble entering or leaving the field) are excluded
   too, since their areas are cut. What is left are the *single bubbles*.
3. **Scale and position from the stereo pair** (§3.5.2). The fast camera is not calibrated; every
   ``stereo_every``-th fast frame has a stereo frame, whose cavities stage 04 measured in mm² on the
   foil surface (``data/cavities.parquet``). The fast bubbles of those frames are paired with the
   stereo cavities through a homography fast image -> foil plane (x_mm, y_mm), estimated robustly
   from the synchronous frames themselves (see :func:`pair_with_stereo`), then refined by a
   low-order polynomial map that absorbs foil curvature and refraction. On the pairs, the scale
   ``mm2 per px`` is fitted as ``log(area_mm2 / area_px) = poly(x_px, y_px)`` (foil curvature and
   perspective change it across the image) and the positions ``x_c, x_mm, y_mm`` as polynomials
   of ``(x_px, y_px)``; both are then applied to every fast frame.
4. **Features** (Table 4, :func:`cavilib.features.bubble_features`), their distributions (Fig. 15)
   and correlations on all data and after RANSAC (Fig. 16).

Writes ``data/detections.parquet``, ``data/tracks.parquet``, ``data/bubble_pairs.parquet``,
``data/bubble_features.csv`` and ``data/05_summary.json``. On the twin the summary also holds
the tracking scores against the true identities and the feature errors against the features of
the true bubble paths (same features function).

**One camera** (``source: files`` with ``bubbles.video`` and no ``data/cavities.parquet``, or a
``bubbles.scale``; :func:`calibration_mode`): every frame is first turned by
``bubbles.orientation`` so that the flow runs left to right; there is no stereo fit. Areas stay
in pixels (``area_px`` [px2]) and positions in pixels (``x_px``, ``y_px``) unless
``bubbles.scale`` gives ``mm_per_px`` (``area_mm2``, ``x_mm``, ``y_mm``) and/or the foil's
leading / trailing edge columns (``x_c``; with ``foil.chord_mm`` also the mm scale); the
features are then named in pixels (:data:`PX_FEATURES`: ``max_area_px2``, ``speed_px_s``...) and
``summary["units"]`` states the units. ``data/structures.csv`` holds one row per track of any
kind (:func:`structure_table`), since sheet and cloud footage has few single bubbles.
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from .. import features as feat
from ..errors import ChainError, InputError, ParamsError
from ..executor import run_frames
from ..io import open_frames, read_table, write_json, write_table
from ..segment import prepare_reference, regionprops_table
from ..tracking import classify_tracks, link, tracking_scores
from ._common import Context
from ._segment import check_roi, mark_roi_border, segment_kwargs, segment_roi

__all__ = ["BubblesRun", "ScaleFit", "PositionFit", "ImageScale", "run", "fast_source",
           "detect_frames", "orient", "OrientedFrames", "requirements", "user_scale",
           "calibration_mode", "fast_reference", "PX_FEATURES",
           "track", "pair_with_stereo", "fit_scale", "fit_position", "apply_calibration",
           "twin_scores", "summary_table", "structure_table", "segmentation_detail",
           "check_facts", "lifecycle_frames", "pick_bubble",
           "read_cavities"]

log = logging.getLogger(__name__)

DETECTION_COLUMNS = ["frame", "t_s", "label", "area_px", "x_px", "y_px", "major_axis_px",
                     "minor_axis_px", "eccentricity", "touches_border", "mean_intensity"]


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class ScaleFit:
    """``log(area_mm2 / area_px) = sum_k coef_k * m_k(u, v)``, ``(u, v)`` the normalised
    fast-image position ``((x_px - cx) / s, (y_px - cy) / s)``.

    ``coefficient_mm2_px`` is the scale at the image centre [mm2/px]; ``scatter_pct`` the robust
    spread (1.4826 MAD) of the pairs' relative residuals [%].

    ``edge_px`` is the segmenter's edge offset [px]: a region's equivalent radius exceeds the
    bubble's by about a constant (the blurred bright rim is cut outside the true edge), so the
    calibrated area is ``k(u, v) * (sqrt(area_px) - edge_px)**2`` and ``k`` is the scale of
    that corrected area (0: plain proportionality).
    """

    degree: int
    coef: tuple
    centre_px: tuple
    norm_px: float
    coefficient_mm2_px: float
    scatter_pct: float
    n_pairs: int
    n_inliers: int
    edge_px: float = 0.0

    def mm2_per_px(self, x_px, y_px) -> np.ndarray:
        """The fitted scale at fast-image positions [mm2/px] (of the edge-corrected area)."""
        M = _monomials(np.asarray(x_px, float), np.asarray(y_px, float), self.degree,
                       self.centre_px, self.norm_px)
        return np.exp(M @ np.asarray(self.coef))

    def corrected_px(self, area_px) -> np.ndarray:
        """Edge-corrected pixel area ``(sqrt(area_px) - edge_px)**2`` [px] (>= 1/4 px)."""
        r = np.sqrt(np.maximum(np.asarray(area_px, float), 0.0)) - self.edge_px
        return np.maximum(r, 0.5) ** 2

    def area_mm2(self, area_px, x_px, y_px) -> np.ndarray:
        """Calibrated area of fast-camera regions [mm2]."""
        return self.corrected_px(area_px) * self.mm2_per_px(x_px, y_px)

    def as_dict(self) -> dict:
        return {"coefficient": self.coefficient_mm2_px, "scatter_pct": self.scatter_pct,
                "edge_px": self.edge_px,
                "degree": self.degree, "coef": list(self.coef), "centre_px": list(self.centre_px),
                "norm_px": self.norm_px, "n_pairs": self.n_pairs, "n_inliers": self.n_inliers}


@dataclass(frozen=True)
class PositionFit:
    """Polynomial maps of the fast-image position to ``x_c`` [-], ``x_mm``, ``y_mm`` [mm]."""

    degree: int
    coef: dict
    centre_px: tuple
    norm_px: float
    rms: dict

    def __call__(self, x_px, y_px) -> dict:
        M = _monomials(np.asarray(x_px, float), np.asarray(y_px, float), self.degree,
                       self.centre_px, self.norm_px)
        return {k: M @ np.asarray(c) for k, c in self.coef.items()}

    def as_dict(self) -> dict:
        return {"degree": self.degree, "coef": {k: list(v) for k, v in self.coef.items()},
                "centre_px": list(self.centre_px), "norm_px": self.norm_px, "rms": self.rms}


@dataclass(frozen=True)
class ImageScale:
    """A single camera's user-given scale (``bubbles.scale``), without the stereo rig.

    ``mm_per_px`` [mm/px] (None: pixels only); ``leading_edge_px`` / ``trailing_edge_px`` the
    foil's edge columns in the oriented image [px] (None: no x/c); ``chord_mm`` the chord that
    gave ``mm_per_px`` from the edges [mm] (None when ``mm_per_px`` was given); ``source`` one
    of ``"mm_per_px"``, ``"edges"``, ``"edges (x/c only)"``, ``"none"``.
    """

    mm_per_px: float | None
    leading_edge_px: float | None
    trailing_edge_px: float | None
    chord_mm: float | None
    source: str

    @property
    def units(self) -> dict:
        """The units of the run's areas, positions and features."""
        mm = self.mm_per_px is not None
        return {"area": "mm2" if mm else "px2", "position": "mm" if mm else "px",
                "x_c": self.leading_edge_px is not None, "speed": "m/s" if mm else "px/s",
                "scale": self.source}

    def apply(self, rows: pd.DataFrame) -> pd.DataFrame:
        """Add ``area_mm2``, ``x_mm``, ``y_mm`` (with a mm scale; x from the leading edge when
        it is given, else from the image's left column; y from the top row) and ``x_c`` (with
        the edges) to fast-camera rows (a copy)."""
        out = rows.copy()
        x = rows["x_px"].to_numpy(float)
        if self.leading_edge_px is not None:
            out["x_c"] = (x - self.leading_edge_px) / (self.trailing_edge_px
                                                       - self.leading_edge_px)
        if self.mm_per_px is not None:
            k = float(self.mm_per_px)
            out["area_mm2"] = rows["area_px"].to_numpy(float) * k * k
            out["x_mm"] = (x - (self.leading_edge_px or 0.0)) * k
            out["y_mm"] = rows["y_px"].to_numpy(float) * k
        return out

    def as_dict(self) -> dict:
        return {"source": self.source, "mm_per_px": self.mm_per_px,
                "leading_edge_px": self.leading_edge_px,
                "trailing_edge_px": self.trailing_edge_px, "chord_mm": self.chord_mm}


def user_scale(params) -> ImageScale:
    """``bubbles.scale`` as an :class:`ImageScale`.

    ``mm_per_px`` is taken as given; otherwise the edges give ``foil.chord_mm / (trailing -
    leading)`` (unless ``bubbles.scale.mm_from_chord`` is false: x/c only, areas in px2).
    Positions and edges are in the frame turned by ``bubbles.orientation``.

    Raises
    ------
    ParamsError
        Only one of the two edges, or ``trailing_edge_px <= leading_edge_px`` (the flow must run
        left to right: set ``bubbles.orientation``).
    """
    sc = params.bubbles.scale
    le, te = sc.leading_edge_px, sc.trailing_edge_px
    if (le is None) != (te is None):
        raise ParamsError(f"{params.path}: `bubbles.scale`: give both `leading_edge_px` and "
                          f"`trailing_edge_px` (got {le}, {te})")
    if le is not None and not te > le:
        raise ParamsError(f"{params.path}: `bubbles.scale.trailing_edge_px` ({te}) must exceed "
                          f"`leading_edge_px` ({le}): the flow runs left to right in the turned "
                          "frame; set `bubbles.orientation` (e.g. rot180) and give the edges "
                          "in the turned frame")
    if sc.mm_per_px is not None:
        return ImageScale(float(sc.mm_per_px), le, te, None, "mm_per_px")
    if le is not None and sc.mm_from_chord:
        chord = float(params.foil.chord_mm)
        return ImageScale(chord / (te - le), float(le), float(te), chord, "edges")
    if le is not None:
        return ImageScale(None, float(le), float(te), None, "edges (x/c only)")
    return ImageScale(None, None, None, None, "none")


#: Table 4 feature columns of a pixel-only run (same features, pixel units)
PX_FEATURES = {"max_area_mm2": "max_area_px2", "max_rebound_area_mm2": "max_rebound_area_px2",
               "growth_slope_mm2_s": "growth_slope_px2_s", "speed_m_s": "speed_px_s"}


@dataclass(frozen=True)
class BubblesRun:
    """Everything notebook 05 shows.

    ``scale`` / ``position`` are the stereo fits (None for a single-camera run, whose scale is
    ``image_scale``); ``units`` says the units of the areas, positions and features.
    """

    detections: pd.DataFrame
    tracks: pd.DataFrame          # every track row, calibrated, with `kind`
    classes: pd.DataFrame         # one row per track (classify_tracks + border)
    features: pd.DataFrame        # one row per single bubble (index `bubble`)
    pairs: pd.DataFrame           # fast-stereo pairs of the synchronous frames
    scale: ScaleFit
    position: PositionFit
    correlations: pd.DataFrame
    distribution: pd.DataFrame
    summary: dict
    files: dict
    source: object                # the fast frame source
    truth: pd.DataFrame | None    # twin only
    true_features: pd.DataFrame | None
    comparison: pd.DataFrame | None = None   # twin: per single bubble, estimated and true
    image_scale: ImageScale | None = None    # single camera: the user-given scale
    units: dict = dataclasses.field(default_factory=lambda: {
        "area": "mm2", "position": "mm", "x_c": True, "speed": "m/s", "scale": "stereo"})

    @property
    def area_column(self) -> str:
        """``area_mm2`` or ``area_px`` (a pixel count, px2) in tracks and detections."""
        return "area_mm2" if self.units["area"] == "mm2" else "area_px"

    @property
    def max_area_feature(self) -> str:
        return "max_area_mm2" if self.units["area"] == "mm2" else "max_area_px2"


# ----------------------------------------------------------------------------- helpers
def _monomials(x, y, degree, centre, norm):
    u = (x - centre[0]) / norm
    v = (y - centre[1]) / norm
    cols = [u ** (d - j) * v ** j for d in range(degree + 1) for j in range(d + 1)]
    return np.column_stack(cols) if cols else np.ones((u.size, 1))


def _robust_lstsq(M, y, *, k=3.0, iterations=4):
    """Least squares with iterative rejection of residuals beyond ``k`` robust sigmas."""
    keep = np.ones(y.size, bool)
    coef = np.linalg.lstsq(M, y, rcond=None)[0]
    for _ in range(iterations):
        r = y - M @ coef
        s = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep])))
        if not np.isfinite(s) or s <= 0:
            break
        new = np.abs(r) <= k * s
        if new.sum() < M.shape[1] + 1 or np.array_equal(new, keep):
            keep = new if new.sum() >= M.shape[1] + 1 else keep
            break
        keep = new
        coef = np.linalg.lstsq(M[keep], y[keep], rcond=None)[0]
    return coef, keep


def _l1_lstsq(M, y, *, iterations=30, eps=1e-4):
    """Least absolute deviations by iteratively reweighted least squares (a median fit: the
    stereo areas carry a skewed tail from agglomerates and over-segmentation)."""
    coef = np.linalg.lstsq(M, y, rcond=None)[0]
    for _ in range(iterations):
        w = 1.0 / np.maximum(np.abs(y - M @ coef), eps)
        sw = np.sqrt(w)
        new = np.linalg.lstsq(M * sw[:, None], y * sw, rcond=None)[0]
        if np.allclose(new, coef, atol=1e-9):
            break
        coef = new
    r = y - M @ coef
    s = 1.4826 * np.median(np.abs(r))
    return coef, np.abs(r) <= 3.0 * s if s > 0 else np.ones(y.size, bool)


def orient(image: np.ndarray, orientation: str) -> np.ndarray:
    """A frame turned by ``bubbles.orientation`` (a copy unless ``"none"``).

    ``rot180`` (flow right to left -> left to right), ``fliplr`` (mirror columns), ``flipud``
    (mirror rows), ``rot90cw`` / ``rot90ccw`` (a quarter turn clockwise / counter-clockwise as
    the image is displayed, row 0 on top), ``none``.
    """
    img = np.asarray(image)
    if orientation == "none":
        return img
    if orientation == "rot180":
        out = img[::-1, ::-1]
    elif orientation == "fliplr":
        out = img[:, ::-1]
    elif orientation == "flipud":
        out = img[::-1, :]
    elif orientation == "rot90cw":
        out = np.rot90(img, k=-1)
    elif orientation == "rot90ccw":
        out = np.rot90(img, k=1)
    else:
        raise ParamsError(f"`bubbles.orientation`: {orientation!r} is not one of "
                          "none, rot180, fliplr, flipud, rot90cw, rot90ccw")
    return np.ascontiguousarray(out)


class OrientedFrames:
    """A frame source whose frames are turned by ``bubbles.orientation`` as they are read
    (``len``, ``[i]``, ``name(i)``, ``chunks``; picklable for the process executor)."""

    def __init__(self, source, orientation: str):
        self.source = source
        self.orientation = orientation

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i: int) -> np.ndarray:
        return orient(self.source[i], self.orientation)

    def name(self, i: int) -> str:
        return self.source.name(i)

    def chunks(self, size: int = 64, *, start: int = 0, stop: int | None = None):
        from ..io import frame_chunks
        return frame_chunks(self, size, start=start, stop=stop)


def requirements(params) -> list[str]:
    """What stage 05 (notebook 05) lacks to run with these params: one line per missing input,
    naming the key that provides it (empty: it can run). For ``cavilib check``.

    The twin needs nothing. ``source: files`` needs ``bubbles.video``; without
    ``bubbles.scale`` the run is in pixels unless notebook 04's ``cavities.parquet`` exists
    (checked when the stage runs, not here).
    """
    if params.is_twin:
        return []
    missing = []
    if params.bubbles.video is None:
        missing.append("`bubbles.video`: a glob (or TIFF stack / video) of the fast-camera frames")
    sc = params.bubbles.scale
    if (sc.leading_edge_px is None) != (sc.trailing_edge_px is None):
        missing.append("`bubbles.scale`: give both `leading_edge_px` and `trailing_edge_px`")
    return missing


def fast_source(ctx: Context):
    """The fast-camera frames (turned by ``bubbles.orientation``) and, on the twin, the truth
    table (None for user files).

    Returns
    -------
    (source, truth, twin) : a frame source (``len``, ``[i]``, ``name(i)``, ``chunks``), the
    truth DataFrame or None, and the :class:`cavilib.synth.fastcam.FastTwin` or None.
    """
    p = ctx.params
    o = p.bubbles.orientation
    if p.is_twin:
        from ..synth.fastcam import ensure_fast
        twin = ensure_fast(p, ctx.twin)
        if o != "none":
            raise ParamsError(f"{p.path}: `bubbles.orientation: {o}` applies to your own video "
                              "(`source: files`); the twin's flow already runs left to right")
        return twin.video, twin.truth, twin
    if p.bubbles.video is None:
        raise ParamsError(f"{p.path}: `bubbles.video` needs a glob of the fast-camera frames "
                          "(or a TIFF stack / video) when `source: files`")
    src = open_frames(p.bubbles.video)
    return (src if o == "none" else OrientedFrames(src, o)), None, None


def _segment_options(params) -> dict:
    """``bubbles.segment`` as segmenter keywords (the translation shared with stage 04)."""
    return segment_kwargs(params.bubbles.segment, key="bubbles.segment", path=params.path)


#: most frames of ``bubbles.segment.reference`` read for the background (evenly spaced)
REFERENCE_FRAMES = 100


def fast_reference(params):
    """The classical segmenter's background for the fast frames: the per-pixel
    ``bubbles.segment.reference_percentile`` (50: median) of ``bubbles.segment.reference``'s
    files (at most :data:`REFERENCE_FRAMES` of them, evenly spaced), turned like the frames
    (None without it or for another method)."""
    sp = params.bubbles.segment
    if sp.method != "classical" or not sp.reference:
        return None
    key = "bubbles.segment.reference"
    try:
        src = open_frames(sp.reference)
        # a whole video may be its own reference: at most REFERENCE_FRAMES, evenly spaced
        idx = np.unique(np.linspace(0, len(src) - 1, min(len(src), REFERENCE_FRAMES))
                        .round().astype(int))
        stack = np.stack([orient(src[int(i)], params.bubbles.orientation).astype(np.float32)
                          for i in idx])
    except (InputError, ValueError) as exc:
        raise InputError(f"{params.path}: `{key}`: {exc}; give frames of the same camera and "
                         "size as `bubbles.video`") from None
    ref = np.percentile(stack, float(sp.reference_percentile), axis=0).astype(np.float32)
    return prepare_reference(ref, psf_sigma_px=float(sp.psf_sigma_px))


def _detect_chunk(source, seg_opts, fps, chunk, roi=None):
    """Detections of fast frames ``chunk = (start, stop)`` (a top-level, picklable function)."""
    a, b = chunk
    out = []
    for i in range(a, b):
        img = source[i]
        lab = segment_roi(img, roi, **seg_opts)
        props = mark_roi_border(regionprops_table(lab, image=img), roi)
        props.insert(0, "frame", i)
        out.append(props)
    df = pd.concat(out, ignore_index=True) if out else pd.DataFrame()
    if len(df):
        df["t_s"] = df["frame"].to_numpy(float) / fps
    return df


def _detect_shared(chunk, setup):
    source, opts, fps, roi = setup
    return _detect_chunk(source, opts, fps, chunk, roi=roi)


def detect_frames(source, params, *, n_frames: int | None = None, chunk: int = 50,
                  executor: dict | None = None, progress: bool = False) -> pd.DataFrame:
    """Segment and measure every fast frame (one row per detected object).

    Parameters
    ----------
    source : frame source
        ``len(source)`` frames, ``source[i]`` a grey image.
    params : Params
        Uses ``bubbles.segment`` and ``bubbles.fps``.
    n_frames : int, optional
        Analyse the first ``n_frames`` only.

    Returns
    -------
    DataFrame with :data:`DETECTION_COLUMNS`: ``frame``, ``t_s`` [s], ``label``, ``area_px``,
    centroid ``x_px, y_px`` [px], axes [px], ``eccentricity``, ``touches_border``,
    ``mean_intensity``.
    """
    n = len(source) if n_frames is None else min(int(n_frames), len(source))
    if n < 3:
        raise InputError(f"the fast video has {n} frame(s); tracking needs at least 3")
    opts = _segment_options(params)
    ref = fast_reference(params)
    if ref is not None:
        if ref.image.shape != np.shape(source[0])[:2]:
            raise InputError(f"{params.path}: `bubbles.segment.reference` is "
                             f"{ref.image.shape[1]}x{ref.image.shape[0]} px, the fast frames "
                             f"{np.shape(source[0])[1]}x{np.shape(source[0])[0]}; record it with "
                             "the same camera and window")
        opts["background"] = ref
    roi = check_roi(params.bubbles.segment.roi, np.shape(source[0]), key="bubbles.segment",
                    path=params.path)
    chunks = [(a, min(a + chunk, n)) for a in range(0, n, chunk)]
    shared = (source, opts, float(params.bubbles.fps), roi)   # sent once to each worker
    parts = run_frames(_detect_shared, chunks, executor=executor, progress=progress,
                       setup=shared)
    parts = [p for p in parts if len(p)]
    if not parts:
        raise InputError("no bubble was detected in any fast frame; check `bubbles.segment` "
                         "(polarity, min_area_px) or the video")
    det = pd.concat(parts, ignore_index=True)
    return det[DETECTION_COLUMNS].reset_index(drop=True)


def _flow_prior(det: pd.DataFrame, gate_px: float) -> np.ndarray:
    """Median nearest-neighbour displacement between consecutive frames [px/frame]."""
    f = det["frame"].to_numpy()
    P = det[["x_px", "y_px"]].to_numpy(float)
    big = 10.0 * (np.ptp(P) + 10.0 * gate_px)
    A = np.column_stack([P, f * big])
    B = np.column_stack([P, (f - 1) * big])    # frame f+1 placed on top of frame f
    d, j = cKDTree(B).query(A, distance_upper_bound=gate_px)
    ok = np.isfinite(d)
    if ok.sum() < 5:
        return np.zeros(2)
    return np.median(P[j[ok]] - P[ok], axis=0)


def track(det: pd.DataFrame, params) -> tuple[pd.DataFrame, pd.DataFrame, np.ndarray]:
    """Link detections (§3.5.2) and classify the tracks.

    Returns
    -------
    tracks : DataFrame
        Detections plus gap rows with ``bubble`` (track id), ``interpolated`` and ``kind``.
    classes : DataFrame
        One row per track: :func:`cavilib.tracking.classify_tracks` plus ``'border'`` for
        tracks with a detection touching the image border (cut areas); merge/split first,
        then border, then short.
    v0 : (2,) ndarray
        The flow prior used for newborn tracks [px/frame].
    """
    tp = params.bubbles.tracking
    v0 = _flow_prior(det, tp.search_range_px)
    tr = link(det, search_range_px=tp.search_range_px, memory=int(tp.memory),
              predictor=tp.predictor, pos_columns=("x_px", "y_px"), t_column="frame",
              id_column="bubble", fill_gaps=True, initial_velocity_px=v0,
              area_column="area_px", gate_min_px=float(tp.gate_min_px),
              gate_radius_factor=float(tp.gate_radius_factor),
              max_area_ratio=tp.max_area_ratio, radius_slack_px=float(tp.radius_slack_px),
              velocity_area_jump=tp.velocity_area_jump,
              rebound_area_share=tp.rebound_area_share,
              extent_column="major_axis_px" if tp.fragment_margin_px is not None else None,
              fragment_margin_px=tp.fragment_margin_px)
    tr["t_s"] = tr["frame"].to_numpy(float) / float(params.bubbles.fps)
    cls = classify_tracks(tr, min_length=int(tp.min_length), max_area_jump=tp.max_area_jump,
                          neighbour_px=tp.neighbour_px, event_frames=int(tp.event_frames),
                          area_column="area_px", pos_columns=("x_px", "y_px"),
                          t_column="frame", id_column="bubble",
                          contact_margin_px=tp.contact_margin_px,
                          partner_area_ratio=tp.partner_area_ratio)
    real = tr[~tr["interpolated"].to_numpy(bool)]
    border_ids = np.unique(real.loc[real["touches_border"].astype(bool).to_numpy(), "bubble"])
    is_border = cls["bubble"].isin(border_ids).to_numpy() & cls["kind"].isin(
        ["single", "short"]).to_numpy()
    cls.loc[is_border, "kind"] = "border"
    cls.loc[is_border, "reason"] = "touches the image border (area cut)"
    cls.attrs["counts"] = {k: int((cls["kind"] == k).sum())
                           for k in ("single", "merge", "split", "short", "border")}
    kind = dict(zip(cls["bubble"], cls["kind"]))
    tr["kind"] = tr["bubble"].map(kind).astype(str)
    return tr, cls, v0


def _mark_free(classes, tracks, min_max_area_mm2):
    """Single tracks whose largest area stays below ``min_max_area_mm2`` become ``'free'``:
    free bubbles off the wall and clutter have no growth-collapse life cycle (§4.2)."""
    real = tracks[~tracks["interpolated"].to_numpy(bool)]
    amax = real.groupby("bubble")["area_mm2"].max()
    small = set(amax.index[amax < min_max_area_mm2])
    cls = classes.copy()
    m = (cls["kind"] == "single") & cls["bubble"].isin(small)
    cls.loc[m, "kind"] = "free"
    cls.loc[m, "reason"] = f"largest area < bubbles.min_max_area_mm2 = {min_max_area_mm2} mm2"
    cls.attrs["counts"] = {k: int((cls["kind"] == k).sum())
                           for k in ("single", "merge", "split", "short", "border", "free")}
    tr = tracks.copy()
    tr["kind"] = tr["bubble"].map(dict(zip(cls["bubble"], cls["kind"]))).astype(str)
    return cls, tr


def _mark_incomplete(classes, tracks, max_end_fraction, max_start_x_c, margin_frames):
    """Single tracks whose life was cut become ``'incomplete'``.

    A bubble's life begins and ends below the detection limit (inception, final collapse), so
    a track whose first or last detected area exceeds ``max_end_fraction`` x its largest one
    was cut (by a merge or split the classification missed, a tracking loss); a life begins at
    inception near the leading edge, so a track first seen downstream of ``max_start_x_c`` is
    the continuation of a lost one (e.g. a rebound whose collapse was bridged by no track);
    tracks seen within ``margin_frames`` of the video's first or last frame may be cut by it.
    """
    real = tracks[~tracks["interpolated"].to_numpy(bool)].sort_values(["bubble", "frame"])
    g = real.groupby("bubble")["area_px"]
    amax, a0, a1 = g.max(), g.first(), g.last()
    cut = set(amax.index[(a0 > max_end_fraction * amax) | (a1 > max_end_fraction * amax)])
    if "x_c" in real.columns:
        x0 = real.groupby("bubble")["x_c"].first()
        cut |= set(x0.index[x0 > max_start_x_c])
    first, last = int(real["frame"].min()), int(real["frame"].max())
    fr = real.groupby("bubble")["frame"]
    video_end = set(fr.min().index[(fr.min() <= first + margin_frames)
                                   | (fr.max() >= last - margin_frames)])
    cls = classes.copy()
    m = (cls["kind"] == "single") & cls["bubble"].isin(cut | video_end)
    cls.loc[m, "kind"] = "incomplete"
    cls.loc[m, "reason"] = (f"first or last area > bubbles.max_end_area_fraction = "
                            f"{max_end_fraction} x the largest, first seen beyond "
                            f"x/c = {max_start_x_c}, or cut by the video's ends")
    cls.attrs["counts"] = {k: int((cls["kind"] == k).sum())
                           for k in ("single", "merge", "split", "short", "border", "incomplete",
                                     "free")}
    tr = tracks.copy()
    tr["kind"] = tr["bubble"].map(dict(zip(cls["bubble"], cls["kind"]))).astype(str)
    return cls, tr


def calibration_mode(ctx: Context) -> str:
    """How stage 05 scales the fast camera: ``"stereo"`` (the twin, or user files with notebook
    04's ``data/cavities.parquet`` and no ``bubbles.scale``: the fast-stereo fit) or
    ``"single"`` (one camera: ``bubbles.scale`` if given, else pixels)."""
    p = ctx.params
    if p.is_twin:
        return "stereo"
    sc = p.bubbles.scale
    given = sc.mm_per_px is not None or sc.leading_edge_px is not None \
        or sc.trailing_edge_px is not None
    return "stereo" if not given and (ctx.data / "cavities.parquet").is_file() else "single"


def read_cavities(ctx: Context) -> pd.DataFrame:
    """The stereo cavities of stage 04 (``data/cavities.parquet``), matched rows with areas."""
    path = ctx.data / "cavities.parquet"
    if not path.is_file():
        raise ChainError(f"{path}: not found; run notebook 04 (chordwise distributions) for "
                         f"condition {ctx.params.condition.name} first: stage 05 takes its mm2 "
                         "scale from the stereo cavities")
    from ._common import check_fresh
    check_fresh(ctx, path, "04")
    cav = read_table(path)
    need = ["frame", "area_mm2", "centroid_x_mm", "centroid_y_mm", "x_c"]
    missing = [c for c in need if c not in cav.columns]
    if missing:
        raise InputError(f"{path}: lacks column(s) {missing}; re-run notebook 04")
    if "matched" in cav.columns:
        cav = cav[cav["matched"].astype(bool)]
    ok = np.isfinite(cav[need[1:]].to_numpy(float)).all(axis=1) & (cav["area_mm2"] > 0)
    return cav[ok].reset_index(drop=True)


# ----------------------------------------------------------------------------- pairing
def _assign_within(pred, target, gate):
    """One-to-one nearest pairs within ``gate`` (minimum total distance)."""
    if len(pred) == 0 or len(target) == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    D = np.linalg.norm(pred[:, None, :] - target[None, :, :], axis=2)
    C = np.where(D <= gate, D, 1e6)
    r, c = linear_sum_assignment(C)
    ok = C[r, c] < 1e6
    return r[ok], c[ok], D[r[ok], c[ok]]


def _match_instants(pred, inst_d, target, inst_c, gate):
    """One-to-one matching within ``gate`` inside each instant (loop over instants)."""
    order_d, order_c = np.argsort(inst_d, kind="stable"), np.argsort(inst_c, kind="stable")
    ud, sd = np.unique(inst_d[order_d], return_index=True)
    uc, sc = np.unique(inst_c[order_c], return_index=True)
    ed, ec = np.r_[sd[1:], len(order_d)], np.r_[sc[1:], len(order_c)]
    where_c = dict(zip(uc, zip(sc, ec)))
    di, ci, res = [np.zeros(0, int)], [np.zeros(0, int)], [np.zeros(0)]
    for k, a0, a1 in zip(ud, sd, ed):
        if k not in where_c:
            continue
        c0, c1 = where_c[k]
        ia, ib = order_d[a0:a1], order_c[c0:c1]
        r, c, dist = _assign_within(pred[ia], target[ib], gate)
        di.append(ia[r]), ci.append(ib[c]), res.append(dist)
    return np.concatenate(di), np.concatenate(ci), np.concatenate(res)


def _apply_similarity(xy, a, b, refl):
    z = xy[:, 0] + 1j * xy[:, 1]
    w = a * (np.conj(z) if refl else z) + b
    return np.column_stack([w.real, w.imag])


def _best_similarity(d, cav, *, gate_mm, n_top=8, n_hyp_instants=40, n_eval_instants=12):
    """The similarity (with or without reflection) fast px -> foil mm that explains most
    bubbles of the synchronous instants.

    Hypotheses come from two fast bubbles and two stereo cavities of one instant (among the
    ``n_top`` largest of each), kept only when the two area ratios ``mm2 / px`` agree with
    each other and with the squared scale of the similarity (a strong filter: wrong pairings
    rarely pass). Each hypothesis is scored by the number of fast bubbles of
    ``n_eval_instants`` instants that land within ``gate_mm`` of a stereo cavity of the same
    instant.

    Returns (a, b, reflected) of ``w = a z + b`` (``a conj(z) + b`` if reflected), or None.
    """
    inst = np.intersect1d(np.unique(d["stereo_frame"]), np.unique(cav["frame"]))
    if inst.size == 0:
        return None
    pick = lambda n: inst[np.unique(np.linspace(0, inst.size - 1, min(n, inst.size)).round()
                                    .astype(int))]
    A, B, R = [], [], []
    for k in pick(n_hyp_instants):       # loop over a few dozen instants
        f = d[d["stereo_frame"] == k].nlargest(n_top, "area_px")
        c = cav[cav["frame"] == k].nlargest(n_top, "area_mm2")
        if len(f) < 2 or len(c) < 2:
            continue
        zf = (f["x_px"] + 1j * f["y_px"]).to_numpy()
        zc = (c["centroid_x_mm"] + 1j * c["centroid_y_mm"]).to_numpy()
        af, ac = f["area_px"].to_numpy(float), c["area_mm2"].to_numpy(float)
        i1, i2 = np.triu_indices(len(f), 1)
        j1, j2 = np.nonzero(~np.eye(len(c), dtype=bool))
        I1, J1 = np.meshgrid(i1, j1, indexing="ij")
        I2, J2 = np.meshgrid(i2, j2, indexing="ij")
        I1, I2, J1, J2 = I1.ravel(), I2.ravel(), J1.ravel(), J2.ravel()
        r1, r2 = np.log(ac[J1] / af[I1]), np.log(ac[J2] / af[I2])
        dz = zf[I2] - zf[I1]
        dw = zc[J2] - zc[J1]
        ok = np.abs(dz) > 3.0
        ls2 = 2 * np.log(np.abs(dw[ok]) / np.abs(dz[ok]))
        I1, I2, J1, J2, r1, r2, dz, dw = (v[ok] for v in (I1, I2, J1, J2, r1, r2, dz, dw))
        good = (np.abs(r1 - r2) < 0.35) & (np.abs(0.5 * (r1 + r2) - ls2) < 0.45)
        for refl in (False, True):
            den = np.conj(dz[good]) if refl else dz[good]
            a = dw[good] / den
            z1 = np.conj(zf[I1[good]]) if refl else zf[I1[good]]
            A.append(a), B.append(zc[J1[good]] - a * z1), R.append(np.full(a.size, refl))
    if not A or sum(len(a) for a in A) == 0:
        return None
    A, B, R = np.concatenate(A), np.concatenate(B), np.concatenate(R)
    ev = pick(n_eval_instants)
    fe = d[d["stereo_frame"].isin(ev)]
    ce = cav[cav["frame"].isin(ev)]
    big = 1e6
    tree = cKDTree(np.column_stack([ce["centroid_x_mm"], ce["centroid_y_mm"],
                                    ce["frame"].to_numpy(float) * big]))
    zf = (fe["x_px"] + 1j * fe["y_px"]).to_numpy()
    kf = fe["stereo_frame"].to_numpy(float) * big
    score = np.zeros(A.size)
    for s0 in range(0, A.size, 500):      # blocks of hypotheses, vectorised inside
        sl = slice(s0, min(s0 + 500, A.size))
        Z = np.where(R[sl, None], np.conj(zf)[None, :], zf[None, :])
        W = A[sl, None] * Z + B[sl, None]
        q = np.column_stack([W.real.ravel(), W.imag.ravel(), np.tile(kf, W.shape[0])])
        dist, _ = tree.query(q, distance_upper_bound=gate_mm)
        score[sl] = np.isfinite(dist).reshape(W.shape).sum(axis=1)
    best = int(np.argmax(score))
    log.info("pairing: %d similarity hypotheses, best explains %d of %d bubbles", A.size,
             int(score[best]), len(fe))
    return A[best], B[best], bool(R[best])


def pair_with_stereo(det: pd.DataFrame, cavities: pd.DataFrame, params) -> tuple[pd.DataFrame, dict]:
    """Pair the fast bubbles of the synchronous frames with the stereo cavities (§3.5.2).

    The fast camera is uncalibrated, so the pairing needs no camera model:

    1. putative pairs are all (fast bubble, stereo cavity) pairs of the same instant (fast frame
       ``stereo_offset + stereo_every * k`` with stereo frame ``k``), bubbles touching the
       border left out;
    2. they are pre-filtered on the scale: the true pairs share (up to the smooth variation
       across the image and the measurement noise) one ratio ``area_mm2 / area_px``, so pairs
       whose log ratio is farther than ``log(2)`` from the mode of all putative log ratios are
       dropped;
    3. a homography fast pixel -> foil plane ``(centroid_x_mm, centroid_y_mm)`` is fitted by
       RANSAC (``bubbles.pair_ransac_mm``) to the putative pairs: wrong pairs are inconsistent
       between instants, the true ones share one mapping. RANSAC runs first on the sparse
       instants (<= 4 bubbles each), where true pairs are at least a quarter of the candidates;
    4. each instant is then matched one-to-one within ``bubbles.pair_gate_mm`` of the
       prediction, the map is refitted as a polynomial of degree ``bubbles.position_degree``
       (the foil is curved and the window refracts, so a plane homography is only the first
       step) and the instant matched again.

    Returns
    -------
    pairs : DataFrame
        One row per pair: ``frame`` (fast), ``stereo_frame``, ``x_px, y_px, area_px`` (fast),
        ``area_mm2, x_c, x_mm, y_mm`` (stereo), ``residual_mm``, ``det_index`` (row of
        ``det``), ``cavity_index`` (row of ``cavities``).
    report : dict
        ``n_sync_frames``, ``n_putative``, ``n_ransac_inliers``, ``n_pairs``,
        ``median_residual_mm``, ``homography`` (3x3 list).
    """
    b = params.bubbles
    every, off = int(b.stereo_every), int(b.stereo_offset)
    d = det[~det["touches_border"].astype(bool)]
    d = d[(d["frame"] - off) % every == 0]
    d = d.assign(stereo_frame=(d["frame"] - off) // every)
    cav = cavities[cavities["frame"].isin(np.unique(d["stereo_frame"]))]
    if len(d) == 0 or len(cav) == 0:
        raise InputError(f"no fast bubble at the instants of the stereo frames "
                         f"({len(d)} fast detections on synchronous frames, {len(cav)} stereo "
                         "cavities there): check `bubbles.stereo_every`, `bubbles.stereo_offset` "
                         "and that the fast video and data/cavities.parquet cover the same time")
    # 1. putative pairs: every fast bubble with every stereo cavity of the same instant
    nd = d["stereo_frame"].value_counts()
    nc = cav["frame"].value_counts()
    n_put = int((nd * nc.reindex(nd.index).fillna(0)).sum())
    # 2.-3. two-point similarity hypotheses with a consistent scale, scored over many
    # instants; then RANSAC homography on the pairs the best one explains
    S0 = _best_similarity(d, cav, gate_mm=3.0 * float(b.pair_gate_mm))
    if S0 is None:
        raise InputError("no consistent fast-image -> foil mapping found among the bubbles of "
                         "the synchronous frames; check `bubbles.stereo_every` / "
                         "`stereo_offset` or analyse more frames")
    a_sim, b_sim, refl = S0
    pd_xy = _apply_similarity(d[["x_px", "y_px"]].to_numpy(float), a_sim, b_sim, refl)
    di0, ci0 = _match_instants(pd_xy, d["stereo_frame"].to_numpy(),
                               cav[["centroid_x_mm", "centroid_y_mm"]].to_numpy(float),
                               cav["frame"].to_numpy(), 3.0 * float(b.pair_gate_mm))[:2]
    if len(di0) < max(8, b.min_pairs // 2):
        raise InputError(f"only {len(di0)} fast-stereo pairs agree with the best mapping; "
                         "analyse more frames or raise `bubbles.pair_gate_mm`")
    src = d[["x_px", "y_px"]].to_numpy(np.float64)[di0]
    dst = cav[["centroid_x_mm", "centroid_y_mm"]].to_numpy(np.float64)[ci0]
    Hs, mask = cv2.findHomography(src, dst, cv2.RANSAC, float(b.pair_ransac_mm),
                                  maxIters=5000, confidence=0.999)
    if Hs is None:
        raise InputError("the fast-image -> foil homography failed on the candidate pairs; "
                         "raise `bubbles.pair_ransac_mm`")
    H = Hs / Hs[2, 2]
    n_ransac = int(np.count_nonzero(
        np.linalg.norm(cv2.perspectiveTransform(src[None], H)[0] - dst, axis=1)
        <= b.pair_ransac_mm))
    n_sim = int(len(di0))
    # 4. per-instant one-to-one matching, polynomial refinement
    det_xy = d[["x_px", "y_px"]].to_numpy(float)
    cav_xy = cav[["centroid_x_mm", "centroid_y_mm"]].to_numpy(float)
    predict = lambda xy: cv2.perspectiveTransform(xy[None].astype(np.float64), H)[0]
    sf_d, sf_c = d["stereo_frame"].to_numpy(), cav["frame"].to_numpy()
    centre = (float(det["x_px"].mean()), float(det["y_px"].mean()))
    norm = float(max(np.ptp(det["x_px"]), np.ptp(det["y_px"]), 1.0)) / 2
    poly = None
    for _ in range(3):
        pred = predict(det_xy)
        di, ci, res = _match_instants(pred, sf_d, cav_xy, sf_c, float(b.pair_gate_mm))
        deg = int(b.position_degree)
        if len(di) < max(b.min_pairs, 3 * (deg + 1) * (deg + 2) // 2):
            break
        M = _monomials(det_xy[di, 0], det_xy[di, 1], deg, centre, norm)
        cx, kx = _robust_lstsq(M, cav_xy[ci, 0])
        cy, ky = _robust_lstsq(M, cav_xy[ci, 1])
        poly = (cx, cy)
        predict = lambda xy, cx=cx, cy=cy: np.column_stack([
            _monomials(xy[:, 0], xy[:, 1], deg, centre, norm) @ cx,
            _monomials(xy[:, 0], xy[:, 1], deg, centre, norm) @ cy])
    if len(di) < b.min_pairs:
        raise InputError(f"only {len(di)} fast-stereo pairs within `bubbles.pair_gate_mm` = "
                         f"{b.pair_gate_mm} mm; need `bubbles.min_pairs` = {b.min_pairs}")
    drow, crow = d.iloc[di], cav.iloc[ci]
    pairs = pd.DataFrame({
        "frame": drow["frame"].to_numpy(), "stereo_frame": drow["stereo_frame"].to_numpy(),
        "x_px": drow["x_px"].to_numpy(float), "y_px": drow["y_px"].to_numpy(float),
        "area_px": drow["area_px"].to_numpy(float),
        "area_mm2": crow["area_mm2"].to_numpy(float), "x_c": crow["x_c"].to_numpy(float),
        "x_mm": crow["centroid_x_mm"].to_numpy(float),
        "y_mm": crow["centroid_y_mm"].to_numpy(float), "residual_mm": res,
        "det_index": drow.index.to_numpy(), "cavity_index": crow.index.to_numpy()})
    report = {"n_sync_frames": int(np.unique(sf_d).size), "n_putative": int(n_put),
              "n_similarity_pairs": n_sim, "n_ransac_inliers": n_ransac, "n_pairs": int(len(pairs)),
              "median_residual_mm": float(np.median(res)), "homography": H.tolist(),
              "refined_polynomial": poly is not None}
    return pairs.sort_values(["frame", "x_px"]).reset_index(drop=True), report


def fit_scale(pairs: pd.DataFrame, *, degree: int = 1, centre_px=None, norm_px=None,
              fit_edge: bool = False, edge_range_px=(-1.0, 3.0)) -> ScaleFit:
    """Fit the pixel-area -> mm2 scale on the fast-stereo pairs (robust, log-ratio polynomial).

    The polynomial of ``log(area_mm2 / area_px)`` is fitted by least absolute deviations (a
    median fit), so stereo cavities that hold several bubbles, or a skewed stereo area error,
    do not pull the scale; ``scatter_pct`` is the robust spread of the residuals.

    Parameters
    ----------
    pairs : DataFrame
        ``x_px, y_px, area_px`` (fast) and ``area_mm2`` (stereo), e.g. :func:`pair_with_stereo`.
    degree : int
        Degree of the polynomial in the normalised fast-image position (0 = one constant ratio).
    fit_edge : bool
        Also fit the segmenter's edge offset ``edge_px`` (see :class:`ScaleFit`) by a search
        over ``edge_range_px`` [px] minimising the absolute log residuals: small bubbles are
        inflated more than big ones by a rim of constant width, which a single ratio cannot
        follow. False: ``edge_px = 0``.

    Returns
    -------
    ScaleFit
    """
    need = ["x_px", "y_px", "area_px", "area_mm2"]
    if not isinstance(pairs, pd.DataFrame) or any(c not in pairs for c in need):
        raise InputError(f"`pairs` must be a DataFrame with columns {need}")
    x, y = pairs["x_px"].to_numpy(float), pairs["y_px"].to_numpy(float)
    lr = np.log(pairs["area_mm2"].to_numpy(float) / pairs["area_px"].to_numpy(float))
    if not np.all(np.isfinite(lr)):
        raise InputError("`pairs` holds non-positive areas; drop those rows first")
    n_coef = (degree + 1) * (degree + 2) // 2
    if len(pairs) < max(4, 2 * n_coef):
        raise InputError(f"{len(pairs)} pairs are too few for a degree-{degree} scale fit "
                         f"(need >= {max(4, 2 * n_coef)}); lower `bubbles.scale_degree`")
    centre = centre_px or (float(x.mean()), float(y.mean()))
    norm = norm_px or float(max(np.ptp(x), np.ptp(y), 1.0)) / 2
    M = _monomials(x, y, degree, centre, norm)
    a_px = pairs["area_px"].to_numpy(float)
    log_mm2 = np.log(pairs["area_mm2"].to_numpy(float))

    def _fit(edge):
        lr_e = log_mm2 - 2 * np.log(np.maximum(np.sqrt(a_px) - edge, 0.5))
        coef_e, keep_e = _l1_lstsq(M, lr_e)
        return coef_e, keep_e, lr_e - M @ coef_e

    edge = 0.0
    if fit_edge:
        grid = np.linspace(float(edge_range_px[0]), float(edge_range_px[1]), 81)
        cost = [np.abs(_fit(e)[2]).sum() for e in grid]
        edge = float(grid[int(np.argmin(cost))])
    coef, keep, r = _fit(edge)
    scatter = 100 * 1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep]))))
    return ScaleFit(degree=int(degree), coef=tuple(float(c) for c in coef),
                    centre_px=tuple(centre), norm_px=float(norm),
                    coefficient_mm2_px=float(np.exp(coef[0])), scatter_pct=scatter,
                    n_pairs=int(len(pairs)), n_inliers=int(keep.sum()), edge_px=edge)


def fit_position(pairs: pd.DataFrame, *, degree: int = 2, centre_px=None,
                 norm_px=None) -> PositionFit:
    """Fit ``x_c``, ``x_mm``, ``y_mm`` of the stereo cavities as polynomials of the fast-image
    position of their partners (robust least squares)."""
    need = ["x_px", "y_px", "x_c", "x_mm", "y_mm"]
    if not isinstance(pairs, pd.DataFrame) or any(c not in pairs for c in need):
        raise InputError(f"`pairs` must be a DataFrame with columns {need}")
    x, y = pairs["x_px"].to_numpy(float), pairs["y_px"].to_numpy(float)
    n_coef = (degree + 1) * (degree + 2) // 2
    if len(pairs) < 2 * n_coef:
        raise InputError(f"{len(pairs)} pairs are too few for a degree-{degree} position fit; "
                         "lower `bubbles.position_degree`")
    centre = centre_px or (float(x.mean()), float(y.mean()))
    norm = norm_px or float(max(np.ptp(x), np.ptp(y), 1.0)) / 2
    M = _monomials(x, y, degree, centre, norm)
    coef, rms = {}, {}
    for k in ("x_c", "x_mm", "y_mm"):
        v = pairs[k].to_numpy(float)
        c, keep = _robust_lstsq(M, v)
        coef[k] = tuple(float(t) for t in c)
        rms[k] = float(np.sqrt(np.mean((v - M @ c)[keep] ** 2)))
    return PositionFit(int(degree), coef, tuple(centre), float(norm), rms)


def apply_calibration(tracks: pd.DataFrame, scale: ScaleFit, position: PositionFit) -> pd.DataFrame:
    """Add ``area_mm2``, ``x_c``, ``x_mm``, ``y_mm`` to fast-camera rows (a copy)."""
    x = tracks["x_px"].to_numpy(float)
    y = tracks["y_px"].to_numpy(float)
    out = tracks.copy()
    out["area_mm2"] = scale.area_mm2(tracks["area_px"].to_numpy(float), x, y)
    for k, v in position(x, y).items():
        out[k] = v
    return out


# ----------------------------------------------------------------------------- twin scoring
def _truth_ids(rows: pd.DataFrame, truth: pd.DataFrame, *, gate_px: float = 4.0) -> np.ndarray:
    """True bubble id of each detection: the nearest visible true centroid of the same frame
    within ``max(gate_px, 0.6 x equivalent radius)``, if the detection is no larger than
    ``3 x max(true area, 10 px) + 20 px``; a true bubble claimed twice keeps the nearer
    detection; -1 for clutter (and for blobs of several bubbles)."""
    t = truth[truth["visible"].astype(bool)]
    P = t[["x_px", "y_px"]].to_numpy(float)
    span = 10.0 * (np.ptp(P) + np.ptp(rows[["x_px", "y_px"]].to_numpy(float)) + 100.0)
    A = np.column_stack([P, t["frame"].to_numpy(float) * span])
    Q = np.column_stack([rows[["x_px", "y_px"]].to_numpy(float),
                         rows["frame"].to_numpy(float) * span])
    req = np.maximum(gate_px, 0.6 * np.sqrt(rows["area_px"].to_numpy(float) / np.pi))
    d, j = cKDTree(A).query(Q, distance_upper_bound=float(req.max()))
    ok = np.isfinite(d) & (d <= req)
    # the true footprint must be able to explain the detection's size (a clutter region, e.g.
    # the leading-edge glint, or a blob of many bubbles is nobody's detection)
    a_true = np.where(ok, t["area_px"].to_numpy(float)[np.minimum(j, len(t) - 1)], 0.0)
    ok &= rows["area_px"].to_numpy(float) <= 3.0 * np.maximum(a_true, 10.0) + 20.0
    ids = np.full(len(rows), -1, np.int64)
    jj = np.where(ok, j, -1)
    # duplicates: keep the nearest detection per true row
    o = np.lexsort((d, jj))
    first = np.r_[True, jj[o][1:] != jj[o][:-1]]
    keep = np.zeros(len(rows), bool)
    keep[o[first]] = True
    keep &= ok
    ids[keep] = t["bubble_id"].to_numpy()[jj[keep]]
    return ids


def _isolated_bubbles(truth: pd.DataFrame, *, margin_px: float = 2.0) -> np.ndarray:
    """Ids of the true bubbles whose image footprint never comes within ``margin_px`` of
    another visible footprint over their visible life: the bubbles a tracker can follow as one
    object; the rest merge in the image, which the paper excludes.

    Each footprint is bounded by the image ellipse of its semi-axis vectors (truth columns
    ``ax_px, ay_px, bx_px, by_px``; equivalent circles when absent); two footprints may touch
    when the distance of their centres is below the sum of the ellipses' extents (support
    functions) along the line joining them plus the margin (a conservative test: a spanwise
    stretched collapsing bubble touches a neighbour above or below it sooner than its
    equivalent circle says).
    """
    t = truth[truth["visible"].astype(bool)]
    P = t[["x_px", "y_px"]].to_numpy(float)
    if {"ax_px", "ay_px", "bx_px", "by_px"} <= set(t.columns):
        A = t[["ax_px", "ay_px"]].to_numpy(float)
        B = t[["bx_px", "by_px"]].to_numpy(float)
    else:
        r = np.sqrt(np.maximum(t["area_px"].to_numpy(float), 1.0) / np.pi)
        A = np.column_stack([r, 0 * r])
        B = np.column_stack([0 * r, r])
    ext = np.maximum(np.hypot(*A.T), np.hypot(*B.T))
    ext = np.maximum(ext, 0.5)
    big = 1e6
    tree = cKDTree(np.column_stack([P, t["frame"].to_numpy(float) * big]))
    pairs = tree.query_pairs(2 * float(ext.max()) + margin_px, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    dv = P[j] - P[i]
    d = np.linalg.norm(dv, axis=1)
    u = dv / np.maximum(d, 1e-9)[:, None]
    h = lambda k: np.maximum(np.hypot((A[k] * u).sum(1), (B[k] * u).sum(1)), 0.5)
    touch = d < h(i) + h(j) + margin_px
    bad = np.unique(t["bubble_id"].to_numpy()[pairs[touch].ravel()])
    ids = np.unique(t["bubble_id"])
    return ids[~np.isin(ids, bad)]


def detection_limit_px(rows_truth_id, rows_frame, truth, ids, *, min_area_px: float,
                       level: float = 0.5) -> tuple[float, pd.DataFrame]:
    """The segmenter's detection limit on the twin: the smallest true image footprint [px]
    from which at least ``level`` of the visible, unhidden footprints of bubbles ``ids`` are
    detected (in geometric area bins, from ``min_area_px``).

    Returns (limit_px, table of bins with ``area_px`` (bin start), ``n`` and ``detected``).
    """
    t = truth[truth["visible"].astype(bool) & ~truth["hidden"].astype(bool)
              & truth["bubble_id"].isin(ids)]
    got = pd.MultiIndex.from_arrays([np.asarray(rows_frame), np.asarray(rows_truth_id)])
    key = pd.MultiIndex.from_arrays([t["frame"].to_numpy(), t["bubble_id"].to_numpy()])
    det = key.isin(got)
    edges = min_area_px * 1.25 ** np.arange(0, 20)
    k = np.digitize(t["area_px"].to_numpy(float), edges) - 1
    tab = pd.DataFrame({"bin": k, "det": det})
    tab = tab[tab["bin"] >= 0].groupby("bin")["det"].agg(["size", "mean"])
    tab = pd.DataFrame({"area_px": edges[tab.index], "n": tab["size"].to_numpy(),
                        "detected": tab["mean"].to_numpy()})
    ok = tab[(tab["n"] >= 10) & (tab["detected"] >= level)]
    limit = float(ok["area_px"].iloc[0]) if len(ok) else float(min_area_px)
    return max(limit, float(min_area_px)), tab


def twin_scores(tracks, classes, features, truth, params) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    """Tracking scores against the true identities and feature errors against the true paths.

    Populations: ``tracking`` scores the true bubbles that never touch another in the segmented
    image (:func:`_isolated_bubbles` with a margin of the gap the segmenter bridges,
    ``2 x bubbles.segment.closing_px + 1`` px), ``tracking_isolated_2px`` the same with a 2 px
    margin, ``tracking_single`` the tracks kept as single bubbles, ``tracking_all`` every
    detection.
    ``id_switch_pct`` is the number of identity switches over the number of tracks [%].

    The true features are computed from each true bubble's **visible life**: the truth rows
    where its true image footprint is at least the segmenter's detection limit
    (:func:`detection_limit_px`, measured on the isolated bubbles: half of the footprints of
    that size are detected) and inside the image, flicker frames included, with the same
    :func:`cavilib.features.bubble_features` options as the measurement, so that a true life
    starts and ends where the camera can see the bubble, like a measured one (the paper notes
    that the tracker does not see tiny bubbles, §4.2).

    Returns
    -------
    scores : dict
        ``tracking``, ``tracking_isolated_2px``, ``tracking_single``, ``tracking_all``
        {completeness, purity, id_switches, id_switch_pct, n_tracks, n_true, n_detections},
        ``feature_error`` {feature: median |error| [%]}, ``feature_error_bias``
        {feature: median signed error [%]}, ``feature_error_n``, ``detection_limit_px``,
        ``rebound_agreement``, ``single_truth_isolated_share``.
    true_features : DataFrame (index true bubble id)
    comparison : DataFrame: one row per single bubble with estimated and true features.
    """
    tr = tracks.copy()
    real = ~tr["interpolated"].to_numpy(bool)
    tr["truth_id"] = -1
    tr.loc[real, "truth_id"] = _truth_ids(tr[real], truth)
    b = params.bubbles
    margin = 2.0 * float(b.segment.closing_px) + 1.0
    rr = tr[real]

    def _score(rows, population):
        if not len(rows) or not (rows["truth_id"] >= 0).any():
            return None
        sc = tracking_scores(rows, "truth_id")
        return {**sc.as_dict(), "id_switch_pct": 100.0 * sc.id_switches / max(sc.n_tracks, 1),
                "population": population}

    iso = _isolated_bubbles(truth, margin_px=margin)
    iso2 = _isolated_bubbles(truth, margin_px=2.0)
    single = rr[rr["kind"] == "single"]
    scores = {
        "tracking": _score(rr[rr["truth_id"].isin(iso)],
                           f"true bubbles never within {margin:g} px of another in the image "
                           "(the gap the segmenter bridges)"),
        "tracking_isolated_2px": _score(rr[rr["truth_id"].isin(iso2)],
                                        "true bubbles never within 2 px of another"),
        "tracking_single": _score(single, "tracks kept as single bubbles"),
        "tracking_all": _score(rr, "every detection (image merges included)"),
        "n_isolated_true": int(len(iso)),
    }
    limit, det_tab = detection_limit_px(rr["truth_id"], rr["frame"], truth, iso,
                                        min_area_px=float(b.segment.min_area_px))
    fopts = dict(id_column="bubble_id", t_column="t_s", area_column="area_mm2",
                 pos_columns=["x_mm", "y_mm"], chord_mm=params.foil.chord_mm,
                 min_samples=int(b.min_samples), smooth=int(b.smooth),
                 rebound_prominence=b.rebound_prominence,
                 max_rel_area_rate_1_s=b.max_rel_area_rate_1_s)
    obs = truth[(truth["area_px"] >= limit) & truth["in_image"].astype(bool)]
    true_f = feat.bubble_features(obs, **fopts)
    # dominant true bubble of each single track
    rs = single[single["truth_id"] >= 0]
    dom = rs.groupby("bubble")["truth_id"].agg(lambda s: s.value_counts().index[0])
    share = rs.groupby("bubble")["truth_id"].agg(lambda s: s.value_counts().iloc[0] / len(s))
    comp = features.join(dom.rename("truth_id"), how="inner")
    comp = comp.join(share.rename("truth_share"))
    comp = comp[comp["truth_id"].isin(true_f.index)]
    tf = true_f.loc[comp["truth_id"].to_numpy()]
    err, bias, n_err = {}, {}, {}
    for c in feat.FEATURE_COLUMNS:
        est = comp[c].to_numpy(float)
        tru = tf[c].to_numpy(float)
        comp[f"true_{c}"] = tru
        ok = np.isfinite(est) & np.isfinite(tru) & (np.abs(tru) > 0)
        e = 100 * (est[ok] - tru[ok]) / np.abs(tru[ok])
        err[c] = float(np.median(np.abs(e))) if e.size else float("nan")
        bias[c] = float(np.median(e)) if e.size else float("nan")
        n_err[c] = int(e.size)
    comp["true_has_rebound"] = tf["has_rebound"].to_numpy(bool)
    rb = comp["has_rebound"].to_numpy(bool) == comp["true_has_rebound"].to_numpy(bool)
    fe = [v for v in err.values() if np.isfinite(v)]
    scores.update({
        "feature_error": err, "feature_error_bias": bias, "feature_error_n": n_err,
        "feature_error_median_pct": float(np.median(fe)) if fe else float("nan"),
        "rebound_agreement": float(rb.mean()) if rb.size else float("nan"),
        "detection_limit_px": limit,
        "detection_curve": det_tab.round(4).to_dict(orient="list"),
        "true_life_definition": (f"truth rows with true image footprint >= {limit:g} px (the "
                                 "detection limit: half of such footprints of isolated bubbles "
                                 "are detected) and inside the image"),
        "single_truth_isolated_share": float(np.isin(comp["truth_id"], iso2).mean())
        if len(comp) else float("nan"),
        "n_true_bubbles_observable": int(len(true_f)),
        "n_true_single": int(truth.loc[truth["kind"] == "single", "bubble_id"].nunique())
        if "kind" in truth else None})
    return scores, true_f, comp


# ----------------------------------------------------------------------------- the stage
def run(ctx: Context, *, progress: bool = True) -> BubblesRun:
    """Run stage 05 and write its files (see the module docstring)."""
    p = ctx.params
    b = p.bubbles
    source, truth, twin = fast_source(ctx)
    mode = calibration_mode(ctx)
    cav = read_cavities(ctx) if mode == "stereo" else None
    ex = dataclasses.asdict(p.executor)
    if ex.get("address") is None:
        ex.pop("address", None)
    det = detect_frames(source, p, n_frames=b.max_frames, executor=ex, progress=progress)
    tracks, classes, v0 = track(det, p)
    scale = position = image_scale = None
    if mode == "stereo":
        pairs, pair_report = pair_with_stereo(det, cav, p)
        centre = (0.5 * float(det["x_px"].max() + det["x_px"].min()),
                  0.5 * float(det["y_px"].max() + det["y_px"].min()))
        scale = fit_scale(pairs, degree=int(b.scale_degree), centre_px=centre,
                          fit_edge=bool(b.scale_fit_edge))
        position = fit_position(pairs, degree=int(b.position_degree))
        tracks = apply_calibration(tracks, scale, position)
        det = apply_calibration(det, scale, position)
        units = BubblesRun.__dataclass_fields__["units"].default_factory()
    else:
        pairs, pair_report = pd.DataFrame(), None
        image_scale = user_scale(p)
        tracks, det = image_scale.apply(tracks), image_scale.apply(det)
        units = image_scale.units
    mm = units["area"] == "mm2"
    if mm:      # pixels only: the free-bubble size threshold [mm2] does not apply
        classes, tracks = _mark_free(classes, tracks, float(b.min_max_area_mm2))
    classes, tracks = _mark_incomplete(classes, tracks, float(b.max_end_area_fraction),
                                       float(b.max_start_x_c), int(b.tracking.memory) + 1)
    single = tracks[tracks["kind"] == "single"]
    fopts = dict(id_column="bubble", t_column="t_s", area_column="area_mm2" if mm else "area_px",
                 pos_columns=["x_mm", "y_mm"] if mm else ["x_px", "y_px"],
                 chord_mm=p.foil.chord_mm,
                 min_samples=int(b.min_samples), smooth=int(b.smooth),
                 rebound_prominence=b.rebound_prominence,
                 max_rel_area_rate_1_s=b.max_rel_area_rate_1_s)
    features = feat.bubble_features(single, **fopts)
    if not mm:          # the same features in pixels: px2, px2/s, px/s (positions taken as mm)
        features = features.assign(speed_m_s=1e3 * features["speed_m_s"]).rename(
            columns=PX_FEATURES)
    if len(features) >= 3:
        corr = feat.correlations(features, seed=p.seed)
        dist = feat.distribution_summary(features)
    else:
        corr = pd.DataFrame(columns=["feature_a", "feature_b", "r_all", "r_ransac", "n_all",
                                     "n_inliers"])
        dist = pd.DataFrame(columns=["mean", "std", "median", "skew", "n"])
    counts = classes.attrs["counts"]
    summary = {
        "condition": p.condition.name, "n_fast_frames": int(det["frame"].max() + 1),
        "fps": b.fps, "n_detections": int(len(det)), "n_tracks": int(len(classes)),
        "n_single_bubbles": int(len(features)),
        "n_excluded": {k: counts[k] for k in ("merge", "split", "short", "border", "incomplete",
                                              "free")},
        "flow_prior_px_per_frame": [float(v) for v in v0],
        "pairing": pair_report,
        "options": {k: fopts[k] for k in ("min_samples", "smooth", "rebound_prominence",
                                          "max_rel_area_rate_1_s")},
        "scale_fit": scale.as_dict() if scale is not None else None,
        "position_fit": position.as_dict() if position is not None else None,
        "features": {c: {k: float(v) for k, v in dist.loc[c].items()} for c in dist.index},
        "units": units, "image_scale": image_scale.as_dict() if image_scale else None,
        "orientation": b.orientation,
        "segment": {"method": b.segment.method, "roi": b.segment.roi,
                    "reference": bool(b.segment.reference)},
    }
    true_features = comp = None
    if truth is not None:
        scores, true_features, comp = twin_scores(tracks, classes, features, truth, p)
        summary.update(scores)
        # scale against the truth: the effective true ratio of this segmenter is the true
        # area [mm2] over the detected area [px] of isolated detections of single bubbles
        real = tracks[~tracks["interpolated"].to_numpy(bool)]
        tid = _truth_ids(real, truth)
        tt = truth.set_index(["frame", "bubble_id"])
        key = pd.MultiIndex.from_arrays([real["frame"].to_numpy(), tid])
        ok = (tid >= 0) & key.isin(tt.index)
        m = tt.loc[key[ok]]
        iso = np.isin(tid[ok], _isolated_bubbles(truth, margin_px=2.0 * b.segment.closing_px + 1.0)) & (m["kind"].to_numpy() == "single") \
            & (m["area_px"].to_numpy(float) >= 4 * b.segment.min_area_px)
        r_ok = real[ok][iso]
        true_ratio = m["area_mm2"].to_numpy(float)[iso] / r_ok["area_px"].to_numpy(float)
        # calibrated area against the true area (the scale and the edge offset together)
        summary["scale_fit"]["truth_median_error_pct"] = float(np.median(100 * (
            r_ok["area_mm2"].to_numpy(float) / m["area_mm2"].to_numpy(float)[iso] - 1)))
        summary["scale_fit"]["truth_ratio_mm2_px"] = float(np.median(true_ratio))
        summary["scale_fit"]["segmentation_area_bias_pct"] = float(np.median(
            100 * (r_ok["area_px"].to_numpy(float) / m["area_px"].to_numpy(float)[iso] - 1)))
        summary["scale_fit"]["area_mm2_median_error_pct"] = float(np.median(100 * np.abs(
            r_ok["area_mm2"].to_numpy(float) / m["area_mm2"].to_numpy(float)[iso] - 1)))
        t = truth[truth["visible"].astype(bool) & (truth["kind"] == "single")]
        pt = position(t["x_px"].to_numpy(float), t["y_px"].to_numpy(float))
        summary["position_fit"]["truth_rms_x_c"] = float(np.sqrt(np.mean(
            (pt["x_c"] - t["x_c"].to_numpy(float)) ** 2)))
    inputs = [ctx.data / "cavities.parquet"] if mode == "stereo" else []
    if not p.is_twin:
        inputs += [Path(source.name(i)) for i in range(min(len(source), 3))]
    prov = ctx.provenance("05_time_resolved_bubbles", inputs=inputs)
    files = {
        "detections": write_table(ctx.data / "detections.parquet", det, provenance=prov),
        "tracks": write_table(ctx.data / "tracks.parquet",
                              tracks.assign(**{c: tracks[c].astype("float64")
                                               for c in tracks.columns
                                               if str(tracks[c].dtype) in ("Int64",)}),
                              provenance=prov),
        "pairs": write_table(ctx.data / "bubble_pairs.parquet", pairs, provenance=prov),
        "features": write_table(ctx.data / "bubble_features.csv", features.reset_index(),
                                provenance=prov),
    }
    if mode == "single":
        # one camera: every structure's numbers, single bubble or not (sheet / cloud footage)
        files["structures"] = write_table(ctx.data / "structures.csv",
                                          structure_table(tracks, fps=float(b.fps)).reset_index(),
                                          provenance=prov)
    if comp is not None:
        # twin only: which true bubble each single track follows (notebook 06 compares each
        # bubble's fitted R0 with its own true nucleus)
        files["truth"] = write_table(ctx.data / "bubble_truth.csv",
                                     comp[["truth_id", "truth_share"]].reset_index(),
                                     provenance=prov)
    files["summary"] = write_json(ctx.data / "05_summary.json", summary, provenance=prov)
    return BubblesRun(det, tracks, classes, features, pairs, scale, position, corr, dist,
                      summary, files, source, truth, true_features, comp, image_scale, units)


# ----------------------------------------------------------------------------- notebook helpers
def _track_isolation_px(tracks: pd.DataFrame, ids) -> pd.Series:
    """Per track of ``ids``: the smallest gap [px] between its detections and any other
    detection of the same frame over its life (centre distance minus both equivalent radii)."""
    real = tracks[~tracks["interpolated"].to_numpy(bool)]
    P = real[["x_px", "y_px"]].to_numpy(float)
    r = np.sqrt(np.maximum(real["area_px"].to_numpy(float), 1.0) / np.pi)
    big = 1e6
    tree = cKDTree(np.column_stack([P, real["frame"].to_numpy(float) * big]))
    bub = real["bubble"].to_numpy()
    sel = np.flatnonzero(np.isin(bub, np.asarray(list(ids))))
    gap = np.full(len(real), np.inf)
    if sel.size and len(real) > 1:
        q = np.column_stack([P[sel], real["frame"].to_numpy(float)[sel] * big])
        d, k = tree.query(q, k=min(8, len(real)))
        d, k = np.atleast_2d(d), np.atleast_2d(k)
        ok = (k < len(real)) & (d < big / 2)
        kk = np.where(ok, k, 0)
        other = ok & (bub[kk] != bub[sel][:, None])
        g = np.where(other, d - r[sel][:, None] - r[kk], np.inf)
        gap[sel] = g.min(axis=1)
    return pd.Series(gap[sel], index=bub[sel]).groupby(level=0).min()


def pick_bubble(result: BubblesRun) -> int:
    """A truly single, typical bubble for Figs. 8 and 14.

    With the twin's truth: among the single tracks that follow one true bubble throughout
    (``truth_share`` >= 0.95), whose true bubble never touches another footprint in the image
    and whose measured maximum is within 15 % of its own true maximum, one with a rebound if
    any (Fig. 8 shows one), then the one whose maximum area is closest to the population's
    median. Without truth (or when no track qualifies): among the single tracks whose maximum
    lies between the population's 25th and 90th percentiles (with a rebound if any), the most
    isolated one (largest smallest gap to any other detection over its life,
    :func:`_track_isolation_px`). The length of the life plays no part.
    """
    f = result.features
    if len(f) == 0:
        raise InputError("no single bubble was tracked; nothing to show")
    cand = f
    comp = result.comparison
    pure = None
    if comp is not None and result.truth is not None and len(comp):
        iso = _isolated_bubbles(result.truth, margin_px=2.0)
        ok = (comp["truth_share"] >= 0.95) & comp["truth_id"].isin(iso)
        if "true_max_area_mm2" in comp:
            ok &= (np.abs(comp["max_area_mm2"] / comp["true_max_area_mm2"] - 1) <= 0.15)
        if "kind" in result.truth:
            single_ids = result.truth.loc[result.truth["kind"] == "single", "bubble_id"].unique()
            ok &= comp["truth_id"].isin(single_ids)
        pure = comp.index[ok.to_numpy(bool)]
    col = result.max_area_feature  # max_area_mm2, or max_area_px2 in a pixel-only run
    med = float(f[col].median())
    if pure is not None and len(pure):
        cand = f.loc[f.index.intersection(pure)]
        if cand["has_rebound"].any():
            cand = cand[cand["has_rebound"].astype(bool)]
        return int((cand[col] - med).abs().sort_index().idxmin())
    lo, hi = f[col].quantile([0.25, 0.9])
    cand = f[(f[col] >= lo) & (f[col] <= hi)]
    cand = cand if len(cand) else f
    if cand["has_rebound"].any():
        cand = cand[cand["has_rebound"].astype(bool)]
    gap = _track_isolation_px(result.tracks, cand.index).reindex(cand.index).fillna(np.inf)
    return int(gap.sort_index().idxmax())


def lifecycle_frames(result: BubblesRun, bubble: int, *, size_px: int | None = None) -> list:
    """Crops of the six instants of Fig. 8 for one track: inception, growth, maximum,
    collapse, rebound (or mid-collapse without one), final collapse.

    Returns
    -------
    list of dict with ``label``, ``frame``, ``t_ms`` (since the first detection), ``area``
    and ``area_unit`` (``area_mm2`` too in a mm2 run) and ``image`` (a square crop centred on
    the bubble, uint8).
    """
    acol = result.area_column
    life = result.tracks[(result.tracks["bubble"] == bubble) & ~result.tracks["interpolated"]]
    if len(life) < 3:
        raise InputError(f"track {bubble} has {len(life)} detections; pick a single bubble")
    life = life.sort_values("frame")
    b = result.summary
    ev = feat.key_events(life["t_s"].to_numpy(), life[acol].to_numpy(float),
                         smooth=3, refine=False,
                         rebound_prominence=0.08)
    t = life["t_s"].to_numpy()
    near = lambda tt: int(np.argmin(np.abs(t - tt)))
    t_reb = ev.t_rebound_s if ev.has_rebound else 0.5 * (ev.t_collapse_s + ev.t_end_s)
    marks = [("(a) inception", t[0]), ("(b) growth", 0.5 * (t[0] + ev.t_max_s)),
             ("(c) maximum", ev.t_max_s),
             ("(d) collapse", ev.t_collapse_s),
             ("(e) rebound" if ev.has_rebound else "(e) late collapse", t_reb),
             ("(f) final collapse", t[-1])]
    if size_px is None:
        size_px = int(np.clip(3.0 * np.sqrt(life["area_px"].max()), 24, 160))
    h = size_px // 2
    out = []
    for label, tt in marks:
        row = life.iloc[near(tt)]
        img = result.source[int(row["frame"])]
        pad = np.pad(img, h, mode="edge")
        cx, cy = int(round(row["x_px"])) + h, int(round(row["y_px"])) + h
        crop = {"label": label, "frame": int(row["frame"]),
                "t_ms": 1e3 * (float(row["t_s"]) - t[0]), "area": float(row[acol]),
                "area_unit": "mm²" if acol == "area_mm2" else "px²",
                "image": pad[cy - h:cy + h, cx - h:cx + h].copy()}
        if acol == "area_mm2":
            crop["area_mm2"] = crop["area"]
        out.append(crop)
    return out


def bubble_life(result: BubblesRun, bubble: int):
    """One track's detected samples, speed curve and key events (Fig. 14), with the stage's
    feature options."""
    p = result.summary["options"]
    life = result.tracks[(result.tracks["bubble"] == bubble) & ~result.tracks["interpolated"]]
    life = life.sort_values("t_s")
    mm = result.units["area"] == "mm2"
    acol = result.area_column
    sp = feat.speed_curve(life, pos_columns=["x_mm", "y_mm"] if mm else ["x_px", "y_px"],
                          area_column=acol,
                          max_rel_area_rate_1_s=p["max_rel_area_rate_1_s"],
                          rebound_prominence=p["rebound_prominence"])
    if not mm:          # positions in px taken as mm: px/ms -> px/s
        sp = sp.assign(speed_m_s=1e3 * sp["speed_m_s"]).rename(columns={"speed_m_s": "speed_px_s"})
    ev = feat.key_events(life["t_s"].to_numpy(), life[acol].to_numpy(float), smooth=p["smooth"],
                         rebound_prominence=p["rebound_prominence"])
    return life, sp, ev


def true_life(result: BubblesRun, bubble: int):
    """The true area history of the bubble a track follows (twin), or None."""
    if result.comparison is None or bubble not in result.comparison.index:
        return None
    tid = int(result.comparison.loc[bubble, "truth_id"])
    t = result.truth
    return t[(t["bubble_id"] == tid) & t["in_image"]].sort_values("t_s")


def matched_true_features(result: BubblesRun):
    """True features of the bubbles the single tracks follow (twin), or None."""
    if result.comparison is None:
        return None
    c = result.comparison
    return pd.DataFrame({k: c[f"true_{k}"] for k in feat.FEATURE_COLUMNS})


def segmentation_detail(result: BubblesRun, params, frames) -> dict:
    """The stage's segmentation of some fast frames, for the overlay figure.

    Returns
    -------
    dict with ``frames`` (indices), ``images`` (the oriented frames), ``labels`` and ``roi``
    ((x0, y0, x1, y1) [px] or None), segmented with exactly the stage's options.
    """
    src = result.source
    opts = _segment_options(params)
    ref = fast_reference(params)
    if ref is not None:
        opts["background"] = ref
    roi = check_roi(params.bubbles.segment.roi, np.shape(src[0]), key="bubbles.segment",
                    path=params.path)
    frames = [int(i) for i in frames]
    images = [src[i] for i in frames]
    return {"frames": frames, "images": images, "roi": roi,
            "labels": [segment_roi(img, roi, **opts) for img in images]}


def structure_table(tracks: pd.DataFrame, *, fps: float) -> pd.DataFrame:
    """One row per track, whatever its kind: the per-structure numbers of a video where few
    objects are single bubbles (sheet and cloud cavitation), in the run's units.

    Parameters
    ----------
    tracks : DataFrame
        Stage 05's tracks (``bubble``, ``frame``, ``kind``, ``interpolated``, ``area_px``,
        ``x_px``, ``y_px``, and ``area_mm2`` / ``x_mm`` / ``x_c`` when scaled).
    fps : float
        Frame rate [1/s].

    Returns
    -------
    DataFrame indexed by ``bubble``: ``kind``, ``first_frame``, ``n_frames`` (detected),
    ``lifetime_s`` [s], ``max_area_px`` [px2] (and ``max_area_mm2`` [mm2]),
    ``frame_of_max``, ``x_first_px`` / ``x_last_px`` [px] (and ``x_c_first`` / ``x_c_last``
    [-]), ``speed_px_s`` [px/s] (and ``speed_m_s`` [m/s]): the mean centroid speed from the
    first to the last detection.
    """
    real = tracks[~tracks["interpolated"].to_numpy(bool)].sort_values(["bubble", "frame"])
    if not len(real):
        return pd.DataFrame(columns=["kind", "first_frame", "n_frames", "lifetime_s",
                                     "max_area_px", "frame_of_max", "x_first_px", "x_last_px",
                                     "speed_px_s"]).rename_axis("bubble")
    g = real.groupby("bubble", sort=True)
    first, last = g.first(), g.last()
    dt = (last["frame"] - first["frame"]).to_numpy(float) / float(fps)
    imax = g["area_px"].idxmax()
    out = pd.DataFrame({
        "kind": first["kind"], "first_frame": first["frame"].astype(int),
        "n_frames": g.size(), "lifetime_s": dt,
        "max_area_px": g["area_px"].max(),
        "frame_of_max": real.loc[imax.values, "frame"].to_numpy(),
        "x_first_px": first["x_px"], "x_last_px": last["x_px"]})
    d_px = np.hypot(last["x_px"] - first["x_px"], last["y_px"] - first["y_px"]).to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["speed_px_s"] = np.where(dt > 0, d_px / np.where(dt > 0, dt, 1.0), np.nan)
    if "area_mm2" in real.columns:
        out["max_area_mm2"] = g["area_mm2"].max()
    if "x_c" in real.columns:
        out["x_c_first"], out["x_c_last"] = first["x_c"], last["x_c"]
    if "x_mm" in real.columns:
        d_mm = np.hypot(last["x_mm"] - first["x_mm"], last["y_mm"] - first["y_mm"]).to_numpy(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["speed_m_s"] = np.where(dt > 0, 1e-3 * d_mm / np.where(dt > 0, dt, 1.0), np.nan)
    return out


def summary_table(result: BubblesRun, *, digits: int = 3) -> pd.DataFrame:
    """Fig. 15 in numbers: mean, std, median and skewness of each Table 4 feature."""
    return result.distribution.astype(float).round(digits)


def check_facts(result: BubblesRun) -> dict:
    """Facts for nbval: counts and tolerance booleans that do not depend on last digits."""
    s = result.summary
    if s.get("scale_fit") is None:          # single camera: no stereo scale fit
        return {"n_fast_frames": s["n_fast_frames"], "units": s["units"]["area"],
                "has_tracks": s["n_tracks"] > 0, "features_columns": len(feat.FEATURE_COLUMNS)}
    # Thresholds from the spread over seeds (tools/fact_spread.py: ci twin, stage 05 on the
    # truth stand-in of stage 04; seeds 11-16 with the R-P twin, 11-14 with the Keller-Miksis
    # twin), each with its margin over the worst seed:
    #   single bubbles          61-83            >= 20     (3x)
    #   scale-fit scatter       7.9-9.3 %        < 12 %    (+2.7 points)
    #   completeness            >= 0.989         >= 0.95
    #   ID switches, isolated   0-2.3 %          <= 5 %    (2x)
    #   ID switches, single     0-9.7 %          <= 15 %   (1.5x); the issue-7 target of 2 % is
    #                                                       met at 2 seeds of 10 only
    #   scale vs truth          |0.9-2.0| %      < 10 %
    #   median feature error    3.5-6.6 %        < 10 %    (1.5x)
    facts = {"n_single_bubbles_at_least_20": s["n_single_bubbles"] >= 20,
             "scale_fit_scatter_below_12pct": s["scale_fit"]["scatter_pct"] < 12.0,
             "features_columns": len(feat.FEATURE_COLUMNS)}
    if "tracking" in s and s["tracking"] is not None:
        single = s.get("tracking_single") or {}
        facts["completeness_isolated_at_least_0.95"] = s["tracking"]["completeness"] >= 0.95
        facts["completeness_single_at_least_0.95"] = single.get("completeness", 0.0) >= 0.95
        facts["id_switches_isolated_at_most_5pct"] = s["tracking"]["id_switch_pct"] <= 5.0
        facts["id_switches_single_at_most_15pct"] = single.get("id_switch_pct", 100.0) <= 15.0
        facts["scale_within_10pct_of_truth"] = abs(s["scale_fit"]["truth_median_error_pct"]) < 10
        facts["median_feature_error_below_10pct"] = bool(
            np.isfinite(s["feature_error_median_pct"]) and s["feature_error_median_pct"] < 10.0)
    return facts
