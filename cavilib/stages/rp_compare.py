"""Stage 06: measured single bubbles against the Rayleigh-Plesset model (paper §4.2, Eqs. 6-7, Fig. 13).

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
   exactly from the integration; measured: median over bubbles of :func:`cavilib.rp.area_events`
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

Inputs: ``data/tracks.parquet`` (notebook 05; per single bubble and fast frame ``bubble, t_s,
area_mm2, x_c``) or ``rp.tracks`` (the user's own table), optionally ``data/bubble_features.csv``
for measured speeds. Outputs: ``data/rp_fit.json``, ``data/06_summary.json``.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from .. import aero, rp
from ..errors import ChainError, InputError, ParamsError
from ..features import rebound_count
from ..io import read_table, write_json
from ._common import Context

__all__ = ["ModelSetup", "RPComparison", "setup_from_params", "pressure_coefficient",
           "validate_tracks", "measured_events", "measured_speeds", "median_curve",
           "normalise", "select_complete", "model_solution", "fit_population", "fit_per_bubble", "sensitivity",
           "compare", "run", "model_for", "load_tracks", "twin_truth", "synthetic_tracks",
           "tracked_r0",
           "summary_table", "check_facts", "SPEED_COLUMNS"]

log = logging.getLogger(__name__)

#: columns of a features table that may hold a bubble's mean convection speed [m/s]
SPEED_COLUMNS = ("speed_m_s", "mean_speed_m_s", "cavity_speed_m_s", "velocity_m_s", "u_m_s")
REQUIRED = ("bubble", "x_c", "area_mm2")
_OBJECTIVE_DOC = {
    "median_curve": "RMS over a common x/c grid of A_model(x; R0) - median_b A_b(x) [mm2]: the population's "
                    "median curve, each bubble within its observed range, undetected ones at the lowest rank "
                    "(cavilib.rp.fit_R0, cavilib.rp.population_median_curve)",
    "relative_points": "RMS over points of (A_model(x_i; R0) - A_i) / max_b(A) (cavilib.rp.fit_R0; "
                       "biased low for a spread of sizes)"}


# ----------------------------------------------------------------------------------------------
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


def pressure_coefficient(params) -> tuple:
    """Cp of the run: ``(cp_function, cp_min, x_cp_min, source)`` from ``aero.source``.

    ``panel``: :func:`cavilib.aero.pressure_distribution` of ``foil.naca`` at
    ``condition.alpha_deg`` with ``aero.n_panels`` (rounded up to even); ``table``: the CSV in
    ``aero.table`` read by :func:`cavilib.aero.load_cp_table` (upper side if it has a ``side``
    column).
    """
    a = params.aero
    if a.source == "table":
        if not a.table:
            raise ParamsError(f"{params.path}: `aero.table`: required with `aero.source: table` "
                              "(a CSV with columns x_c, cp, optionally side)")
        tab = aero.load_cp_table(a.table)
        src = f"table {a.table}"
    else:
        n = int(a.n_panels) + int(a.n_panels) % 2
        tab = aero.pressure_distribution(params.foil.naca, params.condition.alpha_deg, n_panels=n)
        src = f"panel NACA {params.foil.naca}, alpha = {params.condition.alpha_deg:g} deg, {n} panels"
    cpf = aero.cp_function(tab, side="upper")
    cmin, xmin = aero.cp_min(tab, side="upper")
    if not cmin < 0:
        raise InputError(f"{src}: Cp,min = {cmin:g} is not negative; a cavitating foil needs a "
                         "suction peak (check the table's sign convention, cp = (p - p_inf)/q)")
    return cpf, cmin, xmin, src


def setup_from_params(params) -> ModelSetup:
    """The :class:`ModelSetup` of a run's params (``condition``, ``fluid``, ``foil``, ``aero``, ``rp``)."""
    cpf, cmin, xmin, src = pressure_coefficient(params)
    f, c, r = params.fluid, params.condition, params.rp
    lo, hi = r.R0_bounds_mm
    if not 0 < lo < hi:
        raise ParamsError(f"{params.path}: `rp.R0_bounds_mm`: {r.R0_bounds_mm} must be (low, high) "
                          "with 0 < low < high [mm]")
    return ModelSetup(cp=cpf, cp_min=cmin, x_cp_min=xmin, cp_source=src,
                      sigma_ratio=c.sigma_ratio, sigma_vi=c.sigma_vi, velocity=c.velocity_m_s,
                      chord=params.foil.chord_mm * 1e-3,
                      fluid=rp.Fluid(rho=f.rho_kg_m3, p_vapour=f.p_vapour_pa,
                                     surface_tension=f.surface_tension_n_m, nu=f.nu_m2_s),
                      sigma_mode=r.sigma_mode, speed=r.speed, R0_bounds=(lo * 1e-3, hi * 1e-3),
                      x_end_c=r.x_end_c, rebound_ratio=r.rebound_ratio, rtol=r.rtol,
                      fit_range=r.fit_range, fit_objective=r.fit_objective, x0_c=r.x0_c, complete_lives=r.complete_lives,
                      max_first_area_ratio=r.max_first_area_ratio)


# ----------------------------------------------------------------------------------------------
# measured curves
def validate_tracks(tracks, *, what: str = "tracks") -> pd.DataFrame:
    """Check and tidy a single-bubble track table.

    Parameters
    ----------
    tracks : DataFrame
        Columns ``bubble`` (id), ``x_c`` [-] (centroid position, chord fraction), ``area_mm2``
        [mm2]; optional ``t_s`` [s] (then rows are ordered by time within a bubble, otherwise
        the given row order is kept). Other columns are ignored. If a ``kind`` column is
        present only rows with ``kind == 'single'`` are kept; if an ``interpolated`` column is
        present (gap rows filled by the tracker) those rows are dropped: they are not
        measurements.
    what : str
        Name of the input in messages (e.g. the file).

    Returns
    -------
    DataFrame
        ``bubble, x_c, area_mm2[, t_s]``, a copy, rows with NaN dropped (counted in the log),
        bubbles with fewer than 3 points or no positive area dropped.

    Raises
    ------
    InputError
        Not a DataFrame, a missing column (named, with the fix), negative or non-numeric values,
        or nothing usable left.
    """
    if not isinstance(tracks, pd.DataFrame):
        raise InputError(f"{what}: expected a DataFrame with columns {', '.join(REQUIRED)} "
                         f"(t_s optional); got {type(tracks).__name__}")
    missing = [c for c in REQUIRED if c not in tracks.columns]
    if missing:
        raise InputError(f"{what}: missing column(s) {missing}; a track table needs one row per "
                         "bubble and frame with columns bubble (id), x_c (centroid position as a "
                         "chord fraction), area_mm2 (cavity area), optionally t_s (time)")
    df = tracks
    if "kind" in df.columns:
        df = df[df["kind"].astype(str) == "single"]
    if "interpolated" in df.columns:
        df = df[~df["interpolated"].fillna(False).astype(bool)]
    cols = list(REQUIRED) + (["t_s"] if "t_s" in df.columns else [])
    df = df[cols].copy()
    try:
        for c in cols[1:]:
            df[c] = pd.to_numeric(df[c]).astype(float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: columns {cols[1:]} must be numbers ({exc})") from None
    bad = ~np.isfinite(df[cols[1:]].to_numpy()).all(axis=1)
    if bad.any():
        log.info("%s: %d of %d rows with NaN/inf dropped", what, int(bad.sum()), len(df))
        df = df[~bad]
    if (df["area_mm2"] < 0).any():
        raise InputError(f"{what}: area_mm2 must be >= 0 [mm2] (found {df['area_mm2'].min():g})")
    if len(df) and (df["x_c"].abs() > 2).any():
        raise InputError(f"{what}: x_c must be a chord fraction (found up to "
                         f"{df['x_c'].abs().max():g}); convert mm to x/c = x_mm / chord_mm")
    if "t_s" in df.columns:
        df = df.sort_values(["bubble", "t_s"], kind="stable")
    else:
        df = df.sort_values("bubble", kind="stable")
    g = df.groupby("bubble")["area_mm2"]
    keep = (g.transform("size") >= 3) & (g.transform("max") > 0)
    if (~keep).any():
        log.info("%s: %d bubbles with < 3 points or no area dropped", what,
                 int(df.loc[~keep, "bubble"].nunique()))
    df = df[keep].reset_index(drop=True)
    if df.empty:
        raise InputError(f"{what}: no bubble with at least 3 points and a positive area; "
                         "check the single-bubble selection of notebook 05")
    return df


def _curve_events(x, a, t, rebound_ratio):
    """Events of one measured curve; undetected gaps (t_s) count as area 0 (below detection)."""
    n = a.size
    seq_x, seq_a, orig = x, a, np.arange(n)
    if t is not None and n >= 3:
        dt = np.diff(t)
        step = np.median(dt)
        gap = np.flatnonzero(dt > 1.5 * step) if step > 0 else np.empty(0, int)
        if gap.size:
            seq_x = np.insert(x, gap + 1, 0.5 * (x[gap] + x[gap + 1]))
            seq_a = np.insert(a, gap + 1, 0.0)
            orig = np.insert(orig, gap + 1, -1)
    ev = rp.area_events(np.arange(seq_a.size, dtype=float), seq_a, rebound_ratio=rebound_ratio)
    amax = ev["area_max"]
    i_max = int(ev["x_max"])
    out = {"n_points": n, "x_start": float(x[0]), "x_end": float(x[-1]),
           "first_area_ratio": float(a[0] / amax), "x_max": float(seq_x[i_max]),
           "area_max_mm2": float(amax), "x_collapse": np.nan, "collapse_at_end": False,
           "n_rebounds": 0, "rebound1_ratio": np.nan, "rebound_max_ratio": np.nan,
           "x_rebound1": np.nan}
    if ev["x_collapse"] is not None:
        ic = int(ev["x_collapse"])
    elif a[-1] <= 0.5 * amax:      # the track ends while collapsing: the bubble vanished
        ic = seq_a.size - 1
        out["collapse_at_end"] = True
    else:
        ic = None
    if ic is not None:
        out["x_collapse"] = float(seq_x[ic])
        # rebounds: measured regrowth above the track's own noise, never detection gaps
        rc = rebound_count(a)
        ri = [i for i in rc["i_rebounds"] if a[i] >= rebound_ratio * amax]
        out["n_rebounds"] = int(len(ri))
        if ri:
            rr = a[ri] / amax
            out["rebound1_ratio"], out["rebound_max_ratio"] = float(rr[0]), float(rr.max())
            out["x_rebound1"] = float(x[ri[0]])
        last = int(orig[: ic + 1][orig[: ic + 1] >= 0].max())
    else:
        last = n - 1
    return out, last


def measured_events(tracks: pd.DataFrame, *, rebound_ratio: float = 0.1) -> tuple[pd.DataFrame, pd.Series]:
    """Key events of every measured curve (:func:`cavilib.rp.area_events` on each).

    Events are found along the frame order (time), so a centroid that wobbles back and forth
    does not break them; with ``t_s`` a gap of undetected frames counts as area 0 (the bubble is
    below the detection limit, e.g. at a collapse before a rebound). A track that ends below half
    of its maximum without a trough collapses at its last point (``collapse_at_end``); one that
    ends above it has no collapse (NaN: it left the view or its track was cut).

    Parameters
    ----------
    tracks : DataFrame
        From :func:`validate_tracks`.
    rebound_ratio : float
        A peak after the first collapse is a rebound if its area exceeds this share of the
        maximum [-].

    Returns
    -------
    events : DataFrame
        One row per bubble: ``bubble, n_points, x_start, x_end, first_area_ratio, x_max,
        area_max_mm2, x_collapse, collapse_at_end, n_rebounds, rebound1_ratio,
        rebound_max_ratio, x_rebound1`` (positions [-], areas [mm2], ratios of the maximum [-]).
    before_collapse : Series of bool
        Aligned with ``tracks``: the row precedes (or is) the bubble's first collapse.
    """
    rows, flags = [], np.zeros(len(tracks), bool)
    has_t = "t_s" in tracks.columns
    for b, g in tracks.groupby("bubble", sort=True):      # a loop over bubbles, not points
        t = g["t_s"].to_numpy() if has_t else None
        ev, last = _curve_events(g["x_c"].to_numpy(), g["area_mm2"].to_numpy(), t, rebound_ratio)
        rows.append({"bubble": b, **ev})
        idx = tracks.index.get_indexer(g.index)
        flags[idx[: last + 1]] = True
    return pd.DataFrame(rows), pd.Series(flags, index=tracks.index, name="before_collapse")


def select_complete(events: pd.DataFrame, *, max_first_area_ratio: float = 0.5,
                    k_mad: float = 3.0) -> tuple[np.ndarray, dict]:
    """Bubbles whose whole first life was seen: the ones the R-P comparison can use.

    A bubble is kept if (1) it was first detected at no more than ``max_first_area_ratio`` of
    its maximum (its growth was observed, it is not a rebound or a fragment tracked on its own),
    (2) a first collapse was found, and (3) its maximum area is not a size outlier (log area
    beyond ``k_mad`` scaled MADs (at least 0.15) from the median: an agglomerate labelled
    single).

    Returns
    -------
    keep : ndarray of bubble ids
    excluded : dict
        Counts per reason (a bubble counts under its first failing reason).
    """
    e = events
    grow = e["first_area_ratio"] <= max_first_area_ratio
    col = np.isfinite(e["x_collapse"])
    la = np.log(e["area_max_mm2"].clip(lower=1e-9))
    med = np.median(la[grow & col]) if (grow & col).any() else np.median(la)
    mad = 1.4826 * np.median(np.abs(la[grow & col] - med)) if (grow & col).sum() >= 3 else np.inf
    size = np.abs(la - med) <= k_mad * max(mad, 0.15)     # floor: +-45 % in area at k_mad = 3
    keep = grow & col & size
    excluded = {"growth_not_seen": int((~grow).sum()), "no_collapse": int((grow & ~col).sum()),
                "size_outlier": int((grow & col & ~size).sum())}
    return e.loc[keep, "bubble"].to_numpy(), excluded


def measured_speeds(tracks: pd.DataFrame, features: pd.DataFrame | None = None, *,
                    chord: float = 0.2) -> pd.Series | None:
    """Each bubble's mean convection speed [m/s], indexed by bubble.

    From the features table (first of :data:`SPEED_COLUMNS` present, matched on ``bubble``),
    else the least-squares slope of ``x_c * chord`` against ``t_s`` of each track; None if
    neither is available.
    """
    if features is not None and "bubble" in features.columns:
        col = next((c for c in SPEED_COLUMNS if c in features.columns), None)
        if col is not None:
            s = features.set_index("bubble")[col].astype(float)
            s = s[np.isfinite(s) & (s > 0)]
            if len(s):
                return s.rename("speed_m_s")
    if "t_s" not in tracks.columns:
        return None
    x = tracks["x_c"].to_numpy() * chord
    t = tracks["t_s"].to_numpy()
    g = tracks["bubble"].to_numpy()
    df = pd.DataFrame({"b": g, "x": x, "t": t, "xt": x * t, "tt": t * t})
    m = df.groupby("b").mean()
    var = m["tt"] - m["t"] ** 2
    slope = (m["xt"] - m["x"] * m["t"]) / var.where(var > 0)
    slope = slope[np.isfinite(slope) & (slope > 0)]
    return slope.rename("speed_m_s") if len(slope) else None


def median_curve(tracks: pd.DataFrame, grid, *, x: str = "x_c", area: str = "area_mm2",
                 min_bubbles: int | None = None) -> pd.DataFrame:
    """Median, quartiles and count of the measured areas on a common position grid.

    Each bubble is interpolated linearly within its own observed range (its positions made
    non-decreasing along the frame order) and counts only there; a grid point is kept when at
    least ``min_bubbles`` bubbles cover it (default ``max(min(3, n), ceil(0.1 n))``).

    Returns
    -------
    DataFrame
        ``x, median, q25, q75, n`` (``x`` in the unit of the ``x`` column).
    """
    grid = np.asarray(grid, float)
    ids = tracks["bubble"].unique()
    nb = ids.size
    if min_bubbles is None:
        min_bubbles = max(min(3, nb), math.ceil(0.1 * nb))
    M = np.full((nb, grid.size), np.nan)
    for k, (_, g) in enumerate(tracks.groupby("bubble", sort=True)):
        xs = np.maximum.accumulate(g[x].to_numpy(float))
        a = g[area].to_numpy(float)
        keep = np.r_[True, np.diff(xs) > 0]
        xs, a = xs[keep], a[keep]
        inside = (grid >= xs[0]) & (grid <= xs[-1])
        if xs.size >= 2:
            M[k, inside] = np.interp(grid[inside], xs, a)
    n = np.sum(np.isfinite(M), axis=0)
    ok = n >= min_bubbles
    with np.errstate(all="ignore"):
        q = np.full((3, grid.size), np.nan)
        if ok.any():
            q[:, ok] = np.nanpercentile(M[:, ok], [50, 25, 75], axis=0)
    return pd.DataFrame({"x": grid[ok], "median": q[0, ok], "q25": q[1, ok], "q75": q[2, ok],
                         "n": n[ok]})


def normalise(tracks: pd.DataFrame, events: pd.DataFrame) -> pd.DataFrame:
    """Fig. 13(b): ``x_n = (x - x_start)/(x_collapse - x_start)``, ``area_n = A / A_max``.

    ``x_start``: first detection, ``x_collapse``: first collapse, ``A_max``: maximum (from
    :func:`measured_events`). Bubbles without a collapse (or with x_collapse <= x_start) are left
    out. Returns ``tracks`` rows with the extra columns ``x_n``, ``area_n`` [-].
    """
    ev = events.set_index("bubble")
    ev = ev[np.isfinite(ev["x_collapse"]) & (ev["x_collapse"] > ev["x_start"])]
    t = tracks[tracks["bubble"].isin(ev.index)].copy()
    e = ev.loc[t["bubble"]]
    t["x_n"] = (t["x_c"].to_numpy() - e["x_start"].to_numpy()) / (
        e["x_collapse"].to_numpy() - e["x_start"].to_numpy())
    t["area_n"] = t["area_mm2"].to_numpy() / e["area_max_mm2"].to_numpy()
    return t.reset_index(drop=True)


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
        raise ParamsError(f"`rp.speed`: {speed!r}; use local, free_stream or measured")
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
    summary : dict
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
    summary: dict
    files: dict = field(default_factory=dict)


def _q(v):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": None, "q25": None, "q75": None, "n": 0}
    q25, med, q75 = np.percentile(v, [25, 50, 75])
    return {"median": float(med), "q25": float(q25), "q75": float(q75), "n": int(v.size)}


def _nanmed(v):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def compare(tracks, setup: ModelSetup, *, features: pd.DataFrame | None = None,
            per_bubble: bool = True, with_sensitivity: bool = True, truth: dict | None = None,
            what: str = "tracks") -> RPComparison:
    """The whole comparison on a track table (no files): see the module docstring.

    Parameters
    ----------
    tracks : DataFrame
        ``bubble, x_c, area_mm2`` (``t_s`` optional), e.g. notebook 05's tracks or your own.
    setup : ModelSetup
        :func:`setup_from_params`, or built by hand.
    features : DataFrame, optional
        Per-bubble features with a speed column (for ``speed='measured'``).
    per_bubble, with_sensitivity : bool
        Also fit one R0 per bubble / run the sensitivity study.
    truth : dict, optional
        ``{'R0_mm': array}`` of the true nuclei, reported next to the recovered ones.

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
    growth = {"x_inflection_model": model["x_inflection"],
              "paper_x_inflection_model": 0.17,
              "r2_linear_model": model["r2_linear_growth"],
              "window_model": [model["x_start"], model["x_max"]],
              "r2_linear_measured_median": r2_med, "window_measured_median": gm,
              "r2_linear_measured_per_bubble_median": _nanmed(r2_each),
              "area_at_x010_model_mm2": area_at(0.10), "area_at_x010_measured_median_mm2": med_at(0.10),
              "model_start_ratio": start_ratio, "x_start_model": model["x_start"],
              "x_start_measured_median": _nanmed(ev["x_start"])}
    has_col = np.isfinite(ev["x_collapse"])
    x_end_meas = float(t["x_c"].max())
    reb_model_in = [x for x in model["x_rebounds"] if x <= x_end_meas]
    rebounds = {
        "threshold_share_of_max": setup.rebound_ratio,
        "model": {"count": len(model["x_rebounds"]), "count_within_measured_range": len(reb_model_in),
                  "x_c": model["x_rebounds"], "size_share_of_max": model["rebound_ratios"],
                  "x_end_c": setup.x_end_c},
        "measured": {"mean_count": float(ev.loc[has_col, "n_rebounds"].mean()) if has_col.any() else None,
                     "share_with_rebound": float((ev.loc[has_col, "n_rebounds"] >= 1).mean()) if has_col.any() else None,
                     "share_with_2plus": float((ev.loc[has_col, "n_rebounds"] >= 2).mean()) if has_col.any() else None,
                     "count_histogram": {int(k): int(v) for k, v in ev.loc[has_col, "n_rebounds"].value_counts().sort_index().items()},
                     "first_size_share_of_max": _q(ev["rebound1_ratio"]),
                     "x_rebound1": _nanmed(ev["x_rebound1"]), "x_end_c": x_end_meas}}
    tr_reb = (truth or {}).get("tracked_rebounds")
    if tr_reb is not None and len(tr_reb):
        m = ev.loc[has_col, ["bubble", "n_rebounds"]].set_index("bubble")["n_rebounds"]
        common = m.index.intersection(tr_reb.index)
        if len(common):
            meas, true = m.loc[common].to_numpy(int), tr_reb.loc[common].to_numpy(int)
            rebounds["per_bubble_vs_truth"] = {
                "n": int(common.size), "share_equal": float(np.mean(meas == true)),
                "measured_mean": float(meas.mean()), "true_mean": float(true.mean()),
                "n_more_than_truth": int(np.sum(meas > true)),
                "n_fewer_than_truth": int(np.sum(meas < true))}
    per_q = _q(per["R0_m"] * 1e3) if per is not None else None
    if per_q is not None:
        per_q["n_at_bound"] = int(per["at_bound"].sum())
    summary = {
        "R0_fit_mm": 1e3 * fit["R0_m"], "fit_rmse": fit["rms"], "fit_rmse_unit": fit["rms_unit"],
        "fit_rmse_rel": fit["rms_rel"], "fit_objective": fit["objective"],
        "fit_x_range": fit["x_range"], "fit_at_bound": fit["at_bound"],
        "fit_n_points": fit["n_points"], "fit_n_bubbles": fit["n_bubbles"],
        "fit_range": setup.fit_range, "paper_R0_mm": 0.3,
        "sigma_mode": setup.sigma_mode, "sigma": fit["sigma"], "speed": setup.speed,
        "cp_source": setup.cp_source, "cp_min": setup.cp_min, "x_cp_min": setup.x_cp_min,
        "model_x0_c": setup.x0_c,
        "model_cavitates": model["cavitates"], "model_growth_ratio": model["growth_ratio"],
        "n_bubbles": int(ev.shape[0]), "n_with_collapse": int(has_col.sum()),
        "n_single_tracked": n_tracked, "n_excluded": excluded,
        "n_collapse_at_track_end": int(ev["collapse_at_end"].sum()),
        "x_c_max_model": model["x_max"], "x_c_max_measured": _nanmed(ev["x_max"]),
        "x_c_collapse_model": model["x_collapse"], "x_c_collapse_measured": _nanmed(ev["x_collapse"]),
        "area_max_model_mm2": model["area_max_mm2"], "area_max_measured_mm2": _q(ev["area_max_mm2"]),
        "rebounds": rebounds, "growth": growth,
        "measured_speed_m_s": _q(speeds.to_numpy()) if speeds is not None else None,
        "per_bubble_R0_mm": per_q,
        "normalisation": "A' = A/A_max; x' = (x - x_start)/(x_collapse - x_start); x_start = first "
                         "detection (model: first A >= model_start_ratio * A_max), x_collapse = "
                         "first collapse (rebounds excluded)",
        "n_normalised": int(norm["bubble"].nunique()) if len(norm) else 0,
    }
    if sens is not None:
        summary["sensitivity"] = {
            "rows": sens.to_dict(orient="records"),
            "R0_mm_range": [float(sens["R0_mm"].min()), float(sens["R0_mm"].max())],
            "nominal_cavitates": bool(sens.loc[sens.sigma_mode == "nominal", "cavitates"].any()),
            "best": sens.loc[sens["rms"].idxmin(), ["sigma_mode", "speed"]].to_dict()}
    if truth is not None:
        tq = _q(truth["R0_mm"])
        summary["twin_truth"] = {"R0_true_mm": tq, "R0_recovered_mm": per_q,
                                 "R0_fit_mm": 1e3 * fit["R0_m"],
                                 "fit_error_pct": (100 * (1e3 * fit["R0_m"] / tq["median"] - 1)
                                                   if tq["median"] else None),
                                 "median_error_pct": (100 * (per_q["median"] / tq["median"] - 1)
                                                      if per_q and per_q["median"] and tq["median"] else None),
                                 "note": truth.get("note", "")}
        pairs = _tracked_pairs(per, truth.get("tracked"))
        if pairs is not None:
            e = 100 * (pairs["R0_fit_mm"].to_numpy() / pairs["R0_true_mm"].to_numpy() - 1)
            summary["twin_truth"]["tracked"] = {
                "R0_true_mm": _q(pairs["R0_true_mm"].to_numpy()),
                "n": int(len(pairs)),
                "per_bubble_error_pct": {"median_abs": _nanmed(np.abs(e)),
                                         "bias": _nanmed(e)} if len(pairs) else None}
    return RPComparison(setup, t, ev, speeds, fit, model, per, med, norm, med_n, model_n, sens,
                        truth, summary)


def _tracked_pairs(per_bubble, tracked) -> pd.DataFrame | None:
    """``bubble, R0_fit_mm, R0_true_mm`` of the per-bubble fits with a true nucleus."""
    if per_bubble is None or tracked is None or not len(tracked):
        return None
    pb = per_bubble.set_index("bubble")["R0_m"] * 1e3
    common = pb.index.intersection(tracked.index)
    return pd.DataFrame({"bubble": common.to_numpy(), "R0_fit_mm": pb.loc[common].to_numpy(),
                         "R0_true_mm": tracked.loc[common].to_numpy()})


def tracked_r0(result: RPComparison) -> pd.DataFrame | None:
    """Twin only: ``bubble, R0_fit_mm, R0_true_mm`` for every per-bubble fit whose track is
    linked to a true bubble (``data/bubble_truth.csv`` of notebook 05); None otherwise."""
    return _tracked_pairs(result.per_bubble, (result.truth or {}).get("tracked"))


def model_for(result: RPComparison, R0_mm: float, sigma_mode: str | None = None,
              speed: str | None = None) -> dict:
    """The model for another R0 / sigma mode (the interactive panel), detected like the fit's."""
    return model_solution(R0_mm * 1e-3, result.setup, sigma_mode=sigma_mode, speed=speed,
                          speeds=result.speeds, rtol=1e-6,
                          start_ratio=result.summary["growth"]["model_start_ratio"])


# ----------------------------------------------------------------------------------------------
# files
def load_tracks(ctx: Context) -> tuple[pd.DataFrame, pd.DataFrame | None, list[Path]]:
    """The single-bubble tracks of the run, the features table (if any) and the input files.

    ``rp.tracks`` (a user's CSV/Parquet) wins; otherwise notebook 05's ``data/tracks.parquet``
    (single bubbles: a ``kind`` column, or ``data/bubble_features.csv``'s ``kind``).
    """
    p = ctx.params
    feats_path = ctx.data / "bubble_features.csv"
    feats = pd.read_csv(feats_path) if feats_path.is_file() else None
    if p.rp.tracks:
        path = Path(p.rp.tracks)
        try:
            tr = pd.read_parquet(path) if path.suffix in (".parquet", ".pq") else pd.read_csv(path)
        except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
            raise InputError(f"{path} (`rp.tracks`): cannot read as CSV/Parquet ({exc})") from None
        return tr, feats, [path] + ([feats_path] if feats is not None else [])
    path = ctx.data / "tracks.parquet"
    if not path.is_file():
        raise ChainError(f"{path}: not found; run notebook 05 (time-resolved bubbles) for condition "
                         f"{p.condition.name} first, or give your own tracks in `rp.tracks`")
    from ._common import check_fresh
    check_fresh(ctx, path, "05")
    tr = read_table(path)
    unscaled = [c for c in ("area_mm2", "x_c") if c not in tr.columns]
    if unscaled:        # a single-camera run of notebook 05 in pixels
        raise ChainError(f"{path}: notebook 05 ran without a scale (no {' or '.join(unscaled)}: "
                         "areas in px2 / positions in px); the R-P comparison needs areas in mm2 "
                         "and x/c: give `bubbles.scale.mm_per_px` and the foil's "
                         "`bubbles.scale.leading_edge_px` + `trailing_edge_px` (with "
                         "`foil.chord_mm`) and re-run notebook 05, or give your own tracks in "
                         "`rp.tracks`")
    if "kind" not in tr.columns and feats is not None and {"bubble", "kind"} <= set(feats.columns):
        tr = tr.merge(feats[["bubble", "kind"]], on="bubble", how="left")
    return tr, feats, [path] + ([feats_path] if feats is not None else [])


def twin_truth(params, twin_dir=None, data_dir=None) -> dict | None:
    """The twin's true R0 of its single bubbles (``cavilib.synth.bubbles.bubble_world``).

    ``R0_mm``: all single bubbles of the recording's bubble world. ``tracked`` (a Series, index
    = track id, or None): the true R0 of the bubble each single track of notebook 05 follows
    (``data_dir/bubble_truth.csv``). The tracked bubbles are NOT a random subset: a bubble
    must grow above the detection limit and stay apart from its neighbours to be a single
    track, so their R0 distribution may differ from the population's; the per-bubble fit is
    judged against its own bubbles.
    """
    try:
        from ..synth.bubbles import bubble_world
    except ImportError:
        log.warning("cavilib.synth.bubbles is not available: no true R0 population")
        return None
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
            # the twin's truth: a rebound (at most one) when the life goes on after the collapse
            bi = b.set_index("bubble_id")
            life_after = (bi["t_end_s"] - bi["t_collapse_s"]).loc[link["truth_id"]].to_numpy(float)
            tracked_rebounds = pd.Series(np.where(np.isfinite(life_after) & (life_after > 2.5e-4),
                                                  1, 0), index=link["bubble"].to_numpy(),
                                         name="n_rebounds_true")
    return {"R0_mm": b["R0_mm"].to_numpy(float), "x0_c_median": x0, "tracked": tracked,
            "tracked_rebounds": tracked_rebounds,
            "note": "single bubbles of the twin's bubble world; its nuclei start in equilibrium at "
                    f"x/c ~ {x0:.3f} (model: rp.x0_c)" if x0 is not None else
                    "single bubbles of the twin's bubble world"}


def run(ctx: Context, *, tracks: pd.DataFrame | None = None) -> RPComparison:
    """Run stage 06 and write ``data/rp_fit.json`` and ``data/06_summary.json``.

    ``tracks`` (a DataFrame) replaces the run's track files, e.g. your own table in a notebook.
    """
    p = ctx.params
    setup = setup_from_params(p)
    own = tracks is not None or bool(p.rp.tracks)
    if tracks is None:
        tracks, feats, inputs = load_tracks(ctx)
        what = str(inputs[0])
    else:
        feats, inputs, what = None, [], "tracks (DataFrame)"
    truth = twin_truth(p, ctx.twin, ctx.data) if p.is_twin and not own else None
    res = compare(tracks, setup, features=feats, per_bubble=p.rp.per_bubble,
                  with_sensitivity=p.rp.sensitivity, truth=truth, what=what)
    prov = ctx.provenance("06_rp_comparison", inputs=inputs, R0_fit_mm=res.summary["R0_fit_mm"])
    fitdoc = {"population": {k: res.fit[k] for k in ("R0_m", "rms", "rms_unit", "rms_rel",
                                                      "objective", "n_points", "n_bubbles",
                                                      "n_grid", "x_range", "sigma", "sigma_mode",
                                                      "speed", "at_bound")},
              "objective": _OBJECTIVE_DOC[setup.fit_objective],
              "fit_range": setup.fit_range, "R0_bounds_m": list(setup.R0_bounds),
              "cp_source": setup.cp_source, "cp_min": setup.cp_min,
              "sigma_ratio": setup.sigma_ratio, "sigma_vi": setup.sigma_vi,
              "velocity_m_s": setup.velocity, "chord_m": setup.chord,
              "fluid": {"rho": setup.fluid.rho, "p_vapour": setup.fluid.p_vapour,
                        "surface_tension": setup.fluid.surface_tension, "nu": setup.fluid.nu},
              "per_bubble": (res.per_bubble.to_dict(orient="list")
                             if res.per_bubble is not None else None)}
    files = {"fit": write_json(ctx.data / "rp_fit.json", fitdoc, provenance=prov),
             "summary": write_json(ctx.data / "06_summary.json",
                                   {"condition": p.condition.name, **res.summary}, provenance=prov)}
    return replace(res, files=files)


# ----------------------------------------------------------------------------------------------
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
    g, r = s["growth"], s["rebounds"]
    rows = [
        ("x/c of the maximum", s["x_c_max_model"], s["x_c_max_measured"]),
        ("x/c of the first collapse", s["x_c_collapse_model"], s["x_c_collapse_measured"]),
        ("maximum area [mm2]", s["area_max_model_mm2"], s["area_max_measured_mm2"]["median"]),
        ("area at x/c = 0.10 [mm2]", g["area_at_x010_model_mm2"], g["area_at_x010_measured_median_mm2"]),
        ("x/c of first detection", g["x_start_model"], g["x_start_measured_median"]),
        ("R2 of a linear growth", g["r2_linear_model"], g["r2_linear_measured_median"]),
        ("x/c of the growth inflection", g["x_inflection_model"], None),
        ("rebounds (count)", r["model"]["count"], r["measured"]["mean_count"]),
        ("first rebound / maximum area", (r["model"]["size_share_of_max"] or [None])[0],
         r["measured"]["first_size_share_of_max"]["median"]),
    ]
    df = pd.DataFrame(rows, columns=["quantity", "model", "measured (median)"]).set_index("quantity")
    return df.astype(float).round(digits)


def check_facts(result: RPComparison) -> dict:
    """Facts for nbval: counts and tolerance booleans that do not depend on last digits."""
    s = result.summary
    facts = {"n_bubbles_ge_3": s["n_bubbles"] >= 3,
             "model_cavitates": bool(s["model_cavitates"]),
             "R0_fit_within_0.1_1mm": 0.1 <= s["R0_fit_mm"] <= 1.0,
             "fit_not_at_bound": not s["fit_at_bound"],
             "x_max_model_vs_measured_within_0.1": (
                 s["x_c_max_measured"] is not None and s["x_c_max_model"] is not None
                 and abs(s["x_c_max_model"] - s["x_c_max_measured"]) < 0.1),
             "collapse_after_max": (s["x_c_collapse_model"] or 0) > (s["x_c_max_model"] or 1)}
    if "sensitivity" in s:
        facts["nominal_sigma_cavitates"] = s["sensitivity"]["nominal_cavitates"]
    if "twin_truth" in s and s["twin_truth"]["median_error_pct"] is not None:
        facts["R0_median_vs_truth_within_50pct"] = abs(s["twin_truth"]["median_error_pct"]) < 50
    tracked = s.get("twin_truth", {}).get("tracked") or {}
    if (tracked.get("per_bubble_error_pct") or {}).get("bias") is not None:
        # each bubble's R0 against its own true nucleus. The twin's bubbles are Keller-Miksis wall
        # bubbles (synth/bubble_physics.py), not the R-P model fitted here: R0 carries the
        # model-form error. Per-bubble bias, ci chain seeds 11, 12: -5.8 %, -9.8 %; threshold 20 %
        # (margin of 10 points over the largest).
        facts["per_bubble_R0_bias_within_20pct"] = abs(tracked["per_bubble_error_pct"]["bias"]) < 20
    if "twin_truth" in s and s["twin_truth"].get("fit_error_pct") is not None:
        # population fit under model mismatch: ci chain seeds 11, 12: -11.6 %, -11.8 %; on
        # KM-made tracks of 40 bubbles (seeds 1-3): -15 %, -17 %, -5 %. Threshold 20 %: a margin of
        # 8 points over the chain seeds, 3 over the worst small-sample value
        facts["R0_fit_vs_true_median_within_20pct"] = abs(s["twin_truth"]["fit_error_pct"]) < 20
    tr = s["rebounds"].get("per_bubble_vs_truth")
    if tr:
        # rebounds from regrowth above the noise against the twin's truth (at most one per
        # bubble): ci chain seeds 11, 12: mean 0.98 / 0.95 against 1.0, the same count for 86 % /
        # 83 % of the bubbles. Thresholds: |mean difference| <= 0.2 and >= 70 % equal (margins
        # 0.15 and 13 points)
        facts["rebounds_per_bubble_vs_truth_within_0.2"] = abs(tr["measured_mean"]
                                                               - tr["true_mean"]) <= 0.2
        facts["rebound_count_equals_truth_for_70pct"] = tr["share_equal"] >= 0.7
    return facts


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
    g, r = s["growth"], s["rebounds"]
    f = lambda v: float(v) if v is not None and np.isfinite(v) else np.nan   # noqa: E731
    rows = []

    def add(name, paper, model, meas, crit, ok):
        rows.append({"statement": name, "paper": paper, "model": f(model), "this run": f(meas),
                     "criterion": crit, "holds": bool(ok) if ok is not None else False})

    am, ae = s["area_max_model_mm2"], s["area_max_measured_mm2"]["median"]
    add("maximum size agrees [mm2]", "good agreement of the maximum bubble size (R0 = 0.3 mm)", am,
        ae, f"|model/measured - 1| <= {AGREE_AREA_SHARE:g}",
        None if am is None or ae is None else abs(am / ae - 1) <= AGREE_AREA_SHARE)
    xm, xe = s["x_c_collapse_model"], s["x_c_collapse_measured"]
    add("collapse position agrees [x/c]", "good agreement of the collapse position (~0.35)", xm,
        xe, f"|difference| <= {AGREE_X_C:g}",
        None if xm is None or xe is None else abs(xm - xe) <= AGREE_X_C)
    xrm = (r["model"]["x_c"] or [None])[0]
    xre = r["measured"]["x_rebound1"]
    add("extent of the rebound agrees [x/c]", "good agreement of the extent of rebound (to ~0.43)",
        xrm, xre, f"|difference| <= {AGREE_REBOUND_X_C:g}",
        None if xrm is None or xre is None else abs(xrm - xre) <= AGREE_REBOUND_X_C)
    a10m, a10e = g["area_at_x010_model_mm2"], g["area_at_x010_measured_median_mm2"]
    add("model larger near 10 % chord [mm2]", "the model is larger than the measurements around "
        "10 % of the chord", a10m, a10e, f"model > (1 + {LARGER_SHARE:g}) measured",
        None if a10m is None or a10e is None else a10m > (1 + LARGER_SHARE) * a10e)
    r2m, r2e = g["r2_linear_model"], g["r2_linear_measured_median"]
    xi = g["x_inflection_model"]
    add("measured growth more linear [R2]", "measured growth almost linear; the model's is more "
        "than linear at first and changes concavity near 17 % chord", r2m, r2e,
        "R2 measured > R2 model and a model inflection within 0.10-0.25",
        None if r2m is None or r2e is None else (r2e > r2m and xi is not None
                                                 and 0.10 <= xi <= 0.25))
    add("model inflection [x/c]", "change of concavity around 17 % of the chord", xi, np.nan,
        "within 0.10-0.25", None if xi is None else 0.10 <= xi <= 0.25)
    hist = r["measured"]["count_histogram"] or {}
    n_tot = sum(hist.values())
    share1 = hist.get(1, 0) / n_tot if n_tot else np.nan
    nm = r["model"]["count_within_measured_range"]
    add("one rebound measured, more in the model [count]", "only one rebound in most experiments, "
        "more rebounds predicted by the model", nm, r["measured"]["mean_count"],
        "model count >= 2 and most measured bubbles with a rebound have exactly one",
        n_tot > 0 and nm >= 2 and share1 >= 0.5 * (1 - hist.get(0, 0) / n_tot))
    tr = r.get("per_bubble_vs_truth")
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
