"""Notebook 01's stage on real boards that nobody here rendered (OpenCV's own stereo samples,
``../shared/data/opencv_stereo``: 13 pairs, 640x480, 9x6 inner corners, square size unknown so
lengths are in squares), next to plain OpenCV; pairing of renamed files; reversed and foreign
views; a ChArUco rig with known truth."""
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from cavilib import calibration as cal
from cavilib import params as P
from cavilib.errors import CalibrationError, InputError
from cavilib.stages import calibration as stage
from cavilib.stages._common import context

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "opencv_stereo"
LEFT = sorted(DATA.glob("left*.jpg"))
RIGHT = sorted(DATA.glob("right*.jpg"))


def _params(tmp_path, cam1, cam2, *, seed=0, extra=""):
    text = f"""condition: {{name: real, sigma_ratio: 1.0, sigma_vi: 1.0, velocity_m_s: 8.0, alpha_deg: 0.0}}
source: files
calibration:
  board: {{type: chessboard, inner_corners: [9, 6], square_mm: 1.0}}
  images: {{cam1: "{cam1}", cam2: "{cam2}"}}
  split: {{calibration_fraction: 0.5, seed: {seed}}}
{extra}"""
    return P.loads(text, file=str(tmp_path / "real.yaml"), base_dir=str(tmp_path))


def _run(tmp_path, cam1=f"{DATA}/left*.jpg", cam2=f"{DATA}/right*.jpg", **kw):
    return stage.run(context(_params(tmp_path, cam1, cam2, **kw), str(tmp_path / "runs")))


def _plain_opencv(px1, px2, size):
    """What the OpenCV stereo sample does: each camera on its own, then stereoCalibrate with the
    intrinsics as a guess."""
    obj = [cal.board_object_points((9, 6), 1.0).astype(np.float32)] * len(px1)
    p1 = [p.astype(np.float32) for p in px1]
    p2 = [p.astype(np.float32) for p in px2]
    _, K1, D1, _, _ = cv2.calibrateCamera(obj, p1, size, None, None)
    _, K2, D2, _, _ = cv2.calibrateCamera(obj, p2, size, None, None)
    rms, K1, D1, K2, D2, R, T, _, _ = cv2.stereoCalibrate(
        obj, p1, p2, K1, D1, K2, D2, size, flags=cv2.CALIB_USE_INTRINSIC_GUESS,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9))
    return rms, float(np.linalg.norm(T)), K1, K2


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    if len(LEFT) != 13 or len(RIGHT) != 13:
        pytest.fail(f"{DATA}: expected OpenCV's 13 stereo sample pairs")
    return {s: _run(tmp_path_factory.mktemp(f"seed{s}"), seed=s) for s in range(5)}


def test_opencv_set_matches_plain_opencv_for_every_split(seeds):
    r0 = seeds[0]
    d = r0.delivered
    det = r0.detections
    px1 = det["calib"]["px1"] + det["test"]["px1"]
    px2 = det["calib"]["px2"] + det["test"]["px2"]
    assert len(px1) == 13 and not r0.summary["dropped_pairs"]
    rms, base, K1, K2 = _plain_opencv(px1, px2, (640, 480))
    assert d.stereo_rms_px == pytest.approx(rms, rel=0.10)
    assert d.stereo_rms_px < 0.3  # "a well-behaved calibration of this set: sub-0.3 px"
    assert d.baseline_mm == pytest.approx(base, rel=0.005)
    assert d.cam1.K[0, 0] == pytest.approx(K1[0, 0], rel=0.005)
    assert r0.summary["verdict"] == "ok"
    for s, r in seeds.items():
        c = r.delivered
        assert r.summary["verdict"] == "ok", (s, r.summary["verdict_reasons"])
        assert c.baseline_mm == pytest.approx(d.baseline_mm, rel=0.005), s
        for cam, ref in ((c.cam1, d.cam1), (c.cam2, d.cam2)):
            assert cam.K[0, 0] == pytest.approx(ref.K[0, 0], rel=0.005), s
            assert cam.K[1, 1] == pytest.approx(ref.K[1, 1], rel=0.005), s
        assert r.summary["delivered"]["baseline_squares"] == pytest.approx(3.33, abs=0.02)
        # the ranking's rank 1 is the selected model
        assert int(r.ranking.loc[r.ranking["rank"] == 1, "model"].iloc[0]) == r.selected


def test_opencv_corners_are_as_good_as_opencvs_own(seeds):
    """OpenCV's sample refines with an 11 x 11 window; the board-sized window does not do worse."""
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    own = []
    for files in (LEFT, RIGHT):
        cs = []
        for f in files:
            g = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            ok, c = cv2.findChessboardCorners(g, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                              | cv2.CALIB_CB_NORMALIZE_IMAGE)
            assert ok
            cs.append(cv2.cornerSubPix(g, c, (11, 11), (-1, -1), crit).reshape(-1, 2))
        own.append(cs)
    # OpenCV's own labels: make them consistent the way its sample assumes (same image direction)
    own2 = [c if np.dot(c[-1] - c[0], a[-1] - a[0]) > 0 else c[::-1] for a, c in zip(*own)]
    rms, base, _, _ = _plain_opencv(own[0], own2, (640, 480))
    d = seeds[0].delivered
    assert d.stereo_rms_px <= 1.10 * rms
    # the two agree on the rig within 1 % (the corner sets differ by their sub-pixel windows)
    assert d.baseline_mm == pytest.approx(base, rel=0.01)


def test_renamed_files_are_paired_by_frame_number(tmp_path, seeds):
    """cam1 000..012.jpg, cam2 img0..img12.jpg: sorted names would mispair (img10 < img2)."""
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    for k, (a, b) in enumerate(zip(LEFT, RIGHT)):
        shutil.copy(a, tmp_path / "c1" / f"{k:03d}.jpg")
        shutil.copy(b, tmp_path / "c2" / f"img{k}.jpg")
    r = _run(tmp_path, cam1=f"{tmp_path}/c1/*.jpg", cam2=f"{tmp_path}/c2/*.jpg")
    assert r.summary["pairing"] == {"calib": "frame number"}
    t = r.pairs
    assert all(int(Path(a).stem) == int(Path(b).stem[3:]) for a, b in zip(t.file1, t.file2))
    assert r.summary["verdict"] == "ok" and not r.summary["dropped_pairs"]
    assert r.delivered.stereo_rms_px == pytest.approx(seeds[0].delivered.stereo_rms_px, rel=1e-6)
    # numbers that do not match: cam2 img1..img13 -> every pair is two different poses
    for f in (tmp_path / "c2").glob("*.jpg"):
        f.rename(f.with_name(f"x{int(f.stem[3:]) + 1}.tmp"))
    for f in (tmp_path / "c2").glob("*.tmp"):
        f.rename(f.with_name(f"img{f.stem[1:]}.jpg"))
    with pytest.raises(InputError, match=r"fail the epipolar check.*000\.jpg \+ img0\.jpg|"
                                         r"fail the epipolar check.*001\.jpg \+ img1\.jpg"):
        _run(tmp_path, cam1=f"{tmp_path}/c1/*.jpg", cam2=f"{tmp_path}/c2/*.jpg")


def test_a_foreign_view_is_dropped_by_name(tmp_path):
    """right04.jpg replaced by right05.jpg: that pair shows two poses and is named."""
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    for a, b in zip(LEFT, RIGHT):
        shutil.copy(a, tmp_path / "c1" / a.name)
        shutil.copy(b, tmp_path / "c2" / b.name)
    shutil.copy(DATA / "right05.jpg", tmp_path / "c2" / "right04.jpg")
    r = _run(tmp_path, cam1=f"{tmp_path}/c1/*.jpg", cam2=f"{tmp_path}/c2/*.jpg")
    dropped = r.summary["dropped_pairs"]
    assert [Path(d["file1"]).name for d in dropped] == ["left04.jpg"]
    assert "epipolar" in dropped[0]["reason"]
    assert "left04.jpg" in stage.verdict_markdown(r)
    assert r.summary["n_pairs_used"] + r.summary["n_test_pairs_used"] == 12


def test_a_reversed_view_is_reoriented():
    det = cal.detect_in_files([LEFT, RIGHT], inner_corners=(9, 6))
    px1, px2 = det["px1"], det["px2"]
    bad = [q.copy() for q in px2]
    bad[4] = bad[4][::-1].copy()
    out = cal.orient_pairs(px1, bad)
    assert list(np.nonzero(out["reoriented"])[0]) == [4] and out["ok"].all()
    assert np.array_equal(out["px2"][4], px2[4])
    assert np.array_equal(bad[4], px2[4][::-1])  # input untouched
    assert out["epipolar_px"].max() < 0.5
    # a second view from another pose fits neither way: refused
    foreign = [q.copy() for q in px2]
    foreign[2] = px2[7].copy()
    out = cal.orient_pairs(px1, foreign)
    assert list(np.nonzero(~out["ok"])[0]) == [2]


def test_failed_verdict_stops_unless_accepted(tmp_path):
    """Every pair mispaired (left k with right k+1) and the pair checks switched off: the
    calibration is garbage, the verdict says so first in the summary, and the stage stops the
    chain unless `calibration.accept_poor` is set."""
    import json
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    for k, (a, b) in enumerate(zip(LEFT[:-1], RIGHT[1:])):
        shutil.copy(a, tmp_path / "c1" / f"{k:03d}.jpg")
        shutil.copy(b, tmp_path / "c2" / f"{k:03d}.jpg")
    off = "  pairs: {epipolar_tol_px: 10000.0, reject_k_median: 0.0}\n"
    globs = dict(cam1=f"{tmp_path}/c1/*.jpg", cam2=f"{tmp_path}/c2/*.jpg")
    with pytest.raises(CalibrationError, match=r"verdict: failed \(stereo reprojection error.*"
                                               r"accept_poor: true"):
        _run(tmp_path, extra=off, **globs)
    data = tmp_path / "runs" / "real" / "data"
    assert not (data / "calibration.json").exists()
    s = json.loads((data / "01_summary.json").read_text())
    assert list(s)[0] == "verdict" and s["verdict"] == "failed" and not s["accepted"]
    assert s["verdict_measures"]["stereo_rms_px"] > 3.0
    r = _run(tmp_path, extra=off + "  accept_poor: true\n", **globs)
    assert r.summary["verdict"] == "failed" and (data / "calibration.json").exists()
    assert stage.verdict_markdown(r).startswith("**Calibration verdict: FAILED**")


def _charuco_views(root, n, *, seed):
    """n stereo views of a ChArUco board (10 x 7 squares of 20 mm, 4x4 markers) through two known
    pinhole cameras (f = 1400 px, baseline 100 mm along x, 8 deg convergent)."""
    board = cv2.aruco.CharucoBoard((10, 7), 20.0, 14.0,
                                   cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    ppm = 8.0  # board image: 8 px per mm
    tex = board.generateImage((int(200 * ppm), int(140 * ppm)), marginSize=0)
    K = np.array([[1400.0, 0, 639.5], [0, 1400.0, 399.5], [0, 0, 1]])
    R2, _ = cv2.Rodrigues(np.array([0.0, np.deg2rad(-8.0), 0.0]))
    t2 = np.array([-100.0, 0.0, 12.0])
    rng = np.random.default_rng(seed)
    d1, d2 = root / "cam1", root / "cam2"
    d1.mkdir(parents=True)
    d2.mkdir(parents=True)
    k = 0
    while k < n:
        Rb, _ = cv2.Rodrigues(rng.uniform(-0.45, 0.45, 3) * [1, 1, 0.6])
        tb = np.array([rng.uniform(-60, 20), rng.uniform(-40, 20), rng.uniform(480, 620)])
        imgs = []
        for R, t in ((np.eye(3), np.zeros(3)), (R2, t2)):
            Rc, tc = R @ Rb, R @ tb + t
            # board image px (u, v) -> board mm (u/ppm, v/ppm, 0) -> image
            H = K @ np.column_stack([Rc[:, 0], Rc[:, 1], tc]) @ np.diag([1 / ppm, 1 / ppm, 1])
            img = cv2.warpPerspective(tex, H, (1280, 800), flags=cv2.INTER_AREA,
                                      borderValue=180)
            corners = cv2.perspectiveTransform(np.array([[[0, 0]], [[tex.shape[1], 0]],
                                                         [[tex.shape[1], tex.shape[0]]],
                                                         [[0, tex.shape[0]]]], float), H)
            if (corners < 10).any() or (corners[..., 0] > 1270).any() or \
                    (corners[..., 1] > 790).any():
                break
            imgs.append(cv2.GaussianBlur(img, (0, 0), 0.8))
        if len(imgs) == 2:
            cv2.imwrite(str(d1 / f"view{k:02d}.png"), imgs[0])
            cv2.imwrite(str(d2 / f"view{k:02d}.png"), imgs[1])
            k += 1
    return float(np.linalg.norm(t2))


def test_charuco_boards_in_the_chain(tmp_path):
    base = _charuco_views(tmp_path / "cal", 8, seed=1)
    _charuco_views(tmp_path / "test", 4, seed=2)
    text = f"""condition: {{name: aruco, sigma_ratio: 1.0, sigma_vi: 1.0, velocity_m_s: 8.0, alpha_deg: 0.0}}
source: files
calibration:
  board: {{type: charuco, inner_corners: [9, 6], square_mm: 20.0, marker_mm: 14.0, dictionary: DICT_4X4_50}}
  images: {{cam1: "{tmp_path}/cal/cam1/*.png", cam2: "{tmp_path}/cal/cam2/*.png"}}
  test_images: {{cam1: "{tmp_path}/test/cam1/*.png", cam2: "{tmp_path}/test/cam2/*.png"}}
  models: [1, 2]
"""
    p = P.loads(text, file=str(tmp_path / "aruco.yaml"), base_dir=str(tmp_path))
    r = stage.run(context(p, str(tmp_path / "runs")))
    assert r.summary["board_type"] == "charuco" and r.summary["verdict"] == "ok"
    d = r.delivered
    assert d.baseline_mm == pytest.approx(base, rel=0.01)
    assert d.cam1.K[0, 0] == pytest.approx(1400.0, rel=0.01)
    assert d.stereo_rms_px < 0.5  # rendered by warpPerspective: ~0.3 px
    assert r.statistics[r.selected]["mean_abs_pct"] < 1.0


def test_cavilib_run_prints_the_verdict_and_fails_on_failed(tmp_path, capsys):
    """`cavilib run --only 01` executes notebook 01: it prints the verdict; a failed calibration
    exits non-zero with the verdict's reasons (here every pair mispaired, checks switched off)."""
    from cavilib import cli
    head = ("condition: {name: %s, sigma_ratio: 1.0, sigma_vi: 1.0, velocity_m_s: 8.0, "
            "alpha_deg: 0.0}\nsource: files\ncalibration:\n"
            "  board: {type: chessboard, inner_corners: [9, 6], square_mm: 1.0}\n")
    good = tmp_path / "good.yaml"
    good.write_text(head % "good" + f'  images: {{cam1: "{DATA}/left*.jpg", '
                                    f'cam2: "{DATA}/right*.jpg"}}\n')
    assert cli.main(["run", str(good), "--only", "01", "--out", str(tmp_path / "runs")]) == 0
    assert "verdict: ok" in capsys.readouterr().out
    (tmp_path / "c1").mkdir()
    (tmp_path / "c2").mkdir()
    for k, (a, b) in enumerate(zip(LEFT[:-1], RIGHT[1:])):
        shutil.copy(a, tmp_path / "c1" / f"{k:03d}.jpg")
        shutil.copy(b, tmp_path / "c2" / f"{k:03d}.jpg")
    bad = tmp_path / "bad.yaml"
    bad.write_text(head % "bad" + f'  images: {{cam1: "{tmp_path}/c1/*.jpg", '
                                  f'cam2: "{tmp_path}/c2/*.jpg"}}\n'
                   "  pairs: {epipolar_tol_px: 10000.0, reject_k_median: 0.0}\n")
    assert cli.main(["run", str(bad), "--only", "01", "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert "CalibrationError" in err and "calibration verdict: failed" in err
    assert not (tmp_path / "runs" / "bad" / "data" / "calibration.json").exists()


def test_an_outlier_pair_is_rejected_and_the_rest_recalibrated():
    det = cal.detect_in_files([LEFT, RIGHT], inner_corners=(9, 6))
    obj = cal.board_object_points((9, 6), 1.0)
    px2 = [q.copy() for q in det["px2"]]
    px2[6] = px2[6] + np.random.default_rng(0).normal(0.0, 2.0, px2[6].shape)  # a smeared view
    out = cal.reject_outlier_pairs(obj, det["px1"], px2, (640, 480))
    assert list(np.nonzero(~out["keep"])[0]) == [6] and out["rounds"] == 1
    assert out["error_px"][6] > 3 * np.median(out["error_px"])
    clean = cal.calibrate_stereo([obj] * 12, [p for k, p in enumerate(det["px1"]) if k != 6],
                                 [p for k, p in enumerate(det["px2"]) if k != 6], (640, 480))
    assert out["calibration"].stereo_rms_px == pytest.approx(clean.stereo_rms_px, rel=1e-6)
    none = cal.reject_outlier_pairs(obj, det["px1"], det["px2"], (640, 480))
    assert none["keep"].all() and none["rounds"] == 0
    off = cal.reject_outlier_pairs(obj, det["px1"], px2, (640, 480), k_median=0.0)
    assert off["keep"].all()
