"""The foil's pressure distribution Cp(x/c): NACA 4-digit geometry, a panel method, a user's table.

Nomenclature
------------
x_c : chordwise position as a fraction of the chord [-], 0 at the leading edge (LE)
cp : pressure coefficient ``(p - p_inf) / (0.5 rho V**2)`` [-]
ue_V : inviscid surface speed divided by the free-stream speed [-]; ``cp = 1 - ue_V**2``

The panel method is a linear-strength vortex panel method (vortex strength varying linearly
along each flat panel, continuous at the nodes), flow tangency at the panel midpoints and the
Kutta condition ``gamma_TE,upper + gamma_TE,lower = 0``. Influence coefficients are closed-form
and assembled as dense (N, N+1) arrays without Python loops. It is inviscid, like the
"theoretical" distributions of Abbott & von Doenhoff the paper uses.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError, PhysicsError
from .foil import naca_half_thickness, parse_naca

__all__ = ["naca4_thickness", "naca4_coordinates", "panel_solve", "pressure_distribution",
           "load_cp_table", "cp_function", "cp_min", "cp_convergence"]

#: Coefficient of x**4 in the NACA thickness polynomial: the original (open, blunt) trailing edge
A4_OPEN_TE = -0.1015
#: Modified coefficient that closes the trailing edge (y_t(1) = 0 exactly up to rounding)
A4_CLOSED_TE = -0.1036


def naca4_thickness(x_c, t, *, closed_te=True):
    """Half-thickness of a NACA 4-digit section: :func:`cavilib.foil.naca_half_thickness`
    (the one NACA model; ``a4`` = :data:`A4_CLOSED_TE` or :data:`A4_OPEN_TE`).

    Parameters
    ----------
    x_c : array_like
        Chordwise positions [-], in [0, 1].
    t : float
        Maximum thickness as a fraction of chord [-] (0.15 for NACA 0015), in (0, 1).
    closed_te : bool, optional
        Use the closed-trailing-edge coefficient a4 = -0.1036.

    Returns
    -------
    ndarray
        Half-thickness as a fraction of chord [-], same shape as ``x_c``.
    """
    return naca_half_thickness(x_c, t, closed_te=closed_te)


def naca4_coordinates(code="0015", *, n_points=101, closed_te=True, chord=1.0):
    """Contour of a NACA 4-digit section with cosine spacing.

    Parameters
    ----------
    code : str, optional
        The four digits, e.g. ``"0015"`` or ``"2412"``.
    n_points : int, optional
        Stations per surface, LE and TE included (cosine spacing clusters them at both ends).
    closed_te : bool, optional
        Closed trailing edge (a4 = -0.1036) instead of the original open one (a4 = -0.1015).
    chord : float, optional
        Chord length; the output is in the same unit.

    Returns
    -------
    ndarray, shape (2 * n_points - 1, 2)
        (x, y) nodes, counter-clockwise: from the trailing edge along the upper surface to the
        leading edge, then along the lower surface back to the trailing edge. With a closed TE
        the first and last nodes coincide.
    """
    m, p, t = parse_naca(code)
    if int(n_points) < 5:
        raise InputError(f"naca4_coordinates: n_points={n_points!r} must be >= 5")
    if not chord > 0:
        raise InputError(f"naca4_coordinates: chord={chord!r} must be > 0")
    beta = np.linspace(0.0, np.pi, int(n_points))
    x = 0.5 * (1.0 - np.cos(beta))
    yt = naca4_thickness(x, t, closed_te=closed_te)
    if m > 0:
        fore = x < p
        yc = np.where(fore, m / p**2 * (2 * p * x - x**2), m / (1 - p)**2 * (1 - 2 * p + 2 * p * x - x**2))
        dyc = np.where(fore, 2 * m / p**2 * (p - x), 2 * m / (1 - p)**2 * (p - x))
        th = np.arctan(dyc)
        xu, yu = x - yt * np.sin(th), yc + yt * np.cos(th)
        xl, yl = x + yt * np.sin(th), yc - yt * np.cos(th)
    else:
        xu, yu, xl, yl = x, yt, x, -yt
    xs = np.concatenate([xu[::-1], xl[1:]])
    ys = np.concatenate([yu[::-1], yl[1:]])
    return np.column_stack([xs, ys]) * chord


def panel_solve(coords, alpha_deg=0.0):
    """Linear-strength vortex panel solution around a closed contour.

    Parameters
    ----------
    coords : array_like, shape (N + 1, 2)
        Nodes, counter-clockwise, starting and ending at the trailing edge (any length unit).
    alpha_deg : float, optional
        Angle of attack [deg].

    Returns
    -------
    dict
        ``xm, ym`` panel midpoints, ``vt`` tangential speed at the midpoints divided by the
        free-stream speed (signed along the node order), ``gamma`` nodal vortex strengths / V,
        ``cl`` lift coefficient from the circulation (per unit chord length of the contour's
        x extent).
    """
    P = np.asarray(coords, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 5 or not np.all(np.isfinite(P)):
        raise InputError("panel_solve: coords must be a finite (N+1, 2) array with N >= 4")
    d = np.diff(P, axis=0)
    L = np.hypot(d[:, 0], d[:, 1])
    if np.any(L <= 0):
        raise InputError("panel_solve: coords contain repeated consecutive nodes")
    tx, ty = d[:, 0] / L, d[:, 1] / L
    nx, ny = ty, -tx                      # outward normal of a counter-clockwise contour
    xm, ym = 0.5 * (P[:-1, 0] + P[1:, 0]), 0.5 * (P[:-1, 1] + P[1:, 1])
    n = L.size
    # control point i in the local frame of panel j: X along t_j, Y along (-ty, tx) (inward)
    rx = xm[:, None] - P[None, :-1, 0]
    ry = ym[:, None] - P[None, :-1, 1]
    X = rx * tx[None, :] + ry * ty[None, :]
    Y = -rx * ty[None, :] + ry * tx[None, :]
    Lj = L[None, :]
    r1 = X**2 + Y**2
    r2 = (X - Lj)**2 + Y**2
    lam = 0.5 * np.log(r1 / r2)
    beta = np.arctan2(Lj * Y, X * (X - Lj) + Y**2)
    ii = np.arange(n)
    lam[ii, ii] = 0.0
    beta[ii, ii] = -np.pi                 # own panel seen from the outside (local Y -> 0-)
    c = 1.0 / (2 * np.pi)
    ub = -c * (X * beta - Y * lam) / Lj
    ua = -c * beta - ub
    vb = c * (X * lam - Lj + Y * beta) / Lj
    va = c * lam - vb
    # to global then to the normal / tangent of panel i
    txj, tyj = tx[None, :], ty[None, :]

    def comp(u, v, ex, ey):
        gx = u * txj - v * tyj
        gy = u * tyj + v * txj
        return gx * ex[:, None] + gy * ey[:, None]

    An = np.zeros((n + 1, n + 1))
    At = np.zeros((n, n + 1))
    An[:n, :n] += comp(ua, va, nx, ny)
    An[:n, 1:] += comp(ub, vb, nx, ny)
    At[:, :n] += comp(ua, va, tx, ty)
    At[:, 1:] += comp(ub, vb, tx, ty)
    An[n, 0] = An[n, n] = 1.0             # Kutta condition
    a = np.deg2rad(alpha_deg)
    vx, vy = np.cos(a), np.sin(a)
    rhs = np.zeros(n + 1)
    rhs[:n] = -(vx * nx + vy * ny)
    gamma = np.linalg.solve(An, rhs)
    vt = vx * tx + vy * ty + At @ gamma
    circ = -np.sum(0.5 * (gamma[:-1] + gamma[1:]) * L)   # clockwise circulation, lift > 0
    span_x = P[:, 0].max() - P[:, 0].min()
    return {"xm": xm, "ym": ym, "vt": vt, "gamma": gamma, "cl": 2 * circ / span_x}


def pressure_distribution(naca="0015", alpha_deg=0.0, *, n_panels=200):
    """Inviscid Cp(x/c) on a NACA 4-digit section by the linear vortex panel method.

    Parameters
    ----------
    naca : str, optional
        NACA 4-digit code.
    alpha_deg : float, optional
        Angle of attack [deg].
    n_panels : int, optional
        Number of panels (even; half on each surface, cosine spaced, closed trailing edge).

    Returns
    -------
    DataFrame
        Columns ``x_c`` [-] (panel midpoints), ``y_c`` [-], ``cp`` [-], ``ue_V`` [-] and
        ``side`` ('upper' | 'lower', geometric: the panels between TE and LE over the top).
        Rows: the upper side from LE to TE, then the lower side from LE to TE. ``attrs['cl']``
        holds the lift coefficient.
    """
    try:
        alpha = float(alpha_deg)
    except (TypeError, ValueError):
        raise InputError(f"pressure_distribution: alpha_deg={alpha_deg!r} must be a number [deg] "
                         "(`condition.alpha_deg`)") from None
    if not np.isfinite(alpha):
        raise InputError(f"pressure_distribution: alpha_deg={alpha_deg!r} is not finite; give the "
                         "angle of attack in degrees (`condition.alpha_deg`, e.g. 0.0)")
    n_panels = int(n_panels)
    if n_panels < 20 or n_panels % 2:
        raise InputError(f"pressure_distribution: n_panels={n_panels} must be even and >= 20")
    out = _pressure_distribution_cached(str(naca), float(alpha_deg), n_panels).copy()
    out.attrs = dict(out.attrs)
    return out


@functools.lru_cache(maxsize=8)
def _pressure_distribution_cached(naca, alpha_deg, n_panels):
    """The panel solution (pure in its arguments; callers get a copy)."""
    xy = naca4_coordinates(naca, n_points=n_panels // 2 + 1, closed_te=True)
    sol = panel_solve(xy, alpha_deg)
    half = n_panels // 2
    vt = sol["vt"]
    side = np.where(np.arange(n_panels) < half, "upper", "lower")
    df = pd.DataFrame({"x_c": sol["xm"], "y_c": sol["ym"], "cp": 1.0 - vt**2,
                       "ue_V": np.abs(vt), "side": side})
    upper = df.iloc[:half].iloc[::-1]
    lower = df.iloc[half:]
    out = pd.concat([upper, lower], ignore_index=True)
    out.attrs["cl"] = float(sol["cl"])
    out.attrs["naca"] = str(naca)
    out.attrs["alpha_deg"] = float(alpha_deg)
    return out


def cp_min(table, *, side="upper"):
    """Minimum pressure coefficient on one side and where it is.

    Returns
    -------
    tuple of float
        ``(cp_min, x_c)`` [-].
    """
    t = _validate_table(table, "cp table")
    if "side" in t.columns:
        t = t[t["side"] == side]
    i = int(np.argmin(t["cp"].to_numpy()))
    return float(t["cp"].iloc[i]), float(t["x_c"].iloc[i])


def _validate_table(table, name):
    if not isinstance(table, pd.DataFrame):
        raise InputError(f"{name}: expected a DataFrame with columns x_c, cp")
    missing = {"x_c", "cp"} - set(table.columns)
    if missing:
        raise InputError(f"{name}: missing column(s) {sorted(missing)}; need x_c, cp (and optionally side)")
    t = table.copy()
    try:
        t["x_c"] = t["x_c"].astype(float)
        t["cp"] = t["cp"].astype(float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: x_c and cp must be numbers ({exc})") from None
    x, cp = t["x_c"].to_numpy(), t["cp"].to_numpy()
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(cp))):
        raise InputError(f"{name}: x_c and cp must be finite (found NaN or inf)")
    if x.min() < 0 or x.max() > 1:
        raise InputError(f"{name}: x_c must lie within [0, 1] (found {x.min():g} .. {x.max():g}); "
                         "give positions as chord fractions, not mm or %")
    if "side" in t.columns:
        t["side"] = t["side"].astype(str).str.strip().str.lower()
        bad = set(t["side"]) - {"upper", "lower"}
        if bad:
            raise InputError(f"{name}: side must be 'upper' or 'lower' (found {sorted(bad)})")
        groups = [g["x_c"].to_numpy() for _, g in t.groupby("side", sort=False)]
    else:
        groups = [x]
    for g in groups:
        if g.size < 2 or np.any(np.diff(g) <= 0):
            raise InputError(f"{name}: x_c must be strictly increasing (per side) with >= 2 rows")
    return t


def load_cp_table(path):
    """Read a user's Cp(x/c) table from CSV.

    Parameters
    ----------
    path : str or Path
        CSV with columns ``x_c`` [-] and ``cp`` [-], optionally ``side`` ('upper' | 'lower').
        Within each side x_c must be strictly increasing, finite and within [0, 1].

    Returns
    -------
    DataFrame
        The validated table (x_c, cp as float; side lower-case if present).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"Cp table {path}: file not found")
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
        raise InputError(f"Cp table {path}: cannot parse as CSV ({exc})") from None
    df.columns = [str(c).strip() for c in df.columns]
    return _validate_table(df, f"Cp table {path}")


def cp_function(table, *, side="upper"):
    """A callable Cp(x_c) interpolating a table.

    Linear interpolation between rows; outside the table's x_c range the end values are held
    constant (clamped), so e.g. a panel table whose first midpoint is at x_c = 6e-5 gives
    Cp(0) = Cp(6e-5) ~ 0.99 rather than the stagnation value 1.

    Parameters
    ----------
    table : DataFrame
        Columns x_c, cp (and optionally side), e.g. from :func:`pressure_distribution` or
        :func:`load_cp_table`.
    side : {'upper', 'lower'}, optional
        Which side to use when the table has a ``side`` column.

    Returns
    -------
    callable
        ``f(x_c) -> cp``, vectorised over array input [-].
    """
    t = _validate_table(table, "cp_function table")
    if side not in ("upper", "lower"):
        raise InputError(f"cp_function: side={side!r} must be 'upper' or 'lower'")
    if "side" in t.columns:
        t = t[t["side"] == side]
        if len(t) < 2:
            raise InputError(f"cp_function: the table has no {side!r} rows")
    xs = t["x_c"].to_numpy().copy()
    cs = t["cp"].to_numpy().copy()

    def cp(x_c):
        return np.interp(x_c, xs, cs)

    cp.x_c = xs
    cp.cp = cs
    return cp


def cp_convergence(naca="0015", alpha_deg=0.0, *, n_panels=(200, 400, 800), n_reference=3200,
                   x_range_c=(0.005, 0.025), side="upper"):
    """Convergence of the panel Cp at the leading edge, where bubbles incept.

    Each ``n_panels`` solution is compared with the same method at ``n_reference`` panels
    (cosine spacing, which clusters the panels at the leading edge): the largest Cp difference
    over ``x_range_c`` (the reference interpolated at the coarse solution's panel midpoints),
    Cp,min and its position.

    Parameters
    ----------
    naca : str, optional
    alpha_deg : float, optional
        Angle of attack [deg].
    n_panels : sequence of int, optional
        Panel counts to check (even).
    n_reference : int, optional
        Panels of the reference (several times the largest of ``n_panels``).
    x_range_c : (float, float), optional
        Chordwise window of the comparison [-].
    side : {'upper', 'lower'}, optional

    Returns
    -------
    DataFrame
        One row per panel count and one for the reference: ``n_panels``, ``max_abs_dcp`` [-]
        (0 for the reference), ``cp_min`` [-], ``x_cp_min`` [-], ``dcp_min`` (Cp,min minus the
        reference's) [-].
    """
    lo, hi = x_range_c
    if not 0 <= lo < hi <= 1:
        raise InputError(f"cp_convergence: x_range_c={x_range_c!r} must satisfy 0 <= lo < hi <= 1")
    ref = pressure_distribution(naca, alpha_deg, n_panels=n_reference)
    fref = cp_function(ref, side=side)
    cref, xref = cp_min(ref, side=side)
    rows = []
    for n in list(n_panels) + [n_reference]:
        d = ref if n == n_reference else pressure_distribution(naca, alpha_deg, n_panels=n)
        t = d[d["side"] == side]
        sel = (t["x_c"] >= lo) & (t["x_c"] <= hi)
        x, c = t.loc[sel, "x_c"].to_numpy(), t.loc[sel, "cp"].to_numpy()
        cm, xm = cp_min(d, side=side)
        rows.append({"n_panels": int(n),
                     "max_abs_dcp": float(np.max(np.abs(c - fref(x)))) if x.size else np.nan,
                     "cp_min": cm, "x_cp_min": xm, "dcp_min": cm - cref})
    return pd.DataFrame(rows)
