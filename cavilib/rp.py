"""Rayleigh-Plesset bubble dynamics (paper Eqs. 6-7) along a travelling bubble's path, and the R0 fit.

Model
-----
Eq. 6:  (p_B - p_inf(t)) / rho = R R'' + 3/2 R'**2 + 4 nu R'/R + 2 S / (rho R)
Eq. 7:  p_B = p_v + p_G0 (R0/R)**3,   p_G0 = p_inf(0) - p_v + 2 S / R0
(isothermal gas, thermal effects ignored; the bubble is in equilibrium at t = 0).

Formulation (why it survives violent collapse)
----------------------------------------------
With r = R/R0, a pressure scale P and T = R0 sqrt(rho/P), t^ = t/T, the state is
``s = ln r`` (so R > 0 always), the momentum-like ``q = r**1.5 dr/dt^`` (q**2 is the liquid's
kinetic energy, bounded through a collapse) and the regularising time ``dt = r**2.5 dtau``::

    ds/dtau  = q
    dq/dtau  = r**3 (p_v - p_inf)/P + g p_G0/P - (4/Re) r**0.5 q - (2/We) r**2
    dt^/dtau = r**2.5

with Re = R0**2/(nu T), We = P R0/S and g = 1 with gas, 0 without. Every right-hand side is
bounded as r -> 0 (the empty-cavity collapse singularity is removed), so the integrator
(Dormand-Prince 5(4), vectorised over bubbles with per-bubble step sizes) crosses collapses
and rebounds with ordinary steps.
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .errors import InputError, PhysicsError
from .fluid import Fluid, effective_sigma  # noqa: F401  (shared with the twin; re-exported)

log = logging.getLogger(__name__)

__all__ = ["Fluid", "RPResult", "TravelResult", "Population", "solve", "effective_sigma",
           "travelling_bubble", "travelling_population", "fit_R0",
           "radius_events", "minnaert_omega", "rayleigh_collapse_time", "population_median_curve",
           "bubble_curves", "curves_on_grid",
           "FIT_OBJECTIVES"]

RAYLEIGH_FACTOR = 0.914681


def rayleigh_collapse_time(R0, delta_p, *, rho=998.2):
    """Rayleigh collapse time of an empty cavity, ``0.914681 R0 sqrt(rho/delta_p)`` [s]."""
    return RAYLEIGH_FACTOR * R0 * np.sqrt(rho / delta_p)


def minnaert_omega(R0, p_inf, *, fluid=Fluid()):
    """Natural angular frequency of Eq. 6-7 linearised about equilibrium [rad/s].

    With the isothermal gas of Eq. 7 (polytropic index 1) and pG0 = p_inf - pv + 2S/R0:
    ``omega0**2 = (3 pG0 - 2 S/R0) / (rho R0**2)``; viscosity damps it to
    ``sqrt(omega0**2 - (2 nu/R0**2)**2)``, which is returned.
    """
    pG0 = p_inf - fluid.p_vapour + 2 * fluid.surface_tension / R0
    w2 = (3 * pG0 - 2 * fluid.surface_tension / R0) / (fluid.rho * R0**2)
    return float(np.sqrt(w2 - (2 * fluid.nu / R0**2) ** 2))


# ----------------------------------------------------------------------------------------------
# vectorised Dormand-Prince 5(4)
_C = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1])
_A = [[],
      [1 / 5],
      [3 / 40, 9 / 40],
      [44 / 45, -56 / 15, 32 / 9],
      [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
      [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
      [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]]
_B5 = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
_B4 = np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
_E = _B5 - _B4


#: Accepted steps per bubble after which the integrator gives up.
MAX_STEPS = 200_000
#: Longest solve() in units of the bubble's time scale R0 sqrt(rho / |p_inf(0) - pv|): even the
#: gentlest oscillation takes >= 2 steps per unit, so a longer t_end would hit MAX_STEPS.
MAX_T_SCALED = MAX_STEPS / 2


def _dopri(f, Y0, *, rtol, atol, stop, hmax=None, h0=1e-3, max_steps=MAX_STEPS):
    """Integrate dY/dtau = f(Y, idx) for many independent systems at once.

    Y0 has shape (m, n): m state components, n systems; f(Y, idx) gets the columns ``idx``.
    ``stop(Y, idx) -> bool (k,)`` ends a system after an accepted step; ``hmax(Y, idx)``
    bounds its step. Returns the accepted history (bubble, tau, Y, F), sorted by (bubble, tau).
    """
    m, n = Y0.shape
    Y = Y0.astype(float).copy()
    F = f(Y, np.arange(n))
    tau = np.zeros(n)
    H = np.full(n, float(h0))
    steps = np.zeros(n, dtype=int)
    active = np.ones(n, dtype=bool)
    hist = [(np.arange(n), tau.copy(), Y.copy(), F.copy())]
    atol = np.broadcast_to(np.asarray(atol, float).reshape(-1, 1) if np.ndim(atol) else atol, (m, 1))
    with np.errstate(over="ignore", invalid="ignore"):   # trial stages may overshoot: rejected
        return _dopri_loop(f, Y, F, tau, H, steps, active, hist, rtol, atol, stop, hmax, max_steps)


def _dopri_loop(f, Y, F, tau, H, steps, active, hist, rtol, atol, stop, hmax, max_steps):
    while active.any():
        idx = np.flatnonzero(active)
        y, k1, h = Y[:, idx], F[:, idx], H[idx]
        if hmax is not None:
            h = np.minimum(h, hmax(y, idx))
        ks = [k1]
        for i in range(1, 7):
            yi = y + h * sum(a * k for a, k in zip(_A[i], ks) if a != 0)
            ks.append(f(yi, idx))
        ynew = y + h * sum(b * k for b, k in zip(_B5, ks) if b != 0)
        err_vec = h * sum(e * k for e, k in zip(_E, ks))
        scale = atol + rtol * np.maximum(np.abs(y), np.abs(ynew))
        err = np.sqrt(np.mean((err_vec / scale) ** 2, axis=0))
        err = np.where(np.isfinite(err) & np.all(np.isfinite(ynew), axis=0), err, np.inf)
        ok = err <= 1.0
        fac = np.where(err == 0, 5.0, 0.9 * np.maximum(err, 1e-10) ** -0.2)
        fac = np.clip(fac, 0.2, 5.0)
        fac = np.where(ok, fac, np.minimum(fac, 1.0))
        H[idx] = h * fac
        if np.any(H[idx] < 1e-14 * (1.0 + np.abs(tau[idx]))):
            raise PhysicsError("rp: step size underflow in the Rayleigh-Plesset integration; "
                               "the pressure history is probably discontinuous or non-physical")
        acc = idx[ok]
        if acc.size:
            Y[:, acc] = ynew[:, ok]
            F[:, acc] = ks[6][:, ok]
            tau[acc] += h[ok]
            steps[acc] += 1
            hist.append((acc, tau[acc].copy(), Y[:, acc].copy(), F[:, acc].copy()))
            done = stop(Y[:, acc], acc)
            active[acc[done]] = False
        if np.any(steps[active] > max_steps):
            raise PhysicsError(f"rp: more than {max_steps} steps; loosen rtol/atol or shorten t_end")
    b = np.concatenate([h_[0] for h_ in hist])
    ta = np.concatenate([h_[1] for h_ in hist])
    Ys = np.concatenate([h_[2] for h_ in hist], axis=1)
    Fs = np.concatenate([h_[3] for h_ in hist], axis=1)
    order = np.lexsort((ta, b))
    return b[order], ta[order], Ys[:, order], Fs[:, order]


def _herm(y0, y1, f0, f1, h, th):
    th2, th3 = th * th, th * th * th
    return ((2 * th3 - 3 * th2 + 1) * y0 + (th3 - 2 * th2 + th) * h * f0
            + (-2 * th3 + 3 * th2) * y1 + (th3 - th2) * h * f1)


def _herm_root(y0, y1, f0, f1, h, target, n_iter=60):
    """theta in [0, 1] where the cubic Hermite crosses ``target`` (y0, y1 on either side)."""
    lo, hi = np.zeros_like(y0), np.ones_like(y0)
    up = y1 >= y0
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        v = _herm(y0, y1, f0, f1, h, mid)
        below = np.where(up, v < target, v > target)
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


# ----------------------------------------------------------------------------------------------
# events
def radius_events(t, R, Rdot, *, rebound_ratio=0.2):
    """Key events of a radius history from the sign changes of dR/dt.

    Parameters
    ----------
    t, R, Rdot : array_like
        Time [s], radius [m] and its rate [m/s] (any consistent units).
    rebound_ratio : float, optional
        A maximum after the first collapse counts as a rebound if it exceeds
        ``rebound_ratio * R_max`` [-].

    Returns
    -------
    dict
        ``t_max, R_max`` (first maximum), ``t_collapse, R_collapse`` (first minimum after it),
        ``t_rebounds, R_rebounds`` (arrays), ``t_final_collapse`` (the minimum that ends the last
        rebound, or the first collapse if there is no rebound; None if that minimum is not
        reached). Times are refined linearly between samples; missing events are None / empty.
    """
    t, R, Rd = (np.asarray(a, float) for a in (t, R, Rdot))
    return _events_from_q(t, R, Rd, rebound_ratio)


def _events_from_q(t, R, q, rebound_ratio, tx=None, Rx=None, kind=None):
    """Events from a sampled sign variable q; optional exact crossing values (tx, Rx, kind)."""
    if tx is None:
        q0, q1 = q[:-1], q[1:]
        kmax = (q0 > 0) & (q1 <= 0)
        kmin = (q0 < 0) & (q1 >= 0)
        k = np.flatnonzero(kmax | kmin)
        w = q0[k] / np.where(q0[k] - q1[k] == 0, 1.0, q0[k] - q1[k])
        tx = t[k] + w * (t[k + 1] - t[k])
        Rx = R[k] + w * (R[k + 1] - R[k])
        kind = np.where(kmax[k], 1, -1)
    ev = {"t_max": None, "R_max": None, "t_collapse": None, "R_collapse": None,
          "t_rebounds": np.empty(0), "R_rebounds": np.empty(0), "t_final_collapse": None}
    if Rx.size:   # round-off wiggles of a bubble at rest are not events
        prev = np.r_[Rx[0] if R is None else R[0], Rx[:-1]]
        real = np.abs(Rx - prev) > 1e-7 * np.max(np.abs(Rx))
        tx, Rx, kind = tx[real], Rx[real], kind[real]
    imax = np.flatnonzero(kind == 1)
    if imax.size == 0:
        return ev
    i0 = imax[0]
    ev["t_max"], ev["R_max"] = float(tx[i0]), float(Rx[i0])
    imin = np.flatnonzero((kind == -1) & (np.arange(kind.size) > i0))
    if imin.size == 0:
        return ev
    i1 = imin[0]
    ev["t_collapse"], ev["R_collapse"] = float(tx[i1]), float(Rx[i1])
    later = np.flatnonzero((kind == 1) & (np.arange(kind.size) > i1))
    reb = later[Rx[later] >= rebound_ratio * ev["R_max"]]
    ev["t_rebounds"], ev["R_rebounds"] = tx[reb].copy(), Rx[reb].copy()
    if reb.size == 0:
        ev["t_final_collapse"] = ev["t_collapse"]
    else:
        after = np.flatnonzero((kind == -1) & (np.arange(kind.size) > reb[-1]))
        ev["t_final_collapse"] = float(tx[after[0]]) if after.size else None
    return ev


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RPResult:
    """A Rayleigh-Plesset solution (SI) and its key events.

    Attributes
    ----------
    t, R, Rdot : ndarray
        Time [s], radius [m], wall speed [m/s] at the accepted steps (or ``t_eval``).
    R0, pG0 : float
        Initial radius [m] and initial gas pressure [Pa].
    t_max, R_max : float or None
        First maximum [s], [m].
    t_collapse, R_collapse : float or None
        First collapse minimum after the maximum [s], [m] (for an empty cavity: when R reached
        ``r_stop * R0``).
    t_rebounds, R_rebounds : ndarray
        Rebound maxima after the first collapse [s], [m].
    t_final_collapse : float or None
        Minimum ending the last rebound (the first collapse if none) [s].
    n_steps : int
        Accepted integrator steps.
    """

    t: np.ndarray
    R: np.ndarray
    Rdot: np.ndarray
    R0: float
    pG0: float
    t_max: float | None
    R_max: float | None
    t_collapse: float | None
    R_collapse: float | None
    t_rebounds: np.ndarray
    R_rebounds: np.ndarray
    t_final_collapse: float | None
    n_steps: int


def _check_R0(R0, name="R0"):
    R0 = np.asarray(R0, dtype=float)
    if R0.size == 0 or not np.all(np.isfinite(R0)) or np.any(R0 <= 0):
        raise PhysicsError(f"{name} must be finite and > 0 [m] (e.g. 0.3e-3 for 0.3 mm)")
    return R0


def _check_tol(rtol, atol):
    if not (0 < rtol < 1) or not (0 < atol < 1):
        raise InputError(f"rtol={rtol!r} and atol={atol!r} must be in (0, 1)")


def _rdot(R0, T, q, s):
    return R0 / T * q * np.exp(np.minimum(-1.5 * s, 700.0))


def _crossings(b, tau, Y, F, comp, target_fn=None):
    """Sign changes of component ``comp`` (q = 1 for extrema) within each system."""
    same = b[:-1] == b[1:]
    y0, y1 = Y[comp, :-1], Y[comp, 1:]
    kmax = same & (y0 > 0) & (y1 <= 0)
    kmin = same & (y0 < 0) & (y1 >= 0)
    k = np.flatnonzero(kmax | kmin)
    h = tau[k + 1] - tau[k]
    th = _herm_root(y0[k], y1[k], F[comp, k], F[comp, k + 1], h, 0.0)
    vals = _herm(Y[:, k], Y[:, k + 1], F[:, k], F[:, k + 1], h, th)
    return b[k], vals, np.where(kmax[k], 1, -1)


def _trim_end(b, tau, Y, F, comp, target):
    """Replace each system's last step by the point where Y[comp] reaches target[b]."""
    last = np.flatnonzero(np.r_[b[1:] != b[:-1], True])
    prev = last - 1
    tgt = target[b[last]]
    y0, y1 = Y[comp, prev], Y[comp, last]
    cross = (last > 0) & (b[prev] == b[last]) & ((y1 - tgt) * (y0 - tgt) <= 0) & (y1 != tgt)
    k = last[cross]
    p = prev[cross]
    if k.size:
        h = tau[k] - tau[p]
        th = _herm_root(Y[comp, p], Y[comp, k], F[comp, p], F[comp, k], h, tgt[cross])
        Y = Y.copy()
        F = F.copy()
        tau = tau.copy()
        newY = _herm(Y[:, p], Y[:, k], F[:, p], F[:, k], h, th)
        newY[comp] = tgt[cross]
        Y[:, k] = newY
        tau[k] = tau[p] + th * h
    return tau, Y, F


def solve(R0, p_inf, t_end, *, fluid=Fluid(), gas=True, rtol=1e-8, atol=1e-10, max_step=None,
          r_stop=1e-6, t_eval=None, rebound_ratio=0.2):
    """Integrate the Rayleigh-Plesset equation (Eqs. 6-7) for one bubble.

    Parameters
    ----------
    R0 : float
        Initial (equilibrium) radius [m].
    p_inf : callable
        ``p_inf(t) -> float``: far-field pressure [Pa] at time t [s]; p_inf(0) sets the gas
        content pG0 = p_inf(0) - pv + 2 S/R0.
    t_end : float
        End time [s].
    fluid : Fluid, optional
        Liquid properties.
    gas : bool, optional
        Include the non-condensable gas of Eq. 7. ``gas=False`` with zero surface tension and
        viscosity is Rayleigh's empty cavity.
    rtol, atol : float, optional
        Tolerances of the Dormand-Prince integrator on the scaled state (s = ln(R/R0), the
        momentum variable q and the scaled time); atol on s is a relative tolerance on R.
    max_step : float, optional
        Largest physical time step [s] (use it to resolve short pressure pulses).
    r_stop : float, optional
        Without gas, stop when R/R0 falls to r_stop [-] (the collapse).
    t_eval : array_like, optional
        Output times [s] (cubic Hermite interpolation of the steps); default: the steps.
    rebound_ratio : float, optional
        See :func:`radius_events`.

    Returns
    -------
    RPResult

    Examples
    --------
    Rayleigh's empty cavity (no gas, surface tension or viscosity) of 1 mm under 1 bar collapses
    in ``0.914681 R0 sqrt(rho / (p_inf - pv))``:

    >>> fluid = Fluid(surface_tension=0.0, nu=0.0)
    >>> res = solve(1e-3, lambda t: 1e5, 2e-4, fluid=fluid, gas=False)
    >>> t_r = rayleigh_collapse_time(1e-3, 1e5 - fluid.p_vapour, rho=fluid.rho)
    >>> round(res.t_collapse * 1e6, 2), round(float(t_r) * 1e6, 2)      # [us]
    (92.47, 92.47)
    """
    R0 = float(_check_R0(R0).ravel()[0]) if np.ndim(R0) == 0 else None
    if R0 is None:
        raise PhysicsError("solve: R0 must be a scalar [m]; use travelling_population for arrays")
    if not isinstance(fluid, Fluid):
        raise InputError("solve: fluid must be a cavilib.rp.Fluid")
    if not callable(p_inf):
        raise InputError("solve: p_inf must be a callable p_inf(t [s]) -> pressure [Pa]")
    if not (np.isfinite(t_end) and t_end > 0):
        raise InputError(f"solve: t_end={t_end!r} must be > 0 [s]")
    _check_tol(rtol, atol)
    p0 = float(p_inf(0.0))
    if not np.isfinite(p0):
        raise PhysicsError("solve: p_inf(0) is not finite")
    S, pv, rho = fluid.surface_tension, fluid.p_vapour, fluid.rho
    pG0 = (p0 - pv + 2 * S / R0) if gas else 0.0
    if gas and pG0 <= 0:
        raise PhysicsError(f"solve: initial gas pressure pG0 = p_inf(0) - pv + 2S/R0 = {pG0:.4g} Pa "
                           "<= 0: no equilibrium bubble exists; raise p_inf(0) or use gas=False")
    P = max(abs(p0 - pv), 1.0)
    T = R0 * np.sqrt(rho / P)
    inv_re = fluid.nu * T / R0**2
    inv_we = S / (P * R0)
    G = pG0 / P
    th_end = t_end / T
    if th_end > MAX_T_SCALED:
        raise PhysicsError(f"solve: t_end={t_end:.4g} s is {th_end:.3g} times the bubble's time scale "
                           f"R0 sqrt(rho/|p_inf(0) - pv|) = {T:.3g} s; the integration would exceed "
                           f"{MAX_STEPS} steps: give t_end <= {MAX_T_SCALED * T:.3g} s (a bubble "
                           "crossing the foil lives about chord / velocity)")
    s_stop = np.log(r_stop) if not gas else -np.inf

    def f(Y, idx):
        s, q, th = Y
        s = np.minimum(s, 50.0)
        t_phys = th[0] * T
        pinf = float(p_inf(t_phys))
        r = np.exp(s)
        return np.stack([q,
                         r**3 * (pv - pinf) / P + G - 4 * inv_re * np.sqrt(r) * q - 2 * inv_we * r * r,
                         np.exp(2.5 * s)])

    def stop(Y, idx):
        return (Y[2] >= th_end) | (Y[0] <= s_stop)

    hmax = None
    if max_step is not None:
        hm = float(max_step) / T

        def hmax(Y, idx):
            return hm * np.exp(np.minimum(-2.5 * Y[0], 700.0))

    Y0 = np.array([[0.0], [0.0], [0.0]])
    b, tau, Ys, Fs = _dopri(f, Y0, rtol=rtol, atol=atol, stop=stop, hmax=hmax)
    if not gas and Ys[0, -1] <= s_stop:
        tau, Ys, Fs = _trim_end(b, tau, Ys, Fs, 0, np.array([s_stop]))
    else:
        tau, Ys, Fs = _trim_end(b, tau, Ys, Fs, 2, np.array([th_end]))
    _, vals, kind = _crossings(b, tau, Ys, Fs, 1)
    ev = _events_from_q(None, np.array([R0]), None, rebound_ratio, tx=vals[2] * T,
                        Rx=R0 * np.exp(vals[0]), kind=kind)
    s, q, th = Ys
    t = th * T
    if not gas and s[-1] <= s_stop + 1e-12 and ev["t_collapse"] is None:
        ev["t_collapse"], ev["R_collapse"] = float(t[-1]), float(R0 * np.exp(s[-1]))
        ev["t_final_collapse"] = ev["t_collapse"]
    if t_eval is not None:
        from scipy.interpolate import CubicHermiteSpline
        t_eval = np.asarray(t_eval, float)
        keep = np.r_[True, np.diff(t) > 0]
        ds_dt = q * np.exp(np.minimum(-2.5 * s, 700.0)) / T
        dq_dt = Fs[1] * np.exp(np.minimum(-2.5 * s, 700.0)) / T
        sp_s = CubicHermiteSpline(t[keep], s[keep], ds_dt[keep])
        sp_q = CubicHermiteSpline(t[keep], q[keep], dq_dt[keep])
        te = np.clip(t_eval, t[0], t[-1])
        s, q, t = sp_s(te), sp_q(te), t_eval
    R = R0 * np.exp(s)
    return RPResult(t=t, R=R, Rdot=_rdot(R0, T, q, s), R0=R0, pG0=float(pG0),
                    t_max=ev["t_max"], R_max=ev["R_max"], t_collapse=ev["t_collapse"],
                    R_collapse=ev["R_collapse"], t_rebounds=ev["t_rebounds"],
                    R_rebounds=ev["R_rebounds"], t_final_collapse=ev["t_final_collapse"],
                    n_steps=int(b.size - 1))


# ----------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _default_cp(naca="0015", alpha_deg=0.0, n_panels=800):
    from .aero import cp_function, pressure_distribution
    return cp_function(pressure_distribution(naca, alpha_deg, n_panels=n_panels), side="upper")


@dataclass(frozen=True)
class Population:
    """Travelling-bubble solutions for many nuclei.

    Attributes
    ----------
    table : DataFrame
        Long table at the accepted steps: ``bubble, t_s, x_c, R_m, Rdot_m_s, area_mm2``
        (area = pi R**2, the projected area of the sphere).
    events : DataFrame
        One row per bubble: ``bubble, R0_m, sigma, t_max_s, x_max_c, R_max_m, area_max_mm2,
        t_collapse_s, x_collapse_c, R_collapse_m, n_rebounds, x_rebound1_c, area_rebound1_mm2,
        t_final_collapse_s, x_final_collapse_c`` (NaN where an event did not occur).
    """

    table: pd.DataFrame
    events: pd.DataFrame


@dataclass(frozen=True)
class TravelResult:
    """One travelling bubble: its table (``t_s, x_c, R_m, Rdot_m_s, area_mm2``) and events."""

    table: pd.DataFrame
    events: dict = field(default_factory=dict)


def travelling_population(R0, *, sigma, velocity=8.0, cp=None, chord=0.2, x0_c=0.0, x_end_c=1.0,
                          speed="local", fluid=Fluid(), gas=True, rtol=1e-6, atol=1e-8,
                          min_speed_ratio=0.05, rebound_ratio=0.2):
    """Rayleigh-Plesset bubbles convected over the foil, all integrated at once.

    The far-field pressure seen by a bubble at x_b is ``p_inf = pv + 0.5 rho V**2 (sigma +
    Cp(x_b))`` (the reference pressure is pv, so sigma is the cavitation number
    sigma_v = (p_inf - pv) / (0.5 rho V**2) of Eq. 1, see :func:`effective_sigma`); x_b advances
    with the convection speed.

    Parameters
    ----------
    R0 : array_like
        Nucleus radii [m], shape (n,).
    sigma : float or array_like
        Cavitation number(s) [-], scalar or one per bubble (e.g. turbulent pressure spread).
    velocity : float, optional
        Free-stream speed V [m/s].
    cp : callable, optional
        ``cp(x_c) -> Cp`` vectorised [-]; default: this package's panel Cp of NACA 0015 at
        alpha = 0 (upper side, 400 panels).
    chord : float, optional
        Chord [m].
    x0_c, x_end_c : float, optional
        Start and end positions [-] (chord fractions).
    speed : {'local', 'free_stream'} or float or array_like, optional
        Convection speed: local surface speed V sqrt(1 - Cp(x)), the free stream V, or given
        speed(s) [m/s] (one per bubble allowed).
    fluid : Fluid, optional
    gas : bool, optional
        Include the gas of Eq. 7.
    rtol, atol : float, optional
        Integrator tolerances (see :func:`solve`).
    min_speed_ratio : float, optional
        With ``speed='local'`` the speed is at least ``min_speed_ratio * V`` so that a bubble
        starting on the stagnation point (Cp = 1) leaves it.
    rebound_ratio : float, optional
        See :func:`radius_events`.

    Returns
    -------
    Population
    """
    R0 = _check_R0(np.atleast_1d(R0)).ravel()
    n = R0.size
    if not isinstance(fluid, Fluid):
        raise InputError("fluid must be a cavilib.rp.Fluid")
    sig = np.broadcast_to(np.asarray(sigma, float), (n,)).copy() if np.ndim(sigma) else np.full(n, float(sigma))
    if not np.all(np.isfinite(sig)):
        raise PhysicsError("sigma must be finite")
    if not velocity > 0 or not chord > 0:
        raise PhysicsError(f"velocity={velocity!r} [m/s] and chord={chord!r} [m] must be > 0")
    if not (0 <= x0_c < x_end_c <= 1.5):
        raise InputError(f"x0_c={x0_c!r}, x_end_c={x_end_c!r}: need 0 <= x0_c < x_end_c")
    _check_tol(rtol, atol)
    cpf = _default_cp() if cp is None else cp
    if not callable(cpf):
        raise InputError("cp must be a callable cp(x_c) (see cavilib.aero.cp_function)")
    rho, pv, S = fluid.rho, fluid.p_vapour, fluid.surface_tension
    qdyn = 0.5 * rho * velocity**2
    cp0 = np.broadcast_to(np.asarray(cpf(np.full(n, x0_c)), float), (n,))
    p0 = pv + qdyn * (sig + cp0)
    pG0 = p0 - pv + 2 * S / R0 if gas else np.zeros(n)
    if gas and np.any(pG0 <= 0):
        raise PhysicsError("travelling_population: sigma + Cp(x0_c) gives no equilibrium bubble "
                           "(pG0 <= 0); raise sigma or start further upstream")
    P = qdyn
    T = R0 * np.sqrt(rho / P)
    inv_re = fluid.nu * T / R0**2
    inv_we = S / (P * R0)
    G = pG0 / P
    if isinstance(speed, str):
        if speed not in ("local", "free_stream"):
            raise InputError(f"speed={speed!r}: use 'local', 'free_stream' or a speed [m/s]")
        mode = speed
        u_given = None
    else:
        mode = "given"
        u_given = np.broadcast_to(np.asarray(speed, float), (n,)).copy()
        if not np.all(u_given > 0):
            raise PhysicsError("speed must be > 0 [m/s]")
    Tc = T / chord

    def f(Y, idx):
        s, q, th, x = Y
        s = np.minimum(s, 50.0)
        c = np.asarray(cpf(x), float)
        r = np.exp(s)
        r52 = np.exp(2.5 * s)
        if mode == "local":
            u = velocity * np.sqrt(np.maximum(1.0 - c, min_speed_ratio**2))
        elif mode == "free_stream":
            u = velocity
        else:
            u = u_given[idx]
        return np.stack([q,
                         -r**3 * (sig[idx] + c) + G[idx] - 4 * inv_re[idx] * np.sqrt(r) * q
                         - 2 * inv_we[idx] * r * r,
                         r52,
                         r52 * Tc[idx] * u])

    def stop(Y, idx):
        return Y[3] >= x_end_c

    Y0 = np.zeros((4, n))
    Y0[3] = x0_c
    b, tau, Ys, Fs = _dopri(f, Y0, rtol=rtol, atol=atol, stop=stop)
    tau, Ys, Fs = _trim_end(b, tau, Ys, Fs, 3, np.full(n, float(x_end_c)))
    s, q, th, x = Ys
    Rm = R0[b] * np.exp(s)
    table = pd.DataFrame({"bubble": b, "t_s": th * T[b], "x_c": x, "R_m": Rm,
                          "Rdot_m_s": _rdot(R0[b], T[b], q, s), "area_mm2": np.pi * (Rm * 1e3)**2})
    bb, vals, kind = _crossings(b, tau, Ys, Fs, 1)
    rows = []
    starts = np.searchsorted(bb, np.arange(n), side="left")
    ends = np.searchsorted(bb, np.arange(n), side="right")
    for i in range(n):          # per bubble bookkeeping of a handful of events (not per point)
        sl = slice(starts[i], ends[i])
        tx, xx, Rx = vals[2, sl] * T[i], vals[3, sl], R0[i] * np.exp(vals[0, sl])
        ev = _events_from_q(None, R0[i:i + 1], None, rebound_ratio, tx=tx, Rx=Rx, kind=kind[sl])
        xof = dict(zip(tx, xx))
        reb_t = ev["t_rebounds"]
        rows.append({
            "bubble": i, "R0_m": R0[i], "sigma": sig[i],
            "t_max_s": ev["t_max"], "x_max_c": xof.get(ev["t_max"]), "R_max_m": ev["R_max"],
            "t_collapse_s": ev["t_collapse"], "x_collapse_c": xof.get(ev["t_collapse"]),
            "R_collapse_m": ev["R_collapse"], "n_rebounds": int(reb_t.size),
            "x_rebound1_c": xof.get(reb_t[0]) if reb_t.size else None,
            "R_rebound1_m": ev["R_rebounds"][0] if reb_t.size else None,
            "t_final_collapse_s": ev["t_final_collapse"],
            "x_final_collapse_c": xof.get(ev["t_final_collapse"])})
    events = pd.DataFrame(rows).astype(float).astype({"bubble": int, "n_rebounds": int})
    events["area_max_mm2"] = np.pi * (events["R_max_m"] * 1e3) ** 2
    events["area_rebound1_mm2"] = np.pi * (events["R_rebound1_m"] * 1e3) ** 2
    return Population(table=table, events=events)


def travelling_bubble(R0, *, sigma, velocity=8.0, cp=None, chord=0.2, x0_c=0.0, x_end_c=1.0,
                      speed="local", fluid=Fluid(), gas=True, rtol=1e-8, atol=1e-10,
                      min_speed_ratio=0.05, rebound_ratio=0.2):
    """One travelling bubble (§4.2); see :func:`travelling_population` for the model.

    Parameters
    ----------
    R0 : float
        Nucleus radius [m] (the paper's fit: 0.3e-3).
    sigma : float
        Cavitation number [-], e.g. ``effective_sigma(0.97, 0.66, cp_min)``.

    Returns
    -------
    TravelResult
        ``table`` with columns ``t_s, x_c, R_m, Rdot_m_s, area_mm2`` and ``events``, a dict of
        the population's event columns for this bubble.
    """
    if np.ndim(R0) != 0:
        raise PhysicsError("travelling_bubble: R0 must be a scalar [m]")
    pop = travelling_population(R0, sigma=sigma, velocity=velocity, cp=cp, chord=chord,
                                x0_c=x0_c, x_end_c=x_end_c, speed=speed, fluid=fluid, gas=gas,
                                rtol=rtol, atol=atol, min_speed_ratio=min_speed_ratio,
                                rebound_ratio=rebound_ratio)
    tab = pop.table.drop(columns="bubble").reset_index(drop=True)
    return TravelResult(table=tab, events=pop.events.iloc[0].to_dict())


# ----------------------------------------------------------------------------------------------
def _model_areas(R0s, bub_index, x_meas, kw):
    """Model area [mm2] at the measured x_c of each measured bubble (R0s: one per model run)."""
    pop = travelling_population(R0s, **kw)
    tab = pop.table
    out = np.empty(x_meas.size)
    b = tab["bubble"].to_numpy()
    xs, a = tab["x_c"].to_numpy(), tab["area_mm2"].to_numpy()
    starts = np.searchsorted(b, np.arange(len(R0s)))
    ends = np.searchsorted(b, np.arange(len(R0s)), side="right")
    for j in range(len(R0s)):
        sel = bub_index == j
        out[sel] = np.interp(x_meas[sel], xs[starts[j]:ends[j]], a[starts[j]:ends[j]])
    return out


#: objectives of :func:`fit_R0` (the first is the default)
FIT_OBJECTIVES = ("median_curve", "relative_points")


def bubble_curves(measured, *, x="x_c", area="area_mm2"):
    """Each bubble's area curve in frame order, its positions made non-decreasing.

    Parameters
    ----------
    measured : DataFrame
        Columns ``bubble``, ``x`` and ``area``; rows of a bubble in frame order.
    x, area : str
        Position column [-] (or any unit) and area column [mm2].

    Returns
    -------
    list of (ndarray, ndarray)
        ``(positions, areas)`` per bubble in bubble-id order, a repeated position dropped (its
        first sample kept), so positions are strictly increasing.
    """
    out = []
    for _, g in measured.groupby("bubble", sort=True):     # a loop over bubbles, not points
        xs = np.maximum.accumulate(g[x].to_numpy(float))
        a = g[area].to_numpy(float)
        keep = np.r_[True, np.diff(xs) > 0]
        out.append((xs[keep], a[keep]))
    return out


def curves_on_grid(curves, grid, *, eps=0.0):
    """Bubble curves interpolated linearly on a common grid, each within its own range.

    The one interpolation behind every median area curve (:func:`population_median_curve`,
    :func:`cavilib.features.median_curve`).

    Parameters
    ----------
    curves : list of (ndarray, ndarray)
        From :func:`bubble_curves`.
    grid : array_like
        Common positions, in the unit of the curves' positions.
    eps : float, optional
        Grid points within ``eps`` outside a curve's ends count inside.

    Returns
    -------
    areas : ndarray
        ``(n_curves, n_grid)``; NaN outside a curve's range and for curves of < 2 points.
    below : ndarray of bool
        Grid points before each curve's first position (not yet detected).

    Examples
    --------
    >>> import numpy as np
    >>> M, below = curves_on_grid([(np.array([0.1, 0.3]), np.array([1.0, 3.0]))], [0.0, 0.2, 0.4])
    >>> M.tolist(), below.tolist()
    ([[nan, 2.0, nan]], [[True, False, False]])
    """
    grid = np.asarray(grid, float)
    M = np.full((len(curves), grid.size), np.nan)
    below = np.zeros(M.shape, bool)
    for k, (xs, a) in enumerate(curves):                 # a loop over bubbles, not points
        if xs.size >= 2:
            inside = (grid >= xs[0] - eps) & (grid <= xs[-1] + eps)
            M[k, inside] = np.interp(grid[inside], xs, a)
        below[k] = grid < xs[0] - eps
    return M, below


def population_median_curve(measured, *, step=0.0025, min_coverage=0.9):
    """The population's median area curve along the chord, the target of the population fit.

    Each bubble's curve (its rows in frame order, positions made non-decreasing) is interpolated
    linearly on a common x/c grid within its own observed range. Before its first detection a
    bubble is *below the detection limit*: it enters the median with the lowest rank (area 0)
    instead of being dropped, because dropping it would leave only the bubbles that were
    detected early, the large ones, and bias the median up. After its last point (its first
    collapse with ``fit_range: to_collapse``, or the end of its track) it is absent. A grid point
    is kept when (1) at least ``min_coverage`` of the bubbles are accounted for there (seen or
    below detection) and (2) more than half of those were seen, so the median is an observed
    area and not the placeholder of the undetected ones.

    Parameters
    ----------
    measured : DataFrame
        Columns ``bubble``, ``x_c`` [-], ``area_mm2`` [mm2]; rows of a bubble in frame order.
    step : float, optional
        Grid step [-] (chord fraction).
    min_coverage : float, optional
        Smallest share of the bubbles accounted for at a kept grid point [-].

    Returns
    -------
    DataFrame
        ``x_c, area_mm2`` (the median [mm2]), ``n_seen, n_below, n_absent`` (bubble counts).
    """
    if not isinstance(measured, pd.DataFrame) or not {"bubble", "x_c", "area_mm2"} <= set(measured.columns):
        raise InputError("population_median_curve: measured must be a DataFrame with columns "
                         "bubble, x_c, area_mm2")
    if not (step > 0 and 0 < min_coverage <= 1):
        raise InputError(f"population_median_curve: step={step!r} must be > 0 and "
                         f"min_coverage={min_coverage!r} in (0, 1]")
    m = measured[["bubble", "x_c", "area_mm2"]].dropna()
    curves = [c for c in bubble_curves(m) if c[0].size >= 2]
    cols = ["x_c", "area_mm2", "n_seen", "n_below", "n_absent"]
    if not curves:
        return pd.DataFrame(columns=cols)
    lo = min(c[0][0] for c in curves)
    hi = max(c[0][-1] for c in curves)
    grid = np.arange(np.floor(lo / step) * step, hi + 1e-9 * step, step)
    nb = len(curves)
    M, below = curves_on_grid(curves, grid, eps=1e-9 * step)   # ends count inside
    seen = np.isfinite(M)
    M[below] = 0.0                                       # lowest rank: not yet detected
    n_seen, n_below = seen.sum(0), below.sum(0)
    n_acc = n_seen + n_below
    ok = (n_acc >= min_coverage * nb) & (n_seen > 0.5 * n_acc)
    med = np.full(grid.size, np.nan)
    if ok.any():
        med[ok] = np.nanmedian(M[:, ok], axis=0)
    return pd.DataFrame({"x_c": grid[ok], "area_mm2": med[ok], "n_seen": n_seen[ok],
                         "n_below": n_below[ok], "n_absent": (nb - n_acc)[ok]})


def fit_R0(measured, *, per_bubble=False, objective="median_curve", bounds=(0.02e-3, 2.0e-3),
           sigma, xatol=1e-3, step=0.0025, min_coverage=0.9, **model):
    """Fit the nucleus radius R0 to measured area-vs-x/c curves.

    Objectives (``objective``)
    --------------------------
    ``median_curve`` (default)
        One model curve against the population's **median** area curve
        (:func:`population_median_curve`: each bubble interpolated on a common x/c grid within
        its own observed range, median per grid point), with absolute residuals [mm2]:
        ``J = RMS_g (A_model(x_g; R0) - median_b A_b(x_g))``. Why it recovers the population's
        median R0: where the model area A(x; R0) is monotone in R0 (the growth, the maximum and
        the shrinking before the first collapse: a larger nucleus cavitates earlier and grows
        larger), the median commutes with the monotone map, so
        ``median_b A(x; R0_b) = A(x; median_b R0_b)`` at every x and the median curve *is* the
        model curve of the median nucleus; measurement noise and the late detection of small
        bubbles do not move a median (the undetected ones keep their lowest rank). Pass the
        points before each bubble's first collapse (``fit_range: to_collapse``): after it,
        rebounds break the monotonicity. This is what the paper's single curve against the
        population in absolute mm2 (Fig. 13(a), one R0 "for all bubbles", 0.3 mm) implies;
        the paper does not state its objective.
    ``relative_points`` (the former objective, kept for comparison)
        For each measured point i of bubble b, ``(A_model(x_i; R0) - A_i) / max_b(A)``; J = RMS
        over all points. It is biased low for a population with a spread of sizes: one curve
        against bubbles of different sizes, each residual scaled by that bubble's own maximum,
        makes the large *relative* over-prediction of the small bubbles cost more than the
        under-prediction of the large ones (about -8 % to -15 % in R0 on model-made populations
        with a log-normal spread of 0.2-0.3, -29 % on the ci twin, whose bubbles also meet a
        spread of cavitation numbers; see tests/test_rp.py).

    With ``per_bubble`` each bubble is fitted on its own points; both objectives then have the
    same minimiser (the median of one curve is the curve; the normalisation is a constant
    factor) and differ only in the unit of ``rms``. Minimised over ln R0 within ``bounds`` by
    bounded Brent (population) or by a golden-section search run for all bubbles at once (per
    bubble; each iteration is one vectorised population solve).

    Parameters
    ----------
    measured : DataFrame
        Columns ``bubble``, ``x_c`` [-], ``area_mm2`` [mm2]; rows of a bubble in frame order.
    per_bubble : bool, optional
        One R0 per bubble instead of one for the population.
    objective : {'median_curve', 'relative_points'}, optional
        See above.
    bounds : tuple of float, optional
        Search interval for R0 [m].
    sigma : float
        Cavitation number of the model [-].
    xatol : float, optional
        Tolerance on ln R0 [-].
    step, min_coverage : float, optional
        Grid step [-] and coverage of the median curve (:func:`population_median_curve`).
    **model
        Passed to :func:`travelling_population` (velocity, cp, chord, x0_c, speed, fluid, ...).

    Returns
    -------
    dict or DataFrame
        Population: ``{'R0_m', 'rms', 'rms_unit', 'rms_rel', 'objective', 'n_points',
        'n_bubbles', 'n_grid', 'x_range', 'target'}`` (``rms`` in ``rms_unit``: mm2 for
        ``median_curve``, share of each bubble's maximum for ``relative_points``; ``rms_rel``: as
        a share of the target's maximum area; ``n_grid``, ``x_range``, ``target``: the median
        curve's grid points, span and table (:func:`population_median_curve`), None for
        ``relative_points``). Per bubble: a DataFrame ``bubble, R0_m, rms, rms_rel``.

    Examples
    --------
    Three model bubbles of 0.25, 0.30 and 0.35 mm on a foil with a suction peak of Cp = -0.5:
    the population fit returns the median nucleus, the per-bubble fit each one.

    >>> import numpy as np
    >>> kw = dict(velocity=8.0, cp=lambda x: -0.5 * np.sin(np.pi * np.clip(x, 0, 1)) ** 0.5,
    ...           chord=0.2)
    >>> R0 = np.array([0.25e-3, 0.30e-3, 0.35e-3])
    >>> curves = travelling_population(R0, sigma=0.45, x_end_c=0.5, **kw).table
    >>> fit = fit_R0(curves, sigma=0.45, bounds=(0.1e-3, 1e-3), **kw)
    >>> round(fit["R0_m"] * 1e3, 3), fit["rms_unit"]
    (0.3, 'mm2')
    >>> per = fit_R0(curves, per_bubble=True, sigma=0.45, bounds=(0.1e-3, 1e-3), **kw)
    >>> np.round(per["R0_m"].to_numpy() * 1e3, 2).tolist()
    [0.25, 0.3, 0.35]
    """
    from scipy.optimize import minimize_scalar

    if not isinstance(measured, pd.DataFrame) or not {"bubble", "x_c", "area_mm2"} <= set(measured.columns):
        raise InputError("fit_R0: measured must be a DataFrame with columns bubble, x_c, area_mm2")
    if objective not in FIT_OBJECTIVES:
        raise InputError(f"fit_R0: objective={objective!r}; use one of {list(FIT_OBJECTIVES)} "
                         "(params `rp.fit_objective`)")
    m = measured[["bubble", "x_c", "area_mm2"]].dropna()
    if m.empty:
        raise InputError("fit_R0: no measured points")
    lo, hi = _check_R0(np.asarray(bounds, float), "fit_R0 bounds")
    if not lo < hi:
        raise InputError("fit_R0: bounds must be (low, high) with low < high [m]")
    ids, bidx = np.unique(m["bubble"].to_numpy(), return_inverse=True)
    x = m["x_c"].to_numpy(float)
    a = m["area_mm2"].to_numpy(float)
    amax = pd.Series(a).groupby(bidx).transform("max").to_numpy()
    if np.any(amax <= 0):
        raise InputError("fit_R0: every bubble needs a positive measured area")
    kw = dict(model, sigma=sigma)
    kw.setdefault("x_end_c", float(min(1.0, x.max() + 1e-3)))
    bnd = (np.log(lo), np.log(hi))

    if not per_bubble and objective == "median_curve":
        med = population_median_curve(m, step=step, min_coverage=min_coverage)
        if len(med) < 3:
            raise InputError(f"fit_R0: the population's median curve has {len(med)} grid points "
                             f"(need >= 3) with min_coverage={min_coverage:g}: the bubbles' "
                             "observed ranges hardly overlap; lower min_coverage, use more "
                             "bubbles, or objective='relative_points'")
        xg, ag = med["x_c"].to_numpy(), med["area_mm2"].to_numpy()
        one = np.zeros(xg.size, np.int64)                   # every grid point: one nucleus

        def J(lnr):
            return float(np.sqrt(np.mean((_model_areas(np.array([np.exp(lnr)]), one, xg, kw)
                                          - ag) ** 2)))
        res = minimize_scalar(J, bounds=bnd, method="bounded", options={"xatol": xatol})
        return {"R0_m": float(np.exp(res.x)), "rms": float(res.fun), "rms_unit": "mm2",
                "rms_rel": float(res.fun / ag.max()), "objective": objective,
                "n_points": int(a.size), "n_bubbles": int(ids.size), "n_grid": int(xg.size),
                "x_range": [float(xg[0]), float(xg[-1])], "target": med}

    if not per_bubble:
        def J(lnr):
            mod = _model_areas(np.array([np.exp(lnr)]), np.zeros_like(bidx), x, kw)
            return float(np.sqrt(np.mean(((mod - a) / amax) ** 2)))
        res = minimize_scalar(J, bounds=bnd, method="bounded", options={"xatol": xatol})
        return {"R0_m": float(np.exp(res.x)), "rms": float(res.fun),
                "rms_unit": "share of each bubble's max area", "rms_rel": float(res.fun),
                "objective": objective, "n_points": int(a.size), "n_bubbles": int(ids.size),
                "n_grid": None, "x_range": None, "target": None}

    nb = ids.size
    cnt = np.bincount(bidx, None, nb)
    bmax = np.empty(nb)
    bmax[bidx] = amax                                         # [mm2], one per bubble

    def Jv(lnr):            # RMS relative to each bubble's maximum (same minimiser as absolute)
        mod = _model_areas(np.exp(lnr), bidx, x, kw)
        return np.sqrt(np.bincount(bidx, ((mod - a) / amax) ** 2, nb) / cnt)

    g = (np.sqrt(5) - 1) / 2
    A = np.full(nb, bnd[0])
    B = np.full(nb, bnd[1])
    c1, c2 = B - g * (B - A), A + g * (B - A)
    f1, f2 = Jv(c1), Jv(c2)
    while np.max(B - A) > xatol:
        left = f1 <= f2
        B = np.where(left, c2, B)
        A = np.where(left, A, c1)
        nc1 = np.where(left, B - g * (B - A), c2)
        nc2 = np.where(left, c1, A + g * (B - A))
        newpt = np.where(left, nc1, nc2)
        fn = Jv(newpt)
        f1, f2 = np.where(left, fn, f2), np.where(left, f1, fn)
        c1, c2 = nc1, nc2
    best = 0.5 * (A + B)
    rel = Jv(best)
    rms = rel * bmax if objective == "median_curve" else rel
    return pd.DataFrame({"bubble": ids, "R0_m": np.exp(best), "rms": rms, "rms_rel": rel})
