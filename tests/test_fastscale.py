"""cavilib.fastscale: the fast-stereo pairing and the scale / position fits recover known maps."""
import doctest

import numpy as np
import pandas as pd
import pytest

from cavilib import fastscale
from cavilib.errors import InputError
from cavilib.fastscale import (apply_calibration, apply_similarity, best_similarity,
                               fit_position, fit_scale, match_instants, pair_with_stereo)


def _scene(rng, *, a=0.3 * np.exp(0.2j), b=-60 + 5j, refl=False, n_inst=30, k_mm2_px=0.09):
    """Fast detections and stereo cavities related by a known similarity (stereo frame k =
    fast frame 10 k), each instant with 3-7 bubbles, the stereo side with 0.05 mm noise and
    one clutter cavity per instant."""
    det, cav = [], []
    for k in range(n_inst):
        n = int(rng.integers(3, 8))
        xy = np.column_stack([rng.uniform(20, 300, n), rng.uniform(20, 180, n)])
        a_px = rng.uniform(30, 400, n)
        w = apply_similarity(xy, a, b, refl) + rng.normal(0, 0.05, (n, 2))
        det.append(pd.DataFrame({"frame": 10 * k, "x_px": xy[:, 0], "y_px": xy[:, 1],
                                 "area_px": a_px, "touches_border": False}))
        extra = apply_similarity(np.array([[rng.uniform(20, 300), rng.uniform(20, 180)]]),
                                 a, b, refl)
        w = np.vstack([w, extra])
        area = np.r_[k_mm2_px * a_px, 3.0]
        cav.append(pd.DataFrame({"frame": k, "centroid_x_mm": w[:, 0], "centroid_y_mm": w[:, 1],
                                 "area_mm2": area, "x_c": (w[:, 0] + 60) / 200}))
    # fast frames between the stereo instants (not paired)
    det.append(pd.DataFrame({"frame": 5, "x_px": [100.0], "y_px": [50.0], "area_px": [50.0],
                             "touches_border": False}))
    return (pd.concat(det, ignore_index=True), pd.concat(cav, ignore_index=True))


@pytest.mark.parametrize("refl", [False, True])
def test_best_similarity_recovers_the_map(refl):
    rng = np.random.default_rng(3)
    a, b = 0.3 * np.exp(0.2j), -60 + 5j
    det, cav = _scene(rng, a=a, b=b, refl=refl)
    d = det[det["frame"] % 10 == 0].assign(stereo_frame=lambda x: x["frame"] // 10)
    a_hat, b_hat, r_hat = best_similarity(d, cav, gate_mm=3.0)
    assert r_hat == refl
    # a two-point hypothesis from noisy stereo centroids: within 2 % and 1 mm (the homography
    # and the polynomial refine it)
    assert abs(a_hat - a) < 0.02 * abs(a)
    assert abs(b_hat - b) < 1.0


def test_pair_with_stereo_pairs_every_true_bubble():
    rng = np.random.default_rng(4)
    det, cav = _scene(rng)
    pairs, report = pair_with_stereo(det, cav, stereo_every=10, pair_gate_mm=1.0,
                                     position_degree=1, min_pairs=12)
    n_true = int((det["frame"] % 10 == 0).sum())
    assert report["n_pairs"] == len(pairs) == n_true          # clutter and frame 5 unpaired
    assert report["median_residual_mm"] < 0.1
    # each pair is the right one: the area ratio is the true 0.09 mm2/px
    assert np.allclose(pairs["area_mm2"] / pairs["area_px"], 0.09)
    assert (pairs["frame"] == 10 * pairs["stereo_frame"]).all()
    H = np.array(report["homography"])
    assert H[2, 2] == pytest.approx(1.0)


def test_pair_with_stereo_needs_synchronous_frames():
    rng = np.random.default_rng(5)
    det, cav = _scene(rng, n_inst=5)
    with pytest.raises(InputError, match="stereo_every"):
        pair_with_stereo(det[det["frame"] == 5], cav, stereo_every=10)


def test_match_instants_stays_within_each_instant():
    pred = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    target = np.array([[0.1, 0.0], [10.2, 0.0], [0.0, 0.3]])
    di, ci, dist = match_instants(pred, np.array([0, 0, 1]), target, np.array([0, 0, 1]), 1.0)
    assert sorted(zip(di.tolist(), ci.tolist())) == [(0, 0), (1, 1), (2, 2)]
    assert np.allclose(np.sort(dist), [0.1, 0.2, 0.3])


def test_fit_scale_recovers_edge_offset():
    # a rim of 1 px around every region: sqrt(A_px) = sqrt(A_true_px) + 1
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 300, 300), rng.uniform(0, 200, 300)
    true_px = rng.uniform(10, 400, 300)
    a_px = (np.sqrt(true_px) + 1.0) ** 2
    pairs = pd.DataFrame({"x_px": x, "y_px": y, "area_px": a_px,
                          "area_mm2": 0.15 * true_px * (1 + 0.03 * rng.standard_normal(300))})
    plain = fit_scale(pairs, degree=0)
    f = fit_scale(pairs, degree=0, fit_edge=True)
    assert f.edge_px == pytest.approx(1.0, abs=0.15)
    assert f.coefficient_mm2_px == pytest.approx(0.15, rel=0.03)
    assert f.scatter_pct < 4.0 < plain.scatter_pct
    assert np.allclose(f.area_mm2(a_px, x, y), 0.15 * true_px, rtol=0.05)


def test_fit_scale_recovers_known_polynomial():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 300, 200), rng.uniform(0, 200, 200)
    k = 0.15 * np.exp(0.1 * (x - 150) / 150)
    a_px = rng.uniform(20, 200, 200)
    pairs = pd.DataFrame({"x_px": x, "y_px": y, "area_px": a_px,
                          "area_mm2": a_px * k * (1 + 0.02 * rng.standard_normal(200))})
    pairs.loc[:9, "area_mm2"] *= 3.0                            # outliers (agglomerates)
    f = fit_scale(pairs, degree=1, centre_px=(150.0, 100.0), norm_px=150.0)
    assert f.coefficient_mm2_px == pytest.approx(0.15, rel=0.01)
    assert np.allclose(f.mm2_per_px(x, y), k, rtol=0.02)
    assert f.scatter_pct < 3.0


def test_fit_position_and_apply_calibration_recover_a_quadratic_map():
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 300, 150), rng.uniform(0, 200, 150)
    xm = -90 + 0.35 * x + 2e-4 * x ** 2
    ym = 0.33 * y - 1e-4 * x * y
    pairs = pd.DataFrame({"x_px": x, "y_px": y, "x_mm": xm, "y_mm": ym, "x_c": xm / 200 + 0.45})
    pairs.loc[:4, "x_mm"] += 20.0                               # wrong pairs
    f = fit_position(pairs, degree=2)
    assert f.rms["y_mm"] < 1e-9 and f.rms["x_mm"] < 1e-9
    rows = pd.DataFrame({"x_px": [10.0, 250.0], "y_px": [20.0, 150.0], "area_px": [100.0, 50.0]})
    s = fit_scale(pd.DataFrame({"x_px": x, "y_px": y, "area_px": 100.0, "area_mm2": 12.0}),
                  degree=0)
    out = apply_calibration(rows, s, f)
    assert "x_mm" not in rows                                   # input not modified
    assert np.allclose(out["x_mm"], -90 + 0.35 * rows["x_px"] + 2e-4 * rows["x_px"] ** 2)
    assert np.allclose(out["area_mm2"], 0.12 * rows["area_px"])


def test_bad_inputs():
    with pytest.raises(InputError, match="columns"):
        fit_scale(pd.DataFrame({"x_px": [1.0]}))
    few = pd.DataFrame({"x_px": [1.0, 2, 3], "y_px": [1.0, 2, 3], "area_px": [1.0, 2, 3],
                        "area_mm2": [1.0, 2, 3]})
    with pytest.raises(InputError, match="too few"):
        fit_scale(few)
    with pytest.raises(InputError, match="non-positive"):
        fit_scale(few.assign(area_mm2=[1.0, 0.0, 1.0]))
    with pytest.raises(InputError, match="columns"):
        fit_position(few)


def test_examples_run():
    from cavilib import robust, tracking
    for mod in (fastscale, robust, tracking):
        res = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert res.attempted > 0 and res.failed == 0, mod.__name__
