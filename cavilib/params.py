"""Params files: one YAML per experimental condition, loaded into typed, validated objects.

Every section is a frozen dataclass below; a field's metadata carries its range, its choices and a
one-line doc, so that ``cavilib keys`` lists every key and a mistake names the key path:

    params/ci.yaml: `calibration.board.square_mm`: -1.0 is out of range; expected > 0.

Unknown keys fail with a "did you mean" suggestion. Paths and globs resolve relative to the params
file and must match at least one file. Adding a key is one field line in its section.
"""
from __future__ import annotations

import dataclasses
import difflib
import glob as _glob
import hashlib
import math
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import ParamsError

__all__ = ["Params", "SegmentParams", "ORIENTATIONS", "SEGMENT_METHODS", "load", "loads", "keys_table", "Glob", "params_hash"]


class Glob(str):
    """A path or glob pattern, resolved against the params file's folder, matching >= 1 file."""


def F(default=dataclasses.MISSING, *, lo=None, hi=None, lo_open=False, choices=None, doc="",
      factory=None):
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "doc": doc}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Condition:
    name: str = F("A", doc="label of the condition; names the run folder runs/<name>/")
    sigma_ratio: float = F(0.97, lo=0.0, lo_open=True, hi=2.0, doc="sigma_v / sigma_vi [-] (Table 1)")
    sigma_vi: float = F(0.66, lo=0.0, lo_open=True, doc="inception cavitation number [-] (§2)")
    velocity_m_s: float = F(8.0, lo=0.0, lo_open=True, doc="free-stream velocity [m/s]")
    alpha_deg: float = F(0.0, lo=-20.0, hi=20.0, doc="angle of attack [deg]")

    @property
    def sigma_v(self) -> float:
        """The condition's cavitation number sigma_v (Eq. 1) [-]."""
        return self.sigma_ratio * self.sigma_vi


@dataclass(frozen=True)
class Fluid:
    rho_kg_m3: float = F(998.2, lo=0.0, lo_open=True, doc="water density [kg/m3]")
    p_vapour_pa: float = F(2339.0, lo=0.0, doc="vapour pressure [Pa]")
    surface_tension_n_m: float = F(0.0728, lo=0.0, doc="surface tension [N/m]")
    nu_m2_s: float = F(1.0e-6, lo=0.0, doc="kinematic viscosity [m2/s]")
    p_atm_pa: float = F(101325.0, lo=0.0, lo_open=True, doc="atmospheric pressure [Pa]")


@dataclass(frozen=True)
class WindowParams:
    z_water_mm: float = F(60.0, doc="height of the window's water side above the chord plane [mm]")
    thickness_mm: float = F(40.0, lo=0.0, lo_open=True, doc="PMMA thickness [mm]")
    panel_mm: tuple[float, float] = F((600.0, 400.0), doc="free panel size (x, y) [mm] (not in the paper)")
    center_mm: tuple[float, float] = F((100.0, 0.0), doc="panel centre (x, y) [mm]")
    n_pmma: float = F(1.491, lo=1.0, doc="refractive index of PMMA [-]")
    n_water: float = F(1.333, lo=1.0, doc="refractive index of water [-]")
    youngs_modulus_gpa: float = F(3.2, lo=0.0, lo_open=True, doc="PMMA Young's modulus [GPa]")
    poisson: float = F(0.37, lo=0.0, hi=0.5, doc="PMMA Poisson ratio [-]")


@dataclass(frozen=True)
class TwinCalibration:
    n_calibration: int = F(50, lo=4, doc="calibration pattern pairs (§3.2: 50)")
    n_test: int = F(50, lo=1, doc="held-out pattern pairs (§3.2: 50)")
    max_tilt_deg: float = F(38.0, lo=0.0, hi=70.0, doc="largest board tilt [deg]")


@dataclass(frozen=True)
class TwinDewarp:
    n_fit: int = F(3, lo=1, doc="atmospheric/vacuum pattern pairs per camera for the fit")
    n_test: int = F(3, lo=1, doc="fresh pairs per camera for the residual check")
    n_stereo_test: int = F(20, lo=1, doc="stereo pattern pairs under vacuum for the 3-D check")
    inner_corners: tuple[int, int] = F((13, 9), doc="inner corners of the twin's dewarp board (larger than the calibration board: more corners over the field)")
    square_mm: float = F(5.0, lo=0.0, lo_open=True, doc="square of the twin's dewarp board [mm]")
    max_tilt_deg: float = F(15.0, lo=0.0, hi=60.0, doc="largest tilt of the dewarp board [deg] (near fronto-parallel)")


@dataclass(frozen=True)
class TwinLaser:
    n_frames: int = F(2000, lo=1, doc="laser-dot stereo frames (§3.4: 2000)")
    dots_per_frame: int = F(4, lo=1, doc="laser dots on the foil per frame")
    pose_offset_mm: float = F(0.4, lo=0.0, doc="support-strain offset scale of the true foil [mm]")
    pose_angle_deg: float = F(0.25, lo=0.0, doc="support-strain rotation scale [deg]")


@dataclass(frozen=True)
class TwinBubbles:
    n_frames: int = F(400, lo=1, doc="stereo frames of the bubble video (1100 fps)")
    rate_per_s: float = F(0.0, lo=0.0, doc="nuclei released per second over the imaged span; 0 = condition default")
    R0_mm: float = F(0.3, lo=0.0, lo_open=True, doc="median nucleus radius [mm]")
    R0_spread: float = F(0.25, lo=0.0, doc="log-normal spread of R0 [-]")
    n_fast_frames: int = F(0, lo=0, doc="fast-camera frames (11 000 fps); 0 = 10 x n_frames")
    free_fraction: float = F(0.08, lo=0.0, hi=1.0, doc="share of nuclei travelling off the wall (free bubbles) [-]")
    sheet_below_ratio: float = F(0.9, lo=0.0, doc="below this sigma_v/sigma_vi one agglomerate covers ~22-70 % of chord (§4.1.3)")


@dataclass(frozen=True)
class Twin:
    image_size: tuple[int, int] = F((1280, 800), lo=16, doc="stereo sensor (width, height) [px]")
    fast_image_size: tuple[int, int] = F((640, 400), lo=16, doc="fast camera sensor (width, height) [px]")
    refraction: bool = F(True, doc="model the air-PMMA-water window")
    supersample: int = F(3, lo=1, hi=6, doc="sub-pixel samples per axis when rendering")
    lens_seed: int = F(7, doc="seed of the twin's lens coefficients")
    window: WindowParams = F(factory=WindowParams)
    calibration: TwinCalibration = F(factory=TwinCalibration)
    dewarp: TwinDewarp = F(factory=TwinDewarp)
    laser: TwinLaser = F(factory=TwinLaser)
    bubbles: TwinBubbles = F(factory=TwinBubbles)


@dataclass(frozen=True)
class Board:
    type: str = F("chessboard", choices=["chessboard", "charuco"], doc="pattern kind")
    inner_corners: tuple[int, int] = F((9, 6), doc="inner corners (columns, rows)")
    square_mm: float = F(5.0, lo=0.0, lo_open=True, doc="square size [mm] (§3.2: 5 mm)")
    marker_mm: float = F(3.5, lo=0.0, lo_open=True, doc="ChArUco marker size [mm]")
    dictionary: str = F("DICT_4X4_50", doc="ChArUco ArUco dictionary name")


@dataclass(frozen=True)
class Split:
    calibration_fraction: float = F(0.5, lo=0.0, lo_open=True, hi=1.0, doc="share of pairs used to calibrate")
    seed: int = F(0, doc="seed of the random split")


@dataclass(frozen=True)
class Corners:
    subpix_window_px: int = F(0, lo=0, hi=50, doc="half-size of the cornerSubPix window [px]; 0 = a quarter of the square's size in the image")
    max_model_squares: float = F(0.1, lo=0.0, lo_open=True, doc="per-corner check: a pair is dropped when a corner lies further than this from the board model [squares]")


@dataclass(frozen=True)
class PairChecks:
    epipolar_tol_px: float = F(3.0, lo=0.0, lo_open=True, doc="floor of the epipolar check that refuses pairs whose two images do not belong together [px]")
    reject_k_median: float = F(3.0, lo=0.0, doc="reject pairs whose reprojection error exceeds k x the median, then recalibrate; 0 = keep all")
    reject_floor_px: float = F(0.5, lo=0.0, doc="pairs below this reprojection error are never rejected [px]")


@dataclass(frozen=True)
class CalibrationParams:
    board: Board = F(factory=Board)
    images: dict[str, Glob] | None = F(None, doc="{cam1: glob, cam2: glob}; omit for the twin")
    test_images: dict[str, Glob] | None = F(None, doc="held-out pairs; otherwise `split` is used")
    split: Split = F(factory=Split)
    models: tuple[int, ...] = F((1, 2, 3, 4, 5, 6, 7, 8), lo=1, hi=8, doc="Table 2 models to compare (numbers 1..8)")
    select: int | None = F(None, lo=1, hi=8, doc="force this model instead of the ranking rule")
    stereo_intrinsics: str = F("refine", choices=["refine", "fix"], doc="stereoCalibrate refines or fixes intrinsics")
    corners: Corners = F(factory=Corners)
    pairs: PairChecks = F(factory=PairChecks)
    final: str = F("auto", choices=["auto", "all", "calibration_set"], doc="the delivered calibration: the selected model refitted on all checked pairs (independent of a random split), or the one fitted on the calibration set only (the test set stays held out, as in the paper's two sets of 50); auto: all when the held-out pairs come from `split`, calibration_set when they are a separate set (`test_images`, or the twin's)")
    accept_poor: bool = F(False, doc="go on when the calibration verdict is `failed` (the chain stops otherwise)")


@dataclass(frozen=True)
class DewarpImages:
    atm: dict[str, Glob] = F(factory=dict, doc="{cam1: glob, cam2: glob} atmospheric pattern images")
    vacuum: dict[str, Glob] = F(factory=dict, doc="{cam1: glob, cam2: glob} the same poses under vacuum")


@dataclass(frozen=True)
class DewarpParams:
    images: DewarpImages | None = F(None, doc="fit pairs; omit for the twin")
    test_images: DewarpImages | None = F(None, doc="fresh pairs for the residual check")
    stereo_test_images: dict[str, Glob] | None = F(None, doc="{cam1, cam2} vacuum stereo pairs for the 3-D check")
    method: str = F("ransac", choices=["ransac", "lstsq"], doc="homography estimator used downstream")
    ransac_threshold_px: float = F(1.0, lo=0.0, lo_open=True, doc="RANSAC inlier threshold [px]")
    stereo_ransac_px: float = F(10.0, lo=0.0, lo_open=True, doc="RANSAC threshold of the camera-to-camera homography [px] (a rough predictor: the pattern is not one plane)")


@dataclass(frozen=True)
class FoilDetection:
    method: str = F("tophat", choices=["tophat", "background"], doc="contrast enhancement")
    tophat_px: int = F(15, lo=3, doc="top-hat structuring element [px]")
    k_mad: float = F(8.0, lo=0.0, lo_open=True, doc="threshold: median + k MAD of the enhanced image")
    max_dots: int = F(20, lo=1, doc="brightest spots kept per frame")


@dataclass(frozen=True)
class MatchingParams:
    epipolar_tol_px: float = F(2.0, lo=0.0, lo_open=True, doc="distance to the epipolar line [px]")
    homography_tol_px: float = F(40.0, lo=0.0, lo_open=True, doc="distance to the homography prediction [px]")
    refine_homography: bool = F(True, doc="refine the camera-to-camera homography from first-pass matches")


@dataclass(frozen=True)
class SurfaceParams:
    method: str = F("naca_pose", choices=["naca_pose", "spline"], doc="smoothing: rigid NACA fit or smoothing spline")
    dx_mm: float = F(0.2, lo=0.0, lo_open=True, doc="grid step along the chord [mm]")
    dy_mm: float = F(0.2, lo=0.0, lo_open=True, doc="grid step along the span [mm]")
    x_range_c: tuple[float, float] = F((0.0, 0.85), doc="chordwise extent of the grid [x/c]")
    y_range_mm: tuple[float, float] = F((-40.0, 40.0), doc="spanwise extent of the grid [mm]")


@dataclass(frozen=True)
class FoilParams:
    naca: str = F("0015", doc="NACA 4-digit code")
    chord_mm: float = F(200.0, lo=0.0, lo_open=True, doc="chord [mm]")
    span_mm: float = F(570.0, lo=0.0, lo_open=True, doc="span [mm]")
    video: dict[str, Glob] | None = F(None, doc="{cam1: glob, cam2: glob} laser-dot frames; omit for the twin")
    detection: FoilDetection = F(factory=FoilDetection)
    matching: MatchingParams = F(factory=MatchingParams)
    surface: SurfaceParams = F(factory=SurfaceParams)


@dataclass(frozen=True)
class AeroParams:
    source: str = F("panel", choices=["panel", "table"], doc="Cp from the panel method or a table")
    table: Glob | None = F(None, doc="CSV with columns x_c, cp (e.g. Abbott & von Doenhoff)")
    n_panels: int = F(800, lo=20, doc="panels of the panel method (800: Cp within 0.005 of the converged one at the leading edge, see aero.cp_convergence)")


@dataclass(frozen=True)
class RPParams:
    sigma_mode: str = F("inception_scaled", choices=["inception_scaled", "nominal"],
                        doc="sigma in the model: (sigma_v/sigma_vi)(-Cp,min), or sigma_v")
    speed: str = F("local", choices=["local", "free_stream", "measured"], doc="bubble convection speed model")
    R0_bounds_mm: tuple[float, float] = F((0.02, 2.0), doc="search interval of the R0 fit [mm]")
    tracks: Glob | None = F(None, doc="your own single-bubble tracks (CSV/Parquet: bubble, x_c, area_mm2[, t_s]) instead of notebook 05's")
    fit_range: str = F("to_collapse", choices=["to_collapse", "all"],
                       doc="measured points the R0 fit uses: up to each bubble's first collapse, or all (rebounds too)")
    fit_objective: str = F("median_curve", choices=["median_curve", "relative_points"],
                           doc="population R0 fit: one model curve against the population's median area curve [mm2] (recovers the median nucleus), or the former per-point residuals scaled by each bubble's maximum (biased low for a spread of sizes)")
    per_bubble: bool = F(True, doc="also fit one R0 per bubble (the R0 distribution)")
    sensitivity: bool = F(True, doc="refit R0 for every sigma mode x speed model")
    complete_lives: bool = F(True, doc="compare only bubbles whose growth, maximum and first collapse were all seen")
    max_first_area_ratio: float = F(0.5, lo=0.0, lo_open=True, hi=1.0, doc="complete life: first detected area at most this share of the maximum [-]")
    x0_c: float = F(0.0, lo=0.0, hi=0.5, doc="the model nucleus starts in equilibrium here (p_G0 from Cp(x0_c)) [-]")
    x_end_c: float = F(0.6, lo=0.0, lo_open=True, hi=1.0, doc="the model bubble is followed to this x/c [-]")
    rebound_ratio: float = F(0.1, lo=0.0, hi=1.0, doc="a peak after the first collapse is a rebound if its area exceeds this share of the maximum [-]")
    rtol: float = F(1e-6, lo=0.0, lo_open=True, hi=1e-2, doc="relative tolerance of the R-P integration in the fits [-]")


@dataclass(frozen=True)
class SamParams:
    encoder: Glob | None = F(None, doc="SAM image encoder ONNX file")
    decoder: Glob | None = F(None, doc="SAM mask decoder ONNX file")
    points_per_side: int = F(32, lo=1, doc="grid of point prompts per image side")
    pred_iou_thresh: float = F(0.86, lo=0.0, hi=1.0, doc="keep masks with predicted IoU above")
    stability_score_thresh: float = F(0.92, lo=0.0, hi=1.0, doc="keep masks with stability above")
    nms_thresh: float = F(0.7, lo=0.0, hi=1.0, doc="box IoU for non-maximum suppression")
    min_region_px: int = F(10, lo=0, doc="remove small disconnected regions and holes [px]")


#: segmenters a params file may name (``cavilib.segment.segment(method=...)``)
SEGMENT_METHODS = ["classical", "sam", "unet"]


@dataclass(frozen=True)
class SegmentParams:
    """One shape for ``cavities.segment`` and ``bubbles.segment`` (translated to
    :func:`cavilib.segment.segment` keywords by :func:`cavilib.stages._segment.segment_kwargs`).
    The two stages only differ in a few defaults and in ``reference`` (per camera for stereo)."""

    method: str = F("classical", choices=SEGMENT_METHODS, doc="segmenter: classical (background residual + hysteresis), sam (ONNX SAM, needs `sam.encoder`/`sam.decoder`) or unet (the learned segmenter for real front-lit footage)")
    polarity: str = F("auto", choices=["auto", "bright", "dark", "both"], doc="classical: front-lit (bright), backlit (dark), both, or auto")
    min_area_px: int = F(6, lo=1, doc="smallest region kept [px]")
    roi: tuple[int, int, int, int] | None = F(None, doc="region of interest [x0, y0, x1, y1] of the (oriented / corrected) image [px], x1 and y1 exclusive; only it is segmented and an object cut by its edge counts as touching the border; null: the whole image")
    background_px: float = F(64.0, lo=3.0, doc="classical: background median window [px] (2-3 bubble diameters); used when there is no reference image")
    low: float = F(3.0, lo=0.0, lo_open=True, doc="classical: hysteresis low threshold [noise sigma]")
    high: float = F(6.0, lo=0.0, lo_open=True, doc="classical: hysteresis high threshold [noise sigma]")
    closing_px: int = F(2, lo=0, doc="classical: closing radius [px] before hole filling (closes rims broken by a highlight, rejoins the bright caps of a collapsing ring; larger values bridge neighbours, which merge in the image closer than ~2 x closing_px)")
    split_touching: bool = F(False, doc="classical: watershed split of touching objects (the paper keeps agglomerates whole, §4.1.1; over-splits elongated collapsing bubbles)")
    split_min_distance_px: float = F(4.0, lo=0.0, lo_open=True, doc="classical: smallest seed radius of the split [px]")
    edge_mode: str = F("object", choices=["local", "object"], doc="classical: edge at half the local inside plateau ('local') or at half each object's contrast quantile ('object')")
    psf_sigma_px: float = F(0.0, lo=0.0, doc="classical: Gaussian PSF width of the images [px] (lens + sensor + pixel + remap; measure it, e.g. slanted edge of a board image); edges are placed on the Wiener-deconvolved image; 0 = off")
    reference: Glob | None = F(None, doc="classical: reference (background) frames of the non-cavitating foil, same camera, light and tunnel pressure (flow below inception); their per-pixel median is the background (x a per-frame gain); null: running median of background_px (absorbs a sheet cavity larger than ~background_px / 2)")
    reference_percentile: float = F(50.0, lo=0.0, hi=100.0, doc="classical: the reference is this per-pixel percentile of the reference files [%]: 50 = median of bubble-free frames; without such a recording, a low percentile (e.g. 5) of the video itself is its darkest state per pixel, the bare foil under bright front-lit cavitation")
    reference_gain: bool = F(True, doc="classical, with a reference: fit each frame's gain against it (strobe flicker), robustly with the objects masked out; false: gain 1")
    sam: SamParams = F(factory=SamParams)


@dataclass(frozen=True)
class CavitiesSegment(SegmentParams):
    """``cavities.segment``: sub-pixel edges on the corrected stereo images, a reference per camera."""

    edge_mode: str = F("local", choices=["local", "object"], doc="classical: edge at half the local inside plateau ('local') or at half each object's contrast quantile ('object', the fast stage's default)")
    psf_sigma_px: float = F(0.8, lo=0.0, doc="classical: Gaussian PSF width of the corrected images [px] (lens + sensor + pixel + bilinear remap; measure it, e.g. slanted edge of a board image); edges are placed on the Wiener-deconvolved image; 0 = off")
    reference: dict[str, Glob] | None = F(None, doc="classical: {cam1: glob, cam2: glob} reference (background) frames of the non-cavitating foil, same cameras, light and tunnel pressure (flow below inception); the per-pixel median of each camera's files, undistorted + dewarped like the frames, is the background (x a per-frame gain); null: running median of background_px (absorbs a sheet cavity larger than ~background_px / 2)")


@dataclass(frozen=True)
class BubblesSegment(SegmentParams):
    """``bubbles.segment``: the fast camera's frames as recorded (after ``bubbles.orientation``)."""

    split_min_distance_px: float = F(3.0, lo=0.0, lo_open=True, doc="classical: smallest seed radius of the split [px]")


@dataclass(frozen=True)
class FilterParams:
    z_max: float = F(3.0, lo=0.0, lo_open=True, doc="z-score limit on log pixel size")
    ransac: bool = F(True, doc="RANSAC purification of the size population")
    drop_border: bool = F(True, doc="flag objects touching the image border as outliers (foil edge, truncated objects); with `rescue`, a stereo-matched border object on the foil is kept for the occupancy but flagged `touches_border` and left out of the per-cavity statistics")
    max_elongation: float = F(4.0, lo=1.0, doc="largest accepted axis ratio of an object [-]")
    ransac_tol: float = F(0.6, lo=0.0, lo_open=True, doc="RANSAC inlier band of log(area) vs log(major axis); 0.6 passes bubbles stretched 2:1 near collapse")
    rescue: bool = F(True, doc="keep a flagged outlier (z-score / RANSAC / elongated / border) if it is stereo-matched and lies on the foil in both views (kind 'agglomerate', or a border-cut cavity); False = the flags remove it")
    min_surface_fraction: float = F(0.6, lo=0.0, hi=1.0, lo_open=True, doc="rescue: share of the object's pixels inside the projected foil surface grid, in each view [-] (window reflections and the region off the foil fail)")
    min_shared_fraction: float = F(0.5, lo=0.0, hi=1.0, lo_open=True, doc="rescue: surface points inside both silhouettes / surface points of the smaller of the two [-] (the stereo match of an extended object: its views must cover the same foil area)")
    min_shared_points: int = F(8, lo=1, doc="rescue: least surface points inside both silhouettes [-]")
    off_wall_margin_mm: float | None = F(0.3, lo=0.0, doc="off-wall bubbles: a single cavity (equivalent radius <= off_wall_max_radius_mm) whose stereo centroid lies more than its equivalent radius + this above the foil is a bubble carried in the flow, not touching the wall, and is dropped (stage 04, stages.cavities.drop_off_wall) [mm]; null: kept")
    off_wall_max_radius_mm: float = F(1.5, lo=0.0, doc="off-wall bubbles: the height test applies to single cavities up to this equivalent radius, compact objects seen whole in both views whose centroids correspond [mm]")


@dataclass(frozen=True)
class CavitiesParams:
    video: dict[str, Glob] | None = F(None, doc="{cam1: glob, cam2: glob} stereo frames; omit for the twin")
    segment: CavitiesSegment = F(factory=CavitiesSegment)
    filter: FilterParams = F(factory=FilterParams)
    matching: MatchingParams = F(factory=MatchingParams)
    n_bins: int = F(50, lo=2, doc="chordwise bins of the distribution")
    min_area_mm2: float = F(1.0, lo=0.0, doc="smallest cavity counted in the area error [mm2]")
    max_frames: int | None = F(None, lo=1, doc="analyse at most this many frames")
    twin_reference_frames: int = F(8, lo=0, doc="twin without cavities.video: bubble-free frames rendered (same rig, light, foil, own noise) whose median is the reference background; 0 = no reference (running median of background_px)")
    chunk_frames: int = F(8, lo=1, doc="frames per task sent to the executor")
    extent_min_fraction: float = F(0.005, lo=0.0, hi=0.99, doc="T_ce: points covered in at most this share of frames are ignored [-]")
    subpixel_edges: bool = F(True, doc="shape-by-silhouette tests each surface point against the sub-pixel edge (bilinear edge margin) instead of its nearest pixel")
    edge_join: str = F("mean", choices=["mean", "intersection"], doc="sub-pixel silhouette: one edge placed from both views' margins ('mean', unbiased) or the intersection of the two views' edges ('intersection', the paper's rule; keeps the inner of two noisy edges, about -2.5 % area on the twin)")


@dataclass(frozen=True)
class TrackingParams:
    search_range_px: float = F(25.0, lo=0.0, lo_open=True, doc="gate of the nearest-neighbour link [px]")
    memory: int = F(12, lo=0, doc="frames a bubble may be missed before its life has ended (bridges strobe flicker and the dip between collapse and rebound)")
    gate_min_px: float = F(4.0, lo=0.0, doc="size-scaled gate: (gate_min_px + gate_radius_factor x equivalent radius) x sqrt(frames elapsed), at most search_range_px [px]")
    max_area_ratio: float | None = F(4.0, lo=1.0, lo_open=True, doc="a track links only to a detection at most this many times its last area (a blob of merged bubbles is no continuation; shrinking is free: collapses are fast); null: no check")
    gate_radius_factor: float = F(1.5, lo=0.0, doc="size-scaled gate: share of the bubble's equivalent radius [-]")
    radius_slack_px: float = F(1.0, lo=0.0, doc="the area-ratio check admits an equivalent radius up to sqrt(max_area_ratio) x the last one + this [px] (a region's edge is uncertain by ~1 px: a rebound from a few-pixel collapse minimum is no blob)")
    rebound_area_share: float | None = F(0.8, lo=0.0, lo_open=True, doc="the area-ratio check also admits a detection up to this share of the track's largest area so far (a rebound regrows from a few-pixel collapse minimum by far more than max_area_ratio, but stays below the bubble's maximum); null: ratio check only")
    fragment_margin_px: float | None = F(2.0, lo=0.0, doc="a detection no track takes, within half the track's previous major axis + its own radius + this of the track's detection, is a fragment of the same bubble (a collapsing bubble segmented into two lobes): merged into the track's row, no new track [px]; null: every unmatched detection starts a track")
    velocity_area_jump: float | None = F(0.5, lo=0.0, lo_open=True, doc="a link whose relative area change exceeds this keeps the track's velocity (the centroid of a merging, collapsing or rebounding bubble jumps with its shape, not with the flow); null: every link updates it")
    min_length: int = F(8, lo=2, doc="shortest single-bubble life kept [frames]")
    max_area_jump: float = F(0.6, lo=0.0, lo_open=True, doc="relative area jump that flags a merge/split")
    predictor: str = F("last_displacement", choices=["last_displacement", "none"],
                       doc="position prediction of the link (§3.5.2: last displacement)")
    neighbour_px: float = F(30.0, lo=0.0, lo_open=True, doc="distance between an area jump and the track that ends/starts there [px]")
    event_frames: int = F(2, lo=0, doc="frames between an area jump and the other track's end/start")
    contact_margin_px: float | None = F(3.0, lo=0.0, doc="merge/split partners must (nearly) touch: within r_a + r_b + this margin of the jump [px]; null: neighbour_px only")
    partner_area_ratio: float | None = F(3.0, lo=1.0, lo_open=True, doc="merge/split partner's area within [1/ratio, ratio] x the area jump (a collapse shrinks fast without a partner); null: no check")


#: ``bubbles.orientation``: how a raw fast frame is turned so that the flow runs left to right
ORIENTATIONS = ("none", "rot180", "fliplr", "flipud", "rot90cw", "rot90ccw")


@dataclass(frozen=True)
class BubblesScale:
    """A single camera's scale without the stereo rig (``source: files`` without notebook 04)."""

    mm_per_px: float | None = F(None, lo=0.0, lo_open=True, doc="image scale on the foil [mm/px] (e.g. from a ruler or a target in the focal plane); with it, areas are in mm2 and positions in mm")
    leading_edge_px: float | None = F(None, doc="column of the foil's leading edge in the (oriented) fast image [px], e.g. from the dataset's edges.csv; with trailing_edge_px: x/c = (x_px - leading) / (trailing - leading) and, unless mm_per_px is given, mm_per_px = foil.chord_mm / (trailing - leading)")
    trailing_edge_px: float | None = F(None, doc="column of the foil's trailing edge in the (oriented) fast image [px]; must be > leading_edge_px (flow left to right: see bubbles.orientation)")
    mm_from_chord: bool = F(True, doc="with the edges and no mm_per_px: mm_per_px = foil.chord_mm / (trailing - leading); false: the edges give x/c only and areas stay in px2 (the chord is unknown)")


@dataclass(frozen=True)
class BubblesParams:
    video: Glob | None = F(None, doc="fast-camera frames (glob); omit for the twin")
    stereo_every: int = F(10, lo=1, doc="fast frames per stereo frame (§2: 10)")
    fps: float = F(11000.0, lo=0.0, lo_open=True, doc="fast camera frame rate [1/s]; a Phantom .cine video's header fills it unless set here")
    tracking: TrackingParams = F(factory=TrackingParams)
    segment: BubblesSegment = F(factory=BubblesSegment)
    orientation: str = F("none", choices=list(ORIENTATIONS), doc="turn every fast frame so that the flow runs left to right (leading edge on the left) before anything else: none, rot180, fliplr, flipud, rot90cw, rot90ccw; positions, roi and edges are in the turned frame")
    scale: BubblesScale = F(factory=BubblesScale)
    max_end_area_fraction: float = F(0.35, lo=0.0, lo_open=True, hi=1.0, doc="single bubbles start and end small: a track whose first or last area exceeds this share of its largest was cut (incomplete life) [-]")
    max_start_x_c: float = F(0.15, lo=0.0, doc="a single bubble's life starts at inception near the leading edge: a track first seen downstream of this x/c continues a lost one (incomplete) [-]")
    min_max_area_mm2: float = F(3.0, lo=0.0, doc="tracks whose largest area stays below this are free bubbles / clutter, not a life cycle [mm2]")
    stereo_offset: int = F(0, lo=0, doc="fast frame index of stereo frame 0 (§2: the cameras are synchronised)")
    max_frames: int | None = F(None, lo=1, doc="analyse at most this many fast frames")
    pair_ransac_mm: float = F(1.5, lo=0.0, lo_open=True, doc="RANSAC threshold of the fast-image -> foil homography [mm]")
    pair_gate_mm: float = F(3.0, lo=0.0, lo_open=True, doc="gate of the fast-stereo bubble pairing [mm]")
    min_pairs: int = F(12, lo=4, doc="fewest fast-stereo pairs for the scale fit")
    scale_degree: int = F(1, lo=0, hi=3, doc="degree in (x_px, y_px) of the log mm2/px scale fit")
    scale_fit_edge: bool = F(True, doc="also fit the segmenter's edge offset [px]: area_mm2 = k(x, y) (sqrt(area_px) - edge)^2 (small bubbles are inflated more by the rim)")
    position_degree: int = F(2, lo=1, hi=3, doc="degree in (x_px, y_px) of the x_c, x_mm, y_mm fits")
    smooth: int = F(3, lo=1, doc="moving average of the area before the key-event search [frames]")
    rebound_prominence: float = F(0.08, lo=0.0, lo_open=True, hi=1.0, doc="rebound rise above the running minimum [x max area]")
    max_rel_area_rate_1_s: float = F(1500.0, lo=0.0, lo_open=True, doc="speed reliability: largest |dA/dt|/A [1/s] (Fig. 14)")
    min_samples: int = F(8, lo=3, doc="fewest samples of a bubble for its features")


@dataclass(frozen=True)
class ExecutorParams:
    kind: str = F("serial", choices=["serial", "process", "dask"], doc="who runs per-frame work")
    workers: int = F(2, lo=1, doc="processes or dask workers")
    address: str | None = F(None, doc="dask scheduler address, e.g. tcp://host:8786")


@dataclass(frozen=True)
class OutputParams:
    figure_formats: tuple[str, ...] = F(("png",), doc="figure files written (png, svg, pdf)")
    dpi: int = F(110, lo=50, doc="figure resolution [dpi]")


@dataclass(frozen=True)
class Params:
    condition: Condition = F(factory=Condition)
    fluid: Fluid = F(factory=Fluid)
    seed: int = F(0, doc="seed of every random draw of the twin and the analysis")
    source: str = F("twin", choices=["twin", "files"], doc="the digital twin, or the files named in each section")
    stereo_fps: float = F(1100.0, lo=0.0, lo_open=True, doc="stereo frame rate [1/s] (§2)")
    compare: tuple[str, ...] = F((), doc="other params files whose runs are compared (notebooks 02, 04)")
    twin: Twin = F(factory=Twin)
    calibration: CalibrationParams = F(factory=CalibrationParams)
    dewarp: DewarpParams = F(factory=DewarpParams)
    foil: FoilParams = F(factory=FoilParams)
    aero: AeroParams = F(factory=AeroParams)
    rp: RPParams = F(factory=RPParams)
    cavities: CavitiesParams = F(factory=CavitiesParams)
    bubbles: BubblesParams = F(factory=BubblesParams)
    executor: ExecutorParams = F(factory=ExecutorParams)
    output: OutputParams = F(factory=OutputParams)
    # filled in by load(): where the file is, and its hash (provenance)
    path: str | None = field(default=None, compare=False)
    sha256: str | None = field(default=None, compare=False)

    @property
    def is_twin(self) -> bool:
        return self.source == "twin"

    def run_dir(self, out: str | os.PathLike | None = None) -> Path:
        """``<out>/<condition.name>``, by default ``runs/`` next to the params folder's parent."""
        _check_run_name(self.condition.name, self.path or "<params>")
        if out is None:
            out = os.environ.get("CAVILIB_RUNS")
        if out is None:
            base = Path(self.path).resolve().parent.parent if self.path else Path.cwd()
            out = base / "runs"
        return Path(out) / self.condition.name

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("path"), d.pop("sha256")
        return d


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------

def _fmt_expected(meta) -> str:
    parts = []
    if meta.get("lo") is not None:
        parts.append(("> " if meta.get("lo_open") else ">= ") + str(meta["lo"]))
    if meta.get("hi") is not None:
        parts.append("<= " + str(meta["hi"]))
    return " and ".join(parts)


def _err(file, key, msg):
    raise ParamsError(f"{file}: `{key}`: {msg}")


def _coerce(tp, value, key, file, meta, base_dir):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        non_none = [a for a in args if a is not type(None)]
        return _coerce(non_none[0], value, key, file, meta, base_dir)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            _err(file, key, f"expected a mapping of {', '.join(f.name for f in dataclasses.fields(tp))}; got {value!r}")
        return _build(tp, value, key, file, base_dir)
    if tp is Glob:
        if not isinstance(value, str):
            _err(file, key, f"expected a path or glob (a string); got {value!r}")
        pattern = value if os.path.isabs(value) else os.path.join(base_dir, value)
        hits = sorted(_glob.glob(pattern))
        if not hits:
            _err(file, key, f"no file matches {value!r} (looked in {pattern}); fix the path or glob")
        return Glob(pattern)
    if origin is dict:
        if not isinstance(value, dict):
            _err(file, key, f"expected a mapping such as {{cam1: ..., cam2: ...}}; got {value!r}")
        return {str(k): _coerce(args[1], v, f"{key}.{k}", file, meta, base_dir) for k, v in value.items()}
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            _err(file, key, f"expected a list; got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]", file, meta, base_dir) for i, v in enumerate(value))
        if len(value) != len(args):
            _err(file, key, f"expected a list of {len(args)} values; got {value!r}")
        return tuple(_coerce(a, v, f"{key}[{i}]", file, meta, base_dir) for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            _err(file, key, f"expected true or false; got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            _err(file, key, f"expected an integer; got {value!r}")
        value = int(value)
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _err(file, key, f"expected a number; got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            _err(file, key, f"{value!r} is not a finite number; give a number"
                 + (f" {_fmt_expected(meta)}" if meta and _fmt_expected(meta) else ""))
    elif tp is str:
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            _err(file, key, f"expected a string; got {value!r}")
        value = str(value)
    if meta:
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
            _err(file, key, f"{value!r} is out of range; expected {_fmt_expected(meta)}")
        if hi is not None and value > hi:
            _err(file, key, f"{value!r} is out of range; expected {_fmt_expected(meta)}")
        if meta.get("choices") and value not in meta["choices"]:
            _err(file, key, f"{value!r} is not one of {meta['choices']}")
    return value


#: keys that moved into the shared segmentation section (an old file names the new key)
_MOVED = {f"{stage}.{k}": f"{stage}.segment.{k}" for stage, keys in {
    "cavities": ("background_px", "reference", "reference_gain", "edge_mode", "psf_sigma_px",
                 "closing_px", "split_touching"),
    "bubbles": ("closing_px", "split_touching", "split_min_distance_px")}.items() for k in keys}


def _build(cls, data: dict, prefix: str, file: str, base_dir: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in ("path", "sha256")}
    kwargs = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in fields:
            close = difflib.get_close_matches(str(k), list(fields), n=1)
            hint = f"; did you mean `{(prefix + '.' if prefix else '') + close[0]}`?" if close else ""
            if key in _MOVED:
                hint = f"; it moved to `{_MOVED[key]}` (one segmentation section for stages 04 and 05)"
            _err(file, key, f"unknown key{hint} (`cavilib keys` lists every key)")
        kwargs[k] = _coerce(hints[k], v, key, file, dict(fields[k].metadata), base_dir)
    return cls(**kwargs)


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe YAML loader that refuses a key given twice in one mapping (PyYAML keeps the last)."""


def _construct_unique_mapping(loader, node, deep=False):
    lines = {}
    for key_node, _ in node.value:  # the explicit keys (a `<<:` merge may be overridden)
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            lines.setdefault(key, []).append(key_node.start_mark.line + 1)
        except TypeError:  # an unhashable key: the generic constructor reports it
            continue
    for key, at in lines.items():
        if len(at) > 1:
            raise _DuplicateKey(key, at)
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


class _DuplicateKey(Exception):
    def __init__(self, key, lines):
        super().__init__(key, lines)
        self.key, self.lines = key, lines


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                 _construct_unique_mapping)


def _parse_yaml(text: str, file: str):
    """YAML text -> data, refusing invalid YAML and duplicate keys with the file and line."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as dup:
        lines = ", ".join(str(n) for n in dup.lines)
        raise ParamsError(f"{file}: `{dup.key}` is given {len(dup.lines)} times (lines {lines}); "
                          "keep one (YAML would silently use the last)") from None
    except yaml.YAMLError as exc:
        msg = " ".join(str(exc).split())
        raise ParamsError(f"{file}: not valid YAML: {msg}") from None


def _check_run_name(name: str, file: str) -> None:
    if (not name or name in (".", "..") or "/" in name or "\\" in name or ".." in name
            or name != name.strip() or name.startswith(".") or "\0" in name):
        _err(file, "condition.name", f"{name!r} is not a plain folder name (it names the run "
             "folder <out>/<name>/ and must stay inside it); use letters, digits, _ or -, "
             "without path separators or `..`")


def _fps_from_video(p: Params, data: dict) -> Params:
    """A Phantom .cine ``bubbles.video`` states its frame rate: it fills ``bubbles.fps`` unless
    the file sets that key."""
    video = p.bubbles.video
    if not video or not str(video).lower().endswith(".cine") or "fps" in (data.get("bubbles") or {}):
        return p
    from .cine import read_cine_header
    path = sorted(_glob.glob(video))[0]
    fps = read_cine_header(path)["frame_rate"]
    return dataclasses.replace(p, bubbles=dataclasses.replace(p.bubbles, fps=fps))


def loads(text: str, *, file: str = "<string>", base_dir: str | None = None) -> Params:
    """Parse params from YAML text (see :func:`load`)."""
    if not text.strip() or all(not ln.strip() or ln.lstrip().startswith("#")
                               for ln in text.splitlines()):
        raise ParamsError(f"{file}: the params file is empty; give at least `condition: {{name: ...}}` "
                          "(copy params/ci.yaml for a small run; the defaults are the paper's "
                          "full scale and run for hours)")
    data = _parse_yaml(text, file)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ParamsError(f"{file}: expected a mapping of sections at the top level")
    p = _build(Params, data, "", file, base_dir or os.getcwd())
    _check_run_name(p.condition.name, file)
    if not p.calibration.models:
        _err(file, "calibration.models", "is empty; list at least one Table 2 model (1..8)")
    p = _fps_from_video(p, data)
    digest = hashlib.sha256(text.encode()).hexdigest()
    return dataclasses.replace(p, path=None if file == "<string>" else file, sha256=digest)


def load(path: str | os.PathLike, **overrides) -> Params:
    """Load and validate a params YAML file.

    Parameters
    ----------
    path : path-like
        The params file.
    **overrides
        Dotted keys with double underscores, e.g. ``twin__laser__n_frames=100``, applied on top
        (validated like the file's own values).

    Raises
    ------
    ParamsError
        Naming the file and the key path for an unknown key, a wrong type, an out-of-range value
        or a glob that matches no file.
    """
    path = Path(path)
    if not path.is_file():
        raise ParamsError(f"{path}: params file not found; pass an existing YAML file such as params/ci.yaml")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsError(f"{path}: cannot read the params file ({exc}); check it is a UTF-8 "
                          "text file you may read") from None
    if overrides:
        if not text.strip():
            loads(text, file=str(path))  # the empty-file error
        data = _parse_yaml(text, str(path)) or {}
        if not isinstance(data, dict):
            raise ParamsError(f"{path}: expected a mapping of sections at the top level")
        for dotted, value in overrides.items():
            node = data
            parts = dotted.split("__")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = value
        text_eff = yaml.safe_dump(data, sort_keys=False)
    else:
        text_eff = text
    return loads(text_eff, file=str(path), base_dir=str(path.resolve().parent))


def params_hash(p: Params) -> str:
    """sha256 of the effective params (after overrides)."""
    return p.sha256 or hashlib.sha256(repr(p.to_dict()).encode()).hexdigest()


def keys_table(cls=Params, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """Every key: (dotted key, type, default, doc), for ``cavilib keys`` and the docs."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in ("path", "sha256"):
            continue
        tp = hints[f.name]
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            rows.extend(keys_table(tp, key + "."))
            continue
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        expected = _fmt_expected(f.metadata)
        choices = f.metadata.get("choices")
        doc = f.metadata.get("doc", "")
        if choices:
            doc += f" (one of {choices})"
        if expected:
            doc += f" ({expected})"
        rows.append((key, getattr(tp, "__name__", str(tp)).replace("typing.", ""), repr(default), doc))
    return rows
