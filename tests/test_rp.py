"""Tests of cavilib.rp against closed forms (Rayleigh, Obreschkow, Minnaert) and the paper's §4.2."""
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st

from cavilib import rp
from cavilib.features import key_events
from cavilib.errors import InputError, PhysicsError

EMPTY = rp.Fluid(surface_tension=0.0, nu=0.0)


def test_rayleigh_collapse_time_to_1e_6():
    R0, p0 = 1e-3, 1e5
    tc = rp.rayleigh_collapse_time(R0, p0 - EMPTY.p_vapour, rho=EMPTY.rho)
    r = rp.solve(R0, lambda t: p0, 2 * tc, fluid=EMPTY, gas=False, r_stop=1e-6)
    assert r.t_collapse == pytest.approx(tc, rel=5e-3)
    assert abs(r.t_collapse / tc - 1) < 1e-5          # actually far better than 0.5 %
    assert r.R[-1] == pytest.approx(1e-6 * R0, rel=1e-6)
    assert np.all(np.isfinite(r.Rdot)) and np.all(r.R > 0)
    # Obreschkow et al. (2012): r ~ (1 - t^2)^(2/5), within 1 % of R0 up to t/tc = 0.95
    tt = r.t / tc
    m = tt <= 0.95
    assert np.max(np.abs(r.R[m] / R0 - (1 - tt[m] ** 2) ** 0.4)) < 0.01
    # energy: R^3 Rdot^2 = 2/3 dp/rho (R0^3 - R^3)
    lhs = r.R**3 * r.Rdot**2
    rhs = 2 / 3 * (p0 - EMPTY.p_vapour) / EMPTY.rho * (R0**3 - r.R**3)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-5, atol=1e-9 * rhs.max())


def test_t_eval_interpolation_matches_steps():
    R0, p0 = 1e-3, 1e5
    tc = rp.rayleigh_collapse_time(R0, p0 - EMPTY.p_vapour, rho=EMPTY.rho)
    te = np.linspace(0, 0.9 * tc, 50)
    r = rp.solve(R0, lambda t: p0, 2 * tc, fluid=EMPTY, gas=False, t_eval=te)
    np.testing.assert_allclose(r.R / R0, (1 - (te / tc) ** 2) ** 0.4, atol=0.01)


def test_minnaert_frequency_isothermal_with_surface_tension():
    R0, p0, eps = 1e-4, 1e5, 1e-3
    fluid = rp.Fluid()
    w = rp.minnaert_omega(R0, p0 * (1 + eps), fluid=fluid)
    per = 2 * np.pi / w
    r = rp.solve(R0, lambda t: p0 * (1 + eps * (t > 0)), 8 * per, fluid=fluid, rebound_ratio=0.0)
    tm = np.r_[r.t_max, r.t_rebounds]
    assert tm.size >= 6
    assert np.mean(np.diff(tm)) == pytest.approx(per, rel=0.02)
    # closed form ingredients: isothermal (k = 1) gas stiffness minus surface tension
    pG0 = p0 * (1 + eps) - fluid.p_vapour + 2 * fluid.surface_tension / R0
    assert w**2 == pytest.approx((3 * pG0 - 2 * fluid.surface_tension / R0) / (fluid.rho * R0**2)
                                 - (2 * fluid.nu / R0**2) ** 2)


def test_equilibrium_bubble_stays_at_rest():
    r = rp.solve(5e-5, lambda t: 1e5, 1e-3, fluid=rp.Fluid())
    assert np.max(np.abs(r.R / 5e-5 - 1)) < 1e-7
    assert r.t_max is None and r.t_collapse is None


def test_strong_pulse_violent_collapse_and_rebounds():
    # a gas bubble hit by a 100 bar pulse: deep collapse (R/R0 ~ 1e-7) and rebounds
    p0 = 1e5

    def p(t):
        return p0 + 1e7 * (t > 1e-5)

    r = rp.solve(1e-3, p, 4e-4, fluid=rp.Fluid(), rtol=1e-8)
    assert np.all(np.isfinite(r.R)) and np.all(np.isfinite(r.Rdot)) and np.all(r.R > 0)
    assert r.R.min() / 1e-3 < 1e-3
    assert r.t_collapse is not None and r.t_rebounds.size >= 1


def _travel(**kw):
    cp = rp._default_cp()
    sigma = rp.effective_sigma(0.97, 0.66, float(cp.cp.min()))
    return rp.travelling_bubble(0.3e-3, sigma=sigma, rtol=1e-7, atol=1e-9, **kw), sigma


def test_condition_A_travelling_bubble():
    tb, sigma = _travel()
    ev = tb.events
    assert sigma == pytest.approx(0.97 * 0.52, abs=0.01)
    assert 0.25 <= ev["x_max_c"] <= 0.30
    assert ev["x_collapse_c"] < 0.37 and ev["x_collapse_c"] > ev["x_max_c"]
    assert 10 < ev["area_max_mm2"] < 40               # paper's single bubbles: ~10-30 mm2
    tab = tb.table
    assert {"t_s", "x_c", "R_m", "area_mm2"} <= set(tab.columns)
    np.testing.assert_allclose(tab.area_mm2, np.pi * (tab.R_m * 1e3) ** 2)
    assert tab.x_c.iloc[-1] == pytest.approx(1.0)
    # nominal sigma (0.64 > -Cp,min): no vapour growth, only the gas expands (quasi-statically)
    cp = rp._default_cp()
    nominal = rp.effective_sigma(0.97, 0.66, float(cp.cp.min()), mode="nominal")
    tn = rp.travelling_bubble(0.3e-3, sigma=nominal, rtol=1e-6, atol=1e-8)
    assert tn.table.R_m.max() < 0.3e-3 * 3 < 0.5 * ev["R_max_m"]


def test_population_matches_single_solves():
    cp = rp._default_cp()
    sigma = rp.effective_sigma(0.97, 0.66, float(cp.cp.min()))
    R0 = np.array([0.15e-3, 0.3e-3, 0.5e-3])
    kw = dict(sigma=sigma, speed="free_stream", rtol=1e-6, atol=1e-8, x_end_c=0.5)
    pop = rp.travelling_population(R0, **kw)
    for i, r0 in enumerate(R0):
        one = rp.travelling_bubble(r0, **kw)
        assert pop.events.x_max_c[i] == pytest.approx(one.events["x_max_c"], abs=1e-9)
    assert np.all(np.diff(pop.events.R_max_m) > 0)    # bigger nuclei, bigger bubbles


def test_fit_R0_recovers_truth():
    cp = rp._default_cp()
    sigma = rp.effective_sigma(0.97, 0.66, float(cp.cp.min()))
    kw = dict(sigma=sigma, speed="free_stream", x_end_c=0.4)
    truth = np.array([0.2e-3, 0.35e-3])
    pop = rp.travelling_population(truth, rtol=1e-6, atol=1e-8, **kw)
    xq = np.linspace(0.05, 0.33, 25)
    rows = []
    for b in range(2):
        t = pop.table[pop.table.bubble == b]
        rows.append(pd.DataFrame({"bubble": b, "x_c": xq, "area_mm2": np.interp(xq, t.x_c, t.area_mm2)}))
    meas = pd.concat(rows, ignore_index=True)
    before = meas.copy()
    per = rp.fit_R0(meas, per_bubble=True, bounds=(0.1e-3, 0.6e-3), rtol=1e-6, atol=1e-8,
                     xatol=2e-3, **kw)
    np.testing.assert_allclose(per.R0_m, truth, rtol=5e-3)
    one = rp.fit_R0(meas[meas.bubble == 1], bounds=(0.1e-3, 0.6e-3), rtol=1e-6, atol=1e-8, **kw)
    assert one["R0_m"] == pytest.approx(truth[1], rel=5e-3)
    pd.testing.assert_frame_equal(meas, before)       # input untouched


def _measured_population(R0, *, rng, sigma, kw, fps=11000.0, noise_rel=0.03, noise_mm2=0.05,
                         detect_mm2=0.5):
    """Camera-like curves made by rp itself: frames at fps with a random phase, noise, a
    detection limit, each bubble cut at its first collapse (what fit_range to_collapse passes)."""
    pop = rp.travelling_population(R0, sigma=sigma, rtol=1e-7, atol=1e-9, **kw)
    rows = []
    for b in range(R0.size):                      # a loop over bubbles
        g = pop.table[pop.table.bubble == b]
        t = g.t_s.to_numpy()
        k = np.r_[True, np.diff(t) > 0]
        t, x, a = t[k], g.x_c.to_numpy()[k], g.area_mm2.to_numpy()[k]
        tf = np.arange(rng.uniform(0, 1 / fps), t[-1], 1 / fps)
        af = np.interp(tf, t, a) * (1 + noise_rel * rng.standard_normal(tf.size))
        af = af + noise_mm2 * rng.standard_normal(tf.size)
        xf = np.interp(tf, t, x) + 5e-4 * rng.standard_normal(tf.size)
        keep = (af >= detect_mm2) & (np.interp(tf, t, x) <= pop.events.x_collapse_c[b])
        rows.append(pd.DataFrame({"bubble": b, "x_c": xf[keep], "area_mm2": af[keep]}))
    return pd.concat(rows, ignore_index=True)


@pytest.mark.parametrize("seed, s_ln", [(2, 0.2), (4, 0.3)])
def test_population_fit_recovers_the_median_of_a_lognormal_population(seed, s_ln):
    """One R0 for all: the median-curve objective finds the median nucleus within 3 %, the
    former per-bubble-normalised objective is biased low (the reason of the change)."""
    cp = rp._default_cp()
    sigma = rp.effective_sigma(0.97, 0.66, float(cp.cp.min()))
    rng = np.random.default_rng(seed)
    R0 = 0.3e-3 * np.exp(s_ln * rng.standard_normal(24))
    kw = dict(speed="local", x_end_c=0.4)
    meas = _measured_population(R0, rng=rng, sigma=sigma, kw=kw)
    assert meas.groupby("bubble").x_c.min().max() > 0.02           # small ones detected late
    fit = dict(sigma=sigma, bounds=(0.05e-3, 1.5e-3), rtol=1e-6, atol=1e-8, **kw)
    new = rp.fit_R0(meas, **fit)
    old = rp.fit_R0(meas, objective="relative_points", **fit)
    med = np.median(R0)
    assert new["objective"] == "median_curve" and new["rms_unit"] == "mm2"
    assert new["R0_m"] == pytest.approx(med, rel=0.03)
    # the bias of the old objective (seeds 1-4: -3 % to -7 % at s = 0.2, -7 % to -14 % at 0.3)
    assert old["R0_m"] < 0.96 * med
    assert new["rms_rel"] < 0.05 and new["n_grid"] > 50
    # the target is the median curve; the model of the median nucleus lies on it
    tgt = new["target"]
    xg = tgt.x_c.to_numpy()
    m = rp._model_areas(np.array([med]), np.zeros(xg.size, np.int64), xg,
                        dict(kw, sigma=sigma, rtol=1e-6, atol=1e-8))
    assert np.sqrt(np.mean((m - tgt.area_mm2) ** 2)) < 0.05 * tgt.area_mm2.max()


def test_population_median_curve_ranks_undetected_bubbles_lowest():
    # three bubbles on A = k x: bubble 2 (largest) seen from 0.0, bubble 1 from 0.1, bubble 0
    # (smallest) from 0.2; all seen to 0.4 (bubble 0 only to 0.3)
    x = np.linspace(0, 0.4, 81)
    rows = []
    for b, (k, x0, x1) in enumerate([(10, 0.2, 0.3), (20, 0.1, 0.4), (30, 0.0, 0.4)]):
        sel = (x >= x0 - 1e-12) & (x <= x1 + 1e-12)
        rows.append(pd.DataFrame({"bubble": b, "x_c": x[sel], "area_mm2": k * x[sel]}))
    m = pd.concat(rows, ignore_index=True)
    med = rp.population_median_curve(m, step=0.05, min_coverage=1.0)
    # at x < 0.1 two of three are undetected: no median; 0.1 <= x <= 0.3: the middle bubble
    np.testing.assert_allclose(med.x_c, [0.1, 0.15, 0.2, 0.25, 0.3], atol=1e-9)
    np.testing.assert_allclose(med.area_mm2, 20 * med.x_c, atol=1e-9)
    assert list(med.n_below) == [1, 1, 0, 0, 0] and list(med.n_absent) == [0] * 5
    # dropping the undetected instead would have given the mean of bubbles 1 and 2 at x = 0.1
    loose = rp.population_median_curve(m, step=0.05, min_coverage=0.6)
    assert loose.x_c.iloc[-1] == pytest.approx(0.4) and loose.n_absent.iloc[-1] == 1
    with pytest.raises(InputError, match="min_coverage"):
        rp.population_median_curve(m, min_coverage=0.0)


def test_trough_events_on_noisy_curve():
    rng = np.random.default_rng(0)
    x = np.linspace(0, 0.5, 400)
    a = np.where(x < 0.35, 20 * np.sin(np.pi * x / 0.35) ** 2, 0) + \
        np.where((x > 0.35) & (x < 0.45), 6 * np.sin(np.pi * (x - 0.35) / 0.1) ** 2, 0)
    ev = key_events(x, a + rng.normal(0, 0.1, x.size).clip(0), collapse="trough", refine=False)
    assert ev.t_max_s == pytest.approx(0.175, abs=0.01)
    assert ev.t_collapse_s == pytest.approx(0.35, abs=0.01)
    assert ev.has_rebound and ev.t_rebound_s == pytest.approx(0.40, abs=0.01)
    # without a trough or a zero after the maximum there is no collapse
    grow = key_events(x, 1 + x, collapse="trough")
    assert np.isnan(grow.t_collapse_s) and not grow.has_rebound


def test_bad_values():
    with pytest.raises(PhysicsError, match="R0"):
        rp.solve(0.0, lambda t: 1e5, 1e-3)
    with pytest.raises(PhysicsError, match="R0"):
        rp.travelling_population(np.array([1e-4, -1e-4]), sigma=0.5)
    with pytest.raises(PhysicsError, match="rho"):
        rp.Fluid(rho=-1.0)
    with pytest.raises(PhysicsError, match="pG0"):
        rp.solve(1e-4, lambda t: 1000.0, 1e-3, fluid=rp.Fluid(surface_tension=0.0))
    with pytest.raises(InputError):
        rp.effective_sigma(0.97, 0.66, -0.52, mode="bogus")
    with pytest.raises(InputError, match="measured"):
        rp.fit_R0(pd.DataFrame({"x": [1]}), sigma=0.5)
    two = pd.DataFrame({"bubble": [0] * 3 + [1] * 3, "x_c": [0.1, 0.11, 0.12, 0.3, 0.31, 0.32],
                        "area_mm2": [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]})
    with pytest.raises(InputError, match="objective"):
        rp.fit_R0(two, sigma=0.5, objective="bogus")
    with pytest.raises(InputError, match="overlap"):      # disjoint ranges: no median curve
        rp.fit_R0(two, sigma=0.5)
    with pytest.raises(InputError):
        key_events([0, 1, 0.5], [1, 2, 3], collapse="trough")
    with pytest.raises(InputError, match="collapse"):
        key_events([0, 1, 2], [1, 2, 1], collapse="bogus")


@settings(max_examples=12, deadline=None, derandomize=True)
@given(R0=st.floats(1e-5, 1e-3), amp=st.floats(-0.9, 300.0), t_on=st.floats(0.0, 0.5))
def test_property_no_nan_positive_radius(R0, amp, t_on):
    p0 = 1e5
    tc = rp.rayleigh_collapse_time(R0, p0, rho=998.2)

    def p(t):
        return p0 * (1 + amp * (t > t_on * tc) * (t < (t_on + 1) * tc))

    r = rp.solve(R0, p, 3 * tc, rtol=1e-6, atol=1e-8)
    assert np.all(np.isfinite(r.R)) and np.all(np.isfinite(r.Rdot)) and np.all(r.R > 0)
    assert r.t[-1] == pytest.approx(3 * tc, rel=1e-9)
