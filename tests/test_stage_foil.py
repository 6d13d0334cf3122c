"""Stage 03 (foil surface from laser dots) and the laser twin: recovery of a known surface and
the error paths. The cameras are the twin's true ones (refraction off, so the pinhole + distortion
model is exact), re-expressed in camera 1's frame like a calibration, so these tests do not
depend on stages 01-02 and isolate the stage's own accuracy."""
import numpy as np
import pandas as pd
import pytest

from cavilib import foil as fl
from cavilib.calibration import StereoCalibration
from cavilib.errors import CavilibError, InputError
from cavilib.io import write_png
from cavilib.matching import plane_homography
from cavilib.optics import Camera
from cavilib.params import loads
from cavilib.stages import foil as stage
from cavilib.stages._common import context
from cavilib.synth.campaign import twin_rig
from cavilib.synth.laser import ensure_laser

TINY = """
condition: {name: foiltest}
seed: 5
twin:
  image_size: [480, 300]
  supersample: 2
  refraction: false
  laser: {n_frames: 60, dots_per_frame: 5, pose_offset_mm: 0.4, pose_angle_deg: 0.25}
foil:
  surface: {dx_mm: 1.0, dy_mm: 1.0, y_range_mm: [-30, 30]}
"""


def _in_cam1_frame(rig):
    """The true cameras as a calibration would return them (world = camera 1's frame)."""
    c1, c2 = rig.cam1, rig.cam2
    R = c2.R @ c1.R.T
    cam1 = c1.with_(R=np.eye(3), T=np.zeros(3))
    cam2 = c2.with_(R=R, T=c2.T - R @ c1.T)
    return StereoCalibration(cam1, cam2, (0.0, 0.0), np.zeros((1, 2)), 0.0, 1, 0, 1,
                             np.eye(3), np.eye(3))


def _upstream(params):
    rig = twin_rig(params)
    calib = _in_cam1_frame(rig)
    # no window: vacuum = atmospheric geometry (H = I); H12 from the chord-plane homography of the
    # true cameras (between undistorted pixels, so independent of the world frame)
    dw = {"H": {"cam1": np.eye(3), "cam2": np.eye(3)},
          "H_cam1_to_cam2": plane_homography(rig.cam1, rig.cam2, z_mm=5.0),
          "image_size": rig.cam1.image_size}
    return calib, dw


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    params = loads(TINY)
    ctx = context(params, str(tmp_path_factory.mktemp("runs")))
    calib, dw = _upstream(params)
    return ctx, calib, dw


@pytest.fixture(scope="module")
def result(tiny):
    ctx, calib, dw = tiny
    return stage.run(ctx, calibration=calib, dewarp=dw)


def test_twin_video_is_lazy_deterministic_and_has_distractors(tiny):
    ctx, _, _ = tiny
    tw = ensure_laser(ctx.params, ctx.twin)
    v1, v2 = tw["videos"]["cam1"], tw["videos"]["cam2"]
    assert len(v1) == len(v2) == 60
    assert not list((ctx.twin / "laser").glob("*.png"))  # no video on disk
    a = v1[7]
    assert a.dtype == np.uint8 and a.shape == (300, 480)
    assert np.array_equal(a, v1[7]) and not np.array_equal(a, v1[8])
    truth = pd.read_parquet(tw["truth"])
    assert {"dot", "reflection", "glint"} <= set(truth["kind"])
    assert truth.frame.nunique() < 60  # a frame with the pointer off
    dots = truth[truth.kind == "dot"]
    assert (dots.visible_cam1 != dots.visible_cam2).any()  # a dot seen by one camera only
    # the dots lie on the true surface
    d = fl.foil_normal_distance(dots[["x_mm", "y_mm", "z_mm"]].to_numpy(), tw["pose"])
    assert np.abs(d).max() < 1e-4  # the polyline distance is exact to ~1e-5 mm
    # the true pose is a sub-millimetre offset and a small rotation
    assert 0 < np.abs(tw["pose"].offset_mm).max() <= 0.4
    assert 0 < np.abs(tw["pose"].angles_deg).max() <= 0.25


def test_known_surface_recovered(result, tiny):
    ctx, calib, _ = tiny
    s = result.summary
    # the stated tolerances: surface within 0.05 mm RMS of the truth, pose within 0.1 mm / 0.1 deg
    assert s["surface_rms_mm"] <= 0.05
    assert s["pose_error"]["offset_mm"] < 0.1
    assert s["pose_error"]["angle_deg"] < 0.1
    assert s["n_frames_without_dots"] >= 1
    assert s["n_points_fitted"] > 100
    g = fl.load_surface(ctx.data / "foil_surface.npz")
    assert g["grid_shape"] == tuple(s["grid_shape"])
    assert np.all(g["area_mm2"] > 0)
    assert g["x_c"].min() == pytest.approx(0.0) and g["x_c"].max() == pytest.approx(0.85)
    # the grid is in the calibrated frame: it projects into the calibrated camera 1's image
    from cavilib.optics import project_points
    mid = g["points_mm"][len(g["points_mm"]) // 2]
    px = project_points(mid[None], calib.cam1)[0]
    assert 0 < px[0] < 480 and 0 < px[1] < 300
    assert (ctx.data / "03_summary.json").is_file()


def test_matching_mismatch_rate_below_bound(result):
    # bound: below 3 % of the matches on the twin, both passes; the homography filter removes
    # candidates that the epipolar constraint alone keeps (reflections, glints)
    for name, rep in result.reports.items():
        assert rep["mismatch_rate"] < 0.03, name
        assert rep["removed_epipolar"] > 0
    assert sum(r["removed_homography"] for r in result.reports.values()) > 0
    assert set(result.reports) == {"pass1", "pass2"}
    # the refined homography predicts the foil's dots better
    assert (result.reports["pass2"]["median_transfer_px"]
            < result.reports["pass1"]["median_transfer_px"])


def test_spline_method_recovers_surface(tiny):
    ctx, calib, dw = tiny
    import dataclasses
    p = ctx.params
    sp = dataclasses.replace(p.foil.surface, method="spline", x_range_c=(0.1, 0.8))
    p2 = dataclasses.replace(p, foil=dataclasses.replace(p.foil, surface=sp))
    ctx2 = dataclasses.replace(ctx, params=p2)
    r = stage.run(ctx2, calibration=calib, dewarp=dw)
    assert r.summary["method"] == "spline"
    assert r.summary["surface_rms_mm"] < 0.1


def _png_videos(tmp_path, n1, n2, *, with_dot=False):
    rng = np.random.default_rng(0)
    for cam, n in (("cam1", n1), ("cam2", n2)):
        for i in range(n):
            img = (40 + rng.normal(0, 1.0, (120, 160))).clip(0, 255).astype(np.uint8)
            write_png(tmp_path / cam / f"{i:03d}.png", img)
    return {c: str(tmp_path / c / "*.png") for c in ("cam1", "cam2")}


def _files_ctx(tmp_path, globs):
    text = ("condition: {name: files}\nsource: files\nfoil:\n  video: {cam1: '%s', cam2: '%s'}\n"
            % (globs["cam1"], globs["cam2"]))
    return context(loads(text), str(tmp_path / "runs"))


def test_no_dots_in_any_frame_is_a_clear_error(tmp_path, tiny):
    _, calib, dw = tiny
    ctx = _files_ctx(tmp_path, _png_videos(tmp_path, 3, 3))
    with pytest.raises(InputError, match="no laser dot detected in any of its 3 frames"):
        stage.run(ctx, calibration=calib, dewarp=dw)


def test_video_of_wrong_length_is_a_clear_error(tmp_path, tiny):
    _, calib, dw = tiny
    globs = _png_videos(tmp_path, 3, 2)
    ctx = _files_ctx(tmp_path, globs)
    with pytest.raises(CavilibError) as err:
        stage.run(ctx, calibration=calib, dewarp=dw)
    msg = str(err.value)
    assert "3 frames for cam1" in msg and "2 for cam2" in msg
    assert globs["cam1"] in msg and globs["cam2"] in msg


def test_bad_dewarp_dict_is_a_clear_error(tiny):
    ctx, calib, _ = tiny
    with pytest.raises(InputError, match="H_cam1_to_cam2"):
        stage.run(ctx, calibration=calib, dewarp={"H": {"cam1": np.eye(3), "cam2": np.eye(3)}})


def test_align_and_fit_in_an_arbitrary_frame():
    # a noisy cloud on a known pose, seen in a rotated and shifted frame (like camera 1's)
    rng = np.random.default_rng(3)
    true = fl.FoilPose((0.3, 0.0, -0.2), (0.1, -0.2, 0.15))
    xc = rng.uniform(0.0, 0.8, 600)
    y = rng.uniform(-40, 40, 600)
    P = fl.foil_surface_points(xc, y, true)
    P += 0.05 * rng.standard_normal(P.shape)
    ang = np.deg2rad(170.0)
    Rf = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    tf = np.array([-85.0, 30.0, 300.0])
    Q = P @ Rf.T + tf
    view = Rf @ np.array([85.0, -50.0, 300.0]) + tf
    pose, res, inl, _ = fl.align_and_fit(Q, viewpoint=view)
    back = fl.FoilPose.from_matrix(Rf.T @ pose.matrix, Rf.T @ (pose.offset_mm - tf))
    err = fl.pose_error(back, true)
    assert err["offset_mm"] < 0.03 and err["angle_deg"] < 0.03
    assert np.sqrt(np.mean(res[inl] ** 2)) < 0.07
