"""Tests of cavilib.dewarp: recovery of known homographies, remapping, error paths."""
import cv2
import numpy as np
import pytest

from cavilib.dewarp import (apply_homography, dewarp_image, dewarp_map, dewarp_points,
                            fit_homography, homography_residuals, undistort_dewarp_map)
from cavilib.errors import InputError, ParamsError
from cavilib.optics import Camera, project_points

SIZE = (640, 480)
# a window-bulge-like warp: small scale, shear, shift and perspective
H_TRUE = np.array([[1.004, 0.002, 2.5],
                   [-0.0015, 0.997, -1.8],
                   [3e-6, -2e-6, 1.0]])


def _corners(n_x=12, n_y=9):
    xs, ys = np.meshgrid(np.linspace(40, 600, n_x), np.linspace(40, 440, n_y))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


@pytest.mark.parametrize("method", ["lstsq", "ransac"])
def test_noise_free_homography_recovered(method):
    m_atm = _corners()
    m_vac = apply_homography(m_atm, H_TRUE)
    H, res = fit_homography(m_atm, m_vac, method=method)
    # the fitted map agrees with the true one to < 0.05 px over the whole image
    grid = np.array([[x, y] for x in np.linspace(0, 639, 9) for y in np.linspace(0, 479, 7)])
    err = np.linalg.norm(apply_homography(grid, H) - apply_homography(grid, H_TRUE), axis=1)
    assert err.max() < 0.05
    assert res.max_after_px < 0.05
    assert res.mean_before_px > 1.0  # the warp is not trivial
    np.testing.assert_allclose(res.before_px, np.linalg.norm(m_vac - m_atm, axis=1))
    assert res.n_inliers == len(m_atm)


def test_ransac_rejects_ten_percent_gross_outliers():
    rng = np.random.default_rng(7)
    m_atm = _corners()
    m_vac = apply_homography(m_atm, H_TRUE) + rng.normal(0, 0.05, (len(m_atm), 2))
    bad = rng.choice(len(m_atm), size=len(m_atm) // 10, replace=False)
    m_vac[bad] += rng.uniform(15, 40, (len(bad), 2)) * rng.choice([-1, 1], (len(bad), 2))
    H, res = fit_homography(m_atm, m_vac, method="ransac", ransac_threshold_px=1.0)
    grid = _corners(7, 5)
    err = np.linalg.norm(apply_homography(grid, H) - apply_homography(grid, H_TRUE), axis=1)
    assert err.max() < 0.05
    assert not res.inliers[bad].any()
    assert res.inliers.sum() == len(m_atm) - len(bad)
    assert res.mean_after_px < 0.1
    # least squares is pulled away by the same outliers: the test can tell them apart
    H_ls, _ = fit_homography(m_atm, m_vac, method="lstsq")
    err_ls = np.linalg.norm(apply_homography(grid, H_ls) - apply_homography(grid, H_TRUE), axis=1)
    assert err_ls.max() > 0.5


def test_identity_warp_gives_identity():
    m = _corners()
    H, res = fit_homography(m, m.copy(), method="lstsq")
    np.testing.assert_allclose(H, np.eye(3), atol=1e-6)
    assert res.max_before_px == 0.0
    assert res.max_after_px < 1e-6


def test_dewarp_points_inverts_homography():
    m_atm = _corners()
    m_vac = apply_homography(m_atm, H_TRUE)
    np.testing.assert_allclose(dewarp_points(m_vac, H_TRUE), m_atm, atol=1e-9)


def test_inputs_not_modified():
    m_atm = _corners()
    m_vac = apply_homography(m_atm, H_TRUE)
    a0, v0 = m_atm.copy(), m_vac.copy()
    fit_homography(m_atm, m_vac)
    np.testing.assert_array_equal(m_atm, a0)
    np.testing.assert_array_equal(m_vac, v0)


def _texture(size, seed=3):
    w, h = size
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 6.0)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.float32)


def test_dewarp_image_undoes_warp_perspective():
    atm = _texture(SIZE)
    vac = cv2.warpPerspective(atm, H_TRUE, SIZE, flags=cv2.INTER_LINEAR)  # vac(H m') = atm(m')
    maps = dewarp_map(H_TRUE, SIZE)
    assert maps.map_x.dtype == np.float32 and maps.out_size == SIZE
    out = dewarp_image(vac, maps)
    inner = (slice(20, -20), slice(20, -20))
    err = np.abs(out[inner] - atm[inner])
    assert err.mean() < 0.5 and err.max() < 5.0  # bilinear interpolation twice, 0-255 range
    # without dewarping the difference is large: the test can fail
    assert np.abs(vac[inner] - atm[inner]).mean() > 5 * err.mean()
    # image is not modified and dtype is kept
    assert out.dtype == vac.dtype


def test_undistort_dewarp_map_gives_pinhole_image():
    """A point projected by the pinhole model lands where the corrected image shows it."""
    K = np.array([[700.0, 0, 320], [0, 700.0, 240], [0, 0, 1]])
    dist = np.array([-0.15, 0.05, 0.001, -0.0008, 0.0])
    cam = Camera(K=K, dist=dist, R=np.eye(3), T=np.zeros(3), image_size=SIZE)
    maps = undistort_dewarp_map(cam, H_TRUE)
    pts = np.array([[-0.2, -0.15, 1.0], [0.1, 0.05, 1.0], [0.25, 0.2, 1.0], [0.0, 0.0, 1.0]])
    ideal = project_points(pts, cam.with_(dist=np.zeros(14)))
    raw_atm = project_points(pts, cam)
    raw_vac = apply_homography(raw_atm, H_TRUE)
    # the map at the ideal pixel points to the vacuum raw pixel of the same world point
    c, r = np.round(ideal).astype(int).T
    got = np.stack([maps.map_x[r, c], maps.map_y[r, c]], axis=1)
    want = apply_homography(project_points(
        np.hstack([(np.stack([c, r], 1) - K[:2, 2]) / 700.0, np.ones((4, 1))]), cam), H_TRUE)
    np.testing.assert_allclose(got, want, atol=1e-3)
    # and the exact ideal pixel maps back to the true vacuum pixel (map is smooth)
    assert np.linalg.norm(got - raw_vac, axis=1).max() < 1.5
    # H=None gives plain undistortion
    m0 = undistort_dewarp_map(cam, None)
    got0 = np.stack([m0.map_x[r, c], m0.map_y[r, c]], axis=1)
    assert np.linalg.norm(got0 - raw_atm, axis=1).max() < 1.5


def test_fewer_than_four_points_raises():
    m = _corners()[:3]
    with pytest.raises(InputError, match="at least 4"):
        fit_homography(m, m + 1.0)


def test_mismatched_point_counts_raise():
    m = _corners()
    with pytest.raises(InputError, match="m_vac"):
        fit_homography(m, m[:-1])
    with pytest.raises(InputError, match="m_atm"):
        homography_residuals(m[:5], m[:6], np.eye(3))


def test_bad_method_raises():
    m = _corners()
    with pytest.raises(ParamsError, match="method"):
        fit_homography(m, m, method="magsac")


def test_image_size_mismatch_raises():
    maps = dewarp_map(H_TRUE, SIZE)
    with pytest.raises(InputError, match="src_size"):
        dewarp_image(np.zeros((SIZE[1], SIZE[0] + 1), np.uint8), maps)


def test_singular_homography_raises():
    with pytest.raises(InputError, match="singular"):
        dewarp_points(np.zeros((2, 2)), np.zeros((3, 3)))
