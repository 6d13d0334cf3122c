"""The twin's bubble physics: richer than the Rayleigh–Plesset model that notebook 06 fits.

The twin must not make its data with the model under test (:mod:`cavilib.rp`, paper Eqs. 6-7),
otherwise the fit of notebook 06 holds by construction. Its bubbles differ from that model in
every respect the literature names, each one a *model-form* error for notebook 06:

* **Liquid compressibility** — the Keller–Miksis equation (Keller & Miksis 1980, J. Acoust.
  Soc. Am. 68, 628), with the sound speed of water ``Fluid.sound_speed`` (1482 m/s)::

      (1+b) (1 - R'/c) R R'' + 3/2 (1 - R'/(3c)) R'**2 + 2 b R'**2
          = (1 + R'/c) (p_L - p_inf) / rho + R/(rho c) dp_L/dt + U_slip**2 / 4

  with the liquid pressure at the wall ``p_L = p_v + p_g - 2 S/R - 4 rho nu R'/R``. The part of
  ``dp_L/dt`` that holds R'' (the viscous term) is moved to the left-hand side.
* **Thermal behaviour of the gas** — not the isothermal gas of Eq. 7: the gas pressure is a state
  variable, ``dp_g/dt = -3 kappa p_g R'/R``, with an effective polytropic exponent that moves
  from isothermal (1) to adiabatic (gamma = 1.4) with the thermal Péclet number of the wall
  motion, ``Pe = R |R'| / D_g``: ``kappa = 1 + (gamma - 1) Pe / (Pe + PE_MID)`` (cf. Prosperetti
  1977, J. Fluid Mech. 222, 587's effective polytropic exponent and thermal damping; Brennen 1995,
  *Cavitation and Bubble Dynamics*, §2.7-2.8 and §4.4). A slow growth is isothermal, a fast
  collapse adiabatic: the compression costs more work than the expansion returned, which damps
  the rebounds (thermal damping). A small thermal viscosity from Prosperetti's linear theory
  (:func:`prosperetti_thermal`) at the nucleus's natural frequency is added to the liquid's.
* **A wall-attached bubble** — the first-order image-bubble correction of a wall at a standoff
  ``h = WALL_STANDOFF * R`` from the bubble's centre: the image at distance 2h adds
  ``b (R R'' + 2 R'**2)`` with ``b = R / (2h)`` (Plesset & Chapman 1971, J. Fluid Mech. 47, 283
  computed the slower, asymmetric collapse near a wall; Brennen 1995 §5.2). The collapse of a
  wall bubble is slower than the free bubble's (:func:`wall_collapse_time`, closed form).
* **Slip against the local flow** — a wall bubble in the boundary layer travels slower than the
  inviscid surface speed: ``u_b = f (1 - SLIP) u_e(x)`` with the bubble's own factor f; the slip
  velocity adds its translational pressure ``U_slip**2 / 4`` (Brennen 1995 §3.x, the
  Rayleigh–Plesset equation of a translating bubble).
* **Non-spherical collapse, cloudy rebound** — (not in this module's ODE, in the footprints of
  :mod:`cavilib.synth.bubbles`): the collapsing bubble elongates spanwise and twists; its
  rebound is a cloud of fragments (Franc & Michel 2004, *Fundamentals of Cavitation*, ch. 6-7)
  whose footprint is larger than the sphere's of the same vapour volume; and the cloud
  disintegrates after its rebound, so each bubble has at most one rebound.

The ODEs of many bubbles are integrated at once with an explicit Dormand–Prince 5(4) pair, each
bubble with its own step size, in the state ``(ln R/R0, R'/U, ln p_g/p_G0, x/c)`` against the
time ``t/T0`` (``T0 = R0 sqrt(rho/q)``, ``U = R0/T0``). Nothing here calls :mod:`cavilib.rp`.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import InputError, PhysicsError
from ..fluid import Fluid

__all__ = ["GAMMA_GAS", "D_GAS", "PE_MID", "WALL_STANDOFF", "SLIP", "prosperetti_thermal",
           "wall_collapse_time", "solve_bubble", "travelling_lives", "life_events"]

GAMMA_GAS = 1.4          # ratio of specific heats of air [-]
D_GAS = 2.0e-5           # thermal diffusivity of air near 1 bar [m2/s] (scales with 1/p)
PE_MID = 5.0             # Péclet number of the isothermal -> adiabatic transition [-]
WALL_STANDOFF = 1.5      # centre height / radius of a wall-attached bubble [-] (1: a sphere touching)
SLIP = 0.05              # share of the local surface speed a wall bubble lags behind [-]
_COLLAPSE_DROP = np.log(2.5)   # a minimum is a collapse when R fell below R_max / 2.5


def prosperetti_thermal(R0, p_g0, *, fluid=Fluid(), gamma=GAMMA_GAS, d_gas=D_GAS, n_iter=3):
    """Effective polytropic exponent and thermal damping of a gas nucleus (Prosperetti 1977).

    Linear theory of a gas bubble oscillating at its natural frequency omega with the thermal
    diffusivity D of its gas: ``Phi = 3 gamma / (1 - 3 (gamma-1) i chi ((i/chi)**0.5
    coth((i/chi)**0.5) - 1))`` with ``chi = D / (omega R0**2)``; ``kappa = Re(Phi)/3`` (1 for an
    isothermal, gamma for an adiabatic bubble) and the thermal viscosity
    ``mu_th = p_g0 Im(Phi) / (4 omega)`` (Brennen 1995 §4.4). omega and kappa are found together by
    a few fixed-point iterations from the adiabatic value.

    Parameters
    ----------
    R0 : array_like
        Nucleus radii [m].
    p_g0 : array_like
        Gas pressure in the nucleus [Pa].
    fluid : Fluid, optional
    gamma : float, optional
        Ratio of specific heats [-].
    d_gas : float, optional
        Thermal diffusivity of the gas [m2/s].

    Returns
    -------
    kappa : ndarray
        Effective polytropic exponent [-].
    nu_th : ndarray
        Thermal damping as a kinematic viscosity ``mu_th / rho`` [m2/s].
    omega : ndarray
        Natural angular frequency [rad/s].
    """
    R0 = np.asarray(R0, float)
    pg = np.asarray(p_g0, float)
    kappa = np.full(np.broadcast(R0, pg).shape, float(gamma))
    S, rho = fluid.surface_tension, fluid.rho
    for _ in range(n_iter):
        w2 = (3 * kappa * pg - 2 * S / R0) / (rho * R0**2)
        omega = np.sqrt(np.maximum(w2, 1e-30))
        chi = d_gas / (omega * R0**2)
        z = np.sqrt(1j / chi)
        zc = np.where(np.abs(z) > 30, z, z / np.tanh(np.where(np.abs(z) > 30, 1.0, z)))
        phi = 3 * gamma / (1 - 3 * (gamma - 1) * 1j * chi * (zc - 1))
        kappa = phi.real / 3
    nu_th = pg * phi.imag / (4 * omega) / rho
    return kappa, np.maximum(nu_th, 0.0), omega


def wall_collapse_time(R0, delta_p, *, rho=998.2, standoff=WALL_STANDOFF):
    """Collapse time of an empty cavity with the image-bubble wall correction (incompressible).

    With ``b = 1/(2 standoff)`` the equation ``(1+b) R R'' + (3/2 + 2b) R'**2 = -delta_p/rho`` has
    the first integral ``R'**2 = delta_p/(rho (3/2 + 2b)) ((R0/R)**k - 1)``, ``k = (3 + 4b)/(1+b)``,
    so ``t_c = R0 sqrt(rho (3/2 + 2b)/delta_p) int_0^1 dr / sqrt(r**-k - 1)``; b = 0 (no wall,
    ``standoff = inf``) gives Rayleigh's 0.914681 R0 sqrt(rho/delta_p).

    Parameters
    ----------
    R0 : float
        Initial radius [m].
    delta_p : float
        p_inf - p_B [Pa] (> 0).
    rho : float, optional
        Density [kg/m3].
    standoff : float, optional
        Centre height over radius [-] (``np.inf``: a free bubble).

    Returns
    -------
    float
        Collapse time [s].
    """
    from scipy.special import beta as beta_fn

    if not (delta_p > 0 and R0 > 0 and standoff > 0):
        raise PhysicsError("wall_collapse_time: R0, delta_p and standoff must be > 0")
    b = 0.0 if not np.isfinite(standoff) else 0.5 / standoff
    k = (3 + 4 * b) / (1 + b)
    # int_0^1 r**(k/2) / sqrt(1 - r**k) dr = B((k+2)/(2k), 1/2) / k
    integral = beta_fn((k + 2) / (2 * k), 0.5) / k
    return float(R0 * np.sqrt(rho * (1.5 + 2 * b) / delta_p) * integral)


# ----------------------------------------------------------------------------------------------
# vectorised explicit Dormand–Prince 5(4) with one step size per system
_DP_C = np.array([0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0])
_DP_A = (
    (),
    (0.2,),
    (3.0 / 40.0, 9.0 / 40.0),
    (44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0),
    (19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0),
    (9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0),
    (35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0),
)
_DP_B = np.array([35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0,
                  11.0 / 84.0, 0.0])
_DP_BS = np.array([5179.0 / 57600.0, 0.0, 7571.0 / 16695.0, 393.0 / 640.0,
                   -92097.0 / 339200.0, 187.0 / 2100.0, 1.0 / 40.0])


def _integrate(rhs, y0, t_end, *, rtol, atol, h_max, on_step=None, max_steps=400_000):
    """Integrate dy/dt = rhs(t, y, cols) for the columns of y0 (shape (m, n)), each adaptively.

    ``on_step(t, y, cols) -> bool array`` may end systems early (after an accepted step).
    Returns the accepted history as flat arrays ``(system, t, y)`` sorted by system then time.
    """
    m, n = y0.shape
    y = y0.astype(float).copy()
    t = np.zeros(n)
    t_end = np.broadcast_to(np.asarray(t_end, float), (n,))
    h_max = np.broadcast_to(np.asarray(h_max, float), (n,))
    h = np.minimum(np.full(n, 1e-3), h_max)
    alive = np.ones(n, bool)
    k1 = rhs(t, y, np.arange(n))
    out_b, out_t, out_y = [np.arange(n)], [t.copy()], [y.copy()]
    n_it = 0
    while alive.any():
        n_it += 1
        if n_it > max_steps:
            raise PhysicsError(f"bubble_physics: more than {max_steps} integration steps; the "
                               "bubble's pressure history is probably non-physical")
        cols = np.flatnonzero(alive)
        yc, tc = y[:, cols], t[cols]
        hc = np.minimum(np.minimum(h[cols], h_max[cols]), t_end[cols] - tc)
        ks = [k1[:, cols]]
        for i in range(1, 7):
            yi = yc + hc * sum(a * k for a, k in zip(_DP_A[i], ks) if a)
            ks.append(rhs(tc + _DP_C[i] * hc, yi, cols))
        y5 = yc + hc * sum(b * k for b, k in zip(_DP_B, ks) if b)
        err = hc * sum((b5 - b4) * k for b5, b4, k in zip(_DP_B, _DP_BS, ks) if b5 != b4)
        sc = atol + rtol * np.maximum(np.abs(yc), np.abs(y5))
        e = np.sqrt(np.mean((err / sc) ** 2, axis=0))
        e = np.where(np.isfinite(e) & np.isfinite(y5).all(axis=0), e, np.inf)
        ok = e <= 1.0
        grow = np.clip(0.9 * np.maximum(e, 1e-12) ** -0.2, 0.2, 5.0)
        h[cols] = hc * np.where(ok, grow, np.minimum(grow, 0.5))
        if np.any(h[cols] <= 1e-13 * np.maximum(1.0, np.abs(tc))):
            raise PhysicsError("bubble_physics: step size underflow (violent collapse without "
                               "gas? give the nucleus some gas)")
        acc = cols[ok]
        if acc.size:
            y[:, acc] = y5[:, ok]
            t[acc] = tc[ok] + hc[ok]
            k1[:, acc] = ks[6][:, ok]
            out_b.append(acc)
            out_t.append(t[acc].copy())
            out_y.append(y[:, acc].copy())
            done = t[acc] >= t_end[acc] * (1 - 1e-12)
            if on_step is not None:
                done |= on_step(t[acc], y[:, acc], acc)
            alive[acc[done]] = False
    b = np.concatenate(out_b)
    tt = np.concatenate(out_t)
    yy = np.concatenate(out_y, axis=1)
    order = np.lexsort((tt, b))
    return b[order], tt[order], yy[:, order]


def _km_accel(R, Rd, pg, p_inf, dpinf_dt, *, rho, S, pv, nu, c, b, kappa, u_slip):
    """R'' of the Keller–Miksis equation with the wall and slip terms (SI, vectorised)."""
    pL = pv + pg - 2 * S / R - 4 * rho * nu * Rd / R
    dpL = -3 * kappa * pg * Rd / R + 2 * S * Rd / R**2 + 4 * rho * nu * Rd**2 / R**2
    lhs = (1 + b) * (1 - Rd / c) * R + 4 * nu / c
    rhs = ((1 + Rd / c) * (pL - p_inf) / rho + R / (rho * c) * (dpL - dpinf_dt)
           - 1.5 * (1 - Rd / (3 * c)) * Rd**2 - 2 * b * Rd**2 + 0.25 * u_slip**2)
    return rhs / lhs


def _kappa(R, Rd, pg, kappa_mode, d_gas, gamma):
    if kappa_mode is not None:
        return np.broadcast_to(np.asarray(kappa_mode, float), np.shape(R))
    pe = R * np.abs(Rd) / (d_gas * 1e5 / np.maximum(pg, 1.0))     # D_g scales with 1/p
    return 1.0 + (gamma - 1.0) * pe / (pe + PE_MID)


def _check_common(R0, fluid):
    R0 = np.atleast_1d(np.asarray(R0, float)).ravel()
    if R0.size == 0 or not np.all(np.isfinite(R0)) or np.any(R0 <= 0):
        raise PhysicsError("bubble_physics: R0 must be finite and > 0 [m] (e.g. 0.3e-3)")
    if not isinstance(fluid, Fluid):
        raise InputError("bubble_physics: fluid must be a cavilib.fluid.Fluid")
    return R0


def solve_bubble(R0, p_inf, t_end, *, fluid=Fluid(), gas=True, polytropic=None, thermal=True,
                 standoff=np.inf, sound_speed=None, rtol=1e-8, atol=1e-10, r_stop=1e-3,
                 max_step=None, n_out=None):
    """One bubble at rest in a liquid with a far-field pressure history (Keller–Miksis).

    Parameters
    ----------
    R0 : float
        Initial (equilibrium) radius [m].
    p_inf : callable
        ``p_inf(t) -> Pa`` far-field pressure (vectorised over t [s]); ``p_inf(0)`` sets the gas
        content ``p_g0 = p_inf(0) - p_v + 2 S/R0``.
    t_end : float
        End time [s].
    fluid : Fluid, optional
    gas : bool, optional
        With gas; ``gas=False`` is an empty cavity (stops when R/R0 reaches ``r_stop``).
    polytropic : float, optional
        A fixed polytropic exponent; default: the Péclet-dependent one (see module docstring).
    thermal : bool, optional
        Add Prosperetti's thermal damping viscosity.
    standoff : float, optional
        Wall standoff h/R [-]; ``np.inf``: a free bubble.
    sound_speed : float, optional
        Overrides ``fluid.sound_speed`` [m/s] (``np.inf``: incompressible Rayleigh–Plesset).
    rtol, atol : float, optional
        Integrator tolerances (on ``ln R/R0`` and ``R'/U``).
    r_stop : float, optional
        Empty cavity: stop at R/R0 = r_stop [-].
    max_step : float, optional
        Largest time step [s].
    n_out : int, optional
        Resample on ``n_out`` equal time steps (linear); default: the accepted steps.

    Returns
    -------
    DataFrame
        ``t_s, R_m, Rdot_m_s, p_gas_pa`` [s, m, m/s, Pa].
    """
    R0 = float(_check_common(R0, fluid)[0])
    if not callable(p_inf):
        raise InputError("solve_bubble: p_inf must be a callable p_inf(t [s]) -> [Pa]")
    if not (np.isfinite(t_end) and t_end > 0):
        raise InputError(f"solve_bubble: t_end={t_end!r} must be > 0 [s]")
    rho, S, pv = fluid.rho, fluid.surface_tension, fluid.p_vapour
    c = float(fluid.sound_speed if sound_speed is None else sound_speed)
    p0 = float(p_inf(0.0))
    pg0 = p0 - pv + 2 * S / R0 if gas else 0.0
    if gas and pg0 <= 0:
        raise PhysicsError(f"solve_bubble: p_g0 = {pg0:.4g} Pa <= 0: no equilibrium nucleus")
    P = max(abs(p0 - pv), 1.0)
    T0 = R0 * np.sqrt(rho / P)
    U = R0 / T0
    nu = fluid.nu
    if gas and thermal and polytropic is None:
        nu = nu + float(prosperetti_thermal(R0, pg0, fluid=fluid)[1])
    b = 0.0 if not np.isfinite(standoff) else 0.5 / float(standoff)
    eps = 1e-6 * T0

    def rhs(t, y, cols):
        s, w, lp = y
        R = R0 * np.exp(np.minimum(s, 50.0))
        Rd = w * U
        ts = t * T0
        pinf = np.asarray(p_inf(ts), float)
        dpinf = (np.asarray(p_inf(ts + eps), float) - np.asarray(p_inf(np.maximum(ts - eps, 0.0)),
                                                                   float)) / (ts + eps - np.maximum(ts - eps, 0.0))
        pg = pg0 * np.exp(lp) if gas else np.zeros_like(R)
        kap = _kappa(R, Rd, pg, polytropic if gas else 1.0, D_GAS, GAMMA_GAS)
        acc = _km_accel(R, Rd, pg, pinf, dpinf, rho=rho, S=S, pv=pv, nu=nu, c=c, b=b,
                        kappa=kap, u_slip=0.0)
        return np.stack([Rd / R * T0, acc * T0 / U, -3 * kap * Rd / R * T0])

    s_stop = np.log(r_stop)

    def on_step(t, y, cols):
        return (y[0] <= s_stop) if not gas else np.zeros(t.size, bool)

    y0 = np.zeros((3, 1))
    h_max = np.inf if max_step is None else float(max_step) / T0
    _, tt, yy = _integrate(rhs, y0, t_end / T0, rtol=rtol, atol=atol, h_max=h_max,
                           on_step=on_step)
    t_s = tt * T0
    R = R0 * np.exp(yy[0])
    Rd = yy[1] * U
    pgas = pg0 * np.exp(yy[2]) if gas else np.zeros_like(R)
    if not gas and yy[0, -1] <= s_stop and yy[0].size > 1:       # the crossing of r_stop
        f = (s_stop - yy[0, -2]) / (yy[0, -1] - yy[0, -2])
        t_s[-1] = t_s[-2] + f * (t_s[-1] - t_s[-2])
        R[-1] = R0 * r_stop
    if n_out is not None:
        te = np.linspace(0.0, t_s[-1], int(n_out))
        R, Rd, pgas = (np.interp(te, t_s, v) for v in (R, Rd, pgas))
        t_s = te
    return pd.DataFrame({"t_s": t_s, "R_m": R, "Rdot_m_s": Rd, "p_gas_pa": pgas})


def travelling_lives(R0, *, sigma, velocity, cp, chord=0.2, x0_c=0.0, x_end_c=0.62,
                     speed_factor=1.0, fluid=Fluid(), slip=SLIP, standoff=WALL_STANDOFF,
                     polytropic=None, thermal=True, sound_speed=None, one_rebound=True,
                     min_speed_ratio=0.05, dt_max_s=None, rtol=1e-6, atol=1e-8):
    """Keller–Miksis wall bubbles convected over the foil, all integrated at once.

    The far-field pressure at the bubble's position is ``p_v + q (sigma + Cp(x))`` with
    ``q = rho V**2 / 2``; the bubble travels at ``speed_factor (1 - slip) u_e(x)`` with the
    inviscid surface speed ``u_e = V sqrt(1 - Cp)`` (at least ``min_speed_ratio V``). The nucleus
    is in equilibrium at ``x0_c``.

    Parameters
    ----------
    R0 : array_like
        Nucleus radii [m], shape (n,).
    sigma : float or array_like
        Cavitation number(s) [-] (one per bubble allowed: local fluctuations).
    velocity : float
        Free-stream speed V [m/s].
    cp : callable
        ``cp(x_c) -> Cp`` vectorised [-].
    chord : float, optional
        Chord [m].
    x0_c, x_end_c : float, optional
        Start and end positions [-].
    speed_factor : float or array_like, optional
        Per-bubble factor on the convection speed [-].
    fluid : Fluid, optional
    slip, standoff, polytropic, thermal, sound_speed : optional
        Model switches (see the module docstring; ``slip=0, standoff=np.inf, polytropic=1,
        thermal=False, sound_speed=np.inf`` is the incompressible Rayleigh–Plesset bubble of
        Eqs. 6-7).
    one_rebound : bool, optional
        End each bubble at the collapse that ends its first rebound (the cloud disintegrates).
    dt_max_s : float, optional
        Largest time step [s] (e.g. half the frame period so that the path is resolved).
    rtol, atol : float, optional
        Integrator tolerances.

    Returns
    -------
    DataFrame
        Accepted steps: ``bubble, t_s, x_c, R_m, Rdot_m_s, p_gas_pa`` (sorted by bubble, time).
    """
    R0 = _check_common(R0, fluid)
    n = R0.size
    sig = np.broadcast_to(np.asarray(sigma, float), (n,)).astype(float)
    fs = np.broadcast_to(np.asarray(speed_factor, float), (n,)).astype(float)
    if not (np.all(np.isfinite(sig)) and np.all(fs > 0)):
        raise PhysicsError("travelling_lives: sigma must be finite and speed_factor > 0")
    if not (velocity > 0 and chord > 0 and 0 <= x0_c < x_end_c):
        raise InputError("travelling_lives: need velocity > 0 [m/s], chord > 0 [m] and "
                         "0 <= x0_c < x_end_c")
    if not callable(cp):
        raise InputError("travelling_lives: cp must be a callable cp(x_c)")
    rho, S, pv = fluid.rho, fluid.surface_tension, fluid.p_vapour
    c = float(fluid.sound_speed if sound_speed is None else sound_speed)
    q = 0.5 * rho * velocity**2
    cp0 = np.asarray(cp(np.full(n, x0_c)), float)
    pg0 = q * (sig + cp0) + 2 * S / R0
    if np.any(pg0 <= 0):
        raise PhysicsError("travelling_lives: sigma + Cp(x0_c) leaves no equilibrium nucleus "
                           "(p_g0 <= 0); raise sigma or start upstream")
    T0 = R0 * np.sqrt(rho / q)
    U = R0 / T0
    nu = np.full(n, fluid.nu)
    if thermal and polytropic is None:
        nu = nu + prosperetti_thermal(R0, pg0, fluid=fluid)[1]
    b = 0.0 if not np.isfinite(standoff) else 0.5 / float(standoff)
    kmode = polytropic
    # generous end time: the slowest bubble over the whole path at the minimum speed
    t_end = (x_end_c - x0_c) * chord / (min_speed_ratio * velocity * fs.min() * (1 - slip)) / T0
    h_max = np.inf if dt_max_s is None else float(dt_max_s) / T0

    # Cp and dCp/dx tabulated once on a fine grid clustered at the leading edge
    xt = 0.5 * (1 - np.cos(np.linspace(0.0, np.pi, 4001))) * max(1.0, x_end_c + 0.05)
    ct = np.asarray(cp(xt), float)
    dct = np.gradient(ct, xt)

    def rhs(t, y, cols):
        s, w, lp, x = y
        R = R0[cols] * np.exp(np.minimum(s, 50.0))
        Rd = w * U[cols]
        cpx = np.interp(x, xt, ct)
        ue = velocity * np.sqrt(np.maximum(1.0 - cpx, min_speed_ratio**2))
        ub = fs[cols] * (1.0 - slip) * ue
        dx = ub / chord                                           # [1/s]
        dcp = np.interp(x, xt, dct)
        pinf = pv + q * (sig[cols] + cpx)
        dpinf = q * dcp * dx
        pg = pg0[cols] * np.exp(lp)
        kap = _kappa(R, Rd, pg, kmode, D_GAS, GAMMA_GAS)
        acc = _km_accel(R, Rd, pg, pinf, dpinf, rho=rho, S=S, pv=pv, nu=nu[cols], c=c, b=b,
                        kappa=kap, u_slip=slip * ue)
        T = T0[cols]
        return np.stack([Rd / R * T, acc * T / U[cols], -3 * kap * Rd / R * T, dx * T])

    smax = np.zeros(n)
    wprev = np.zeros(n)
    phase = np.zeros(n, np.int64)            # 0 growth, 1 collapsed, 2 rebound peaked, 3 done

    def on_step(t, y, cols):
        s, w = y[0], y[1]
        smax[cols] = np.maximum(smax[cols], s)
        wp = wprev[cols]
        to_min = (wp < 0) & (w >= 0)
        to_max = (wp > 0) & (w <= 0)
        ph = phase[cols]
        ph = np.where((ph == 0) & to_min & (s < smax[cols] - _COLLAPSE_DROP), 1, ph)
        ph = np.where((ph == 1) & to_max, 2, ph)
        ph = np.where((ph == 2) & to_min, 3, ph)
        phase[cols] = ph
        wprev[cols] = w
        done = y[3] >= x_end_c
        if one_rebound:
            done |= ph >= 3
        return done

    y0 = np.zeros((4, n))
    y0[3] = x0_c
    bb, tt, yy = _integrate(rhs, y0, t_end, rtol=rtol, atol=atol, h_max=h_max, on_step=on_step)
    Rm = R0[bb] * np.exp(yy[0])
    return pd.DataFrame({"bubble": bb, "t_s": tt * T0[bb], "x_c": yy[3], "R_m": Rm,
                         "Rdot_m_s": yy[1] * U[bb], "p_gas_pa": pg0[bb] * np.exp(yy[2])})


def life_events(table):
    """Maximum, first collapse, rebound and its end per bubble of :func:`travelling_lives`.

    A minimum is the first collapse when the radius fell below ``R_max / 2.5`` there; the rebound
    is the next maximum, its end the next minimum.

    Parameters
    ----------
    table : DataFrame
        ``bubble, t_s, x_c, R_m, Rdot_m_s`` sorted by bubble and time.

    Returns
    -------
    DataFrame
        One row per bubble: ``bubble, t_max_s, x_max_c, R_max_m, t_collapse_s, x_collapse_c,
        R_collapse_m, t_rebound_s, x_rebound_c, R_rebound_m, t_end_rebound_s, n_rebounds`` (NaN
        where an event did not happen; n_rebounds is 0 or 1).
    """
    rows = []
    bcol = table["bubble"].to_numpy()
    cols = [table[k].to_numpy() for k in ("t_s", "x_c", "R_m", "Rdot_m_s")]
    ids, starts = np.unique(bcol, return_index=True)
    ends = np.r_[starts[1:], bcol.size]
    for bid, i0, i1 in zip(ids, starts, ends):              # a loop over bubbles, not points
        t, x, R, Rd = (c[i0:i1] for c in cols)
        ev = dict(bubble=int(bid), t_max_s=np.nan, x_max_c=np.nan, R_max_m=np.nan,
                  t_collapse_s=np.nan, x_collapse_c=np.nan, R_collapse_m=np.nan,
                  t_rebound_s=np.nan, x_rebound_c=np.nan, R_rebound_m=np.nan,
                  t_end_rebound_s=np.nan, n_rebounds=0)
        mins = np.flatnonzero((Rd[:-1] < 0) & (Rd[1:] >= 0)) + 1
        runmax = np.maximum.accumulate(R)
        col = mins[R[mins] < runmax[mins] / np.exp(_COLLAPSE_DROP)]
        if col.size:
            ic = col[0]
            im = int(np.argmax(R[:ic + 1]))
            ev.update(t_max_s=t[im], x_max_c=x[im], R_max_m=R[im], t_collapse_s=t[ic],
                      x_collapse_c=x[ic], R_collapse_m=R[ic])
            maxs = np.flatnonzero((Rd[:-1] > 0) & (Rd[1:] <= 0)) + 1
            maxs = maxs[maxs > ic]
            if maxs.size:
                ir = maxs[0]
                ev.update(t_rebound_s=t[ir], x_rebound_c=x[ir], R_rebound_m=R[ir], n_rebounds=1)
                later = mins[mins > ir]
                ev["t_end_rebound_s"] = t[later[0]] if later.size else t[-1]
        else:
            im = int(np.argmax(R))
            ev.update(t_max_s=t[im], x_max_c=x[im], R_max_m=R[im])
        rows.append(ev)
    return pd.DataFrame(rows)
