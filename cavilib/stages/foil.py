"""Stage 03: the hydrofoil surface from laser dots (paper §3.4, Fig. 6; area elements of §3.5.1).

Maps the params onto library calls:

1. frames: the twin's lazy laser videos or the user's ``foil.video.cam1/cam2`` (equal lengths);
2. detection of the dots in every frame (:func:`cavilib.foil.detect_dots`, ``foil.detection``);
   frames without a dot in a camera are skipped and counted;
3. dewarping of the centroids into the atmospheric geometry (:func:`cavilib.dewarp.dewarp_points`
   with the stage-02 homographies), undistortion with the stage-01 cameras;
4. matching per frame by the epipolar constraint and the camera-to-camera homography
   (:func:`cavilib.matching.match_points`, ``foil.matching``); with ``refine_homography`` a second
   pass uses the homography re-fitted to the first pass's matches; both passes are reported;
5. triangulation (:func:`cavilib.optics.triangulate`) in the calibrated frame (camera 1's);
   rejection of points whose reprojection error exceeds ``epipolar_tol_px``;
6. smoothing: the rigid pose of the machined NACA section (``foil.surface.method: naca_pose``, the
   default: the shape is known, only the pose is uncertain, so five parameters smooth hundreds of
   noisy points without following the noise) or a smoothing spline (``spline``, for a body of
   unknown shape); both with MAD outlier rejection;
7. the regular surface grid with area elements and x/c from the measured leading edge, in the
   calibrated frame (later stages project it with the calibrated cameras).

Files: ``data/foil_surface.npz`` (:func:`cavilib.foil.save_surface`), ``data/03_cloud.parquet``
(the triangulated dots with residuals) and ``data/03_summary.json``.

The calibrated frame is not the tunnel frame. On the twin, validation registers it to the tunnel
frame by one rigid fit of the triangulated dots to their true positions, then compares the fitted
surface with the true one (``surface_rms_mm``) and the fitted pose with the true pose
(``pose_error``).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .. import foil as fl
from ..dewarp import apply_homography, dewarp_points
from ..errors import InputError, ParamsError
from ..io import open_frames, write_json, write_table
from ..matching import estimate_homography_between_cameras, match_frames, undistorted_pixels
from ..optics import distort_normalized, fundamental_matrix, project_points, triangulate
from ..summary import Summary
from ..synth import score
from ._common import Context

__all__ = ["FoilRun", "run", "frame_sources", "check_pair", "detect_all", "match_all",
           "summary_table", "check_facts", "pose_table",
           "matching_example", "CAMS"]

log = logging.getLogger(__name__)

CAMS = ("cam1", "cam2")


def _twin_only():
    return field(default=None, metadata={"omit_none": True})


@dataclass
class FoilSummary(Summary):
    """What ``03_summary.json`` holds; ``pose_error`` and ``twin_truth`` on the twin only
    (:func:`cavilib.synth.score.foil_truth`)."""

    condition: str
    source: str
    n_frames: int
    n_frames_without_dots: int
    n_frames_without_dots_per_camera: dict
    n_dots: dict
    n_matches: int
    matching: dict
    matching_tolerances_px: dict
    mismatch_rate: float | None
    n_rejected_reprojection: int
    n_rejected_outliers: int
    n_points_fitted: int
    residual_rms_mm: float
    residual_mad_sigma_mm: float
    surface_rms_mm: float
    surface_rms_reference: str
    pose_calibrated_frame: dict
    min_area_element_mm2: float
    min_area_element_edge_mm2: float
    total_area_mm2: float
    grid_shape: list
    method: str
    x_c_range: list
    paper_min_area_element_mm2: float = 0.036
    pose_error: dict | None = _twin_only()
    twin_truth: dict | None = _twin_only()


@dataclass(frozen=True)
class FoilRun:
    """Everything notebook 03 shows."""

    summary: FoilSummary
    detections: dict        # {cam: DataFrame frame, x_px, y_px (raw), xd_px, yd_px (dewarped), ...}
    matches: pd.DataFrame   # final pass: frame, i1, i2 (row in detections), pass
    cloud: pd.DataFrame     # triangulated matches, calibrated frame, residual_mm, inlier
    pose: fl.FoilPose       # body -> calibrated (camera-1) frame
    grid: dict              # surface_grid output (calibrated frame)
    reports: dict           # {"pass1": ..., "pass2": ...}
    homographies: dict      # {"pass1": H12, "pass2": refined H12}
    calibration: object
    dewarp: dict
    sources: dict
    truth: dict | None = None
    files: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------

def check_pair(src1, src2, *, names=("cam1", "cam2")) -> None:
    """A stereo video's two cameras must have the same number of frames."""
    n1, n2 = len(src1), len(src2)
    if n1 != n2:
        s1 = getattr(src1, "spec", names[0])
        s2 = getattr(src2, "spec", names[1])
        raise InputError(f"laser-dot video: {n1} frames for cam1 ({s1}) but {n2} for cam2 "
                         f"({s2}); the two cameras must be synchronised frame by frame: give "
                         "`foil.video.cam1` and `foil.video.cam2` the same number of frames")
    if n1 == 0:
        raise InputError(f"laser-dot video: no frames in {getattr(src1, 'spec', names[0])}")


def frame_sources(ctx: Context) -> dict:
    """{"cam1": source, "cam2": source[, "twin": ensure_laser dict]} for the run."""
    p = ctx.params
    if p.is_twin:
        from ..synth.laser import ensure_laser
        tw = ensure_laser(p, ctx.twin)
        out = dict(tw["videos"])
        out["twin"] = tw
    else:
        v = p.foil.video
        if not v or not set(CAMS) <= set(v):
            raise ParamsError(f"{p.path}: `foil.video` needs globs for cam1 and cam2 when "
                              "`source: files` (e.g. {cam1: laser/cam1/*.png, cam2: ...})")
        out = {c: open_frames(v[c]) for c in CAMS}
    check_pair(out["cam1"], out["cam2"])
    return out


def _upstream(ctx: Context):
    from .calibration import load_selected
    from .dewarp import load_dewarp
    return load_selected(ctx), load_dewarp(ctx)


def _check_dewarp(dw: dict):
    try:
        H = {c: np.asarray(dw["H"][c], float).reshape(3, 3) for c in CAMS}
        H12 = np.asarray(dw["H_cam1_to_cam2"], float).reshape(3, 3)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"dewarp result lacks {exc}; it needs H {{cam1, cam2}} and "
                         "H_cam1_to_cam2 (3x3 each): run notebook 02 (dewarp) first") from None
    return H, H12


# --------------------------------------------------------------------------------------------
# Detection
# --------------------------------------------------------------------------------------------

def _background(src, n_sample: int = 41):
    idx = np.unique(np.linspace(0, len(src) - 1, min(n_sample, len(src))).astype(int))
    return np.median(np.stack([np.asarray(src[i], np.float32) for i in idx]), axis=0)


def detect_all(sources: dict, detection, *, truth: pd.DataFrame | None = None,
               progress: bool = False) -> dict:
    """Detect the dots of every frame of both cameras.

    Parameters
    ----------
    sources : {"cam1": frame source, "cam2": frame source}
    detection : FoilDetection params (method, tophat_px, k_mad, max_dots).
    truth : twin truth table, optional: adds ``truth_id`` (nearest visible true spot within :data:`cavilib.synth.score.DOT_MATCH_PX`,
        -1 for none, a glint's negative id) and ``truth_kind`` to each detection.

    Returns
    -------
    dict {cam: DataFrame} with columns ``frame``, ``x_px``, ``y_px``, ``peak``, ``area_px``,
    ``eccentricity`` (and the truth columns); ``df.attrs["n_frames_without_dots"]``.
    """
    kw = dict(method=detection.method, tophat_px=detection.tophat_px, k_mad=detection.k_mad,
              max_dots=detection.max_dots)
    n = len(sources["cam1"])
    out = {}
    for k, cam in enumerate(CAMS):
        src = sources[cam]
        extra = {"background": _background(src)} if detection.method == "background" else {}
        it = range(n)
        if progress:
            from tqdm.auto import tqdm
            it = tqdm(it, desc=f"dots {cam}", leave=False)
        df = fl.detect_dots_video((src[i] for i in it), **kw, **extra)
        empty = df.attrs["n_frames_without_dots"]
        df["frame"] = df["frame"].astype(int)
        if truth is not None:
            df = score.label_dots(df, truth, camera=k)
        df.attrs = {"n_frames_without_dots": empty}
        out[cam] = df
    return out


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------

def match_all(det: dict, F, H12, matching, *, truth: bool = False) -> tuple[pd.DataFrame, dict]:
    """Match the undistorted dots frame by frame with one camera-to-camera homography
    (:func:`cavilib.matching.match_frames`, ``foil.matching``).

    Returns
    -------
    matches : DataFrame ``frame``, ``i1``, ``i2`` (row numbers in ``det[cam]``)
    report : dict of :func:`cavilib.matching.match_frames` and, with ``truth``, the twin's
        ``mismatch_rate`` (:func:`cavilib.synth.score.dot_mismatch_rate`).
    """
    d1, d2 = det["cam1"], det["cam2"]
    m, report = match_frames(d1["frame"].to_numpy(), d1[["xu_px", "yu_px"]].to_numpy(),
                             d2["frame"].to_numpy(), d2[["xu_px", "yu_px"]].to_numpy(), F=F,
                             H=H12, epipolar_tol_px=matching.epipolar_tol_px,
                             homography_tol_px=matching.homography_tol_px)
    if truth and "truth_id" in d1:
        report["mismatch_rate"] = score.dot_mismatch_rate(m, d1, d2)
    return m, report


# --------------------------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------------------------

def _dewarp_and_undistort(det: dict, H: dict, calib) -> dict:
    out = {}
    for cam, camera in zip(CAMS, (calib.cam1, calib.cam2)):
        d = det[cam].copy()
        raw = d[["x_px", "y_px"]].to_numpy(float)
        dw = dewarp_points(raw, H[cam]) if len(raw) else np.zeros((0, 2))
        u = undistorted_pixels(dw, camera) if len(dw) else np.zeros((0, 2))
        d["xd_px"], d["yd_px"] = dw[:, 0], dw[:, 1]
        d["xu_px"], d["yu_px"] = u[:, 0], u[:, 1]
        d.attrs = dict(det[cam].attrs)
        out[cam] = d
    return out


def run(ctx: Context, *, calibration=None, dewarp: dict | None = None, sources: dict | None = None,
        progress: bool = False) -> FoilRun:
    """Run stage 03 and write its files (see module docstring).

    Parameters
    ----------
    ctx : Context
    calibration : StereoCalibration, optional
        Default: stage 01's (``data/calibration.json``).
    dewarp : dict, optional
        ``{"H": {cam1, cam2}, "H_cam1_to_cam2": (3, 3)}``; default: stage 02's (``dewarp.json``).
    sources : dict, optional
        {"cam1", "cam2"} frame sources instead of those named by the params.
    """
    p = ctx.params
    fp = p.foil
    try:
        camber, _, t = fl.parse_naca(fp.naca)
    except InputError as exc:
        raise ParamsError(f"{p.path}: `foil.naca`: {exc}") from None
    if camber > 0:
        raise ParamsError(f"{p.path}: `foil.naca`: {fp.naca!r} is cambered; the surface fit "
                          "handles symmetric 4-digit sections (00tt)")
    if calibration is None or dewarp is None:
        c0, d0 = _upstream(ctx)
        calibration = calibration or c0
        dewarp = dewarp or d0
    H, H12 = _check_dewarp(dewarp)
    if sources is None:
        sources = frame_sources(ctx)
    else:
        check_pair(sources["cam1"], sources["cam2"])
    tw = sources.get("twin")
    truth = None
    if tw is not None:
        truth = pd.read_parquet(tw["truth"])
    n_frames = len(sources["cam1"])

    # 1-2. detection, dewarping, undistortion
    det = detect_all(sources, fp.detection, truth=truth, progress=progress)
    for cam in CAMS:
        if len(det[cam]) == 0:
            spec = getattr(sources[cam], "spec", cam)
            raise InputError(f"laser-dot video {spec}: no laser dot detected in any of its "
                             f"{n_frames} frames; check the video, or lower "
                             f"`foil.detection.k_mad` ({fp.detection.k_mad}) / adjust "
                             f"`foil.detection.tophat_px` ({fp.detection.tophat_px})")
    det = _dewarp_and_undistort(det, H, calibration)
    f1 = set(det["cam1"].frame)
    f2 = set(det["cam2"].frame)
    n_without = n_frames - len(f1 & f2)

    # 3. matching, one or two passes
    F = fundamental_matrix(calibration.cam1, calibration.cam2)
    m1, rep1 = match_all(det, F, H12, fp.matching, truth=truth is not None)
    reports, homs = {"pass1": rep1}, {"pass1": H12}
    matches = m1.assign(**{"pass": 1})
    if fp.matching.refine_homography and len(m1) >= 8:
        u1 = det["cam1"][["xu_px", "yu_px"]].to_numpy()[m1.i1.to_numpy(int)]
        u2 = det["cam2"][["xu_px", "yu_px"]].to_numpy()[m1.i2.to_numpy(int)]
        H12r = estimate_homography_between_cameras(
            u1, u2, ransac_px=max(1.0, 0.25 * fp.matching.homography_tol_px))
        m2, rep2 = match_all(det, F, H12r, fp.matching, truth=truth is not None)
        reports["pass2"], homs["pass2"] = rep2, H12r
        matches = m2.assign(**{"pass": 2})
    if len(matches) == 0:
        raise InputError("laser-dot video: dots were found but none could be matched between "
                         "the cameras; check the calibration/dewarp upstream, or widen "
                         "`foil.matching.epipolar_tol_px`")

    # 4. triangulation and reprojection gate
    i1, i2 = matches.i1.to_numpy(int), matches.i2.to_numpy(int)
    px1 = det["cam1"][["xd_px", "yd_px"]].to_numpy()[i1]
    px2 = det["cam2"][["xd_px", "yd_px"]].to_numpy()[i2]
    X = triangulate(px1, px2, calibration.cam1, calibration.cam2)
    e1 = np.linalg.norm(project_points(X, calibration.cam1) - px1, axis=1)
    e2 = np.linalg.norm(project_points(X, calibration.cam2) - px2, axis=1)
    reproj = np.maximum(e1, e2)
    ok_reproj = reproj <= fp.matching.epipolar_tol_px
    cloud = pd.DataFrame({"frame": matches.frame.to_numpy(int), "i1": i1, "i2": i2,
                          "x_mm": X[:, 0], "y_mm": X[:, 1], "z_mm": X[:, 2],
                          "reprojection_px": reproj, "ok_reprojection": ok_reproj})
    if truth is not None:
        t1 = det["cam1"]["truth_id"].to_numpy()[i1]
        t2 = det["cam2"]["truth_id"].to_numpy()[i2]
        cloud["truth_id"] = np.where(t1 == t2, t1, -1)
        cloud["truth_kind"] = np.where(t1 == t2, det["cam1"]["truth_kind"].to_numpy()[i1], "mismatch")

    # 5. fit in the calibrated frame
    sp = fp.surface
    sel = np.nonzero(ok_reproj)[0]
    viewpoint = calibration.cam1.center
    pose, res, inl, extra = fl.align_and_fit(X[sel], chord_mm=fp.chord_mm, t=t,
                                             viewpoint=viewpoint, method=sp.method)
    cloud["residual_mm"] = np.nan
    cloud.loc[sel, "residual_mm"] = res
    cloud["inlier"] = False
    cloud.loc[sel[inl], "inlier"] = True
    if sp.method == "spline":
        grid = fl.spline_surface_grid(extra["spline"], pose, chord_mm=fp.chord_mm,
                                      x_range_c=sp.x_range_c, y_range_mm=sp.y_range_mm,
                                      dx_mm=sp.dx_mm, dy_mm=sp.dy_mm,
                                      data_range_mm=extra["data_range_mm"])
        grid["pose"] = pose
    else:
        grid = fl.surface_grid(pose, x_range_c=sp.x_range_c, y_range_mm=sp.y_range_mm,
                               dx_mm=sp.dx_mm, dy_mm=sp.dy_mm, t=t, chord_mm=fp.chord_mm)
    body = pose.to_body(X)
    cloud["x_c"] = body[:, 0] / fp.chord_mm
    cloud["span_mm"] = body[:, 1]
    cloud["height_mm"] = body[:, 2]

    # 6. validation on the twin
    truth_out = None
    inl_res = cloud.loc[cloud.inlier, "residual_mm"].to_numpy()
    if truth is not None:
        truth_out = score.foil_truth(cloud, truth, true_pose=tw["pose"], pose=pose, grid=grid,
                                     t=t, chord_mm=fp.chord_mm)
        surface_rms = truth_out["surface_rms_mm"]
    else:
        surface_rms = float(np.sqrt(np.mean(inl_res ** 2)))

    # 7. files
    inputs = []
    prov = ctx.provenance("03_foil_cloud", inputs=inputs, method=sp.method)
    files = {"surface": fl.save_surface(ctx.data / "foil_surface.npz", grid, provenance=prov),
             "cloud": write_table(ctx.data / "03_cloud.parquet", cloud, provenance=prov)}
    area = np.asarray(grid["area_mm2"]).reshape(grid["grid_shape"])
    interior = area[1:-1, 1:-1] if min(area.shape) > 2 else area
    summary = FoilSummary(
        condition=p.condition.name, source=p.source, n_frames=n_frames,
        n_frames_without_dots=int(n_without),
        n_frames_without_dots_per_camera={c: int(det[c].attrs["n_frames_without_dots"])
                                          for c in CAMS},
        n_dots={c: int(len(det[c])) for c in CAMS}, n_matches=int(len(matches)),
        matching=reports,
        matching_tolerances_px={"epipolar": fp.matching.epipolar_tol_px,
                                "homography": fp.matching.homography_tol_px,
                                "refine_homography": fp.matching.refine_homography},
        mismatch_rate=reports[list(reports)[-1]].get("mismatch_rate"),
        n_rejected_reprojection=int((~ok_reproj).sum()),
        n_rejected_outliers=int(len(sel) - inl.sum()), n_points_fitted=int(inl.sum()),
        residual_rms_mm=float(np.sqrt(np.mean(inl_res ** 2))),
        residual_mad_sigma_mm=float(1.4826 * np.median(np.abs(inl_res - np.median(inl_res)))),
        surface_rms_mm=surface_rms,
        surface_rms_reference="truth" if truth is not None else "fitted surface (residuals)",
        pose_calibrated_frame=pose.to_dict(), min_area_element_mm2=float(interior.min()),
        min_area_element_edge_mm2=float(area.min()), total_area_mm2=float(area.sum()),
        grid_shape=list(grid["grid_shape"]), method=sp.method,
        x_c_range=[float(np.min(grid["x_c"])), float(np.max(grid["x_c"]))],
        pose_error=None if truth_out is None else truth_out["pose_error"],
        twin_truth=None if truth_out is None else score.foil_truth_summary(truth_out))
    files["summary"] = write_json(ctx.data / "03_summary.json", summary.to_dict(),
                                  provenance=prov)
    return FoilRun(summary, det, matches, cloud, pose, grid, reports, homs, calibration,
                   dewarp, sources, truth_out, files)


# --------------------------------------------------------------------------------------------
# Notebook helpers
# --------------------------------------------------------------------------------------------

def summary_table(result: FoilRun, *, digits: int = 3) -> pd.DataFrame:
    """One row per matching pass: what each constraint removed."""
    rows = []
    for name, r in result.reports.items():
        rows.append({"pass": name, "candidates": r["n_candidates"],
                     "removed_epipolar": r["removed_epipolar"],
                     "removed_homography": r["removed_homography"],
                     "removed_one_to_one": r["removed_one_to_one"], "matches": r["n_matches"],
                     "fallback_frames": r["n_frames_fallback"],
                     "mismatch_rate_pct": (100 * r["mismatch_rate"]
                                           if r.get("mismatch_rate") is not None else np.nan)})
    return pd.DataFrame(rows).set_index("pass").round(digits)


def pose_table(result: FoilRun, *, digits: int = 3) -> pd.DataFrame:
    """Recovered pose (registered to the tunnel frame) against the twin's true pose."""
    if result.truth is None:
        p = result.pose
        return pd.DataFrame({"calibrated frame": np.r_[p.offset_mm, p.angles_deg]},
                            index=["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"]).round(digits)
    tp, fp_ = result.truth["pose_true"], result.truth["pose_tunnel"]
    a = np.r_[tp.offset_mm, tp.angles_deg]
    b = np.r_[fp_.offset_mm, fp_.angles_deg]
    return pd.DataFrame({"true": a, "recovered": b, "error": b - a},
                        index=["x_mm", "y_mm (unobservable)", "z_mm", "rx_deg", "ry_deg",
                               "rz_deg"]).round(digits)


def check_facts(result: FoilRun) -> dict:
    """Facts for nbval: counts and tolerance booleans that do not depend on last digits."""
    s = result.summary
    facts = {"n_frames": s.n_frames, "method": s.method, "grid_shape": s.grid_shape,
             "passes": list(result.reports),
             "has_frames_without_dots": s.n_frames_without_dots > 0,
             "residual_rms_below_0.3mm": s.residual_rms_mm < 0.3,
             "area_elements_positive": s.min_area_element_edge_mm2 > 0}
    if s.pose_error is not None:
        facts["mismatch_rate_below_5pct"] = s.mismatch_rate < 0.05
        facts["surface_rms_below_0.2mm"] = s.surface_rms_mm < 0.2
        facts["pose_offset_error_below_0.3mm"] = s.pose_error["offset_mm"] < 0.3
        facts["pose_angle_error_below_0.25deg"] = s.pose_error["angle_deg"] < 0.25
    return facts


def _ideal_to_vacuum(u, camera, H):
    """Ideal (undistorted) pixels -> raw pixels of the vacuum image (for drawing on frames)."""
    n = (np.column_stack([u, np.ones(len(u))]) @ np.linalg.inv(camera.K).T)[:, :2]
    return apply_homography(distort_normalized(n, camera), H)


def matching_example(result: FoilRun, *, frame: int | None = None, dot: int = 0) -> dict:
    """One frame's matching, in raw vacuum-image pixels, for the §3.4 figure.

    Chooses (unless given) the frame with the most dots in camera 2 among those with at least
    three dots in both cameras. For dot ``dot`` of camera 1: its epipolar line in camera 2
    (sampled, distorted and warped into the vacuum image), its homography prediction, the
    camera-2 candidates within the epipolar tolerance and the chosen match.
    """
    d1, d2 = result.detections["cam1"], result.detections["cam2"]
    if frame is None:
        c1 = d1.frame.value_counts()
        c2 = d2.frame.value_counts()
        both = pd.concat([c1, c2], axis=1, keys=["a", "b"]).dropna()
        both = both[(both.a >= 3) & (both.b >= 3)]
        frame = int(both.sort_values(["b", "a"], ascending=False).index[0]) if len(both) \
            else int(result.matches.frame.iloc[0])
    a = np.nonzero(d1.frame.to_numpy() == frame)[0]
    b = np.nonzero(d2.frame.to_numpy() == frame)[0]
    i = a[min(dot, len(a) - 1)]
    cal = result.calibration
    H, H12 = _check_dewarp(result.dewarp)
    Hm = result.homographies[list(result.homographies)[-1]]
    F = fundamental_matrix(cal.cam1, cal.cam2)
    u1 = d1.loc[i, ["xu_px", "yu_px"]].to_numpy(float)
    line = F @ np.r_[u1, 1.0]
    w, h = cal.cam2.image_size
    # sample the ideal line across the image (parametrically: it may be near vertical), then
    # distort and warp it; keep the part inside the frame
    nrm = np.hypot(line[0], line[1])
    centre = np.array([w / 2, h / 2])
    foot = centre - (line[:2] @ centre + line[2]) / nrm ** 2 * line[:2]
    direc = np.array([-line[1], line[0]]) / nrm
    sgrid = np.linspace(-0.6, 0.6, 400) * np.hypot(w, h)
    curve = _ideal_to_vacuum(foot + sgrid[:, None] * direc, cal.cam2, H["cam2"])
    inside = ((curve[:, 0] >= 0) & (curve[:, 0] <= w - 1) & (curve[:, 1] >= 0)
              & (curve[:, 1] <= h - 1))
    curve = curve[inside]
    pred = _ideal_to_vacuum(apply_homography(u1[None], Hm), cal.cam2, H["cam2"])[0]
    u2 = d2.loc[b, ["xu_px", "yu_px"]].to_numpy(float)
    h2 = np.column_stack([u2, np.ones(len(u2))])
    epi = np.abs(h2 @ line) / np.hypot(line[0], line[1])
    m = result.matches
    chosen = m[(m.frame == frame) & (m.i1 == i)].i2.to_numpy(int)
    return {"frame": frame, "image1": result.sources["cam1"][frame],
            "image2": result.sources["cam2"][frame],
            "dot1_px": d1.loc[i, ["x_px", "y_px"]].to_numpy(float),
            "dots1_px": d1.loc[a, ["x_px", "y_px"]].to_numpy(float),
            "dots2_px": d2.loc[b, ["x_px", "y_px"]].to_numpy(float),
            "epipolar_px": curve, "epipolar_distance_px": epi,
            "homography_px": pred,
            "transfer_px": np.linalg.norm(u2 - apply_homography(u1[None], Hm), axis=1),
            "epipolar_tol_px": result.summary.matching_tolerances_px["epipolar"],
            "homography_tol_px": result.summary.matching_tolerances_px["homography"],
            "chosen": (d2.loc[chosen[0], ["x_px", "y_px"]].to_numpy(float) if len(chosen)
                       else None)}
