"""Figures of notebook 04: segmentation and matching (Fig. 7), cavities on the surface, chordwise
distributions (Figs. 9-11), global characteristics against sigma (Fig. 12), a frame scrubber."""
from __future__ import annotations

import os

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib import colors as mcolors

from ._style import live_kernel, new_axes

__all__ = ["segmentation_pair", "matching_pair", "surface_cavities", "foil_frame_coords",
           "condition_distributions",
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


def foil_frame_coords(points_mm, x_c, *, pose=None, chord_mm: float = 200.0) -> np.ndarray:
    """Surface points in the foil's frame: (chordwise x, spanwise y, normal z) [mm].

    With ``pose`` (:class:`cavilib.foil.FoilPose`, stored with the surface by notebook 03) the
    exact body frame; without, a frame fitted to the points: x along the direction in which
    x/c grows (x = x/c * chord), z along the normal of the best plane, y = z × x, centred on
    the points' middle span.
    """
    P = np.asarray(points_mm, float).reshape(-1, 3)
    if pose is not None:
        return pose.to_body(P)
    xc = np.asarray(x_c, float).ravel()
    c = P.mean(axis=0)
    Q = P - c
    # chord direction: least-squares gradient of x/c over the points
    g, *_ = np.linalg.lstsq(Q, xc - xc.mean(), rcond=None)
    ex = g / max(np.linalg.norm(g), 1e-12)
    _, _, vt = np.linalg.svd(Q, full_matrices=False)   # vt[-1]: normal of the best plane
    ez = vt[-1] - (vt[-1] @ ex) * ex
    ez /= max(np.linalg.norm(ez), 1e-12)
    ey = np.cross(ez, ex)
    y, z = Q @ ey, Q @ ez
    return np.column_stack([xc * chord_mm, y - np.median(y), z - z.min()])


def surface_cavities(points_mm, grid_shape, point_cavity, *, x_c=None, pose=None,
                     chord_mm: float = 200.0, n_matched: int | None = None, ax=None, stride=3,
                     title=""):
    """Fig. 7(c): the foil surface (grey) and the cavities on it, coloured per cavity (3-D),
    in the foil's frame: chordwise x [mm], spanwise y [mm], height z above the chord [mm].

    ``x_c`` (per point) or ``pose`` place the points in the foil frame
    (:func:`foil_frame_coords`); with neither, the calibrated (camera) frame is drawn and
    the axes say so. ``n_matched``: the number of cavities matched in the images (Fig. 7(b)),
    so the title states how many of them fall on the reconstructed surface.
    """
    if ax is None:
        fig = plt.figure(figsize=(8, 5.2), constrained_layout=True)
        ax = fig.add_subplot(projection="3d")
    fig = ax.figure
    if pose is not None or x_c is not None:
        B = foil_frame_coords(points_mm, x_c if x_c is not None else np.zeros(len(points_mm)),
                              pose=pose, chord_mm=chord_mm)
        labels = ("chordwise x [mm]", "spanwise y [mm]", "height z [mm]")
    else:
        B = np.asarray(points_mm, float).reshape(-1, 3)
        labels = ("camera-frame x [mm]", "camera-frame y [mm]", "camera-frame z [mm]")
    P = B.reshape(*grid_shape, 3)
    K = np.asarray(point_cavity).reshape(grid_shape)
    Ps = P[::stride, ::stride]
    ax.plot_surface(Ps[..., 0], Ps[..., 1], Ps[..., 2], color="0.8", alpha=0.35, linewidth=0,
                    antialiased=False, shade=False)
    sel = K >= 0
    n_on = int(len(np.unique(K[sel])))
    if sel.any():
        cols = _cmap(int(K.max()) + 1, seed=11)
        ax.scatter(P[sel][:, 0], P[sel][:, 1], P[sel][:, 2] + 0.05, s=0.8, c=cols[K[sel] + 1],
                   depthshade=False)
    for setter, lab in zip((ax.set_xlabel, ax.set_ylabel, ax.set_zlabel), labels):
        setter(lab, labelpad=8)
    ext = np.ptp(B, axis=0)
    ax.set_box_aspect((max(ext[0], 1e-3), max(ext[1], 1e-3), max(4 * ext[2], 1e-3)))
    if not title:
        title = f"{n_on} cavities on the reconstructed surface"
        if n_matched is not None:
            title = (f"{n_on} of the {n_matched} matched cavities on the reconstructed surface"
                     + (f"\n({n_matched - n_on} outside it or too small for a surface point)"
                        if n_matched > n_on else ""))
        title += "; height exaggerated ×4"
    fig.suptitle(title, fontsize=10)
    ax.view_init(elev=35, azim=-70)
    return ax


def chordwise_distribution(dist: pd.DataFrame, *, ax=None, label="median", colour="tab:blue",
                           marks: dict | None = None, title="", with_all: pd.DataFrame | None = None):
    """Figs. 9b-11b: median cavity area and interquartile range against x/c.

    ``with_all``: the same distribution over every cavity, agglomerates included, drawn as a
    grey line (Fig. 11(b) is "without agglomeration"; this shows what they add).
    """
    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    x = dist["x_c_mid"].to_numpy()
    ax.fill_between(x, dist["q25"], dist["q75"], color=colour, alpha=0.25, step="mid",
                    label="interquartile range")
    ax.plot(x, dist["median"], "-o", ms=3, color=colour, label=label)
    x_hi = float(np.nanmax(np.where(dist["n"] > 0, dist["x_c_hi"], 0)))
    if with_all is not None and len(with_all):
        ax.plot(with_all["x_c_mid"], with_all["median"], "-", color="0.45", lw=1,
                label="median, agglomerates included")
        x_hi = max(x_hi, float(np.nanmax(np.where(with_all["n"] > 0, with_all["x_c_hi"], 0))))
    ax.set_xlim(0, min(1.0, x_hi + 0.05))
    top = np.nanmax(np.r_[dist["q75"].to_numpy(float), dist["median"].to_numpy(float), 1e-9])
    ax.set_ylim(0, 1.6 * top)   # the top part holds the legend, clear of the data
    if with_all is not None and len(with_all):
        m = with_all["median"].to_numpy(float)
        over = np.isfinite(m) & (m > 1.6 * top)
        if over.any():   # agglomerates (e.g. condition C's sheet) dwarf the single cavities
            k = int(np.nanargmax(np.where(over, m, np.nan)))
            ax.text(0.98, 0.45, f"↑ with agglomerates, {int(over.sum())} bins off the axis:\n"
                    f"up to {m[k]:.3g} mm² at x/c {with_all['x_c_mid'].iloc[k]:.2f}",
                    transform=ax.transAxes, ha="right", va="top", fontsize=7, color="0.3",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85))
    styles = [":", "--", "-.", (0, (1, 3))]
    for k, (name, xv) in enumerate((marks or {}).items()):
        if xv is not None and np.isfinite(xv):   # named in the legend, not over the data
            ax.axvline(xv, color="0.35", ls=styles[k % len(styles)], lw=0.9,
                       label=f"{name}: x/c {xv:.2f}")
    ax.set_xlabel("x/c [-]")
    ax.set_ylabel("cavity area [mm²]")
    ax.legend(fontsize=7, loc="upper right", framealpha=0.8, ncol=2)
    ax.set_title(title or "Distribution of cavity sizes along the chord", fontsize=9)
    return ax


def frame_and_distribution(image, labels, dist, *, ax=None, title="", marks=None,
                           with_all=None, figure_name="Figs. 9-11"):
    """Figs. 9-11: (a) a camera-1 frame with the kept cavities, (b) the chordwise distribution."""
    fig, axes = new_axes(ax, ncols=2, figsize=(12, 4.2))
    axes[0].imshow(label_overlay(image, labels, outline_only=True))
    axes[0].set_axis_off()
    axes[0].set_title("(a) frame (camera 1, corrected), cavities outlined", fontsize=9)
    chordwise_distribution(dist, ax=axes[1], marks=marks, with_all=with_all,
                           title="(b) sizes of single cavities (without agglomerates) along "
                                 "the chord: median, IQR")
    if title:
        fig.suptitle(f"{figure_name}: {title}" if figure_name else title)
    return axes


def condition_distributions(runs: dict, *, ax=None, paper_marks: dict | None = None):
    """Figs. 9(b), 10(b), 11(b) side by side: the chordwise distribution of each condition.

    Parameters
    ----------
    runs : dict
        ``{label: {"single": distribution, "all": distribution or None, "figure": "Fig. 10"}}``
        (:func:`cavilib.stages.cavities.comparison_distributions`); only conditions with a
        run are passed, the caption says which are missing.
    paper_marks : dict, optional
        ``{label: {name: x/c}}`` the paper's positions (maximum, collapse), drawn dashed.
    """
    n = max(len(runs), 1)
    fig, axes = new_axes(ax, ncols=n, figsize=(4.6 * n, 3.8))
    axes = np.atleast_1d(axes)
    for a, (name, r) in zip(axes, runs.items()):
        chordwise_distribution(r["single"], ax=a, with_all=r.get("all"),
                               title=f"{r.get('figure', '')}(b): {name}, without agglomerates")
        marks = (paper_marks or {}).get(name) or {}
        if marks:
            a.set_xlim(0, min(1.0, max(a.get_xlim()[1], max(marks.values()) + 0.08)))
        for k, (m, xv) in enumerate(marks.items()):
            a.axvline(xv, color="tab:red", ls="--", lw=0.8)
            a.text(xv, 0.80 - 0.06 * k, f" paper: {m}", transform=a.get_xaxis_transform(),
                   fontsize=7, color="tab:red", ha="left", va="top")
    return axes


def global_characteristics(table: pd.DataFrame, *, ax=None, paper: pd.DataFrame | None = None):
    """Fig. 12: extent, I_ca/T_ca and collapse region against sigma_v (one row per condition).

    ``paper``: the paper's values per condition (index A, B, C; columns ``sigma_v``,
    ``ica_tca`` and optionally ``extent_end``, ``collapse``), drawn as open grey squares.
    Only the conditions with a run are drawn (no placeholders).
    """
    fig, axes = new_axes(ax, ncols=3, figsize=(12, 3.8))
    t = table.sort_values("sigma_v")
    s = t["sigma_v"].to_numpy(float)
    for lo, hi, a, yl in (("extent_start", "extent_end", axes[0], "cavitation extent x/c [-]"),
                          ("collapse_start", "collapse_end", axes[2], "collapse region x/c [-]")):
        a.vlines(s, t[lo], t[hi], lw=6, color="tab:blue", alpha=0.7, label="this run")
        a.plot(s, t[lo], "v", color="tab:blue")
        a.plot(s, t[hi], "^", color="tab:blue")
        a.set_ylabel(yl)
        a.set_ylim(0, 1)
    axes[1].plot(s, 100 * t["ica_tca"].astype(float), "o-", color="tab:red", label="this run")
    axes[1].set_ylim(0, 105)
    if paper is not None:
        axes[1].plot(paper["sigma_v"], 100 * paper["ica_tca"], "s", color="0.4", mfc="none",
                     label="paper (§4.1)")
        for col, a in (("extent_end", axes[0]), ("collapse", axes[2])):
            if col in paper:
                a.plot(paper["sigma_v"], paper[col], "s", color="0.4", mfc="none",
                       label="paper (§4.1)")
    axes[1].set_ylabel("I_ca / T_ca [%]")
    for a in axes:
        a.set_xlabel("σ_v [-]")
        a.set_xticks(s, [f"{sv:.3f}\n{name}" for sv, name in zip(s, t.index)], fontsize=8)
        lo = min(np.r_[s, [] if paper is None else paper["sigma_v"]]) - 0.01
        hi = max(np.r_[s, [] if paper is None else paper["sigma_v"]]) + 0.01
        a.set_xlim(lo, hi)
        a.legend(fontsize=7, loc="best")
    axes[0].set_title("total cavitation extent T_ce", fontsize=9)
    axes[1].set_title("instantaneous / total area", fontsize=9)
    axes[2].set_title("collapse region", fontsize=9)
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
