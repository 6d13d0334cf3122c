"""Stage 01: stereo calibration statistics (paper §3.2, Table 2, Figs. 4-5, Table 3).

Maps the params onto library calls:

1. pattern pairs (the twin's or the user's), paired by the frame number in the file names
   (:func:`cavilib.io.pair_stereo_files`);
2. corners labelled as the physical board (chessboard colours, or ChArUco ids with
   ``board.type: charuco``), each image checked corner by corner against the board model and
   each pair against the epipolar geometry of all pairs (re-oriented or dropped, by name);
3. outlier pairs (reprojection error above ``calibration.pairs.reject_k_median`` x the median)
   rejected and the rest recalibrated;
4. the eight Table 2 models fitted on the calibration pairs and tested on the held-out pairs
   (triangulated adjacent-corner distances), the ranking rule, and the delivered calibration
   (``calibration.final``): with a random split, the selected model refitted on all checked
   pairs, so that it does not depend on the split; with a separate test set (the twin's, or
   ``test_images``), the fit on the calibration pairs, so that the test set stays held out;
5. a verdict (ok / poor / failed, :func:`cavilib.calibration.calibration_verdict`) first in
   ``data/01_summary.json``; ``failed`` stops the chain (:class:`cavilib.errors.CalibrationError`)
   unless ``calibration.accept_poor: true``.

Files: ``data/calibration.json`` and ``data/calibration.yml`` (the delivered calibration; not
written when the verdict is failed and not accepted), ``data/calibration_model<N>.yml`` (each
model fitted on the calibration pairs), ``data/01_pairs.csv`` (one row per pair: files, checks,
reprojection error, why it was dropped) and ``data/01_summary.json``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import calibration as cal
from ..errors import CalibrationError, InputError, ParamsError
from ..io import list_frames, pair_stereo_files, write_json, write_table
from ..summary import Summary
from ..synth import score
from ..synth.campaign import ensure_calibration
from ._common import Context

__all__ = ["CalibrationRun", "run", "image_sources", "summary_table", "load_selected", "enforce_verdict", "verdict_markdown", "pair_table",
           "calibration_labels", "example_pair", "check_facts", "table3_rows"]

log = logging.getLogger(__name__)


@dataclass
class CalibrationSummary(Summary):
    """What ``01_summary.json`` holds (the verdict first; ``twin_truth`` on the twin only,
    :func:`cavilib.synth.score.calibration_truth`)."""

    verdict: str
    verdict_reasons: list
    verdict_measures: dict
    accepted: bool
    condition: str
    delivered: dict
    models: dict
    selected_model: int
    selection: str
    n_pairs_used: int
    n_test_pairs_used: int
    n_board_not_found: dict
    dropped_pairs: list
    reoriented_pairs: list
    pairing: dict
    unpaired: dict
    reject_threshold_px: float
    image_size: list
    board_type: str
    square_mm: float
    twin_truth: dict | None = field(default=None, metadata={"omit_none": True})


@dataclass(frozen=True)
class CalibrationRun:
    """Everything notebook 01 shows: per-model calibrations, held-out errors and the choice."""

    calibrations: dict          # {model: StereoCalibration fitted on the calibration pairs}
    errors: dict                # {model: DataFrame of held-out adjacent-corner errors}
    statistics: dict            # {model: heldout_statistics dict}
    ranking: pd.DataFrame
    selected: int
    detections: dict            # {"calib": {px1, px2, obj, files1, files2}, "test": ...}
    summary: CalibrationSummary
    files: dict
    delivered: object = None    # StereoCalibration written to calibration.json
    pairs: pd.DataFrame | None = None  # one row per pair (01_pairs.csv)
    accept_poor: bool = False

    @property
    def selected_calibration(self):
        """The selected model fitted on the calibration pairs (the one the held-out errors test)."""
        return self.calibrations[self.selected]

    @property
    def verdict(self) -> str:
        return self.summary["verdict"]


def _image_sets(ctx: Context) -> dict:
    """{"calib": (files1, files2), "test": (files1, files2) or None (split after detection)}."""
    p = ctx.params
    if p.is_twin:
        imgs = ensure_calibration(p, ctx.twin)["images"]
        return {"calib": (imgs["calib"]["cam1"], imgs["calib"]["cam2"]),
                "test": (imgs["test"]["cam1"], imgs["test"]["cam2"])}
    c = p.calibration
    if not c.images or not {"cam1", "cam2"} <= set(c.images):
        raise ParamsError(f"{p.path}: `calibration.images` needs globs for cam1 and cam2 when "
                          "`source: files`")
    f1 = list_frames(c.images["cam1"], what="calibration images of cam1")
    f2 = list_frames(c.images["cam2"], what="calibration images of cam2")
    if c.test_images:
        if not {"cam1", "cam2"} <= set(c.test_images):
            raise ParamsError(f"{p.path}: `calibration.test_images` needs globs for cam1 and "
                              "cam2")
        t1 = list_frames(c.test_images["cam1"], what="held-out images of cam1")
        t2 = list_frames(c.test_images["cam2"], what="held-out images of cam2")
        return {"calib": (f1, f2), "test": (t1, t2)}
    if c.split.calibration_fraction >= 1.0:
        raise ParamsError(f"{p.path}: `calibration.split.calibration_fraction` must leave "
                          "held-out pairs, or give `calibration.test_images`")
    return {"calib": (f1, f2), "test": None}


def image_sources(ctx: Context) -> tuple[tuple[list, list], tuple[list, list] | None]:
    """Calibration and held-out image lists, paired ((cam1, cam2), (cam1, cam2) or None).

    None for the held-out set means it is drawn from the checked pairs by
    ``calibration.split`` (see :func:`run`).
    """
    sets = _image_sets(ctx)
    out = []
    for key in ("calib", "test"):
        if sets[key] is None:
            out.append(None)
            continue
        pr = pair_stereo_files(*sets[key])
        out.append((pr["files1"], pr["files2"]))
    return out[0], out[1]


def _detect(ctx: Context, files, *, min_pairs: int) -> dict:
    c = ctx.params.calibration
    b = c.board
    charuco = {"square_mm": b.square_mm, "marker_mm": b.marker_mm, "dictionary": b.dictionary} \
        if b.type == "charuco" else None
    return cal.detect_in_files(files, inner_corners=b.inner_corners,
                               subpix_window=c.corners.subpix_window_px or None,
                               corner_tol=c.corners.max_model_squares,
                               epipolar_tol_px=c.pairs.epipolar_tol_px, board_type=b.type,
                               charuco=charuco, min_pairs=min_pairs)


def _set(det: dict, idx, obj_of) -> dict:
    t = det["table"]
    rows = det["pairs"][idx]
    return {"px1": [det["px1"][i] for i in idx], "px2": [det["px2"][i] for i in idx],
            "obj": [obj_of(det["ids"][i]) for i in idx],
            "files1": list(t.loc[rows, "file1"]), "files2": list(t.loc[rows, "file2"]),
            "pairs": rows, "table": t}


def run(ctx: Context, *, enforce: bool = True) -> CalibrationRun:
    """Run stage 01 and write its files (see module docstring).

    Parameters
    ----------
    ctx : Context
    enforce : bool
        Raise :class:`CalibrationError` when the verdict is ``failed`` and
        ``calibration.accept_poor`` is false (after writing the summary). The notebook passes
        False, shows the figures that explain the verdict, then calls :func:`enforce_verdict`.
    """
    p = ctx.params
    c = p.calibration
    board = c.board
    split_is_separate = p.is_twin or bool(c.test_images)  # held-out pairs are their own set
    if board.type == "charuco" and p.is_twin:
        raise ParamsError(f"{p.path}: `calibration.board.type: charuco`: the digital twin renders "
                          "chessboards; use `source: files` with ChArUco images, or "
                          "`type: chessboard`")
    obj_of = lambda ids: cal.charuco_object_points(board.inner_corners, board.square_mm, ids)
    sets = _image_sets(ctx)
    dets = {"calib": _detect(ctx, sets["calib"], min_pairs=cal.MIN_PAIRS if sets["test"]
                             else cal.MIN_PAIRS + 1)}
    if sets["test"] is not None:
        dets["test"] = _detect(ctx, sets["test"], min_pairs=1)
    # one table of every pair of every set
    tables = []
    for name, d in dets.items():
        t = d["table"].copy()
        t.insert(0, "set", name if sets["test"] is not None else "")
        tables.append(t)
    # outlier pairs, on all checked pairs together (model 1: the shared core of all models)
    members = [(name, j) for name, d in dets.items() for j in range(len(d["px1"]))]
    all1 = [dets[n]["px1"][j] for n, j in members]
    all2 = [dets[n]["px2"][j] for n, j in members]
    allobj = [obj_of(dets[n]["ids"][j]) for n, j in members]
    size = dets["calib"]["image_size"]
    if "test" in dets and dets["test"]["image_size"] != size:
        raise InputError(f"the held-out images are {dets['test']['image_size']} px but the "
                         f"calibration images {size} px (width, height); both sets must come "
                         "from the same cameras")
    scr = cal.reject_outlier_pairs(allobj, all1, all2, size, k_median=c.pairs.reject_k_median,
                                   floor_px=c.pairs.reject_floor_px,
                                   stereo_intrinsics=c.stereo_intrinsics)
    kept = {name: [] for name in dets}
    for (name, j), keep, e in zip(members, scr["keep"], scr["error_px"]):
        row = dets[name]["pairs"][j]
        tables[list(dets).index(name)].loc[row, "reprojection_px"] = e
        if keep:
            kept[name].append(j)
        else:
            tables[list(dets).index(name)].loc[row, ["used", "reason"]] = (
                False, f"reprojection error {e:.2f} px > {scr['threshold_px']:.2f} px "
                       f"({c.pairs.reject_k_median:g} x the median pair); rejected")
    if sets["test"] is None:
        idx = np.asarray(kept["calib"], int)
        if len(idx) < cal.MIN_PAIRS + 1:
            raise InputError(f"only {len(idx)} checked stereo pairs; the split needs at least "
                             f"{cal.MIN_PAIRS + 1} ({cal.MIN_PAIRS} to calibrate, 1 held out)")
        ci, ti = cal.split_pairs(len(idx), c.split.calibration_fraction, seed=c.split.seed)
        det_cal, det_test = _set(dets["calib"], idx[ci], obj_of), _set(dets["calib"], idx[ti], obj_of)
        tables[0].loc[det_cal["pairs"], "set"] = "calib"
        tables[0].loc[det_test["pairs"], "set"] = "test"
    else:
        det_cal = _set(dets["calib"], np.asarray(kept["calib"], int), obj_of)
        det_test = _set(dets["test"], np.asarray(kept["test"], int), obj_of)
        if len(det_cal["px1"]) < cal.MIN_PAIRS or not det_test["px1"]:
            raise InputError(f"after the pair checks {len(det_cal['px1'])} calibration and "
                             f"{len(det_test['px1'])} held-out pairs remain; at least "
                             f"{cal.MIN_PAIRS} and 1 are needed (see the dropped pairs: "
                             f"{[r for t in tables for r in t.loc[~t['used'], 'file1']][:4]})")
    pairs = pd.concat(tables, ignore_index=True)
    calibs, errors, stats = {}, {}, {}
    for model in c.models:
        cm = cal.calibrate_stereo(det_cal["obj"], det_cal["px1"], det_cal["px2"], size,
                                  model=model, stereo_intrinsics=c.stereo_intrinsics)
        e = cal.heldout_errors(cm, det_test["obj"], det_test["px1"], det_test["px2"],
                               square_mm=board.square_mm)
        calibs[model], errors[model] = cm, e
        stats[model] = cal.heldout_statistics(e) if np.isfinite(e["error_mm"]).all() \
            else cal.broken_statistics(len(e))
    ranking = cal.rank_models(stats)
    selected = cal.select_model(ranking, c.select)
    # a separate test set stays held out (on the twin, refitting on its test pairs too moved
    # the foil pose of notebook 03 from 0.14 to 0.25 mm, 0.12 to 0.30 deg); a random split is
    # refitted on all pairs so that the result does not depend on the split's seed
    final = c.final if c.final != "auto" else ("calibration_set" if split_is_separate else "all")
    if final == "all":
        delivered = cal.calibrate_stereo(det_cal["obj"] + det_test["obj"],
                                         det_cal["px1"] + det_test["px1"],
                                         det_cal["px2"] + det_test["px2"], size, model=selected,
                                         stereo_intrinsics=c.stereo_intrinsics)
    else:
        delivered = calibs[selected]
    n_checked = int((pairs["found1"] & pairs["found2"]).sum())
    n_used = len(det_cal["px1"]) + len(det_test["px1"])
    verdict = cal.calibration_verdict(
        stereo_rms_px=delivered.stereo_rms_px, heldout=stats[selected], ranking=ranking,
        model_spread=cal.model_spread_pct(calibs, ranking), n_pairs=n_used,
        n_dropped=n_checked - n_used)
    failed = verdict["verdict"] == "failed" and not c.accept_poor
    inputs = [Path(f) for t in pairs.itertuples() for f in (t.file1, t.file2)]
    prov = ctx.provenance("01_calibration_statistics", inputs=inputs, selected_model=selected,
                          verdict=verdict["verdict"])
    files = {}
    if failed:
        for stale in ("calibration.json", "calibration.yml"):
            if (ctx.data / stale).exists():
                (ctx.data / stale).unlink()
    else:
        files["calibration"] = ctx.data / "calibration.json"
        cal.save_calibration(delivered, files["calibration"], provenance=prov)
        files["yml"] = cal.export_opencv_yaml(delivered, ctx.data / "calibration.yml")
    for model, cm in calibs.items():
        files[f"yml_{model}"] = cal.export_opencv_yaml(cm, ctx.data / f"calibration_model{model}.yml")
    files["pairs"] = write_table(ctx.data / "01_pairs.csv", pairs, provenance=prov)
    per_model = {}
    for model in calibs:
        s = stats[model]
        per_model[str(model)] = {
            "name": cal.DISTORTION_MODELS[model].name,
            "rms_px": {"cam1": calibs[model].rms_px[0], "cam2": calibs[model].rms_px[1]},
            "stereo_rms_px": calibs[model].stereo_rms_px,
            "baseline_mm": calibs[model].baseline_mm,
            "heldout": {k: s[k] for k in ("mean_mm", "std_mm", "max_mm", "mean_abs_mm",
                                          "mean_pct", "mean_abs_pct", "max_pct", "skewness",
                                          "kurtosis", "outlier_share", "bimodality", "n")},
            "rank": int(ranking.loc[ranking.model == model, "rank"].iloc[0]),
            "qualified": bool(ranking.loc[ranking.model == model, "qualified"].iloc[0]),
        }
    d = delivered
    dropped = [{"file1": r.file1, "file2": r.file2, "reason": r.reason}
               for r in pairs.itertuples() if not r.used]
    summary = CalibrationSummary(
        verdict=verdict["verdict"], verdict_reasons=verdict["reasons"],
        verdict_measures=verdict["measures"], accepted=not failed, condition=p.condition.name,
        delivered={"fitted_on": "all checked pairs" if final == "all"
                             else "calibration pairs", "model": int(d.model),
                             "n_pairs": int(d.n_pairs),
                             "rms_px": {"cam1": d.rms_px[0], "cam2": d.rms_px[1]},
                             "stereo_rms_px": d.stereo_rms_px, "baseline_mm": d.baseline_mm,
                             "baseline_squares": d.baseline_mm / board.square_mm,
                             "focal_px": {"cam1": [d.cam1.K[0, 0], d.cam1.K[1, 1]],
                                          "cam2": [d.cam2.K[0, 0], d.cam2.K[1, 1]]}},
        models=per_model, selected_model=selected,
        selection="override" if c.select else "ranking rule",
        n_pairs_used=int(len(det_cal["px1"])), n_test_pairs_used=int(len(det_test["px1"])),
        n_board_not_found={k: v["n_missing"] for k, v in dets.items()}, dropped_pairs=dropped,
        reoriented_pairs=[{"file1": r.file1, "file2": r.file2}
                          for r in pairs.itertuples() if r.reoriented],
        pairing={k: v["pairing"] for k, v in dets.items()},
        unpaired={k: v["unpaired"] for k, v in dets.items()},
        reject_threshold_px=scr["threshold_px"], image_size=list(size), board_type=board.type,
        square_mm=board.square_mm)
    if p.is_twin:
        summary.twin_truth = score.calibration_truth(
            calibs[selected], twin_dir=ctx.twin, inner_corners=board.inner_corners,
            square_mm=board.square_mm, test_pairs=det_test["pairs"], px1=det_test["px1"],
            px2=det_test["px2"])
    files["summary"] = write_json(ctx.data / "01_summary.json", summary.to_dict(),
                                  provenance=prov)
    result = CalibrationRun(calibs, errors, stats, ranking, selected,
                            {"calib": det_cal, "test": det_test}, summary, files,
                            delivered=delivered, pairs=pairs, accept_poor=c.accept_poor)
    if enforce:
        enforce_verdict(result)
    return result


def enforce_verdict(result: CalibrationRun) -> None:
    """Raise :class:`CalibrationError` when the verdict is ``failed`` and not accepted."""
    s = result.summary
    if s["verdict"] != "failed" or result.accept_poor:
        return
    raise CalibrationError(
        "calibration verdict: failed (" + "; ".join(s["verdict_reasons"]) + "). "
        f"calibration.json was not written. See the pairs in {result.files['pairs']} and "
        f"{result.files['summary']}: retake or remove the pairs that stand out, check "
        "`calibration.board` (inner_corners, square_mm), or set `calibration.accept_poor: true` "
        "to go on with this calibration")


def verdict_markdown(result: CalibrationRun) -> str:
    """The verdict as one bold Markdown line, with its reasons (what the notebook shows first)."""
    s = result.summary
    d = s["delivered"]
    line = (f"**Calibration verdict: {s['verdict'].upper()}** (model {d['model']}, "
            f"{d['n_pairs']} pairs, stereo RMS {d['stereo_rms_px']:.3f} px, baseline "
            f"{d['baseline_squares']:.3f} squares = {d['baseline_mm']:.2f} mm)")
    out = [line]
    out += [f"- {r}" for r in s["verdict_reasons"]]
    if s["dropped_pairs"]:
        out.append(f"- {len(s['dropped_pairs'])} pairs dropped: " + "; ".join(
            f"`{Path(x['file1']).name}` + `{Path(x['file2']).name}` ({x['reason']})"
            for x in s["dropped_pairs"][:8]) + (" ..." if len(s["dropped_pairs"]) > 8 else ""))
    if s["reoriented_pairs"]:
        out.append("- re-oriented (second view reversed): " + ", ".join(
            f"`{Path(x['file2']).name}`" for x in s["reoriented_pairs"]))
    if s["verdict"] == "failed" and not result.accept_poor:
        out.append("- **calibration.json was not written**; the chain stops here (set "
                   "`calibration.accept_poor: true` to go on)")
    return "\n".join(out)


def calibration_labels(result: CalibrationRun) -> list[str]:
    """Names of the calibration pairs (cam1 file name), in the order of the per-image errors."""
    return [Path(f).name for f in result.detections["calib"]["files1"]]


def pair_table(result: CalibrationRun) -> pd.DataFrame:
    """The pairs and their checks, for the notebook: file names, set, errors, used, reason."""
    t = result.pairs.copy()
    t["file1"] = [Path(f).name for f in t["file1"]]
    t["file2"] = [Path(f).name for f in t["file2"]]
    cols = ["set", "file1", "file2", "corner_residual1_sq", "corner_residual2_sq",
            "epipolar_px", "reprojection_px", "reoriented", "used", "reason"]
    return t[[k for k in cols if k in t]].round(3)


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
    return (read_image(det["files1"][0]), read_image(det["files2"][0]), det["px1"][0],
            det["px2"][0])


def check_facts(result: CalibrationRun) -> dict:
    """Facts for nbval: counts and tolerance checks that do not depend on last digits."""
    s = result.summary
    sel = s.models[str(result.selected)]["heldout"]
    facts = {"n_models": len(s.models), "n_pairs_used": s.n_pairs_used,
             "n_test_pairs_used": s.n_test_pairs_used,
             "selected_model_in_1_8": 1 <= result.selected <= 8,
             "mean_abs_error_below_1pct_of_square": sel["mean_abs_mm"] < 0.01 * s.square_mm,
             "bimodal": sel["bimodality"] > 5 / 9,
             "verdict": s.verdict, "rank_1_is_selected":
                 int(result.ranking.loc[result.ranking["rank"] == 1, "model"].iloc[0])
                 == result.selected,
             "n_pairs_dropped": len(s.dropped_pairs)}
    if s.twin_truth is not None:
        facts["corner_3d_rms_below_0.5mm"] = s.twin_truth["corner_3d_rms_mm"] < 0.5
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
