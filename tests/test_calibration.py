"""Tests of cavilib.calibration: a synthetic stereo rig calibrated back to its truth, detection on
rendered chessboards, held-out statistics against closed forms, model ranking, save/load."""
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from cavilib import calibration as cal
from cavilib import optics as op
from cavilib.errors import InputError, ParamsError

INNER = (9, 6)
SQUARE = 5.0
SIZE = (1280, 800)


# ------------------------------------------------------------------------------------------
# synthetic rig and board poses
# ------------------------------------------------------------------------------------------

def _rig():
    """Two cameras 450 mm from the origin, +-10 deg convergent, f ~ 2400 px, mild distortion."""
    cams = []
    for s, name, K, d in (
            (-1, "cam1", [[2400.0, 0, 645.0], [0, 2402.0, 396.0], [0, 0, 1]],
             [-0.06, 0.12, 2e-4, -1e-4, 0.0]),
            (1, "cam2", [[2410.0, 0, 632.0], [0, 2409.0, 404.0], [0, 0, 1]],
             [-0.04, 0.08, -1e-4, 2e-4, 0.0])):
        a = np.deg2rad(10.0)
        R, T = op.look_at(450.0 * np.array([s * np.sin(a), 0.0, np.cos(a)]), [0.0, 0.0, 0.0])
        cams.append(op.Camera(K=K, dist=d, R=R, T=T, image_size=SIZE, name=name))
    return cams


def _rot(axis_angle):
    R, _ = cv2.Rodrigues(np.asarray(axis_angle, float))
    return R


def _poses(rng, n, cams, window=None, margin=15.0):
    """n board poses in a 200 x 100 x 40 mm volume, tilts up to 35 deg, fully visible in both."""
    obj = cal.board_object_points(INNER, SQUARE)
    c = obj.mean(axis=0)
    X_list, px = [], ([], [])
    while len(X_list) < n:
        t = rng.uniform([-100, -50, -20], [100, 50, 20])
        ax = np.r_[rng.normal(size=2), 0.0]
        ax /= np.linalg.norm(ax)
        R = _rot(ax * np.deg2rad(rng.uniform(0, 35))) \
            @ _rot([0, 0, np.deg2rad(rng.uniform(-20, 20))])
        X = (obj - c) @ R.T + t
        p = [op.project_through_window(X, cam, window) for cam in cams]
        if all(((q > margin) & (q < np.array(SIZE) - margin)).all() for q in p):
            X_list.append(X)
            px[0].append(p[0])
            px[1].append(p[1])
    return obj, X_list, px


def _noisy(rng, px_list, sigma=0.05):
    return [p + rng.normal(0.0, sigma, p.shape) for p in px_list]


def _relative(cams):
    R = cams[1].R @ cams[0].R.T
    return R, cams[1].T - R @ cams[0].T


def _dataset(seed, window, n_train=30, n_test=15):
    rng = np.random.default_rng(seed)
    cams = _rig()
    obj, _, (p1, p2) = _poses(rng, n_train, cams, window)
    _, _, (q1, q2) = _poses(rng, n_test, cams, window)
    return {"cams": cams, "obj": obj, "train": (_noisy(rng, p1), _noisy(rng, p2)),
            "test": (_noisy(rng, q1), _noisy(rng, q2))}


@pytest.fixture(scope="module")
def air():
    return _dataset(1, None)


@pytest.fixture(scope="module")
def water():
    # 16 + 10 pairs keep the 8 calibrations through refraction within a few seconds
    d = _dataset(2, op.Window(z_water_mm=60.0, thickness_mm=40.0), n_train=16, n_test=10)
    calibs, stats = {}, {}
    for m in cal.DISTORTION_MODELS:
        calibs[m] = cal.calibrate_stereo(d["obj"], *d["train"], SIZE, model=m)
        stats[m] = cal.heldout_statistics(
            cal.heldout_errors(calibs[m], d["obj"], *d["test"], square_mm=SQUARE))
    d.update(calibs=calibs, stats=stats, ranking=cal.rank_models(stats))
    return d


@pytest.fixture(scope="module")
def air_calib(air):
    return cal.calibrate_stereo(air["obj"], *air["train"], SIZE, model=1)


# ------------------------------------------------------------------------------------------
# board, models
# ------------------------------------------------------------------------------------------

def test_board_object_points_order():
    b = cal.board_object_points((9, 6), 5.0)
    assert b.shape == (54, 3)
    np.testing.assert_array_equal(b[:3], [[0, 0, 0], [5, 0, 0], [10, 0, 0]])
    np.testing.assert_array_equal(b[9], [0, 5, 0])  # row-major, x fastest
    np.testing.assert_array_equal(b[-1], [40, 25, 0])
    with pytest.raises(ParamsError, match="square_mm"):
        cal.board_object_points((9, 6), -1.0)
    with pytest.raises(ParamsError, match="inner_corners"):
        cal.board_object_points((1, 6), 5.0)


def test_distortion_models_table2():
    m = cal.DISTORTION_MODELS
    assert sorted(m) == list(range(1, 9))
    R, P, T = cv2.CALIB_RATIONAL_MODEL, cv2.CALIB_THIN_PRISM_MODEL, cv2.CALIB_TILTED_MODEL
    expect = {1: 0, 2: R, 3: P, 4: T, 5: R | P, 6: P | T, 7: R | T, 8: R | P | T}
    assert {k: v.flags for k, v in m.items()} == expect
    assert [m[k].n_coeffs for k in range(1, 9)] == [5, 8, 9, 7, 12, 11, 10, 14]
    assert [m[k].n_dist for k in range(1, 9)] == [5, 8, 12, 14, 12, 14, 14, 14]
    assert m[5].name == "polynomial+rational+thin_prism"


# ------------------------------------------------------------------------------------------
# calibration on the synthetic rig
# ------------------------------------------------------------------------------------------

def test_calibration_recovers_rig_without_refraction(air, air_calib):
    c = air_calib
    cams = air["cams"]
    for est, true in ((c.cam1, cams[0]), (c.cam2, cams[1])):
        np.testing.assert_allclose(est.K[[0, 1], [0, 1]], true.K[[0, 1], [0, 1]], rtol=2e-3)
        np.testing.assert_allclose(est.K[:2, 2], true.K[:2, 2], atol=4.0)
        # k1, k2, k3 trade off over this field of view: compare the distortion displacement
        # field [px] (true 1.2-1.7 px at most), not the coefficients
        gx, gy = np.meshgrid(np.linspace(0.1, 0.9, 9) * SIZE[0], np.linspace(0.1, 0.9, 7) * SIZE[1])
        xn = op.undistort_points(np.column_stack([gx.ravel(), gy.ravel()]), true)
        disp = [op.distort_normalized(xn, cam) - (xn @ cam.K[:2, :2].T + cam.K[:2, 2])
                for cam in (est, true)]
        assert np.abs(disp[0] - disp[1]).max() < 0.3
    R, T = _relative(cams)
    assert abs(c.baseline_mm - np.linalg.norm(T)) < 0.2
    np.testing.assert_allclose(c.cam2.T, T, atol=0.5)
    ang = np.rad2deg(np.linalg.norm(cv2.Rodrigues(c.cam2.R @ R.T)[0]))
    assert ang < 0.05
    np.testing.assert_array_equal(c.cam1.R, np.eye(3))
    assert c.rms_px[0] == pytest.approx(0.05 * np.sqrt(2) * np.sqrt(1 - 0.01), rel=0.2)
    assert c.per_image_rms_px.shape == (30, 2)
    assert 0.03 < c.stereo_rms_px < 0.09
    assert c.n_pairs == 30 and c.model == 1 and c.flags & cv2.CALIB_USE_INTRINSIC_GUESS
    # the essential matrix agrees with R, T: E = [T]x R
    Tn = c.cam2.T
    tx = np.array([[0, -Tn[2], Tn[1]], [Tn[2], 0, -Tn[0]], [-Tn[1], Tn[0], 0]])
    np.testing.assert_allclose(c.E / np.linalg.norm(c.E), tx @ c.cam2.R / np.linalg.norm(tx),
                               atol=1e-6)


def test_heldout_error_without_refraction(air, air_calib):
    s = cal.heldout_statistics(
        cal.heldout_errors(air_calib, air["obj"], *air["test"], square_mm=SQUARE))
    assert s["mean_abs_mm"] < 0.005 * SQUARE
    assert abs(s["mean_pct"]) < 0.1


def test_fix_intrinsics_and_reproducible(air):
    before = [p.copy() for p in air["train"][0]]
    a = cal.calibrate_stereo(air["obj"], *air["train"], SIZE, model=1, stereo_intrinsics="fix")
    for p, q in zip(air["train"][0], before):
        np.testing.assert_array_equal(p, q)  # inputs untouched
    b = cal.calibrate_stereo(air["obj"], *air["train"], SIZE, model=1, stereo_intrinsics="fix")
    assert a.flags & cv2.CALIB_FIX_INTRINSIC
    np.testing.assert_array_equal(a.cam2.T, b.cam2.T)  # bit-reproducible
    np.testing.assert_array_equal(a.cam1.K, b.cam1.K)
    assert abs(a.baseline_mm - np.linalg.norm(_relative(air["cams"])[1])) < 0.3


def test_heldout_errors_closed_forms(air):
    """True cameras, noise-free corners: zero error; a baseline scaled by 1.01 gives +1 %."""
    cams = air["cams"]
    R, T = _relative(cams)
    true = cal.StereoCalibration(
        cam1=cams[0].with_(R=np.eye(3), T=np.zeros(3)), cam2=cams[1].with_(R=R, T=T),
        rms_px=(0.0, 0.0), per_image_rms_px=np.zeros((1, 2)), stereo_rms_px=0.0, model=1,
        flags=0, n_pairs=1, E=np.eye(3), F=np.eye(3))
    rng = np.random.default_rng(5)
    obj, _, (p1, p2) = _poses(rng, 4, cams)
    e = cal.heldout_errors(true, obj, p1, p2, square_mm=SQUARE)
    assert len(e) == 4 * (8 * 6 + 9 * 5)
    assert set(e["axis"]) == {0, 1} and (e.groupby("image").size() == 93).all()
    assert np.abs(e["error_mm"]).max() < 1e-5
    scaled = cal.StereoCalibration(**{**true.__dict__, "cam2": true.cam2.with_(T=1.01 * T)})
    e2 = cal.heldout_errors(scaled, obj, p1, p2, square_mm=SQUARE)
    np.testing.assert_allclose(e2["error_pct"], 1.0, atol=1e-6)
    with pytest.raises(InputError, match="do not match"):
        cal.heldout_errors(true, obj, [p1[0][:-1]], [p2[0][:-1]], square_mm=SQUARE)


def test_all_models_with_refraction(water):
    r = water["ranking"]
    assert sorted(r["model"]) == list(range(1, 9))
    assert r["selected"].sum() == 1
    for m, c in water["calibs"].items():
        assert c.model == m
        assert len(c.cam1.dist) == 14
        extra = ~np.isin(np.arange(14), np.arange(5))
        if m == 1:
            assert np.all(c.cam1.dist[extra] == 0)  # polynomial model estimates only 5 terms
    chosen = cal.select_model(r)
    s = water["stats"][chosen]
    assert s["mean_abs_mm"] < 0.005 * SQUARE
    # the refracting window is absorbed mostly as a longer focal length (n_water ~ 1.33)
    assert 1.25 < water["calibs"][chosen].cam1.K[0, 0] / 2400.0 < 1.40


def test_rank_rule_documented_choices():
    base = {"mean_mm": 0.0, "std_mm": 0.02, "mean_abs_mm": 0.016, "max_mm": 0.08,
            "bimodality": 0.33, "outlier_share": 0.0}
    stats = {1: {**base, "std_mm": 0.0202},                       # within 5 % of the best
             2: {**base, "std_mm": 0.025},
             5: {**base, "std_mm": 0.0200},                       # best score, 12 coeffs
             7: {**base, "std_mm": 0.010, "bimodality": 0.7},     # best but bimodal
             8: {**base, "std_mm": 0.012, "outlier_share": 0.08}}  # best but outlier-heavy
    r = cal.rank_models(stats)
    assert cal.select_model(r) == 1
    assert not r.set_index("model").loc[7, "qualified"]
    assert not r.set_index("model").loc[8, "qualified"]
    # rank follows the rule: the selected model first, then qualified by score, then the rest
    assert list(r["model"]) == [1, 5, 2, 7, 8]
    assert list(r.loc[r["selected"], "rank"]) == [1]
    r2 = cal.rank_models(stats, rel_tol=0.0)
    assert cal.select_model(r2) == 5 and list(r2["model"][:3]) == [5, 1, 2]
    assert cal.select_model(r, override=2) == 2
    with pytest.raises(ParamsError, match="calibration.model"):
        cal.select_model(r, override=3)
    with pytest.raises(ParamsError, match="calibration.model"):
        cal.select_model(r, override=9)


def test_rank_rule_weighs_the_size_of_the_errors():
    """A nicely shaped but large error is refused; a heavy tail of tiny errors is not."""
    base = {"mean_mm": 0.0, "std_mm": 0.02, "mean_abs_mm": 0.016, "max_mm": 0.08,
            "bimodality": 0.33, "outlier_share": 0.0, "mean_abs_pct": 0.32, "max_pct": 1.6}
    stats = {1: {**base, "outlier_share": 0.08},                     # tail, but max 1.6 %
             2: {**base, "std_mm": 0.07},                            # > 3 x the best score
             3: {**base, "mean_abs_pct": 7.0, "max_pct": 30.0},      # 7 % of the square
             4: {**base, "std_mm": 0.021, "max_pct": 80.0}}          # one error of 0.8 square
    r = cal.rank_models(stats).set_index("model")
    assert r.loc[1, "qualified"] and r.loc[1, "outlier_heavy"]
    assert not r.loc[2, "qualified"] and r.loc[2, "too_large"]
    assert not r.loc[3, "qualified"] and not r.loc[4, "qualified"]
    assert r.loc[1, "selected"] and r.loc[1, "rank"] == 1
    # the same tail with errors of 3 % of the square is refused
    stats[1] = {**stats[1], "max_pct": 3.0}
    r = cal.rank_models(stats).set_index("model")
    assert not r.loc[1, "qualified"] and not r["qualified"].any()
    assert r.loc[r["selected"]].index[0] == 1 and r.loc[1, "rank"] == 1  # best score of all


def test_verdict_grades():
    stats = {1: {"mean_mm": 0.0, "std_mm": 0.02, "mean_abs_mm": 0.016, "max_mm": 0.08,
                 "bimodality": 0.33, "outlier_share": 0.0, "mean_abs_pct": 0.32, "max_pct": 1.9}}
    r = cal.rank_models(stats)
    ok = dict(stereo_rms_px=0.2, heldout=stats[1], ranking=r, model_spread=0.3, n_pairs=20,
              n_dropped=1)
    v = cal.calibration_verdict(**ok)
    assert v["verdict"] == "ok" and v["reasons"] == []
    v = cal.calibration_verdict(**{**ok, "stereo_rms_px": 1.5})
    assert v["verdict"] == "poor" and "stereo reprojection error 1.5 px" in v["reasons"][0]
    v = cal.calibration_verdict(**{**ok, "stereo_rms_px": 15.2})
    assert v["verdict"] == "failed"
    big = {**stats[1], "max_pct": 1.0e5, "mean_abs_pct": 0.5}
    assert cal.calibration_verdict(**{**ok, "heldout": big})["verdict"] == "failed"
    assert cal.calibration_verdict(**{**ok, "n_dropped": 12})["verdict"] == "poor"
    assert cal.calibration_verdict(**{**ok, "n_dropped": 25})["verdict"] == "failed"
    bad = cal.rank_models({1: {**stats[1], "mean_abs_pct": 9.0}})
    v = cal.calibration_verdict(**{**ok, "ranking": bad})
    assert v["verdict"] == "poor" and "no distortion model" in v["reasons"][-1]


def test_statistics_closed_forms():
    rng = np.random.default_rng(0)
    n = 200_000
    s = cal.heldout_statistics(rng.normal(0.01, 0.02, n), square_mm=5.0)
    assert s["bimodality"] == pytest.approx(1 / 3, abs=0.01)
    assert s["mean_mm"] == pytest.approx(0.01, abs=2e-4)
    assert s["std_mm"] == pytest.approx(0.02, rel=0.01)
    assert s["mean_pct"] == pytest.approx(0.2, abs=4e-3)
    assert abs(s["skewness"]) < 0.02 and abs(s["kurtosis"]) < 0.05
    # 5-sigma outliers of a normal: 5.7e-7
    assert s["outlier_share"] < 1e-4
    u = cal.heldout_statistics(rng.uniform(-1, 1, n), square_mm=5.0)
    assert u["bimodality"] == pytest.approx(5 / 9, abs=0.01)
    assert u["kurtosis"] == pytest.approx(-1.2, abs=0.02)
    mix = np.r_[rng.normal(-1, 0.1, n // 2), rng.normal(1, 0.1, n // 2)]
    assert cal.heldout_statistics(mix, square_mm=5.0)["bimodality"] > 0.9
    e = np.r_[rng.normal(0, 0.01, 990), np.full(10, 1.0)]
    s = cal.heldout_statistics(e, square_mm=5.0)
    assert s["outlier_share"] == pytest.approx(0.01)
    assert s["max_mm"] == 1.0 and s["max_pct"] == 20.0
    d = cal.heldout_statistics(np.array([1.0, -3.0, 2.0, 0.0]), square_mm=10.0)
    assert (d["mean_mm"], d["max_mm"], d["mean_abs_mm"], d["max_pct"]) == (0.0, 3.0, 1.5, 30.0)
    with pytest.raises(InputError, match="square_mm"):
        cal.heldout_statistics(np.ones(10))
    with pytest.raises(InputError, match="at least 4"):
        cal.heldout_statistics(np.ones(3), square_mm=5.0)
    with pytest.raises(InputError, match="non-finite"):
        cal.heldout_statistics(np.r_[np.ones(5), np.nan], square_mm=5.0)


def test_calibrate_stereo_bad_inputs(air):
    p1, p2 = air["train"]
    with pytest.raises(InputError, match="at least 4"):
        cal.calibrate_stereo(air["obj"], p1[:3], p2[:3], SIZE)
    with pytest.raises(InputError, match="one entry per pair"):
        cal.calibrate_stereo(air["obj"], p1[:5], p2[:6], SIZE)
    with pytest.raises(InputError, match=r"px2_list\[2\]"):
        cal.calibrate_stereo(air["obj"], p1[:5], p2[:2] + [p2[2][:-1]] + p2[3:5], SIZE)
    with pytest.raises(ParamsError, match="calibration.model"):
        cal.calibrate_stereo(air["obj"], p1, p2, SIZE, model=9)
    with pytest.raises(ParamsError, match="stereo_intrinsics"):
        cal.calibrate_stereo(air["obj"], p1, p2, SIZE, stereo_intrinsics="joint")
    with pytest.raises(InputError, match="image_size"):
        cal.calibrate_stereo(air["obj"], p1, p2, (0, 800))


# ------------------------------------------------------------------------------------------
# detection on rendered images
# ------------------------------------------------------------------------------------------

def _render(H, *, size=(640, 480), inner=INNER, square=SQUARE, blur_px=0.7, noise=1.5, seed=0):
    """Chessboard through the homography H with exact corners (see cavilib.synth.analytic)."""
    from cavilib.synth.analytic import analytic_board
    return analytic_board(H, size=size, inner_corners=inner, square_mm=square, blur_px=blur_px,
                          noise=noise, rng=np.random.default_rng(seed))


def _homography(rvec, t, f=1200.0, size=(640, 480)):
    K = np.array([[f, 0, size[0] / 2 - 0.5], [0, f, size[1] / 2 - 0.5], [0, 0, 1]])
    R = _rot(rvec)
    c = cal.board_object_points(INNER, SQUARE).mean(0)
    # board point b -> R (b - c) + t
    tt = np.asarray(t, float) - R @ c
    return K @ np.column_stack([R[:, 0], R[:, 1], tt])


def _truth(H):
    b = cal.board_object_points(INNER, SQUARE)[:, :2]
    return cv2.perspectiveTransform(b.reshape(-1, 1, 2), H).reshape(-1, 2)


POSES = [([0, 0, 0.05], [0, 0, 220]), ([0.45, 0.2, 0.25], [5, -8, 230]),
         ([-0.3, 0.5, -0.3], [-10, 6, 210])]


@pytest.mark.parametrize("method", ["classic", "sb"])
@pytest.mark.parametrize("k", range(len(POSES)))
def test_detect_corners_subpixel(method, k):
    H = _homography(*POSES[k])
    img = _render(H, seed=k)
    c = cal.detect_corners(img, inner_corners=INNER, method=method, fallback=False)
    assert c is not None and c.shape == (54, 2)
    # classic + cornerSubPix: ~0.05 px at 1.5 grey-level noise; SB's own estimate: ~0.13 px
    assert np.abs(c - _truth(H)).max() < (0.1 if method == "classic" else 0.2)


@pytest.mark.parametrize("turn_deg", [0, 85, 95, 180, 270])
def test_detect_corners_label_the_physical_board(turn_deg):
    """Whatever the board's turn in the image, corner k is the board's corner k (the colours of a
    9 x 6 board fix its order); a turn near 90 deg, where an image-direction rule flips, too."""
    H = _homography([0, 0, np.deg2rad(turn_deg)], [0, 0, 220])
    img = _render(H)
    c = cal.detect_corners(img, inner_corners=INNER)
    assert np.abs(c - _truth(H)).max() < 0.1
    # a mirrored list (as a detector may return it) is relabelled as well
    gray = cal._to_gray8(img)
    mirrored = _truth(H).reshape(6, 9, 2)[:, ::-1].reshape(-1, 2)
    assert np.abs(cal._board_order(gray, mirrored, 9, 6, (1, 0)) - _truth(H)).max() < 1e-9
    assert np.abs(cal._board_order(gray, _truth(H)[::-1], 9, 6, (1, 0)) - _truth(H)).max() < 1e-9


def test_detect_corners_symmetric_board_and_errors():
    """An 8 x 6 board is the same after a half turn: the image direction rule orders it."""
    assert cal.board_is_symmetric((8, 6)) and not cal.board_is_symmetric((9, 6))
    from cavilib.synth.analytic import analytic_board
    K = np.array([[1200.0, 0, 319.5], [0, 1200.0, 239.5], [0, 0, 1]])
    c0 = cal.board_object_points((8, 6), SQUARE).mean(0)
    R = _rot([0, 0, np.pi])
    H = K @ np.column_stack([R[:, 0], R[:, 1], np.array([0, 0, 220.0]) - R @ c0])
    img = analytic_board(H, size=(640, 480), inner_corners=(8, 6), square_mm=SQUARE,
                         rng=np.random.default_rng(0))
    t = cv2.perspectiveTransform(cal.board_object_points((8, 6), SQUARE)[:, :2].reshape(-1, 1, 2),
                                 H).reshape(-1, 2)
    c = cal.detect_corners(img, inner_corners=(8, 6))
    assert np.abs(c - t[::-1]).max() < 0.1
    c2 = cal.detect_corners(img, inner_corners=(8, 6), reference_direction=(-1, 0))
    assert np.abs(c2 - t).max() < 0.1
    assert cal.detect_corners(np.full((480, 640), 200, np.uint8), inner_corners=INNER) is None
    with pytest.raises(ParamsError, match="square board"):
        cal.detect_corners(img, inner_corners=(6, 6))


def test_corner_model_flags_a_misplaced_corner():
    H = _homography(*POSES[1])
    t = _truth(H)
    r = cal.corner_model_residuals(t, INNER)
    assert r.max() < 1e-6  # a plane in perspective is the model exactly
    bad = t.copy()
    bad[20] += [4.0, -3.0]
    r = cal.corner_model_residuals(bad, INNER)
    assert r[20] > 4.0 and np.delete(r, 20).max() < 0.3
    assert int(np.argmax(r)) == 20


def _write_pairs(root, n, *, blank_cam2=()):
    d1, d2 = root / "cam1", root / "cam2"
    d1.mkdir()
    d2.mkdir()
    rng = np.random.default_rng(3)
    for i in range(n):
        rv, t = rng.uniform(-0.3, 0.3, 3), [rng.uniform(-10, 10), rng.uniform(-8, 8), 225.0]
        H = _homography(rv, t)
        cv2.imwrite(str(d1 / f"{i:04d}.png"), _render(H, seed=i))
        img2 = np.full((480, 640), 210, np.uint8) if i in blank_cam2 else \
            _render(_homography(rv + [0, 0.1, 0], t), seed=100 + i)
        cv2.imwrite(str(d2 / f"{i:04d}.png"), img2)
    return d1, d2


def test_detect_in_files(tmp_path):
    d1, d2 = _write_pairs(tmp_path, 5, blank_cam2=(2,))
    res = cal.detect_in_files([d1, d2], inner_corners=INNER)
    assert res["n_missing"] == {"cam1": 0, "cam2": 1}
    assert res["missing"]["cam2"] == [str(d2 / "0002.png")]
    assert list(res["pairs"]) == [0, 1, 3, 4]
    assert len(res["px1"]) == 4 and res["px1"][0].shape == (54, 2)
    assert res["image_size"] == (640, 480)
    assert isinstance(res["table"], pd.DataFrame) and res["table"]["used"].sum() == 4
    with pytest.raises(InputError, match="only 4 stereo pairs"):
        cal.detect_in_files([d1, d2], inner_corners=INNER, min_pairs=5)


def test_detect_in_files_errors(tmp_path):
    (tmp_path / "a").mkdir()
    d1, d2 = _write_pairs(tmp_path / "a", 2, blank_cam2=(0, 1))
    with pytest.raises(InputError,
                       match=r"2 of 2 images of cam2.*calibration\.board\.inner_corners"):
        cal.detect_in_files([d1, d2], inner_corners=INNER)
    (tmp_path / "b").mkdir()
    d1, d2 = _write_pairs(tmp_path / "b", 5)
    garbage = b"\x89PNG garbage bytes, not an image" * 10
    (d2 / "0007.png").write_bytes(garbage)  # no partner: listed, never read
    res = cal.detect_in_files([d1, d2], inner_corners=INNER)
    assert res["unpaired"] == {"cam1": [], "cam2": [str(d2 / "0007.png")]}
    assert res["pairing"] == "frame number" and len(res["px1"]) == 5
    (d2 / "0002.png").write_bytes(garbage)
    with pytest.raises(InputError, match="0002.png.*cannot be read"):
        cal.detect_in_files([d1, d2], inner_corners=INNER)
    # names without frame numbers, unequal counts: the error names both folders
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    for f in ("a.png", "b.png"):
        (tmp_path / "c1" / f).write_bytes(garbage)
    (tmp_path / "c2" / "a.png").write_bytes(garbage)
    with pytest.raises(InputError) as ei:
        cal.detect_in_files([tmp_path / "c1", tmp_path / "c2"], inner_corners=INNER)
    assert str(tmp_path / "c1") in str(ei.value) and str(tmp_path / "c2") in str(ei.value)
    with pytest.raises(InputError, match="does not exist"):
        cal.detect_in_files([d1, tmp_path / "nope"], inner_corners=INNER)


def test_pair_stereo_files_by_frame_number():
    from cavilib.io import frame_key, pair_stereo_files
    assert [frame_key(n) for n in ("left07.jpg", "img12.png", "000.jpg", "C001H001S0001000003.tif",
                                   "board.png")] == [7, 12, 0, 1000003, None]
    cam1 = [f"{k:03d}.jpg" for k in range(13)]
    cam2 = [f"img{k}.jpg" for k in range(13)]  # sorted: img0, img1, img10, img11, img12, img2 ..
    pr = pair_stereo_files(cam1, cam2)
    assert pr["by"] == "frame number"
    assert [(Path(a).name, Path(b).name) for a, b in zip(pr["files1"], pr["files2"])][:3] == \
        [("000.jpg", "img0.jpg"), ("001.jpg", "img1.jpg"), ("002.jpg", "img2.jpg")]
    pr = pair_stereo_files(["x_a.png", "x_b.png"], ["y_a.png", "y_b.png"])
    assert pr["by"] == "sorted name" and len(pr["files1"]) == 2


# ------------------------------------------------------------------------------------------
# save / load / export
# ------------------------------------------------------------------------------------------

def test_save_load_roundtrip(tmp_path, air_calib):
    prov = {"params_sha256": "ab" * 32, "seed": 1, "versions": {"opencv": cv2.__version__}}
    p = cal.save_calibration(air_calib, tmp_path / "calib.json", provenance=prov)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["calib.json"]  # no temp file left
    c, prov2 = cal.load_calibration(p, with_provenance=True)
    assert prov2 == prov
    for a, b in ((c.cam1, air_calib.cam1), (c.cam2, air_calib.cam2)):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.dist, b.dist)
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.T, b.T)
        assert a.image_size == b.image_size
    np.testing.assert_array_equal(c.per_image_rms_px, air_calib.per_image_rms_px)
    assert (c.model, c.flags, c.n_pairs, c.rms_px) == (1, air_calib.flags, 30, air_calib.rms_px)
    (tmp_path / "bad.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match="not a cavilib calibration"):
        cal.load_calibration(tmp_path / "bad.json")
    with pytest.raises(InputError, match="does not exist"):
        cal.load_calibration(tmp_path / "missing.json")
    with pytest.raises(InputError, match="JSON"):
        cal.save_calibration(air_calib, tmp_path / "x.json", provenance={"a": object()})
    assert not (tmp_path / "x.json").exists()


def test_export_opencv_yaml(tmp_path, water):
    c = water["calibs"][3]
    p = cal.export_opencv_yaml(c, tmp_path / "stereo.yml")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["stereo.yml"]
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("K1").mat(), c.cam1.K)
    np.testing.assert_array_equal(fs.getNode("D1").mat().ravel(), c.cam1.dist[:12])
    np.testing.assert_array_equal(fs.getNode("K2").mat(), c.cam2.K)
    np.testing.assert_array_equal(fs.getNode("D2").mat().ravel(), c.cam2.dist[:12])
    np.testing.assert_array_equal(fs.getNode("R").mat(), c.cam2.R)
    np.testing.assert_array_equal(fs.getNode("T").mat().ravel(), c.cam2.T)
    np.testing.assert_array_equal(fs.getNode("E").mat(), c.E)
    np.testing.assert_array_equal(fs.getNode("F").mat(), c.F)
    assert tuple(fs.getNode("image_size").mat().ravel()) == SIZE
    assert int(fs.getNode("model").real()) == 3
    fs.release()


def test_split_pairs_fraction_and_minimum():
    ci, ti = cal.split_pairs(20, 0.7, seed=5)
    assert len(ci) == 14 and len(ti) == 6
    assert sorted(np.r_[ci, ti].tolist()) == list(range(20))
    assert np.array_equal(ci, np.sort(np.random.default_rng(5).permutation(20)[:14]))
    # too few for the fraction: MIN_PAIRS calibrate, the rest is held out
    ci, ti = cal.split_pairs(6, 0.3, seed=1)
    assert len(ci) == cal.MIN_PAIRS and len(ti) == 6 - cal.MIN_PAIRS
    s = cal.broken_statistics(7)
    assert s["n"] == 7 and np.isinf(s["mean_abs_mm"]) and s["outlier_share"] == 1.0
