"""Benchmark: vectorised travelling-bubble population vs scipy solve_ivp(LSODA), one bubble at a time.

Both solve Eqs. 6-7 for condition A (sigma_eff inception-scaled, V = 8 m/s, free-stream
convection so that x(t) is known in closed form for LSODA) up to x/c = 0.5 with the same rtol.
LSODA integrates (R, dR/dt) in physical time; cavilib integrates (ln r, r^1.5 dr/dt) in
regularised time. Prints wall time and the largest differences of the key events.

Usage: python benchmarks/bench_rp.py [n_bubbles] [n_lsoda]
"""
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from cavilib import rp


def lsoda_one(R0, sigma, cp, fluid, V, chord, x_end, rtol, atol):
    q = 0.5 * fluid.rho * V**2
    pG0 = q * (sigma + float(cp(0.0))) + 2 * fluid.surface_tension / R0

    def f(t, y):
        R, Rd = y
        x = V * t / chord
        pinf = fluid.p_vapour + q * (sigma + float(cp(x)))
        pB = fluid.p_vapour + pG0 * (R0 / R) ** 3
        Rdd = ((pB - pinf) / fluid.rho - 1.5 * Rd**2 - 4 * fluid.nu * Rd / R
               - 2 * fluid.surface_tension / (fluid.rho * R)) / R
        return [Rd, Rdd]

    sol = solve_ivp(f, (0, x_end * chord / V), [R0, 0.0], method="LSODA", rtol=rtol,
                    atol=atol * R0, dense_output=True)
    tt = np.linspace(0, sol.t[-1], 200001)
    R, Rd = sol.sol(tt)
    i = int(np.flatnonzero((Rd[:-1] > 0) & (Rd[1:] <= 0))[0])          # first maximum
    j = i + int(np.flatnonzero((Rd[i:-1] < 0) & (Rd[i + 1:] >= 0))[0])  # first collapse
    return V * tt[i] / chord, R[i], V * tt[j] / chord, sol.nfev


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    n_ls = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    cp = rp._default_cp()
    sigma = rp.effective_sigma(0.97, 0.66, float(cp.cp.min()))
    fluid = rp.Fluid()
    R0 = np.linspace(0.1e-3, 0.6e-3, n)
    kw = dict(sigma=sigma, speed="free_stream", x_end_c=0.5, fluid=fluid)
    print(f"{'rtol':>6} {'solver':>22} {'bubbles':>7} {'wall [s]':>9} {'per bubble [ms]':>15} "
          f"{'max |dx_max|':>12} {'max |dR_max|/R':>14} {'max |dx_coll|':>13}")
    for rtol in (1e-6, 1e-8):
        atol = rtol * 1e-2
        t0 = time.perf_counter()
        pop = rp.travelling_population(R0, rtol=rtol, atol=atol, **kw)
        tv = time.perf_counter() - t0
        sel = np.linspace(0, n - 1, n_ls).astype(int)
        t0 = time.perf_counter()
        ref = np.array([lsoda_one(R0[i], sigma, cp, fluid, 8.0, 0.2, 0.5, rtol, atol)[:3] for i in sel])
        tl = time.perf_counter() - t0
        ev = pop.events.iloc[sel]
        dx = np.max(np.abs(ev.x_max_c.to_numpy() - ref[:, 0]))
        dr = np.max(np.abs(ev.R_max_m.to_numpy() - ref[:, 1]) / ref[:, 1])
        dc = np.max(np.abs(ev.x_collapse_c.to_numpy() - ref[:, 2]))
        print(f"{rtol:6.0e} {'cavilib vectorised DP5':>22} {n:7d} {tv:9.2f} {1e3 * tv / n:15.2f} "
              f"{'':>12} {'':>14} {'':>13}")
        print(f"{rtol:6.0e} {'scipy LSODA (loop)':>22} {n_ls:7d} {tl:9.2f} {1e3 * tl / n_ls:15.2f} "
              f"{dx:12.2e} {dr:14.2e} {dc:13.2e}")


if __name__ == "__main__":
    main()
