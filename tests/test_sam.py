"""Tests of cavilib.sam with tiny, deterministic SAM-interface ONNX models built with onnx.helper.

The encoder average-pools the normalised 1024x1024 input to 64x64 and copies the grey level into
all 256 embedding channels. The decoder returns, for the first prompt point p, the logits
``min(bright, disk)``: ``bright = 10 (E - theta)`` (embedding channel 0 upsampled to 256x256),
``disk = 10 (1 - |q - p|^2 / R^2)``; the predicted IoU is ``sigmoid(5 (E(p) - theta))``. So a
prompt inside a bright blob returns exactly that blob (if no other blob is within R), prompts on
the background score low, and the generator must find each blob once.
"""
from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from cavilib.errors import InputError, ModelError, ParamsError
from cavilib.sam import (box_nms, generate_masks, load_sam, masks_to_boxes, point_grid,
                         preprocess, remove_small_regions, stability_score)
from cavilib.segment import segment

S = 1024
THETA = 0.15       # normalised grey threshold of the toy decoder
R_DISK = 150.0     # disk radius of the toy decoder, in the 1024 frame [px]


def _save(graph, path):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def build_encoder(path, *, input_name="input_image"):
    w = numpy_helper.from_array(np.full((256, 3, 1, 1), 1 / 3, np.float32), "w")
    nodes = [helper.make_node("AveragePool", [input_name], ["pooled"], kernel_shape=[16, 16],
                              strides=[16, 16]),
             helper.make_node("Conv", ["pooled", "w"], ["image_embeddings"])]
    g = helper.make_graph(
        nodes, "toy_sam_encoder",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [1, 3, S, S])],
        [helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64])],
        initializer=[w])
    return _save(g, path)


def build_decoder(path, *, batch=1, coords_name="point_coords"):
    c = (np.arange(256, dtype=np.float32) + 0.5) * 4.0
    gx = np.broadcast_to(c[None, :], (256, 256))[None, None].astype(np.float32)
    gy = np.broadcast_to(c[:, None], (256, 256))[None, None].astype(np.float32)
    init = [numpy_helper.from_array(a, n) for a, n in [
        (gx, "gx"), (gy, "gy"), (np.array([0], np.int64), "i0"), (np.array([1], np.int64), "i1"),
        (np.array([1, 1, 4, 4], np.float32), "scales"), (np.array([-1, 1, 1, 1], np.int64), "shp"),
        (np.array(THETA, np.float32), "theta"), (np.array(10.0, np.float32), "ten"),
        (np.array(5.0, np.float32), "five"), (np.array(R_DISK ** 2, np.float32), "r2"),
        (np.array(1.0, np.float32), "one"), (np.array(-1 / (2 * 8.0 ** 2), np.float32), "g"),
        (np.array([2, 3], np.int64), "ax23")]]
    n = helper.make_node
    nodes = [
        n("Gather", ["image_embeddings", "i0"], ["e"], axis=1),
        n("Resize", ["e", "", "scales"], ["eup"], mode="linear"),
        n("Gather", [coords_name, "i0"], ["p0"], axis=1),
        n("Gather", ["p0", "i0"], ["px3"], axis=2), n("Gather", ["p0", "i1"], ["py3"], axis=2),
        n("Reshape", ["px3", "shp"], ["px"]), n("Reshape", ["py3", "shp"], ["py"]),
        n("Sub", ["gx", "px"], ["dx"]), n("Sub", ["gy", "py"], ["dy"]),
        n("Mul", ["dx", "dx"], ["dx2"]), n("Mul", ["dy", "dy"], ["dy2"]),
        n("Add", ["dx2", "dy2"], ["d2"]),
        n("Div", ["d2", "r2"], ["d2n"]), n("Sub", ["one", "d2n"], ["disk0"]),
        n("Mul", ["disk0", "ten"], ["disk"]),
        n("Sub", ["eup", "theta"], ["eb0"]), n("Mul", ["eb0", "ten"], ["bright"]),
        n("Min", ["disk", "bright"], ["low_res_masks"]),
        n("Identity", ["low_res_masks"], ["masks"]),
        n("Mul", ["d2", "g"], ["lw"]), n("Exp", ["lw"], ["w"]),
        n("Mul", ["eup", "w"], ["ew"]),
        n("ReduceSum", ["ew", "ax23"], ["sew"], keepdims=0),
        n("ReduceSum", ["w", "ax23"], ["sw"], keepdims=0),
        n("Div", ["sew", "sw"], ["ev"]), n("Sub", ["ev", "theta"], ["ev0"]),
        n("Mul", ["ev0", "five"], ["ev1"]), n("Sigmoid", ["ev1"], ["iou_predictions"]),
    ]
    b = batch if batch is not None else "B"
    f = TensorProto.FLOAT
    inputs = [helper.make_tensor_value_info("image_embeddings", f, [1, 256, 64, 64]),
              helper.make_tensor_value_info(coords_name, f, [b, "N", 2]),
              helper.make_tensor_value_info("point_labels", f, [b, "N"]),
              helper.make_tensor_value_info("mask_input", f, [1, 1, 256, 256]),
              helper.make_tensor_value_info("has_mask_input", f, [1]),
              helper.make_tensor_value_info("orig_im_size", f, [2])]
    outputs = [helper.make_tensor_value_info("masks", f, [b, 1, 256, 256]),
               helper.make_tensor_value_info("iou_predictions", f, [b, 1]),
               helper.make_tensor_value_info("low_res_masks", f, [b, 1, 256, 256])]
    return _save(helper.make_graph(nodes, "toy_sam_decoder", inputs, outputs, initializer=init),
                 path)


BLOBS = [((60.0, 60.0), 16.0), ((250.0, 62.0), 20.0), ((150.0, 150.0), 14.0)]


def blob_frame(shape=(200, 320), seed=0):
    """Bright disks (grey 200) on a dark noisy background (grey 50); BGR uint8, truth masks."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    truth = np.stack([np.hypot(xx - cx, yy - cy) <= r for (cx, cy), r in BLOBS])
    grey = np.where(truth.any(axis=0), 200.0, 50.0) + rng.normal(0, 3, shape)
    grey = np.clip(grey, 0, 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2), truth


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("sam")
    return {"enc": build_encoder(d / "enc.onnx"), "dec1": build_decoder(d / "dec1.onnx"),
            "decB": build_decoder(d / "decB.onnx", batch=None),
            "dec4": build_decoder(d / "dec4.onnx", batch=4),
            "bad": build_decoder(d / "bad.onnx", coords_name="coords"),
            "badenc": build_encoder(d / "badenc.onnx", input_name="pixels"), "dir": d}


def _match(masks, truth):
    """IoU of the best mask for each truth blob."""
    inter = (masks[:, None] & truth[None]).reshape(len(masks), len(truth), -1).sum(-1)
    union = (masks[:, None] | truth[None]).reshape(len(masks), len(truth), -1).sum(-1)
    return (inter / union).max(axis=0)


def test_load_sam_reads_interface(models):
    m1 = load_sam(models["enc"], models["dec1"])
    assert (m1.encoder_layout, m1.input_size, m1.mask_size) == ("NCHW", 1024, (256, 256))
    assert not m1.batch_prompts
    mb = load_sam(models["enc"], models["decB"])
    assert mb.batch_prompts and mb.max_batch is None
    m4 = load_sam(models["enc"], models["dec4"])
    assert m4.batch_prompts and m4.max_batch == 4


def test_generator_finds_the_known_blobs(models):
    img, truth = blob_frame()
    model = load_sam(models["enc"], models["dec1"])
    masks, scores = generate_masks(img, model, points_per_side=12)
    assert masks.shape == (3,) + img.shape[:2] and masks.dtype == bool
    iou = _match(masks, truth)
    assert np.all(iou > 0.85), iou
    assert len(scores) == 3 and np.all(scores["predicted_iou"] >= 0.7)
    assert np.all(scores["stability_score"] >= 0.85)
    np.testing.assert_array_equal(scores["area_px"], masks.reshape(3, -1).sum(1))
    # every box contains its blob centre
    cx = np.array([b[0][0] for b in BLOBS])
    order = np.argmax((masks[:, None] & truth[None]).reshape(3, 3, -1).sum(-1), axis=1)
    assert np.all((scores["x0_px"] <= cx[order]) & (cx[order] < scores["x1_px"]))


def test_batched_decoders_agree_with_single_prompt_calls(models):
    img, _ = blob_frame(seed=3)
    ref, sref = generate_masks(img, load_sam(models["enc"], models["dec1"]), points_per_side=8)
    for key, ppb in (("decB", 7), ("dec4", 64)):
        m, s = generate_masks(img, load_sam(models["enc"], models[key]),
                              points_per_side=8, points_per_batch=ppb)
        np.testing.assert_array_equal(m, ref)
        np.testing.assert_allclose(s["predicted_iou"], sref["predicted_iou"], rtol=1e-5)


def test_segment_sam_dispatch_gives_labels(models):
    img, truth = blob_frame(seed=1)
    lab = segment(img, method="sam", model=load_sam(models["enc"], models["decB"]),
                  points_per_side=12, min_area_px=20)
    assert lab.dtype == np.int32 and lab.max() == 3
    for t in truth:
        ids = np.unique(lab[t])
        assert len(ids[ids > 0]) == 1


def test_empty_frame_gives_no_masks(models):
    img = np.full((120, 160), 40, np.uint8)
    masks, scores = generate_masks(img, load_sam(models["enc"], models["dec1"]),
                                   points_per_side=4)
    assert masks.shape == (0, 120, 160) and len(scores) == 0


def test_missing_file_and_wrong_interface_raise_model_error(models):
    with pytest.raises(ModelError, match="does not exist"):
        load_sam(models["dir"] / "nope.onnx", models["dec1"])
    with pytest.raises(ModelError, match="lacks input 'point_coords'"):
        load_sam(models["enc"], models["bad"])
    with pytest.raises(ModelError, match="has inputs"):   # decoder given as encoder
        load_sam(models["dec1"], models["dec1"])
    junk = models["dir"] / "junk.onnx"
    junk.write_bytes(b"not an onnx model")
    with pytest.raises(ModelError, match="could not be loaded"):
        load_sam(models["enc"], junk)
    with pytest.raises(ParamsError):
        generate_masks(np.zeros((10, 10)), "model")


def test_encoder_with_other_input_name_still_loads(models):
    m = load_sam(models["badenc"], models["dec1"])
    assert m.encoder_input == "pixels"


def test_preprocess_resizes_normalises_and_pads():
    img = np.zeros((100, 250, 3), np.uint8)
    img[..., 2] = 255                                   # pure red in BGR
    t, (h, w) = preprocess(img)
    assert t.shape == (1, 3, 1024, 1024) and (h, w) == (410, 1024)
    np.testing.assert_allclose(t[0, :, 5, 5], (np.array([255, 0, 0]) - [123.675, 116.28, 103.53])
                               / np.array([58.395, 57.12, 57.375]), rtol=1e-5)
    assert np.all(t[0, :, h:, :] == 0)
    hwc, _ = preprocess(img.astype(np.uint16) * 257, layout="HWC")
    assert hwc.shape == (410, 1024, 3)
    np.testing.assert_allclose(hwc[3, 3], [255, 0, 0], atol=1e-3)
    with pytest.raises(InputError):
        preprocess(np.zeros((4, 4, 5)))


def test_helpers_closed_forms():
    g = point_grid(2, (100, 200))
    np.testing.assert_allclose(g, [[50, 25], [150, 25], [50, 75], [150, 75]])
    logits = np.full((2, 4, 4), -5.0)
    logits[0, :2] = 5.0            # 8 px above +1, 8 px above -1
    logits[1, :1] = 5.0
    logits[1, 1] = 0.5             # 4 px above +1, 8 px above -1
    np.testing.assert_allclose(stability_score(logits), [1.0, 0.5])
    m = np.zeros((2, 10, 10), bool)
    m[0, 2:5, 3:7] = True
    np.testing.assert_array_equal(masks_to_boxes(m), [[3, 2, 7, 5], [0, 0, 0, 0]])
    boxes = np.array([[0, 0, 10, 10], [1, 1, 10, 10], [20, 20, 30, 30]])
    np.testing.assert_array_equal(box_nms(boxes, np.array([0.8, 0.9, 0.5])), [1, 2])
    mk = np.zeros((20, 20), bool)
    mk[2:12, 2:12] = True
    mk[5, 5] = False               # 1-px hole
    mk[18, 18] = True              # 1-px island
    out = remove_small_regions(mk, min_area_px=3)
    assert out[5, 5] and not out[18, 18] and out.sum() == 100
