"""Tests of cavilib.silhouette on a synthetic pinhole stereo pair looking at a flat foil patch."""
import cv2
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import InputError
from cavilib.optics import Camera, look_at, project_points
from cavilib.silhouette import (CAVITY_COLUMNS, SurfaceProjection, cavity_areas,
                                point_cavity_index, project_surface, silhouette_mask,
                                surface_projection)

CHORD_MM = 200.0
SPACING_MM = 0.2
SIZE = (1400, 1200)  # (width, height) [px]
R_A = np.sqrt(20.0 / np.pi)  # 20 mm2 disk
R_B = np.sqrt(9.0 / np.pi)   # 9 mm2 disk
C_A = (8.0, -3.0)
C_B = (18.0, 4.0)
C_U = (12.05, 7.05)          # a third disk, drawn but never matched


def _camera(center, name):
    K = np.array([[9000.0, 0, SIZE[0] / 2], [0, 9000.0, SIZE[1] / 2], [0, 0, 1]])
    R, T = look_at(center, (13.0, 0.0, 0.0))
    # a non-zero distortion that must be ignored (images are corrected beforehand)
    return Camera(K=K, dist=[-0.2, 0.1, 0, 0, 0], R=R, T=T, image_size=SIZE, name=name)


CAM1 = _camera((-60.0, 0.0, 300.0), "cam1")
CAM2 = _camera((80.0, 10.0, 300.0), "cam2")


@pytest.fixture(scope="module")
def surface():
    xs = np.arange(0.0, 26.0 + 1e-9, SPACING_MM)
    ys = np.arange(-10.0, 10.0 + 1e-9, SPACING_MM)
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    area = np.full(len(pts), SPACING_MM ** 2)
    return pts, area, pts[:, 0] / CHORD_MM


@pytest.fixture(scope="module")
def projections(surface):
    pts = surface[0]
    return surface_projection(pts, CAM1), surface_projection(pts, CAM2)


def _disk_boundary(center, radius, n=720):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t),
                     np.zeros(n)], axis=1)


def _render(camera, disks):
    """Label image with each (center, radius, label) disk filled from its projected boundary."""
    img = np.zeros((SIZE[1], SIZE[0]), np.int32)
    pin = camera.with_(dist=np.zeros(14))
    for center, radius, label in disks:
        px = project_points(_disk_boundary(center, radius), pin)
        poly = np.round(px * 16).astype(np.int32).reshape(-1, 1, 2)  # 4 fractional bits
        cv2.fillPoly(img, [poly], int(label), lineType=cv2.LINE_8, shift=4)
    return img


@pytest.fixture(scope="module")
def frame():
    lab1 = _render(CAM1, [(C_A, R_A, 1), (C_B, R_B, 2), (C_U, 1.2, 5)])
    lab2 = _render(CAM2, [(C_A, R_A, 3), (C_B, R_B, 1), (C_U, 1.2, 6)])
    return lab1, lab2


def test_projection_uses_pinhole_only(surface):
    pts = surface[0][:50]
    px = project_surface(pts, CAM1)
    np.testing.assert_allclose(px, project_points(pts, CAM1.with_(dist=np.zeros(14))))
    assert not np.allclose(px, project_points(pts, CAM1))  # the distortion really was dropped


def test_projection_indices(surface, projections):
    p1, _ = projections
    assert isinstance(p1, SurfaceProjection)
    assert p1.image_shape == (SIZE[1], SIZE[0])
    assert p1.in_image.all()
    np.testing.assert_array_equal(p1.cols, np.floor(p1.px[:, 0] + 0.5).astype(int))
    np.testing.assert_array_equal(p1.rows, np.floor(p1.px[:, 1] + 0.5).astype(int))
    # points far outside the view are flagged, not wrapped around
    far = np.array([[13.0, 0.0, 0.0], [500.0, 0.0, 0.0], [13.0, 0.0, 400.0]])
    pf = surface_projection(far, CAM1)
    np.testing.assert_array_equal(pf.in_image, [True, False, False])


def test_disk_area_recovered_within_two_percent(surface, projections, frame):
    pts, area, x_c = surface
    df = cavity_areas(frame[0], frame[1], [(1, 3)], *projections, area, x_c, pts)
    assert list(df.columns) == CAVITY_COLUMNS
    assert len(df) == 1
    row = df.iloc[0]
    assert row["area_mm2"] == pytest.approx(20.0, rel=0.02)
    assert row["n_points"] == pytest.approx(20.0 / SPACING_MM ** 2, rel=0.02)
    assert row["x_c"] == pytest.approx(C_A[0] / CHORD_MM, abs=0.2 / CHORD_MM)
    assert row["centroid_x_mm"] == pytest.approx(C_A[0], abs=0.1)
    assert row["centroid_y_mm"] == pytest.approx(C_A[1], abs=0.1)
    assert row["centroid_z_mm"] == pytest.approx(0.0, abs=1e-12)


def test_two_cavities_separate_and_unmatched_ignored(surface, projections, frame):
    pts, area, x_c = surface
    pairs = [(2, 1), (1, 3)]
    df = cavity_areas(frame[0], frame[1], pairs, *projections, area, x_c, pts)
    assert df["cavity"].tolist() == [0, 1]
    assert df["label1"].tolist() == [2, 1] and df["label2"].tolist() == [1, 3]
    assert df["area_mm2"].iloc[0] == pytest.approx(9.0, rel=0.03)
    assert df["area_mm2"].iloc[1] == pytest.approx(20.0, rel=0.02)
    assert df["centroid_x_mm"].iloc[0] == pytest.approx(C_B[0], abs=0.1)
    # the unmatched disk (labels 5 / 6) contributes nothing
    mask = silhouette_mask(frame[0], frame[1], pairs, *projections)
    near_u = np.hypot(pts[:, 0] - C_U[0], pts[:, 1] - C_U[1]) < 1.2
    assert not mask[near_u].any()
    assert mask.sum() == df["n_points"].sum()
    # matching it does count it (the test would fail if labels were ignored wholesale)
    df3 = cavity_areas(frame[0], frame[1], pairs + [(5, 6)], *projections, area, x_c, pts)
    assert df3["area_mm2"].iloc[2] == pytest.approx(np.pi * 1.2 ** 2, rel=0.05)


def test_mismatched_pair_yields_nothing(surface, projections, frame):
    pts, area, x_c = surface
    # label 1 of cam1 (disk A) with label 1 of cam2 (disk B): no common surface point
    df = cavity_areas(frame[0], frame[1], [(1, 1)], *projections, area, x_c, pts)
    assert df.empty
    dfk = cavity_areas(frame[0], frame[1], [(1, 1)], *projections, area, x_c, pts,
                       keep_empty=True)
    assert len(dfk) == 1 and dfk["area_mm2"].iloc[0] == 0.0 and dfk["n_points"].iloc[0] == 0


def test_silhouette_cone_needs_both_views(surface, projections, frame):
    """A region seen in one camera only is not on the surface cavity."""
    pts, area, x_c = surface
    lab2_empty = np.zeros_like(frame[1])
    k = point_cavity_index(frame[0], lab2_empty, [(1, 3)], *projections)
    assert (k == -1).all()


def test_inputs_not_modified(surface, projections, frame):
    pts, area, x_c = surface
    l1, l2 = frame[0].copy(), frame[1].copy()
    a0 = area.copy()
    cavity_areas(frame[0], frame[1], [(1, 3)], *projections, area, x_c, pts)
    np.testing.assert_array_equal(frame[0], l1)
    np.testing.assert_array_equal(frame[1], l2)
    np.testing.assert_array_equal(area, a0)


def test_wrong_label_shape_raises(surface, projections, frame):
    pts, area, x_c = surface
    with pytest.raises(InputError, match="labels2"):
        cavity_areas(frame[0], frame[1][:-1], [(1, 3)], *projections, area, x_c, pts)


def test_bad_inputs_raise(surface, projections, frame):
    pts, area, x_c = surface
    with pytest.raises(InputError, match="area_mm2"):
        cavity_areas(frame[0], frame[1], [(1, 3)], *projections, area[:-1], x_c, pts)
    with pytest.raises(InputError, match="background"):
        cavity_areas(frame[0], frame[1], [(0, 3)], *projections, area, x_c, pts)
    with pytest.raises(InputError, match="twice"):
        cavity_areas(frame[0], frame[1], [(1, 3), (1, 3)], *projections, area, x_c, pts)
    with pytest.raises(InputError, match="integer"):
        cavity_areas(frame[0].astype(float), frame[1], [(1, 3)], *projections, area, x_c, pts)
    with pytest.raises(InputError, match="points_mm"):
        surface_projection(pts[:, :2], CAM1)


def test_no_pairs_gives_empty_table(surface, projections, frame):
    pts, area, x_c = surface
    df = cavity_areas(frame[0], frame[1], [], *projections, area, x_c, pts)
    assert isinstance(df, pd.DataFrame) and df.empty and list(df.columns) == CAVITY_COLUMNS


# --- joint edge of the two views (cavities.edge_join) ------------------------------------------

def _noisy_disk_views(rng, radius_mm, noise_mm, band_mm, rho, theta):
    """Per-point candidate labels and margins of two views whose edges of one disk carry
    independent smooth noise of s.d. ``noise_mm`` (harmonics 3-30 of the polar angle)."""
    out = []
    for _ in range(2):
        k = np.arange(3, 31)
        amp, ph = rng.normal(size=k.size), rng.uniform(0, 2 * np.pi, k.size)
        e = (amp[:, None] * np.cos(k[:, None] * theta[None, :] + ph[:, None])).sum(0)
        e *= noise_mm / np.sqrt(0.5 * np.sum(amp ** 2))      # s.d. over the angle = noise_mm
        edge = radius_mm + e
        margin = np.clip((edge - rho) / band_mm, -1.0, 1.0)
        out += [np.where(rho < edge + band_mm, 1, 0), margin]
    return out


def test_joint_edge_removes_the_intersection_bias():
    """Intersecting two independently noisy edges keeps the inner one: E[min] = -s/sqrt(pi), an
    area bias of -2 x 0.564 s / R (-2.8 % for s = 0.05 mm, R = 2 mm); the joint 'mean' edge is
    unbiased (within 0.4 %, 40 disks)."""
    from cavilib.silhouette import joint_edge_labels
    step = 0.02
    g = np.arange(-2.6, 2.6 + 1e-9, step)
    X, Y = np.meshgrid(g, g)
    rho, theta = np.hypot(X, Y).ravel(), np.arctan2(Y, X).ravel()
    rng = np.random.default_rng(7)
    R, s = 2.0, 0.05
    true_area = np.pi * R ** 2
    err = {"mean": [], "intersection": []}
    for _ in range(40):
        l1, m1, l2, m2 = _noisy_disk_views(rng, R, s, 0.1, rho, theta)
        for rule in err:
            a, b = joint_edge_labels(l1, m1, l2, m2, rule=rule)
            assert np.array_equal(a > 0, b > 0)
            err[rule].append(np.count_nonzero(a) * step ** 2 / true_area - 1)
    expected = -2 * s / np.sqrt(np.pi) / R
    assert np.mean(err["intersection"]) == pytest.approx(expected, abs=0.006)
    assert abs(np.mean(err["mean"])) < 0.004


def test_joint_edge_keeps_the_carving_and_checks_inputs():
    from cavilib.silhouette import joint_edge_labels
    l1 = np.array([1, 1, 0, 2])
    l2 = np.array([3, 3, 3, 0])
    m1 = np.array([0.9, -0.3, 1.0, 1.0])
    m2 = np.array([0.9, 0.5, 1.0, 1.0])
    a, b = joint_edge_labels(l1, m1, l2, m2)
    # point 2: outside camera 1 (no candidate); point 3: outside camera 2
    np.testing.assert_array_equal(a, [1, 1, 0, 0])
    np.testing.assert_array_equal(b, [3, 3, 0, 0])
    a, _ = joint_edge_labels(l1, m1, l2, m2, rule="intersection")
    np.testing.assert_array_equal(a, [1, 0, 0, 0])
    with pytest.raises(InputError, match="rule"):
        joint_edge_labels(l1, m1, l2, m2, rule="union")
    with pytest.raises(InputError, match="one entry per point"):
        joint_edge_labels(l1[:2], m1, l2, m2)


def test_stereo_objects_and_object_columns():
    from cavilib.silhouette import object_columns, relabel_in_order, stereo_objects
    lab = np.array([[0, 3, 3, 0, 5, 5, 9]])
    np.testing.assert_array_equal(relabel_in_order(lab, np.array([5, 3])),
                                  [[0, 2, 2, 0, 1, 1, 0]])
    kept = (pd.DataFrame({"label": [3], "area_px": [2], "touches_border": [False]}),
            pd.DataFrame({"label": [4], "area_px": [3], "touches_border": [False]}))
    flagged = (pd.DataFrame({"label": [5, 9], "area_px": [2, 1], "touches_border": [False, True],
                             "reason": ["zscore", "border"], "z_log_area": [4.0, 0.1]}),
               pd.DataFrame({"label": [6], "area_px": [4], "touches_border": [True],
                             "reason": ["border"], "z_log_area": [0.2]}))
    lab2 = np.array([[4, 4, 4, 0, 6, 6, 6]])
    objs, (l1, l2), pairs = stereo_objects((lab, lab2), kept, flagged, np.array([[0, 0]]),
                                           [np.array([5]), np.array([6])], np.array([[5, 6]]),
                                           z_max=3.0)
    assert pairs.tolist() == [[1, 1], [2, 2]]            # the centroid match, then the rescued
    assert objs[0]["kind"].tolist() == ["cavity", "agglomerate"]
    assert objs[1]["kind"].tolist() == ["cavity", "cavity"]     # border-cut only: a cavity
    np.testing.assert_array_equal(l1, [[0, 1, 1, 0, 2, 2, 0]])
    cav = pd.DataFrame({"label1": [1, 2], "label2": [1, 2]})
    out = object_columns(cav, objs)
    assert out["kind"].tolist() == ["cavity", "agglomerate"]
    assert out["touches_border"].tolist() == [False, True]
    assert out["area2_px"].tolist() == [3, 4] and "kind" not in cav
