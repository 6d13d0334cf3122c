"""Scoring against the twin's truth: the only module outside the renderers that reads it.

Stages hand their measurements (arrays and DataFrames) and the twin's truth folder to the
functions here, and get back plain dicts of errors for the summary's ``twin_truth`` entry. A
run on a researcher's own files never calls this module.

One section per stage, in chain order.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

# no __all__: every function without a leading underscore is public (keeps the sections apart)

# --- 01 calibration ---------------------------------------------------------------------------

def calibration_truth(calib, *, twin_dir, inner_corners, square_mm: float, test_pairs, px1,
                      px2) -> dict:
    """The delivered calibration against the twin's truth (``01_summary.json: twin_truth``).

    ``focal_length_pct`` and ``baseline_mm`` compare the calibrated pinhole with the true lens
    and camera centres; with refraction on, the calibrated camera is the *virtual* camera that
    the window makes (longer focal length, shifted centre, §3.1 and Fig. 3), so those two
    numbers are for information and ``corner_3d_rms_mm`` is the measure of accuracy: the RMS
    distance of the triangulated held-out corners to their true positions after one rigid
    registration (:func:`cavilib.foil.register_rigid`).

    Parameters
    ----------
    calib : StereoCalibration
    twin_dir : path
        The twin's folder (``calibration/truth.json`` and ``truth.npz`` inside).
    inner_corners : (int, int)
    square_mm : float
        Board square [mm].
    test_pairs : sequence of int
        Index of each held-out pair in the twin's test set.
    px1, px2 : list of (N, 2) ndarray
        The held-out pairs' detected corners [px].
    """
    from ..foil import register_rigid
    from ..io import read_json
    from ..optics import Camera, camera_center, triangulate
    from .pattern import BoardPose, board_corners_mm, pose_to_world
    truth = read_json(Path(twin_dir) / "calibration" / "truth.json")
    c1, c2 = Camera.from_dict(truth["rig"]["cam1"]), Camera.from_dict(truth["rig"]["cam2"])
    f_true = np.array([c1.K[0, 0], c1.K[1, 1], c2.K[0, 0], c2.K[1, 1]])
    f_cal = np.array([calib.cam1.K[0, 0], calib.cam1.K[1, 1], calib.cam2.K[0, 0],
                      calib.cam2.K[1, 1]])
    base_true = float(np.linalg.norm(camera_center(c2) - camera_center(c1)))
    npz = np.load(Path(twin_dir) / "calibration" / "truth.npz")
    n_cal = truth["sets"]["calib"]
    obj = board_corners_mm(inner_corners, square_mm)
    tri, true_pts = [], []
    for k, idx in enumerate(test_pairs):
        pose = BoardPose(npz["pose_origin_mm"][n_cal + idx], npz["pose_R"][n_cal + idx])
        pts = pose_to_world(pose, obj)
        # the detector's corner labels may be the board's flipped or reversed order: pair each
        # detected corner with the true corner it images
        true_px = npz["test_cam1_corners_px"][idx]
        nearest = np.argmin(((px1[k][:, None, :] - true_px[None]) ** 2).sum(-1), axis=1)
        true_pts.append(pts[nearest])
        tri.append(triangulate(px1[k], px2[k], calib.cam1, calib.cam2))
    rms = float("nan")
    if tri:
        a, b = np.vstack(tri), np.vstack(true_pts)
        R, _, _ = register_rigid(a, b)
        # about the centroids (the digits of the summaries before the one Kabsch)
        rms = float(np.sqrt(np.mean(np.sum(((a - a.mean(0)) @ R.T + b.mean(0) - b) ** 2,
                                           axis=1))))
    return {"refraction": truth["rig"]["window"] is not None,
            "focal_length_pct": float(np.mean(100 * (f_cal - f_true) / f_true)),
            "baseline_mm": calib.baseline_mm - base_true,
            "baseline_true_mm": base_true,
            "corner_3d_rms_mm": rms}


# --- 02 dewarp --------------------------------------------------------------------------------

def _nearest(det, true):
    idx = np.argmin(((det[:, None, :] - true[None]) ** 2).sum(-1), axis=1)
    return true[idx]


def dewarp_truth(truth_npz, *, H: dict, test_vacuum_corners: dict, calib, inner_corners,
                 square_mm: float) -> dict:
    """Stage 02 against the twin's truth (``02_summary.json: twin_truth``).

    What the homography can represent (its residuals on the true corners), the corner
    detection error, and the Table 3 rows on noise-free corners (the vacuum's own effect on the
    3-D error).

    Parameters
    ----------
    truth_npz : path
        The twin's dewarp truth (true corners of the test and stereo pairs).
    H : {"cam1", "cam2"}
        The fitted homographies, m = H m'.
    test_vacuum_corners : {"cam1", "cam2"}
        Detected vacuum corners of the test pairs, list of (N, 2) per camera [px].
    calib : StereoCalibration or None
        Stage 01's calibration (None: no Table 3 rows).
    inner_corners : (int, int)
    square_mm : float
    """
    from ..dewarp import homography_residuals, reprojection_check
    z = np.load(truth_npz)
    out = {"per_camera": {}}
    for c in ("cam1", "cam2"):
        ta, tv = z[f"test_atm_{c}_corners_px"], z[f"test_vacuum_{c}_corners_px"]
        model = homography_residuals(ta.reshape(-1, 2), tv.reshape(-1, 2), H[c])
        det = np.concatenate([np.linalg.norm(d - _nearest(d, t), axis=1)
                              for d, t in zip(test_vacuum_corners[c], tv)])
        out["per_camera"][c] = {
            "true_displacement_px": {"mean": model.mean_before_px, "max": model.max_before_px},
            "homography_model_error_px": {"mean": model.mean_after_px,
                                          "max": model.max_after_px},
            "detection_error_px": {"mean": float(det.mean()), "max": float(det.max())}}
    if calib is not None:
        st, _ = reprojection_check(calib, H, list(z["stereo_vacuum_cam1_corners_px"]),
                                   list(z["stereo_vacuum_cam2_corners_px"]),
                                   inner_corners=inner_corners, square_mm=square_mm)
        out["reprojection_true_corners"] = st
    return out


# --- 03 foil ----------------------------------------------------------------------------------

#: a detected laser dot is the visible true spot nearest to it within this distance [px]
DOT_MATCH_PX = 3.0


def label_dots(detections: pd.DataFrame, truth: pd.DataFrame, *, camera: int) -> pd.DataFrame:
    """The detections of one camera with the true spot each images (twin only).

    Adds ``truth_id`` (nearest visible true spot of the same frame within :data:`DOT_MATCH_PX`,
    -1 for none, a glint's negative id) and ``truth_kind`` (``"dot"``, ``"glint"``, ``"none"``).
    ``camera`` is 0 or 1; ``truth`` the twin's laser truth table (``visible_cam<k>``,
    ``x<k>_px``, ``y<k>_px``, ``frame``, ``dot_id``, ``kind``).
    """
    k = int(camera)
    df = detections
    vis = truth[truth[f"visible_cam{k + 1}"].to_numpy()]
    tx, ty = vis[f"x{k + 1}_px"].to_numpy(), vis[f"y{k + 1}_px"].to_numpy()
    tf = vis["frame"].to_numpy()
    ids = np.full(len(df), -1, int)
    kinds = np.full(len(df), "none", object)
    if len(df) and len(vis):
        from scipy.spatial import cKDTree
        # frame as a far-apart third coordinate: one KD query for all frames
        tree = cKDTree(np.column_stack([tx, ty, tf * 1e4]))
        d, j = tree.query(np.column_stack([df.x_px, df.y_px, df.frame.to_numpy() * 1e4]),
                          distance_upper_bound=DOT_MATCH_PX)
        ok = np.isfinite(d)
        ids[ok] = vis["dot_id"].to_numpy()[j[ok]]
        kinds[ok] = vis["kind"].to_numpy()[j[ok]]
    return df.assign(truth_id=ids, truth_kind=kinds)


def dot_mismatch_rate(matches: pd.DataFrame, detections1: pd.DataFrame,
                      detections2: pd.DataFrame) -> float:
    """Share of the dot matches (``i1``, ``i2`` rows) whose two detections image different
    true spots (or a glint / nothing): :func:`cavilib.matching.mismatch_rate` on the
    ``truth_id`` of :func:`label_dots`."""
    from ..matching import mismatch_rate
    return mismatch_rate(matches[["i1", "i2"]].to_numpy(int), detections1["truth_id"].to_numpy(),
                         detections2["truth_id"].to_numpy())


def foil_truth(cloud: pd.DataFrame, truth: pd.DataFrame, *, true_pose, pose, grid: dict, t: float,
               chord_mm: float) -> dict:
    """The fitted foil against the twin's truth (``03_summary.json: twin_truth, pose_error``).

    The calibrated frame is not the tunnel frame: one rigid fit of the triangulated inlier
    dots to their true positions registers it (:func:`cavilib.foil.register_rigid`), then the
    fitted surface is compared with the true one (``surface_rms_mm``) and the fitted pose with
    the true pose (``pose_error``).

    Returns
    -------
    dict with ``surface_rms_mm``, ``pose_error``, ``dot_3d_rms_mm``, ``n_registration_points``,
    ``matched_kinds``, ``inlier_kinds`` and (not for the summary) ``R``, ``t``,
    ``pose_tunnel``, ``pose_true``.
    """
    from .. import foil as fl
    dots = truth[truth["kind"] == "dot"]
    key = dict(zip(zip(dots.frame, dots.dot_id), zip(dots.x_mm, dots.y_mm, dots.z_mm)))
    good = cloud[cloud.inlier & (cloud.truth_kind == "dot")]
    true_xyz = np.array([key[(f, i)] for f, i in zip(good.frame, good.truth_id)])
    meas = good[["x_mm", "y_mm", "z_mm"]].to_numpy()
    R, tr, rms = fl.register_rigid(meas, true_xyz)
    pts_t = grid["points_mm"] @ R.T + tr
    pose_t = fl.FoilPose.from_matrix(fl.nearest_rotation(R @ pose.matrix),
                                     R @ pose.offset_mm + tr)
    kinds = cloud.truth_kind.value_counts().to_dict()
    kept = cloud[cloud.inlier].truth_kind.value_counts().to_dict()
    return {"surface_rms_mm": fl.surface_rms_to_truth(pts_t, true_pose, t=t, chord_mm=chord_mm),
            "pose_error": fl.pose_error(pose_t, true_pose),
            "dot_3d_rms_mm": rms, "n_registration_points": int(len(good)),
            "matched_kinds": {str(k): int(v) for k, v in kinds.items()},
            "inlier_kinds": {str(k): int(v) for k, v in kept.items()},
            "R": R, "t": tr, "pose_tunnel": pose_t, "pose_true": true_pose}


def foil_truth_summary(truth_out: dict) -> dict:
    """The ``twin_truth`` entry of ``03_summary.json`` from :func:`foil_truth`."""
    out = {k: v for k, v in truth_out.items()
           if k not in ("pose_error", "R", "t", "pose_tunnel", "pose_true")}
    out["pose_true"] = truth_out["pose_true"].to_dict()
    out["pose_fitted_tunnel"] = truth_out["pose_tunnel"].to_dict()
    return out


# --- 04 cavities ------------------------------------------------------------------------------

#: image area [px] from which the classical segmenter's edge is unbiased (radius ~4 px)
RESOLVED_PX = 50


def segmentation_iou(labels, truth_labels) -> float:
    """Intersection over union of the segmented pixels (labels > 0) and the true ones (!= 0);
    1.0 when both are empty."""
    a, b = np.asarray(labels) > 0, np.asarray(truth_labels) != 0
    u = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / u) if u else 1.0


def cavity_frame_truth(cavities: pd.DataFrame, point_cavity, labels, truth_labels, *, world,
                       time_s: float, surface_sy, domain, area_mm2) -> dict:
    """One stereo frame's cavities against the twin's truth (stage 04, per frame).

    Parameters
    ----------
    cavities : DataFrame
        The frame's measured cavities (``cavity`` = index of the point-cavity index).
    point_cavity : (N,) int ndarray
        Measured cavity of each surface point (-1 none).
    labels, truth_labels : (label image 1, label image 2)
        The kept objects and the true labels of each corrected view.
    world : the twin's bubble world; ``time_s`` the frame's time [s].
    surface_sy : ((N,) s [mm], (N,) y [mm])
        True surface coordinates of the surface points.
    domain : (s0, s1, y0, y1)
        The measurable region [mm]; a true cavity within 0.5 mm of its border is incomplete.
    area_mm2 : (N,) ndarray
        Area elements [mm²].

    Returns
    -------
    dict ``cavities`` (copy with ``matched``, ``true_cavity``, ``true_area_mm2``,
    ``true_kind``, ``true_complete`` filled for the mutual best overlaps), ``iou`` [cam1,
    cam2], ``true_member`` ((N,) bool), ``n_true``.
    """
    from .bubbles import footprint_index_sy, true_cavities
    iou = [segmentation_iou(lab, tr) for lab, tr in zip(labels, truth_labels)]
    s, y = surface_sy
    kpt = np.asarray(point_cavity, np.int64)
    fp = footprint_index_sy(world, time_s, s, y)
    true_member = fp >= 0
    groups, b2c = true_cavities(world, time_s)
    cav = cavities.copy()
    if len(cav) and len(groups):
        lut = np.full(int(world.bubbles["bubble_id"].max()) + 2, -1, np.int64)
        for b, c in b2c.items():
            lut[b] = c
        tc = np.where(fp >= 0, lut[np.maximum(fp, 0)], -1)
        sel = (kpt >= 0) & (tc >= 0)
        w = np.asarray(area_mm2, float)[sel]
        code = kpt[sel] * (len(groups) + 1) + tc[sel]
        uc, inv = np.unique(code, return_inverse=True)
        ov = np.bincount(inv, weights=w)
        mk, mt = uc // (len(groups) + 1), uc % (len(groups) + 1)
        # mutual best overlap: each measured cavity to one true cavity and back
        ov_df = pd.DataFrame({"k": mk, "t": mt, "ov": ov})
        best_k = ov_df.loc[ov_df.groupby("k")["ov"].idxmax()]
        best_t = ov_df.loc[ov_df.groupby("t")["ov"].idxmax()]
        mutual = best_k.merge(best_t, on=["k", "t", "ov"])
        s0, s1, y0, y1 = domain
        g = groups.set_index("true_cavity")
        rows = cav.index[cav["cavity"].isin(mutual["k"])]
        kmap = dict(zip(mutual["k"], mutual["t"]))
        for r in rows:                       # a few dozen cavities
            tcv = kmap[int(cav.at[r, "cavity"])]
            gr = g.loc[tcv]
            cav.at[r, "matched"] = True
            cav.at[r, "true_cavity"] = int(tcv)
            cav.at[r, "true_area_mm2"] = float(gr["area_mm2"])
            cav.at[r, "true_kind"] = str(gr["kind"])
            cav.at[r, "true_complete"] = bool(gr["s0_mm"] > s0 + 0.5 and gr["s1_mm"] < s1 - 0.5
                                              and gr["y0_mm"] > y0 + 0.5 and gr["y1_mm"] < y1 - 0.5)
    return {"cavities": cav, "iou": iou, "true_member": true_member, "n_true": int(len(groups))}


def cavity_truth_summary(cavities: pd.DataFrame, ious, occupancy_true, *, single,
                         min_area_mm2: float, x_c, bins,
                         extent_min_fraction: float | None = None) -> dict:
    """Stage 04 against the twin's truth (``04_summary.json: twin_truth``).

    Parameters
    ----------
    cavities : DataFrame
        Every measured cavity with the truth columns of :func:`cavity_frame_truth`.
    ious : list of float
        Per-frame, per-camera segmentation IoUs.
    occupancy_true : stats.Occupancy or None
        The true footprints' streaming occupancy.
    single : (M,) bool Series
        Rows of the per-cavity statistics (single cavities not cut by the image).
    min_area_mm2 : float
        Smallest true area compared [mm²].
    x_c : (N,) ndarray
        Chord fraction of each surface point (for the true collapse region).
    bins : ndarray
        Chordwise bin edges [-].
    extent_min_fraction : float, optional
        The run's extent rule (``cavities.extent_min_fraction``) [-]: with it and a true
        occupancy, the truth's extent ``extent_x_c_true`` by the same rule.

    Returns
    -------
    dict ``area_error`` (median |%|, bias, by kind, by size, resolved), ``segmentation_iou``,
    ``matched_fraction``, ``n_unmatched_cavities`` and, with a true occupancy, ``ica_tca_true``,
    ``total_cavitation_area_true_mm2``, ``collapse_region_true`` (and ``extent_x_c_true``).
    """
    from .. import stats
    from ..errors import InputError
    cavs = cavities
    sel = (cavs["matched"] & cavs["true_complete"] & (cavs["true_area_mm2"] > min_area_mm2)
           & single if len(cavs) else pd.Series(dtype=bool))
    err = (100.0 * (cavs.loc[sel, "area_mm2"] - cavs.loc[sel, "true_area_mm2"])
           / cavs.loc[sel, "true_area_mm2"]) if len(cavs) else pd.Series(dtype=float)
    is_single = cavs.loc[sel, "true_kind"] == "single" if len(cavs) else pd.Series(dtype=bool)
    area_error = {"n": int(sel.sum()),
                  "median_abs_pct": float(np.median(np.abs(err))) if len(err) else None,
                  "bias_pct": float(np.median(err)) if len(err) else None,
                  "mean_pct": float(np.mean(err)) if len(err) else None,
                  "p90_abs_pct": float(np.quantile(np.abs(err), 0.9)) if len(err) else None,
                  "min_area_mm2": min_area_mm2}
    # isolated bubbles vs true agglomerates (touching / overlapping footprints, the sheet):
    # the latter include merged neighbours, which inflate the distribution (paper §4.1.1)
    for tag, m in (("single", is_single), ("merged", ~is_single)):
        e = err[m] if len(err) else err
        area_error[f"n_{tag}"] = int(len(e))
        area_error[f"median_abs_pct_{tag}"] = float(np.median(np.abs(e))) if len(e) else None
        area_error[f"bias_pct_{tag}"] = float(np.median(e)) if len(e) else None
        area_error[f"p90_abs_pct_{tag}"] = float(np.quantile(np.abs(e), 0.9)) if len(e) else None
    # the segmenter's resolution limit: a front-lit bubble of radius < ~4 px has a bright rim
    # thinner than the blur, whose half-contrast edge lies outside the footprint (+12 % area at
    # r = 2.7 px, +4 % at 3.5 px, < 1 % from 4.5 px for one view of a synthetic disk); the error
    # by size and over the cavities of >= RESOLVED_PX px in both views show it
    if len(err):
        px_min = np.minimum(cavs.loc[sel, "area1_px"], cavs.loc[sel, "area2_px"]).to_numpy(float)
        res = px_min >= RESOLVED_PX
        area_error["resolved_px"] = RESOLVED_PX
        area_error["n_resolved"] = int(res.sum())
        area_error["bias_pct_resolved"] = float(np.median(err[res])) if res.any() else None
        area_error["median_abs_pct_resolved"] = (float(np.median(np.abs(err[res])))
                                                 if res.any() else None)
        edges = [min_area_mm2, 2.0, 5.0, 10.0, 30.0, np.inf]
        cls = pd.cut(cavs.loc[sel, "true_area_mm2"], edges)
        tab = pd.DataFrame({"err": err.to_numpy(), "px": px_min, "cls": cls.to_numpy()})
        g = tab.groupby("cls", observed=True)
        area_error["by_size"] = [{"true_area_mm2": [float(iv.left), float(iv.right)],
                                  "n": int(len(d)), "bias_pct": float(np.median(d["err"])),
                                  "median_abs_pct": float(np.median(np.abs(d["err"]))),
                                  "median_image_px": float(np.median(d["px"]))}
                                 for iv, d in g]
    n_meas = int(len(cavs))
    ious = list(ious)
    out = {"area_error": area_error,
           "segmentation_iou": float(np.median(ious)) if ious else None,
           "matched_fraction": float(cavs["matched"].mean()) if n_meas else None,
           "n_unmatched_cavities": int((~cavs["matched"]).sum()) if n_meas else 0}
    if occupancy_true is not None and occupancy_true.total_mm2 > 0:
        out["ica_tca_true"] = stats.ica_tca(occupancy_true)
        out["total_cavitation_area_true_mm2"] = occupancy_true.total_mm2
        try:
            ct = stats.collapse_region(distribution=stats.occupancy_profile(
                occupancy_true, x_c, bins=bins), value_column="occupancy")
        except InputError:
            ct = None
        out["collapse_region_true"] = None if ct is None else [float(ct[0]), float(ct[1])]
        if extent_min_fraction is not None and occupancy_true.n_frames \
                and int(occupancy_true.count.max()) > 0:
            out["extent_x_c_true"] = [float(v) for v in stats.occupancy_extent(
                occupancy_true.count, x_c, n_frames=occupancy_true.n_frames,
                min_fraction=extent_min_fraction)]
    return out


# --- 05 bubbles -------------------------------------------------------------------------------
# Stage 05 (time-resolved single bubbles): tracking against the true identities, the features
# against the true visible lives, the fast-stereo scale against the true areas.
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from dataclasses import dataclass  # noqa: E402

from ..features import FEATURE_COLUMNS, bubble_features  # noqa: E402
from ..summary import Summary  # noqa: E402
from ..tracking import tracking_scores  # noqa: E402


@dataclass
class BubbleScores(Summary):
    """Stage 05 against the twin's truth (:func:`bubble_scores`): tracking
    scores per population {completeness, purity, id_switches, id_switch_pct, ...}, feature errors
    [%] against the true visible lives, the detection limit [px]."""

    tracking: dict | None
    tracking_isolated_2px: dict | None
    tracking_single: dict | None
    tracking_all: dict | None
    n_isolated_true: int
    feature_error: dict
    feature_error_bias: dict
    feature_error_n: dict
    feature_error_median_pct: float
    rebound_agreement: float
    detection_limit_px: float
    detection_curve: dict
    true_life_definition: str
    single_truth_isolated_share: float
    n_true_bubbles_observable: int
    n_true_single: int | None


def bubble_truth_ids(rows: pd.DataFrame, truth: pd.DataFrame, *, gate_px: float = 4.0) -> np.ndarray:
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


def isolated_bubbles(truth: pd.DataFrame, *, margin_px: float = 2.0) -> np.ndarray:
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


def bubble_scores(tracks, features, truth, *, closing_px: float, min_area_px: float,
                  feature_options: dict) -> tuple[BubbleScores, pd.DataFrame, pd.DataFrame]:
    """Tracking scores against the true identities and feature errors against the true paths.

    Populations: ``tracking`` scores the true bubbles that never touch another in the segmented
    image (:func:`isolated_bubbles` with a margin of the gap the segmenter bridges,
    ``2 x closing_px + 1`` px), ``tracking_isolated_2px`` the same with a 2 px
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

    Parameters
    ----------
    tracks : DataFrame
        Stage 05's calibrated tracks (``bubble``, ``frame``, ``kind``, ``interpolated``,
        ``x_px``, ``y_px``, ``area_px``).
    features : DataFrame
        The single bubbles' features (index ``bubble``, :func:`cavilib.features.bubble_features`).
    truth : DataFrame
        The fast twin's truth table (one row per true bubble and frame).
    closing_px : float
        The segmenter's closing radius [px] (``bubbles.segment.closing_px``).
    min_area_px : float
        The segmenter's smallest region [px] (``bubbles.segment.min_area_px``).
    feature_options : dict
        ``chord_mm``, ``min_samples``, ``smooth``, ``rebound_prominence``,
        ``max_rel_area_rate_1_s`` of the measured features.

    Returns
    -------
    scores : BubbleScores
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
    tr.loc[real, "truth_id"] = bubble_truth_ids(tr[real], truth)
    margin = 2.0 * float(closing_px) + 1.0
    rr = tr[real]

    def _score(rows, population):
        if not len(rows) or not (rows["truth_id"] >= 0).any():
            return None
        sc = tracking_scores(rows, "truth_id")
        return {**sc.as_dict(), "id_switch_pct": 100.0 * sc.id_switches / max(sc.n_tracks, 1),
                "population": population}

    iso = isolated_bubbles(truth, margin_px=margin)
    iso2 = isolated_bubbles(truth, margin_px=2.0)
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
                                        min_area_px=float(min_area_px))
    fopts = dict(id_column="bubble_id", t_column="t_s", area_column="area_mm2",
                 pos_columns=["x_mm", "y_mm"], **feature_options)
    obs = truth[(truth["area_px"] >= limit) & truth["in_image"].astype(bool)]
    true_f = bubble_features(obs, **fopts)
    # dominant true bubble of each single track
    rs = single[single["truth_id"] >= 0]
    dom = rs.groupby("bubble")["truth_id"].agg(lambda s: s.value_counts().index[0])
    share = rs.groupby("bubble")["truth_id"].agg(lambda s: s.value_counts().iloc[0] / len(s))
    comp = features.join(dom.rename("truth_id"), how="inner")
    comp = comp.join(share.rename("truth_share"))
    comp = comp[comp["truth_id"].isin(true_f.index)]
    tf = true_f.loc[comp["truth_id"].to_numpy()]
    err, bias, n_err = {}, {}, {}
    for c in FEATURE_COLUMNS:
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
    return BubbleScores(**scores), true_f, comp


def scale_truth_errors(tracks, truth, position, *, closing_px: float,
                       min_area_px: float) -> tuple[dict, dict]:
    """The fast-stereo scale and position fits against the twin's truth.

    The effective true ratio of this segmenter is the true area [mm2] over the detected area
    [px] of the detections of true single bubbles that never come within the segmenter's
    bridging gap (``2 x closing_px + 1`` px) of another and whose true footprint is at least
    ``4 x min_area_px``.

    Parameters
    ----------
    tracks : DataFrame
        Calibrated tracks (``frame``, ``interpolated``, ``x_px``, ``y_px``, ``area_px``,
        ``area_mm2``).
    truth : DataFrame
        The fast twin's truth (``frame``, ``bubble_id``, ``visible``, ``kind``, ``x_px``,
        ``y_px``, ``area_px``, ``area_mm2``, ``x_c``).
    position : cavilib.fastscale.PositionFit
        The position fit.
    closing_px, min_area_px : float
        The segmenter's closing radius [px] and smallest region [px].

    Returns
    -------
    scale : dict
        ``truth_median_error_pct`` (calibrated against true area, median signed [%]),
        ``truth_ratio_mm2_px`` [mm2/px], ``segmentation_area_bias_pct`` (detected against
        true pixel area [%]), ``area_mm2_median_error_pct`` (median absolute [%]).
    position : dict
        ``truth_rms_x_c``: rms of the fitted x/c at the true single bubbles' centroids [-].
    """
    real = tracks[~tracks["interpolated"].to_numpy(bool)]
    tid = bubble_truth_ids(real, truth)
    tt = truth.set_index(["frame", "bubble_id"])
    key = pd.MultiIndex.from_arrays([real["frame"].to_numpy(), tid])
    ok = (tid >= 0) & key.isin(tt.index)
    m = tt.loc[key[ok]]
    iso = np.isin(tid[ok], isolated_bubbles(truth, margin_px=2.0 * closing_px + 1.0)) \
        & (m["kind"].to_numpy() == "single") \
        & (m["area_px"].to_numpy(float) >= 4 * min_area_px)
    r_ok = real[ok][iso]
    a_true = m["area_mm2"].to_numpy(float)[iso]
    a_cal = r_ok["area_mm2"].to_numpy(float)
    scale = {
        "truth_median_error_pct": float(np.median(100 * (a_cal / a_true - 1))),
        "truth_ratio_mm2_px": float(np.median(a_true / r_ok["area_px"].to_numpy(float))),
        "segmentation_area_bias_pct": float(np.median(
            100 * (r_ok["area_px"].to_numpy(float) / m["area_px"].to_numpy(float)[iso] - 1))),
        "area_mm2_median_error_pct": float(np.median(100 * np.abs(a_cal / a_true - 1)))}
    t = truth[truth["visible"].astype(bool) & (truth["kind"] == "single")]
    pt = position(t["x_px"].to_numpy(float), t["y_px"].to_numpy(float))
    pos = {"truth_rms_x_c": float(np.sqrt(np.mean((pt["x_c"] - t["x_c"].to_numpy(float)) ** 2)))}
    return scale, pos


def true_life(comparison, truth, bubble: int):
    """The true area history of the bubble a track follows (visible rows, by time), or None.

    ``comparison``: :func:`bubble_scores`' per-track table (``truth_id``), or None.
    """
    if comparison is None or truth is None or bubble not in comparison.index:
        return None
    tid = int(comparison.loc[bubble, "truth_id"])
    return truth[(truth["bubble_id"] == tid) & truth["in_image"]].sort_values("t_s")


def matched_true_features(comparison):
    """True features (Table 4 columns) of the bubbles the single tracks follow, or None."""
    if comparison is None:
        return None
    return pd.DataFrame({k: comparison[f"true_{k}"] for k in FEATURE_COLUMNS})


def pure_single_tracks(comparison, truth, *, max_area_error: float = 0.15) -> pd.Index:
    """The single tracks that follow one truly single, isolated bubble (a showcase for Figs. 8
    and 14).

    A track qualifies when it follows one true bubble throughout (``truth_share >= 0.95``),
    that bubble never touches another footprint in the image (:func:`isolated_bubbles`, 2 px),
    is of the twin's ``single`` kind, and the measured maximum is within ``max_area_error`` of
    its own true maximum.

    Returns
    -------
    pandas.Index of track ids (empty without truth).
    """
    if comparison is None or truth is None or not len(comparison):
        return pd.Index([])
    iso = isolated_bubbles(truth, margin_px=2.0)
    ok = (comparison["truth_share"] >= 0.95) & comparison["truth_id"].isin(iso)
    if "true_max_area_mm2" in comparison:
        ok &= (np.abs(comparison["max_area_mm2"] / comparison["true_max_area_mm2"] - 1)
               <= max_area_error)
    if "kind" in truth:
        single_ids = truth.loc[truth["kind"] == "single", "bubble_id"].unique()
        ok &= comparison["truth_id"].isin(single_ids)
    return comparison.index[ok.to_numpy(bool)]



# --- 06 rp_compare ----------------------------------------------------------------------------
#: a true bubble rebounds (at most once) when its life goes on this long after its collapse [s]
RP_TRUE_REBOUND_S = 2.5e-4


def _rp_true_rebounds(bubbles, truth_ids):
    """The twin's rebound count (0 or 1) of the bubbles ``truth_ids`` of a bubble table."""
    import numpy as np

    bi = bubbles.set_index("bubble_id")
    after = (bi["t_end_s"] - bi["t_collapse_s"]).loc[truth_ids].to_numpy(float)
    return np.where(np.isfinite(after) & (after > RP_TRUE_REBOUND_S), 1, 0)


def rp_truth(params, twin_dir=None, data_dir=None) -> dict:
    """The twin's true R0 of its single bubbles (``cavilib.synth.bubbles.bubble_world``).

    ``R0_mm``: all single bubbles of the recording's bubble world. ``tracked`` (a Series, index
    = track id, or None): the true R0 of the bubble each single track of notebook 05 follows
    (``data_dir/bubble_truth.csv``). The tracked bubbles are NOT a random subset: a bubble
    must grow above the detection limit and stay apart from its neighbours to be a single
    track, so their R0 distribution may differ from the population's; the per-bubble fit is
    judged against its own bubbles.

    Parameters
    ----------
    params : cavilib.params.Params
        The run's params (the twin's bubble world is keyed by them).
    twin_dir, data_dir : path, optional
        The run's ``twin/`` (cache of the bubble world) and ``data/`` folders.

    Returns
    -------
    dict
        ``R0_mm`` (ndarray [mm]), ``x0_c_median`` [-], ``tracked`` and ``tracked_rebounds``
        (Series indexed by track id, or None), ``note``.
    """
    from pathlib import Path

    import numpy as np
    import pandas as pd

    from .bubbles import bubble_world

    world = bubble_world(params, twin_dir=twin_dir)
    b = world.bubbles if hasattr(world, "bubbles") else world["bubbles"]
    if "kind" in b.columns:
        b = b[b["kind"].astype(str) == "single"]
    x0 = float(np.median(b["x0_c"])) if "x0_c" in b.columns else None
    tracked = tracked_rebounds = None
    if data_dir is not None and (Path(data_dir) / "bubble_truth.csv").is_file():
        # notebook 05's link of each single track to its true bubble
        link = pd.read_csv(Path(data_dir) / "bubble_truth.csv")
        r0 = b.set_index("bubble_id")["R0_mm"]
        link = link[link["truth_id"].isin(r0.index)]
        tracked = pd.Series(r0.loc[link["truth_id"]].to_numpy(float),
                            index=link["bubble"].to_numpy(), name="R0_true_mm")
        if {"t_collapse_s", "t_end_s"} <= set(b.columns):
            tracked_rebounds = pd.Series(_rp_true_rebounds(b, link["truth_id"]),
                                         index=link["bubble"].to_numpy(), name="n_rebounds_true")
    return {"R0_mm": b["R0_mm"].to_numpy(float), "x0_c_median": x0, "tracked": tracked,
            "tracked_rebounds": tracked_rebounds,
            "note": "single bubbles of the twin's bubble world; its nuclei start in equilibrium at "
                    f"x/c ~ {x0:.3f} (model: rp.x0_c)" if x0 is not None else
                    "single bubbles of the twin's bubble world"}


def rp_tracked_pairs(per_bubble, tracked):
    """``bubble, R0_fit_mm, R0_true_mm`` of the per-bubble R0 fits whose track follows a true bubble.

    Parameters
    ----------
    per_bubble : DataFrame or None
        ``bubble, R0_m`` (:func:`cavilib.rp_fit.fit_per_bubble`) [m].
    tracked : Series or None
        True R0 [mm] indexed by track id (:func:`rp_truth`'s ``tracked``).

    Returns
    -------
    DataFrame or None
        None without fits or without linked tracks.
    """
    import pandas as pd

    if per_bubble is None or tracked is None or not len(tracked):
        return None
    pb = per_bubble.set_index("bubble")["R0_m"] * 1e3
    common = pb.index.intersection(tracked.index)
    return pd.DataFrame({"bubble": common.to_numpy(), "R0_fit_mm": pb.loc[common].to_numpy(),
                         "R0_true_mm": tracked.loc[common].to_numpy()})


def rp_scores(result, truth: dict):
    """Stage 06's result scored against the twin's truth (:func:`rp_truth`).

    Adds to the summary ``rebounds.per_bubble_vs_truth`` (the measured rebound count of each
    tracked bubble against the twin's, at most one) and ``twin_truth`` (the population fit and
    the per-bubble R0 against the true nuclei: ``fit_error_pct``, ``median_error_pct``,
    ``tracked.per_bubble_error_pct``) [%].

    Parameters
    ----------
    result : cavilib.rp_fit.RPComparison
        From :func:`cavilib.rp_fit.compare` (not modified).
    truth : dict
        From :func:`rp_truth`.

    Returns
    -------
    RPComparison
        A copy with ``truth`` set and the summary's ``rebounds.per_bubble_vs_truth`` and
        ``twin_truth`` filled in.
    """
    from dataclasses import replace

    import numpy as np

    from ..summary import median_or_none, quartiles

    s = result.summary
    rebounds, twin = s.rebounds, None
    ev = result.events
    has_col = np.isfinite(ev["x_collapse"])
    tr_reb = truth.get("tracked_rebounds")
    if tr_reb is not None and len(tr_reb):
        m = ev.loc[has_col, ["bubble", "n_rebounds"]].set_index("bubble")["n_rebounds"]
        common = m.index.intersection(tr_reb.index)
        if len(common):
            meas, true = m.loc[common].to_numpy(int), tr_reb.loc[common].to_numpy(int)
            rebounds = replace(rebounds, per_bubble_vs_truth={
                "n": int(common.size), "share_equal": float(np.mean(meas == true)),
                "measured_mean": float(meas.mean()), "true_mean": float(true.mean()),
                "n_more_than_truth": int(np.sum(meas > true)),
                "n_fewer_than_truth": int(np.sum(meas < true))})
    per_q = s.per_bubble_R0_mm
    fit_mm = 1e3 * result.fit["R0_m"]
    tq = quartiles(truth["R0_mm"])
    twin = {"R0_true_mm": tq, "R0_recovered_mm": per_q, "R0_fit_mm": fit_mm,
            "fit_error_pct": 100 * (fit_mm / tq["median"] - 1) if tq["median"] else None,
            "median_error_pct": (100 * (per_q["median"] / tq["median"] - 1)
                                 if per_q and per_q["median"] and tq["median"] else None),
            "note": truth.get("note", "")}
    pairs = rp_tracked_pairs(result.per_bubble, truth.get("tracked"))
    if pairs is not None:
        e = 100 * (pairs["R0_fit_mm"].to_numpy() / pairs["R0_true_mm"].to_numpy() - 1)
        twin["tracked"] = {
            "R0_true_mm": quartiles(pairs["R0_true_mm"].to_numpy()),
            "n": int(len(pairs)),
            "per_bubble_error_pct": {"median_abs": median_or_none(np.abs(e)),
                                     "bias": median_or_none(e)} if len(pairs) else None}
    return replace(result, truth=truth,
                   summary=replace(s, rebounds=rebounds, twin_truth=twin))


def rp_tracked_r0(result):
    """Twin only: ``bubble, R0_fit_mm, R0_true_mm`` of stage 06's per-bubble fits whose track is
    linked to a true bubble (``data/bubble_truth.csv`` of notebook 05); None otherwise."""
    return rp_tracked_pairs(result.per_bubble, (result.truth or {}).get("tracked"))


def rp_true_tracks(params, *, twin_dir=None, fps: float | None = None, detect_mm2: float = 0.5,
                   noise_rel: float = 0.03, noise_mm2: float = 0.05, x_noise: float = 5e-4):
    """The twin's true single-bubble lives sampled like the fast camera, without imaging.

    Each single bubble of the bubble world whose whole life lies within the recording is
    sampled at ``fps`` from a random phase, given multiplicative and additive area noise and
    centroid noise, and kept where its area reaches ``detect_mm2``. Fed to
    :func:`cavilib.rp_fit.compare` and :func:`rp_scores`, it separates the model-form error of
    the R-P fit (the twin's Keller-Miksis wall bubbles against the R-P sphere) from the error
    of the images and the segmentation, and it reaches paper scale in minutes (condition A:
    about 3,900 bubbles) where the imaged chain takes hours.

    Parameters
    ----------
    params : cavilib.params.Params
    twin_dir : path, optional
        The run's twin folder (cache of the bubble world).
    fps : float, optional
        Sampling rate [1/s]; default ``bubbles.fps``.
    detect_mm2 : float
        Detection limit [mm2].
    noise_rel, noise_mm2, x_noise : float
        Relative [-] and absolute [mm2] area noise, centroid noise [-] (chord fraction).

    Returns
    -------
    tracks : DataFrame
        ``bubble, t_s, x_c, area_mm2`` (``bubble`` = the true ``bubble_id``).
    truth : dict
        As :func:`rp_truth`, with every track linked to its own bubble.
    """
    import numpy as np
    import pandas as pd

    from .bubbles import bubble_world

    world = bubble_world(params, twin_dir=twin_dir)
    b = world.bubbles[world.bubbles["kind"].astype(str) == "single"]
    rate = float(fps or params.bubbles.fps)
    rng = np.random.default_rng([params.seed, 606])
    path = world.path
    rows = []
    for bid, st, n in zip(b["bubble_id"], b["path_start"], b["path_n"]):   # a loop over bubbles
        g = path.iloc[int(st):int(st) + int(n)]
        t, x, a = g["t_s"].to_numpy(), g["x_c"].to_numpy(), g["area_mm2"].to_numpy()
        if t.size < 3 or t[0] < 0 or t[-1] > world.duration_s:
            continue
        tf = np.arange(t[0] + rng.uniform(0, 1 / rate), t[-1], 1 / rate)
        af = np.interp(tf, t, a) * (1 + noise_rel * rng.standard_normal(tf.size))
        af = np.clip(af + noise_mm2 * rng.standard_normal(tf.size), 0, None)
        xf = np.interp(tf, t, x) + x_noise * rng.standard_normal(tf.size)
        seen = af >= detect_mm2
        if seen.sum() >= 3:
            rows.append(pd.DataFrame({"bubble": int(bid), "t_s": tf[seen], "x_c": xf[seen],
                                      "area_mm2": af[seen]}))
    tracks = (pd.concat(rows, ignore_index=True) if rows else
              pd.DataFrame(columns=["bubble", "t_s", "x_c", "area_mm2"]))
    ids = tracks["bubble"].unique()
    bi = b.set_index("bubble_id")
    truth = {"R0_mm": b["R0_mm"].to_numpy(float),
             "x0_c_median": float(np.median(b["x0_c"])),
             "tracked": pd.Series(bi["R0_mm"].loc[ids].to_numpy(float), index=ids,
                                  name="R0_true_mm"),
             "tracked_rebounds": pd.Series(_rp_true_rebounds(b, ids), index=ids,
                                           name="n_rebounds_true"),
             "note": f"true lives sampled at {rate:g} fps (no imaging), detected from "
                     f"{detect_mm2:g} mm2"}
    return tracks, truth

