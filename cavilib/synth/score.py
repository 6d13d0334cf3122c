"""Scoring against the twin's truth: the only module outside the renderers that reads it.

Stages hand their measurements (arrays and DataFrames) and the twin's truth folder to the
functions here, and get back plain dicts of errors for the summary's ``twin_truth`` entry. A
run on a researcher's own files never calls this module.

One section per stage, in chain order.
"""
from __future__ import annotations

# no __all__: every function without a leading underscore is public (keeps the sections apart)

# --- 01 calibration ---------------------------------------------------------------------------


# --- 02 dewarp --------------------------------------------------------------------------------


# --- 03 foil ----------------------------------------------------------------------------------


# --- 04 cavities ------------------------------------------------------------------------------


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
