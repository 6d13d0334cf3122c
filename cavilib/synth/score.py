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

