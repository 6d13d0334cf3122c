"""Stage 01: stereo calibration statistics (paper §3.2, Table 2, Figs. 4-5, Table 3).

Maps the params onto library calls: pattern pairs (the twin's or the user's), corner detection,
the eight Table 2 models, held-out triangulation statistics, the ranking rule, and the files
``data/calibration.json``, ``data/calibration_model<N>.yml`` and ``data/01_summary.json``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .. import calibration as cal
from ..errors import ParamsError
from ..io import list_frames, read_json, write_json
from ..synth.campaign import ensure_calibration
from ._common import Context

__all__ = ["CalibrationRun", "run", "image_sources", "summary_table", "twin_truth_errors",
           "load_selected"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalibrationRun:
    """Everything notebook 01 shows: per-model calibrations, held-out errors and the choice."""

    calibrations: dict          # {model: StereoCalibration}
    errors: dict                # {model: DataFrame of held-out adjacent-corner errors}
    statistics: dict            # {model: heldout_statistics dict}
    ranking: pd.DataFrame
    selected: int
    detections: dict            # {"calib": detect_in_files result, "test": ...}
    summary: dict
    files: dict

    @property
    def selected_calibration(self):
        return self.calibrations[self.selected]


def _split(files1, files2, fraction, seed):
    n = len(files1)
    order = np.random.default_rng(seed).permutation(n)
    k = max(1, int(round(fraction * n)))
    cal_idx, test_idx = np.sort(order[:k]), np.sort(order[k:])
    pick = lambda f, idx: [f[i] for i in idx]
    return (pick(files1, cal_idx), pick(files2, cal_idx)), (pick(files1, test_idx), pick(files2, test_idx))


def image_sources(ctx: Context) -> tuple[tuple[list, list], tuple[list, list]]:
    """Calibration and held-out image lists ((cam1, cam2), (cam1, cam2)) for the run."""
    p = ctx.params
    if p.is_twin:
        imgs = ensure_calibration(p, ctx.twin)["images"]
        return ((imgs["calib"]["cam1"], imgs["calib"]["cam2"]),
                (imgs["test"]["cam1"], imgs["test"]["cam2"]))
    c = p.calibration
    if not c.images or not {"cam1", "cam2"} <= set(c.images):
        raise ParamsError(f"{p.path}: `calibration.images` needs globs for cam1 and cam2 when "
                          "`source: files`")
    f1 = list_frames(c.images["cam1"], what="calibration images of cam1")
    f2 = list_frames(c.images["cam2"], what="calibration images of cam2")
    if c.test_images:
        t1 = list_frames(c.test_images["cam1"], what="held-out images of cam1")
        t2 = list_frames(c.test_images["cam2"], what="held-out images of cam2")
        return (f1, f2), (t1, t2)
    if len(f1) != len(f2):
        raise ParamsError(f"{p.path}: `calibration.images`: {len(f1)} images for cam1 "
                          f"({c.images['cam1']}) but {len(f2)} for cam2 ({c.images['cam2']}); "
                          "pairs are matched by sorted file name")
    if c.split.calibration_fraction >= 1.0 or len(f1) < 2:
        raise ParamsError(f"{p.path}: `calibration.split.calibration_fraction` must leave "
                          "held-out pairs, or give `calibration.test_images`")
    return _split(f1, f2, c.split.calibration_fraction, c.split.seed)


def _kabsch_rms(a, b) -> float:
    """RMS distance between point sets after the best rigid motion mapping a onto b [mm]."""
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return float(np.sqrt(np.mean(np.sum(((a - ca) @ R.T + cb - b) ** 2, axis=1))))


def twin_truth_errors(calib, ctx: Context, det_test) -> dict:
    """The selected model against the twin's truth.

    ``focal_length_pct`` and ``baseline_mm`` compare the calibrated pinhole with the true lens
    and camera centres; with refraction on, the calibrated camera is the *virtual* camera that the
    window makes (longer focal length, shifted centre, §3.1 and Fig. 3), so those two numbers are
    reported for information and ``corner_3d_rms_mm`` is the measure of accuracy: the RMS distance
    of the triangulated held-out corners to their true positions after one rigid registration.
    """
    from ..optics import camera_center, triangulate
    truth = read_json(Path(ctx.twin) / "calibration" / "truth.json")
    from ..optics import Camera
    c1, c2 = Camera.from_dict(truth["rig"]["cam1"]), Camera.from_dict(truth["rig"]["cam2"])
    f_true = np.array([c1.K[0, 0], c1.K[1, 1], c2.K[0, 0], c2.K[1, 1]])
    f_cal = np.array([calib.cam1.K[0, 0], calib.cam1.K[1, 1], calib.cam2.K[0, 0], calib.cam2.K[1, 1]])
    base_true = float(np.linalg.norm(camera_center(c2) - camera_center(c1)))
    npz = np.load(Path(ctx.twin) / "calibration" / "truth.npz")
    from ..synth.pattern import BoardPose, board_corners_mm, pose_to_world
    n_cal = truth["sets"]["calib"]
    board = ctx.params.calibration.board
    obj = board_corners_mm(board.inner_corners, board.square_mm)
    tri, true_pts = [], []
    for k, idx in enumerate(det_test["pairs"]):
        pose = BoardPose(npz["pose_origin_mm"][n_cal + idx], npz["pose_R"][n_cal + idx])
        pts = pose_to_world(pose, obj)
        # the detector's corner labels may be the board's flipped or reversed order: pair each
        # detected corner with the true corner it images
        true_px = npz["test_cam1_corners_px"][idx]
        px1, px2 = det_test["px1"][k], det_test["px2"][k]
        nearest = np.argmin(((px1[:, None, :] - true_px[None]) ** 2).sum(-1), axis=1)
        true_pts.append(pts[nearest])
        tri.append(triangulate(px1, px2, calib.cam1, calib.cam2))
    rms = _kabsch_rms(np.vstack(tri), np.vstack(true_pts)) if tri else float("nan")
    return {"refraction": truth["rig"]["window"] is not None,
            "focal_length_pct": float(np.mean(100 * (f_cal - f_true) / f_true)),
            "baseline_mm": calib.baseline_mm - base_true,
            "baseline_true_mm": base_true,
            "corner_3d_rms_mm": rms}


def run(ctx: Context) -> CalibrationRun:
    """Run stage 01 and write its files (see module docstring)."""
    p = ctx.params
    board = p.calibration.board
    if board.type != "chessboard":
        raise ParamsError(f"{p.path}: `calibration.board.type`: the chain calibrates from "
                          "chessboards; use cavilib.calibration.detect_charuco for ChArUco boards")
    (c1, c2), (t1, t2) = image_sources(ctx)
    det_cal = cal.detect_in_files((c1, c2), inner_corners=board.inner_corners)
    det_test = cal.detect_in_files((t1, t2), inner_corners=board.inner_corners, min_pairs=1)
    obj = cal.board_object_points(board.inner_corners, board.square_mm)
    calibs, errors, stats = {}, {}, {}
    for model in p.calibration.models:
        c = cal.calibrate_stereo(obj, det_cal["px1"], det_cal["px2"], det_cal["image_size"],
                                 model=model, stereo_intrinsics=p.calibration.stereo_intrinsics)
        e = cal.heldout_errors(c, obj, det_test["px1"], det_test["px2"], square_mm=board.square_mm)
        calibs[model], errors[model] = c, e
        stats[model] = cal.heldout_statistics(e)
    ranking = cal.rank_models(stats)
    selected = cal.select_model(ranking, p.calibration.select)
    inputs = [Path(f) for f in list(c1) + list(c2) + list(t1) + list(t2)]
    prov = ctx.provenance("01_calibration_statistics", inputs=inputs, selected_model=selected)
    files = {"calibration": ctx.data / "calibration.json"}
    cal.save_calibration(calibs[selected], files["calibration"], provenance=prov)
    for model, c in calibs.items():
        files[f"yml_{model}"] = cal.export_opencv_yaml(c, ctx.data / f"calibration_model{model}.yml")
    per_model = {}
    for model in calibs:
        s = stats[model]
        per_model[str(model)] = {
            "name": cal.DISTORTION_MODELS[model].name,
            "rms_px": {"cam1": calibs[model].rms_px[0], "cam2": calibs[model].rms_px[1]},
            "stereo_rms_px": calibs[model].stereo_rms_px,
            "heldout": {k: s[k] for k in ("mean_mm", "std_mm", "max_mm", "mean_abs_mm",
                                          "mean_pct", "max_pct", "skewness", "kurtosis",
                                          "outlier_share", "bimodality", "n")},
            "rank": int(ranking.loc[ranking.model == model, "rank"].iloc[0]),
        }
    summary = {"condition": p.condition.name, "models": per_model, "selected_model": selected,
               "selection": "override" if p.calibration.select else "ranking rule",
               "n_pairs_used": int(len(det_cal["pairs"])),
               "n_test_pairs_used": int(len(det_test["pairs"])),
               "n_board_not_found": {"calib": det_cal["n_missing"], "test": det_test["n_missing"]},
               "image_size": list(det_cal["image_size"]),
               "square_mm": board.square_mm}
    if p.is_twin:
        summary["twin_truth"] = twin_truth_errors(calibs[selected], ctx, det_test)
    files["summary"] = write_json(ctx.data / "01_summary.json", summary, provenance=prov)
    return CalibrationRun(calibs, errors, stats, ranking, selected,
                          {"calib": det_cal, "test": det_test}, summary, files)


def summary_table(result: CalibrationRun, *, digits: int = 3) -> pd.DataFrame:
    """The Table 3 calibration rows per model, rounded: what a person would quote."""
    rows = []
    for model, s in result.statistics.items():
        rows.append({"model": model, "name": cal.DISTORTION_MODELS[model].name,
                     "mean_mm": s["mean_mm"], "mean_abs_mm": s["mean_abs_mm"],
                     "max_mm": s["max_mm"], "mean_abs_pct": 100 * s["mean_abs_mm"] / result.summary["square_mm"],
                     "max_pct": s["max_pct"], "skewness": s["skewness"],
                     "kurtosis": s["kurtosis"], "outliers_pct": 100 * s["outlier_share"],
                     "bimodality": s["bimodality"],
                     "rank": int(result.ranking.loc[result.ranking.model == model, "rank"].iloc[0])})
    return pd.DataFrame(rows).round(digits).set_index("model")


def load_selected(ctx: Context):
    """The calibration chosen by stage 01 (for later stages)."""
    from .. import calibration as _cal
    path = ctx.data / "calibration.json"
    if not path.is_file():
        from ..errors import ChainError
        raise ChainError(f"{path}: not found; run notebook 01 (calibration) for condition "
                         f"{ctx.params.condition.name} first")
    from ._common import check_fresh
    check_fresh(ctx, path, "01")
    return _cal.load_calibration(path)


def example_pair(result: CalibrationRun, *, which: str = "test"):
    """The first usable pair of a set: (image1, image2, corners1, corners2) for Fig. 4."""
    from ..io import read_image
    det = result.detections[which]
    row = det["table"][det["table"]["used"]].iloc[0]
    k = int(np.nonzero(det["pairs"] == row["pair"])[0][0])
    return read_image(row["file1"]), read_image(row["file2"]), det["px1"][k], det["px2"][k]


def check_facts(result: CalibrationRun) -> dict:
    """Facts for nbval: counts and tolerance checks that do not depend on last digits."""
    s = result.summary
    sel = s["models"][str(result.selected)]["heldout"]
    facts = {"n_models": len(s["models"]), "n_pairs_used": s["n_pairs_used"],
             "n_test_pairs_used": s["n_test_pairs_used"],
             "selected_model_in_1_8": 1 <= result.selected <= 8,
             "mean_abs_error_below_1pct_of_square": sel["mean_abs_mm"] < 0.01 * s["square_mm"],
             "bimodal": sel["bimodality"] > 5 / 9}
    if "twin_truth" in s:
        facts["corner_3d_rms_below_0.5mm"] = s["twin_truth"]["corner_3d_rms_mm"] < 0.5
    return facts


def table3_rows(result: CalibrationRun) -> pd.DataFrame:
    """The calibration rows of Table 3 for the selected model, next to the paper's values."""
    s = result.statistics[result.selected]
    sq = result.summary["square_mm"]
    return pd.DataFrame({
        "this run [mm]": [s["mean_abs_mm"], s["max_mm"]],
        "this run [%]": [100 * s["mean_abs_mm"] / sq, s["max_pct"]],
        "paper [mm]": [0.016, 0.095], "paper [%]": [0.32, 1.89]},
        index=["mean calibration error", "max calibration error"]).round(4)
