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
                         min_area_mm2: float, x_c, bins) -> dict:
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

    Returns
    -------
    dict ``area_error`` (median |%|, bias, by kind, by size, resolved), ``segmentation_iou``,
    ``matched_fraction``, ``n_unmatched_cavities`` and, with a true occupancy, ``ica_tca_true``,
    ``total_cavitation_area_true_mm2``, ``collapse_region_true``.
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
    return out


# --- 05 bubbles -------------------------------------------------------------------------------


# --- 06 rp_compare ----------------------------------------------------------------------------
