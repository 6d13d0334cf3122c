"""Measured single bubbles against the Rayleigh-Plesset model (paper §4.2, Eqs. 6-7, Fig. 13).

What it does
------------
1. Cp(x/c) of the foil from :mod:`cavilib.aero` (panel method at ``condition.alpha_deg`` or the
   user's table: ``aero.source`` / ``aero.table``).
2. The model's cavitation number (``rp.sigma_mode``). Default ``inception_scaled``:
   ``sigma_eff = (sigma_v / sigma_vi) (-Cp,min)``. Reason: the inviscid -Cp,min of NACA 0015 at
   alpha = 0 is about 0.52, below the measured inception index sigma_vi = 0.66, so with the
   nominal sigma_v = 0.97 x 0.66 = 0.64 the pressure never falls below the vapour pressure and the
   model bubble does not cavitate (only its gas expands quasi-statically). Keeping the distance
   from inception makes the model incept at sigma_v/sigma_vi = 1 exactly like the tunnel. The
   ``nominal`` choice is kept for the sensitivity study, which reports whether it cavitates.
3. The convection speed (``rp.speed``): the local inviscid surface speed V sqrt(1 - Cp), the free
   stream V, or ``measured`` (each bubble's mean speed from notebook 05's features table, or from
   its track; the population fit and the model curve use the median of those speeds).
4. The nucleus radius R0: one for the population (:func:`cavilib.rp.fit_R0`, as the paper did,
   which found 0.3 mm) and one per bubble (the R0 distribution). The population fit
   (``rp.fit_objective: median_curve``) matches the model curve to the population's median area
   curve along the chord in mm2; where the model area is monotone in R0 (before the first
   collapse) the median curve is the model curve of the median nucleus, so the fit recovers the
   median R0. The former objective (``relative_points``: every point's residual scaled by its
   bubble's maximum) is kept for comparison; it is biased low when the sizes spread. By default the fit uses each
   bubble's points up to its first collapse (``rp.fit_range``), because the rebounds are where
   the spherical model is known to be poorest (§4.2).
5. The comparison in numbers: positions of the maximum and of the first collapse (model events
   exactly from the integration; measured: median over bubbles of :func:`cavilib.features.curve_events`
   on each curve), the growth shape, the rebounds, and the sensitivity of the fitted R0 and of the
   fit RMSE to the sigma choice and to the speed model.

Fig. 13(b) normalisation (§4.2), exactly
---------------------------------------
For each measured bubble ``A' = A / A_max`` (A_max: its largest area, which precedes the first
collapse) and ``x' = (x - x_start) / (x_collapse - x_start)`` with ``x_start`` the position of its
first detection (its first track point) and ``x_collapse`` the position of its first collapse (the
first trough after the maximum; rebounds are excluded from the scaling). Bubbles without a
detected collapse are left out of Fig. 13(b). For the model ``x_start`` is where the model area
first reaches ``f A_max`` with ``f`` the median over the measured bubbles of (first detected area /
maximum area): the model bubble is "detected" at the same relative size as the measured ones.
Hence x' = 0 at detection, x' = 1 at the first collapse, and A' = 1 at the maximum.

The measured side (track tidying, events, selection, median curve, normalisation, speeds) is in
:mod:`cavilib.features`; the model in :mod:`cavilib.rp`. Everything here takes arrays,
DataFrames and keywords; stage 06 (:mod:`cavilib.stages.rp_compare`) turns params into a
:class:`ModelSetup` and writes the files, and :mod:`cavilib.synth.score` scores the result
against the twin's truth.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
import pandas as pd

from . import aero, rp
from .errors import InputError
from .summary import Summary, median_or_none, quartiles
from .features import (SPEED_COLUMNS, measured_events, measured_speeds, median_curve, normalise,
                       select_complete, validate_tracks)

__all__ = ["ModelSetup", "RPComparison", "OBJECTIVE_DOC", "pressure_coefficient", "model_solution",
           "fit_population", "fit_per_bubble", "sensitivity", "compare", "model_for",
           "synthetic_tracks", "summary_table", "statements", "sigma_sensitivity",
           "joint_uncertainty", "RPSummary", "GrowthSummary", "ReboundSummary",
           "AGREE_X_C", "AGREE_REBOUND_X_C", "AGREE_AREA_SHARE",
           "LARGER_SHARE"]

log = logging.getLogger(__name__)

#: what each population objective minimises (written to ``rp_fit.json``)
OBJECTIVE_DOC = {
    "median_curve": "RMS over a common x/c grid of A_model(x; R0) - median_b A_b(x) [mm2]: the population's "
                    "median curve, each bubble within its observed range, undetected ones at the lowest rank "
                    "(cavilib.rp.fit_R0, cavilib.rp.population_median_curve)",
    "relative_points": "RMS over points of (A_model(x_i; R0) - A_i) / max_b(A) (cavilib.rp.fit_R0; "
                       "biased low for a spread of sizes)"}


@dataclass(frozen=True)
class ModelSetup:
    """Everything the model needs besides R0 (SI inside, as :mod:`cavilib.rp`).

    Attributes
    ----------
    cp : callable
        ``cp(x_c) -> Cp`` on the suction (upper) side [-].
    cp_min, x_cp_min : float
        Minimum Cp [-] and its position [-].
    cp_source : str
        ``"panel NACA 0015, alpha = 0 deg, 240 panels"`` or ``"table <path>"``.
    sigma_ratio, sigma_vi : float
        sigma_v / sigma_vi and sigma_vi [-].
    velocity : float
        Free-stream speed [m/s].
    chord : float
        Chord [m].
    fluid : cavilib.rp.Fluid
    sigma_mode, speed : str
        Defaults of the comparison (params ``rp.sigma_mode``, ``rp.speed``).
    R0_bounds : tuple of float
        Search interval of the fits [m].
    x_end_c : float
        End of the model curve [-].
    rebound_ratio : float
        Rebound threshold as a share of the maximum area [-].
    rtol : float
        Integration tolerance of the fits [-].
    fit_range : {'to_collapse', 'all'}
    fit_objective : {'median_curve', 'relative_points'}
        Objective of the population fit (:func:`cavilib.rp.fit_R0`).
    x0_c : float
        Where the model nucleus starts, in equilibrium (``p_G0 = p(x0_c) - pv + 2S/R0``) [-].
        The fitted R0 depends on it: the gas content set at the leading edge (Cp ~ 1) is ten
        times that set at x/c = 0.03 (Cp ~ -0.4), so the same measured growth needs a smaller
        nucleus when it starts at the leading edge.
    """

    cp: Callable
    cp_min: float
    x_cp_min: float
    cp_source: str
    sigma_ratio: float = 0.97
    sigma_vi: float = 0.66
    velocity: float = 8.0
    chord: float = 0.2
    fluid: rp.Fluid = field(default_factory=rp.Fluid)
    sigma_mode: str = "inception_scaled"
    speed: str = "local"
    R0_bounds: tuple = (0.02e-3, 2.0e-3)
    x_end_c: float = 0.6
    rebound_ratio: float = 0.1
    rtol: float = 1e-6
    fit_range: str = "to_collapse"
    fit_objective: str = "median_curve"
    x0_c: float = 0.0
    complete_lives: bool = True
    max_first_area_ratio: float = 0.5

    def sigma(self, mode: str | None = None) -> float:
        """The model's cavitation number for ``mode`` (default: ``self.sigma_mode``) [-]."""
        return rp.effective_sigma(self.sigma_ratio, self.sigma_vi, self.cp_min,
                                  mode=mode or self.sigma_mode)

    def cavitates(self, mode: str | None = None) -> bool:
        """True if the suction peak falls below the vapour pressure: sigma < -Cp,min."""
        return bool(self.sigma(mode) < -self.cp_min)

    def model_kw(self, speed) -> dict:
        """Keyword arguments of :func:`cavilib.rp.travelling_population` (without sigma)."""
        return dict(velocity=self.velocity, cp=self.cp, chord=self.chord, fluid=self.fluid,
                    speed=speed, x0_c=self.x0_c)


def pressure_coefficient(*, naca: str = "0015", alpha_deg: float = 0.0, n_panels: int = 240,
                         table=None) -> tuple:
    """Cp of the suction side: ``(cp_function, cp_min, x_cp_min, source)``.

    Parameters
    ----------
    naca : str
        NACA 4-digit code of the foil (panel method).
    alpha_deg : float
        Angle of attack [deg].
    n_panels : int
        Panels of :func:`cavilib.aero.pressure_distribution` (rounded up to even).
    table : path, optional
        A CSV read by :func:`cavilib.aero.load_cp_table` (upper side if it has a ``side``
        column) instead of the panel method.

    Returns
    -------
    tuple
        ``cp(x_c) -> Cp`` [-], Cp,min [-], its position [-], a description of the source.

    Raises
    ------
    InputError
        Cp,min is not negative (no suction peak: check the table's sign convention).
    """
    if table is not None:
        tab = aero.load_cp_table(table)
        src = f"table {table}"
    else:
        n = int(n_panels) + int(n_panels) % 2
        tab = aero.pressure_distribution(naca, alpha_deg, n_panels=n)
        src = f"panel NACA {naca}, alpha = {alpha_deg:g} deg, {n} panels"
    cpf = aero.cp_function(tab, side="upper")
    cmin, xmin = aero.cp_min(tab, side="upper")
    if not cmin < 0:
        raise InputError(f"{src}: Cp,min = {cmin:g} is not negative; a cavitating foil needs a "
                         "suction peak (check the table's sign convention, cp = (p - p_inf)/q)")
    return cpf, cmin, xmin, src


def _r2_linear(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 4 or np.ptp(x) <= 0:
        return None
    c = np.polyfit(x, y, 1)
    ss = float(np.sum((y - y.mean()) ** 2))
    return None if ss <= 0 else float(1 - np.sum((y - np.polyval(c, x)) ** 2) / ss)


# ----------------------------------------------------------------------------------------------
# the model
def _speed_arg(setup: ModelSetup, speed: str, speeds, ids=None):
    if speed in ("local", "free_stream"):
        return speed
    if speed != "measured":
        raise InputError(f"speed={speed!r} (`rp.speed`); use local, free_stream or measured")
    if speeds is None or len(speeds) == 0:
        raise InputError("`rp.speed: measured` needs the bubbles' speeds: a features table with "
                         f"one of the columns {list(SPEED_COLUMNS)} (notebook 05's "
                         "data/bubble_features.csv) or t_s in the tracks; or use local / free_stream")
    if ids is None:
        return float(np.median(speeds.to_numpy()))
    return speeds.reindex(ids).fillna(float(np.median(speeds.to_numpy()))).to_numpy(float)


def model_solution(R0_m: float, setup: ModelSetup, *, sigma_mode: str | None = None,
                   speed: str | None = None, speeds=None, x_end_c: float | None = None,
                   start_ratio: float = 0.0, rtol: float = 1e-7) -> dict:
    """The R-P travelling bubble for one R0 and its key events along the chord.

    Parameters
    ----------
    R0_m : float
        Nucleus radius [m].
    setup : ModelSetup
    sigma_mode, speed : str, optional
        Override ``setup.sigma_mode`` / ``setup.speed``.
    speeds : Series, optional
        Measured speeds [m/s] (``speed='measured'``: their median is used).
    x_end_c : float, optional
        End of the curve [-] (default ``setup.x_end_c``).
    start_ratio : float
        The model's "first detection": where its area first reaches ``start_ratio * A_max``
        (for Fig. 13(b) and the growth window).
    rtol : float

    Returns
    -------
    dict
        ``curve`` (DataFrame ``x_c, t_s, R_m, area_mm2, dA_dx_mm2``, x strictly increasing),
        ``sigma``, ``cavitates`` (sigma < -Cp,min), ``growth_ratio`` (R_max/R0), ``x_max``,
        ``area_max_mm2``, ``x_collapse``, ``x_rebounds`` / ``rebound_ratios`` (area of each
        rebound / maximum, those above ``setup.rebound_ratio``), ``x_start``, ``x_inflection``
        (largest dA/dx during growth: where the growth turns from convex to concave; None if
        the growth has no convex part), ``r2_linear_growth`` (linear fit of A(x) from x_start to
        x_max on a uniform grid).
    """
    mode = sigma_mode or setup.sigma_mode
    sp = _speed_arg(setup, speed or setup.speed, speeds)
    sig = setup.sigma(mode)
    x_end = float(x_end_c or setup.x_end_c)
    tb = rp.travelling_bubble(R0_m, sigma=sig, x_end_c=x_end, rtol=rtol, atol=rtol * 1e-2,
                              rebound_ratio=math.sqrt(setup.rebound_ratio), **setup.model_kw(sp))
    tab = tb.table
    keep = np.r_[True, np.diff(tab["x_c"].to_numpy()) > 0]
    tab = tab[keep].reset_index(drop=True)
    x, t = tab["x_c"].to_numpy(), tab["t_s"].to_numpy()
    R, Rd = tab["R_m"].to_numpy(), tab["Rdot_m_s"].to_numpy()
    with np.errstate(divide="ignore", invalid="ignore"):   # steps within a collapse: dt ~ 0
        dxdt = np.gradient(x, t)
        dA_dx = 2 * np.pi * R * Rd * 1e6 / dxdt              # [mm2 per unit x/c]
    dA_dx = np.where(np.isfinite(dA_dx), dA_dx, np.nan)
    curve = pd.DataFrame({"x_c": x, "t_s": t, "R_m": R, "area_mm2": tab["area_mm2"].to_numpy(),
                          "dA_dx_mm2": dA_dx})
    ev = tb.events
    fin = lambda v: None if v is None or not np.isfinite(v) else float(v)   # noqa: E731
    out = {"R0_m": float(R0_m), "sigma": sig, "sigma_mode": mode,
           "speed": sp if isinstance(sp, str) else f"measured median {sp:.3g} m/s",
           "cavitates": setup.cavitates(mode), "curve": curve,
           "x_max": fin(ev["x_max_c"]), "area_max_mm2": fin(ev["area_max_mm2"]),
           "growth_ratio": fin(ev["R_max_m"] / R0_m) if fin(ev["R_max_m"]) else None,
           "x_collapse": fin(ev["x_collapse_c"]), "x_rebounds": [], "rebound_ratios": [],
           "x_start": None, "x_inflection": None, "r2_linear_growth": None}
    if out["x_max"] is None:
        return out
    re = rp.radius_events(tb.table["t_s"], tb.table["R_m"], tb.table["Rdot_m_s"],
                          rebound_ratio=math.sqrt(setup.rebound_ratio))
    if out["x_collapse"] is not None and re["t_rebounds"].size:
        out["x_rebounds"] = np.interp(re["t_rebounds"], tb.table["t_s"], tb.table["x_c"]).tolist()
        out["rebound_ratios"] = ((re["R_rebounds"] / re["R_max"]) ** 2).tolist()
    amax = out["area_max_mm2"]
    a = curve["area_mm2"].to_numpy()
    i_max = int(np.searchsorted(x, out["x_max"]))
    above = np.flatnonzero(a[: max(i_max, 1)] >= start_ratio * amax)
    i0 = int(above[0]) if above.size else 0
    out["x_start"] = float(np.interp(start_ratio * amax, a[max(i0 - 1, 0): i0 + 1],
                                     x[max(i0 - 1, 0): i0 + 1])) if i0 > 0 else float(x[0])
    grow = slice(i0, max(i_max, i0 + 1))
    g = dA_dx[grow]
    if g.size >= 3 and np.isfinite(g).any():
        k = int(np.nanargmax(g))
        if 0 < k < g.size - 1:           # an interior maximum of the slope: an inflection
            xs = x[grow]
            y0, y1, y2 = g[k - 1], g[k], g[k + 1]
            den = y0 - 2 * y1 + y2
            off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
            h = (xs[k + 1] - xs[k - 1]) / 2
            out["x_inflection"] = float(xs[k] + np.clip(off, -1, 1) * h)
    xu = np.linspace(out["x_start"], out["x_max"], 200)
    out["r2_linear_growth"] = _r2_linear(xu, np.interp(xu, x, a))
    return out


def _fit_points(tracks, before, fit_range):
    m = tracks if fit_range == "all" else tracks[before.to_numpy()]
    return m[["bubble", "x_c", "area_mm2"]]


def fit_population(tracks: pd.DataFrame, before: pd.Series, setup: ModelSetup, *,
                   sigma_mode: str | None = None, speed: str | None = None, speeds=None) -> dict:
    """One R0 for all bubbles (:func:`cavilib.rp.fit_R0` with ``setup.fit_objective``).

    Default objective: the model curve against the population's median area curve [mm2], which
    recovers the median nucleus (the reason is in :func:`cavilib.rp.fit_R0`).

    Returns ``{'R0_m', 'rms', 'rms_unit', 'rms_rel', 'objective', 'n_points', 'n_bubbles',
    'n_grid', 'x_range', 'sigma', 'sigma_mode', 'speed', 'at_bound'}``; ``at_bound`` is True when the optimum sits within 1 % (in ln R0) of a bound,
    i.e. the model cannot reproduce the measurements with any R0 in ``rp.R0_bounds_mm``.
    """
    mode = sigma_mode or setup.sigma_mode
    sp_name = speed or setup.speed
    sp = _speed_arg(setup, sp_name, speeds)
    sig = setup.sigma(mode)
    res = rp.fit_R0(_fit_points(tracks, before, setup.fit_range), sigma=sig,
                    objective=setup.fit_objective, bounds=setup.R0_bounds, rtol=setup.rtol, atol=setup.rtol * 1e-2,
                    **setup.model_kw(sp))
    lo, hi = np.log(setup.R0_bounds)
    lr = np.log(res["R0_m"])
    res.update(sigma=sig, sigma_mode=mode, speed=sp_name,
               at_bound=bool(min(lr - lo, hi - lr) < 0.01 * (hi - lo)))
    return res


def fit_per_bubble(tracks: pd.DataFrame, before: pd.Series, setup: ModelSetup, *,
                   sigma_mode: str | None = None, speed: str | None = None,
                   speeds=None) -> pd.DataFrame:
    """One R0 per bubble (``fit_R0(per_bubble=True)``): ``bubble, R0_m, rms, at_bound``.

    With ``speed='measured'`` every bubble is convected at its own measured speed.
    """
    m = _fit_points(tracks, before, setup.fit_range)
    ids = np.unique(m["bubble"].to_numpy())
    sp = _speed_arg(setup, speed or setup.speed, speeds, ids=ids)
    res = rp.fit_R0(m, per_bubble=True, objective=setup.fit_objective,
                    sigma=setup.sigma(sigma_mode), bounds=setup.R0_bounds,
                    rtol=setup.rtol, atol=setup.rtol * 1e-2, **setup.model_kw(sp))
    lo, hi = np.log(setup.R0_bounds)
    lr = np.log(res["R0_m"].to_numpy())
    res["at_bound"] = np.minimum(lr - lo, hi - lr) < 0.01 * (hi - lo)
    return res


def sensitivity(tracks, before, setup: ModelSetup, *, speeds=None, start_ratio=0.0,
                known: dict | None = None, rtol: float = 1e-5) -> pd.DataFrame:
    """Population fit for every sigma mode x speed model (``measured`` only if speeds exist).

    ``known``: ``{(sigma_mode, speed): fit}`` results to reuse (the main fit). The refits use
    ``max(setup.rtol, rtol)``: at 1e-5 the fitted R0 moves by about 0.3 % against 1e-6, far less
    than the differences between the model choices.

    Returns
    -------
    DataFrame
        One row per combination: ``sigma_mode, speed, sigma, cavitates, R0_mm, rms, rms_unit,
        rms_rel, at_bound,
        growth_ratio, x_max, x_collapse, area_max_mm2``.
    """
    speeds_avail = ["local", "free_stream"] + (["measured"] if speeds is not None and len(speeds) else [])
    known = known or {}
    fast = replace(setup, rtol=max(setup.rtol, rtol))
    rows = []
    for mode in ("inception_scaled", "nominal"):
        for sp in speeds_avail:
            f = known.get((mode, sp)) or fit_population(tracks, before, fast, sigma_mode=mode,
                                                        speed=sp, speeds=speeds)
            m = model_solution(f["R0_m"], setup, sigma_mode=mode, speed=sp, speeds=speeds,
                               rtol=1e-6, start_ratio=start_ratio)
            rows.append({"sigma_mode": mode, "speed": sp, "sigma": f["sigma"],
                         "cavitates": m["cavitates"], "R0_mm": 1e3 * f["R0_m"], "rms": f["rms"],
                         "rms_unit": f["rms_unit"], "rms_rel": f["rms_rel"],
                         "at_bound": f["at_bound"], "growth_ratio": m["growth_ratio"],
                         "x_max": m["x_max"], "x_collapse": m["x_collapse"],
                         "area_max_mm2": m["area_max_mm2"]})
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------------------------
# the typed summary (written as ``06_summary.json``; field order = the file's key order)
_OMIT = {"omit_none": True}


@dataclass(frozen=True)
class GrowthSummary(Summary):
    """The growth shape of model and measurements (positions [-], areas [mm2], R2 [-])."""

    x_inflection_model: float | None
    paper_x_inflection_model: float
    r2_linear_model: float | None
    window_model: list
    r2_linear_measured_median: float | None
    window_measured_median: tuple | None
    r2_linear_measured_per_bubble_median: float | None
    area_at_x010_model_mm2: float
    area_at_x010_measured_median_mm2: float | None
    model_start_ratio: float
    x_start_model: float | None
    x_start_measured_median: float | None


@dataclass(frozen=True)
class ReboundSummary(Summary):
    """Rebounds of the model and the measurements; ``per_bubble_vs_truth`` on the twin only
    (:func:`cavilib.synth.score.rp_scores`)."""

    threshold_share_of_max: float
    model: dict
    measured: dict
    per_bubble_vs_truth: dict | None = field(default=None, metadata=_OMIT)


@dataclass(frozen=True)
class RPSummary(Summary):
    """Stage 06's summary: the fit, the model and the measured events in numbers.

    Positions are chord fractions [-], areas [mm2], radii [mm]; ``sensitivity`` and
    ``twin_truth`` (from :func:`cavilib.synth.score.rp_scores`) are left out of the file when
    not computed.
    """

    R0_fit_mm: float
    fit_rmse: float
    fit_rmse_unit: str
    fit_rmse_rel: float
    fit_objective: str
    fit_x_range: list | None
    fit_at_bound: bool
    fit_n_points: int
    fit_n_bubbles: int
    fit_range: str
    paper_R0_mm: float
    sigma_mode: str
    sigma: float
    speed: str
    cp_source: str
    cp_min: float
    x_cp_min: float
    model_x0_c: float
    model_cavitates: bool
    model_growth_ratio: float | None
    n_bubbles: int
    n_with_collapse: int
    n_single_tracked: int
    n_excluded: dict | None
    n_collapse_at_track_end: int
    x_c_max_model: float | None
    x_c_max_measured: float | None
    x_c_collapse_model: float | None
    x_c_collapse_measured: float | None
    area_max_model_mm2: float | None
    area_max_measured_mm2: dict
    rebounds: ReboundSummary
    growth: GrowthSummary
    measured_speed_m_s: dict | None
    per_bubble_R0_mm: dict | None
    normalisation: str
    n_normalised: int
    sensitivity: dict | None = field(default=None, metadata=_OMIT)
    twin_truth: dict | None = field(default=None, metadata=_OMIT)


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RPComparison:
    """Everything notebook 06 shows.

    Attributes
    ----------
    setup : ModelSetup
    tracks : DataFrame
        The measured single bubbles used (``bubble, x_c, area_mm2[, t_s], before_collapse``).
    events : DataFrame
        Per measured bubble (:func:`measured_events`).
    speeds : Series or None
        Measured speeds [m/s].
    fit : dict
        Population fit (:func:`fit_population`).
    model : dict
        :func:`model_solution` for the fitted R0.
    per_bubble : DataFrame or None
        :func:`fit_per_bubble`.
    median : DataFrame
        Median measured curve along the chord (:func:`median_curve`, x = x_c).
    normalised : DataFrame
        Measured rows with ``x_n, area_n`` (:func:`normalise`).
    median_normalised : DataFrame
        Median of the normalised curves (x = x_n).
    model_normalised : DataFrame
        ``x_n, area_n`` of the model.
    sensitivity : DataFrame or None
    truth : dict or None
        The twin's true single-bubble R0 population.
    summary : RPSummary
    files : dict
    """

    setup: ModelSetup
    tracks: pd.DataFrame
    events: pd.DataFrame
    speeds: pd.Series | None
    fit: dict
    model: dict
    per_bubble: pd.DataFrame | None
    median: pd.DataFrame
    normalised: pd.DataFrame
    median_normalised: pd.DataFrame
    model_normalised: pd.DataFrame
    sensitivity: pd.DataFrame | None
    truth: dict | None
    summary: RPSummary
    files: dict = field(default_factory=dict)


def compare(tracks, setup: ModelSetup, *, features: pd.DataFrame | None = None,
            per_bubble: bool = True, with_sensitivity: bool = True,
            what: str = "tracks") -> RPComparison:
    """The whole comparison on a track table (no files): see the module docstring.

    Parameters
    ----------
    tracks : DataFrame
        ``bubble, x_c, area_mm2`` (``t_s`` optional), e.g. notebook 05's tracks or your own.
    setup : ModelSetup
        Built by hand or by stage 06's ``setup_from_params``.
    features : DataFrame, optional
        Per-bubble features with a speed column (for ``speed='measured'``).
    per_bubble, with_sensitivity : bool
        Also fit one R0 per bubble / run the sensitivity study.

    Returns
    -------
    RPComparison
    """
    t = validate_tracks(tracks, what=what)
    ev, before = measured_events(t, rebound_ratio=setup.rebound_ratio)
    n_tracked, excluded = int(len(ev)), None
    if setup.complete_lives:
        keep, excluded = select_complete(ev, max_first_area_ratio=setup.max_first_area_ratio)
        if keep.size == 0:
            raise InputError(f"{what}: none of the {len(ev)} single bubbles has a complete life "
                             "(growth seen from below rp.max_first_area_ratio of its maximum, and a "
                             f"first collapse; excluded: {excluded}); set `rp.complete_lives: false` "
                             "to compare them anyway")
        sel = t["bubble"].isin(keep).to_numpy()
        t, before = t[sel].reset_index(drop=True), before[sel].reset_index(drop=True)
        ev = ev[ev["bubble"].isin(keep)].reset_index(drop=True)
    t["before_collapse"] = before.to_numpy()
    speeds = measured_speeds(t, features, chord=setup.chord)
    if setup.speed == "measured" and speeds is None:
        _speed_arg(setup, "measured", None)            # raises the explanatory error
    start_ratio = float(np.median(ev["first_area_ratio"]))
    fit = fit_population(t, before, setup, speeds=speeds)
    model = model_solution(fit["R0_m"], setup, speeds=speeds, start_ratio=start_ratio)
    per = fit_per_bubble(t, before, setup, speeds=speeds) if per_bubble else None
    lo, hi = t["x_c"].min(), t["x_c"].max()
    med = median_curve(t, np.arange(np.floor(lo * 400) / 400, hi + 1e-9, 0.0025))
    norm = normalise(t, ev)
    med_n = median_curve(norm, np.arange(0.0, max(1.05, norm["x_n"].max() if len(norm) else 1.05)
                                         + 1e-9, 0.01), x="x_n", area="area_n") \
        if len(norm) else pd.DataFrame(columns=["x", "median", "q25", "q75", "n"])
    mc = model["curve"]
    if model["x_collapse"] is not None and model["x_start"] is not None:
        xn = (mc["x_c"] - model["x_start"]) / (model["x_collapse"] - model["x_start"])
        model_n = pd.DataFrame({"x_n": xn, "area_n": mc["area_mm2"] / model["area_max_mm2"]})
    else:
        model_n = pd.DataFrame({"x_n": [], "area_n": []})
    sens = sensitivity(t, before, setup, speeds=speeds, start_ratio=start_ratio,
                       known={(setup.sigma_mode, setup.speed): fit}) if with_sensitivity else None

    # growth shape
    gm = None
    if len(med):
        i_m = int(np.argmax(med["median"].to_numpy()))
        gm = (float(med["x"].iloc[0]), float(med["x"].iloc[i_m]))
        r2_med = _r2_linear(med["x"].iloc[: i_m + 1], med["median"].iloc[: i_m + 1])
    else:
        r2_med = None
    r2_each = []
    for b, g in t.groupby("bubble"):
        e = ev.set_index("bubble").loc[b]
        seg = g[g["x_c"] <= e["x_max"]]
        r = _r2_linear(seg["x_c"], seg["area_mm2"])
        if r is not None:
            r2_each.append(r)
    area_at = lambda xq: float(np.interp(xq, mc["x_c"], mc["area_mm2"]))   # noqa: E731
    med_at = (lambda xq: float(np.interp(xq, med["x"], med["median"])) if len(med) and
              med["x"].iloc[0] <= xq <= med["x"].iloc[-1] else None)
    growth = GrowthSummary(
        x_inflection_model=model["x_inflection"], paper_x_inflection_model=0.17,
        r2_linear_model=model["r2_linear_growth"], window_model=[model["x_start"], model["x_max"]],
        r2_linear_measured_median=r2_med, window_measured_median=gm,
        r2_linear_measured_per_bubble_median=median_or_none(r2_each),
        area_at_x010_model_mm2=area_at(0.10), area_at_x010_measured_median_mm2=med_at(0.10),
        model_start_ratio=start_ratio, x_start_model=model["x_start"],
        x_start_measured_median=median_or_none(ev["x_start"]))
    has_col = np.isfinite(ev["x_collapse"])
    x_end_meas = float(t["x_c"].max())
    reb_model_in = [x for x in model["x_rebounds"] if x <= x_end_meas]
    rebounds = ReboundSummary(
        threshold_share_of_max=setup.rebound_ratio,
        model={"count": len(model["x_rebounds"]), "count_within_measured_range": len(reb_model_in),
               "x_c": model["x_rebounds"], "size_share_of_max": model["rebound_ratios"],
               "x_end_c": setup.x_end_c},
        measured={"mean_count": float(ev.loc[has_col, "n_rebounds"].mean()) if has_col.any() else None,
                  "share_with_rebound": float((ev.loc[has_col, "n_rebounds"] >= 1).mean()) if has_col.any() else None,
                  "share_with_2plus": float((ev.loc[has_col, "n_rebounds"] >= 2).mean()) if has_col.any() else None,
                  "count_histogram": {int(k): int(v) for k, v in ev.loc[has_col, "n_rebounds"].value_counts().sort_index().items()},
                  "first_size_share_of_max": quartiles(ev["rebound1_ratio"]),
                  "x_rebound1": median_or_none(ev["x_rebound1"]), "x_end_c": x_end_meas})
    per_q = quartiles(per["R0_m"] * 1e3) if per is not None else None
    if per_q is not None:
        per_q["n_at_bound"] = int(per["at_bound"].sum())
    sens_summary = None
    if sens is not None:
        sens_summary = {
            "rows": sens.to_dict(orient="records"),
            "R0_mm_range": [float(sens["R0_mm"].min()), float(sens["R0_mm"].max())],
            "nominal_cavitates": bool(sens.loc[sens.sigma_mode == "nominal", "cavitates"].any()),
            "best": sens.loc[sens["rms"].idxmin(), ["sigma_mode", "speed"]].to_dict()}
    summary = RPSummary(
        R0_fit_mm=1e3 * fit["R0_m"], fit_rmse=fit["rms"], fit_rmse_unit=fit["rms_unit"],
        fit_rmse_rel=fit["rms_rel"], fit_objective=fit["objective"],
        fit_x_range=fit["x_range"], fit_at_bound=fit["at_bound"],
        fit_n_points=fit["n_points"], fit_n_bubbles=fit["n_bubbles"],
        fit_range=setup.fit_range, paper_R0_mm=0.3,
        sigma_mode=setup.sigma_mode, sigma=fit["sigma"], speed=setup.speed,
        cp_source=setup.cp_source, cp_min=setup.cp_min, x_cp_min=setup.x_cp_min,
        model_x0_c=setup.x0_c,
        model_cavitates=model["cavitates"], model_growth_ratio=model["growth_ratio"],
        n_bubbles=int(ev.shape[0]), n_with_collapse=int(has_col.sum()),
        n_single_tracked=n_tracked, n_excluded=excluded,
        n_collapse_at_track_end=int(ev["collapse_at_end"].sum()),
        x_c_max_model=model["x_max"], x_c_max_measured=median_or_none(ev["x_max"]),
        x_c_collapse_model=model["x_collapse"], x_c_collapse_measured=median_or_none(ev["x_collapse"]),
        area_max_model_mm2=model["area_max_mm2"], area_max_measured_mm2=quartiles(ev["area_max_mm2"]),
        rebounds=rebounds, growth=growth,
        measured_speed_m_s=quartiles(speeds.to_numpy()) if speeds is not None else None,
        per_bubble_R0_mm=per_q,
        normalisation="A' = A/A_max; x' = (x - x_start)/(x_collapse - x_start); x_start = first "
                      "detection (model: first A >= model_start_ratio * A_max), x_collapse = "
                      "first collapse (rebounds excluded)",
        n_normalised=int(norm["bubble"].nunique()) if len(norm) else 0,
        sensitivity=sens_summary)
    return RPComparison(setup, t, ev, speeds, fit, model, per, med, norm, med_n, model_n, sens,
                        None, summary)


def model_for(result: RPComparison, R0_mm: float, sigma_mode: str | None = None,
              speed: str | None = None) -> dict:
    """The model for another R0 / sigma mode (the interactive panel), detected like the fit's."""
    return model_solution(R0_mm * 1e-3, result.setup, sigma_mode=sigma_mode, speed=speed,
                          speeds=result.speeds, rtol=1e-6,
                          start_ratio=result.summary.growth.model_start_ratio)


def synthetic_tracks(R0_m, *, sigma, rng, setup: ModelSetup | None = None, speed="local",
                     fps: float = 11000.0, detect_mm2: float = 0.5, noise_rel: float = 0.03,
                     noise_mm2: float = 0.05, x_noise: float = 5e-4, x_end_c: float = 0.6,
                     speeds=None) -> pd.DataFrame:
    """Measured-like curves made with the model itself (tests, demos, benchmarks).

    Each bubble of radius ``R0_m[i]`` is solved with :func:`cavilib.rp.travelling_population`,
    sampled at ``fps`` with a random phase, given multiplicative and additive area noise and
    centroid noise, and "detected" only where its area exceeds ``detect_mm2`` (late first
    detection, gaps at the collapse before a rebound, as a camera would see it).

    Returns
    -------
    DataFrame
        ``bubble, t_s, x_c, area_mm2``.
    """
    R0 = np.atleast_1d(np.asarray(R0_m, float))
    kw = (setup.model_kw(speed if speeds is None else speeds) if setup is not None
          else {"speed": speed if speeds is None else speeds})
    pop = rp.travelling_population(R0, sigma=sigma, x_end_c=x_end_c, rtol=1e-7, atol=1e-9, **kw)
    tab = pop.table
    rows = []
    for b in range(R0.size):                   # a loop over bubbles
        g = tab[tab["bubble"] == b]
        t = g["t_s"].to_numpy()
        keep = np.r_[True, np.diff(t) > 0]
        t, x, a = t[keep], g["x_c"].to_numpy()[keep], g["area_mm2"].to_numpy()[keep]
        tf = np.arange(rng.uniform(0, 1 / fps), t[-1], 1 / fps)
        af = np.interp(tf, t, a) * (1 + noise_rel * rng.standard_normal(tf.size))
        af = np.clip(af + noise_mm2 * rng.standard_normal(tf.size), 0, None)
        xf = np.interp(tf, t, x) + x_noise * rng.standard_normal(tf.size)
        seen = af >= detect_mm2
        if seen.sum() < 3:
            continue
        rows.append(pd.DataFrame({"bubble": b, "t_s": tf[seen], "x_c": xf[seen],
                                  "area_mm2": af[seen]}))
    return pd.concat(rows, ignore_index=True)


# ----------------------------------------------------------------------------------------------
def summary_table(result: RPComparison, *, digits: int = 3) -> pd.DataFrame:
    """Model against measurements: the key positions, sizes and shapes, rounded."""
    s = result.summary
    g, r = s.growth, s.rebounds
    rows = [
        ("x/c of the maximum", s.x_c_max_model, s.x_c_max_measured),
        ("x/c of the first collapse", s.x_c_collapse_model, s.x_c_collapse_measured),
        ("maximum area [mm2]", s.area_max_model_mm2, s.area_max_measured_mm2["median"]),
        ("area at x/c = 0.10 [mm2]", g.area_at_x010_model_mm2, g.area_at_x010_measured_median_mm2),
        ("x/c of first detection", g.x_start_model, g.x_start_measured_median),
        ("R2 of a linear growth", g.r2_linear_model, g.r2_linear_measured_median),
        ("x/c of the growth inflection", g.x_inflection_model, None),
        ("rebounds (count)", r.model["count"], r.measured["mean_count"]),
        ("first rebound / maximum area", (r.model["size_share_of_max"] or [None])[0],
         r.measured["first_size_share_of_max"]["median"]),
    ]
    df = pd.DataFrame(rows, columns=["quantity", "model", "measured (median)"]).set_index("quantity")
    return df.astype(float).round(digits)


# ----------------------------------------------------------------------------------------------
# the paper's statements (§4.2) as computed rows, the sigma sensitivity, the joint uncertainty
#: tolerances of "agrees" in :func:`statements` (positions [-], sizes as a share [-])
AGREE_X_C = 0.03
AGREE_REBOUND_X_C = 0.04
AGREE_AREA_SHARE = 0.20
LARGER_SHARE = 0.05


def statements(result: RPComparison) -> pd.DataFrame:
    """Each statement of the paper's §4.2 on model against measurements, computed on this run.

    Rows: maximum size, collapse position, extent (position) of the rebound, the model larger
    near 10 % chord, the measured growth more linear than the model's (which changes concavity
    near 17 %), one rebound in most measured bubbles and more in the model, and (twin only) the
    measured rebound count against the twin's truth per bubble. ``holds`` is decided by the
    tolerances :data:`AGREE_X_C`, :data:`AGREE_REBOUND_X_C`, :data:`AGREE_AREA_SHARE`,
    :data:`LARGER_SHARE`.

    Returns
    -------
    DataFrame
        Index ``statement``; columns ``paper`` (the paper's wording and numbers), ``model``,
        ``this run`` (measured median), ``criterion``, ``holds`` (bool, NaN-free; False where a
        quantity is missing).
    """
    s = result.summary
    g, r = s.growth, s.rebounds
    f = lambda v: float(v) if v is not None and np.isfinite(v) else np.nan   # noqa: E731
    rows = []

    def add(name, paper, model, meas, crit, ok):
        rows.append({"statement": name, "paper": paper, "model": f(model), "this run": f(meas),
                     "criterion": crit, "holds": bool(ok) if ok is not None else False})

    am, ae = s.area_max_model_mm2, s.area_max_measured_mm2["median"]
    add("maximum size agrees [mm2]", "good agreement of the maximum bubble size (R0 = 0.3 mm)", am,
        ae, f"|model/measured - 1| <= {AGREE_AREA_SHARE:g}",
        None if am is None or ae is None else abs(am / ae - 1) <= AGREE_AREA_SHARE)
    xm, xe = s.x_c_collapse_model, s.x_c_collapse_measured
    add("collapse position agrees [x/c]", "good agreement of the collapse position (~0.35)", xm,
        xe, f"|difference| <= {AGREE_X_C:g}",
        None if xm is None or xe is None else abs(xm - xe) <= AGREE_X_C)
    xrm = (r.model["x_c"] or [None])[0]
    xre = r.measured["x_rebound1"]
    add("extent of the rebound agrees [x/c]", "good agreement of the extent of rebound (to ~0.43)",
        xrm, xre, f"|difference| <= {AGREE_REBOUND_X_C:g}",
        None if xrm is None or xre is None else abs(xrm - xre) <= AGREE_REBOUND_X_C)
    a10m, a10e = g.area_at_x010_model_mm2, g.area_at_x010_measured_median_mm2
    add("model larger near 10 % chord [mm2]", "the model is larger than the measurements around "
        "10 % of the chord", a10m, a10e, f"model > (1 + {LARGER_SHARE:g}) measured",
        None if a10m is None or a10e is None else a10m > (1 + LARGER_SHARE) * a10e)
    r2m, r2e = g.r2_linear_model, g.r2_linear_measured_median
    xi = g.x_inflection_model
    add("measured growth more linear [R2]", "measured growth almost linear; the model's is more "
        "than linear at first and changes concavity near 17 % chord", r2m, r2e,
        "R2 measured > R2 model and a model inflection within 0.10-0.25",
        None if r2m is None or r2e is None else (r2e > r2m and xi is not None
                                                 and 0.10 <= xi <= 0.25))
    add("model inflection [x/c]", "change of concavity around 17 % of the chord", xi, np.nan,
        "within 0.10-0.25", None if xi is None else 0.10 <= xi <= 0.25)
    hist = r.measured["count_histogram"] or {}
    n_tot = sum(hist.values())
    share1 = hist.get(1, 0) / n_tot if n_tot else np.nan
    nm = r.model["count_within_measured_range"]
    add("one rebound measured, more in the model [count]", "only one rebound in most experiments, "
        "more rebounds predicted by the model", nm, r.measured["mean_count"],
        "model count >= 2 and most measured bubbles with a rebound have exactly one",
        n_tot > 0 and nm >= 2 and share1 >= 0.5 * (1 - hist.get(0, 0) / n_tot))
    tr = r.per_bubble_vs_truth
    if tr:
        add("measured rebound count = twin truth [share]", "(twin only)", np.nan,
            tr["share_equal"], ">= 0.8 of the tracked bubbles", tr["share_equal"] >= 0.8)
    return pd.DataFrame(rows).set_index("statement")


def sigma_sensitivity(setup: ModelSetup, *, R0_mm=(0.2, 0.25, 0.3, 0.35, 0.4), sigma=None,
                      speed: str | None = None) -> pd.DataFrame:
    """The model's maximum area and collapse position against sigma_eff and R0.

    All (R0, sigma) pairs are one vectorised :func:`cavilib.rp.travelling_population` call.

    Parameters
    ----------
    setup : ModelSetup
    R0_mm : sequence of float, optional
        Nucleus radii [mm].
    sigma : array_like, optional
        Cavitation numbers [-]; default: 13 values within +-0.015 of ``setup.sigma()``.
    speed : str, optional
        Convection speed model (default ``setup.speed``; 'measured' falls back to 'local').

    Returns
    -------
    DataFrame
        ``R0_mm, sigma, area_max_mm2, x_max_c, x_collapse_c`` (NaN where the model does not
        collapse before ``setup.x_end_c``).
    """
    s0 = setup.sigma()
    sig = np.asarray(np.linspace(s0 - 0.015, s0 + 0.015, 13) if sigma is None else sigma, float)
    R = np.asarray(R0_mm, float)
    RR, SS = np.meshgrid(R, sig, indexing="ij")
    sp = speed or setup.speed
    sp = "local" if sp == "measured" else sp
    pop = rp.travelling_population(RR.ravel() * 1e-3, sigma=SS.ravel(), x_end_c=setup.x_end_c,
                                   rtol=max(setup.rtol, 1e-6), atol=1e-8, **setup.model_kw(sp))
    ev = pop.events
    return pd.DataFrame({"R0_mm": RR.ravel(), "sigma": SS.ravel(),
                         "area_max_mm2": ev["area_max_mm2"].to_numpy(),
                         "x_max_c": ev["x_max_c"].to_numpy(),
                         "x_collapse_c": ev["x_collapse_c"].to_numpy()})


def joint_uncertainty(result: RPComparison, *, n_boot: int = 200, seed: int = 0,
                      lnR_span: float = 0.35, sigma_span: float = 0.012, n_grid: int = 9) -> dict:
    """Joint (R0, sigma_eff) fit of the median curve and its uncertainty by a bootstrap over bubbles.

    The model curves are computed once on a ``n_grid x n_grid`` grid of (ln R0, sigma) around the
    population fit (one vectorised solve). For the run's bubbles and for each of ``n_boot``
    resamples of them (with replacement) the population's median curve
    (:func:`cavilib.rp.population_median_curve`) is the target; the objective (RMS [mm2]) is
    evaluated on the grid and its minimum refined by a quadratic fit of the grid's 3 x 3
    neighbourhood. The spread of the resampled minima is the joint uncertainty (the two are
    correlated: a larger nucleus and a higher sigma give similar bubbles).

    Returns
    -------
    dict
        ``R0_mm, sigma`` (joint best fit), ``R0_std_mm, sigma_std`` (bootstrap deviations),
        ``corr`` (their correlation), ``R0_ci95_mm`` / ``sigma_ci95``, ``n_boot``, ``grid``
        (DataFrame ``R0_mm, sigma, rms_mm2`` of the run's objective, for a contour figure),
        ``profile`` (DataFrame ``R0_mm, rms_mm2``: the objective minimised over sigma).
    """
    setup = result.setup
    pts = _fit_points(result.tracks, result.tracks["before_collapse"], setup.fit_range)
    R0c, s0 = float(result.fit["R0_m"]), float(result.fit["sigma"])
    lnR = np.log(R0c) + np.linspace(-lnR_span, lnR_span, n_grid)
    sig = s0 + np.linspace(-sigma_span, sigma_span, n_grid)
    LL, SS = np.meshgrid(lnR, sig, indexing="ij")
    sp = "local" if setup.speed == "measured" else setup.speed
    x_end = float(min(1.0, pts["x_c"].max() + 1e-3))
    pop = rp.travelling_population(np.exp(LL.ravel()), sigma=SS.ravel(), x_end_c=x_end,
                                   rtol=max(setup.rtol, 1e-6), atol=1e-8, **setup.model_kw(sp))
    tab = pop.table
    step = 0.0025
    xg = np.arange(np.floor(pts["x_c"].min() / step) * step, x_end + 1e-9, step)
    model = np.empty((LL.size, xg.size))
    for j, gj in tab.groupby("bubble", sort=True):          # a loop over grid models
        xs = np.maximum.accumulate(gj["x_c"].to_numpy())
        model[j] = np.interp(xg, xs, gj["area_mm2"].to_numpy())

    def best(med):
        if len(med) < 3:
            return np.nan, np.nan, None
        k = np.clip(np.round((med["x_c"].to_numpy() - xg[0]) / step).astype(int), 0, xg.size - 1)
        J = np.sqrt(np.mean((model[:, k] - med["area_mm2"].to_numpy()) ** 2, axis=1))
        J = J.reshape(LL.shape)
        i, j = np.unravel_index(np.argmin(J), J.shape)
        i, j = int(np.clip(i, 1, n_grid - 2)), int(np.clip(j, 1, n_grid - 2))
        sub = J[i - 1:i + 2, j - 1:j + 2] ** 2
        u, v = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], indexing="ij")
        A = np.column_stack([np.ones(9), u.ravel(), v.ravel(), u.ravel()**2, v.ravel()**2,
                             (u * v).ravel()])
        c = np.linalg.lstsq(A, sub.ravel(), rcond=None)[0]
        H = np.array([[2 * c[3], c[5]], [c[5], 2 * c[4]]])
        if np.all(np.linalg.eigvalsh(H) > 0):
            du, dv = np.clip(np.linalg.solve(H, -c[1:3]), -1.5, 1.5)
        else:
            du = dv = 0.0
        dl, ds = lnR[1] - lnR[0], sig[1] - sig[0]
        return float(np.exp(lnR[i] + du * dl) * 1e3), float(sig[j] + dv * ds), J

    R_best, s_best, J0 = best(rp.population_median_curve(pts, step=step))
    rng = np.random.default_rng(seed)
    ids = np.unique(pts["bubble"].to_numpy())
    groups = {b: g for b, g in pts.groupby("bubble")}
    boot = []
    for k in range(int(n_boot)):                              # a loop over resamples
        pick = rng.choice(ids, ids.size, replace=True)
        res = pd.concat([groups[b].assign(bubble=n) for n, b in enumerate(pick)], ignore_index=True)
        rb, sb, _ = best(rp.population_median_curve(res, step=step))
        if np.isfinite(rb):
            boot.append((rb, sb))
    B = np.array(boot) if boot else np.full((1, 2), np.nan)
    grid = pd.DataFrame({"R0_mm": np.exp(LL.ravel()) * 1e3, "sigma": SS.ravel(),
                         "rms_mm2": J0.ravel() if J0 is not None else np.nan})
    prof = grid.groupby("R0_mm", as_index=False)["rms_mm2"].min()
    return {"R0_mm": R_best, "sigma": s_best,
            "R0_std_mm": float(np.std(B[:, 0], ddof=1)) if len(B) > 1 else np.nan,
            "sigma_std": float(np.std(B[:, 1], ddof=1)) if len(B) > 1 else np.nan,
            "corr": float(np.corrcoef(B.T)[0, 1]) if len(B) > 2 else np.nan,
            "R0_ci95_mm": [float(v) for v in np.percentile(B[:, 0], [2.5, 97.5])],
            "sigma_ci95": [float(v) for v in np.percentile(B[:, 1], [2.5, 97.5])],
            "n_boot": int(len(B)), "grid": grid, "profile": prof,
            "sigma_fixed": s0, "R0_fixed_mm": R0c * 1e3}
