"""Figures of notebook 02: dewarp residual vectors, histograms, Table 3 rows, effect of the vacuum."""
from __future__ import annotations

import numpy as np
import pandas as pd

from ._style import CAMERA_COLOURS, PAPER_GREY, new_axes

__all__ = ["dewarp_quiver", "dewarp_histograms", "table3_bars", "vacuum_effect"]

_CAMS = ("cam1", "cam2")


def _select(residuals: pd.DataFrame, set_name: str, estimator: str) -> pd.DataFrame:
    r = residuals[(residuals["set"] == set_name) & (residuals["estimator"] == estimator)]
    if r.empty:
        raise ValueError(f"no residuals for set={set_name!r}, estimator={estimator!r}")
    return r


def dewarp_quiver(residuals: pd.DataFrame, *, image_size, set_name: str = "test",
                  estimator: str = "ransac", arrow_px: float | None = None, ax=None):
    """Residual vectors on the image: measured before (m - m'), the fitted vacuum displacement
    (H m' - m', smooth: what the homography says the vacuum does) and after (m - H m').

    Each camera's row states the displacement against the noise: the mean length of the fitted
    displacement and the RMS of what the homography leaves (corner-detection noise of both
    images). When the displacement is below the noise, the measured vectors are noise and the
    title says so; the fitted field is then drawn at its own (stated) scale.

    Parameters
    ----------
    residuals : DataFrame
        ``DewarpRun.residuals`` (columns camera, set, estimator, x_px, y_px, dx/dy_before_px,
        dx/dy_after_px, before_px, after_px).
    image_size : (int, int)
        (width, height) [px].
    arrow_px : float, optional
        Residual length [px] drawn as an arrow of 10 % of the image width in the measured
        panels; default the 95th percentile of the "before" lengths.
    ax : (2, 3) array of axes, optional
        Rows cam1, cam2; columns measured before, fitted displacement, after.
    """
    fig, axes = new_axes(ax, nrows=2, ncols=3, figsize=(14, 8.4))
    r = _select(residuals, set_name, estimator)
    w, h = image_size
    ref = float(arrow_px or np.percentile(r["before_px"], 95) or 1.0)
    for i, cam in enumerate(_CAMS):
        rc = r[r["camera"] == cam]
        fx = (rc["dx_before_px"] - rc["dx_after_px"]).to_numpy(float)
        fy = (rc["dy_before_px"] - rc["dy_after_px"]).to_numpy(float)
        signal = float(np.mean(np.hypot(fx, fy)))
        noise = float(np.sqrt(np.mean(rc["after_px"].to_numpy(float) ** 2)))
        ref_fit = float(np.percentile(np.hypot(fx, fy), 95)) or ref
        panels = (("before", rc["dx_before_px"], rc["dy_before_px"], ref,
                   f"measured before: m − m′, mean {rc['before_px'].mean():.3f} px"),
                  ("fit", fx, fy, ref_fit,
                   f"fitted displacement H m′ − m′, mean {signal:.3f} px"),
                  ("after", rc["dx_after_px"], rc["dy_after_px"], ref,
                   f"after: m − H m′, RMS {noise:.3f} px"))
        below = signal < noise
        verdict = (f"below the noise ({noise:.3f} px RMS):\nthe measured vectors are noise; "
                   f"this is the vacuum's\neffect (drawn ×{ref / ref_fit:.0f})"
                   if below else f"above the corner noise ({noise:.3f} px RMS)")
        for j, (key, dx, dy, rf, label) in enumerate(panels):
            a = axes[i, j]
            scale = rf / (0.1 * w)  # px of residual per px of image
            q = a.quiver(rc["x_px"], rc["y_px"], np.asarray(dx, float), -np.asarray(dy, float),
                         angles="xy", scale_units="xy", scale=scale,
                         color="k" if key == "fit" else CAMERA_COLOURS[cam], width=0.003)
            a.quiverkey(q, 0.76, -0.155, rf, f"{rf:.3f} px", labelpos="E", coordinates="axes",
                        fontproperties={"size": 7})   # beside the x label
            a.set_xlim(0, w)
            a.set_ylim(h, 0)
            a.set_aspect("equal")
            title = f"{cam}: {label}"
            if key == "fit":
                title += "\n" + verdict
            a.set_title(title, fontsize=8, loc="left",
                        color="tab:red" if (key == "fit" and below) else "k")
            a.set_xlabel("x [px]")
            a.set_ylabel("y [px]")
    return axes


def dewarp_histograms(residuals: pd.DataFrame, *, set_name: str = "test",
                      estimator: str = "ransac", bins: int = 30, ax=None):
    """Histograms of |m - m'| and |m - H m'| per camera [px]."""
    fig, axes = new_axes(ax, ncols=2, figsize=(10, 3.6))
    r = _select(residuals, set_name, estimator)
    edges = np.linspace(0, max(r["before_px"].max(), r["after_px"].max()) * 1.02, bins + 1)
    for a, cam in zip(np.ravel(axes), _CAMS):
        rc = r[r["camera"] == cam]
        a.hist(rc["before_px"], bins=edges, color="0.6", alpha=0.8,
               label=f"before, mean {rc['before_px'].mean():.3f} px")
        a.hist(rc["after_px"], bins=edges, color=CAMERA_COLOURS[cam], alpha=0.7,
               label=f"after, mean {rc['after_px'].mean():.3f} px")
        a.set_xlabel("residual [px]")
        a.set_title(f"{cam}: {set_name} pairs ({estimator})", fontsize=9)
        a.set_ylabel("corners [count]")
        a.legend(fontsize=7, loc="upper right")
    return axes


def table3_bars(table: pd.DataFrame, *, ax=None):
    """The four total-reprojection rows of Table 3 [mm], this run next to the paper.

    ``table`` is :func:`cavilib.stages.dewarp.table3_rows` (columns "this run [mm]",
    "paper [mm]", one row per Table 3 line).
    """
    fig, ax = new_axes(ax, figsize=(8.0, 3.8))
    x = np.arange(len(table))
    ax.bar(x - 0.2, table["this run [mm]"], 0.4, color="tab:blue", label="this run")
    ax.bar(x + 0.2, table["paper [mm]"], 0.4, color=PAPER_GREY, label="paper (Table 3)")
    for xi, v in zip(x, table["this run [mm]"]):
        ax.text(xi - 0.2, v, f"{v:.3f}", ha="center", va="bottom", fontsize=7)
    labels = [s.replace(" total reprojection error ", "\n").replace("(", "").replace(")", "")
              for s in table.index]
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel("adjacent-corner error [mm]")
    ax.set_title("Table 3: total reprojection error under vacuum", fontsize=10)
    ax.set_ylim(0, 1.25 * max(float(np.nanmax(table["this run [mm]"])),
                               float(np.nanmax(table["paper [mm]"]))))
    ax.legend(fontsize=8, loc="upper left")
    return ax


def vacuum_effect(compare: pd.DataFrame, *, ax=None):
    """How the correction's effect grows with the vacuum: one group per condition with a run.

    ``compare`` is :func:`cavilib.stages.dewarp.compare_conditions`: left, the 2-D residuals
    before / after [px]; right, the mean 3-D error without / with dewarping [mm] (and on the
    twin's noise-free corners, if present). Conditions without a run are left out of the axes
    and named in the figure's footnote (no placeholder panels).
    """
    fig, axes = new_axes(ax, ncols=2, figsize=(11, 4.0))
    a2, a3 = np.ravel(axes)
    avail = compare["available"].to_numpy(bool)
    missing = compare.loc[~avail, "condition"].tolist()
    compare = compare[avail]
    x = np.arange(len(compare))
    labels = [f"{c}\nσv/σvi={s:.2f}\nΔp={dp / 1e3:.1f} kPa" if dp is not None and np.isfinite(dp)
              else f"{c}\nσv/σvi={s:.2f}"
              for c, s, dp in zip(compare["condition"], compare["sigma_ratio"],
                                  compare["delta_p_pa"])]
    get = lambda col: compare[col].to_numpy(float) if col in compare else np.full(len(x), np.nan)
    a2.bar(x - 0.2, get("before_mean_px"), 0.4, color="0.6", label="before (m − m′)")
    a2.bar(x + 0.2, get("after_mean_px"), 0.4, color="tab:blue", label="after (m − H m′)")
    a2.set_ylabel("mean 2-D residual, fresh pairs [px]")
    a3.bar(x - 0.2, get("without_mean_mm"), 0.4, color="0.6", label="without dewarping")
    a3.bar(x + 0.2, get("with_mean_mm"), 0.4, color="tab:blue", label="with dewarping")
    if "true_corners_without_mean_mm" in compare:
        a3.plot(x - 0.2, get("true_corners_without_mean_mm"), "kv", ms=6,
                label="noise-free corners, without")
        a3.plot(x + 0.2, get("true_corners_with_mean_mm"), "k^", ms=6,
                label="noise-free corners, with")
    a3.set_ylabel("mean |adjacent-corner error| [mm]")
    cols3 = ["without_mean_mm", "with_mean_mm", "true_corners_without_mean_mm",
             "true_corners_with_mean_mm"]
    for a, cols in ((a2, ["before_mean_px", "after_mean_px"]), (a3, cols3)):
        a.set_xlim(-0.7, len(x) - 0.3)
        a.set_xticks(x)
        a.set_xticklabels(labels, fontsize=8)
        v = np.concatenate([get(c) for c in cols])
        top = float(np.nanmax(v)) if np.isfinite(v).any() else 0.0
        a.set_ylim(0, 1.45 * top if top > 0 else 1.0)   # room for the legend above the bars
        a.legend(fontsize=7, loc="upper left", ncol=2)
    a2.set_title("2-D residuals against the vacuum", fontsize=10)
    a3.set_title("3-D error against the vacuum", fontsize=10)
    if missing:
        # a condition's run compares itself with the conditions run before it (make reproduce
        # runs B, C, then A, whose figure holds all three); say which these are
        fig.supxlabel("conditions compared: those with notebook 02 results in this run folder ("
                      + ", ".join(compare["condition"]) + "); " + ", ".join(missing)
                      + " joins once its notebook 02 has run", fontsize=8, color="0.3")
    return axes
