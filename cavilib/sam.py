"""Segment Anything (SAM) automatic mask generation through onnxruntime.

The paper (§3.5.1) segments bubbles with SAM. This module runs a user-supplied encoder/decoder
ONNX pair of the kind the ``samexporter`` tool (and segment-anything's own ``SamOnnxModel``)
exports; no weights ship with cavilib.

Interface expected (checked by :func:`load_sam`):

* encoder: one input ``input_image``, either rank 4 ``(1, 3, S, S)`` float32 -- an RGB image
  resized so its longest side is ``S`` (1024), normalised by the SAM pixel mean/std and
  zero-padded bottom/right to ``S x S`` (computed here) -- or rank 3 ``(h, w, 3)`` float32 RGB in
  [0, 255], resized, when the exporter embedded the normalisation and padding
  (``--use-preprocess``). Output ``image_embeddings`` ``(1, C, He, We)`` (``(1, 256, 64, 64)``).
* decoder: inputs ``image_embeddings``, ``point_coords`` ``(B, N, 2)`` (x, y in the resized
  ``S``-frame [px]), ``point_labels`` ``(B, N)`` (1 foreground, 0 background, -1 padding),
  ``mask_input`` ``(1, 1, 4He, 4We)``, ``has_mask_input`` ``(1,)``, ``orig_im_size`` ``(2,)``
  (rows, cols); outputs ``masks`` (logits at the original size), ``iou_predictions``
  ``(B, M)``, ``low_res_masks`` ``(B, M, 4He, 4We)`` (logits).

Batching: the samexporter / ``SamOnnxModel`` decoder treats the ``N`` points of one call as
*one* prompt (one object), and exports the batch axis ``B`` as a fixed 1. A grid of independent
single-point prompts therefore needs ``B`` prompts per call: if the decoder's ``point_coords``
batch axis is dynamic (or > 1), ``points_per_batch`` prompts go in one call; otherwise one call
per prompt (a loop over prompts, never over pixels). Each prompt is the grid point (label 1) plus
the padding point ``(0, 0)`` with label -1, as SAM's ONNX decoder expects without a box.

Masks are taken from ``low_res_masks`` when present and mapped back to the image here (upsample
to ``S x S``, crop the un-padded part, resize to the original size), because the exported
``masks`` output of segment-anything 1.0 bakes the dummy aspect ratio into its crop.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import pandas as pd

from .errors import InputError, ModelError, ParamsError

__all__ = ["SamModel", "load_sam", "preprocess", "point_grid", "generate_masks",
           "stability_score", "masks_to_boxes", "box_nms", "remove_small_regions"]

log = logging.getLogger(__name__)

PIXEL_MEAN = np.array([123.675, 116.28, 103.53], np.float32)   # RGB [counts of 0..255]
PIXEL_STD = np.array([58.395, 57.12, 57.375], np.float32)

_DECODER_INPUTS = {"image_embeddings": 4, "point_coords": 3, "point_labels": 2,
                   "mask_input": 4, "has_mask_input": 1, "orig_im_size": 1}


@dataclass(frozen=True)
class SamModel:
    """A loaded SAM encoder/decoder pair (build it with :func:`load_sam`).

    Attributes
    ----------
    encoder, decoder : onnxruntime.InferenceSession
    encoder_path, decoder_path : str
    encoder_layout : {"NCHW", "HWC"}
        NCHW: normalised + padded here; HWC: the model normalises and pads itself.
    input_size : int
        Longest side ``S`` of the encoder input [px].
    mask_size : tuple of int
        (rows, cols) of ``mask_input`` / ``low_res_masks`` [px].
    batch_prompts : bool
        True if the decoder accepts several prompts per call (batch axis of ``point_coords``).
    max_batch : int or None
        Fixed batch size of the decoder if > 1, None if dynamic.
    decoder_outputs : tuple of str
    """

    encoder: Any = field(repr=False)
    decoder: Any = field(repr=False)
    encoder_path: str
    decoder_path: str
    encoder_input: str
    encoder_layout: str
    input_size: int
    mask_size: tuple[int, int]
    batch_prompts: bool
    max_batch: int | None
    decoder_outputs: tuple[str, ...]


def _dim_is_static(d) -> bool:
    return isinstance(d, (int, np.integer)) and d > 0


def load_sam(encoder_path: str | os.PathLike, decoder_path: str | os.PathLike, *,
             providers: tuple[str, ...] = ("CPUExecutionProvider",),
             input_size: int = 1024) -> SamModel:
    """Load and validate a SAM encoder/decoder ONNX pair.

    Parameters
    ----------
    encoder_path, decoder_path : path
        ONNX files (e.g. ``sam_vit_b.encoder.onnx`` / ``sam_vit_b.decoder.onnx`` from
        samexporter).
    providers : tuple of str
        onnxruntime execution providers, in order of preference.
    input_size : int
        Longest side of the encoder input [px] when the encoder input shape is dynamic
        (HWC layout); a static NCHW encoder defines it itself.

    Returns
    -------
    model : SamModel

    Raises
    ------
    ModelError
        A file is missing or unreadable, or an input/output name or rank differs from the SAM
        interface (the message names the file, the tensor and what is expected).
    """
    import onnxruntime as ort

    sessions = {}
    for role, path in (("encoder", encoder_path), ("decoder", decoder_path)):
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ModelError(f"SAM {role} model file {path!r} does not exist; pass the path of "
                             f"the {role} .onnx exported by samexporter")
        try:
            sessions[role] = ort.InferenceSession(path, providers=list(providers))
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises several private types
            raise ModelError(f"SAM {role} model {path!r} could not be loaded by onnxruntime: "
                             f"{exc}") from exc
    enc, dec = sessions["encoder"], sessions["decoder"]
    enc_path, dec_path = os.fspath(encoder_path), os.fspath(decoder_path)

    enc_in = enc.get_inputs()
    if len(enc_in) != 1:
        raise ModelError(f"SAM encoder {enc_path!r} has inputs {[i.name for i in enc_in]}; "
                         f"expected exactly one image input ('input_image')")
    ei = enc_in[0]
    if ei.name != "input_image":
        log.info("SAM encoder input is named %r (samexporter uses 'input_image')", ei.name)
    if len(ei.shape) == 4:
        layout = "NCHW"
        if ei.shape[1] not in (3, None) and _dim_is_static(ei.shape[1]):
            raise ModelError(f"SAM encoder {enc_path!r} input {ei.name!r} has shape {ei.shape}; "
                             f"expected (1, 3, S, S)")
        if _dim_is_static(ei.shape[2]) and _dim_is_static(ei.shape[3]):
            if ei.shape[2] != ei.shape[3]:
                raise ModelError(f"SAM encoder {enc_path!r} input {ei.name!r} has shape "
                                 f"{ei.shape}; expected a square (1, 3, S, S) input")
            input_size = int(ei.shape[2])
    elif len(ei.shape) == 3:
        layout = "HWC"
        if _dim_is_static(ei.shape[2]) and ei.shape[2] != 3:
            raise ModelError(f"SAM encoder {enc_path!r} input {ei.name!r} has shape {ei.shape}; "
                             f"expected (h, w, 3) RGB")
    else:
        raise ModelError(f"SAM encoder {enc_path!r} input {ei.name!r} has rank {len(ei.shape)} "
                         f"(shape {ei.shape}); expected rank 4 (1, 3, S, S) or rank 3 (h, w, 3)")
    enc_out = [o.name for o in enc.get_outputs()]
    emb = enc.get_outputs()[0]
    if "image_embeddings" not in enc_out and len(enc_out) != 1:
        raise ModelError(f"SAM encoder {enc_path!r} has outputs {enc_out}; expected "
                         f"'image_embeddings' (1, 256, 64, 64)")
    if len(emb.shape) != 4:
        raise ModelError(f"SAM encoder {enc_path!r} output {emb.name!r} has rank "
                         f"{len(emb.shape)}; expected 'image_embeddings' of rank 4 (1, C, H, W)")

    dec_in = {i.name: i for i in dec.get_inputs()}
    for name, rank in _DECODER_INPUTS.items():
        if name not in dec_in:
            raise ModelError(f"SAM decoder {dec_path!r} lacks input {name!r} (it has "
                             f"{sorted(dec_in)}); expected the samexporter / SamOnnxModel inputs "
                             f"{list(_DECODER_INPUTS)}")
        if len(dec_in[name].shape) != rank:
            raise ModelError(f"SAM decoder {dec_path!r} input {name!r} has rank "
                             f"{len(dec_in[name].shape)} (shape {dec_in[name].shape}); expected "
                             f"rank {rank}")
    dec_out = tuple(o.name for o in dec.get_outputs())
    if "iou_predictions" not in dec_out or not ({"masks", "low_res_masks"} & set(dec_out)):
        raise ModelError(f"SAM decoder {dec_path!r} has outputs {list(dec_out)}; expected "
                         f"'masks', 'iou_predictions' and 'low_res_masks'")
    mshape = dec_in["mask_input"].shape
    mask_size = tuple(int(d) if _dim_is_static(d) else 4 * int(emb.shape[k] if _dim_is_static(
        emb.shape[k]) else 64) for k, d in zip((2, 3), mshape[2:]))
    b = dec_in["point_coords"].shape[0]
    batch_prompts = not _dim_is_static(b) or int(b) > 1
    max_batch = int(b) if _dim_is_static(b) and int(b) > 1 else None
    return SamModel(encoder=enc, decoder=dec, encoder_path=enc_path, decoder_path=dec_path,
                    encoder_input=ei.name, encoder_layout=layout, input_size=int(input_size),
                    mask_size=mask_size, batch_prompts=batch_prompts, max_batch=max_batch,
                    decoder_outputs=dec_out)


def _to_rgb255(image: np.ndarray) -> np.ndarray:
    """float32 RGB in [0, 255] from grey/BGR uint8, uint16 (/257) or float ([0, 1] if max <= 1)."""
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3):
        raise InputError("`image` must be a (rows, cols) grey or (rows, cols, 3) BGR array")
    img = image.astype(np.float32)
    if image.dtype == np.uint16:
        img /= 257.0
    elif np.issubdtype(image.dtype, np.floating) and img.size and float(img.max()) <= 1.0:
        img *= 255.0
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.shape[2] == 1:
        return np.repeat(img, 3, axis=2)
    if img.shape[2] in (3, 4):
        return np.ascontiguousarray(img[..., 2::-1])
    raise InputError(f"`image` has {img.shape[2]} channels; expected 1, 3 (BGR) or 4 (BGRA)")


def preprocess(image: np.ndarray, *, input_size: int = 1024, layout: str = "NCHW"
               ) -> tuple[np.ndarray, tuple[int, int]]:
    """SAM encoder input: resize longest side to ``input_size``, normalise, pad.

    Parameters
    ----------
    image : ndarray
        Grey or BGR frame, uint8 / uint16 / float [counts].
    input_size : int
        Longest side after resizing [px].
    layout : {"NCHW", "HWC"}
        ``"NCHW"``: ``(1, 3, S, S)``, ``(rgb - mean) / std``, zero padding bottom/right;
        ``"HWC"``: ``(h, w, 3)`` resized RGB in [0, 255] (model normalises/pads itself).

    Returns
    -------
    tensor : ndarray of float32
    resized : tuple of int
        (rows, cols) of the resized image before padding [px].
    """
    rgb = _to_rgb255(image)
    rows, cols = rgb.shape[:2]
    scale = input_size / max(rows, cols)
    nh, nw = int(rows * scale + 0.5), int(cols * scale + 0.5)
    res = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
    if layout == "HWC":
        return res.astype(np.float32), (nh, nw)
    if layout != "NCHW":
        raise ParamsError(f"`layout`={layout!r}; use 'NCHW' or 'HWC'")
    out = np.zeros((1, 3, input_size, input_size), np.float32)
    out[0, :, :nh, :nw] = ((res - PIXEL_MEAN) / PIXEL_STD).transpose(2, 0, 1)
    return out, (nh, nw)


def point_grid(points_per_side: int, shape: tuple[int, int]) -> np.ndarray:
    """Regular grid of prompt points at cell centres.

    Parameters
    ----------
    points_per_side : int
        Points along each image side.
    shape : tuple of int
        (rows, cols) of the image [px].

    Returns
    -------
    points : ndarray, shape (points_per_side**2, 2)
        (x, y) = (col, row) in image pixels [px].
    """
    if not isinstance(points_per_side, (int, np.integer)) or points_per_side < 1:
        raise ParamsError(f"`points_per_side`={points_per_side!r}; use a positive integer "
                          f"(SAM uses 32)")
    f = (np.arange(points_per_side) + 0.5) / points_per_side
    gx, gy = np.meshgrid(f * shape[1], f * shape[0])
    return np.column_stack([gx.ravel(), gy.ravel()])


def stability_score(logits: np.ndarray, *, threshold: float = 0.0, offset: float = 1.0
                    ) -> np.ndarray:
    """IoU between the masks binarised at ``threshold + offset`` and ``threshold - offset``.

    Parameters
    ----------
    logits : ndarray, shape (k, rows, cols)
        Mask logits.
    threshold, offset : float
        Mask threshold and offset [logit].

    Returns
    -------
    score : ndarray, shape (k,)
        Stability score in [0, 1] (1 for an empty mask at both levels is avoided: 0 returned).
    """
    k = logits.shape[0]
    flat = logits.reshape(k, -1)
    inter = np.count_nonzero(flat > threshold + offset, axis=1)
    union = np.count_nonzero(flat > threshold - offset, axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def masks_to_boxes(masks: np.ndarray) -> np.ndarray:
    """Bounding boxes (x0, y0, x1, y1), x1/y1 exclusive, of boolean masks (k, rows, cols) [px].

    Empty masks get (0, 0, 0, 0).
    """
    m = np.asarray(masks, bool)
    cols_any, rows_any = m.any(axis=1), m.any(axis=2)
    def first_last(a):
        first = np.argmax(a, axis=1)
        last = a.shape[1] - np.argmax(a[:, ::-1], axis=1)
        empty = ~a.any(axis=1)
        return np.where(empty, 0, first), np.where(empty, 0, last)
    x0, x1 = first_last(cols_any)
    y0, y1 = first_last(rows_any)
    return np.column_stack([x0, y0, x1, y1]).astype(np.int64)


def box_nms(boxes: np.ndarray, scores: np.ndarray, *, iou_thresh: float = 0.7) -> np.ndarray:
    """Greedy non-maximum suppression on boxes (x0, y0, x1, y1) [px].

    The pairwise IoU matrix is computed at once; the greedy pass loops over boxes.

    Returns
    -------
    keep : ndarray of int
        Indices of kept boxes, by decreasing score.
    """
    b = np.asarray(boxes, np.float64)
    k = b.shape[0]
    if k == 0:
        return np.zeros(0, np.int64)
    area = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    iw = np.clip(np.minimum(b[:, None, 2], b[None, :, 2]) - np.maximum(b[:, None, 0],
                                                                     b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(b[:, None, 3], b[None, :, 3]) - np.maximum(b[:, None, 1],
                                                                     b[None, :, 1]), 0, None)
    inter = iw * ih
    iou = inter / np.maximum(area[:, None] + area[None, :] - inter, 1e-12)
    order = np.argsort(-np.asarray(scores), kind="stable")
    suppressed = np.zeros(k, bool)
    keep = []
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_thresh
    return np.asarray(keep, np.int64)


def remove_small_regions(mask: np.ndarray, *, min_area_px: int) -> np.ndarray:
    """Remove islands and fill holes smaller than ``min_area_px`` in one boolean mask [px]."""
    m = mask.astype(np.uint8)
    out = m.copy()
    for target, fill in ((1, 0), (0, 1)):          # islands, then holes
        src = (out == target).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(src, connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] < min_area_px
        small[0] = False
        if target == 0:
            # a "hole" touching the border is background, not a hole
            x, y, w, h = (stats[:, i] for i in range(4))
            small &= ~((x == 0) | (y == 0) | (x + w == m.shape[1]) | (y + h == m.shape[0]))
        out[small[lab]] = fill
    return out.astype(bool)


def _logits_to_image(low: np.ndarray, resized: tuple[int, int], input_size: int,
                     shape: tuple[int, int]) -> np.ndarray:
    """Map low-res logits (k, h, w) to the original image (k, rows, cols) (chunks of channels)."""
    k = low.shape[0]
    out = np.empty((k,) + tuple(shape), np.float32)
    for s in range(0, k, 256):                     # cv2.resize handles <= 512 channels
        chunk = np.ascontiguousarray(low[s:s + 256].transpose(1, 2, 0), dtype=np.float32)
        up = cv2.resize(chunk, (input_size, input_size), interpolation=cv2.INTER_LINEAR)
        up = up.reshape(input_size, input_size, -1)[:resized[0], :resized[1]]
        full = cv2.resize(np.ascontiguousarray(up), (shape[1], shape[0]),
                          interpolation=cv2.INTER_LINEAR).reshape(shape[0], shape[1], -1)
        out[s:s + 256] = full.transpose(2, 0, 1)
    return out


def _run_decoder(model: SamModel, emb: np.ndarray, coords: np.ndarray, labels: np.ndarray,
                 shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, str]:
    """One decoder call for B prompts. Returns (logits (B, M, h, w), iou (B, M), output name)."""
    b = coords.shape[0]
    feeds = {"image_embeddings": emb, "point_coords": coords.astype(np.float32),
             "point_labels": labels.astype(np.float32),
             "mask_input": np.zeros((1, 1) + tuple(model.mask_size), np.float32),
             "has_mask_input": np.zeros(1, np.float32),
             "orig_im_size": np.array(shape, np.float32)}
    name = "low_res_masks" if "low_res_masks" in model.decoder_outputs else "masks"
    logits, iou = model.decoder.run([name, "iou_predictions"], feeds)
    logits, iou = np.asarray(logits), np.asarray(iou)
    if logits.ndim != 4 or logits.shape[0] != b or iou.reshape(b, -1).shape[1] != logits.shape[1]:
        raise ModelError(f"SAM decoder {model.decoder_path!r} returned {name} {logits.shape} and "
                         f"iou_predictions {iou.shape} for {b} prompt(s); expected (B, M, h, w) "
                         f"and (B, M)")
    return logits, iou.reshape(b, -1), name


def generate_masks(image: np.ndarray, model: SamModel, *, points_per_side: int = 16,
                   points_per_batch: int = 64, multimask: bool = True,
                   pred_iou_thresh: float = 0.7, stability_score_thresh: float = 0.85,
                   stability_score_offset: float = 1.0, mask_threshold: float = 0.0,
                   box_nms_thresh: float = 0.7, min_mask_region_area: int = 0,
                   min_area_px: int = 1) -> tuple[np.ndarray, pd.DataFrame]:
    """Automatic mask generation: a grid of point prompts, filtering and NMS.

    Steps: encode the frame once; prompt the decoder with a ``points_per_side`` grid (batched
    as the decoder allows, see the module docstring); map logits back to the frame; keep
    candidates with predicted IoU >= ``pred_iou_thresh`` and stability score >=
    ``stability_score_thresh``; suppress duplicates by box NMS (IoU > ``box_nms_thresh``,
    ranked by predicted IoU); remove small islands/holes (``min_mask_region_area``) and masks
    smaller than ``min_area_px``.

    Parameters
    ----------
    image : ndarray
        Grey or BGR frame, uint8 / uint16 / float [counts].
    model : SamModel
        From :func:`load_sam`.
    points_per_side : int
        Grid size (SAM's default is 32; 16 is enough for bubbles of > 3 % of the frame).
    points_per_batch : int
        Prompts per decoder call when the decoder has a batch axis.
    multimask : bool
        Keep all M mask candidates per prompt (True), or only the one of best predicted IoU.
    pred_iou_thresh, stability_score_thresh : float
        Quality thresholds [-].
    stability_score_offset, mask_threshold : float
        [logit].
    box_nms_thresh : float
        Box IoU above which the lower-scored mask is a duplicate [-].
    min_mask_region_area : int
        Islands/holes below this are removed/filled (0 = off) [px].
    min_area_px : int
        Smallest mask kept [px].

    Returns
    -------
    masks : ndarray of bool, shape (k, rows, cols)
        Kept masks, by decreasing predicted IoU.
    scores : DataFrame
        One row per mask: ``point_x_px``, ``point_y_px`` (prompt) [px], ``predicted_iou``,
        ``stability_score`` [-], ``area_px`` [px], ``x0_px, y0_px, x1_px, y1_px`` (box,
        exclusive end) [px].
    """
    if not isinstance(model, SamModel):
        raise ParamsError("`model` must be a SamModel from cavilib.sam.load_sam(...)")
    if points_per_batch < 1:
        raise ParamsError(f"`points_per_batch`={points_per_batch}; use >= 1")
    rgb_shape = np.asarray(image).shape[:2]
    if len(rgb_shape) != 2 or min(rgb_shape) < 2:
        raise InputError(f"`image` has shape {np.asarray(image).shape}; expected a 2-D frame")
    shape = (int(rgb_shape[0]), int(rgb_shape[1]))
    tensor, resized = preprocess(image, input_size=model.input_size, layout=model.encoder_layout)
    emb = model.encoder.run(None, {model.encoder_input: tensor})[0]
    pts = point_grid(points_per_side, shape)
    scale = np.array([resized[1] / shape[1], resized[0] / shape[0]])
    pts_s = pts * scale
    if model.batch_prompts:
        per_call = points_per_batch if model.max_batch is None else model.max_batch
    else:
        per_call = 1
    kept_masks, rows = [], []
    for s in range(0, len(pts_s), per_call):
        p = pts_s[s:s + per_call]
        b = p.shape[0]
        n_pad = (model.max_batch - b) if model.max_batch is not None else 0
        coords = np.zeros((b + n_pad, 2, 2), np.float32)
        coords[:b, 0] = p
        labels = np.tile(np.array([1.0, -1.0], np.float32), (b + n_pad, 1))
        logits, iou, name = _run_decoder(model, emb, coords, labels, shape)
        logits, iou = logits[:b], iou[:b]
        m = logits.shape[1]
        if not multimask and m > 1:
            best = np.argmax(iou, axis=1)
            logits = logits[np.arange(b), best][:, None]
            iou = iou[np.arange(b), best][:, None]
            m = 1
        flat_logits = logits.reshape((b * m,) + logits.shape[2:])
        flat_iou = iou.reshape(-1)
        prompt_idx = np.repeat(np.arange(s, s + b), m)
        ok = flat_iou >= pred_iou_thresh
        if not ok.any():
            continue
        flat_logits, flat_iou, prompt_idx = flat_logits[ok], flat_iou[ok], prompt_idx[ok]
        if name == "low_res_masks":
            full = _logits_to_image(flat_logits, resized, model.input_size, shape)
        elif flat_logits.shape[1:] != shape:       # "masks" output of another size: resize
            h, w = flat_logits.shape[1:]
            full = _logits_to_image(flat_logits, (h, w), max(h, w), shape) if h == w else \
                np.stack([cv2.resize(f.astype(np.float32), (shape[1], shape[0]))
                          for f in flat_logits])
        else:
            full = flat_logits.astype(np.float32)
        stab = stability_score(full, threshold=mask_threshold, offset=stability_score_offset)
        ok = stab >= stability_score_thresh
        if not ok.any():
            continue
        bm = full[ok] > mask_threshold
        kept_masks.append(bm)
        rows.append(pd.DataFrame({"point_x_px": pts[prompt_idx[ok], 0],
                                  "point_y_px": pts[prompt_idx[ok], 1],
                                  "predicted_iou": flat_iou[ok].astype(np.float64),
                                  "stability_score": stab[ok]}))
    if not kept_masks:
        return np.zeros((0,) + shape, bool), _empty_scores()
    masks = np.concatenate(kept_masks)
    scores = pd.concat(rows, ignore_index=True)
    boxes = masks_to_boxes(masks)
    keep = box_nms(boxes, scores["predicted_iou"].to_numpy(), iou_thresh=box_nms_thresh)
    masks, scores = masks[keep], scores.iloc[keep].reset_index(drop=True)
    if min_mask_region_area > 0:
        masks = np.stack([remove_small_regions(mk, min_area_px=min_mask_region_area)
                          for mk in masks])
    area = masks.reshape(masks.shape[0], -1).sum(axis=1)
    big = area >= max(1, min_area_px)
    masks, scores, area = masks[big], scores.loc[big].reset_index(drop=True), area[big]
    boxes = masks_to_boxes(masks)
    scores = scores.assign(area_px=area.astype(np.int64), x0_px=boxes[:, 0], y0_px=boxes[:, 1],
                           x1_px=boxes[:, 2], y1_px=boxes[:, 3])
    log.info("SAM: %d prompts -> %d masks", len(pts), len(masks))
    return masks, scores


def _empty_scores() -> pd.DataFrame:
    cols = ["point_x_px", "point_y_px", "predicted_iou", "stability_score", "area_px",
            "x0_px", "y0_px", "x1_px", "y1_px"]
    return pd.DataFrame({c: pd.Series(dtype=float) for c in cols})
