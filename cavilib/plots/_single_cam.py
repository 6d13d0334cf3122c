"""Figures of notebook 05 on one camera: segmentation overlay, tracks on the image, areas and
per-structure numbers, with the run's units (px2 / mm2, px / x/c) in the axis labels."""
from __future__ import annotations

import cv2
import numpy as np

from ._style import new_axes

__all__ = ["segmentation_overlay", "tracks_on_image", "area_tracks", "unit_label"]

KIND_COLOURS = {"single": "tab:blue", "merge": "tab:red", "split": "tab:orange",
                "short": "0.7", "border": "tab:cyan", "incomplete": "tab:purple",
                "free": "tab:green"}

_UNITS = {"mm2": "mm²", "px2": "px²", "mm": "mm", "px": "px"}


def unit_label(units: dict, what: str) -> str:
    """Axis label of ``what`` ("area", "x", "speed") in a run's ``units`` (stage 05 summary)."""
    if what == "area":
        return f"area [{_UNITS[units['area']]}]"
    if what == "x":
        return "x/c [-]" if units.get("x_c") else f"x [{_UNITS[units['position']]}]"
    if what == "speed":
        return f"speed [{units['speed']}]"
    raise ValueError(f"unknown quantity {what!r}; use area, x or speed")


def _display(image):
    img = np.asarray(image, float)
    lo, hi = np.percentile(img, [0.5, 99.5])
    return np.clip((img - lo) / max(hi - lo, 1e-9), 0, 1)


def segmentation_overlay(images, labels, *, titles=None, roi=None, ax=None):
    """Frames with the outlines of their segmented regions (red) and the roi (dashed yellow).

    Parameters
    ----------
    images : sequence of (rows, cols) ndarray
        The (oriented) frames [counts].
    labels : sequence of (rows, cols) int ndarray
        Their label images.
    titles : sequence of str, optional
    roi : (x0, y0, x1, y1), optional
        Region of interest [px].
    """
    n = len(images)
    fig, axes = new_axes(ax, ncols=n, figsize=(4.6 * n, 3.8))
    axes = np.atleast_1d(axes).ravel()
    for k, (a, img, lab) in enumerate(zip(axes, images, labels)):
        a.imshow(_display(img), cmap="gray", vmin=0, vmax=1)
        edge = cv2.morphologyEx((np.asarray(lab) > 0).astype(np.uint8), cv2.MORPH_GRADIENT,
                                np.ones((3, 3), np.uint8)) > 0
        over = np.zeros(edge.shape + (4,))
        over[edge] = (1.0, 0.1, 0.1, 1.0)
        a.imshow(over)
        if roi is not None:
            x0, y0, x1, y1 = roi
            a.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "--", color="gold", lw=0.8)
        a.set_title(titles[k] if titles else f"{int(np.asarray(lab).max())} regions", fontsize=8)
        a.set_xlabel("x [px]", fontsize=8)
        a.set_ylabel("y [px]", fontsize=8)     # every panel: each is read on its own
        a.tick_params(labelsize=7)
    return axes


def tracks_on_image(image, tracks, *, ax=None, max_tracks=400):
    """Every track's centroid path on a frame, coloured by kind (a dot at its first detection).

    ``tracks``: stage 05's tracks (``bubble``, ``frame``, ``x_px``, ``y_px``, ``kind``,
    ``interpolated``); positions in image pixels of the oriented frame.
    """
    fig, ax = new_axes(ax, figsize=(7.0, 5.0))
    ax.imshow(_display(image), cmap="gray", vmin=0, vmax=1)
    real = tracks[~tracks["interpolated"].to_numpy(bool)].sort_values(["bubble", "frame"])
    for k, (_, g) in enumerate(real.groupby("bubble")):
        if k >= max_tracks:
            break
        c = KIND_COLOURS.get(g["kind"].iloc[0], "k")
        ax.plot(g["x_px"], g["y_px"], "-", color=c, lw=1.0)
        ax.plot(g["x_px"].iloc[0], g["y_px"].iloc[0], "o", color=c, ms=2.5)
    present = set(real["kind"]) if len(real) else set()
    for kind, c in KIND_COLOURS.items():
        if kind in present:
            ax.plot([], [], color=c, label=kind)
    if present:
        # above the image: the tracks fill it
        ax.legend(fontsize=7, ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    ax.set_xlabel("x [px]")
    ax.set_ylabel("y [px]")
    return ax


def area_tracks(tracks, units: dict, *, ax=None, max_tracks=400):
    """Each track's area against its streamwise position (left) and against time (right), in
    the run's units, coloured by kind."""
    fig, axes = new_axes(ax, ncols=2, figsize=(11.0, 3.8))
    a, b = np.atleast_1d(axes).ravel()
    acol = "area_mm2" if units["area"] == "mm2" else "area_px"
    xcol = "x_c" if units.get("x_c") else ("x_mm" if units["position"] == "mm" else "x_px")
    real = tracks[~tracks["interpolated"].to_numpy(bool)].sort_values(["bubble", "frame"])
    for k, (_, g) in enumerate(real.groupby("bubble")):
        if k >= max_tracks:
            break
        c = KIND_COLOURS.get(g["kind"].iloc[0], "k")
        a.plot(g[xcol], g[acol], ".-", color=c, lw=0.7, ms=2)
        b.plot(1e3 * g["t_s"], g[acol], ".-", color=c, lw=0.7, ms=2)
    present = set(real["kind"]) if len(real) else set()
    for kind, c in KIND_COLOURS.items():
        if kind in present:
            a.plot([], [], color=c, label=kind)
    if present:
        a.legend(fontsize=7, ncol=3)
    a.set_xlabel(unit_label(units, "x"))
    for ax_ in (a, b):
        ax_.set_ylabel(unit_label(units, "area"))
        ax_.set_yscale("log")
    b.set_xlabel("t [ms]")
    return np.array([a, b])
