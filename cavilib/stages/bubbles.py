"""Stage 05: time-resolved single-bubble dynamics from the fast camera (paper §3.5.2, §4.2).

Reads the fast video (and stage 04's ``data/cavities.parquet``), turns ``bubbles.*`` into
keywords and calls the library:

1. **Detections**: every fast frame segmented (``bubbles.segment``) and measured
   (:func:`cavilib.segment.regionprops_table`);
2. **Tracking** (§3.5.2): :func:`cavilib.tracking.link`, :func:`~cavilib.tracking.classify_tracks`
   and the filters ``border_tracks``, ``free_tracks``, ``incomplete_tracks``; what is left are
   the *single bubbles*;
3. **Scale and position from the stereo pair** (:mod:`cavilib.fastscale`): the synchronous fast
   bubbles paired with the stereo cavities, the mm2 scale and the positions fitted as
   polynomials of ``(x_px, y_px)`` and applied to every frame;
4. **Features** (Table 4, :func:`cavilib.features.bubble_features`), distributions (Fig. 15),
   correlations on all data and after RANSAC (Fig. 16).

Writes ``data/detections.parquet``, ``tracks.parquet``, ``bubble_pairs.parquet``,
``bubble_features.csv`` and ``05_summary.json`` (:class:`BubblesSummary`); on the twin
:mod:`cavilib.synth.score` adds the scores against the truth (``bubble_truth.csv``).

**One camera** (``source: files`` without ``data/cavities.parquet``, or with ``bubbles.scale``;
:func:`calibration_mode`): frames turned by ``bubbles.orientation`` (flow left to right), no
stereo fit; areas and positions in px unless ``bubbles.scale`` gives ``mm_per_px`` and/or the
foil's edge columns (``x_c``), features named in px (:data:`PX_FEATURES`), ``summary["units"]``
says which; ``data/structures.csv`` has one row per track of any kind
(:func:`cavilib.tracking.structure_table`).
"""
from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import features as feat
from ..errors import ChainError, InputError, ParamsError
from ..executor import run_frames
from ..fastscale import (ImageScale, PositionFit, ScaleFit, apply_calibration, fit_position,
                         fit_scale, pair_with_stereo)
from ..io import OrientedFrames, open_frames, orient, read_table, write_json, write_table
from ..plots import _bubbles as _figs
from ..plots._bubbles import bubble_life, lifecycle_frames  # noqa: F401 (notebook API)
from ..segment import prepare_reference, regionprops_table
from ..summary import Summary, to_dict
from ..synth import score
from ..tracking import (border_tracks, classify_tracks, flow_prior, free_tracks,
                        incomplete_tracks, kind_counts, link, relabel_tracks, structure_table)
from ._common import Context
from ._segment import check_roi, mark_roi_border, segment_kwargs, segment_roi

__all__ = ["BubblesRun", "BubblesSummary", "run", "fast_source", "detect_frames", "orient",
           "OrientedFrames", "requirements", "user_scale", "calibration_mode", "fast_reference",
           "PX_FEATURES", "track", "summary_table", "segmentation_detail", "check_facts",
           "read_cavities",  # and, moved to the library, for notebooks written before:
           "ScaleFit", "PositionFit", "ImageScale", "pick_bubble", "lifecycle_frames",
           "bubble_life", "structure_table"]

log = logging.getLogger(__name__)

DETECTION_COLUMNS = ["frame", "t_s", "label", "area_px", "x_px", "y_px", "major_axis_px",
                     "minor_axis_px", "eccentricity", "touches_border", "mean_intensity"]

#: Table 4 feature columns of a pixel-only run (same features, pixel units)
PX_FEATURES = {"max_area_mm2": "max_area_px2", "max_rebound_area_mm2": "max_rebound_area_px2",
               "growth_slope_mm2_s": "growth_slope_px2_s", "speed_m_s": "speed_px_s"}

#: the kinds of track, single bubbles first (``n_excluded`` lists the rest)
KINDS = ("single", "merge", "split", "short", "border", "incomplete", "free")


# ----------------------------------------------------------------------------- results
@dataclass
class BubblesSummary(Summary):
    """``data/05_summary.json``: counts, the pairing report, the fits (``scale_fit``,
    ``position_fit``: :meth:`ScaleFit.as_dict` / :meth:`PositionFit.as_dict`, with the truth
    errors on the twin), the feature distributions, units. ``twin``
    (:class:`cavilib.synth.score.BubbleScores`, the twin only) is written at the top level,
    after the other keys."""

    condition: str
    n_fast_frames: int
    fps: float
    n_detections: int
    n_tracks: int
    n_single_bubbles: int
    n_excluded: dict
    flow_prior_px_per_frame: list
    pairing: dict | None
    options: dict
    scale_fit: dict | None
    position_fit: dict | None
    features: dict
    units: dict
    image_scale: dict | None
    orientation: str
    segment: dict
    twin: score.BubbleScores | None = None

    def to_dict(self) -> dict:
        out = to_dict({f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                       if f.name != "twin"})
        return out | (self.twin.to_dict() if self.twin is not None else {})

    def __contains__(self, key) -> bool:
        return key in self.to_dict()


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
    summary: BubblesSummary
    files: dict
    source: object                # the fast frame source
    truth: pd.DataFrame | None    # twin only
    true_features: pd.DataFrame | None
    comparison: pd.DataFrame | None = None   # twin: per single bubble, estimated and true
    image_scale: ImageScale | None = None    # single camera: the user-given scale
    units: dict = dataclasses.field(default_factory=lambda: dict(STEREO_UNITS))

    @property
    def area_column(self) -> str:
        """``area_mm2`` or ``area_px`` (a pixel count, px2) in tracks and detections."""
        return "area_mm2" if self.units["area"] == "mm2" else "area_px"

    @property
    def max_area_feature(self) -> str:
        return "max_area_mm2" if self.units["area"] == "mm2" else "max_area_px2"


STEREO_UNITS = {"area": "mm2", "position": "mm", "x_c": True, "speed": "m/s", "scale": "stereo"}


# ----------------------------------------------------------------------------- params -> keywords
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


def _segment_setup(params, shape) -> tuple[dict, tuple | None]:
    """``bubbles.segment`` as segmenter keywords (the translation shared with stage 04, with
    the background of :func:`fast_reference`) and the checked roi, for frames of ``shape``."""
    opts = segment_kwargs(params.bubbles.segment, key="bubbles.segment", path=params.path)
    ref = fast_reference(params)
    if ref is not None:
        if ref.image.shape != tuple(shape[:2]):
            raise InputError(f"{params.path}: `bubbles.segment.reference` is "
                             f"{ref.image.shape[1]}x{ref.image.shape[0]} px, the fast frames "
                             f"{shape[1]}x{shape[0]}; record it with the same camera and window")
        opts["background"] = ref
    return opts, check_roi(params.bubbles.segment.roi, shape, key="bubbles.segment",
                           path=params.path)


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
    opts, roi = _segment_setup(params, np.shape(source[0]))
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
    v0 = flow_prior(det, tp.search_range_px)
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
    cls, tr = relabel_tracks(cls, tr, border_tracks(cls, tr), kind="border",
                             reason="touches the image border (area cut)")
    cls.attrs["counts"] = kind_counts(cls, KINDS[:5])
    return tr, cls, v0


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


# ----------------------------------------------------------------------------- the stage
def _feature_options(p) -> dict:
    """The :func:`cavilib.features.bubble_features` options of ``bubbles`` (measured and true)."""
    b = p.bubbles
    return dict(chord_mm=p.foil.chord_mm, min_samples=int(b.min_samples), smooth=int(b.smooth),
                rebound_prominence=b.rebound_prominence,
                max_rel_area_rate_1_s=b.max_rel_area_rate_1_s)


def _calibrate(det, cav, b):
    """The stereo pairing and fits (:mod:`cavilib.fastscale`) with ``bubbles``' options."""
    pairs, report = pair_with_stereo(det, cav, stereo_every=b.stereo_every,
                                     stereo_offset=b.stereo_offset, pair_gate_mm=b.pair_gate_mm,
                                     pair_ransac_mm=b.pair_ransac_mm,
                                     position_degree=b.position_degree, min_pairs=b.min_pairs)
    centre = (0.5 * float(det["x_px"].max() + det["x_px"].min()),
              0.5 * float(det["y_px"].max() + det["y_px"].min()))
    scale = fit_scale(pairs, degree=int(b.scale_degree), centre_px=centre,
                      fit_edge=bool(b.scale_fit_edge))
    position = fit_position(pairs, degree=int(b.position_degree))
    return pairs, report, scale, position


def _filter_tracks(classes, tracks, b, *, mm: bool):
    """Free bubbles (with a mm2 scale) and cut lives leave the single bubbles."""
    if mm:      # pixels only: the free-bubble size threshold [mm2] does not apply
        a = float(b.min_max_area_mm2)
        classes, tracks = relabel_tracks(
            classes, tracks, free_tracks(classes, tracks, min_max_area=a), kind="free",
            reason=f"largest area < bubbles.min_max_area_mm2 = {a} mm2")
    fr, x0 = float(b.max_end_area_fraction), float(b.max_start_x_c)
    cut = incomplete_tracks(classes, tracks, max_end_fraction=fr, max_start_x_c=x0,
                            margin_frames=int(b.tracking.memory) + 1)
    classes, tracks = relabel_tracks(
        classes, tracks, cut, kind="incomplete",
        reason=(f"first or last area > bubbles.max_end_area_fraction = {fr} x the largest, "
                f"first seen beyond x/c = {x0}, or cut by the video's ends"))
    classes.attrs["counts"] = kind_counts(classes, KINDS)
    return classes, tracks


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
        pairs, pair_report, scale, position = _calibrate(det, cav, b)
        tracks = apply_calibration(tracks, scale, position)
        det = apply_calibration(det, scale, position)
        units = dict(STEREO_UNITS)
    else:
        pairs, pair_report = pd.DataFrame(), None
        image_scale = user_scale(p)
        tracks, det = image_scale.apply(tracks), image_scale.apply(det)
        units = image_scale.units
    mm = units["area"] == "mm2"
    classes, tracks = _filter_tracks(classes, tracks, b, mm=mm)
    single = tracks[tracks["kind"] == "single"]
    fopts = _feature_options(p)
    features = feat.bubble_features(single, id_column="bubble", t_column="t_s",
                                    area_column="area_mm2" if mm else "area_px",
                                    pos_columns=["x_mm", "y_mm"] if mm else ["x_px", "y_px"],
                                    **fopts)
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
    scale_d = scale.as_dict() if scale is not None else None
    position_d = position.as_dict() if position is not None else None
    twin_scores = true_features = comp = None
    if truth is not None:
        seg = b.segment
        twin_scores, true_features, comp = score.bubble_scores(
            tracks, features, truth, closing_px=seg.closing_px, min_area_px=seg.min_area_px,
            feature_options=fopts)
        sc_err, pos_err = score.scale_truth_errors(tracks, truth, position,
                                                   closing_px=seg.closing_px,
                                                   min_area_px=seg.min_area_px)
        scale_d.update(sc_err)
        position_d.update(pos_err)
    summary = BubblesSummary(
        condition=p.condition.name, n_fast_frames=int(det["frame"].max() + 1), fps=b.fps,
        n_detections=int(len(det)), n_tracks=int(len(classes)),
        n_single_bubbles=int(len(features)), n_excluded={k: counts[k] for k in KINDS[1:]},
        flow_prior_px_per_frame=[float(v) for v in v0], pairing=pair_report,
        options={k: fopts[k] for k in ("min_samples", "smooth", "rebound_prominence",
                                       "max_rel_area_rate_1_s")},
        scale_fit=scale_d, position_fit=position_d,
        features={c: {k: float(v) for k, v in dist.loc[c].items()} for c in dist.index},
        units=units, image_scale=image_scale.as_dict() if image_scale else None,
        orientation=b.orientation,
        segment={"method": b.segment.method, "roi": b.segment.roi,
                 "reference": bool(b.segment.reference)},
        twin=twin_scores)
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
    files["summary"] = write_json(ctx.data / "05_summary.json", summary.to_dict(),
                                  provenance=prov)
    return BubblesRun(det, tracks, classes, features, pairs, scale, position, corr, dist,
                      summary, files, source, truth, true_features, comp, image_scale, units)


# ----------------------------------------------------------------------------- notebook helpers
def true_life(result: BubblesRun, bubble: int):
    """The true area history of the bubble a track follows (twin), or None."""
    return score.true_life(result.comparison, result.truth, bubble)


def pick_bubble(result) -> int:
    """:func:`cavilib.plots.pick_bubble` with the twin's truly single tracks
    (:func:`cavilib.synth.score.pure_single_tracks`) when ``result`` has a comparison."""
    pure = score.pure_single_tracks(getattr(result, "comparison", None),
                                    getattr(result, "truth", None))
    return _figs.pick_bubble(result, pure=pure)


def segmentation_detail(result: BubblesRun, params, frames) -> dict:
    """The stage's segmentation of some fast frames, for the overlay figure.

    Returns
    -------
    dict with ``frames`` (indices), ``images`` (the oriented frames), ``labels`` and ``roi``
    ((x0, y0, x1, y1) [px] or None), segmented with exactly the stage's options.
    """
    src = result.source
    opts, roi = _segment_setup(params, np.shape(src[0]))
    frames = [int(i) for i in frames]
    images = [src[i] for i in frames]
    return {"frames": frames, "images": images, "roi": roi,
            "labels": [segment_roi(img, roi, **opts) for img in images]}


def summary_table(result: BubblesRun, *, digits: int = 3) -> pd.DataFrame:
    """Fig. 15 in numbers: mean, std, median and skewness of each Table 4 feature."""
    return result.distribution.astype(float).round(digits)


def check_facts(result: BubblesRun) -> dict:
    """Facts for nbval: counts and tolerance booleans that do not depend on last digits."""
    s = result.summary
    if s.scale_fit is None:          # single camera: no stereo scale fit
        return {"n_fast_frames": s.n_fast_frames, "units": s.units["area"],
                "has_tracks": s.n_tracks > 0, "features_columns": len(feat.FEATURE_COLUMNS)}
    # Thresholds from the spread over seeds (tools/fact_spread.py: ci twin, stage 05 on the
    # truth stand-in of stage 04; seeds 11-16 R-P twin, 11-14 Keller-Miksis twin), worst seed ->
    # threshold: single bubbles 61-83 -> >= 20 (3x); scale-fit scatter 7.9-9.3 % -> < 12 %;
    # completeness >= 0.989 -> >= 0.95; ID switches isolated 0-2.3 % -> <= 5 % (2x), single
    # 0-9.7 % -> <= 15 % (the issue-7 target of 2 % is met at 2 seeds of 10 only); scale vs
    # truth |0.9-2.0| % -> < 10 %; median feature error 3.5-6.6 % -> < 10 % (1.5x).
    facts = {"n_single_bubbles_at_least_20": s.n_single_bubbles >= 20,
             "scale_fit_scatter_below_12pct": s.scale_fit["scatter_pct"] < 12.0,
             "features_columns": len(feat.FEATURE_COLUMNS)}
    tw = s.twin
    if tw is not None and tw.tracking is not None:
        single = tw.tracking_single or {}
        facts["completeness_isolated_at_least_0.95"] = tw.tracking["completeness"] >= 0.95
        facts["completeness_single_at_least_0.95"] = single.get("completeness", 0.0) >= 0.95
        facts["id_switches_isolated_at_most_5pct"] = tw.tracking["id_switch_pct"] <= 5.0
        facts["id_switches_single_at_most_15pct"] = single.get("id_switch_pct", 100.0) <= 15.0
        facts["scale_within_10pct_of_truth"] = abs(s.scale_fit["truth_median_error_pct"]) < 10
        facts["median_feature_error_below_10pct"] = bool(
            np.isfinite(tw.feature_error_median_pct) and tw.feature_error_median_pct < 10.0)
    return facts
