"""Figures of notebook 06: Fig. 13(a, b) measured bubbles against Rayleigh-Plesset, the per-bubble
R0 histogram, the sensitivity of the fit, and the live comparison panel."""
from __future__ import annotations

import os

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ._style import PAPER_GREY, new_axes

__all__ = ["rp_area", "rp_normalised", "r0_histogram", "r0_vs_truth", "rp_sensitivity",
           "rp_sigma_sensitivity", "rp_joint_fit", "rp_widget"]

MODEL_COLOUR = "tab:red"


def _bubble_lines(ax, df, x, y, *, max_lines=300):
    ids = df["bubble"].unique()[:max_lines]
    sub = df[df["bubble"].isin(ids)]
    # one NaN-separated polyline: a single artist for hundreds of bubbles
    parts = []
    for _, g in sub.groupby("bubble", sort=True):
        parts.append(g[[x, y]].to_numpy(float))
        parts.append(np.full((1, 2), np.nan))
    if parts:
        xy = np.vstack(parts)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=PAPER_GREY, lw=0.5, alpha=0.35)
    return len(ids)


def rp_area(tracks, median, model, *, ax=None, R0_mm=None, events=None, title=None,
            extra_models=(), fit_target=None):
    """Fig. 13(a): measured single-bubble areas along the chord and the R-P solution.

    Parameters
    ----------
    tracks : DataFrame
        ``bubble, x_c, area_mm2`` (every bubble drawn as a thin line).
    median : DataFrame
        ``x, median, q25, q75`` (bold line and band).
    model : dict
        From :func:`cavilib.rp_fit.model_solution` (``curve``, ``x_max``,
        ``x_collapse``, ``R0_m``, ``x_inflection``).
    events : DataFrame, optional
        Measured per-bubble events (medians of ``x_max``, ``x_collapse`` marked).
    extra_models : sequence of (label, model dict)
        Further model curves drawn thinner (e.g. other R0 or sigma choices).
    fit_target : DataFrame, optional
        ``x_c, area_mm2``: the median curve the population R0 was fitted to
        (:func:`cavilib.rp.population_median_curve`), drawn dashed over its grid.
    """
    fig, ax = new_axes(ax, figsize=(7.5, 4.4))
    n = _bubble_lines(ax, tracks, "x_c", "area_mm2")
    ax.plot([], [], "-", color=PAPER_GREY, lw=0.8, label=f"measured single bubbles ({n})")
    if len(median):
        ax.fill_between(median["x"], median["q25"], median["q75"], color="k", alpha=0.12, lw=0,
                        label="measured quartiles")
        ax.plot(median["x"], median["median"], "k-", lw=2.2, label="measured median")
    if fit_target is not None and len(fit_target):
        ax.plot(fit_target["x_c"], fit_target["area_mm2"], "--", color="w", lw=3.2)
        ax.plot(fit_target["x_c"], fit_target["area_mm2"], "--", color="0.15", lw=1.6,
                label="fit target: median before the first collapse")
    c = model["curve"]
    r0 = R0_mm if R0_mm is not None else 1e3 * model["R0_m"]
    ax.plot(c["x_c"], c["area_mm2"], "-", color=MODEL_COLOUR, lw=1.8,
            label=f"Rayleigh-Plesset, R0 = {r0:.3f} mm")
    for (lab, m), col in zip(extra_models, ("tab:purple", "tab:orange", "tab:green", "tab:cyan")):
        ax.plot(m["curve"]["x_c"], m["curve"]["area_mm2"], "-", color=col, lw=1.0, label=lab)
    for key, ls in (("x_max", "--"), ("x_collapse", ":")):
        if model.get(key) is not None:
            ax.axvline(model[key], color=MODEL_COLOUR, ls=ls, lw=0.9)
        if events is not None and np.isfinite(events[key]).any():
            ax.axvline(float(np.nanmedian(events[key])), color="k", ls=ls, lw=0.9)
    if model.get("x_inflection") is not None:
        xi = model["x_inflection"]
        ax.plot([xi], [np.interp(xi, c["x_c"], c["area_mm2"])], "o", color=MODEL_COLOUR, ms=5,
                mfc="white", label=f"model inflection x/c = {xi:.3f}")
    ax.plot([], [], "k--", lw=0.9, label="maximum (black: measured median, red: model)")
    ax.plot([], [], "k:", lw=0.9, label="first collapse")
    hi = max(float(tracks["x_c"].max()), model.get("x_collapse") or 0) + 0.05
    ax.set_xlim(0, min(hi, float(c["x_c"].max())))
    ax.set_ylim(bottom=0)
    ax.set_xlabel("x/c [-]")
    ax.set_ylabel("cavity area [mm²]")
    ax.set_title(title or "Fig. 13(a): single bubbles along the chord vs Rayleigh-Plesset")
    # below the x label: the curves fill the plot
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    return ax


def rp_normalised(normalised, median, model_normalised, *, ax=None, title=None):
    """Fig. 13(b): the same, shifted and normalised.

    ``x' = (x - x_start)/(x_collapse - x_start)`` (first detection to first collapse),
    ``A' = A / A_max``: both the first collapse (x' = 1) and the maximum (A' = 1) line up.
    """
    fig, ax = new_axes(ax, figsize=(7.5, 4.4))
    n = _bubble_lines(ax, normalised, "x_n", "area_n")
    ax.plot([], [], "-", color=PAPER_GREY, lw=0.8, label=f"measured single bubbles ({n})")
    if len(median):
        ax.fill_between(median["x"], median["q25"], median["q75"], color="k", alpha=0.12, lw=0)
        ax.plot(median["x"], median["median"], "k-", lw=2.2, label="measured median")
    if len(model_normalised):
        ax.plot(model_normalised["x_n"], model_normalised["area_n"], "-", color=MODEL_COLOUR,
                lw=1.8, label="Rayleigh-Plesset")
    ax.axvline(1.0, color="0.4", ls=":", lw=0.9)
    ax.axhline(1.0, color="0.4", ls=":", lw=0.9)
    xmax = max(1.6, float(np.nanmax(normalised["x_n"])) if len(normalised) else 1.6)
    ax.set_xlim(-0.05, min(xmax, 2.5))
    ax.set_ylim(0, 1.15)
    ax.set_xlabel("x' = (x - x_start) / (x_collapse - x_start) [-]")
    ax.set_ylabel("A / A_max [-]")
    ax.set_title(title or "Fig. 13(b): shifted and normalised")
    ax.legend(fontsize=7, loc="upper right")
    return ax


def r0_histogram(R0_mm, *, truth_mm=None, fit_mm=None, paper_mm=0.3, ax=None, bins=None):
    """Per-bubble fitted R0 [mm], with the twin's true R0 population when given."""
    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    r = np.asarray(R0_mm, float)
    r = r[np.isfinite(r)]
    allv = r if truth_mm is None else np.r_[r, np.asarray(truth_mm, float)]
    if bins is None:
        lo, hi = np.percentile(allv, [0.5, 99.5]) if allv.size else (0.1, 1.0)
        bins = np.linspace(max(lo * 0.9, 0), hi * 1.1 + 1e-6, max(8, min(40, int(np.sqrt(allv.size)) + 4)))
    ax.hist(r, bins=bins, density=True, color="tab:blue", alpha=0.7,
            label=f"fitted per bubble (n = {r.size}, median {np.median(r):.3f} mm)" if r.size else "fitted")
    if truth_mm is not None:
        t = np.asarray(truth_mm, float)
        ax.hist(t, bins=bins, density=True, histtype="step", color="k", lw=1.5,
                label=f"twin truth, single bubbles (n = {t.size}, median {np.median(t):.3f} mm)")
    if fit_mm is not None:
        ax.axvline(fit_mm, color=MODEL_COLOUR, lw=1.5, label=f"population fit {fit_mm:.3f} mm")
    if paper_mm is not None:
        ax.axvline(paper_mm, color="0.3", ls="--", lw=1, label=f"paper {paper_mm} mm")
    ax.set_xlabel("nucleus radius R0 [mm]")
    ax.set_ylabel("probability density [1/mm]")
    ax.set_title("Nucleus radius fitted per bubble")
    ax.legend(fontsize=7)
    return ax


def r0_vs_truth(pairs: pd.DataFrame | None, *, ax=None):
    """Each tracked bubble's fitted R0 against its own true nucleus [mm] (twin only).

    ``pairs``: :func:`cavilib.synth.score.rp_tracked_r0` (columns ``R0_fit_mm``,
    ``R0_true_mm``), or None for user data (the axes then say so).
    """
    fig, ax = new_axes(ax, figsize=(4.6, 4.2))
    if pairs is None or not len(pairs):
        ax.text(0.5, 0.5, "no ground truth (user data)", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return ax
    t = pairs["R0_true_mm"].to_numpy(float)
    f = pairs["R0_fit_mm"].to_numpy(float)
    e = 100 * (f / t - 1)
    lim = [0.0, 1.08 * float(np.nanmax(np.r_[t, f]))]
    ax.plot(lim, lim, color="0.4", lw=1, ls="--", label="fitted = true")
    ax.scatter(t, f, s=14, color="tab:blue", alpha=0.8,
               label=f"{len(t)} bubbles: bias {np.median(e):+.1f} %, median |error| "
                     f"{np.median(np.abs(e)):.0f} %")
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_aspect("equal")
    ax.set_xlabel("true nucleus radius R0 [mm]")
    ax.set_ylabel("fitted R0 [mm]")
    ax.set_title("Per-bubble fit against its own nucleus")
    ax.legend(fontsize=7, loc="lower right")  # the points lie along the diagonal
    return ax


def rp_sensitivity(table: pd.DataFrame, *, ax=None):
    """Fitted R0 and fit RMSE for every sigma mode x convection-speed model.

    ``table``: :func:`cavilib.rp_fit.sensitivity` (the RMSE axis is labelled with its
    ``rms_unit`` column: mm2 for the median-curve objective). Non-cavitating combinations
    (sigma >= -Cp,min) are hatched; fits at a search bound are marked with '!'.
    """
    fig, ax = new_axes(ax, ncols=2, figsize=(10, 3.8))
    speeds = list(dict.fromkeys(table["speed"]))
    modes = list(dict.fromkeys(table["sigma_mode"]))
    w = 0.8 / max(len(modes), 1)
    colours = {"inception_scaled": "tab:blue", "nominal": "tab:orange"}
    for j, mode in enumerate(modes):
        sub = table[table["sigma_mode"] == mode].set_index("speed").reindex(speeds)
        pos = np.arange(len(speeds)) + (j - (len(modes) - 1) / 2) * w
        for a, col in zip(ax, ("R0_mm", "rms")):
            bars = a.bar(pos, sub[col].to_numpy(float), w * 0.95, color=colours.get(mode, "0.5"),
                         label=f"{mode} (σ = {sub['sigma'].iloc[0]:.3f})")
            for b_, cav, bound in zip(bars, sub["cavitates"], sub["at_bound"]):
                if not bool(cav):
                    b_.set_hatch("//")
                if bool(bound):
                    a.annotate("!", (b_.get_x() + b_.get_width() / 2, b_.get_height()),
                               ha="center", va="bottom", color="k")
    unit = (str(table["rms_unit"].iloc[0]) if "rms_unit" in table.columns and len(table)
            else "share of max area")
    for a, lab in zip(ax, ("fitted R0 [mm]", f"fit RMSE [{unit}]")):
        a.set_xticks(range(len(speeds)))
        a.set_xticklabels([s.replace("_", " ") for s in speeds])
        a.set_xlabel("convection speed model")
        a.set_ylabel(lab)
    ax[0].axhline(0.3, color="0.3", ls="--", lw=1, label="paper 0.3 mm")
    for a, col in zip(ax, ("R0_mm", "rms")):
        a.set_ylim(0, 1.35 * float(np.nanmax(table[col].to_numpy(float))))
    ax[0].legend(fontsize=7, loc="upper left")
    ax[1].set_title("hatched: the model does not cavitate (σ ≥ −Cp,min)", fontsize=8)
    fig.suptitle("Sensitivity of the R0 fit to σ and to the convection speed")
    return ax


def rp_sigma_sensitivity(table: pd.DataFrame, *, sigma_eff=None, ax=None):
    """The model's maximum area and first-collapse x/c against sigma, one line per R0.

    ``table``: :func:`cavilib.rp_fit.sigma_sensitivity`; ``sigma_eff`` [-] (the
    run's model sigma) is marked.
    """
    fig, ax = new_axes(ax, ncols=2, figsize=(10, 3.8))
    cmap = plt.get_cmap("viridis")
    r0s = sorted(table["R0_mm"].unique())
    for k, r0 in enumerate(r0s):
        g = table[table["R0_mm"] == r0].sort_values("sigma")
        c = cmap(k / max(len(r0s) - 1, 1))
        ax[0].plot(g["sigma"], g["area_max_mm2"], "o-", ms=3, color=c, label=f"R0 = {r0:.2f} mm")
        ax[1].plot(g["sigma"], g["x_collapse_c"], "o-", ms=3, color=c)
    for a, lab in zip(ax, ("model maximum area [mm²]", "model first collapse x/c [-]")):
        a.set_xlabel("σ_eff [-]")
        a.set_ylabel(lab)
        if sigma_eff is not None:
            a.axvline(sigma_eff, color="0.3", ls="--", lw=1)
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=7)
    fig.suptitle("Sensitivity of the R–P model to σ_eff and R0 (dashed: this run's σ_eff)")
    return ax


def rp_joint_fit(joint: dict, *, ax=None):
    """Objective of the joint (R0, sigma) fit, its bootstrap best fit and the fixed-sigma fit.

    ``joint``: :func:`cavilib.rp_fit.joint_uncertainty`. Left: the RMS [mm²] over the
    (R0, sigma) grid (contours) with the joint best fit and its bootstrap 1-sigma ellipse; right:
    the profile (RMS minimised over sigma) against R0.
    """
    fig, ax = new_axes(ax, ncols=2, figsize=(10, 3.8))
    g = joint["grid"]
    R = np.sort(g["R0_mm"].unique())
    S = np.sort(g["sigma"].unique())
    Z = g.pivot_table(index="R0_mm", columns="sigma", values="rms_mm2").reindex(index=R, columns=S)
    cs = ax[0].contourf(S, R, Z.to_numpy(), levels=15, cmap="magma_r")
    fig.colorbar(cs, ax=ax[0], label="RMS [mm²]")
    ax[0].plot(joint["sigma"], joint["R0_mm"], "c*", ms=12, label="joint best fit")
    ax[0].plot(joint["sigma_fixed"], joint["R0_fixed_mm"], "wo", mec="k",
               label="fit at the model's σ_eff")
    sr, ss, rho = joint["R0_std_mm"], joint["sigma_std"], joint["corr"]
    if np.all(np.isfinite([sr, ss, rho])):
        th = np.linspace(0, 2 * np.pi, 100)
        cov = np.array([[ss**2, rho * ss * sr], [rho * ss * sr, sr**2]])
        w, v = np.linalg.eigh(cov)
        e = v @ (np.sqrt(np.maximum(w, 0))[:, None] * np.stack([np.cos(th), np.sin(th)]))
        ax[0].plot(joint["sigma"] + e[0], joint["R0_mm"] + e[1], "c-", lw=1.2,
                   label="bootstrap 1σ")
    ax[0].set_xlabel("σ_eff [-]")
    ax[0].set_ylabel("R0 [mm]")
    ax[0].legend(fontsize=7)
    p = joint["profile"]
    ax[1].plot(p["R0_mm"], p["rms_mm2"], "o-")
    ax[1].set_xlabel("R0 [mm]")
    ax[1].set_ylabel("RMS minimised over σ [mm²]")
    fig.suptitle(f"Joint fit: R0 = {joint['R0_mm']:.3f} ± {sr:.3f} mm, σ = {joint['sigma']:.4f} "
                 f"± {ss:.4f}, correlation {rho:+.2f}")
    return ax


# ------------------------------------------------------------------------------ live panel
def rp_widget(tracks, median, model_fn, *, R0_mm=0.3, sigma_mode="inception_scaled",
              R0_range_mm=(0.05, 1.0), sigma_modes=("inception_scaled", "nominal"), events=None):
    """A live Fig. 13(a): R0 slider and sigma-mode choice redraw the model over the measurements.

    Parameters
    ----------
    tracks, median, events
        As :func:`rp_area`.
    model_fn : callable
        ``model_fn(R0_mm, sigma_mode) -> model dict`` (e.g.
        ``functools.partial(cavilib.rp_fit.model_for, result)``).

    Returns
    -------
    ipywidgets.VBox
    """
    import ipywidgets as w

    out = w.Output()
    r0 = w.FloatLogSlider(value=R0_mm, base=10, min=np.log10(R0_range_mm[0]),
                          max=np.log10(R0_range_mm[1]), step=0.01, description="R0 [mm]",
                          readout_format=".3f", continuous_update=False)
    mode = w.Dropdown(options=list(sigma_modes), value=sigma_mode, description="σ mode")
    info = w.HTML()

    def _draw(*_):
        m = model_fn(r0.value, mode.value)
        if not m["cavitates"]:
            # sigma >= -Cp,min: the suction peak stays above the vapour pressure, the nucleus only
            # swells and oscillates with its gas: no collapse or rebounds to mark or count
            m = {**m, "x_collapse": None, "x_rebounds": [], "rebound_ratios": []}
        with out:
            out.clear_output(wait=True)
            fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
            rp_area(tracks, median, m, ax=ax, R0_mm=r0.value, events=events,
                    title=f"R0 = {r0.value:.3f} mm, σ = {m['sigma']:.3f} ({mode.value})")
            plt.show()
        fx = lambda v: "—" if v is None else f"{v:.3f}"   # noqa: E731
        if m["cavitates"]:
            info.value = (f"model cavitates (σ = {m['sigma']:.3f} < −Cp,min): max at x/c "
                          f"{fx(m['x_max'])}, first collapse at {fx(m['x_collapse'])}, A_max "
                          f"{fx(m['area_max_mm2'])} mm², {len(m['x_rebounds'])} rebounds")
        else:
            info.value = (f"model does not cavitate (σ = {m['sigma']:.3f} ≥ −Cp,min: the pressure "
                          f"stays above the vapour pressure): the nucleus only swells with its gas "
                          f"(largest at x/c {fx(m['x_max'])}, A_max {fx(m['area_max_mm2'])} mm²); "
                          f"no collapse, no rebounds")

    r0.observe(_draw, "value")
    mode.observe(_draw, "value")
    _draw()
    return w.VBox([w.HBox([r0, mode]), info, out])
