"""Tests of cavilib.features: key events and Table 4 features on analytic life cycles."""
import numpy as np
import pandas as pd
import pytest

from cavilib import features
from cavilib.errors import InputError
from cavilib.features import (bubble_features, correlation_matrix, correlations,
                              distribution_summary, key_events, speed_curve)

FPS = 11000.0


def _life(A=25.0, B=6.0, T1=2.03e-3, T2=0.77e-3, floor=0.5, fps=FPS, u=8.0, x0=20.0):
    """Growth-collapse A sin^2 over T1, then a rebound B sin^2 over T2, on a floor [mm2]."""
    t = np.arange(1, int((T1 + T2) * fps) + 1) / fps
    a = floor + np.where(t < T1, A * np.sin(np.pi * t / T1) ** 2,
                         B * np.sin(np.pi * (t - T1) / T2) ** 2)
    x = x0 + u * 1e3 * t                      # [mm], u [m/s]
    return pd.DataFrame({"t_s": t, "area_mm2": a, "x_mm": x, "y_mm": 3.0})


@pytest.mark.parametrize("fps", [FPS, 4 * FPS])
def test_key_events_analytic_cycle_within_2_percent(fps):
    life = _life(fps=fps)
    T1, T2, A, B, fl = 2.03e-3, 0.77e-3, 25.0, 6.0, 0.5
    ev = key_events(life["t_s"], life["area_mm2"])
    assert ev.has_rebound
    assert ev.area_max_mm2 == pytest.approx(A + fl, rel=0.02)
    assert ev.t_max_s == pytest.approx(T1 / 2, rel=0.02)
    assert ev.t_collapse_s == pytest.approx(T1, rel=0.02)
    assert ev.t_rebound_s == pytest.approx(T1 + T2 / 2, rel=0.02)
    assert ev.area_rebound_mm2 == pytest.approx(B + fl, rel=0.02)


@pytest.mark.parametrize("fps", [FPS, 4 * FPS])
def test_bubble_features_analytic_cycle(fps):
    life = _life(fps=fps)
    T1, T2, A, B = 2.03e-3, 0.77e-3, 25.0, 6.0
    t0, t_end = life["t_s"].iloc[0], life["t_s"].iloc[-1]
    f = bubble_features(life).iloc[0]
    assert f["max_area_mm2"] == pytest.approx(A + 0.5, rel=0.02)
    assert f["max_rebound_area_mm2"] == pytest.approx(B + 0.5, rel=0.02)
    assert f["growth_time_s"] == pytest.approx(T1 / 2 - t0, rel=0.02)
    assert f["collapse_time_s"] == pytest.approx(T1 / 2, rel=0.02)
    # the rebound rise is ~4 frames long at 11 kHz and the collapse minimum is asymmetric
    # (different curvature either side), so at 11 kHz allow 0.15 frame; 2 % at 44 kHz
    assert f["rebound_time_s"] == pytest.approx(T2 / 2, rel=0.02, abs=0.15 / fps)
    assert f["lifetime_s"] == pytest.approx(t_end - t0)
    assert f["speed_m_s"] == pytest.approx(8.0, rel=1e-9)
    assert f["n_speed_samples"] >= 3


def test_no_rebound_gives_zeros_and_linear_growth_slope():
    t = np.arange(40) / FPS
    a = np.where(t <= t[25], 1.0 + 2.0e4 * t, 1.0 + 2.0e4 * t[25] - 2.0e4 * (t - t[25]))
    life = pd.DataFrame({"t_s": t, "area_mm2": a, "x_c": 0.1 + 0.04 * t / t[-1]})
    f = bubble_features(life).iloc[0]
    assert not f["has_rebound"]
    assert f["max_rebound_area_mm2"] == 0.0 and f["rebound_time_s"] == 0.0
    assert f["growth_slope_mm2_s"] == pytest.approx(2.0e4, rel=1e-9)
    assert f["growth_time_s"] == pytest.approx(t[25])
    assert f["collapse_time_s"] == pytest.approx(t[-1] - t[25])
    # x_c scaled by the 200 mm chord: 8 mm over the life
    assert f["speed_m_s"] == pytest.approx(0.2 * 0.04 * 1e3 / 1e3 / t[-1], rel=1e-6)


def test_speed_curve_flags_shape_change_and_post_collapse():
    life = _life()
    # centroid jumps after the collapse (fragmentation), which must not enter the speed
    x = life["x_mm"].to_numpy().copy()
    x[life["t_s"] > 2.03e-3] += 5.0
    sc = speed_curve(life.assign(x_mm=x))
    assert not sc.loc[sc["t_s"] > 2.03e-3, "reliable"].any()
    near_max = (sc["t_s"] - 2.03e-3 / 2).abs() < 1e-4
    assert sc.loc[near_max, "reliable"].all()
    assert not sc["reliable"].iloc[0]          # fast early growth: unreliable
    np.testing.assert_allclose(sc.loc[sc["reliable"], "speed_m_s"], 8.0)


def test_features_of_many_bubbles_from_tracks_table():
    lives = [_life(A=a, T1=t1, u=u).assign(bubble=i)
             for i, (a, t1, u) in enumerate([(20, 2.0e-3, 7.5), (30, 2.4e-3, 8.2),
                                             (15, 1.8e-3, 8.0)])]
    tracks = pd.concat(lives, ignore_index=True).sample(frac=1.0, random_state=0)
    tracks["interpolated"] = False
    f = bubble_features(tracks)
    assert list(f.index) == [0, 1, 2]
    np.testing.assert_allclose(f["max_area_mm2"], [20.5, 30.5, 15.5], rtol=0.02)
    np.testing.assert_allclose(f["speed_m_s"], [7.5, 8.2, 8.0], rtol=1e-9)


def test_correlations_ransac_recovers_clean_relation():
    rng = np.random.default_rng(1)
    n = 400
    x = rng.normal(10, 2, n)
    y = 3.0 * x + rng.normal(0, 0.6, n)                 # r ~ 0.995 without outliers
    out = rng.choice(n, 40, replace=False)
    y[out] = rng.uniform(0, 60, 40)
    z = rng.normal(size=n)
    F = pd.DataFrame({"max_area_mm2": x, "lifetime_s": y, "speed_m_s": z})
    tidy = correlations(F)
    row = tidy[(tidy.feature_a == "max_area_mm2") & (tidy.feature_b == "lifetime_s")].iloc[0]
    clean = np.corrcoef(np.delete(x, out), np.delete(y, out))[0, 1]
    assert row.r_all < 0.8
    assert row.r_ransac == pytest.approx(clean, abs=0.01)
    assert 0.85 * n <= row.n_inliers <= n - 30 and row.n_all == n
    assert set(tidy.columns) == {"feature_a", "feature_b", "r_all", "r_ransac", "n_all",
                                 "n_inliers"}
    M = correlation_matrix(F)
    assert M.shape == (3, 3) and np.allclose(np.diag(M), 1.0) and np.allclose(M, M.T)
    assert M.loc["max_area_mm2", "lifetime_s"] == pytest.approx(np.corrcoef(x, y)[0, 1])
    # symmetric in the pair order
    t2 = correlations(F[["lifetime_s", "max_area_mm2"]])
    assert t2.r_ransac.iloc[0] == pytest.approx(row.r_ransac, abs=1e-9)


def test_distribution_summary_matches_closed_forms():
    F = pd.DataFrame({"max_area_mm2": [1.0, 2.0, 3.0, 10.0], "speed_m_s": [8.0, 8.0, 7.0, 9.0]})
    s = distribution_summary(F)
    assert s.loc["max_area_mm2", "mean"] == 4.0 and s.loc["max_area_mm2", "median"] == 2.5
    assert s.loc["speed_m_s", "std"] == pytest.approx(np.std([8, 8, 7, 9], ddof=1))
    assert s.loc["max_area_mm2", "skew"] > 1.0 and abs(s.loc["speed_m_s", "skew"]) < 1e-12


def test_bad_inputs():
    life = _life()
    with pytest.raises(InputError, match="area_mm2"):
        bubble_features(life.drop(columns="area_mm2"))
    with pytest.raises(InputError, match="x_mm"):
        speed_curve(life.drop(columns=["x_mm", "y_mm"]))
    with pytest.raises(InputError, match="increasing"):
        key_events([0.0, 2.0, 1.0], [1.0, 2.0, 1.0])
    with pytest.raises(InputError, match="length"):
        key_events([0.0, 1.0, 2.0], [1.0, 2.0])
    with pytest.raises(InputError, match="smooth"):
        key_events(life.t_s, life.area_mm2, smooth=0)
    with pytest.raises(InputError, match="NaN"):
        key_events([0.0, 1.0, 2.0], [1.0, np.nan, 1.0])
    with pytest.raises(InputError, match="'nope'"):
        correlations(pd.DataFrame({"a": [1.0, 2.0]}), columns=["a", "nope"])


def _noisy_life(rng, *, n_rebounds, gaps=(), noise=0.15):
    """A growth, a collapse and n damped rebounds sampled at 11 kHz, with white area noise."""
    t = np.arange(0, 0.004 + 0.0012 * n_rebounds, 1 / 11000)
    a = 20 * np.sin(np.pi * np.clip(t / 0.004, 0, 1)) ** 2
    for k in range(n_rebounds):
        t0 = 0.004 + 0.0012 * k
        a = a + 8 * 0.6**k * np.sin(np.pi * np.clip((t - t0) / 0.0012, 0, 1)) ** 2
    a = a + noise * rng.standard_normal(t.size)
    for g in gaps:
        a[g] = np.nan
    return a


def test_rebounds_counted_from_regrowth_above_the_noise():
    rng = np.random.default_rng(3)
    for n in (0, 1, 2):
        a = _noisy_life(rng, n_rebounds=n)
        assert features.rebound_count(a)["n_rebounds"] == n
    # the noise estimate recovers the white noise added
    a = _noisy_life(rng, n_rebounds=1, noise=0.3)
    s_abs, s_rel = features.area_noise(a)
    assert s_abs == pytest.approx(0.3, rel=0.3) and s_rel < 0.03
    # multiplicative noise (3 %) is a relative noise: large bubbles wobble more, not rebound
    b = np.abs(_noisy_life(rng, n_rebounds=1, noise=0.0)) * (1 + 0.03 * rng.standard_normal(a.size))
    s_abs, s_rel = features.area_noise(b)
    assert s_rel == pytest.approx(0.03, rel=0.35)
    assert features.rebound_count(b)["n_rebounds"] == 1


def test_gaps_and_zeros_are_not_minima():
    rng = np.random.default_rng(4)
    a = _noisy_life(rng, n_rebounds=0, gaps=(12, 13, 20, 30, 31, 32))
    a[25] = 0.0                                     # an undetected frame reported as zero
    assert features.rebound_count(a)["n_rebounds"] == 0
    a1 = _noisy_life(rng, n_rebounds=1, gaps=(10, 11, 40))
    r = features.rebound_count(a1)
    assert r["n_rebounds"] == 1 and r["i_collapse"] is not None
    assert np.nanargmax(a1) < r["i_collapse"] < r["i_rebounds"][0]


def test_a_single_frame_dip_is_not_a_collapse_and_rebound():
    rng = np.random.default_rng(5)
    a = _noisy_life(rng, n_rebounds=0, noise=0.05)
    k = int(np.argmax(a)) + 5
    a[k] *= 0.4                                     # one frame in which part of the bubble was lost
    assert features.rebound_count(a)["n_rebounds"] == 0
    assert features.rebound_count(a, min_samples=1)["n_rebounds"] == 1
