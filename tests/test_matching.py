"""Tests of cavilib.matching: the epipolar + homography correspondence filter."""
import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cavilib.errors import InputError
from cavilib.matching import (CavilibWarning, epipolar_distance_matrix,
                              estimate_homography_between_cameras, match_points,
                              match_points_cameras, mismatch_rate, plane_homography,
                              refine_homography, transfer_distances, undistorted_pixels)
from cavilib.optics import Camera, fundamental_matrix, look_at, project_points

K = np.array([[2500.0, 0, 640], [0, 2500.0, 400], [0, 0, 1]])
SIZE = (1280, 800)


def _rig(dist1=None, dist2=None):
    R1, T1 = look_at((100.0, -100.0, 600.0), (100.0, 0.0, 5.0))
    R2, T2 = look_at((100.0, 100.0, 600.0), (100.0, 0.0, 5.0))
    d1 = np.zeros(5) if dist1 is None else dist1
    d2 = np.zeros(5) if dist2 is None else dist2
    return (Camera(K, d1, R1, T1, SIZE, "cam1"), Camera(K, d2, R2, T2, SIZE, "cam2"))


def _scene(rng, n_true=80, n_extra1=15, n_extra2=15, noise_px=0.2, cams=None, z_mm=(0, 15)):
    """True points on/near the foil seen by both cameras, plus one-camera distractors."""
    cam1, cam2 = cams or _rig()
    X = np.column_stack([rng.uniform(0, 200, n_true), rng.uniform(-40, 40, n_true),
                         rng.uniform(*z_mm, n_true)])
    u1 = project_points(X, cam1) + rng.normal(0, noise_px, (n_true, 2))
    u2 = project_points(X, cam2) + rng.normal(0, noise_px, (n_true, 2))
    lo = np.array([0, 0])
    hi = np.array(SIZE, float)
    u1 = np.vstack([u1, rng.uniform(lo, hi, (n_extra1, 2))])
    u2 = np.vstack([u2, rng.uniform(lo, hi, (n_extra2, 2))])
    ids1 = np.r_[np.arange(n_true), -np.ones(n_extra1, int)]
    ids2 = np.r_[np.arange(n_true), -np.ones(n_extra2, int)]
    p1, p2 = rng.permutation(len(u1)), rng.permutation(len(u2))
    return u1[p1], u2[p2], ids1[p1], ids2[p2], cam1, cam2


def _truth_pairs(ids1, ids2):
    pos2 = {int(v): k for k, v in enumerate(ids2) if v >= 0}
    return {(k, pos2[int(v)]) for k, v in enumerate(ids1) if v >= 0}


def test_epipolar_distance_zero_for_true_pairs_and_symmetric():
    rng = np.random.default_rng(1)
    u1, u2, ids1, ids2, cam1, cam2 = _scene(rng, noise_px=0.0, n_extra1=0, n_extra2=0)
    F = fundamental_matrix(cam1, cam2)
    D = epipolar_distance_matrix(u1, u2, F)
    truth = np.array(sorted(_truth_pairs(ids1, ids2)))
    assert D.shape == (len(u1), len(u2))
    assert np.max(D[truth[:, 0], truth[:, 1]]) < 1e-6
    np.testing.assert_allclose(epipolar_distance_matrix(u2, u1, F.T), D.T, rtol=1e-9, atol=1e-9)


def test_plane_homography_exact_on_plane():
    cam1, cam2 = _rig()
    rng = np.random.default_rng(2)
    X = np.column_stack([rng.uniform(0, 200, 30), rng.uniform(-40, 40, 30), np.full(30, 7.0)])
    H = plane_homography(cam1, cam2, z_mm=7.0)
    d = transfer_distances(project_points(X, cam1), project_points(X, cam2), H)
    assert np.max(d) < 1e-6


def test_match_constructed_case_all_true_pairs_no_false():
    rng = np.random.default_rng(3)
    u1, u2, ids1, ids2, cam1, cam2 = _scene(rng)
    F = fundamental_matrix(cam1, cam2)
    H = plane_homography(cam1, cam2, z_mm=7.5)
    pairs, rep = match_points(u1, u2, F=F, H=H)
    assert {tuple(p) for p in pairs} == _truth_pairs(ids1, ids2)
    assert mismatch_rate(pairs, ids1, ids2) == 0.0
    n = len(u1) * len(u2)
    assert rep["n_candidates"] == n
    assert (rep["removed_epipolar"] + rep["removed_homography"] + rep["removed_one_to_one"]
            + rep["n_matches"]) == n
    assert rep["n_matches"] == 80 and rep["homography_ok"] and not rep["fallback_epipolar"]
    assert rep["removed_homography"] > 0  # the homography did disambiguate something


def test_match_points_cameras_undistorts():
    dist1 = np.array([-0.15, 0.05, 1e-3, -5e-4, 0.0])
    dist2 = np.array([0.12, -0.03, -8e-4, 6e-4, 0.0])
    cams = _rig(dist1, dist2)
    rng = np.random.default_rng(4)
    # points close to the plane of H: the parallax along the epipolar lines (the one direction
    # the homography must disambiguate) stays well below the point spacing
    u1, u2, ids1, ids2, cam1, cam2 = _scene(rng, cams=cams, z_mm=(5, 10))
    H = plane_homography(cam1, cam2, z_mm=7.5)
    pairs, rep = match_points_cameras(u1, u2, cam1, cam2, H=H)
    assert {tuple(p) for p in pairs} == _truth_pairs(ids1, ids2)
    # without undistortion the epipolar constraint misses pairs far from the image centre
    F = fundamental_matrix(cam1, cam2)
    raw_pairs, _ = match_points(u1, u2, F=F, H=H)
    assert len(raw_pairs) < len(pairs)
    # undistorted pixels of an undistorted camera are the pixels themselves
    np.testing.assert_allclose(undistorted_pixels(u1, _rig()[0]), u1, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), resolve=st.sampled_from(["assignment", "mutual"]),
       n=st.integers(3, 60))
def test_matching_symmetric_under_camera_swap(seed, resolve, n):
    rng = np.random.default_rng(seed)
    # crowded scene with wide tolerances so that conflicts and one-to-one resolution happen
    u1, u2, _, _, cam1, cam2 = _scene(rng, n_true=n, n_extra1=n // 3, n_extra2=n // 2,
                                      noise_px=1.0)
    F = fundamental_matrix(cam1, cam2)
    H = plane_homography(cam1, cam2, z_mm=7.5)
    kw = dict(epipolar_tol_px=6.0, homography_tol_px=60.0, resolve=resolve)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CavilibWarning)
        a, rep_a = match_points(u1, u2, F=F, H=H, **kw)
        b, rep_b = match_points(u2, u1, F=F.T, H=np.linalg.inv(H), **kw)
    assert {tuple(p) for p in a} == {(q[1], q[0]) for q in b}
    assert rep_a["n_matches"] == rep_b["n_matches"]
    assert rep_a["fallback_epipolar"] == rep_b["fallback_epipolar"]


def test_bad_homography_warns_and_falls_back():
    rng = np.random.default_rng(5)
    u1, u2, ids1, ids2, cam1, cam2 = _scene(rng, n_true=60, n_extra1=5, n_extra2=5)
    F = fundamental_matrix(cam1, cam2)
    shift = np.array([[1, 0, 150.0], [0, 1, -120.0], [0, 0, 1]])
    H_bad = shift @ plane_homography(cam1, cam2, z_mm=7.5)
    with pytest.warns(CavilibWarning, match="homography is poor"):
        pairs, rep = match_points(u1, u2, F=F, H=H_bad)
    assert rep["fallback_epipolar"] and not rep["homography_ok"]
    assert rep["lost_fraction"] > 0.5
    assert len(pairs) >= 50
    assert mismatch_rate(pairs, ids1, ids2) < 0.1


def test_estimate_and_refine_homography():
    cam1, cam2 = _rig()
    rng = np.random.default_rng(6)
    X = np.column_stack([rng.uniform(0, 200, 50), rng.uniform(-40, 40, 50), np.zeros(50)])
    u1, u2 = project_points(X, cam1), project_points(X, cam2)
    u2_bad = u2.copy()
    u2_bad[:5] += 80.0  # outliers for RANSAC
    H, inl = estimate_homography_between_cameras(u1, u2_bad, return_inliers=True)
    np.testing.assert_allclose(H, plane_homography(cam1, cam2), rtol=1e-4, atol=1e-6)
    assert not inl[:5].any() and inl[5:].all()
    pairs = np.column_stack([np.arange(50), np.arange(50)])
    H2 = refine_homography(u1, u2, pairs)
    assert np.max(transfer_distances(u1, u2, H2)) < 1e-4


def test_mismatch_rate_counts_distractors_and_wrong_ids():
    pairs = np.array([[0, 0], [1, 2], [2, 1], [3, 3]])
    ids1 = np.array([5, 6, 7, -1])
    ids2 = np.array([5, 7, 6, -1])
    assert mismatch_rate(pairs, ids1, ids2) == 0.25
    assert mismatch_rate(np.zeros((0, 2), int), ids1, ids2) == 0.0


def test_empty_and_bad_inputs():
    F = fundamental_matrix(*_rig())
    pairs, rep = match_points(np.zeros((0, 2)), np.ones((3, 2)), F=F)
    assert pairs.shape == (0, 2) and rep["n_matches"] == 0 and rep["n_candidates"] == 0
    with pytest.raises(InputError, match="pts1"):
        match_points(np.zeros((3, 3)), np.ones((3, 2)), F=F)
    with pytest.raises(InputError, match="NaN"):
        match_points(np.full((2, 2), np.nan), np.ones((3, 2)), F=F)
    with pytest.raises(InputError, match="F must"):
        match_points(np.ones((2, 2)), np.ones((3, 2)), F=np.eye(2))
    with pytest.raises(InputError, match="singular"):
        match_points(np.ones((2, 2)), np.ones((3, 2)) + 0.5, F=F, H=np.zeros((3, 3)),
                     epipolar_tol_px=1e9)
    with pytest.raises(InputError, match="at least 4"):
        estimate_homography_between_cameras(np.ones((3, 2)), np.ones((3, 2)))


def test_match_frames_pairs_only_within_a_frame():
    from cavilib.matching import match_frames, plane_homography
    cam1, cam2 = _rig()
    rng = np.random.default_rng(3)
    f1, f2, u1, u2, truth = [], [], [], [], []
    for f in range(6):                      # five dots a frame, listed in another order in cam 2
        X = np.column_stack([rng.uniform(20, 180, 5), rng.uniform(-30, 30, 5), np.zeros(5)])
        perm = rng.permutation(5)
        base1, base2 = len(u1), len(u2)
        u1 += list(project_points(X, cam1))
        u2 += list(project_points(X, cam2)[perm])
        f1 += [f] * 5
        f2 += [f] * 5
        truth += [(base1 + perm[j], base2 + j) for j in range(5)]
    u1, u2 = np.array(u1), np.array(u2)
    H = plane_homography(cam1, cam2)
    m, rep = match_frames(np.array(f1), u1, np.array(f2), u2, F=fundamental_matrix(cam1, cam2),
                          H=H, epipolar_tol_px=1.0, homography_tol_px=5.0)
    assert sorted(map(tuple, m[["i1", "i2"]].to_numpy().tolist())) == sorted(truth)
    assert rep["n_matches"] == 30 and rep["n_frames_matched"] == 6
    # a frame seen by one camera only gives no candidates
    m2, rep2 = match_frames(np.array(f1), u1, np.array(f2) + 100, u2,
                            F=fundamental_matrix(cam1, cam2), H=H)
    assert len(m2) == 0 and rep2["n_frames_matched"] == 0
