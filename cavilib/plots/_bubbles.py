"""Figures of notebook 05: single-bubble life cycles, key events, distributions, correlations."""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import pandas as pd

from .. import features as feat
from .. import paper
from ..errors import InputError
from ..tracking import track_isolation_px
from ._style import live_kernel, mark_clipped, new_axes, robust_range

__all__ = ["scale_fit_figure", "lifecycle_strip", "key_events_figure", "feature_distributions",
           "correlation_figure", "track_overview", "track_browser",
           "pick_bubble", "lifecycle_frames", "bubble_life", "single_bubble_positions",
           "bubbles_paper_table", "PAPER_KEYS_05", "FEATURE_LABELS"]

FEATURE_LABELS = {
    "max_area_mm2": ("max cavity extension", "mm²", 1.0),
    "max_rebound_area_mm2": ("max rebound extension", "mm²", 1.0),
    "growth_time_s": ("growth time", "ms", 1e3),
    "collapse_time_s": ("collapse time", "ms", 1e3),
    "rebound_time_s": ("rebound time", "ms", 1e3),
    "lifetime_s": ("total lifetime", "ms", 1e3),
    "growth_slope_mm2_s": ("growth slope", "mm²/ms", 1e-3),
    "speed_m_s": ("cavity speed", "m/s", 1.0),
    # a single-camera run without a scale (stage 05's PX_FEATURES)
    "max_area_px2": ("max cavity extension", "px²", 1.0),
    "max_rebound_area_px2": ("max rebound extension", "px²", 1.0),
    "growth_slope_px2_s": ("growth slope", "px²/ms", 1e-3),
    "speed_px_s": ("cavity speed", "px/ms", 1e-3),
}


def _label(col):
    name, unit, _ = FEATURE_LABELS.get(col, (col, "", 1.0))
    return f"{name} [{unit}]" if unit else name


def _values(df, col):
    _, _, f = FEATURE_LABELS.get(col, (col, "", 1.0))
    return df[col].to_numpy(float) * f


def scale_fit_figure(pairs, scale, ax=None):
    """The fast-stereo pairs: measured mm2 against fast-camera px (left) and the ratio's
    residual about the fitted scale across the image (right)."""
    fig, axes = new_axes(ax, ncols=2, figsize=(9.5, 3.6))
    a, b = axes
    x, y = pairs["x_px"].to_numpy(float), pairs["y_px"].to_numpy(float)
    k = scale.mm2_per_px(x, y)
    a.plot(pairs["area_px"], pairs["area_mm2"], ".", ms=3, alpha=0.6, label="pairs")
    xs = np.linspace(0, float(pairs["area_px"].max()), 200)
    edge = float(getattr(scale, "edge_px", 0.0))
    a.plot(xs, scale.coefficient_mm2_px * np.maximum(np.sqrt(xs) - edge, 0.5) ** 2, "r-", lw=1,
           label=f"{scale.coefficient_mm2_px:.4f} mm²/px at the centre"
                 + (f", edge {edge:+.2f} px" if edge else ""))
    a.set_xlabel("fast camera area [px]")
    a.set_ylabel("stereo area [mm²]")
    a.legend(fontsize=7)
    corr = scale.corrected_px(pairs["area_px"].to_numpy(float)) if hasattr(scale, "corrected_px") \
        else pairs["area_px"].to_numpy(float)
    r = 100 * (pairs["area_mm2"].to_numpy(float) / (corr * k) - 1)
    sc = b.scatter(x, r, c=y, s=6, cmap="viridis")
    b.axhline(0, color="k", lw=0.6)
    b.set_ylim(-60, 60)
    b.set_xlabel("fast image x [px]")
    b.set_ylabel("ratio residual [%]")
    b.set_title(f"scatter {scale.scatter_pct:.1f} % (robust)", fontsize=8)
    fig.colorbar(sc, ax=b, label="y [px]")
    return axes


def lifecycle_strip(crops, ax=None):
    """Fig. 8: a row of crops of one bubble at its key instants.

    Parameters
    ----------
    crops : list of dict
        ``label``, ``t_ms``, ``area_mm2``, ``image`` (e.g.
        :func:`cavilib.stages.bubbles.lifecycle_frames`).
    """
    n = len(crops)
    fig, axes = new_axes(ax, ncols=n, figsize=(1.9 * n, 2.3))
    axes = np.atleast_1d(axes)
    lo = min(float(np.percentile(c["image"], 1)) for c in crops)
    hi = max(float(np.percentile(c["image"], 99.5)) for c in crops)
    for a, c in zip(axes, crops):
        a.imshow(c["image"], cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
        area, unit = c.get("area", c.get("area_mm2")), c.get("area_unit", "mm²")
        a.set_title(f"{c['label']}\n{c['t_ms']:.2f} ms, {area:.1f} {unit}", fontsize=8)
        a.set_xticks([]), a.set_yticks([])
    return axes


def key_events_figure(life, speed, events, *, truth_life=None, units=None, ax=None):
    """Fig. 14: one bubble's area with its key events (top) and its speed (bottom), the
    unreliable part of the speed shaded.

    Parameters
    ----------
    life : DataFrame
        ``t_s``, ``area_mm2`` of the bubble.
    speed : DataFrame
        :func:`cavilib.features.speed_curve` output (``t_s``, ``speed_m_s``, ``reliable``).
    events : KeyEvents
    truth_life : DataFrame, optional
        The true bubble's ``t_s``, ``area_mm2`` (twin), drawn thin.
    units : dict, optional
        Stage 05's ``summary["units"]``; a pixel run (``area: px2``) plots ``area_px`` and
        ``speed_px_s``. Default: mm2 and m/s.
    """
    px = units is not None and units.get("area") == "px2"
    acol, scol = ("area_px", "speed_px_s") if px else ("area_mm2", "speed_m_s")
    fig, axes = new_axes(ax, nrows=2, figsize=(6.4, 5.2), sharex=True)
    a, s = axes
    t0 = float(life["t_s"].min())
    tm = lambda t: 1e3 * (np.asarray(t, float) - t0)
    a.plot(tm(life["t_s"]), life[acol], ".-", color="tab:blue", lw=1, ms=3,
           label="measured (fast camera)" if units is not None and units.get("scale") != "stereo"
           else "measured (fast camera, scaled by the stereo pair)")
    if truth_life is not None and len(truth_life):
        a.plot(tm(truth_life["t_s"]), truth_life["area_mm2"], color="0.4", lw=0.8,
               label="twin truth")
    ev = [("max", events.t_max_s, events.area_max_mm2, "tab:red"),
          ("collapse", events.t_collapse_s, events.area_collapse_mm2, "tab:purple")]
    if events.has_rebound:
        ev.append(("rebound max", events.t_rebound_s, events.area_rebound_mm2, "tab:orange"))
    for name, t, v, c in ev:
        a.plot(tm(t), v, "o", color=c, ms=7, label=name)
        a.axvline(tm(t), color=c, lw=0.6, ls=":")
    a.annotate("", xy=(tm(events.t_max_s), events.area_max_mm2 * 1.06),
               xytext=(tm(events.t_start_s), events.area_max_mm2 * 1.06),
               arrowprops=dict(arrowstyle="<->", color="tab:red", lw=0.8))
    a.text(tm(0.5 * (events.t_start_s + events.t_max_s)), events.area_max_mm2 * 1.09,
           "growth time", ha="center", fontsize=8, color="tab:red")
    a.annotate("", xy=(tm(events.t_collapse_s), events.area_max_mm2 * 0.5),
               xytext=(tm(events.t_max_s), events.area_max_mm2 * 0.5),
               arrowprops=dict(arrowstyle="<->", color="tab:purple", lw=0.8))
    a.text(tm(0.5 * (events.t_max_s + events.t_collapse_s)), events.area_max_mm2 * 0.53,
           "collapse time", ha="center", fontsize=8, color="tab:purple")
    a.set_ylabel("area [px²]" if px else "area [mm²]")
    a.set_ylim(0, events.area_max_mm2 * 1.2)
    a.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)
    st = tm(speed["t_s"])
    s.plot(st, speed[scol], ".-", color="tab:green", lw=1, ms=3)
    bad = ~speed["reliable"].to_numpy(bool)
    if bad.any():
        dt = np.median(np.diff(st)) if st.size > 1 else 0.1
        starts = np.flatnonzero(bad & ~np.r_[False, bad[:-1]])
        ends = np.flatnonzero(bad & ~np.r_[bad[1:], False])
        for i0, i1 in zip(starts, ends):
            s.axvspan(st[i0] - dt / 2, st[i1] + dt / 2, color="0.85", zorder=0)
        s.plot([], [], "s", color="0.85", label="unreliable (shape change)")
        s.legend(fontsize=7, loc="best")
    rel = speed[scol].to_numpy(float)[~bad]
    if rel.size:
        s.axhline(rel.mean(), color="tab:green", ls="--", lw=0.8)
        s.set_ylim(0, max(2.0 * rel.mean(), 1.0))
    s.set_ylabel("speed [px/s]" if px else "speed [m/s]")
    s.set_xlabel("time since first detection [ms]")
    return axes


def feature_distributions(features, *, columns=None, truth=None, ax=None, bins=20):
    """Fig. 15: the distribution of each Table 4 feature over the single bubbles.

    ``truth`` (optional, twin): the true features of the same bubbles, drawn as a step line.
    """
    cols = list(columns or [c for c in FEATURE_LABELS if c in features.columns])
    ncols = 4
    nrows = int(np.ceil(len(cols) / ncols))
    fig, axes = new_axes(ax, nrows=nrows, ncols=ncols, figsize=(11, 2.6 * nrows))
    axes = np.atleast_1d(axes).ravel()
    for a, c in zip(axes, cols):
        v = _values(features, c)
        v = v[np.isfinite(v)]
        if v.size == 0:
            a.set_visible(False)
            continue
        lo, hi, n_out = robust_range(v)
        edges = np.linspace(lo, hi, bins + 1)
        a.hist(np.clip(v, lo, hi), bins=edges, color="tab:blue", alpha=0.75, label="measured")
        if truth is not None and c in truth:
            tv = _values(truth, c)
            tv = tv[np.isfinite(tv)]
            a.hist(np.clip(tv, lo, hi), bins=edges, histtype="step", color="k", lw=1,
                   label="truth")
        a.set_xlim(lo, hi)
        mark_clipped(a, n_out, axis="x", what="bubbles",
                     max_value=float(v.max()), unit=FEATURE_LABELS.get(c, ("", ""))[1])
        a.axvline(np.mean(v), color="tab:red", lw=1)
        a.set_xlabel(_label(c), fontsize=8)
        a.tick_params(labelsize=7)
    for a in axes[len(cols):]:
        a.set_visible(False)
    for a in axes[:len(cols)]:
        a.set_ylabel("bubbles [count]", fontsize=8)
    if truth is not None:
        axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{len(features)} single bubbles; red line: mean; far-out values (beyond the "
                 "upper quartile + 3 IQR) are counted in the last bin and named in red",
                 fontsize=9)
    return axes


def _tidy_matrix(tidy, columns, key):
    M = pd.DataFrame(np.eye(len(columns)), index=columns, columns=columns)
    for fa, fb, r in tidy[["feature_a", "feature_b", key]].itertuples(index=False):
        if fa in M.index and fb in M.index:
            M.loc[fa, fb] = M.loc[fb, fa] = r
    return M


def _matrix_panel(am, M, title):
    im = am.imshow(M.to_numpy(float), vmin=-1, vmax=1, cmap="RdBu_r")
    names = [FEATURE_LABELS.get(c, (c,))[0] for c in M.columns]
    am.set_xticks(range(len(names)), names, rotation=50, ha="right", fontsize=7)
    am.set_yticks(range(len(names)), names, fontsize=7)
    V = M.to_numpy(float)
    for i in range(V.shape[0]):
        for j in range(V.shape[1]):
            if np.isfinite(V[i, j]):
                am.text(j, i, f"{V[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if abs(V[i, j]) > 0.6 else "black")
            else:
                am.text(j, i, "n/a", ha="center", va="center", fontsize=6, color="0.5")
    am.set_title(title, fontsize=9)
    return im


def correlation_figure(features, tidy, matrix=None, *, pairs=None, inliers=None, ax=None):
    """Fig. 16: three scatter plots of feature pairs and the correlation matrices, on all
    bubbles and after the RANSAC outlier filter (the paper computes both, §4.2).

    Parameters
    ----------
    features : DataFrame
        One row per bubble.
    tidy : DataFrame
        :func:`cavilib.features.correlations` output (``r_all``, ``r_ransac``, ``n_all``,
        ``n_inliers``); both matrices are drawn from it.
    matrix : DataFrame, optional
        Only its columns are used (the features and their order); default every feature of
        ``tidy``.
    pairs : list of (x feature, y feature)
        Default: collapse time, lifetime and rebound area against max area.

    Returns
    -------
    list of axes: the three scatter panels, then the matrices (all data, RANSAC-filtered).
    """
    pairs = pairs or [("max_area_mm2", "collapse_time_s"), ("max_area_mm2", "lifetime_s"),
                      ("max_area_mm2", "max_rebound_area_mm2")]
    if matrix is not None:
        columns = list(matrix.columns)
    else:
        columns = list(dict.fromkeys(list(tidy["feature_a"]) + list(tidy["feature_b"])))
    fig = plt.figure(figsize=(12, 8.4), constrained_layout=True) if ax is None else ax.figure
    gs = fig.add_gridspec(2, 6, height_ratios=[1, 1.45])
    axes = [fig.add_subplot(gs[0, 2 * i:2 * i + 2]) for i in range(3)]
    for a, (fx, fy) in zip(axes, pairs):
        x, y = _values(features, fx), _values(features, fy)
        a.plot(x, y, ".", color="tab:blue", ms=4, alpha=0.7)
        row = tidy[((tidy.feature_a == fx) & (tidy.feature_b == fy)) |
                   ((tidy.feature_a == fy) & (tidy.feature_b == fx))]
        if len(row):
            r = row.iloc[0]
            a.set_title(f"Pearson r = {r.r_all:.2f} on all {int(r.n_all)} bubbles\n"
                        f"r = {r.r_ransac:.2f} after the RANSAC filter ({int(r.n_inliers)} inliers)",
                        fontsize=8)
        m = np.isfinite(x) & np.isfinite(y)
        if m.sum() >= 3 and np.ptp(x[m]) > 0:
            k, c = np.polyfit(x[m], y[m], 1)
            xs = np.linspace(x[m].min(), x[m].max(), 2)
            a.plot(xs, k * xs + c, "-", color="tab:red", lw=0.8, label="least squares, all")
        x0, x1, nx = robust_range(x[m])
        y0, y1, ny = robust_range(y[m])
        a.set_xlim(x0, x1)
        a.set_ylim(y0, y1)
        n_out = int((m & ((x > x1) | (y > y1))).sum())
        mark_clipped(a, n_out, axis="y", what="bubbles")
        a.set_xlabel(_label(fx), fontsize=8)
        a.set_ylabel(_label(fy), fontsize=8)
        a.tick_params(labelsize=7)
    m_all = _tidy_matrix(tidy, columns, "r_all")
    m_ran = _tidy_matrix(tidy, columns, "r_ransac")
    a1 = fig.add_subplot(gs[1, 0:3])
    a2 = fig.add_subplot(gs[1, 3:6])
    _matrix_panel(a1, m_all, "Pearson r, all single bubbles (no filter)")
    im = _matrix_panel(a2, m_ran, "Pearson r after the RANSAC outlier filter")
    fig.colorbar(im, ax=[a1, a2], shrink=0.8, label="Pearson r [-]")
    return axes + [a1, a2]


def track_overview(tracks, *, ax=None, max_tracks=400):
    """Every track's area against chordwise position, single bubbles coloured by kind.

    The area axis stops at the fence of the tracks' maxima (upper quartile + 6 IQR;
    artefacts such as a leading-edge blob would squash the rest); the tracks beyond are
    counted on the figure.
    """
    fig, ax = new_axes(ax, figsize=(7.0, 4.0))
    colours = {"single": "tab:blue", "merge": "tab:red", "split": "tab:orange",
               "short": "0.7", "border": "0.5"}
    real = tracks[~tracks["interpolated"].to_numpy(bool)]
    drawn, peaks = [], []
    for k, (bid, g) in enumerate(real.groupby("bubble")):
        if k >= max_tracks:
            break
        kind = g["kind"].iloc[0]
        ax.plot(g["x_c"], g["area_mm2"], "-", color=colours.get(kind, "k"), lw=0.6,
                alpha=0.8 if kind == "single" else 0.4)
        drawn.append(g["area_mm2"].to_numpy(float))
        peaks.append(float(g["area_mm2"].max()))
    for kind, c in colours.items():
        ax.plot([], [], color=c, label=kind)
    if drawn:
        lo, hi, _ = robust_range(np.asarray(peaks), k=6.0)   # on the tracks' maxima
        ax.set_ylim(0, hi)
        n_out = int((np.asarray(peaks) > hi).sum())
        mark_clipped(ax, n_out, axis="y", what="tracks", max_value=max(peaks), unit="mm²")
    ax.legend(fontsize=7, ncol=5, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    ax.set_xlabel("x/c [-]")
    ax.set_ylabel("area [mm²]")
    return ax


def track_browser(result, *, bubbles=None):
    """An ipywidgets browser: pick a single bubble, scrub its frames, see the area curve.

    Only for a live kernel (see :func:`live_kernel`); returns the widget.
    """
    import ipywidgets as w
    from IPython.display import display

    tracks = result.tracks
    ids = list(bubbles if bubbles is not None else result.features.index)
    if not ids:
        return w.HTML("no single bubble to browse")
    out = w.Output()
    pick = w.Dropdown(options=ids, description="bubble")
    frame = w.IntSlider(description="frame", continuous_update=False)

    def _life():
        g = tracks[(tracks["bubble"] == pick.value) & ~tracks["interpolated"]]
        return g.sort_values("frame")

    def _draw(*_):
        g = _life()
        row = g[g["frame"] == frame.value]
        if row.empty:
            row = g.iloc[[int(np.argmin(np.abs(g["frame"].to_numpy() - frame.value)))]]
        row = row.iloc[0]
        with out:
            out.clear_output(wait=True)
            fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.2), constrained_layout=True)
            img = result.source[int(row["frame"])]
            h = 40
            pad = np.pad(img, h, mode="edge")
            cx, cy = int(round(row["x_px"])) + h, int(round(row["y_px"])) + h
            a.imshow(pad[cy - h:cy + h, cx - h:cx + h], cmap="gray")
            # mark the tracked blob: a ring of its equivalent radius at its centroid
            bx, by = row["x_px"] + h - (cx - h), row["y_px"] + h - (cy - h)
            r = np.sqrt(max(np.nan_to_num(float(row.get("area_px", 0.0))), 1.0) / np.pi) + 2.0
            a.add_patch(plt.Circle((bx, by), r, fill=False, color="tab:red", lw=1.2))
            a.set_title(f"frame {int(row['frame'])} (red ring: bubble {pick.value})")
            a.set_xticks([]), a.set_yticks([])
            b.plot(1e3 * g["t_s"], g["area_mm2"], ".-")
            b.axvline(1e3 * row["t_s"], color="tab:red")
            b.set_xlabel("t [ms]"), b.set_ylabel("area [mm²]")
            plt.show()

    def _track_changed(*_):
        g = _life()
        frame.min, frame.max = int(g["frame"].min()), int(g["frame"].max())
        frame.value = int(g["frame"].min())
        _draw()

    pick.observe(_track_changed, "value")
    frame.observe(_draw, "value")
    box = w.VBox([w.HBox([pick, frame]), out])
    _track_changed()
    display(box)
    return box


# ----------------------------------------------------------------------------- choosing what to show
def pick_bubble(result, *, pure=None) -> int:
    """A truly single, typical bubble for Figs. 8 and 14.

    With the twin's truth: among the single tracks that follow one true bubble throughout
    (``truth_share`` >= 0.95), whose true bubble never touches another footprint in the image
    and whose measured maximum is within 15 % of its own true maximum (``pure``: the track ids
    of :func:`cavilib.synth.score.pure_single_tracks`), one with a rebound if any (Fig. 8
    shows one), then the one whose maximum area is closest to the population's median.
    Without truth (or when no track qualifies): among the single tracks whose maximum
    lies between the population's 25th and 90th percentiles (with a rebound if any), the most
    isolated one (largest smallest gap to any other detection over its life,
    :func:`cavilib.tracking.track_isolation_px`). The length of the life plays no part.
    """
    f = result.features
    if len(f) == 0:
        raise InputError("no single bubble was tracked; nothing to show")
    col = result.max_area_feature  # max_area_mm2, or max_area_px2 in a pixel-only run
    med = float(f[col].median())
    if pure is not None and len(pure):
        cand = f.loc[f.index.intersection(pure)]
        if cand["has_rebound"].any():
            cand = cand[cand["has_rebound"].astype(bool)]
        return int((cand[col] - med).abs().sort_index().idxmin())
    lo, hi = f[col].quantile([0.25, 0.9])
    cand = f[(f[col] >= lo) & (f[col] <= hi)]
    cand = cand if len(cand) else f
    if cand["has_rebound"].any():
        cand = cand[cand["has_rebound"].astype(bool)]
    gap = track_isolation_px(result.tracks, cand.index).reindex(cand.index).fillna(np.inf)
    return int(gap.sort_index().idxmax())


def lifecycle_frames(result, bubble: int, *, size_px: int | None = None) -> list:
    """Crops of the six instants of Fig. 8 for one track: inception, growth, maximum,
    collapse, rebound (or mid-collapse without one), final collapse.

    Returns
    -------
    list of dict with ``label``, ``frame``, ``t_ms`` (since the first detection), ``area``
    and ``area_unit`` (``area_mm2`` too in a mm2 run) and ``image`` (a square crop centred on
    the bubble, uint8).
    """
    acol = result.area_column
    life = result.tracks[(result.tracks["bubble"] == bubble) & ~result.tracks["interpolated"]]
    if len(life) < 3:
        raise InputError(f"track {bubble} has {len(life)} detections; pick a single bubble")
    life = life.sort_values("frame")
    ev = feat.key_events(life["t_s"].to_numpy(), life[acol].to_numpy(float),
                         smooth=3, refine=False,
                         rebound_prominence=0.08)
    t = life["t_s"].to_numpy()
    near = lambda tt: int(np.argmin(np.abs(t - tt)))
    t_reb = ev.t_rebound_s if ev.has_rebound else 0.5 * (ev.t_collapse_s + ev.t_end_s)
    marks = [("(a) inception", t[0]), ("(b) growth", 0.5 * (t[0] + ev.t_max_s)),
             ("(c) maximum", ev.t_max_s),
             ("(d) collapse", ev.t_collapse_s),
             ("(e) rebound" if ev.has_rebound else "(e) late collapse", t_reb),
             ("(f) final collapse", t[-1])]
    if size_px is None:
        size_px = int(np.clip(3.0 * np.sqrt(life["area_px"].max()), 24, 160))
    h = size_px // 2
    out = []
    for label, tt in marks:
        row = life.iloc[near(tt)]
        img = result.source[int(row["frame"])]
        pad = np.pad(img, h, mode="edge")
        cx, cy = int(round(row["x_px"])) + h, int(round(row["y_px"])) + h
        crop = {"label": label, "frame": int(row["frame"]),
                "t_ms": 1e3 * (float(row["t_s"]) - t[0]), "area": float(row[acol]),
                "area_unit": "mm²" if acol == "area_mm2" else "px²",
                "image": pad[cy - h:cy + h, cx - h:cx + h].copy()}
        if acol == "area_mm2":
            crop["area_mm2"] = crop["area"]
        out.append(crop)
    return out


def bubble_life(result, bubble: int):
    """One track's detected samples, speed curve and key events (Fig. 14), with the stage's
    feature options."""
    p = result.summary["options"]
    life = result.tracks[(result.tracks["bubble"] == bubble) & ~result.tracks["interpolated"]]
    life = life.sort_values("t_s")
    mm = result.units["area"] == "mm2"
    acol = result.area_column
    sp = feat.speed_curve(life, pos_columns=["x_mm", "y_mm"] if mm else ["x_px", "y_px"],
                          area_column=acol,
                          max_rel_area_rate_1_s=p["max_rel_area_rate_1_s"],
                          rebound_prominence=p["rebound_prominence"])
    if not mm:          # positions in px taken as mm: px/ms -> px/s
        sp = sp.assign(speed_m_s=1e3 * sp["speed_m_s"]).rename(columns={"speed_m_s": "speed_px_s"})
    ev = feat.key_events(life["t_s"].to_numpy(), life[acol].to_numpy(float), smooth=p["smooth"],
                         rebound_prominence=p["rebound_prominence"])
    return life, sp, ev


# ----------------------------------------------------------------------------- against the paper
#: paper keys of notebook 05's comparison table, in the order of §4.1.1 / §4.2
PAPER_KEYS_05 = ("A.inception_x_c", "A.max_x_c", "A.collapse_x_c", "A.extent_end_x_c",
                 "bubbles.n_single", "bubbles.smallest_max_area_mm2",
                 "bubbles.max_over_mean_max_area")

_SINGLE_BUBBLE_QUANTITY = {
    "A.inception_x_c": "inception: median x/c of the single bubbles' first detection",
    "A.max_x_c": "maximum: median x/c of the single bubbles at their largest area",
    "A.collapse_x_c": "collapse: median x/c of the single bubbles at their first collapse",
    "A.extent_end_x_c": "rebound extent: 95th percentile of the x/c where single bubbles "
                        "with a rebound disappear",
}


def single_bubble_positions(tracks, features, *, smooth=3, rebound_prominence=0.08) -> dict:
    """The chordwise positions of the single bubbles' key events, as the paper's §4.1.1 values.

    Each single bubble's key events (:func:`cavilib.features.key_events` on its detected
    ``area_mm2`` against ``t_s``) are located on its ``x_c`` path (linear interpolation in
    time). Returns ``{paper key: value}``: the medians over the bubbles of x/c at the first
    detection (``A.inception_x_c``), at the maximum (``A.max_x_c``) and at the first collapse
    (``A.collapse_x_c``), and the 95th percentile of x/c at the disappearance of the bubbles
    with a rebound (``A.extent_end_x_c``; NaN without one). Empty without ``x_c``.
    """
    if "x_c" not in tracks or "area_mm2" not in tracks or not len(features):
        return {}
    real = tracks[~tracks["interpolated"].to_numpy(bool) & tracks["bubble"].isin(features.index)]
    rows = []
    for _, life in real.sort_values(["bubble", "t_s"]).groupby("bubble", sort=True):
        t, x = life["t_s"].to_numpy(float), life["x_c"].to_numpy(float)
        if t.size < 3:
            continue
        ev = feat.key_events(t, life["area_mm2"].to_numpy(float), smooth=smooth,
                             rebound_prominence=rebound_prominence)
        rows.append((x[0], *np.interp([ev.t_max_s, ev.t_collapse_s], t, x),
                     x[-1] if ev.has_rebound else np.nan))
    if not rows:
        return {}
    r = np.array(rows, float)
    ends = r[np.isfinite(r[:, 3]), 3]
    return {"A.inception_x_c": float(np.median(r[:, 0])), "A.max_x_c": float(np.median(r[:, 1])),
            "A.collapse_x_c": float(np.median(r[:, 2])),
            "A.extent_end_x_c": float(np.percentile(ends, 95)) if ends.size else float("nan")}


def bubbles_paper_table(result) -> pd.DataFrame:
    """Notebook 05's closing table: every §4 number on time-resolved single bubbles, the
    paper's value, this run's, the difference and whether it lies in the paper's range
    (:func:`cavilib.paper.compare_to_paper`).

    ``result`` is stage 05's :class:`~cavilib.stages.bubbles.BubblesRun`. The table's
    ``attrs['note']`` says how the run's values were taken (and that a ``ci`` run is a tiny
    twin, whose counts cannot reach the paper's).
    """
    s = result.summary
    opts = s["options"]
    vals = single_bubble_positions(result.tracks, result.features, smooth=opts["smooth"],
                                   rebound_prominence=opts["rebound_prominence"])
    vals |= paper.bubbles_values(s, result.features)
    table = paper.compare_to_paper(vals, PAPER_KEYS_05)
    for k, q in _SINGLE_BUBBLE_QUANTITY.items():
        table.loc[k, "quantity"] = q
    name = str(s["condition"])
    note = ("The chordwise positions are those of this run's single bubbles (the paper reads "
            "them from the distributions of condition A, §4.1.1); NaN: not measured.")
    if name == "ci" or name.startswith("ci_"):
        note += (f" `{name}` is a tiny twin ({s['n_fast_frames']} fast frames): the count of "
                 "single bubbles cannot reach the paper's > 500, and the other values scatter "
                 "more than at paper scale.")
    table.attrs["note"] = note
    return table
