"""Stage 02: dewarping homographies under vacuum and their residuals (paper §3.3, Eq. 4, Table 3).

Maps the params onto library calls:

1. pattern images of each camera at atmospheric pressure (m') and under vacuum (m), same board
   pose: the twin's (``cavilib.synth.vacuum``) or the user's (``dewarp.images``, paired by the
   frame number in the file names, :func:`cavilib.io.pair_stereo_files`); corners by
   :func:`cavilib.calibration.detect_corners`, checked against the board model (a pair with a
   stray corner is dropped and named); the stereo pairs pass the epipolar check of stage 01;
2. per camera the homography m = H m' (Eq. 4, :func:`cavilib.dewarp.fit_homography`) by RANSAC
   and by least squares, with residuals |m - m'| (before) and |m - H m'| (after) on the fit
   pairs and on fresh pairs (``dewarp.test_images``);
3. the 3-D check of Table 3: the held-out adjacent-corner triangulation error of notebook 01 on
   stereo pattern pairs taken under vacuum, with the stage-01 calibration, once on the raw
   corners and once on the corners dewarped with H (m' = H⁻¹ m);
4. the rough camera-to-camera homography used by notebooks 03/04 to match points (§3.4), fitted
   to the same vacuum stereo corners, dewarped and undistorted to ideal pinhole pixels.

Files: ``data/dewarp.json`` (homographies, read back by :func:`load_dewarp`),
``data/02_summary.json`` and ``data/02_residuals.csv`` (one row per corner and estimator).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import calibration as cal
from ..dewarp import (ESTIMATORS, board_corner_deviation, camera_to_camera_homography,
                      detect_board, detect_pairs, fit_dewarp, homography_residuals,
                      reprojection_check, residual_rows)
from ..errors import ChainError, InputError, ParamsError
from ..io import list_frames, pair_stereo_files, read_json, write_json, write_table
from ..summary import Summary
from ..synth import score
from ._common import Context

__all__ = ["DewarpRun", "run", "image_sources", "detect_pairs", "fit_dewarp",
           "reprojection_check", "camera_to_camera_homography", "load_dewarp",
           "compare_conditions", "table3_rows", "residual_table", "check_facts",
           "PAPER_TABLE3", "dewarp_verdict", "verdict_markdown", "DEWARP_VERDICT_LIMITS"]

log = logging.getLogger(__name__)

CAMS = ("cam1", "cam2")

#: Table 3 of the paper, total reprojection rows: (mean, max) [mm] and [%]
PAPER_TABLE3 = {"with_dewarp": {"mean_mm": 0.016, "max_mm": 0.098, "mean_pct": 0.32,
                                "max_pct": 1.97},
                "without_dewarp": {"mean_mm": 0.021, "max_mm": 0.106, "mean_pct": 0.41,
                                   "max_pct": 2.12}}


@dataclass
class DewarpSummary(Summary):
    """What ``02_summary.json`` holds (the verdict first; ``twin_truth`` on the twin only,
    :func:`cavilib.synth.score.dewarp_truth`)."""

    verdict: str
    verdict_reasons: list
    condition: str
    sigma_ratio: float
    sigma_v: float
    p_inf_pa: float
    delta_p_pa: float
    bulge_mm: float | None
    method: str
    residual_px: dict
    reprojection: dict
    paper_table3: dict
    H_cam1_to_cam2: dict
    n_pairs: dict
    test_set: str
    stereo_set: str
    board: dict
    image_size: list
    dropped_pairs: list
    reoriented_stereo_pairs: list
    twin_truth: dict | None = field(default=None, metadata={"omit_none": True})


@dataclass(frozen=True)
class DewarpRun:
    """Everything notebook 02 shows.

    Attributes
    ----------
    H : dict
        {cam: (3, 3) ndarray} the ``dewarp.method`` estimator, m = H m' (atmospheric -> vacuum).
    H_by_method : dict
        {"ransac"|"lstsq": {cam: (3, 3) ndarray}}.
    H_cam1_to_cam2 : (3, 3) ndarray
        Ideal (undistorted, dewarped) camera-1 pixels -> ideal camera-2 pixels.
    residuals : DataFrame
        One row per corner: ``camera``, ``set`` (fit / test), ``estimator``, ``pair``,
        ``x_px``, ``y_px`` (atmospheric corner m'), ``dx_before_px``, ``dy_before_px``
        (m - m'), ``dx_after_px``, ``dy_after_px`` (m - H m'), ``before_px``, ``after_px``,
        ``inlier``.
    heldout : dict
        {"with_dewarp"|"without_dewarp": DataFrame of :func:`cavilib.calibration.heldout_errors`}
        (empty dict without stereo pairs).
    summary : DewarpSummary
        The content of ``02_summary.json``.
    files : dict
        {name: Path} of the written files.
    """

    H: dict
    H_by_method: dict
    H_cam1_to_cam2: np.ndarray
    residuals: pd.DataFrame
    heldout: dict
    summary: DewarpSummary
    files: dict


# --------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------

def _glob_pair(images, key: str, path: str, *, cams=CAMS) -> dict:
    if images is None or not all(c in images.atm for c in cams) \
            or not all(c in images.vacuum for c in cams):
        raise ParamsError(f"{path}: `{key}` needs `atm` and `vacuum` globs for {' and '.join(cams)}"
                          " when `source: files`")
    out = {"atm": {}, "vacuum": {}}
    for c in cams:
        a = list_frames(images.atm[c], what=f"atmospheric pattern images of {c} ({key}.atm.{c})")
        v = list_frames(images.vacuum[c], what=f"vacuum pattern images of {c} ({key}.vacuum.{c})")
        try:
            pr = pair_stereo_files(a, v, names=(f"{key}.atm.{c}", f"{key}.vacuum.{c}"))
        except InputError as exc:
            raise ParamsError(f"{path}: `{key}`: {exc}") from None
        for nm, left in pr["unpaired"].items():
            if left:
                log.warning("%s: %d images without a partner (first %s)", nm, len(left), left[0])
        out["atm"][c], out["vacuum"][c] = pr["files1"], pr["files2"]
    return out


def image_sources(ctx: Context) -> dict:
    """The run's pattern images.

    Returns
    -------
    dict
        ``fit`` and ``test`` ({"atm"|"vacuum": {cam: [Path]}}; ``test`` None when the user gives
        no fresh pairs), ``stereo`` ({cam: [Path]} vacuum stereo pairs), ``board``
        ((cols, rows) inner corners, square [mm]), ``test_source`` ("test" or "fit"),
        ``stereo_source`` (where the stereo pairs come from), ``twin`` (the twin part's dict or
        None).
    """
    p = ctx.params
    if p.is_twin:
        from ..synth.vacuum import ensure_dewarp
        part = ensure_dewarp(p, ctx.twin)
        imgs = part["images"]
        b = part["board"]
        return {"fit": imgs["fit"], "test": imgs["test"], "stereo": imgs["stereo"]["vacuum"],
                "board": (tuple(b["inner_corners"]), float(b["square_mm"])),
                "test_source": "test", "stereo_source": "twin stereo set", "twin": part}
    d = p.dewarp
    board = p.calibration.board
    fit = _glob_pair(d.images, "dewarp.images", p.path)
    test = _glob_pair(d.test_images, "dewarp.test_images", p.path) if d.test_images else None
    def paired(f1, f2, what):
        try:
            return pair_stereo_files(f1, f2)
        except InputError as exc:
            raise ParamsError(f"{p.path}: {what}: {exc}") from None

    if d.stereo_test_images:
        if not all(c in d.stereo_test_images for c in CAMS):
            raise ParamsError(f"{p.path}: `dewarp.stereo_test_images` needs globs for cam1 and "
                              "cam2")
        pr = paired(*(list_frames(d.stereo_test_images[c],
                                  what=f"vacuum stereo pattern images of {c}") for c in CAMS),
                    "`dewarp.stereo_test_images`")
        stereo = {"cam1": pr["files1"], "cam2": pr["files2"]}
        source = f"dewarp.stereo_test_images paired by {pr['by']}"
    else:
        # the vacuum pattern images of both cameras, paired by frame number (or sorted name)
        # within each set, are taken as simultaneous stereo pairs (§3.4 uses them for the
        # camera-to-camera homography)
        stereo, bys = {"cam1": [], "cam2": []}, []
        for key, part in (("dewarp.images", fit), ("dewarp.test_images", test)):
            if part is None:
                continue
            pr = paired(part["vacuum"]["cam1"], part["vacuum"]["cam2"], f"`{key}.vacuum`")
            stereo["cam1"] += pr["files1"]
            stereo["cam2"] += pr["files2"]
            bys.append(pr["by"])
        source = ("vacuum images of dewarp.images/test_images paired by "
                  + " and ".join(sorted(set(bys))))
    if len(stereo["cam1"]) != len(stereo["cam2"]):
        raise ParamsError(f"{p.path}: {len(stereo['cam1'])} vacuum stereo images of cam1 but "
                          f"{len(stereo['cam2'])} of cam2 ({source}); stereo pairs are matched "
                          "by frame number or sorted file name (or give "
                          "`dewarp.stereo_test_images`)")
    return {"fit": fit, "test": test, "stereo": stereo,
            "board": (tuple(board.inner_corners), float(board.square_mm)),
            "test_source": "test" if test else "fit", "stereo_source": source, "twin": None}


def _stats(res) -> dict:
    return {"before": {"mean": res.mean_before_px, "max": res.max_before_px},
            "after": {"mean": res.mean_after_px, "max": res.max_after_px},
            "n_points": int(len(res.before_px)), "n_inliers": res.n_inliers}


# --------------------------------------------------------------------------------------------
# the stage
# --------------------------------------------------------------------------------------------

def run(ctx: Context) -> DewarpRun:
    """Run stage 02 and write its files (see module docstring)."""
    from ..synth.vacuum import vacuum_state
    from .calibration import load_selected
    p = ctx.params
    if p.calibration.board.type != "chessboard" and not p.is_twin:
        raise ParamsError(f"{p.path}: `calibration.board.type`: the dewarp stage detects "
                          "chessboards")
    calib = load_selected(ctx)
    src = image_sources(ctx)
    ic, sq = src["board"]
    size: list = []
    corners = {"fit": {"atm": {}, "vacuum": {}}, "test": {"atm": {}, "vacuum": {}}}
    win = p.calibration.corners.subpix_window_px or None
    tol = p.calibration.corners.max_model_squares
    dropped: list = []
    for s in ("fit", "test"):
        files = src[s] if src[s] is not None else src["fit"]
        for c in CAMS:
            a, v = detect_pairs(files["atm"][c], files["vacuum"][c], inner_corners=ic, size=size,
                                camera=c, corner_tol=tol,
                                dropped=dropped if s == "fit" or src["test"] is not None else None,
                                subpix_window=win)
            corners[s]["atm"][c], corners[s]["vacuum"][c] = a, v
    image_size = size[0]
    if tuple(calib.cam1.image_size) != tuple(image_size):
        raise InputError(f"the dewarp images are {image_size[0]}x{image_size[1]} px but the "
                         f"stage-01 calibration is for {calib.cam1.image_size[0]}x"
                         f"{calib.cam1.image_size[1]} px; use images of the calibrated cameras")
    # fits and residuals
    H_by = {m: {} for m in ESTIMATORS}
    residual_px, rows = {}, []
    for c in CAMS:
        fits = fit_dewarp(corners["fit"]["atm"][c], corners["fit"]["vacuum"][c], camera=c,
                          ransac_threshold_px=p.dewarp.ransac_threshold_px)
        per = {}
        for m, (H, res_fit) in fits.items():
            H_by[m][c] = H
            res_test = homography_residuals(np.vstack(corners["test"]["atm"][c]),
                                            np.vstack(corners["test"]["vacuum"][c]), H)
            per[m] = {"test": _stats(res_test), "fit": _stats(res_fit)}
            rows.append(residual_rows(c, "fit", m, corners["fit"]["atm"][c],
                                       corners["fit"]["vacuum"][c], H, res_fit.inliers))
            rows.append(residual_rows(c, "test", m, corners["test"]["atm"][c],
                                       corners["test"]["vacuum"][c], H))
        sel = per[p.dewarp.method]
        residual_px[c] = {"before": sel["test"]["before"], "after": sel["test"]["after"],
                          "set": src["test_source"], "n_points": sel["test"]["n_points"],
                          "fit": sel["fit"], "ransac": per["ransac"], "lstsq": per["lstsq"]}
    H = H_by[p.dewarp.method]
    residuals = pd.concat(rows, ignore_index=True)
    # the 3-D check on the vacuum stereo pairs
    px1, px2, n_missing, names = [], [], 0, []
    for f1, f2 in zip(src["stereo"]["cam1"], src["stereo"]["cam2"]):
        a = detect_board(f1, ic, size, required=False, subpix_window=win)
        b = detect_board(f2, ic, size, required=False, subpix_window=win)
        if a is None or b is None:
            n_missing += 1
            log.warning("board not found in the stereo pair %s / %s; pair skipped", f1, f2)
            continue
        worst = max(board_corner_deviation(a, ic), board_corner_deviation(b, ic))
        if worst > tol:
            dropped.append(f"stereo {Path(f1).name} / {Path(f2).name}: a corner lies "
                           f"{worst:.2f} squares from the board model (> {tol}); pair dropped")
            continue
        px1.append(a)
        px2.append(b)
        names.append((Path(f1).name, Path(f2).name))
    # the same orientation and epipolar checks as the calibration pairs of stage 01
    chk = cal.orient_pairs(px1, px2, tol_px=p.calibration.pairs.epipolar_tol_px)
    reoriented = [f"{a} / {b}" for (a, b), r in zip(names, chk["reoriented"]) if r]
    for (a, b), ok, d in zip(names, chk["ok"], chk["epipolar_px"]):
        if not ok:
            dropped.append(f"stereo {a} / {b}: corners {d:.1f} px from the epipolar lines of the "
                           f"other pairs (> {chk['threshold_px']:.1f} px); the two images do not "
                           "show the same board pose; pair dropped")
    if len(px1) >= 3 and (~chk["ok"]).sum() > len(px1) / 2:
        raise InputError(f"{(~chk['ok']).sum()} of {len(px1)} vacuum stereo pairs fail the "
                         f"epipolar check ({src['stereo_source']}): their two images do not show "
                         "the same board pose; name the two images of a pair with the same frame "
                         "number")
    px1 = [q for q, ok in zip(px1, chk["ok"]) if ok]
    px2 = [q for q, ok in zip(chk["px2"], chk["ok"]) if ok]
    if not px1:
        raise InputError(f"no vacuum stereo pair with the board found in both cameras "
                         f"({src['stereo_source']}: first {src['stereo']['cam1'][0]}); check the "
                         "images or `calibration.board.inner_corners`")
    reproj, heldout = reprojection_check(calib, H, px1, px2, inner_corners=ic, square_mm=sq)
    H12, h12_report = camera_to_camera_homography(calib, H, px1, px2,
                                                  ransac_px=p.dewarp.stereo_ransac_px)
    # files
    inputs = [Path(f) for s in ("fit", "test") if src[s] is not None
              for st in ("atm", "vacuum") for c in CAMS for f in src[s][st][c]]
    inputs += [Path(f) for c in CAMS for f in src["stereo"][c]]
    inputs.append(ctx.data / "calibration.json")
    prov = ctx.provenance("02_dewarp_residuals", inputs=inputs, method=p.dewarp.method)
    files = {"dewarp": write_json(ctx.data / "dewarp.json", {
        "H": H, "H_lstsq": H_by["lstsq"], "H_ransac": H_by["ransac"],
        "H_cam1_to_cam2": H12, "image_size": list(image_size), "method": p.dewarp.method,
        "convention": "m = H m' (atmospheric -> vacuum pixels); dewarp with m' = H^-1 m; "
                      "H_cam1_to_cam2: ideal (undistorted, dewarped) pixels cam1 -> cam2"},
        provenance=prov)}
    if p.is_twin:
        vac = vacuum_state(p)
    else:
        from ..optics import tunnel_pressure_pa
        c, f = p.condition, p.fluid
        p_inf = tunnel_pressure_pa(c.sigma_v, velocity_m_s=c.velocity_m_s,
                                   rho_kg_m3=f.rho_kg_m3, p_vapour_pa=f.p_vapour_pa)
        vac = {"p_inf_pa": p_inf, "delta_p_pa": f.p_atm_pa - p_inf, "bulge_mm": None}
    n_pairs = {s: {c: len(corners[s]["atm"][c]) for c in CAMS} for s in ("fit", "test")}
    summary = {
        "condition": p.condition.name, "sigma_ratio": p.condition.sigma_ratio,
        "sigma_v": p.condition.sigma_v, "p_inf_pa": vac["p_inf_pa"],
        "delta_p_pa": vac["delta_p_pa"], "bulge_mm": vac["bulge_mm"],
        "method": p.dewarp.method, "residual_px": residual_px, "reprojection": reproj,
        "paper_table3": PAPER_TABLE3, "H_cam1_to_cam2": h12_report,
        "n_pairs": {"fit": n_pairs["fit"]["cam1"], "test": n_pairs["test"]["cam1"],
                    "stereo": len(px1), "stereo_board_not_found": n_missing},
        "test_set": src["test_source"], "stereo_set": src["stereo_source"],
        "board": {"inner_corners": list(ic), "square_mm": sq}, "image_size": list(image_size),
        "dropped_pairs": dropped, "reoriented_stereo_pairs": reoriented}
    verdict = dewarp_verdict(summary, upstream_verdict=_upstream_verdict(ctx))
    summary = DewarpSummary(verdict=verdict["verdict"], verdict_reasons=verdict["reasons"],
                            **summary)
    if p.is_twin:
        summary.twin_truth = score.dewarp_truth(
            src["twin"]["truth"], H=H, test_vacuum_corners=corners["test"]["vacuum"],
            calib=calib, inner_corners=ic, square_mm=sq)
    files["residuals"] = write_table(ctx.data / "02_residuals.csv", residuals, provenance=prov)
    files["summary"] = write_json(ctx.data / "02_summary.json", summary.to_dict(),
                                  provenance=prov)
    return DewarpRun(H, H_by, H12, residuals, heldout, summary, files)


def _upstream_verdict(ctx: Context):
    path = ctx.data / "01_summary.json"
    try:
        return read_json(path).get("verdict") if path.is_file() else None
    except Exception:  # an unreadable upstream summary is reported by load_selected's users
        return None


#: Limits of :func:`dewarp_verdict`: (ok up to, poor up to); beyond: failed.
DEWARP_VERDICT_LIMITS = {"after_mean_px": (0.5, 2.0), "with_dewarp_mean_pct": (2.0, 5.0)}


def dewarp_verdict(summary: dict, *, upstream_verdict: str | None = None) -> dict:
    """ok / poor / failed for the dewarping of stage 02.

    Graded: each camera's mean residual after the homography on the fresh pairs [px] (and it
    must be below the residual before, when that is above the ok limit), the held-out adjacent-corner error with dewarping [% of
    the square], and the stage-01 verdict (a poor calibration makes a poor dewarp check at best).

    Returns
    -------
    dict
        ``verdict`` and ``reasons`` (one line per measure that is not ok).
    """
    worst, reasons = 0, []

    def grade(v, lim, text):
        nonlocal worst
        g = 0 if v <= lim[0] else 1 if v <= lim[1] else 2
        if not np.isfinite(v):
            g = 2
        if g:
            reasons.append(f"{text} ({'poor' if g == 1 else 'failed'}: ok up to {lim[0]:g}, "
                           f"poor up to {lim[1]:g})")
        worst = max(worst, g)

    for c, r in summary["residual_px"].items():
        grade(r["after"]["mean"], DEWARP_VERDICT_LIMITS["after_mean_px"],
              f"{c}: mean residual after the homography {r['after']['mean']:.3g} px")
        # a warp below the ok residual cannot be told from detection noise: nothing to reduce
        if r["before"]["mean"] > DEWARP_VERDICT_LIMITS["after_mean_px"][0] \
                and not r["after"]["mean"] < r["before"]["mean"]:
            worst = max(worst, 1)
            reasons.append(f"{c}: the homography does not reduce the residual "
                           f"({r['before']['mean']:.3g} -> {r['after']['mean']:.3g} px)")
    w = summary["reprojection"]["with_dewarp"]["mean_pct"]
    grade(w, DEWARP_VERDICT_LIMITS["with_dewarp_mean_pct"],
          f"held-out mean |error| with dewarping {w:.3g} % of the square")
    if upstream_verdict in ("poor", "failed"):
        worst = max(worst, 1 if upstream_verdict == "poor" else 2)
        reasons.append(f"the stage-01 calibration verdict is {upstream_verdict}")
    return {"verdict": ["ok", "poor", "failed"][worst], "reasons": reasons}


def verdict_markdown(summary: dict) -> str:
    """The dewarp verdict as a bold Markdown line with its reasons and the dropped pairs."""
    out = [f"**Dewarp verdict: {summary['verdict'].upper()}** ({summary['n_pairs']['fit']} fit, "
           f"{summary['n_pairs']['test']} fresh and {summary['n_pairs']['stereo']} stereo pairs)"]
    out += [f"- {r}" for r in summary["verdict_reasons"]]
    out += [f"- dropped: {d}" for d in summary.get("dropped_pairs", [])[:10]]
    if summary.get("reoriented_stereo_pairs"):
        out.append("- re-oriented stereo pairs: " + ", ".join(summary["reoriented_stereo_pairs"]))
    return "\n".join(out)


def load_dewarp(ctx: Context) -> dict:
    """The homographies of stage 02 as numpy arrays (for later stages).

    Returns
    -------
    dict
        ``H``, ``H_lstsq``, ``H_ransac``: {"cam1", "cam2": (3, 3) ndarray} (m = H m');
        ``H_cam1_to_cam2``: (3, 3) ndarray; ``image_size``: (width, height); ``method``.
    """
    path = ctx.data / "dewarp.json"
    if not path.is_file():
        raise ChainError(f"{path}: not found; run notebook 02 (dewarp residuals) for condition "
                         f"{ctx.params.condition.name} first")
    from ._common import check_fresh
    check_fresh(ctx, path, "02")
    d = read_json(path)
    try:
        out = {k: {c: np.asarray(d[k][c], float) for c in CAMS}
               for k in ("H", "H_lstsq", "H_ransac")}
        out["H_cam1_to_cam2"] = np.asarray(d["H_cam1_to_cam2"], float)
        out["image_size"] = tuple(int(v) for v in d["image_size"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ChainError(f"{path}: malformed ({exc!r}); re-run notebook 02") from None
    out["method"] = d.get("method", "ransac")
    return out


# --------------------------------------------------------------------------------------------
# notebook helpers
# --------------------------------------------------------------------------------------------

def table3_rows(summary: dict) -> pd.DataFrame:
    """The four total-reprojection rows of Table 3, this run next to the paper."""
    r, pp = summary["reprojection"], PAPER_TABLE3
    idx, rows = [], []
    for k, label in (("with_dewarp", "with dewarping"), ("without_dewarp", "without dewarping")):
        for stat in ("mean", "max"):
            idx.append(f"{stat} total reprojection error ({label})")
            rows.append({"this run [mm]": r[k][f"{stat}_mm"], "this run [%]": r[k][f"{stat}_pct"],
                         "paper [mm]": pp[k][f"{stat}_mm"], "paper [%]": pp[k][f"{stat}_pct"]})
    return pd.DataFrame(rows, index=idx).round(4)


def residual_table(summary: dict, *, digits: int = 3) -> pd.DataFrame:
    """Residuals before/after per camera, estimator and set [px] (mean and max)."""
    rows = []
    for c, r in summary["residual_px"].items():
        for m in ESTIMATORS:
            for s in ("fit", "test"):
                x = r[m][s]
                rows.append({"camera": c, "estimator": m, "set": s,
                             "before_mean_px": x["before"]["mean"],
                             "before_max_px": x["before"]["max"],
                             "after_mean_px": x["after"]["mean"],
                             "after_max_px": x["after"]["max"], "n_points": x["n_points"],
                             "n_inliers": x["n_inliers"]})
    return pd.DataFrame(rows).round(digits).set_index(["camera", "estimator", "set"])


def _summary_row(summary: dict | None, params) -> dict:
    from ..synth.vacuum import vacuum_state
    row = {"condition": params.condition.name, "sigma_ratio": params.condition.sigma_ratio,
           "available": summary is not None}
    if summary is None:
        v = vacuum_state(params) if params.is_twin else None
        row.update({"delta_p_pa": None if v is None else v["delta_p_pa"],
                    "bulge_mm": None if v is None else v["bulge_mm"]})
        return row
    rp, rr = summary["residual_px"], summary["reprojection"]
    row.update({"delta_p_pa": summary["delta_p_pa"], "bulge_mm": summary["bulge_mm"],
                "before_mean_px": float(np.mean([rp[c]["before"]["mean"] for c in CAMS])),
                "after_mean_px": float(np.mean([rp[c]["after"]["mean"] for c in CAMS])),
                "without_mean_mm": rr["without_dewarp"]["mean_mm"],
                "with_mean_mm": rr["with_dewarp"]["mean_mm"],
                "without_max_mm": rr["without_dewarp"]["max_mm"],
                "with_max_mm": rr["with_dewarp"]["max_mm"]})
    tt = summary.get("twin_truth", {}).get("reprojection_true_corners")
    if tt:
        row.update({"true_corners_without_mean_mm": tt["without_dewarp"]["mean_mm"],
                    "true_corners_with_mean_mm": tt["with_dewarp"]["mean_mm"]})
    return row


def compare_conditions(ctx: Context, result: DewarpRun | None = None) -> pd.DataFrame:
    """This condition and those of ``compare`` side by side, from their ``02_summary.json``.

    Other conditions are read, never computed: a condition whose run has no summary gets a row
    with ``available`` False (its pressure and bulge from its params). Rows sorted by sigma ratio
    (descending: the vacuum grows down the table).
    """
    own = result.summary.to_dict() if result is not None else read_json(
        ctx.data / "02_summary.json", what="02_summary.json", produced_by="notebook 02")
    rows = [_summary_row(own, ctx.params)]
    runs = ctx.run.parent
    for other in ctx.compare_params():
        path = other.run_dir(runs) / "data" / "02_summary.json"
        rows.append(_summary_row(read_json(path) if path.is_file() else None, other))
    return (pd.DataFrame(rows).sort_values("sigma_ratio", ascending=False)
            .reset_index(drop=True))


def check_facts(result: DewarpRun) -> dict:
    """Facts for nbval: counts and comparisons that do not depend on last digits."""
    s = result.summary
    rp, rr = s.residual_px, s.reprojection
    facts = {"n_fit_pairs": s.n_pairs["fit"], "n_test_pairs": s.n_pairs["test"],
             "n_stereo_pairs": s.n_pairs["stereo"],
             "H_is_3x3": all(np.shape(h) == (3, 3) for h in result.H.values()),
             "after_below_before": {c: rp[c]["after"]["mean"] < rp[c]["before"]["mean"]
                                    for c in CAMS},
             "with_dewarp_bias_below_without": abs(rr["with_dewarp"]["mean_signed_mm"])
             < abs(rr["without_dewarp"]["mean_signed_mm"]),
             "H12_inlier_share_above_half": s.H_cam1_to_cam2["n_inliers"]
             > 0.5 * s.H_cam1_to_cam2["n_points"],
             "verdict": s.verdict, "n_pairs_dropped": len(s.dropped_pairs)}
    tt = (s.twin_truth or {}).get("reprojection_true_corners")
    if tt:
        facts["true_corners_with_below_without"] = (tt["with_dewarp"]["mean_mm"]
                                                    < tt["without_dewarp"]["mean_mm"])
    return facts
