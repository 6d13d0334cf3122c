"""Figures of notebook 03: the laser-dot cloud and the fitted foil surface (Fig. 6), residuals,
and the epipolar + homography filter on one frame (§3.4)."""
from __future__ import annotations

import numpy as np
import pandas as pd
from scipy import stats as sps

from ._style import CAMERA_COLOURS, new_axes

__all__ = ["dot_cloud", "foil_surface", "surface_residuals", "matching_frame"]


def _axes3d(ax, figsize):
    import matplotlib.pyplot as plt
    if ax is not None:
        return ax.figure, ax
    fig = plt.figure(figsize=figsize, constrained_layout=True)
    return fig, fig.add_subplot(projection="3d")


def dot_cloud(cloud: pd.DataFrame, *, ax=None, chord_mm: float = 200.0, max_points: int = 20000):
    """Fig. 6(a): the raw 3-D cloud of triangulated laser dots in the fitted foil frame.

    ``cloud`` is :attr:`FoilRun.cloud` (``x_c``, ``span_mm``, ``height_mm``, ``inlier``); the
    rejected points (reprojection or outlier tests) are drawn as red crosses.
    """
    fig, ax = _axes3d(ax, (7.5, 5.0))
    c = cloud.iloc[:: max(1, len(cloud) // max_points)]
    inl = c["inlier"].to_numpy(bool)
    x = c["x_c"].to_numpy() * chord_mm
    sc = ax.scatter(x[inl], c["span_mm"][inl], c["height_mm"][inl], c=c["height_mm"][inl],
                    cmap="viridis", s=4, depthshade=False)
    if (~inl).any():
        ax.scatter(x[~inl], c["span_mm"][~inl], c["height_mm"][~inl], c="red", marker="x", s=18,
                   label=f"rejected ({int((~inl).sum())})")
        ax.legend(fontsize=8, loc="upper left")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="height above the chord plane [mm]")
    ax.set_xlabel("chordwise x [mm]")
    ax.set_ylabel("spanwise y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_box_aspect((np.ptp(x) or 1, np.ptp(c["span_mm"]) or 1, 4 * (np.ptp(c["height_mm"]) or 1)))
    ax.set_title(f"Triangulated laser dots: {len(cloud)} points (z exaggerated x4)")
    ax.view_init(elev=28, azim=-62)
    return ax


def foil_surface(grid: dict, *, pose=None, cloud: pd.DataFrame | None = None, ax=None,
                 chord_mm: float = 200.0, stride: int | None = None):
    """Fig. 6(b): the smoothed surface grid (body frame of the fit), with the fitted dots.

    ``grid`` is the dict saved to ``foil_surface.npz``; ``pose`` maps it to the body frame for
    display (its points are in the calibrated frame).
    """
    fig, ax = _axes3d(ax, (7.5, 5.0))
    ny, nx = grid["grid_shape"]
    P = np.asarray(grid["points_mm"])
    B = pose.to_body(P) if pose is not None else P
    B = B.reshape(ny, nx, 3)
    s = stride or max(1, max(ny, nx) // 60)
    surf = ax.plot_surface(B[::s, ::s, 0], B[::s, ::s, 1], B[::s, ::s, 2], cmap="cividis",
                           linewidth=0, antialiased=False, alpha=0.85)
    if cloud is not None:
        c = cloud[cloud["inlier"]]
        ax.scatter(c["x_c"] * chord_mm, c["span_mm"], c["height_mm"] + 0.3, c="k", s=1.5,
                   depthshade=False)
    fig.colorbar(surf, ax=ax, shrink=0.6, label="height above the chord plane [mm]")
    ax.set_xlabel("chordwise x [mm]")
    ax.set_ylabel("spanwise y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_box_aspect((np.ptp(B[..., 0]), np.ptp(B[..., 1]), 4 * np.ptp(B[..., 2])))
    a = np.asarray(grid["area_mm2"])
    ax.set_title(f"Fitted surface grid {ny} x {nx}, area elements {a.min():.3f}-{a.max():.3f} mm²")
    ax.view_init(elev=28, azim=-62)
    return ax


def surface_residuals(cloud: pd.DataFrame, *, ax=None, bins: int = 50):
    """Residuals of the dots to the fitted surface: histogram (with a normal of the MAD sigma)
    and their map over the surface (x/c, span)."""
    fig, axes = new_axes(ax, ncols=2, figsize=(11.5, 4.0))
    r = cloud["residual_mm"].to_numpy(float)
    inl = cloud["inlier"].to_numpy(bool)
    ok = np.isfinite(r)
    ri = r[inl]
    med = np.median(ri)
    sig = 1.4826 * np.median(np.abs(ri - med))
    a0 = axes[0]
    edges = np.linspace(np.percentile(r[ok], 0.5), np.percentile(r[ok], 99.5), bins + 1)
    a0.hist(ri, bins=edges, density=True, color="tab:blue", alpha=0.75,
            label=f"inliers ({inl.sum()})")
    if (ok & ~inl).any():
        # the rejected dots are the tails, mostly outside the histogram's range: a rug, clipped
        # to the range, shows each one (a density of a handful of points would be noise)
        rej = r[ok & ~inl]
        a0.plot(np.clip(rej, edges[0], edges[-1]), np.zeros(rej.size), "|", color="tab:red",
                ms=14, mew=1.5, clip_on=False,
                label=f"rejected ({rej.size}; clipped to the range)")
    x = np.linspace(edges[0], edges[-1], 300)
    a0.plot(x, sps.norm.pdf(x, med, sig), "k--", lw=1, label=f"normal, MAD sigma {sig:.3f} mm")
    a0.set_xlabel("signed normal distance to the fitted surface [mm]")
    a0.set_ylabel("probability density [1/mm]")
    a0.legend(fontsize=8, loc="best")
    a0.set_title("Residuals of the laser dots")
    a1 = axes[1]
    lim = max(3 * sig, 1e-3)
    sc = a1.scatter(cloud["x_c"][inl], cloud["span_mm"][inl], c=ri, cmap="coolwarm", vmin=-lim,
                    vmax=lim, s=8)
    if (~inl).any():
        a1.scatter(cloud["x_c"][~inl], cloud["span_mm"][~inl], c="k", marker="x", s=14,
                   label="rejected")
        a1.legend(fontsize=8, loc="lower right", bbox_to_anchor=(1.0, 1.0), frameon=False)
    fig.colorbar(sc, ax=a1, label="residual [mm]")
    a1.set_xlabel("x/c from the measured leading edge [-]")
    a1.set_ylabel("span [mm]")
    a1.set_title("Residual map")
    return axes


def matching_frame(example: dict, *, ax=None):
    """§3.4 filter on one frame: a camera-1 dot, its epipolar line in camera 2 (with the
    tolerance), the homography's prediction (with its tolerance circle), the candidates and the
    chosen match. ``example`` from :func:`cavilib.stages.foil.matching_example`."""
    fig, axes = new_axes(ax, ncols=2, figsize=(12, 4.0))
    a1, a2 = axes
    a1.imshow(example["image1"], cmap="gray", vmin=0, vmax=255)
    d1 = example["dots1_px"]
    a1.scatter(d1[:, 0], d1[:, 1], s=60, facecolors="none", edgecolors=CAMERA_COLOURS["cam1"],
               label="dots found")
    p = example["dot1_px"]
    a1.scatter([p[0]], [p[1]], s=160, facecolors="none", edgecolors="red", lw=1.5,
               label="dot to match")
    a1.set_title(f"Camera 1, frame {example['frame']}")
    a1.legend(fontsize=8, loc="lower right")
    a2.imshow(example["image2"], cmap="gray", vmin=0, vmax=255)
    h, w = example["image2"].shape[:2]
    c = example["epipolar_px"]
    a2.plot(c[:, 0], c[:, 1], "-", color="yellow", lw=0.8, label="epipolar line")
    d2 = example["dots2_px"]
    cand = example["epipolar_distance_px"] <= example["epipolar_tol_px"]
    a2.scatter(d2[~cand, 0], d2[~cand, 1], s=60, facecolors="none", edgecolors="0.7",
               label="off the epipolar line")
    a2.scatter(d2[cand, 0], d2[cand, 1], s=60, facecolors="none",
               edgecolors=CAMERA_COLOURS["cam2"], lw=1.2, label="epipolar candidates")
    hp = example["homography_px"]
    a2.plot(hp[0], hp[1], "+", color="cyan", ms=12, label="homography prediction")
    t = np.linspace(0, 2 * np.pi, 100)
    r = example["homography_tol_px"]
    a2.plot(hp[0] + r * np.cos(t), hp[1] + r * np.sin(t), ":", color="cyan", lw=0.8)
    if example["chosen"] is not None:
        ch = example["chosen"]
        a2.scatter([ch[0]], [ch[1]], s=160, facecolors="none", edgecolors="red", lw=1.5,
                   label="chosen match")
    a2.set_xlim(0, w)
    a2.set_ylim(h, 0)
    a2.set_title(f"Camera 2: {int(cand.sum())} epipolar candidate(s) of {len(d2)} dots")
    a2.legend(fontsize=7, loc="lower right")
    for a in axes:
        a.set_axis_off()
    return axes
