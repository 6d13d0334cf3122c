"""The twin's bubble physics (cavilib.synth.bubble_physics): closed forms, limits, independence."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cavilib import rp
from cavilib.fluid import Fluid
from cavilib.synth import bubble_physics as bp

EMPTY = Fluid(surface_tension=0.0, nu=0.0)
ROOT = Path(__file__).resolve().parent.parent


def _collapse_time(tab):
    return float(tab["t_s"].iloc[-1])


def test_empty_cavity_collapses_in_rayleigh_time():
    R0, dp = 1e-3, 1e5
    tab = bp.solve_bubble(R0, lambda t: np.full(np.shape(t), dp + EMPTY.p_vapour), 2e-4, fluid=EMPTY, gas=False,
                          sound_speed=np.inf, r_stop=1e-3)
    t_ray = 0.914681 * R0 * np.sqrt(EMPTY.rho / dp)
    assert _collapse_time(tab) == pytest.approx(t_ray, rel=5e-3)
    # compressibility matters only at the very end of the collapse: within 1 % at c = 1482 m/s
    tab_c = bp.solve_bubble(R0, lambda t: np.full(np.shape(t), dp + EMPTY.p_vapour), 2e-4, fluid=EMPTY, gas=False,
                            r_stop=1e-2)
    assert _collapse_time(tab_c) == pytest.approx(t_ray, rel=1e-2)


def test_wall_attached_collapse_is_slower_and_matches_its_closed_form():
    R0, dp = 1e-3, 1e5
    p = (lambda t: np.full(np.shape(t), dp + EMPTY.p_vapour))
    free = bp.solve_bubble(R0, p, 3e-4, fluid=EMPTY, gas=False, sound_speed=np.inf)
    wall = bp.solve_bubble(R0, p, 3e-4, fluid=EMPTY, gas=False, sound_speed=np.inf,
                           standoff=bp.WALL_STANDOFF)
    t_free, t_wall = _collapse_time(free), _collapse_time(wall)
    assert t_wall > 1.05 * t_free
    assert t_wall == pytest.approx(bp.wall_collapse_time(R0, dp, rho=EMPTY.rho), rel=5e-3)
    assert bp.wall_collapse_time(R0, dp, rho=EMPTY.rho, standoff=np.inf) == pytest.approx(
        0.914681 * R0 * np.sqrt(EMPTY.rho / dp), rel=1e-6)


def test_keller_miksis_reduces_to_rayleigh_plesset_as_c_goes_to_infinity():
    """Same isothermal gas, no wall, no thermal damping: KM -> R-P (cavilib.rp) as 1/c."""
    R0 = 1e-4
    fl = Fluid()

    def p(t):
        return 1e5 - 9.5e4 * np.clip(np.asarray(t) / 2e-5, 0.0, 1.0)

    t_end = 1.2e-4
    te = np.linspace(0, 6e-5, 200)              # the growth and the first collapse
    ref = rp.solve(R0, lambda t: float(p(t)), t_end, fluid=fl, rtol=1e-10, atol=1e-12,
                   max_step=2e-7)
    R_rp = np.interp(te, ref.t, ref.R)
    errs = []
    for c in (1e4, 1e5, np.inf):
        km = bp.solve_bubble(R0, p, t_end, fluid=fl, polytropic=1.0, thermal=False,
                             sound_speed=c, rtol=1e-10, atol=1e-12, max_step=2e-7)
        errs.append(np.max(np.abs(np.interp(te, km.t_s, km.R_m) - R_rp)) / R_rp.max())
    assert errs[2] < 1e-4                       # the limit is Rayleigh-Plesset
    assert errs[0] > errs[1] > errs[2]          # and it converges ...
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.3)     # ... as 1/c


def test_small_oscillations_have_the_minnaert_frequency():
    R0, p0 = 1e-3, 1e5
    fl = Fluid(nu=0.0)
    for kappa, standoff in ((1.4, np.inf), (1.0, np.inf), (1.4, 2.0)):
        pg0 = p0 - fl.p_vapour + 2 * fl.surface_tension / R0
        b = 0.0 if not np.isfinite(standoff) else 0.5 / standoff
        w2 = (3 * kappa * pg0 - 2 * fl.surface_tension / R0) / (fl.rho * R0**2) / (1 + b)
        period = 2 * np.pi / np.sqrt(w2)

        def p(t):                                # a small step in pressure: free oscillations
            return np.where(np.asarray(t) > 0, p0 * 1.001, p0)
        tab = bp.solve_bubble(R0, p, 6 * period, fluid=fl, polytropic=kappa, thermal=False,
                              sound_speed=1e9, standoff=standoff, rtol=1e-10, atol=1e-13)
        t, Rd = tab["t_s"].to_numpy(), tab["Rdot_m_s"].to_numpy()
        up = np.flatnonzero((Rd[:-1] < 0) & (Rd[1:] >= 0))
        tz = t[up] - Rd[up] * (t[up + 1] - t[up]) / (Rd[up + 1] - Rd[up])
        assert np.mean(np.diff(tz)) == pytest.approx(period, rel=2e-3)


def test_prosperetti_limits():
    fl = Fluid()
    k_small, nu_small, _ = bp.prosperetti_thermal(1e-6, 1e5, fluid=fl)    # isothermal
    k_big, nu_big, _ = bp.prosperetti_thermal(1e-2, 1e5, fluid=fl)        # adiabatic
    assert k_small == pytest.approx(1.0, abs=0.02)
    assert k_big == pytest.approx(bp.GAMMA_GAS, abs=0.02)
    k_mid, nu_mid, _ = bp.prosperetti_thermal(3e-4, 5e4, fluid=fl)
    assert 1.0 < k_mid < bp.GAMMA_GAS and nu_mid > 0


def test_travelling_wall_bubble_grows_collapses_and_rebounds_once():
    from cavilib import aero
    tab = aero.pressure_distribution("0015", 0.0, n_panels=400)
    cp = aero.cp_function(tab)
    sig = 0.97 * -aero.cp_min(tab)[0]
    R0 = np.array([0.25e-3, 0.3e-3, 0.35e-3])
    life = bp.travelling_lives(R0, sigma=sig, velocity=8.0, cp=cp, x0_c=0.0, x_end_c=0.62)
    ev = bp.life_events(life)
    assert (ev["n_rebounds"] == 1).all()
    assert np.all(np.diff(ev["R_max_m"]) > 0)                      # larger nuclei grow larger
    assert ev["x_max_c"].between(0.22, 0.32).all()
    assert ev["x_collapse_c"].between(0.30, 0.42).all()
    assert (ev["R_rebound_m"] < 0.8 * ev["R_max_m"]).all()         # damped rebound
    # every life ends at the collapse after its rebound, before the end of the path
    last = life.groupby("bubble")["x_c"].max()
    assert (last < 0.55).all()
    # the Rayleigh-Plesset model under test grows the same nuclei larger near 10 % chord
    pop = rp.travelling_population(R0, sigma=sig, velocity=8.0, cp=cp, x0_c=0.0, x_end_c=0.3)
    for b, g in life.groupby("bubble"):
        m = pop.table[pop.table.bubble == b]
        a_km = np.interp(0.1, g.x_c, g.R_m) ** 2
        a_rp = np.interp(0.1, m.x_c, m.R_m) ** 2
        assert a_km < 0.95 * a_rp


def test_bad_inputs():
    with pytest.raises(Exception, match="R0"):
        bp.travelling_lives([-1e-4], sigma=0.5, velocity=8.0, cp=lambda x: 0 * x)
    with pytest.raises(Exception, match="sound_speed"):
        Fluid(sound_speed=0.0)


def test_synth_never_imports_the_model_under_test():
    code = ("import sys; import cavilib.synth, cavilib.synth.bubbles, cavilib.synth.fastcam, "
            "cavilib.synth.campaign, cavilib.synth.bubble_physics; "
            "print('cavilib.rp' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={"PYTHONPATH": str(ROOT), "PATH": ""}, check=True)
    assert out.stdout.strip() == "False"


def test_twin_condition_a_keeps_the_papers_life_cycle():
    """Inception 3-7 % of chord, maximum ~27 %, collapse ~35 %, rebound cloud ended by ~45 %."""
    from cavilib.params import load
    from cavilib.synth import bubbles as B
    p = load(ROOT / "params/ci.yaml", twin__bubbles__n_frames=20)
    w = B.bubble_world(p)
    single = w.bubbles[w.bubbles.kind == "single"]
    inc, xmax, amax, xcol, xend, cloud = [], [], [], [], [], []
    for _, r in single.iterrows():                   # a loop over bubbles
        g = w.path.iloc[r.path_start:r.path_start + r.path_n]
        a, x, t = g.area_mm2.to_numpy(), g.x_c.to_numpy(), g.t_s.to_numpy()
        im = int(np.argmax(a))
        inc.append(x[np.argmax(a > 1.0)] if (a > 1.0).any() else np.nan)
        xmax.append(x[im])
        amax.append(a[im])
        xcol.append(np.interp(r.t_collapse_s, t, x))
        xend.append(x[-1])
        after = t > r.t_collapse_s
        # the rebound is a cloud: its footprint is larger than the sphere of its vapour volume
        cloud.append(np.all(g.a_mm.to_numpy()[after] * g.b_mm.to_numpy()[after]
                            > 0.99 * (g.R_mm.to_numpy()[after] ** 2 / (1 + 0.5 * np.sum(
                                [r.c2**2, r.c3**2, r.c4**2])))))
    assert 0.03 <= np.nanmedian(inc) <= 0.07
    assert 0.25 <= np.median(xmax) <= 0.31
    assert 10 <= np.median(amax) <= 30
    assert 0.32 <= np.median(xcol) <= 0.39
    assert 0.40 <= np.median(xend) <= 0.47
    assert np.all(cloud)
