"""Tests of cavilib.foil: NACA geometry, laser dots, pose fit, surface grid, surface file."""
import json

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from cavilib.errors import InputError
from cavilib.foil import (FoilPose, detect_dots, detect_dots_video, fit_naca_pose,
                          fit_smoothing_surface, foil_normal_distance, foil_surface_points,
                          grid_area_elements, load_surface, naca_arc_length_mm,
                          naca_half_thickness, naca_section, naca_x_c_of_arc, parse_naca,
                          pose_error, save_surface,
                          smoothing_surface_grid, surface_grid, surface_rms_to_truth)

TRUE_POSE = FoilPose((0.3, 0.4, -0.2), (0.15, 0.2, -0.1))


# ---------------------------------------------------------------------------- geometry

def test_naca_half_thickness_known_values():
    # NACA 0015: maximum half-thickness 0.075 c at 30 % chord, closed or open trailing edge
    x = np.linspace(0, 1, 100001)
    yt = naca_half_thickness(x, 0.15)
    assert abs(yt.max() - 0.075) < 2e-4 and abs(x[np.argmax(yt)] - 0.30) < 0.01
    assert naca_half_thickness(0.0) == 0.0
    assert abs(naca_half_thickness(1.0, closed_te=True)) < 1e-12
    assert naca_half_thickness(1.0, closed_te=False) == pytest.approx(5 * 0.15 * 0.0021, rel=1e-6)
    z = naca_section([0.3], chord_mm=200.0, side="lower")
    assert z[0] == pytest.approx(-200.0 * naca_half_thickness(0.3))
    with pytest.raises(InputError, match="x_c"):
        naca_half_thickness([-0.1, 0.5])
    with pytest.raises(InputError, match="side"):
        naca_section(0.5, side="top")


def test_arc_length_against_fine_polyline():
    x = 0.5 * (1 - np.cos(np.linspace(0, np.pi, 400001)))
    z = naca_section(x)
    poly = np.sum(np.hypot(np.diff(x * 200.0), np.diff(z)))
    assert naca_arc_length_mm() == pytest.approx(poly, rel=1e-7)
    assert naca_arc_length_mm(0.0, 1.0) > 200.0


@pytest.mark.parametrize("chord_mm, code", [(200.0, "0015"), (120.0, "0012"), (300.0, "0021")])
def test_arc_length_everywhere_against_the_exact_integral(chord_mm, code):
    from scipy.integrate import quad
    t = parse_naca(code)[2]
    a0, a1, a2, a3, a4 = 0.2969, -0.1260, -0.3516, 0.2843, -0.1036   # closed trailing edge

    def ds(u):   # d(arc)/du with x = u^2: the 4-digit polynomial's derivative, no singularity
        dz = 5 * t * chord_mm * (a0 + 2 * u * (a1 + 2 * a2 * u**2 + 3 * a3 * u**4 + 4 * a4 * u**6))
        return np.hypot(2 * u * chord_mm, dz)

    xs = np.array([0.0, 0.003, 0.05, 0.3, 0.62, 1.0])
    exact = np.array([quad(ds, 0.0, np.sqrt(x), epsabs=1e-10, limit=400)[0] for x in xs])
    got = naca_arc_length_mm(0.0, xs, t=t, chord_mm=chord_mm)
    np.testing.assert_allclose(got, exact, rtol=0, atol=2e-5 * chord_mm / 200.0 + 1e-5)
    # between two stations, and the inverse
    assert naca_arc_length_mm(0.05, 0.3, t=t, chord_mm=chord_mm) == pytest.approx(
        exact[3] - exact[2], abs=3e-5)
    np.testing.assert_allclose(naca_x_c_of_arc(got, t=t, chord_mm=chord_mm), xs, atol=1e-9)
    # a thicker or longer section has a longer upper surface
    assert naca_arc_length_mm(t=t, chord_mm=chord_mm) > chord_mm


def test_one_naca_model_and_one_parser():
    from cavilib import aero
    # NACA 0015: maximum thickness 0.15 c at x/c = 0.30 (closed form of the 4-digit series)
    x = np.linspace(0.0, 1.0, 200001)
    for t in (0.12, 0.15, 0.6):        # aero and foil accept the same thickness range
        np.testing.assert_array_equal(aero.naca4_thickness(x, t), naca_half_thickness(x, t))
        assert 2 * naca_half_thickness(x, t).max() == pytest.approx(t, rel=2e-4)
        assert x[np.argmax(naca_half_thickness(x, t))] == pytest.approx(0.2998, abs=2e-3)
    assert parse_naca("0015") == (0.0, 0.0, 0.15)
    assert parse_naca("naca 2412") == (0.02, 0.4, 0.12)
    for bad in ("0000", "15", "2015", "00a5"):
        with pytest.raises(InputError, match="naca code"):
            parse_naca(bad)
    with pytest.raises(InputError, match="thickness ratio"):
        naca_half_thickness(0.3, 1.2)


def test_the_twin_honours_foil_chord_and_naca():
    from pathlib import Path
    from cavilib.params import load
    from cavilib.synth import bubbles as B
    root = Path(__file__).resolve().parents[1]
    p = load(root / "params/ci.yaml", foil__chord_mm=150.0, foil__naca="0012",
             twin__bubbles__n_frames=4)
    world = B.bubble_world(p)
    assert (world.chord_mm, world.t) == (150.0, 0.12)
    # the surface coordinate s of a world point on the true foil is its arc length on THAT foil
    xc = np.array([0.1, 0.4, 0.7])
    body = np.column_stack([xc * 150.0, np.zeros(3), naca_section(xc, t=0.12, chord_mm=150.0)])
    s, y = B.surface_sy(world.pose.apply(body), world.pose, chord_mm=world.chord_mm, t=world.t)
    np.testing.assert_allclose(s, naca_arc_length_mm(0.0, xc, t=0.12, chord_mm=150.0), atol=1e-9)
    np.testing.assert_allclose(B.x_c_of_arc(s, chord_mm=150.0, t=0.12), xc, atol=1e-9)
    # and its bubbles' footprints are on it: the states' x_mm is x/c times the chord
    st = B.states_at(world, 0.5 * world.duration_s)
    if len(st):
        np.testing.assert_allclose(st["x_mm"], st["x_c"] * 150.0, rtol=1e-9)


def test_pose_apply_inverse_roundtrip():
    rng = np.random.default_rng(0)
    X = rng.normal(0, 50, (20, 3))
    back = TRUE_POSE.inverse().apply(TRUE_POSE.apply(X))
    np.testing.assert_allclose(back, X, atol=1e-12)
    np.testing.assert_allclose(TRUE_POSE.to_body(TRUE_POSE.apply(X)), X, atol=1e-12)
    R = FoilPose.from_matrix(TRUE_POSE.matrix, TRUE_POSE.offset_mm)
    np.testing.assert_allclose(R.angles_deg, TRUE_POSE.angles_deg, atol=1e-12)
    # a positive pitch moves the trailing edge down
    te = FoilPose(angles_deg=(0, 1.0, 0)).apply([200.0, 0, 0])
    assert te[0, 2] < 0
    with pytest.raises(InputError, match="offset_mm"):
        FoilPose((0, 0), (0, 0, 0))


def test_normal_distance_is_exact_offset():
    g = surface_grid(TRUE_POSE, dx_mm=1.0, dy_mm=5.0)
    for h in (-0.5, 0.2, 1.0):
        d = foil_normal_distance(g["points_mm"] + h * g["normals"], TRUE_POSE)
        np.testing.assert_allclose(d, h, atol=2e-5)


# ---------------------------------------------------------------------------- laser dots

def _dot_image(rng, n_dots=12, shape=(300, 400), sigma=1.8, amp=160.0):
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    bg = 40.0 + 0.05 * cols + 0.03 * rows                       # uneven lighting
    speckle = gaussian_filter(rng.normal(0, 1, shape), 1.0)      # laser speckle grains
    # 3 % speckle contrast on the background, 1 grey level of read noise
    img = bg * (1.0 + 0.03 * speckle / speckle.std()) + rng.normal(0, 1.0, shape)
    # dots on a jittered grid so that they never overlap
    gx, gy = np.meshgrid(np.linspace(40, 360, 4), np.linspace(40, 160, 3))
    centres = np.column_stack([gx.ravel(), gy.ravel()])[:n_dots] + rng.uniform(-10, 10,
                                                                               (n_dots, 2))
    amps = amp * rng.uniform(0.7, 1.3, n_dots)
    for (cx, cy), a in zip(centres, amps):
        img += a * np.exp(-((cols - cx) ** 2 + (rows - cy) ** 2) / (2 * sigma ** 2))
    # a bright glare streak, thin and long, brighter than every dot
    p0, p1 = np.array([60.0, 250.0]), np.array([340.0, 230.0])
    d = p1 - p0
    s = np.clip(((cols - p0[0]) * d[0] + (rows - p0[1]) * d[1]) / (d @ d), 0, 1)
    dist2 = (cols - p0[0] - s * d[0]) ** 2 + (rows - p0[1] - s * d[1]) ** 2
    img += 300.0 * np.exp(-dist2 / (2 * 1.5 ** 2))
    return np.clip(img, 0, 4095).astype(np.uint16), centres


def _match_to_truth(df, centres):
    found = df[["x_px", "y_px"]].to_numpy()
    dist = np.linalg.norm(found[:, None, :] - centres[None, :, :], axis=2)
    return dist.min(axis=0), dist.min(axis=1)


def test_detect_dots_subpixel_and_glare_rejected():
    rng = np.random.default_rng(7)
    img, centres = _dot_image(rng)
    before = img.copy()
    df = detect_dots(img, max_dots=20)
    np.testing.assert_array_equal(img, before)  # input untouched
    assert list(df.columns[:4]) == ["x_px", "y_px", "peak", "area_px"]
    assert len(df) == len(centres)               # every dot, no glare, no speckle
    err_truth, err_found = _match_to_truth(df, centres)
    assert err_truth.max() < 0.1
    assert err_found.max() < 0.1                 # nothing on the streak (y ~ 230-250)
    assert np.all(np.diff(df["peak"].to_numpy()) <= 0)
    # without the eccentricity filter the streak comes through
    df_all = detect_dots(img, max_dots=50, max_eccentricity=1.0, max_area_px=10**6)
    assert len(df_all) > len(df)
    assert df_all["y_px"].between(225, 255).any()


def test_detect_dots_background_method_and_max_dots():
    rng = np.random.default_rng(8)
    img, centres = _dot_image(rng)
    # background image: same scene without dots (a median over a video in practice)
    rng_bg = np.random.default_rng(8)
    bg, _ = _dot_image(rng_bg, amp=0.0)
    df = detect_dots(img, background=bg, method="background", max_dots=20)
    err_truth, _ = _match_to_truth(df, centres)
    assert len(df) == len(centres) and err_truth.max() < 0.1
    top3 = detect_dots(img, max_dots=3)
    assert len(top3) == 3
    np.testing.assert_allclose(top3["peak"].to_numpy(), df["peak"].to_numpy()[:3], rtol=0.2)
    with pytest.raises(InputError, match="background="):
        detect_dots(img, method="background")
    with pytest.raises(InputError, match="2-D"):
        detect_dots(np.zeros((4, 4, 3)))


def test_detect_dots_video_counts_empty_frames():
    rng = np.random.default_rng(9)
    img, centres = _dot_image(rng)
    blank = np.full_like(img, 40)
    df = detect_dots_video(iter([img, blank, img]), max_dots=20)
    assert df.attrs["n_frames"] == 3 and df.attrs["n_frames_without_dots"] == 1
    assert sorted(df["frame"].unique()) == [0, 2]
    assert (df["frame"] == 0).sum() == len(centres)


# ---------------------------------------------------------------------------- pose fit

def _cloud(rng, n=1500, noise=0.05, outlier_frac=0.05, pose=TRUE_POSE):
    xc = rng.uniform(0, 1, n) ** 1.5  # denser near the leading edge, as on the real foil
    y = rng.uniform(-40, 40, n)
    pts = foil_surface_points(xc, y, pose) + rng.normal(0, noise, (n, 3))
    k = rng.choice(n, int(outlier_frac * n), replace=False)
    pts[k] += rng.choice([-1, 1], (len(k), 1)) * rng.uniform(0.5, 5.0, (len(k), 3))
    return pts, k


def test_fit_naca_pose_recovers_truth_with_outliers():
    rng = np.random.default_rng(11)
    pts, out_idx = _cloud(rng)
    nominal_err = pose_error(FoilPose(), TRUE_POSE)
    assert nominal_err["offset_mm"] > 0.3  # the nominal pose is measurably wrong
    pose, res = fit_naca_pose(pts)
    err = pose_error(pose, TRUE_POSE)
    assert err["offset_mm"] < 0.05 and err["angle_deg"] < 0.05
    grid = surface_grid(pose, dx_mm=1.0, dy_mm=2.0)
    assert surface_rms_to_truth(grid["points_mm"], TRUE_POSE) <= 0.05
    assert res.shape == (len(pts),)
    inl = np.setdiff1d(np.arange(len(pts)), out_idx)
    assert np.std(res[inl]) == pytest.approx(0.05, rel=0.15)  # noise level, not inflated
    # a plain least-squares fit is dragged by the outliers
    pose_ls, _ = fit_naca_pose(pts, robust=False)
    assert pose_error(pose_ls, TRUE_POSE)["offset_mm"] > err["offset_mm"]


def test_fit_naca_pose_3dof():
    rng = np.random.default_rng(12)
    true = FoilPose((-0.25, 0.0, 0.35), (0.0, -0.2, 0.0))
    pts, _ = _cloud(rng, n=600, pose=true)
    pose, _ = fit_naca_pose(pts, dof=3)
    err = pose_error(pose, true)
    assert err["offset_mm"] < 0.05 and err["angle_deg"] < 0.05


def test_fit_smoothing_surface_alternative():
    rng = np.random.default_rng(13)
    true = FoilPose((0.3, 0.0, -0.2), (0.0, 0.2, 0.0))
    xc = rng.uniform(0.1, 0.9, 1500)
    y = rng.uniform(-40, 40, 1500)
    pts = foil_surface_points(xc, y, true) + rng.normal(0, 0.05, (1500, 3))
    pts[:50, 2] += 3.0
    surf, res = fit_smoothing_surface(pts)
    assert not surf.inliers[:50].any() and surf.inliers[50:].mean() > 0.98
    assert np.abs(res[:50]).min() > 1.0
    grid = smoothing_surface_grid(surf, x_le_mm=0.3, x_range_mm=(40, 160), y_range_mm=(-30, 30),
                                  dx_mm=1.0, dy_mm=1.0)
    assert surface_rms_to_truth(grid["points_mm"], true) < 0.03
    assert grid["area_mm2"].shape == grid["x_c"].shape == (grid["points_mm"].shape[0],)
    assert grid["x_c"].min() == pytest.approx((40 - 0.3) / 200.0)


# ---------------------------------------------------------------------------- grid

def test_grid_area_sums_to_arc_length_times_span():
    for x_range in [(0.0, 1.0), (0.05, 0.45)]:
        g = surface_grid(TRUE_POSE, x_range_c=x_range, y_range_mm=(-40, 40), dx_mm=0.2,
                         dy_mm=0.2)
        truth = naca_arc_length_mm(*x_range) * 80.0
        assert abs(g["area_mm2"].sum() / truth - 1.0) < 1e-3
        ny, nx = g["grid_shape"]
        assert g["points_mm"].shape == (ny * nx, 3) and g["normals"].shape == (ny * nx, 3)
        assert g["x_c"].min() == pytest.approx(x_range[0]) and g["x_c"].max() == pytest.approx(
            x_range[1])
    # the LE has a vertical tangent: its elements are much longer than dx along the chord
    g = surface_grid(FoilPose(), dx_mm=0.2, dy_mm=0.2)
    a = g["area_mm2"].reshape(g["grid_shape"])
    assert a[1, 1] > 5 * 0.2 * 0.2 and a[1, 300] == pytest.approx(0.04, rel=1e-3)  # x_c = 0.3, flat
    np.testing.assert_allclose(np.linalg.norm(g["normals"], axis=1), 1.0)
    np.testing.assert_allclose(g["normals"][0], [-1.0, 0.0, 0.0], atol=1e-12)


def test_grid_x_c_measured_from_fitted_leading_edge():
    g = surface_grid(TRUE_POSE, dx_mm=2.0, dy_mm=10.0)
    assert g["x_c"].min() == 0.0 and g["x_c"].max() == 1.0
    body = TRUE_POSE.to_body(g["points_mm"])
    np.testing.assert_allclose(body[:, 0] / 200.0, g["x_c"], atol=1e-12)
    le = g["points_mm"][g["x_c"] == 0.0]
    # leading-edge points lie on the pose's leading-edge line
    along = (le - TRUE_POSE.offset_mm) @ TRUE_POSE.span_axis
    np.testing.assert_allclose(le, TRUE_POSE.offset_mm + along[:, None] * TRUE_POSE.span_axis,
                               atol=1e-12)


def test_grid_area_elements_flat_plane_closed_form():
    x, y = np.meshgrid(np.linspace(0, 3, 4), np.linspace(0, 2, 3))
    P = np.stack([x, y, np.zeros_like(x)], axis=-1)
    a = grid_area_elements(P)
    expected = np.outer([0.5, 1.0, 0.5], [0.5, 1.0, 1.0, 0.5])
    np.testing.assert_allclose(a, expected)
    assert a.sum() == pytest.approx(6.0)
    with pytest.raises(InputError, match="ny, nx >= 2"):
        grid_area_elements(P[:1])


# ---------------------------------------------------------------------------- errors, io

def test_fit_error_paths():
    with pytest.raises(InputError, match="0 points"):
        fit_naca_pose(np.zeros((0, 3)))
    with pytest.raises(InputError, match="points_mm"):
        fit_naca_pose(np.zeros((10, 2)))
    with pytest.raises(InputError, match="at least"):
        fit_naca_pose(foil_surface_points(np.linspace(0.1, 0.9, 5), 0.0))
    with pytest.raises(InputError, match="NaN"):
        fit_naca_pose(np.full((20, 3), np.nan))
    with pytest.raises(InputError, match="dof"):
        fit_naca_pose(foil_surface_points(np.linspace(0.1, 0.9, 50), 0.0), dof=6)
    with pytest.raises(InputError, match="at least"):
        fit_smoothing_surface(np.zeros((5, 3)))


def test_save_load_roundtrip_and_missing_key(tmp_path):
    g = surface_grid(TRUE_POSE, dx_mm=5.0, dy_mm=10.0)
    path = save_surface(tmp_path / "data" / "foil_surface.npz", g,
                        provenance={"seed": 3, "params": "ci.yaml"})
    assert sorted(p.name for p in path.parent.iterdir()) == ["foil_surface.npz"]  # no temp left
    d = load_surface(path)
    for k in ("points_mm", "area_mm2", "x_c", "normals"):
        np.testing.assert_array_equal(d[k], g[k])
    assert d["grid_shape"] == g["grid_shape"] and d["provenance"] == {"seed": 3,
                                                                       "params": "ci.yaml"}
    np.testing.assert_allclose(d["pose"].angles_deg, TRUE_POSE.angles_deg)
    bad = tmp_path / "bad.npz"
    np.savez(bad, points_mm=g["points_mm"], x_c=g["x_c"], grid_shape=g["grid_shape"],
             normals=g["normals"], provenance=np.array(json.dumps({})))
    with pytest.raises(InputError, match="'area_mm2'"):
        load_surface(bad)
    with pytest.raises(InputError, match="no such surface file"):
        load_surface(tmp_path / "absent.npz")
    with pytest.raises(InputError, match="'area_mm2'"):
        save_surface(tmp_path / "x.npz", {k: v for k, v in g.items() if k != "area_mm2"},
                     provenance={})
