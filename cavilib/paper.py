"""The paper's numbers in one table, and this run's values held against them.

``PAPER`` holds every number the paper states for the quantities cavilib measures: Table 3,
§4.1 (chordwise distributions and Fig. 12 of conditions A, B, C) and §4.2 (time-resolved single
bubbles, R-P fit). Each row gives the value, the range it is compared with, the unit, where the
paper says it, and how the range was read (``basis``):

- ``stated``: the paper gives the range itself ("between 3 % and 7 % of the chord");
- ``approx``: the paper says "approximately"/"about"/"close to": the range is the value
  +- ``APPROX_TOL`` of its own size (fractions of the chord: +- ``APPROX_TOL_X_C`` of the chord);
- ``bound``: the paper gives a bound ("over five hundred");
- ``error``: an estimated error of Table 3, which a run meets when it is no larger than
  ``ERROR_FACTOR`` times the paper's (a smaller error is no disagreement).

:func:`compare_to_paper` turns ``{key: value}`` into the comparison table the notebooks end
with; the ``*_values`` helpers read those values from the stage summaries, and
:func:`table3` assembles the whole of Table 3 from the summaries of stages 01, 02 and 04.
"""
from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np
import pandas as pd

from .errors import InputError

__all__ = ["PAPER", "APPROX_TOL", "APPROX_TOL_X_C", "ERROR_FACTOR", "MAX_SMOOTH_BINS",
           "median_maximum_x_c", "compare_to_paper",
           "calibration_values", "dewarp_values", "resolution_element_mm2", "cavities_values",
           "bubbles_values", "rp_values", "table3", "TABLE3_KEYS", "condition_letter",
           "outside_reasons", "compared_summaries"]

#: relative half-width of the range of an "approximately" value
APPROX_TOL = 0.2
#: half-width of the range of an "about x % of the chord" position [x/c]
APPROX_TOL_X_C = 0.03
#: a Table 3 error is met when the run's is at most this many times the paper's
ERROR_FACTOR = 2.0
#: bins of the running mean through which the maximum of the median curve is read
#: (:func:`cavities_values`)
MAX_SMOOTH_BINS = 3

# key, value, low, high, unit, basis, source, quantity
_ROWS = [
    # Table 3 (§3.6)
    ("table3.calibration_mean_mm", 0.016, None, None, "mm", "error", "Table 3",
     "mean calibration error"),
    ("table3.calibration_mean_pct", 0.32, None, None, "%", "error", "Table 3",
     "mean calibration error (of the square)"),
    ("table3.calibration_max_mm", 0.095, None, None, "mm", "error", "Table 3",
     "max calibration error"),
    ("table3.calibration_max_pct", 1.89, None, None, "%", "error", "Table 3",
     "max calibration error (of the square)"),
    ("table3.with_dewarp_mean_mm", 0.016, None, None, "mm", "error", "Table 3",
     "mean total reprojection error, with dewarping"),
    ("table3.with_dewarp_mean_pct", 0.32, None, None, "%", "error", "Table 3",
     "mean total reprojection error, with dewarping (of the square)"),
    ("table3.with_dewarp_max_mm", 0.098, None, None, "mm", "error", "Table 3",
     "max total reprojection error, with dewarping"),
    ("table3.with_dewarp_max_pct", 1.97, None, None, "%", "error", "Table 3",
     "max total reprojection error, with dewarping (of the square)"),
    ("table3.without_dewarp_mean_mm", 0.021, None, None, "mm", "error", "Table 3",
     "mean total reprojection error, without dewarping"),
    ("table3.without_dewarp_mean_pct", 0.41, None, None, "%", "error", "Table 3",
     "mean total reprojection error, without dewarping (of the square)"),
    ("table3.without_dewarp_max_mm", 0.106, None, None, "mm", "error", "Table 3",
     "max total reprojection error, without dewarping"),
    ("table3.without_dewarp_max_pct", 2.12, None, None, "%", "error", "Table 3",
     "max total reprojection error, without dewarping (of the square)"),
    ("table3.resolution_mm2", 0.036, None, None, "mm²", "error", "Table 3",
     "camera resolution sensitivity (foil area of one pixel)"),
    # §4.1.1, condition A (sigma_v / sigma_vi = 0.97), Fig. 9 and Fig. 12
    ("A.inception_x_c", 0.05, 0.03, 0.07, "x/c", "stated", "§4.1.1, Fig. 9",
     "cavitation onset"),
    ("A.max_x_c", 0.29, 0.27, 0.31, "x/c", "stated", "§4.1.1, Fig. 9",
     "maximum of the cavity size"),
    ("A.collapse_x_c", 0.35, None, None, "x/c", "approx", "§4.1.1, Figs. 9, 12",
     "collapse (sharp decrease of the size)"),
    ("A.extent_end_x_c", 0.43, None, None, "x/c", "approx", "§4.1.1 (rebounds up to 43 %), Fig. 12",
     "downstream end of the cavitation extent"),
    ("A.ica_tca", 0.10, None, None, "1", "approx", "§4.1.1, Fig. 12", "I_ca/T_ca"),
    # §4.1.2, condition B (0.93), Fig. 10 and Fig. 12
    ("B.max_x_c", 0.36, None, None, "x/c", "approx", "§4.1.2, Fig. 10",
     "maximum of the cavity size (centroids)"),
    ("B.collapse_x_c", 0.40, None, None, "x/c", "approx", "§4.1.2, Figs. 10, 12",
     "collapse band of the agglomerates"),
    ("B.extent_end_x_c", 0.60, None, None, "x/c", "approx", "§4.1.2 (structures vanish at 60 %), Fig. 12",
     "downstream end of the cavitation extent"),
    ("B.ica_tca", 0.25, None, None, "1", "approx", "§4.1.2, Fig. 12", "I_ca/T_ca"),
    # §4.1.3, condition C (0.89), Fig. 11 and Fig. 12
    ("C.agglomerate_start_x_c", 0.22, None, None, "x/c", "approx", "§4.1.3, Fig. 11",
     "upstream edge of the agglomerate"),
    ("C.collapse_x_c", 0.70, None, None, "x/c", "approx", "§4.1.3, Figs. 11, 12",
     "collapse at the agglomerate's downstream edge"),
    ("C.extent_end_x_c", 0.78, None, None, "x/c", "approx", "§4.1.3 (shed vortices up to 78 %), Fig. 12",
     "downstream end of the cavitation extent"),
    ("C.ica_tca", 0.95, 0.95 * (1 - APPROX_TOL / 4), 1.0, "1", "approx", "§4.1.3, Fig. 12",
     "I_ca/T_ca (\"close to 95 %\")"),
    # §4.2, condition A, time-resolved single bubbles
    ("bubbles.n_single", 500, 500, np.inf, "1", "bound", "§4.2", "single bubbles tracked"),
    ("bubbles.smallest_max_area_mm2", 10.0, None, None, "mm²", "approx", "§4.2, Fig. 15",
     "smallest single bubble (maximum extension)"),
    ("bubbles.max_over_mean_max_area", 3.0, None, None, "1", "approx", "§4.2, Fig. 15",
     "largest maximum extension over the mean"),
    ("rp.R0_mm", 0.3, None, None, "mm", "approx", "§4.2, Eq. 6", "fitted initial radius R0"),
    # §4.2 and Fig. 13: the single bubbles against the R-P model (notebook 06); positions of the
    # measured single bubbles are held against condition A's §4.1.1 values, with which §4.2 says
    # the model agrees
    ("rp.x_max_x_c", 0.29, 0.27, 0.31, "x/c", "stated", "§4.1.1 (27-31 %), §4.2 (R-P agrees)",
     "single bubbles' maximum (median)"),
    ("rp.collapse_x_c", 0.35, None, None, "x/c", "approx", "§4.1.1 (~35 %), §4.2 (R-P agrees)",
     "single bubbles' first collapse (median)"),
    ("rp.rebound_end_x_c", 0.43, None, None, "x/c", "approx", "§4.1.1 (up to 43 %), §4.2",
     "end of the rebounds (90th percentile over the bubbles with one)"),
    ("rp.model_inflection_x_c", 0.17, None, None, "x/c", "approx", "§4.2",
     "model growth's change of concavity"),
    ("rp.max_area_model_over_measured", 1.0, None, None, "1", "approx",
     "§4.2 (good agreement of the maximum size)", "model / measured median maximum area"),
    ("rp.share_one_rebound", 0.5, 0.5, 1.0, "1", "bound", "§4.2 (one rebound in most experiments)",
     "share of the rebounding bubbles with exactly one rebound"),
    ("rp.model_rebounds", 2.0, 2.0, np.inf, "1", "bound", "§4.2 (more rebounds in the model)",
     "model rebounds within the measured range"),
]


def _build() -> pd.DataFrame:
    df = pd.DataFrame(_ROWS, columns=["key", "value", "low", "high", "unit", "basis", "source",
                                      "quantity"]).set_index("key")
    df[["value", "low", "high"]] = df[["value", "low", "high"]].astype(float)
    for key, r in df.iterrows():
        if np.isfinite(r["low"]):
            continue
        if r["basis"] == "approx":
            tol = APPROX_TOL_X_C if r["unit"] == "x/c" else APPROX_TOL * abs(r["value"])
            df.loc[key, ["low", "high"]] = [r["value"] - tol, r["value"] + tol]
        elif r["basis"] == "error":
            df.loc[key, ["low", "high"]] = [0.0, ERROR_FACTOR * r["value"]]
    return df


#: the paper's values: index ``key``; columns value, low, high, unit, basis, source, quantity
PAPER = _build()

#: Table 3's rows in the paper's order
TABLE3_KEYS = [k for k in PAPER.index if k.startswith("table3.")]


def condition_letter(name: str) -> str:
    """The paper's condition (A, B, C) of a run name: ``ci`` is A's twin, ``ci_B`` B's."""
    n = str(name)
    if n in ("A", "B", "C"):
        return n
    if n == "ci":
        return "A"
    for c in ("B", "C"):
        if n.endswith("_" + c):
            return c
    return "A"


def compare_to_paper(summary_values: Mapping[str, float], keys: Iterable[str] | None = None,
                     *, digits: int = 4) -> pd.DataFrame:
    """This run's values against the paper's, one row per key.

    Parameters
    ----------
    summary_values : mapping
        ``{key: value}`` with keys of :data:`PAPER` (e.g. ``"A.ica_tca"``); ``None`` or NaN
        for a value this run could not measure.
    keys : iterable of str, optional
        The rows, in order; default: the keys of ``summary_values``.
    digits : int
        Rounding of the numeric columns.

    Returns
    -------
    DataFrame
        Index ``key``; columns ``quantity``, ``unit``, ``paper``, ``range`` (text),
        ``this run``, ``difference`` (this run - paper, in the unit), ``within`` (bool, or
        ``None`` when not measured), ``basis``, ``source``.

    Raises
    ------
    InputError
        A key is not in :data:`PAPER`.
    """
    keys = list(summary_values) if keys is None else list(keys)
    unknown = [k for k in keys if k not in PAPER.index]
    if unknown:
        raise InputError(f"compare_to_paper: unknown key(s) {unknown}; the paper's keys are in "
                         "cavilib.paper.PAPER.index")
    rows = []
    for k in keys:
        r = PAPER.loc[k]
        v = summary_values.get(k)
        v = np.nan if v is None else float(v)
        ok = None if not np.isfinite(v) else bool(r["low"] - 1e-12 <= v <= r["high"] + 1e-12)
        hi = "∞" if not np.isfinite(r["high"]) else f"{r['high']:.4g}"
        rows.append({"key": k, "quantity": r["quantity"], "unit": r["unit"],
                     "paper": r["value"], "range": f"[{r['low']:.4g}, {hi}]",
                     "this run": v, "difference": v - r["value"], "within": ok,
                     "basis": r["basis"], "source": r["source"]})
    out = pd.DataFrame(rows).set_index("key")
    out[["paper", "this run", "difference"]] = out[["paper", "this run", "difference"]].round(digits)
    return out


# --------------------------------------------------------------------------------------------
# values from the stage summaries
# --------------------------------------------------------------------------------------------

def calibration_values(summary01: Mapping) -> dict:
    """Table 3's calibration rows from ``01_summary.json`` (the selected model, held-out)."""
    s = summary01["models"][str(summary01["selected_model"])]["heldout"]
    sq = float(summary01["square_mm"])
    return {"table3.calibration_mean_mm": s["mean_abs_mm"],
            "table3.calibration_mean_pct": 100.0 * s["mean_abs_mm"] / sq,
            "table3.calibration_max_mm": s["max_mm"],
            "table3.calibration_max_pct": s["max_pct"]}


def dewarp_values(summary02: Mapping) -> dict:
    """Table 3's total reprojection rows from ``02_summary.json``."""
    r = summary02["reprojection"]
    out = {}
    for k in ("with_dewarp", "without_dewarp"):
        for stat in ("mean", "max"):
            out[f"table3.{k}_{stat}_mm"] = r[k][f"{stat}_mm"]
            out[f"table3.{k}_{stat}_pct"] = r[k][f"{stat}_pct"]
    return out


def resolution_element_mm2(summary04: Mapping) -> float | None:
    """The resolution element of Table 3 ("camera resolution sensitivity") [mm²].

    The one definition used throughout: the area of the foil surface imaged by one pixel, for
    the coarser of the two cameras (a surface point counts only where both views see it):
    ``04_summary.json``'s ``resolution_element_mm2`` (per cell of the surface grid, its area
    over the area of its image, median over the cells both cameras see; see
    :func:`cavilib.stages.cavities.resolution_element_mm2`). The surface grid's own element
    (notebook 03, ``foil.surface.dx_mm * dy_mm``) is a sampling choice, not a resolution.
    """
    fp = summary04.get("resolution_element_mm2") or {}
    vals = [float(v) for v in fp.values() if v is not None]
    return max(vals) if vals else None


def median_maximum_x_c(x_c_mid, median) -> float | None:
    """x/c of the maximum of a chordwise median curve, read off its running mean over
    :data:`MAX_SMOOTH_BINS` adjacent bins (see :func:`cavities_values`) [-].

    Parameters
    ----------
    x_c_mid : (B,) array
        Bin centres [-], in chordwise order.
    median : (B,) array
        The bins' median cavity area [mm²]; NaN / None for an empty bin.

    Returns
    -------
    float or None
        None when no bin has a median.
    """
    med = pd.Series(np.array([np.nan if v is None else v for v in median], float))
    if not np.isfinite(med).any():
        return None
    smooth = med.rolling(MAX_SMOOTH_BINS, center=True, min_periods=1).mean().where(
        np.isfinite(med))
    return float(np.asarray(x_c_mid, float)[int(smooth.idxmax())])


def cavities_values(summary04: Mapping, *, condition: str | None = None) -> dict:
    """§4.1 / Fig. 12 values of one condition from its ``04_summary.json``.

    ``condition``: the paper's condition the run stands for (default: from its name, see
    :func:`condition_letter`). Keys ``<C>.ica_tca``, ``<C>.extent_end_x_c``,
    ``<C>.collapse_x_c`` (the middle of the collapse region), and for A ``A.inception_x_c``
    (start of the extent) and ``A.max_x_c`` (the maximum of the chordwise median cavity area,
    smoothed over ``MAX_SMOOTH_BINS`` bins), for B ``B.max_x_c``, for C
    ``C.agglomerate_start_x_c`` (where the occupancy first exceeds half its maximum).

    The maximum is read off the median curve as the paper reads it off Fig. 9, not off one
    bin: a bin's median of ~100 cavities scatters by about 10 % (the interquartile range is
    about the median itself), as much as the curve changes over 0.04 of the chord near its
    top, so the raw per-bin argmax picks a bin of the plateau at random. The running mean
    over ``MAX_SMOOTH_BINS`` adjacent bins (0.06 of the chord with 50 bins) keeps the curve's
    shape and averages the scatter.
    """
    c = condition or condition_letter(summary04.get("condition", "A"))
    ext = summary04.get("extent_x_c") or [np.nan, np.nan]
    col = summary04.get("collapse_region")
    out = {f"{c}.ica_tca": summary04.get("ica_tca_mean"),
           f"{c}.extent_end_x_c": ext[1],
           f"{c}.collapse_x_c": None if not col else 0.5 * (col[0] + col[1])}
    ch = pd.DataFrame(summary04.get("chordwise") or [])
    x_max = None
    if len(ch) and "median" in ch.columns and np.isfinite(ch["median"].astype(float)).any():
        xc = ch["x_c_mid"] if "x_c_mid" in ch.columns else 0.5 * (ch["x_c_lo"] + ch["x_c_hi"])
        x_max = median_maximum_x_c(xc, ch["median"])
    if c == "A":
        out["A.inception_x_c"] = ext[0]
        out["A.max_x_c"] = x_max
    elif c == "B":
        out["B.max_x_c"] = x_max
    elif c == "C":
        prof = summary04.get("occupancy_profile") or {}
        occ = np.array([np.nan if v is None else v for v in prof.get("occupancy", [])], float)
        if occ.size and np.isfinite(occ).any():
            k = int(np.argmax(np.nan_to_num(occ) >= 0.5 * np.nanmax(occ)))
            out["C.agglomerate_start_x_c"] = float(prof["x_c_mid"][k])
    return out


def bubbles_values(summary05: Mapping, features: pd.DataFrame | None = None) -> dict:
    """§4.2 values from ``05_summary.json`` (and the per-bubble features, if given)."""
    out = {"bubbles.n_single": summary05.get("n_single_bubbles")}
    f = features
    if f is not None and len(f) and "max_area_mm2" in f:
        m = f["max_area_mm2"].astype(float)
        out["bubbles.smallest_max_area_mm2"] = float(m.min())
        out["bubbles.max_over_mean_max_area"] = float(m.max() / m.mean())
    else:
        feats = summary05.get("features", {}).get("max_area_mm2", {})
        if "min" in feats:
            out["bubbles.smallest_max_area_mm2"] = feats["min"]
    return out


def rp_values(summary06: Mapping, events: pd.DataFrame | None = None) -> dict:
    """§4.2 values (the ``rp.*`` keys) from ``06_summary.json``.

    Parameters
    ----------
    summary06 : mapping
        Stage 06's summary (``result.summary`` or the file).
    events : DataFrame, optional
        Stage 06's per-bubble events (``result.events``: ``x_end, n_rebounds``) for the end of
        the rebounds; without them that row is not measured.

    Returns
    -------
    dict
        ``{key: value}`` for :func:`compare_to_paper` (None where not measured).
    """
    s = summary06
    reb = s.get("rebounds", {})
    hist = {int(k): int(v) for k, v in (reb.get("measured", {}).get("count_histogram") or {}).items()}
    n_reb = sum(v for k, v in hist.items() if k >= 1)
    am, ae = s.get("area_max_model_mm2"), (s.get("area_max_measured_mm2") or {}).get("median")
    out = {"rp.R0_mm": s.get("R0_fit_mm"), "rp.x_max_x_c": s.get("x_c_max_measured"),
           "rp.collapse_x_c": s.get("x_c_collapse_measured"), "rp.rebound_end_x_c": None,
           "rp.model_inflection_x_c": s.get("growth", {}).get("x_inflection_model"),
           "rp.max_area_model_over_measured": am / ae if am and ae else None,
           "rp.share_one_rebound": hist.get(1, 0) / n_reb if n_reb else None,
           "rp.model_rebounds": reb.get("model", {}).get("count_within_measured_range")}
    if events is not None and len(events) and {"x_end", "n_rebounds"} <= set(events.columns):
        x = events.loc[events["n_rebounds"] >= 1, "x_end"].to_numpy(float)
        out["rp.rebound_end_x_c"] = float(np.percentile(x, 90)) if x.size else None
    return out


def table3(summary01: Mapping, summary02: Mapping, summary04: Mapping, *,
           digits: int = 4) -> pd.DataFrame:
    """The whole of Table 3 in one place: calibration (01), total reprojection (02) and the
    resolution element (04, :func:`resolution_element_mm2`), each against the paper.

    Returns the :func:`compare_to_paper` table of :data:`TABLE3_KEYS`.
    """
    vals = calibration_values(summary01) | dewarp_values(summary02)
    vals["table3.resolution_mm2"] = resolution_element_mm2(summary04)
    return compare_to_paper(vals, TABLE3_KEYS, digits=digits)


# --------------------------------------------------------------------------------------------
# why a value lies outside the paper's range
# --------------------------------------------------------------------------------------------

def _profile(summary04: Mapping) -> tuple[np.ndarray, np.ndarray]:
    prof = summary04.get("occupancy_profile") or {}
    x = np.asarray(prof.get("x_c_mid", []), float)
    occ = np.array([np.nan if v is None else v for v in prof.get("occupancy", [])], float)
    return x, occ


def _truth_note(summary04: Mapping, key: str) -> str:
    """The twin's own truth for ``key`` (empty on real data or without it)."""
    t = summary04.get("twin_truth") or {}
    if key.endswith(".extent_end_x_c") or key.endswith(".inception_x_c"):
        ext = t.get("extent_x_c_true")
        if ext:
            return f"; the twin's truth, by the same rule: extent x/c {ext[0]:.3f}-{ext[1]:.3f}"
    if key.endswith(".ica_tca") and t.get("ica_tca_true") is not None:
        return f"; the twin's truth: {float(t['ica_tca_true']):.3f}"
    if key.endswith(".collapse_x_c") and t.get("collapse_region_true"):
        c = t["collapse_region_true"]
        return f"; the twin's truth: collapse region x/c {c[0]:.3f}-{c[1]:.3f}"
    return ""


#: what the paper says lies downstream of the collapse, per condition (§4.1.1-4.1.3)
_TAIL = {"A": "the rebound clouds of the single bubbles (\"up to 43 %\")",
         "B": "horse-shoe vortices of micro-bubbles released by the agglomerates' collapse band "
              "near 40 %, which vanish at about 60 % (§4.1.2); the twin has no such vortices: "
              "its tail is the single bubbles' rebound clouds, as in A",
         "C": "the cavitating vortices shed by the agglomerate (\"at most up to 78 %\")"}


def _extent_reason(summary04: Mapping, key: str, *, tail_fraction: float) -> str | None:
    x, occ = _profile(summary04)
    ext = summary04.get("extent_x_c")
    if not x.size or not np.isfinite(occ).any() or not ext:
        return None
    ip = int(np.nanargmax(occ))
    peak = float(occ[ip])
    after = np.flatnonzero((np.arange(x.size) > ip) & (np.nan_to_num(occ) < tail_fraction * peak))
    x_tail = float(x[after[0]]) if after.size else float("nan")
    lo, hi = float(PAPER.loc[key, "low"]), float(PAPER.loc[key, "high"])
    n = int(summary04.get("n_frames") or 0)
    tail = _TAIL.get(key.split(".")[0], "")
    common = (f"the extent ends at the last point covered in more than "
              f"cavities.extent_min_fraction of the {n} frames; the occupancy falls below "
              f"{100 * tail_fraction:.0f} % of its peak ({100 * peak:.1f} % at x/c {x[ip]:.2f}) "
              f"at x/c {x_tail:.2f}")
    if float(ext[1]) < lo:
        return (f"{common}. The paper's tail there is {tail}; this run has no cavitation beyond "
                f"x/c {float(ext[1]):.3f}" + _truth_note(summary04, key))
    beyond = (x >= hi) & np.isfinite(occ)
    occ_beyond = float(np.nanmax(occ[beyond])) if beyond.any() else 0.0
    return (f"{common}, so single cavities of the tail set it: the largest, latest bubbles, "
            f"{tail}, and any false detection. Beyond x/c {hi:.2f} the foil is covered in at "
            f"most {100 * occ_beyond:.1f} % of the frames" + _truth_note(summary04, key))


def _ica_bound_reason(summary04: Mapping, key: str) -> str | None:
    x, occ = _profile(summary04)
    if not x.size or not np.isfinite(occ).any():
        return None
    seen = np.isfinite(occ) & (occ > 0)
    k = int(np.argmax(np.nan_to_num(occ) >= 0.5 * np.nanmax(occ)))
    up = seen & (np.arange(x.size) < k)
    rest = seen & ~up
    if not up.any():
        return None
    # I_ca/T_ca over the bins of the cavitating region (equal-width bins, equal weights), with
    # every bin from the agglomerate's start on covered in every frame
    bound = float((occ[up].sum() + rest.sum()) / seen.sum())
    return (f"upstream of the agglomerate (x/c < {x[k]:.2f}) the single bubbles cover on "
            f"average {100 * float(np.mean(occ[up])):.0f} % of the foil, and that region is "
            f"{100 * up.sum() / seen.sum():.0f} % of the cavitating chord: even an agglomerate "
            f"covering the rest in every frame gives I_ca/T_ca <= {bound:.2f}, below the "
            f"paper's {PAPER.loc[key, 'low']:.2f}; the twin's single bubbles are too sparse "
            "there for the paper's value (the paper does not say how densely they cover it)"
            + _truth_note(summary04, key))


def _inception_reason(summary04: Mapping, key: str) -> str | None:
    ch = pd.DataFrame(summary04.get("chordwise") or [])
    if not len(ch) or "n" not in ch.columns or not (ch["n"] > 0).any():
        return None
    r = ch[ch["n"] > 0].iloc[0]
    med = r.get("median")
    size = "" if med is None or not np.isfinite(float(med)) else f", median {float(med):.1f} mm²"
    return (f"cavities are seen from the x/c bin [{r['x_c_lo']:.2f}, {r['x_c_hi']:.2f}] "
            f"on ({int(r['n'])} single cavities{size}); the onset is where the twin's nuclei "
            "reach the wall and become visible (the paper's onset is where the cavities become "
            f"visible, {PAPER.loc[key, 'low']:.2f}-{PAPER.loc[key, 'high']:.2f})"
            + _truth_note(summary04, key))


def _max_reason(summary04: Mapping, key: str, *, plateau: float = 0.9) -> str | None:
    ch = pd.DataFrame(summary04.get("chordwise") or [])
    if not len(ch) or "median" not in ch.columns:
        return None
    med = ch["median"].astype(float)
    if not np.isfinite(med).any():
        return None
    xc = ch["x_c_mid"] if "x_c_mid" in ch.columns else 0.5 * (ch["x_c_lo"] + ch["x_c_hi"])
    x_s = median_maximum_x_c(xc, med)
    k = int(med.idxmax())
    near = ch["n"].iloc[max(k - 1, 0):k + 2] if "n" in ch.columns else pd.Series(dtype=float)
    counts = (f"; the bins there hold {int(near.min())}-{int(near.max())} single cavities each"
              if len(near) else "")
    top = xc[med >= plateau * med.max()]
    shape = (f"a plateau within {100 * (1 - plateau):.0f} % of its peak ({med.max():.1f} mm²) "
             f"from x/c {top.min():.2f} to {top.max():.2f}" if top.max() > top.min() else
             f"a single bin at x/c {float(xc.iloc[k]):.2f} ({med.max():.1f} mm²) above the rest "
             f"by more than {100 * (1 - plateau):.0f} %")
    return (f"the median curve's {MAX_SMOOTH_BINS}-bin running mean peaks at x/c {x_s:.2f}; "
            f"its top is {shape}{counts}, so the position of the maximum is set by the scatter "
            "of the bins' medians, not by a distinct maximum")


def outside_reasons(comparison: pd.DataFrame, summaries: Mapping[str, Mapping], *,
                    tail_fraction: float = 0.05) -> pd.DataFrame:
    """Why this run's values lie outside the paper's ranges, computed from the summaries.

    Parameters
    ----------
    comparison : DataFrame
        A :func:`compare_to_paper` table (index ``key``, column ``within``).
    summaries : mapping
        ``{condition letter: 04_summary.json dict}`` of the runs the comparison read.
    tail_fraction : float
        Share of the occupancy's peak below which its downstream tail is named [-].

    Returns
    -------
    DataFrame
        Index ``key`` (the rows with ``within`` False); columns ``this run``, ``range`` and
        ``reason`` (text with the run's own numbers; "no computed explanation" when none
        applies).
    """
    if "within" not in comparison.columns:
        raise InputError("outside_reasons: `comparison` lacks the `within` column; pass the "
                         "table of cavilib.paper.compare_to_paper()")
    rows = []
    for key, r in comparison.iterrows():
        if r["within"] is not False:
            continue
        cond = key.split(".")[0]
        s = summaries.get(cond)
        reason = None
        if s is not None and key.endswith(".extent_end_x_c"):
            reason = _extent_reason(s, key, tail_fraction=tail_fraction)
        elif s is not None and key == "C.ica_tca":
            reason = _ica_bound_reason(s, key)
        elif s is not None and key == "A.inception_x_c":
            reason = _inception_reason(s, key)
        elif s is not None and key.endswith(".max_x_c"):
            reason = _max_reason(s, key)
        if reason is None and s is not None and _truth_note(s, key):
            reason = _truth_note(s, key).removeprefix("; ")
        rows.append({"key": key, "this run": r["this run"], "range": r["range"],
                     "reason": reason or "no computed explanation"})
    return pd.DataFrame(rows, columns=["key", "this run", "range", "reason"]).set_index("key")


def compared_summaries(ctx, summary04: Mapping) -> dict:
    """``{condition letter: 04_summary.json dict}`` of this run and of the runs of the
    conditions listed under ``compare`` whose notebook 04 has run (for :func:`outside_reasons`)."""
    from .io import read_json
    out = {condition_letter(summary04.get("condition", "A")): summary04}
    try:
        others = ctx.compare_params()
    except Exception:  # noqa: BLE001 - a missing compared file is reported by global_table
        others = []
    for op in others:
        path = op.run_dir(ctx.run.parent) / "data" / "04_summary.json"
        if path.is_file():
            s = read_json(path)
            out.setdefault(condition_letter(s.get("condition", op.condition.name)), s)
    return out
