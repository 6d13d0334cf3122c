"""Stage 02 (dewarping under vacuum, §3.3): the twin's vacuum part, the stage and its errors.

The recovery of a known synthetic homography is in tests/test_dewarp.py; here the warp is the
physical one of the twin (a bulged window), and the 3-D claim of Table 3 is checked on
noise-free corners through the true optics (detected corners on a test-sized twin carry ~0.05 px
of detection noise, the size of the vacuum's own displacement, so a detected-corner comparison
would test the noise, not the correction).
"""
import shutil

import cv2
import numpy as np
import pytest

from cavilib import calibration as cal
from cavilib.dewarp import apply_homography
from cavilib.errors import ChainError, InputError, ParamsError
from cavilib.params import loads
from cavilib.stages import dewarp as stage
from cavilib.stages._common import context
from cavilib.synth.campaign import twin_rig
from cavilib.synth.pattern import sample_board_poses, true_corner_pixels
from cavilib.synth.vacuum import dewarp_poses, true_corners, vacuum_state

TINY = """
condition: {{name: {name}, sigma_ratio: {ratio}}}
seed: 5
twin:
  image_size: [480, 300]
  supersample: 2
  dewarp: {{n_fit: 2, n_test: 1, n_stereo_test: {n_stereo}}}
  window: {{youngs_modulus_gpa: {E}}}
"""


def tiny(name="t", ratio=0.97, n_stereo=2, E=3.2):
    return loads(TINY.format(name=name, ratio=ratio, n_stereo=n_stereo, E=E))


def true_calibration(params):
    """A stage-01 stand-in: model 1 calibrated on noise-free atmospheric corners of the rig."""
    rig = twin_rig(params)
    poses = sample_board_poses(10, [rig.cam1, rig.cam2], rig.window,
                               rng=np.random.default_rng(1))
    px = {c.name: [true_corner_pixels(p, c, rig.window) for p in poses]
          for c in (rig.cam1, rig.cam2)}
    return cal.calibrate_stereo(cal.board_object_points((9, 6), 5.0), px["cam1"], px["cam2"],
                                rig.cam1.image_size, model=1)


def with_calibration(params, runs):
    ctx = context(params, str(runs))
    cal.save_calibration(true_calibration(params), ctx.data / "calibration.json",
                         provenance={"test": True})
    return ctx


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    ctx = with_calibration(tiny(), runs)
    return ctx, stage.run(ctx)


# --------------------------------------------------------------------------------------------
# the physics, on noise-free corners
# --------------------------------------------------------------------------------------------

def test_dewarped_3d_error_below_undewarped_for_every_condition():
    """Conditions A/B/C: H fitted to the true warp predicts fresh vacuum corners to < 0.05 px,
    and the Table 3 error with dewarping is below the one without; the vacuum's effect grows
    from A to C."""
    without = []
    calib = true_calibration(tiny())
    for ratio in (0.97, 0.93, 0.89):
        p = tiny(ratio=ratio, n_stereo=6)
        t = true_corners(p)
        H = {}
        for c in ("cam1", "cam2"):
            fits = stage.fit_dewarp(list(t[f"fit_atm_{c}_corners_px"]),
                                    list(t[f"fit_vacuum_{c}_corners_px"]), camera=c)
            H[c] = fits["lstsq"][0]
            a, v = (t[f"test_{s}_{c}_corners_px"].reshape(-1, 2) for s in ("atm", "vacuum"))
            assert np.linalg.norm(v - a, axis=1).mean() > 0.02  # the vacuum does warp
            assert np.linalg.norm(apply_homography(a, H[c]) - v, axis=1).max() < 0.05
        s, e = stage.reprojection_check(calib, H, list(t["stereo_vacuum_cam1_corners_px"]),
                                        list(t["stereo_vacuum_cam2_corners_px"]),
                                        inner_corners=(13, 9), square_mm=5.0)
        assert s["with_dewarp"]["mean_mm"] < 0.9 * s["without_dewarp"]["mean_mm"]
        # dewarping brings every adjacent-corner distance back to its atmospheric value: the
        # same poses seen through the unbulged window (the calibration's own error remains)
        rig = twin_rig(p)
        poses = dewarp_poses(p, rig)["stereo"]
        atm = [[true_corner_pixels(q, cam, rig.window, inner_corners=(13, 9)) for q in poses]
               for cam in (rig.cam1, rig.cam2)]
        e_atm = cal.heldout_errors(calib, cal.board_object_points((13, 9), 5.0), atm[0], atm[1],
                                   square_mm=5.0)["error_mm"].to_numpy()
        rms = {k: np.sqrt(np.mean((v["error_mm"].to_numpy() - e_atm) ** 2)) for k, v in e.items()}
        assert rms["with_dewarp"] < 0.2 * rms["without_dewarp"]
        without.append(s["without_dewarp"]["mean_mm"])
    assert without[0] < without[1] < without[2]


def test_vacuum_state_follows_eq1_and_the_plate():
    a, c = vacuum_state(tiny(ratio=0.97)), vacuum_state(tiny(ratio=0.89))
    p = tiny()
    p_inf = p.fluid.p_vapour_pa + p.condition.sigma_v * 0.5 * p.fluid.rho_kg_m3 * 8.0 ** 2
    assert a["p_inf_pa"] == pytest.approx(p_inf)
    assert a["delta_p_pa"] == pytest.approx(101325.0 - p_inf)
    assert c["delta_p_pa"] > a["delta_p_pa"] and c["bulge_mm"] < a["bulge_mm"] < 0  # into tunnel


# --------------------------------------------------------------------------------------------
# the stage on rendered, detected images
# --------------------------------------------------------------------------------------------

def test_stage_writes_homographies_and_summary(twin_run):
    ctx, r = twin_run
    d = stage.load_dewarp(ctx)
    for k in ("H", "H_lstsq", "H_ransac"):
        assert set(d[k]) == {"cam1", "cam2"} and all(h.shape == (3, 3) for h in d[k].values())
    np.testing.assert_allclose(d["H"]["cam1"], r.H["cam1"])
    assert d["H_cam1_to_cam2"].shape == (3, 3) and d["image_size"] == (480, 300)
    s = r.summary
    for c in ("cam1", "cam2"):
        rp = s["residual_px"][c]
        assert set(rp["before"]) == {"mean", "max"} and set(rp["after"]) == {"mean", "max"}
        assert rp["lstsq"]["fit"]["after"]["mean"] < rp["lstsq"]["fit"]["before"]["mean"]
        tt = s["twin_truth"]["per_camera"][c]
        # what H misses of the true warp is well below the warp itself
        assert tt["homography_model_error_px"]["mean"] < 0.5 * tt["true_displacement_px"]["mean"]
        assert tt["detection_error_px"]["mean"] < 0.15
    for k in ("with_dewarp", "without_dewarp"):
        assert set(s["reprojection"][k]) >= {"mean_mm", "max_mm", "mean_pct", "max_pct"}
        assert s["reprojection"][k]["mean_mm"] < 0.1
    assert s["n_pairs"] == {"fit": 2, "test": 1, "stereo": 2, "stereo_board_not_found": 0}
    assert s["bulge_mm"] < 0 and s["delta_p_pa"] > 7e4
    assert (ctx.data / "02_residuals.csv").is_file()
    assert set(r.residuals["estimator"]) == {"ransac", "lstsq"}
    facts = stage.check_facts(r)
    assert facts["true_corners_with_below_without"]
    # the verdict comes first, in bold in the notebook; the twin's pairs are all kept
    assert list(s)[0] == "verdict" and s["verdict"] in ("ok", "poor")
    assert s["dropped_pairs"] == [] and facts["n_pairs_dropped"] == 0
    assert stage.verdict_markdown(s).startswith(f"**Dewarp verdict: {s['verdict'].upper()}**")


def test_zero_deflection_gives_identity(tmp_path):
    """A window too stiff to bulge: the fitted dewarp is the identity within detection noise."""
    p = tiny(name="stiff", E=3.2e6)
    assert abs(vacuum_state(p)["bulge_mm"]) < 1e-6
    r = stage.run(with_calibration(p, tmp_path))
    for c in ("cam1", "cam2"):
        pts = r.residuals.query("camera == @c and estimator == 'ransac'")[["x_px", "y_px"]]
        m = pts.to_numpy()
        shift = np.linalg.norm(apply_homography(m, r.H[c]) - m, axis=1)
        assert shift.max() < 0.06
        assert r.summary["twin_truth"]["per_camera"][c]["true_displacement_px"]["max"] < 1e-6


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------

def test_fewer_than_four_corners():
    m = np.array([[10.0, 10.0], [50.0, 12.0], [30.0, 40.0]])
    with pytest.raises(InputError, match="cam2: only 3 matched corners.*at least 4"):
        stage.fit_dewarp([m], [m + 0.1], camera="cam2")


def test_load_dewarp_before_stage_02(tmp_path):
    with pytest.raises(ChainError, match="run notebook 02"):
        stage.load_dewarp(context(tiny(name="empty"), str(tmp_path)))


def _files_params(root, twin_run):
    """Copy the twin's images into a user-style folder and a `source: files` params text."""
    ctx, _ = twin_run
    src = ctx.twin / "dewarp"
    for s in ("fit", "test"):
        for st in ("atm", "vacuum"):
            for c in ("cam1", "cam2"):
                shutil.copytree(src / s / st / c, root / s / st / c)
    g = lambda s, st, c: str(root / s / st / c / "*.png")
    text = f"""
condition: {{name: user, sigma_ratio: 0.97}}
source: files
calibration: {{board: {{inner_corners: [13, 9], square_mm: 5.0}}}}
dewarp:
  images:
    atm: {{cam1: "{g('fit', 'atm', 'cam1')}", cam2: "{g('fit', 'atm', 'cam2')}"}}
    vacuum: {{cam1: "{g('fit', 'vacuum', 'cam1')}", cam2: "{g('fit', 'vacuum', 'cam2')}"}}
  test_images:
    atm: {{cam1: "{g('test', 'atm', 'cam1')}", cam2: "{g('test', 'atm', 'cam2')}"}}
    vacuum: {{cam1: "{g('test', 'vacuum', 'cam1')}", cam2: "{g('test', 'vacuum', 'cam2')}"}}
"""
    return text


def test_user_files_run_and_bad_images(tmp_path, twin_run):
    text = _files_params(tmp_path, twin_run)
    ctx = context(loads(text), str(tmp_path / "runs"))
    cal.save_calibration(true_calibration(tiny()), ctx.data / "calibration.json",
                         provenance={"test": True})
    r = stage.run(ctx)  # stereo pairs default to the vacuum images of both cameras
    assert r.summary["n_pairs"]["stereo"] == 3 and r.summary["bulge_mm"] is None
    assert "paired by frame number" in r.summary["stereo_set"]
    # a vacuum image without the board
    bad = sorted((tmp_path / "test" / "vacuum" / "cam2").glob("*.png"))[0]
    good = cv2.imread(str(bad), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(bad), np.full_like(good, 80))
    with pytest.raises(InputError, match=f"{bad.name}: no chessboard of 13x9"):
        stage.run(ctx)
    # a vacuum image of another size
    cv2.imwrite(str(bad), cv2.resize(good, (400, 250)))
    with pytest.raises(InputError, match="400x250 px but the other dewarp images are 480x300"):
        stage.run(ctx)
    # an image without its partner: paired by frame number, the others go on
    cv2.imwrite(str(bad), good)
    vac2 = sorted((tmp_path / "fit" / "vacuum" / "cam2").glob("*.png"))
    vac2[0].unlink()
    r = stage.run(ctx)
    assert r.summary["n_pairs"]["stereo"] == 2
    # names without frame numbers and unequal counts cannot be paired
    for k, f in enumerate(vac2[1:]):
        f.rename(f.with_name("abcdefgh"[k] + ".png"))
    with pytest.raises(ParamsError, match="pairing by sorted name needs as many images"):
        stage.run(ctx)


def test_files_source_needs_dewarp_images(tmp_path):
    p = loads("source: files\ncondition: {name: nofiles}\n")
    ctx = with_calibration(p, tmp_path)
    with pytest.raises(ParamsError, match="dewarp.images"):
        stage.run(ctx)
