"""cavilib.robust: closed-form answers of the robust estimators."""
import numpy as np
import pytest

from cavilib import robust


def test_mad_of_a_normal_sample_is_its_sigma():
    rng = np.random.default_rng(0)
    x = rng.normal(5.0, 2.0, 200_000)
    assert robust.mad(x) == pytest.approx(2.0, rel=0.01)
    assert robust.mad([1.0, 2.0, 3.0, 4.0, 100.0]) == pytest.approx(1.4826)
    med, s = robust.robust_scale([3.0, 3.0, 3.0, 3.0, 5.0])      # MAD 0: the std
    assert med == 3.0 and s == pytest.approx(np.std([3.0, 3.0, 3.0, 3.0, 5.0]))


def test_trimmed_lstsq_drops_the_outliers_and_recovers_the_line():
    x = np.linspace(0, 10, 50)
    rng = np.random.default_rng(1)
    y = 0.5 - 1.5 * x + rng.normal(0, 0.01, 50)
    # outliers that leave the first (ordinary) fit unbiased: zero sum and zero first moment
    y[[10, 24, 25, 39]] += [4.0, -4.0, -4.0, 4.0]
    M = np.column_stack([np.ones_like(x), x])
    coef, keep = robust.trimmed_lstsq(M, y)
    assert coef == pytest.approx([0.5, -1.5], abs=0.01)
    assert not keep[[10, 24, 25, 39]].any()
    assert keep.sum() >= 50 - 4 - 4          # each refit's sigma is smaller: a few tail points go
    # the threshold applies to |r| (not |r - median r|): when the first fit is pulled so far
    # that no residual is within k sigmas, it is returned as it is, with every point kept
    y2 = y.copy()
    y2[[10, 24, 25, 39]] = y[[10, 24, 25, 39]] + [4.0, 4.0, 4.0, 4.0]
    c2, k2 = robust.trimmed_lstsq(M, y2)
    assert k2.all() and c2 == pytest.approx(np.linalg.lstsq(M, y2, rcond=None)[0])


def test_l1_lstsq_is_the_median():
    y = np.array([1.0, 2.0, 3.0, 10.0, 50.0])
    coef, inl = robust.l1_lstsq(np.ones((5, 1)), y)
    assert coef[0] == pytest.approx(3.0, abs=1e-3)            # the median of y
    # residuals -2, -1, 0, 7, 47: sigma = 1.4826 x 2, inliers within 8.9
    assert inl.tolist() == [True, True, True, True, False]


def test_ransac_line_finds_the_outliers_in_either_variable():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 10, 100)
    y = 2.0 * x + 1.0 + rng.normal(0, 0.1, 100)
    y[:5] += 15.0
    inl = robust.ransac_line(x, y, rng=np.random.default_rng(0))
    assert not inl[:5].any() and inl[5:].mean() > 0.95
    # symmetric in x and y
    inl_t = robust.ransac_line(y, x, rng=np.random.default_rng(0))
    assert not inl_t[:5].any()
    assert robust.ransac_line(np.ones(5), np.arange(5.0)).all()  # no spread: all kept
