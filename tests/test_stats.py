"""Tests of cavilib.stats on synthetic cavity tables with a known chordwise law."""
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import InputError, ParamsError
from cavilib.stats import (DISTRIBUTION_COLUMNS, Occupancy, area_ratio, chordwise_distribution,
                           collapse_region, ica_tca, instantaneous_area, occupancy,
                           occupancy_extent, occupancy_init, occupancy_merge, occupancy_update,
                           total_cavitation_area, total_extent)

X0, X_PEAK, X_DROP, X_END = 0.05, 0.30, 0.36, 0.43


def law(x):
    """Median cavity area [mm2]: growth 2 -> 25, collapse 25 -> 0.5, rebounds of 2 mm2."""
    x = np.asarray(x, float)
    grow = 2.0 + (25.0 - 2.0) * (x - X0) / (X_PEAK - X0)
    drop = 25.0 + (0.5 - 25.0) * (x - X_PEAK) / (X_DROP - X_PEAK)
    return np.where(x < X_PEAK, grow, np.where(x < X_DROP, drop, 2.0))


@pytest.fixture(scope="module")
def cavities():
    rng = np.random.default_rng(42)
    x = rng.uniform(X0, X_END, 60_000)
    area = law(x) * rng.lognormal(0.0, 0.25, x.size)  # the noise has median 1
    return pd.DataFrame({"x_c": x, "area_mm2": area, "frame": rng.integers(0, 2000, x.size)})


def test_chordwise_median_recovers_law(cavities):
    d = chordwise_distribution(cavities)
    assert list(d.columns) == DISTRIBUTION_COLUMNS
    assert len(d) == 50
    assert d["n"].sum() == len(cavities)
    mid = d["x_c_mid"].to_numpy()
    smooth = ((mid > 0.065) & (mid < 0.335)) | ((mid > 0.385) & (mid < 0.415))
    assert smooth.sum() >= 15
    np.testing.assert_allclose(d.loc[smooth, "median"], law(mid[smooth]), rtol=0.04)
    # quartiles of a lognormal(0, 0.25) factor, exp(+-0.6745 * 0.25), where the law is nearly
    # constant within a bin (the slow growth and the rebound plateau)
    smooth = smooth & ~((mid > 0.29) & (mid < 0.37))
    np.testing.assert_allclose(d.loc[smooth, "q75"] / d.loc[smooth, "median"],
                               np.exp(0.6745 * 0.25), rtol=0.04)
    np.testing.assert_allclose(d.loc[smooth, "q25"] / d.loc[smooth, "median"],
                               np.exp(-0.6745 * 0.25), rtol=0.04)
    # mean of the lognormal factor is exp(sigma^2 / 2)
    np.testing.assert_allclose(d.loc[smooth, "mean"] / law(mid[smooth]), np.exp(0.25 ** 2 / 2),
                               rtol=0.04)
    # empty bins: n = 0 and NaN statistics
    empty = (mid < 0.04) | (mid > 0.44)
    assert (d.loc[empty, "n"] == 0).all() and d.loc[empty, "median"].isna().all()


def test_min_count_blanks_sparse_bins():
    df = pd.DataFrame({"x_c": [0.11, 0.12, 0.13, 0.51, 0.52], "area_mm2": [1.0, 2.0, 3.0, 4, 5]})
    d = chordwise_distribution(df, bins=np.linspace(0, 1, 11), min_count=3)
    assert d.loc[1, "n"] == 3 and d.loc[1, "median"] == 2.0 and d.loc[1, "mean"] == 2.0
    assert d.loc[5, "n"] == 2 and np.isnan(d.loc[5, "median"])
    # x_c exactly at the last edge is counted in the last bin
    d2 = chordwise_distribution(pd.DataFrame({"x_c": [1.0], "area_mm2": [3.0]}), min_count=1)
    assert d2["n"].iloc[-1] == 1


def test_total_extent(cavities):
    lo, hi = total_extent(cavities)
    span = X_END - X0
    assert lo == pytest.approx(X0 + 0.005 * span, abs=0.002)
    assert hi == pytest.approx(X_END - 0.005 * span, abs=0.002)
    lo0, hi0 = total_extent(cavities, quantiles=(0.0, 1.0))
    assert lo0 == cavities["x_c"].min() and hi0 == cavities["x_c"].max()


def test_collapse_region_recovered(cavities):
    start, end = collapse_region(cavities)
    assert start == pytest.approx(X_PEAK, abs=0.01)
    assert end == pytest.approx(X_DROP, abs=0.01)
    # the rule on an exact piecewise-linear median: returns the drop itself
    x = np.linspace(0.005, 0.995, 100)
    m = np.interp(x, [0.0, 0.4, 0.5, 0.6, 1.0], [1.0, 10.0, 0.0, 0.0, 0.0])
    dist = pd.DataFrame({"x_c_mid": x, "median": m})
    s, e = collapse_region(None, distribution=dist)
    assert s == pytest.approx(0.4, abs=0.006) and e == pytest.approx(0.5, abs=1e-9)


def test_collapse_region_errors(cavities):
    with pytest.raises(ParamsError, match="low_fraction"):
        collapse_region(cavities, low_fraction=1.5)
    rising = pd.DataFrame({"x_c": np.linspace(0.01, 0.99, 500),
                           "area_mm2": np.linspace(1, 50, 500)})
    with pytest.raises(InputError, match="last populated bin"):
        collapse_region(rising)


def _constructed():
    area = np.arange(1.0, 11.0)                       # 10 points, 1..10 mm2, total 55
    x_c = np.linspace(0.1, 0.55, 10)
    frames = np.zeros((4, 10), bool)
    frames[0, [0, 1]] = True                          # 3 mm2
    frames[1, [1, 2, 3]] = True                       # 9 mm2
    frames[2, []] = True                              # 0 mm2
    frames[3, [3, 7]] = True                          # 12 mm2
    return area, x_c, frames                          # union {0,1,2,3,7}: 1+2+3+4+8 = 18 mm2


def test_area_ratio_exact_on_constructed_case():
    area, x_c, frames = _constructed()
    occ = occupancy(iter(frames), area)
    assert isinstance(occ, Occupancy) and occ.n_frames == 4
    np.testing.assert_array_equal(occ.count, [1, 2, 1, 2, 0, 0, 0, 1, 0, 0])
    assert total_cavitation_area(occ) == 18.0
    np.testing.assert_array_equal(occ.instantaneous_mm2, [3.0, 9.0, 0.0, 12.0])
    np.testing.assert_allclose(area_ratio(occ.instantaneous_mm2, occ.total_mm2),
                               [3 / 18, 9 / 18, 0.0, 12 / 18], rtol=0, atol=1e-15)
    assert ica_tca(occ) == pytest.approx(24 / 18 / 4, abs=1e-15)
    assert instantaneous_area(frames[1], area) == 9.0
    np.testing.assert_array_equal(instantaneous_area(frames, area), [3, 9, 0, 12])


def test_streaming_block_and_merge_agree():
    area, _, frames = _constructed()
    one = occupancy(iter(frames), area)
    block = occupancy(frames, area)
    merged = occupancy_merge(occupancy_update(occupancy_init(area), frames[:2]),
                             occupancy(iter(frames[2:]), area))
    for o in (block, merged):
        np.testing.assert_array_equal(o.count, one.count)
        np.testing.assert_array_equal(o.instantaneous_mm2, one.instantaneous_mm2)
    # updates return new objects; the old one is unchanged
    occ0 = occupancy_init(area)
    occ1 = occupancy_update(occ0, frames[0])
    assert occ0.n_frames == 0 and occ0.count.sum() == 0 and occ1.n_frames == 1


def test_occupancy_extent():
    area, x_c, frames = _constructed()
    occ = occupancy(frames, area)
    assert occupancy_extent(occ.count, x_c, n_frames=occ.n_frames) == (x_c[0], x_c[7])
    # points covered in only 1 of 4 frames (25 %) are dropped with min_fraction=0.25
    assert occupancy_extent(occ.count, x_c, n_frames=4, min_fraction=0.25) == (x_c[1], x_c[3])
    with pytest.raises(InputError, match="min_fraction"):
        occupancy_extent(occ.count, x_c, n_frames=4, min_fraction=0.6)


def test_error_paths():
    area, x_c, frames = _constructed()
    with pytest.raises(InputError, match="total_cavitation_area_mm2"):
        area_ratio([1.0], 0.0)
    with pytest.raises(InputError, match="exceeds"):
        area_ratio([20.0], 18.0)
    with pytest.raises(InputError, match="member"):
        occupancy_update(occupancy_init(area), frames[0, :5])
    with pytest.raises(InputError, match="boolean"):
        occupancy_update(occupancy_init(area), frames[0].astype(int))
    with pytest.raises(InputError, match="no frames"):
        ica_tca(occupancy_init(area))
    with pytest.raises(InputError, match="area_mm2"):
        chordwise_distribution(pd.DataFrame({"x_c": [0.1]}))
    with pytest.raises(ParamsError, match="bins"):
        chordwise_distribution(pd.DataFrame({"x_c": [0.1], "area_mm2": [1.0]}), bins=[0.5, 0.1])
    with pytest.raises(ParamsError, match="quantiles"):
        total_extent(pd.DataFrame({"x_c": [0.1]}), quantiles=(0.9, 0.1))


def test_occupancy_profile_and_collapse_of_a_sheet():
    """A sheet from x/c 0.22 to 0.70 in every frame plus growing bubbles upstream: the per-cavity
    median puts the sheet at its centroid (0.46); the occupancy profile collapses at its end."""
    from cavilib.stats import occupancy_profile
    x = np.repeat(np.linspace(0.0, 0.85, 341), 20)          # 20 span points per chord station
    area = np.full(x.size, 0.05)
    rng = np.random.default_rng(3)
    occ = occupancy_init(area)
    rows = []
    for f in range(40):
        member = (x > 0.22) & (x < 0.70 + rng.normal(0, 0.005))
        xb = rng.uniform(0.05, 0.22, 6)                      # single bubbles upstream
        for xc in xb:
            member |= (np.abs(x - xc) < 0.004) & (rng.random(x.size) < 0.3)
        occ = occupancy_update(occ, member)
        rows += [{"x_c": xc, "area_mm2": 1 + 10 * xc} for xc in xb]
        rows.append({"x_c": 0.46, "area_mm2": float(area[member & (x > 0.2)].sum())})
    prof = occupancy_profile(occ, x, bins=np.linspace(0, 1, 51))
    assert list(prof.columns) == ["x_c_lo", "x_c_hi", "x_c_mid", "occupancy", "count"]
    inside = (prof.x_c_mid > 0.24) & (prof.x_c_mid < 0.68)
    np.testing.assert_allclose(prof.loc[inside, "occupancy"], 1.0)
    assert prof.loc[prof.x_c_mid > 0.86, "occupancy"].isna().all()   # no surface there
    s, e = collapse_region(distribution=prof, value_column="occupancy")
    assert 0.66 <= s < e <= 0.74
    s_med, _ = collapse_region(pd.DataFrame(rows), min_count=1)
    assert s_med < 0.5                                        # the centroid artefact
    with pytest.raises(InputError, match="same surface grid"):
        occupancy_profile(occ, x[:-1])
    with pytest.raises(InputError, match="Occupancy"):
        occupancy_profile(np.zeros(3), x[:3])
    with pytest.raises(InputError, match="lacks column"):
        collapse_region(distribution=prof)
