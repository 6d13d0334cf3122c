"""optics: projection, undistortion, triangulation and exact refraction through the window."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cavilib.errors import InputError, PhysicsError
from cavilib.optics import (Camera, Window, look_at, pixel_rays, plate_deflection_amplitude_mm,
                            project_points, project_through_window, refract, trace_to_water,
                            triangulate, tunnel_pressure_pa, undistort_points, window_bulge_mm,
                            fundamental_matrix)
from cavilib.synth.rig import make_rig


def _cam(name="c", centre=(100, -60, 450), dist=None):
    R, T = look_at(centre, (100, 0, 0))
    K = np.array([[2400, 0, 640], [0, 2410, 400], [0, 0, 1.0]])
    d = dist if dist is not None else [-0.1, 0.06, 4e-4, -3e-4, -0.02, 0, 0, 0, 3e-4, -2e-4,
                                       1e-4, 2e-4, 0.003, -0.002]
    return Camera(K, d, R, T, (1280, 800), name=name)


def test_projection_matches_pinhole_without_distortion():
    cam = _cam(dist=np.zeros(14))
    X = np.array([[100.0, 0.0, 0.0], [120.0, 10.0, 5.0]])
    Xc = X @ cam.R.T + cam.T
    expected = (Xc[:, :2] / Xc[:, 2:]) * [2400, 2410] + [640, 400]
    np.testing.assert_allclose(project_points(X, cam), expected, atol=1e-9)


def test_undistort_inverts_full_14_term_model():
    cam = _cam()
    rng = np.random.default_rng(0)
    px = rng.uniform([10, 10], [1270, 790], (500, 2))
    xy = undistort_points(px, cam)
    from cavilib.optics import distort_normalized
    np.testing.assert_allclose(distort_normalized(xy, cam), px, atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.floats(0, 200), st.floats(-40, 40), st.floats(-10, 20))
def test_projection_then_triangulation_is_identity(x, y, z):
    c1, c2 = _cam("c1", (100, -60, 450)), _cam("c2", (100, 60, 450))
    X = np.array([[x, y, z]])
    Xr = triangulate(project_points(X, c1), project_points(X, c2), c1, c2)
    np.testing.assert_allclose(Xr, X, atol=1e-6)


def test_epipolar_constraint_holds_for_ideal_pixels():
    c1 = _cam("c1", (100, -60, 450), dist=np.zeros(14))
    c2 = _cam("c2", (100, 60, 450), dist=np.zeros(14))
    X = np.random.default_rng(1).uniform([0, -40, -10], [200, 40, 20], (50, 3))
    p1 = np.hstack([project_points(X, c1), np.ones((50, 1))])
    p2 = np.hstack([project_points(X, c2), np.ones((50, 1))])
    F = fundamental_matrix(c1, c2)
    r = np.abs(np.sum(p2 * (p1 @ F.T), axis=1))
    assert r.max() < 1e-9


def test_snell_law_angles():
    d = np.array([[np.sin(0.5), 0.0, -np.cos(0.5)]])
    t = refract(d, np.array([[0, 0, 1.0]]), 1.0, 1.333)
    sin_t = np.hypot(t[0, 0], t[0, 1])
    assert abs(np.sin(0.5) / sin_t - 1.333) < 1e-12


def test_flat_window_matches_closed_form_lateral_shift():
    # A ray at incidence theta through a slab: the exit ray is parallel to the water ray with
    # the textbook displacement; checked through trace_to_water end points.
    w = Window(z_water_mm=60, thickness_mm=40, n_air=1.0, n_pmma=1.5, n_water=1.5)
    th = np.deg2rad(20)
    o = np.array([[0.0, 0.0, 200.0]])
    d = np.array([[np.sin(th), 0.0, -np.cos(th)]])
    p, dw = trace_to_water(o, d, w)
    th_g = np.arcsin(np.sin(th) / 1.5)
    x_expected = (200 - 100) * np.tan(th) + 40 * np.tan(th_g)
    assert abs(p[0, 0] - x_expected) < 1e-9 and abs(p[0, 2] - 60) < 1e-9
    assert abs(np.arcsin(np.hypot(dw[0, 0], dw[0, 1])) - th_g) < 1e-12


def test_project_through_window_is_exact_inverse_of_ray_tracing():
    rig = make_rig(image_size=(1280, 800))
    w = rig.window.with_(bulge_mm=-0.25)
    X = np.random.default_rng(2).uniform([0, -45, -10], [180, 45, 25], (3000, 3))
    px = project_through_window(X, rig.cam1, w)
    o, d = pixel_rays(px, rig.cam1)
    p, dw = trace_to_water(o, d, w)
    miss = np.linalg.norm(np.cross(X - p, dw), axis=1)
    assert miss.max() < 1e-6
    # refraction moves image points by pixels, so ignoring it would be a real error
    assert np.median(np.linalg.norm(px - project_points(X, rig.cam1), axis=1)) > 2.0


def test_bulge_shape_is_clamped_and_scales_with_pressure():
    w = Window(bulge_mm=-0.2, panel_mm=(600, 400), center_mm=(100, 0))
    z, gx, gy = window_bulge_mm(np.array([100.0, 400.0, 100.0]), np.array([0.0, 0.0, 200.0]), w)
    assert z[0] == pytest.approx(-0.2) and z[1] == 0 and z[2] == 0 and gx[1] == 0 and gy[2] == 0
    a = plate_deflection_amplitude_mm(50e3)
    b = plate_deflection_amplitude_mm(100e3)
    assert b == pytest.approx(2 * a) and 0.05 < b < 1.0


def test_tunnel_pressure_from_sigma():
    p = tunnel_pressure_pa(0.6402, velocity_m_s=8.0, rho_kg_m3=998.2, p_vapour_pa=2339.0)
    assert p == pytest.approx(2339.0 + 0.6402 * 0.5 * 998.2 * 64)


def test_bad_inputs_raise():
    with pytest.raises(InputError):
        Camera(np.eye(3), np.zeros(15), np.eye(3), np.zeros(3), (10, 10))
    c1, c2 = _cam("c1"), _cam("c2", (100, 60, 450))
    with pytest.raises(InputError):
        triangulate(np.zeros((3, 2)), np.zeros((2, 2)), c1, c2)
    with pytest.raises(InputError, match="below the window"):
        project_through_window(np.array([[0, 0, 80.0]]), c1, Window())
    with pytest.raises(PhysicsError):
        plate_deflection_amplitude_mm(1e4, thickness_mm=0)
