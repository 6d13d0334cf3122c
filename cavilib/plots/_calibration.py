"""Figures of notebook 01: corners (Fig. 4), error distribution (Fig. 5), models, per-image RMS."""
from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats as sps

from ._style import CAMERA_COLOURS, new_axes

__all__ = ["corners_pair", "error_distribution", "model_comparison", "per_image_rms",
           "pair_errors", "table_figure"]


def corners_pair(image1, image2, corners1, corners2, *, ax=None, title=("Camera 1", "Camera 2")):
    """Fig. 4: the detected pattern corners on a stereo pair (first corner ringed)."""
    fig, axes = new_axes(ax, ncols=2, figsize=(11, 3.8))
    for a, img, c, t in zip(axes, (image1, image2), (corners1, corners2), title):
        a.imshow(img, cmap="gray", vmin=0, vmax=255)
        a.plot(c[:, 0], c[:, 1], "-", color="yellow", lw=0.6)
        a.scatter(c[:, 0], c[:, 1], s=10, c=np.arange(len(c)), cmap="viridis", zorder=3)
        a.scatter(c[:1, 0], c[:1, 1], s=80, facecolors="none", edgecolors="red", zorder=4)
        a.set_title(f"{t}: {len(c)} corners")
        a.set_axis_off()
    return axes


def error_distribution(errors_pct, *, ax=None, model_name="", bins=60):
    """Fig. 5: distribution of the held-out adjacent-corner errors [%] with a normal fit."""
    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    e = np.asarray(errors_pct, float)
    e = e[np.isfinite(e)]  # a failed triangulation has no error to draw
    if e.size < 2:
        ax.text(0.5, 0.5, "no finite held-out error (the triangulation failed)",
                ha="center", va="center", transform=ax.transAxes)
        return ax
    ax.hist(e, bins=bins, density=True, color="tab:blue", alpha=0.75, label="held-out errors")
    x = np.linspace(e.min(), e.max(), 300)
    ax.plot(x, sps.norm.pdf(x, e.mean(), e.std(ddof=1)), "k--", lw=1,
            label=f"normal fit: mean {e.mean():.3f} %, std {e.std(ddof=1):.3f} %")
    ax.axvline(0, color="0.5", lw=0.8)
    ax.set_xlabel("triangulation error of adjacent-corner distance [%]")
    ax.set_ylabel("probability density [1/%]")
    ax.set_title(f"Held-out triangulation error, {model_name}")
    ax.legend(fontsize=8)
    return ax


def model_comparison(errors_by_model: dict, *, ax=None, selected=None, names=None):
    """The eight Table 2 models side by side: violins of the held-out errors [%]."""
    fig, ax = new_axes(ax, figsize=(8.5, 4.0))
    models = sorted(errors_by_model)
    data = [np.asarray(errors_by_model[m], float) for m in models]
    data = [d[np.isfinite(d)] if np.isfinite(d).sum() > 1 else np.zeros(2) for d in data]
    parts = ax.violinplot(data, positions=range(1, len(models) + 1), showmedians=True,
                          showextrema=True)
    for m, body in zip(models, parts["bodies"]):
        body.set_facecolor("tab:red" if m == selected else "tab:blue")
        body.set_alpha(0.6)
    ax.set_xticks(range(1, len(models) + 1))
    ax.set_xticklabels([f"{m}" + ("\n(selected)" if m == selected else "") for m in models])
    ax.set_xlabel("distortion model (Table 2)")
    ax.set_ylabel("held-out error [%]")
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_title("Held-out error distributions of the eight distortion models")
    return ax


def per_image_rms(per_image_rms_px, *, ax=None, labels=None):
    """Per-image RMS reprojection error per camera (as MATLAB's calibrator shows) [px].

    ``labels``: one name per pair (e.g. the file names) for the bars; default the pair index.
    """
    fig, ax = new_axes(ax, figsize=(8.5, 3.4))
    r = np.asarray(per_image_rms_px, float).reshape(-1, 2)
    idx = np.arange(len(r))
    for k, cam in enumerate(("cam1", "cam2")):
        ax.bar(idx + (k - 0.5) * 0.4, r[:, k], width=0.4, color=CAMERA_COLOURS[cam], label=cam)
        ax.axhline(r[:, k].mean(), color=CAMERA_COLOURS[cam], ls="--", lw=0.8)
    ax.set_xticks(idx)
    ax.set_xticklabels([str(v) for v in labels] if labels is not None else [str(i) for i in idx],
                       rotation=60 if labels is not None else 0, ha="right" if labels is not None
                       else "center", fontsize=7)
    ax.set_xlabel("calibration pair")
    ax.set_ylabel("RMS reprojection error [px]")
    ax.legend()
    ax.set_title("Per-image reprojection error (dashed: mean)")
    return ax


def pair_errors(pairs: pd.DataFrame, *, ax=None, threshold_px=None):
    """Reprojection error of every stereo pair, labelled by its files (MATLAB's bar chart) [px].

    ``pairs`` has ``file1``, ``file2``, ``reprojection_px`` and ``used`` (and optionally ``set``
    and ``reason``): the pairs used are blue (calibration) or green (held out), the rejected ones
    red; pairs dropped before the calibration (board not found, corner or epipolar check) are
    listed as grey ticks without a bar. ``threshold_px`` draws the rejection threshold.
    """
    from pathlib import Path
    n = len(pairs)
    fig, ax = new_axes(ax, figsize=(max(6.0, 0.32 * n + 2.0), 3.6))
    e = pairs["reprojection_px"].to_numpy(float) if "reprojection_px" in pairs else np.full(n, np.nan)
    used = pairs["used"].to_numpy(bool)
    sets = pairs["set"].to_numpy(str) if "set" in pairs else np.full(n, "")
    colour = np.where(~used, "tab:red", np.where(sets == "test", "tab:green", "tab:blue"))
    x = np.arange(n)
    ax.bar(x, np.nan_to_num(e, nan=0.0), color=colour)
    if used.any():
        ax.axhline(np.nanmedian(e[used]), color="0.3", ls="--", lw=0.8,
                   label=f"median {np.nanmedian(e[used]):.3f} px")
    if threshold_px is not None and np.isfinite(threshold_px):
        ax.axhline(threshold_px, color="tab:red", ls=":", lw=1.0,
                   label=f"rejection threshold {threshold_px:.2f} px")
    names = [f"{Path(a).name} + {Path(b).name}" for a, b in zip(pairs["file1"], pairs["file2"])]
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=70, ha="right", fontsize=6)
    for t, u, v in zip(ax.get_xticklabels(), used, e):
        if not u:
            t.set_color("tab:red" if np.isfinite(v) else "0.5")
    ax.set_ylabel("pair RMS reprojection error [px]")
    ax.set_title("Reprojection error per stereo pair (blue: calibration, green: held out, "
                 "red: rejected/dropped)", fontsize=9)
    ax.legend(fontsize=7)
    return ax


def table_figure(df: pd.DataFrame, *, ax=None, title="", fontsize=8):
    """A DataFrame drawn as a table (for the Table 3 rows).

    The index is the first column, and every column is as wide as its longest text, so that the
    table lies inside its axes and the title is centred over it.
    """
    cells = [[str(i)] + [f"{v:.4g}" if isinstance(v, (float, np.floating)) else str(v)
                         for v in row] for i, row in zip(df.index, df.itertuples(index=False))]
    head = [str(df.index.name or "")] + [str(c) for c in df.columns]
    chars = [max(len(r[j]) for r in cells + [head]) + 2 for j in range(len(head))]
    width = min(1.0 + 0.0085 * fontsize * sum(chars), 16)
    fig, ax = new_axes(ax, figsize=(width, 0.6 + 0.3 * (len(df) + 1)))
    ax.set_axis_off()
    t = ax.table(cellText=cells, colLabels=head, loc="center",
                 colWidths=[c / sum(chars) for c in chars], cellLoc="left")
    t.auto_set_font_size(False)
    t.set_fontsize(fontsize)
    t.scale(1, 1.3)
    ax.set_title(title)
    return ax
