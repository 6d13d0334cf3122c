"""Stage 05 on one camera (source: files, no stereo data): units, orientation, scale, guards."""
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from cavilib.errors import ChainError, InputError, ParamsError
from cavilib.params import ORIENTATIONS, load, loads
from cavilib.segment import regionprops_table, segment
from cavilib.stages import bubbles as stage
from cavilib.stages import rp_compare
from cavilib.stages._common import context
from cavilib.stages._segment import mark_roi_border, segment_kwargs, segment_roi

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "../shared/data/cavitation_video_hssa1002"

# the synthetic video: a bright disk crossing a dark frame right to left (raw camera frames)
H, W, R = 80, 120, 6.0
X_RAW = [100.0 - 6.0 * i for i in range(12)]
Y_RAW = 30.0


def _disk_frame(x, y, seed):
    yy, xx = np.mgrid[0:H, 0:W]
    rng = np.random.default_rng(seed)
    img = 20.0 + rng.normal(0.0, 1.0, (H, W))
    img[(xx - x) ** 2 + (yy - y) ** 2 <= R ** 2] = 120.0
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def disk_video(tmp_path_factory):
    d = tmp_path_factory.mktemp("fast")
    for i, x in enumerate(X_RAW):
        cv2.imwrite(str(d / f"f{i:03d}.png"), _disk_frame(x, Y_RAW, seed=i))
    return d


def _files_params(tmp_path, video_dir, extra="", segment="{polarity: bright}"):
    text = (f"condition: {{name: onecam}}\nsource: files\nbubbles:\n"
            f"  video: '{video_dir}/*.png'\n  fps: 10000\n"
            f"  segment: {segment}\n" + extra)
    f = tmp_path / "onecam.yaml"
    f.write_text(text)
    return load(f)


@pytest.mark.parametrize("orientation", ORIENTATIONS)
def test_orient_moves_a_known_blob(orientation):
    """A blob at (x, y) of a rows x cols frame lands where each turn puts it."""
    img = _disk_frame(30.0, 20.0, seed=0)
    x, y = 30.0, 20.0
    expected = {"none": (x, y), "rot180": (W - 1 - x, H - 1 - y), "fliplr": (W - 1 - x, y),
                "flipud": (x, H - 1 - y), "rot90cw": (H - 1 - y, x),
                "rot90ccw": (y, W - 1 - x)}[orientation]
    out = stage.orient(img, orientation)
    assert out.shape == (img.shape if orientation not in ("rot90cw", "rot90ccw")
                         else img.shape[::-1])
    props = regionprops_table(segment(out, method="classical", polarity="bright"))
    assert len(props) == 1
    assert props[["x_px", "y_px"]].to_numpy()[0] == pytest.approx(expected, abs=0.05)
    assert np.array_equal(img, _disk_frame(30.0, 20.0, seed=0))      # input not modified


def test_pixel_run_without_stereo(tmp_path, disk_video):
    """No cavities.parquet, no scale: the stage runs, in px, on the turned frames; notebook
    06 then refuses with the key that gives a scale."""
    p = _files_params(tmp_path, disk_video, "  orientation: rot180\n")
    ctx = context(p, str(tmp_path / "runs"))
    assert stage.calibration_mode(ctx) == "single"
    r = stage.run(ctx)
    s = r.summary
    assert s["units"] == {"area": "px2", "position": "px", "x_c": False, "speed": "px/s",
                          "scale": "none"}
    assert s["scale_fit"] is None and s["orientation"] == "rot180"
    assert not {"area_mm2", "x_mm", "x_c"} & set(r.tracks.columns)
    det = r.detections.sort_values("frame")
    assert len(det) == len(X_RAW)
    # rot180: the disk at raw x = 100 - 6 i runs left to right at W - 1 - x
    np.testing.assert_allclose(det["x_px"], [W - 1 - x for x in X_RAW], atol=0.05)
    np.testing.assert_allclose(det["y_px"], H - 1 - Y_RAW, atol=0.05)
    assert abs(np.median(det["area_px"]) / (np.pi * R ** 2) - 1) < 0.15
    assert s["flow_prior_px_per_frame"][0] == pytest.approx(6.0, abs=0.1)
    st = pd.read_csv(ctx.data / "structures.csv")
    assert len(st) == 1 and st["speed_px_s"].iloc[0] == pytest.approx(6.0 * 10000, rel=0.02)
    assert {"max_area_px2", "speed_px_s"} <= set(r.features.columns) or len(r.features) == 0
    with pytest.raises(ChainError, match=r"bubbles\.scale\.mm_per_px.*re-run notebook 05"):
        rp_compare.load_tracks(ctx)


def test_user_scale_from_edges_and_mm_per_px(tmp_path, disk_video):
    """x/c from the edge columns of the turned frame; mm from chord / (te - le) or mm_per_px."""
    le, te = 10.0, 110.0
    p = _files_params(tmp_path, disk_video, f"  orientation: rot180\n"
                      f"  scale: {{leading_edge_px: {le}, trailing_edge_px: {te}}}\n"
                      f"foil: {{chord_mm: 50.0}}\n")
    r = stage.run(context(p, str(tmp_path / "runs_edges")))
    det = r.detections.sort_values("frame")
    k = 50.0 / (te - le)
    assert r.summary["units"]["area"] == "mm2" and r.summary["units"]["x_c"]
    assert r.summary["image_scale"]["mm_per_px"] == pytest.approx(k)
    np.testing.assert_allclose(det["x_c"], [(W - 1 - x - le) / (te - le) for x in X_RAW],
                               atol=1e-3)
    np.testing.assert_allclose(det["area_mm2"], det["area_px"] * k * k)
    np.testing.assert_allclose(det["x_mm"], (det["x_px"] - le) * k)
    # mm_per_px wins over the chord; mm_from_chord: false keeps px2 with x/c
    p2 = _files_params(tmp_path, disk_video, "  scale: {mm_per_px: 0.1}\n")
    s2 = stage.user_scale(p2)
    assert s2.mm_per_px == 0.1 and s2.leading_edge_px is None and s2.units["x_c"] is False
    p3 = _files_params(tmp_path, disk_video, f"  scale: {{leading_edge_px: {le}, "
                       f"trailing_edge_px: {te}, mm_from_chord: false}}\n")
    assert stage.user_scale(p3).units == {"area": "px2", "position": "px", "x_c": True,
                                          "speed": "px/s", "scale": "edges (x/c only)"}
    # edges in the wrong order (flow right to left) name the orientation key
    p4 = _files_params(tmp_path, disk_video, "  scale: {leading_edge_px: 110, "
                       "trailing_edge_px: 10}\n")
    with pytest.raises(ParamsError, match=r"bubbles\.orientation"):
        stage.user_scale(p4)


def test_requirements_and_twin_orientation(tmp_path):
    """`cavilib check`'s view: a files run of 05 without bubbles.video is not ok."""
    p = loads("source: files\n", file=str(tmp_path / "x.yaml"), base_dir=str(tmp_path))
    req = stage.requirements(p)
    assert len(req) == 1 and "bubbles.video" in req[0]
    assert stage.requirements(load(ROOT / "params/ci.yaml")) == []
    p_tw = load(ROOT / "params/ci.yaml", bubbles__orientation="rot180")
    with pytest.raises(ParamsError, match="source: files"):
        stage.fast_source(context(p_tw, str(tmp_path / "runs")))


def test_one_segmentation_section_for_both_stages():
    """cavities.segment and bubbles.segment: same keys, one translation; stage defaults kept;
    an old key names its new place."""
    p = load(ROOT / "params/ci.yaml")
    kc = segment_kwargs(p.cavities.segment, key="cavities.segment", return_margin=True)
    kb = segment_kwargs(p.bubbles.segment, key="bubbles.segment")
    assert set(kc) - {"return_margin"} == set(kb)
    assert (kc["edge_mode"], kc["psf_sigma_px"]) == ("local", 0.8)
    assert (kb["edge_mode"], kb["psf_sigma_px"], kb["split_min_distance_px"]) == (
        "object", 0.0, 3.0)
    assert kb["closing_px"] == kc["closing_px"] == 2
    other = segment_kwargs(load(ROOT / "params/ci.yaml", bubbles__segment__method="unet")
                           .bubbles.segment, key="bubbles.segment")
    assert other == {"method": "unet", "min_area_px": 6}
    with pytest.raises(ParamsError, match=r"moved to `cavities\.segment\.background_px`"):
        loads("cavities: {background_px: 32}\n")
    with pytest.raises(ParamsError, match=r"bubbles\.segment\.sam\.encoder"):
        segment_kwargs(load(ROOT / "params/ci.yaml", bubbles__segment__method="sam")
                       .bubbles.segment, key="bubbles.segment")


def test_roi_segments_only_its_region():
    """Objects outside the roi are gone, inside ones are unchanged, a cut one touches the border."""
    img = np.clip(20 + np.random.default_rng(1).normal(0, 1, (60, 100)), 0, 255).astype(np.uint8)
    for x in (15, 50, 85):
        cv2.circle(img, (x, 30), 5, 120, -1)
    roi = (30, 0, 87, 60)                               # cuts the right disk (80-90) at x = 87
    lab = segment_roi(img, roi, method="classical", polarity="bright", min_area_px=6)
    props = mark_roi_border(regionprops_table(lab), roi)
    assert len(props) == 2 and lab[:, :30].max() == 0 and lab[:, 87:].max() == 0
    mid = props.iloc[np.argmin(np.abs(props["x_px"] - 50))]
    full = regionprops_table(segment(img, method="classical", polarity="bright", min_area_px=6))
    ref = full.iloc[np.argmin(np.abs(full["x_px"] - 50))]
    assert mid["area_px"] == ref["area_px"] and not mid["touches_border"]
    assert props["touches_border"].sum() == 1


def test_real_video_eight_frames(tmp_path):
    """The worked example on 8 real frames (18 kfps, flow right to left -> rot180): px areas,
    x/c from edges.csv, detections inside the roi, nothing read from stereo stages."""
    assert len(list(VIDEO.glob("*.tif"))) == 50
    edges = pd.read_csv(VIDEO / "edges.csv").set_index("label").loc["hssa1002"]
    p = load(ROOT / "params/example_hssa1002.yaml", bubbles__max_frames=8)
    assert (p.bubbles.scale.leading_edge_px, p.bubbles.scale.trailing_edge_px) == (
        edges["leading_edge"], edges["trailing_edge"])
    ctx = context(p, str(tmp_path / "runs"))
    r = stage.run(ctx)
    s = r.summary
    assert s["n_fast_frames"] == 8 and s["units"]["area"] == "px2" and s["units"]["x_c"]
    assert not (ctx.data / "cavities.parquet").exists()
    det = r.detections
    assert len(det) >= 8 and "area_mm2" not in det.columns
    x0, y0, x1, y1 = p.bubbles.segment.roi
    assert det["x_px"].between(x0, x1).all() and det["y_px"].between(y0, y1).all()
    np.testing.assert_allclose(det["x_c"], (det["x_px"] - 40) / (603 - 40))
    # the attached sheet sits at the leading edge of the turned frame: the largest structure
    # of frame 0 lies in the upstream half (raw frames have it on the right)
    f0 = det[det["frame"] == 0]
    assert f0.loc[f0["area_px"].idxmax(), "x_c"] < 0.5
    st = pd.read_csv(ctx.data / "structures.csv")
    assert {"max_area_px", "x_c_first", "speed_px_s"} <= set(st.columns)
    assert st["max_area_px"].max() > 10000                # the sheet / cloud: >= 1e4 px2


def test_video_as_its_own_reference(tmp_path, disk_video):
    """bubbles.segment.reference = the video itself: its per-pixel median is the bare
    background (the disk moves), turned like the frames; a reference of another size is named."""
    p = _files_params(tmp_path, disk_video, "  orientation: rot180\n",
                      segment=f"{{polarity: bright, reference: '{disk_video}/*.png', "
                              f"reference_percentile: 50}}")
    ref = stage.fast_reference(p)
    assert ref.image.shape == (H, W)
    assert abs(float(np.median(ref.image)) - 20.0) <= 0.5 and ref.image.max() < 40   # uint8 noise
    det = stage.detect_frames(stage.fast_source(context(p, str(tmp_path / "r")))[0], p)
    np.testing.assert_allclose(det.sort_values("frame")["x_px"], [W - 1 - x for x in X_RAW],
                               atol=0.1)
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "a.png"), np.full((40, 60), 20, np.uint8))
    p2 = _files_params(tmp_path, disk_video, segment=f"{{reference: '{small}/*.png'}}")
    with pytest.raises(InputError, match=r"bubbles\.segment\.reference.*60x40"):
        stage.detect_frames(stage.fast_source(context(p2, str(tmp_path / "r2")))[0], p2)
