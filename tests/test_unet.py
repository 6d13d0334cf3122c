"""Tests of cavilib.unet (the default learned segmenter) and segment()'s default dispatch.

The shipped model is checked against real hand-labelled frames from ``../shared/data/`` (its
recorded validation IoU, a floor); the loading / pre-processing code against tiny ONNX models made
here with the ``onnx`` package, whose output is known in closed form.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from cavilib import unet
from cavilib.errors import CavilibError, InputError, ModelError, ParamsError
from cavilib.segment import segment

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "cavitation_labelled"
META = json.loads(unet.DEFAULT_MODEL.with_suffix(".json").read_text())
# a subset of the validation frames: the first and the last frame of each held-out block
VAL = META["validation"]["frames"]
SUBSET = sorted(set(VAL[::10]) | set(VAL[9::10]))
RECORDED = dict(zip(VAL, META["validation"]["iou"]))


def _frame(n):
    img = cv2.imread(str(DATA / "img" / f"image_{n:04d}.png"), cv2.IMREAD_GRAYSCALE)
    mask = cv2.imread(str(DATA / "mask" / f"image_{n:04d}.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None and mask is not None, f"real frame {n} missing under {DATA}"
    return img, mask > 0


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


@pytest.fixture(scope="module")
def real():
    return {n: _frame(n) for n in SUBSET}


# ------------------------------------------------------------------ the shipped model, real data
def test_shipped_model_reproduces_recorded_validation_iou(real):
    for n, (img, mask) in real.items():
        got = _iou(unet.segment_unet(img), mask)
        assert abs(got - RECORDED[n]) < 2e-3, f"frame {n}: IoU {got:.4f} vs {RECORDED[n]:.4f}"


def test_real_frames_iou_above_floor(real):
    ious = np.array([_iou(segment(img) > 0, mask) for img, mask in real.values()])
    floor = META["validation"]["floor"]
    assert ious.mean() >= floor["mean"], ious
    # the lower quartile: a typical poor frame, which a mean carried by easy frames hides
    assert np.percentile(ious, 25) >= floor["q25"], ious
    assert ious.min() >= floor["min"], ious


def test_learned_beats_classical_on_a_real_frame(real):
    n = SUBSET[0]
    img, mask = real[n]
    assert _iou(segment(img) > 0, mask) > _iou(segment(img, method="classical") > 0, mask) + 0.2


def test_deterministic_and_dtype_independent(real):
    img, mask = real[SUBSET[1]]
    a = unet.segment_unet(img)
    b = unet.segment_unet(img.copy())
    np.testing.assert_array_equal(a, b)
    # with the flip test-time augmentation: a similar, not the same, mask
    assert 0.8 < _iou(unet.segment_unet(img, flips=True), a) < 1.0
    # 16-bit (x257), float and BGR versions of the same frame: same normalised input
    for other in (img.astype(np.uint16) * 257, img.astype(np.float64) / 255.0,
                  np.dstack([img] * 3)):
        assert _iou(unet.segment_unet(other), a) > 0.999
    p = unet.predict_proba(img)
    assert p.dtype == np.float32 and p.shape == img.shape and 0 <= p.min() and p.max() <= 1
    np.testing.assert_array_equal(p > 0.5, a)


def test_segment_default_is_unet_and_labels_regions(real):
    img, _ = real[SUBSET[2]]
    lab = segment(img)
    assert lab.dtype == np.int32 and lab.shape == img.shape
    np.testing.assert_array_equal(lab > 0, _drop_small(unet.segment_unet(img), 12))
    n, ref = cv2.connectedComponents((lab > 0).view(np.uint8), connectivity=8)
    assert lab.max() == n - 1
    # classical options need method="classical"
    with pytest.raises(ParamsError, match="classical"):
        segment(img, background_px=30)
    with pytest.raises(ParamsError, match="classical"):
        segment(img, polarity="dark")
    with pytest.raises(InputError, match="threshold"):
        segment(img, threshold=1.5)


def _drop_small(mask, min_px):
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_px
    keep[0] = False
    return keep[lab]


# ------------------------------------------------------------------ tiny models, closed forms
def _tiny_model(path, rows=88, cols=160, gain=10.0, two_inputs=False):
    """logit = gain * (x - 0.5): a threshold of the normalised image at mid-range."""
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 1, rows, cols])
    y = helper.make_tensor_value_info("logit", TensorProto.FLOAT, ["batch", 1, rows, cols])
    half = helper.make_tensor("half", TensorProto.FLOAT, [], [0.5])
    g = helper.make_tensor("gain", TensorProto.FLOAT, [], [gain])
    nodes = [helper.make_node("Sub", ["image", "half"], ["d"]),
             helper.make_node("Mul", ["d", "gain"], ["logit"])]
    inputs = [x]
    if two_inputs:
        inputs.append(helper.make_tensor_value_info("extra", TensorProto.FLOAT, [1]))
    graph = helper.make_graph(nodes, "tiny", inputs, [y], initializer=[half, g])
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return path


def _steps(rows=704, cols=1280):
    """Dark left part, bright right part, edge on a multiple of the 8-px model cell."""
    img = np.full((rows, cols), 20, np.uint8)
    img[:, 640:] = 200
    img[:, 320:400] = 110    # below mid-range after normalisation: background
    return img


def test_user_model_path_closed_form(tmp_path):
    path = _tiny_model(tmp_path / "tiny.onnx")
    img = _steps()
    mask = unet.segment_unet(img, model=path)
    truth = np.zeros(img.shape, bool)
    truth[:, 640:] = True
    # bilinear upsampling of a step between two model cells puts the edge within a cell
    assert _iou(mask, truth) > 0.99
    assert mask[:, :630].sum() == 0 and mask[:, 650:].all()
    lab = segment(img, model=str(path))
    assert lab.max() == 1 and (lab > 0).sum() == mask.sum()


def test_model_input_size_taken_from_the_model(tmp_path):
    path = _tiny_model(tmp_path / "small.onnx", rows=44, cols=80)
    assert unet._input_shape(unet.load_session(path)) == (80, 44)
    mask = unet.segment_unet(_steps(), model=path)
    assert mask[:, :620].sum() == 0 and mask[:, 660:].all()


def test_session_is_cached_and_reloaded_when_the_file_changes(tmp_path):
    path = _tiny_model(tmp_path / "m.onnx")
    s1 = unet.load_session(path)
    assert unet.load_session(path) is s1
    _tiny_model(path, gain=-10.0)  # rewritten: inverted output
    assert unet.load_session(path) is not s1
    mask = unet.segment_unet(_steps(), model=path)
    assert mask[:, :300].all() and not mask[:, 650:].any()


def test_missing_corrupt_and_wrong_models(tmp_path):
    img = _steps()
    with pytest.raises(ModelError, match="not found"):
        unet.segment_unet(img, model=tmp_path / "nope.onnx")
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"this is not an onnx file" * 10)
    with pytest.raises(CavilibError, match="corrupt.onnx"):
        unet.segment_unet(img, model=bad)
    with pytest.raises(ModelError, match="expected one input"):
        unet.segment_unet(img, model=_tiny_model(tmp_path / "two.onnx", two_inputs=True))


def test_roi_blacks_out_and_clears_outside(tmp_path):
    path = _tiny_model(tmp_path / "tiny.onnx")
    img = _steps()
    before = img.copy()
    # the bright right part, cut by the roi at column 1000 and rows 100 / 600
    mask = unet.segment_unet(img, model=path, roi=(600, 100, 1000, 600))
    np.testing.assert_array_equal(img, before)               # input not modified
    truth = np.zeros(img.shape, bool)
    truth[100:600, 640:1000] = True
    assert not mask[:100].any() and not mask[600:].any() and not mask[:, 1000:].any()
    assert mask[110:590, 650:990].all() and not mask[:, :630].any()
    assert _iou(mask, truth) > 0.99
    lab = segment(img, model=path, roi=(600, 100, 1000, 600))
    assert lab.max() == 1 and (lab > 0).sum() == mask.sum()
    # the stages' roi: the U-Net gets the whole frame blacked out, not a crop (another scale)
    from cavilib.stages._segment import segment_roi
    np.testing.assert_array_equal(
        segment_roi(img, (600, 100, 1000, 600), method="unet", model=str(path), min_area_px=12),
        lab)
    crop = np.zeros(img.shape, np.int32)
    crop[100:600, 600:1000] = segment(np.ascontiguousarray(img[100:600, 600:1000]), model=path)
    assert not np.array_equal(crop > 0, lab > 0)        # normalised on the crop: it differs
    # black-out: the image minimum outside, the frame inside, same dtype
    b = unet.black_out(img.astype(np.uint16) * 257, (320, 0, 1280, 704))
    assert b.shape == img.shape and (b[:, :320] == 20 * 257).all()
    np.testing.assert_array_equal(b[:, 320:], img[:, 320:].astype(np.float32) * 257)
    # a roi beyond the frame is clipped; an empty or malformed one is an error naming `roi`
    assert unet.check_roi((-5, -5, 5000, 5000), img.shape) == (0, 0, 1280, 704)
    for bad in ((700, 0, 600, 704), (0, 0, 1280), "foil"):
        with pytest.raises(InputError, match="roi"):
            unet.segment_unet(img, model=path, roi=bad)


def test_roi_removes_the_walls_on_a_raw_video_frame():
    """A raw 16-bit frame of the shared video (turned so the flow runs left to right): without a
    roi the walls and window above the foil are taken for vapour; with the foil's edges from
    the dataset's edges.csv nothing lies outside, and inside the mask is still the cavity."""
    video = ROOT.parent / "shared" / "data" / "cavitation_video_hssa1002"
    raw = cv2.imread(str(video / "hssa1002_C001H001S0001000020.tif"), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint16
    img = raw[::-1, ::-1]
    import pandas as pd
    e = pd.read_csv(video / "edges.csv").set_index("label").loc["hssa1002"]
    roi = (int(e.leading_edge), int(e.upper_edge), int(e.trailing_edge), int(e.lower_edge))
    inside = np.zeros(img.shape, bool)
    inside[roi[1]:roi[3], roi[0]:roi[2]] = True
    m0 = unet.segment_unet(img)
    m1 = unet.segment_unet(img, roi=roi)
    assert (m0 & ~inside).sum() > 0.1 * (~inside).sum()     # walls taken for vapour
    assert not (m1 & ~inside).any()
    frac = m1[inside].mean()
    assert 0.2 < frac < 0.8, frac                             # a large sheet + cloud, not all


def test_normalise_closed_form():
    rng = np.random.default_rng(3)
    a = rng.uniform(10, 250, size=(2, 30, 40)).astype(np.float32)
    x = unet.normalise(a)
    for k in range(2):
        lo, hi = np.percentile(a[k], [0.5, 99.5])
        np.testing.assert_allclose(x[k], np.clip((a[k] - lo) / (hi - lo), -0.5, 2.0), atol=1e-5)
    assert np.array_equal(unet.normalise(a[0] * 4.0 + 7.0).round(4), x[0].round(4))
    assert np.all(unet.normalise(np.full((8, 8), 5.0)) == 0.0)  # flat frame: no NaN
