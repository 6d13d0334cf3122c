"""Figures of notebook 04: segmentation and matching (Fig. 7), cavities on the surface, chordwise
distributions (Figs. 9-11), global characteristics against sigma (Fig. 12), a frame scrubber."""
from __future__ import annotations

import os

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib import colors as mcolors

from ._style import live_kernel, new_axes

__all__ = ["segmentation_pair", "matching_pair", "surface_cavities",
           "chordwise_distribution", "frame_and_distribution", "global_characteristics",
           "frame_scrubber", "label_overlay"]


def _cmap(n, seed=3):
    rng = np.random.default_rng(seed)
    cols = rng.uniform(0.25, 1.0, (max(n, 1) + 1, 3))
    cols[0] = 0
    return cols


def label_overlay(image, labels, *, colours=None, alpha=0.45, outline_only=False):
    """RGB image with label regions tinted (0 = no tint). ``colours``: (max label + 1, 3)."""
    img = np.asarray(image, float)
    img = img / max(img.max(), 1.0)
    rgb = np.dstack([img] * 3)
    lab = np.asarray(labels)
    if colours is None:
        colours = _cmap(int(lab.max()))
    m = lab > 0
    if outline_only:
        import cv2
        edge = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
        m = edge.astype(bool) & m
        alpha = 1.0
    rgb[m] = (1 - alpha) * rgb[m] + alpha * colours[lab[m]]
    return np.clip(rgb, 0, 1)


def segmentation_pair(images, labels_all, labels_kept, *, ax=None, titles=("Camera 1", "Camera 2")):
    """Fig. 7(a): every segmented object (outlined) and those kept by the object filter (filled)."""
    fig, axes = new_axes(ax, ncols=2, figsize=(11, 3.8))
    for a, img, la, lk, t in zip(axes, images, labels_all, labels_kept, titles):
        rgb = label_overlay(img, lk)
        removed = (np.asarray(la) > 0) & (np.asarray(lk) == 0)
        rgb[removed] = 0.5 * rgb[removed] + 0.5 * np.array([1.0, 0.1, 0.1])
        a.imshow(rgb)
        a.set_title(f"{t}: {int(np.asarray(la).max())} objects, {int(np.asarray(lk).max())} kept "
                    "(red: filtered out)", fontsize=9)
        a.set_axis_off()
    return axes


def matching_pair(images, labels, pairs, *, ax=None, titles=("Camera 1", "Camera 2")):
    """Fig. 7(b): matched cavities drawn in the same colour in both images (grey: unmatched)."""
    fig, axes = new_axes(ax, ncols=2, figsize=(11, 3.8))
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    cols = _cmap(len(pairs), seed=11)
    for k, (a, img, lab, t) in enumerate(zip(axes, images, labels, titles)):
        lab = np.asarray(lab)
        lut = np.zeros((int(lab.max()) + 1, 3)) + 0.55
        lut[0] = 0
        if len(pairs):
            lut[pairs[:, k]] = cols[1:len(pairs) + 1]
        a.imshow(label_overlay(img, lab, colours=lut, alpha=0.6))
        a.set_title(f"{t}: {len(pairs)} matched cavities", fontsize=9)
        a.set_axis_off()
    return axes


def surface_cavities(points_mm, grid_shape, point_cavity, *, ax=None, stride=3, title=""):
    """Fig. 7(c): the foil surface (grey) and the cavities on it, coloured per cavity (3-D)."""
    if ax is None:
        fig = plt.figure(figsize=(8, 5), constrained_layout=True)
        ax = fig.add_subplot(projection="3d")
    P = np.asarray(points_mm, float).reshape(*grid_shape, 3)
    K = np.asarray(point_cavity).reshape(grid_shape)
    Ps, Ks = P[::stride, ::stride], K[::stride, ::stride]
    ax.plot_surface(Ps[..., 0], Ps[..., 1], Ps[..., 2], color="0.8", alpha=0.35, linewidth=0,
                    antialiased=False, shade=False)
    sel = K >= 0
    if sel.any():
        cols = _cmap(int(K.max()) + 1, seed=11)
        ax.scatter(P[sel][:, 0], P[sel][:, 1], P[sel][:, 2], s=0.6, c=cols[K[sel] + 1],
                   depthshade=False)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_title(title or f"{len(np.unique(K[sel]))} cavities on the reconstructed surface")
    ax.view_init(elev=-60, azim=-90)
    return ax


def chordwise_distribution(dist: pd.DataFrame, *, ax=None, label="median", colour="tab:blue",
                           marks: dict | None = None, title=""):
    """Figs. 9b-11b: median cavity area and interquartile range against x/c."""
    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    x = dist["x_c_mid"].to_numpy()
    ax.fill_between(x, dist["q25"], dist["q75"], color=colour, alpha=0.25, step="mid",
                    label="interquartile range")
    ax.plot(x, dist["median"], "-o", ms=3, color=colour, label=label)
    for name, xv in (marks or {}).items():
        if xv is not None and np.isfinite(xv):
            ax.axvline(xv, color="0.4", ls=":", lw=0.9)
            ax.text(xv, ax.get_ylim()[1] * 0.95, name, rotation=90, va="top", ha="right", fontsize=7)
    ax.set_xlabel("x/c [-]")
    ax.set_ylabel("cavity area [mm²]")
    ax.set_xlim(0, min(1.0, float(np.nanmax(np.where(dist["n"] > 0, dist["x_c_hi"], 0))) + 0.05))
    ax.legend(fontsize=8)
    ax.set_title(title or "Distribution of cavity sizes along the chord")
    return ax


def frame_and_distribution(image, labels, dist, *, ax=None, title="", marks=None):
    """Figs. 9-11: (a) a camera-1 frame with the kept cavities, (b) the chordwise distribution."""
    fig, axes = new_axes(ax, ncols=2, figsize=(12, 4.0))
    axes[0].imshow(label_overlay(image, labels, outline_only=True))
    axes[0].set_axis_off()
    axes[0].set_title("(a) frame (camera 1, corrected), cavities outlined", fontsize=9)
    chordwise_distribution(dist, ax=axes[1], marks=marks,
                           title="(b) cavity sizes along the chord (median, IQR)")
    if title:
        fig.suptitle(title)
    return axes


def global_characteristics(table: pd.DataFrame, *, ax=None, paper: pd.DataFrame | None = None):
    """Fig. 12: extent, I_ca/T_ca and collapse region against sigma_v (one row per condition)."""
    fig, axes = new_axes(ax, ncols=3, figsize=(12, 3.6))
    t = table.sort_values("sigma_v")
    s = t["sigma_v"].to_numpy()
    for lo, hi, a, yl in (("extent_start", "extent_end", axes[0], "cavitation extent x/c"),
                          ("collapse_start", "collapse_end", axes[2], "collapse region x/c")):
        a.vlines(s, t[lo], t[hi], lw=6, color="tab:blue", alpha=0.7)
        a.plot(s, t[lo], "v", color="tab:blue")
        a.plot(s, t[hi], "^", color="tab:blue")
        a.set_ylabel(yl)
    axes[1].plot(s, 100 * t["ica_tca"], "o-", color="tab:red", label="this run")
    if paper is not None:
        axes[1].plot(paper["sigma_v"], 100 * paper["ica_tca"], "s--", color="0.4", mfc="none",
                     label="paper (§4.1)")
        axes[1].legend(fontsize=8)
    axes[1].set_ylabel("I_ca / T_ca [%]")
    for a in axes:
        a.set_xlabel("σ_v [-]")
        for sv, name in zip(s, t.index):
            a.annotate(str(name), (sv, a.get_ylim()[0]), fontsize=7, ha="center", va="bottom")
    axes[0].set_title("total cavitation extent T_ce")
    axes[1].set_title("instantaneous / total area")
    axes[2].set_title("collapse region")
    return axes


def frame_scrubber(get_frame, n_frames: int, *, figsize=(11, 3.8), start: int = 0):
    """An ipywidgets slider over the frames with the segmentation overlay (live kernel only).

    Parameters
    ----------
    get_frame : callable
        ``get_frame(i) -> (images (2,), labels (2,), pairs)`` for frame i.
    n_frames : int

    Returns
    -------
    An ``ipywidgets.VBox`` when :func:`live_kernel` is true; otherwise the axes of a static
    figure of frame ``start`` (papermill, nbval, scripts).
    """
    def draw(i, axes=None):
        images, labels, pairs = get_frame(int(i))
        return matching_pair(images, labels, pairs, ax=axes)

    if not live_kernel():
        axes = draw(start)
        axes[0].figure.suptitle(f"frame {start} (static: no live kernel for the slider)")
        return axes
    import ipywidgets as widgets
    out = widgets.Output()
    slider = widgets.IntSlider(value=start, min=0, max=max(n_frames - 1, 0), description="frame",
                               continuous_update=False)

    def update(change=None):
        with out:
            out.clear_output(wait=True)
            fig, axes = plt.subplots(1, 2, figsize=figsize, constrained_layout=True)
            draw(slider.value, axes)
            plt.show()

    slider.observe(update, names="value")
    update()
    return widgets.VBox([slider, out])
