"""Learned segmenter for real front-lit hydrofoil cavitation (a compact U-Net run by onnxruntime).

The default of :func:`cavilib.segment.segment`. A small U-Net (see
``docs/model_card_cavitation_unet.md``) trained by ``tools/train_cavitation_unet.py`` on the 350
labelled real frames of ``../shared/data/cavitation_labelled/`` is shipped inside the package as
``cavilib/models/cavitation_unet.onnx``. An image is

1. made grey (:func:`cavilib.segment.as_gray`: uint8, uint16 or float; grey or BGR),
2. area-downsampled to the model's input size (read from the file; the shipped model: 512 x 288
   px, ``MODEL_SHAPE``),
3. normalised per image to its 0.5 / 99.5 percentiles (so 8-bit, 12-bit-in-16-bit and float
   footage look alike to the model) -- :func:`normalise`, shared with the training script,
4. run through the network (one intra-op thread: deterministic); with ``flips=True`` also on its
   three flipped copies, whose unflipped logits are averaged (4x the time),
5. its cavitation logit upsampled bilinearly to the full size and thresholded (0.5).

It is meant for front-lit sheet / cloud cavitation on a foil (bright vapour on a darker surface).
It is not meant for backlit shadowgraphs of isolated bubbles: use ``method="classical"`` there.
"""
from __future__ import annotations

import logging
import os
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError, ModelError

__all__ = ["MODEL_SHAPE", "DEFAULT_MODEL", "normalise", "preprocess", "load_session",
           "check_roi", "black_out", "predict_proba", "segment_unet"]

log = logging.getLogger(__name__)

#: network input size (cols, rows) [px]; images are area-resized to it
MODEL_SHAPE = (512, 288)
#: the shipped model
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "cavitation_unet.onnx"
_LO_PCT, _HI_PCT = 0.5, 99.5
_CLIP = (-0.5, 2.0)


def normalise(small: np.ndarray) -> np.ndarray:
    """Per-image contrast normalisation used by the model (and its training script).

    Parameters
    ----------
    small : ndarray, shape (..., rows, cols)
        Grey image(s) at the model scale [counts]; leading axes are a batch.

    Returns
    -------
    x : ndarray of float32, same shape
        ``(small - p0.5) / (p99.5 - p0.5)`` per image, clipped to [-0.5, 2] [1].
    """
    a = np.asarray(small, dtype=np.float32)
    flat = a.reshape(a.shape[:-2] + (-1,))
    lo = np.percentile(flat, _LO_PCT, axis=-1).astype(np.float32)[..., None, None]
    hi = np.percentile(flat, _HI_PCT, axis=-1).astype(np.float32)[..., None, None]
    span = np.maximum(hi - lo, 1e-6 * np.maximum(1.0, np.abs(hi)))
    return np.clip((a - lo) / span, *_CLIP).astype(np.float32)


def preprocess(image: np.ndarray, *, shape: tuple[int, int] = MODEL_SHAPE,
               name: str = "image") -> np.ndarray:
    """Turn a frame into the network's input tensor.

    Parameters
    ----------
    image : ndarray
        Grey ``(rows, cols)`` or BGR(A) ``(rows, cols, 3|4)``; uint8, uint16 or float [counts].
    shape : (int, int)
        Network input size (cols, rows) [px].
    name : str
        Argument name used in error messages.

    Returns
    -------
    x : ndarray of float32, shape (1, 1, rows, cols)
        Area-downsampled, normalised image [1].
    """
    from .segment import as_gray  # local: segment imports this module lazily too
    gray = as_gray(image, name=name)
    small = cv2.resize(gray, tuple(int(v) for v in shape), interpolation=cv2.INTER_AREA)
    return normalise(small)[None, None]


@lru_cache(maxsize=8)
def _session_cached(path: str, mtime_ns: int, size: int):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    try:
        sess = ort.InferenceSession(path, sess_options=so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own types for a corrupt file
        raise ModelError(f"segmenter model {path!r} cannot be loaded ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:200]}); pass a valid ONNX file as "
                         f"`model=` or reinstall cavilib to restore the shipped model") from None
    ins, outs = sess.get_inputs(), sess.get_outputs()
    if len(ins) != 1 or len(outs) < 1 or len(ins[0].shape) != 4:
        raise ModelError(f"segmenter model {path!r} has inputs "
                         f"{[(i.name, i.shape) for i in ins]}; expected one input of shape "
                         f"(batch, 1, rows, cols) and one probability/logit output")
    return sess


def load_session(model: str | os.PathLike | None = None):
    """The onnxruntime session of a segmenter model (cached per file and modification time).

    Parameters
    ----------
    model : path-like, optional
        An ONNX file with one input ``(batch, 1, rows, cols)`` (normalised grey image, see
        :func:`preprocess`; fixed ``rows, cols`` in the file set the scale, else ``MODEL_SHAPE``)
        and one output of the same spatial shape holding the cavitation *logit*. Default: the
        shipped ``cavilib/models/cavitation_unet.onnx`` (288 x 512).

    Returns
    -------
    session : onnxruntime.InferenceSession
        With one intra-op thread (deterministic results).
    """
    p = Path(DEFAULT_MODEL if model is None else model).expanduser()
    if not p.is_file():
        fix = ("reinstall cavilib (the model ships in cavilib/models/)" if model is None
               else "give the path of an existing .onnx file as `model=`")
        raise ModelError(f"segmenter model {str(p)!r} not found; {fix}")
    st = p.stat()
    return _session_cached(str(p.resolve()), st.st_mtime_ns, st.st_size)


def _input_shape(sess) -> tuple[int, int]:
    """(cols, rows) the model takes: its fixed input dims, else MODEL_SHAPE."""
    dims = sess.get_inputs()[0].shape[2:]
    if len(dims) == 2 and all(isinstance(d, int) and d > 0 for d in dims):
        return int(dims[1]), int(dims[0])
    return MODEL_SHAPE


_FLIPS = ((), (-1,), (-2,), (-2, -1))   # none, left-right, up-down, both (axes of (1,1,r,c))


def check_roi(roi, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """The region of interest ``(x0, y0, x1, y1)`` [px] clipped to an image of ``shape``.

    Parameters
    ----------
    roi : sequence of 4 int, or None
        ``x0, y0, x1, y1`` [px] (x1, y1 exclusive), e.g. the foil's leading / trailing edge
        columns and upper / lower edge rows of the dataset's ``edges.csv``.
    shape : (int, int)
        (rows, cols) of the image [px].

    Returns
    -------
    roi : (x0, y0, x1, y1) or None

    Raises
    ------
    InputError
        Not four numbers, or an empty region after clipping.
    """
    if roi is None:
        return None
    try:
        x0, y0, x1, y1 = (int(v) for v in roi)
    except (TypeError, ValueError):
        raise InputError(f"`roi` = {roi!r}; give (x0, y0, x1, y1) [px] or None") from None
    rows, cols = int(shape[0]), int(shape[1])
    x0, x1, y0, y1 = max(x0, 0), min(x1, cols), max(y0, 0), min(y1, rows)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise InputError(f"`roi` = {list(roi)} leaves no region of the {cols}x{rows} image; "
                         "give (x0, y0, x1, y1) inside it with x1 > x0, y1 > y0")
    return x0, y0, x1, y1


def black_out(image: np.ndarray, roi) -> np.ndarray:
    """Grey copy of ``image`` with everything outside ``roi`` set to the image's minimum.

    The labelled training frames have the regions outside the foil blackened; a raw frame's
    walls, window and shadow above and below the foil are otherwise taken for vapour.

    Parameters
    ----------
    image : ndarray
        Grey or BGR frame; uint8, uint16 or float [counts].
    roi : (x0, y0, x1, y1)
        Kept region [px] (checked by :func:`check_roi`).

    Returns
    -------
    gray : ndarray, shape (rows, cols)
        As :func:`cavilib.segment.as_gray` gives it (float32) [counts]; the input is not
        modified.
    """
    from .segment import as_gray
    gray = as_gray(image)
    x0, y0, x1, y1 = check_roi(roi, gray.shape)
    out = np.full_like(gray, gray.min())
    out[y0:y1, x0:x1] = gray[y0:y1, x0:x1]
    return out


def _logit(image: np.ndarray, model, flips: bool = False, roi=None) -> np.ndarray:
    """Full-resolution logit of a frame (bilinear upsampling of the model-scale output).

    With ``flips`` the logits of the four flipped copies (none, left-right, up-down, both) are
    unflipped and averaged (test-time augmentation; the training used the same flips). With a
    ``roi`` the frame is blacked out outside it first and the logit there is -40.
    """
    sess = load_session(model)
    shape = _input_shape(sess)
    roi = check_roi(roi, np.shape(image)[:2])
    x = preprocess(image if roi is None else black_out(image, roi), shape=shape)
    name = sess.get_inputs()[0].name
    acc = np.zeros((shape[1], shape[0]), np.float32)
    try:
        for ax in (_FLIPS if flips else _FLIPS[:1]):
            xi = np.ascontiguousarray(np.flip(x, ax)) if ax else x
            out = np.asarray(sess.run(None, {name: xi})[0], dtype=np.float32)
            out = out.reshape(1, 1, shape[1], shape[0])
            acc += (np.flip(out, ax) if ax else out)[0, 0]
    except Exception as exc:
        raise ModelError(f"segmenter model {str(model or DEFAULT_MODEL)!r} failed on an input "
                         f"of shape {x.shape} ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:200]}); it must map (batch, 1, {shape[1]}, "
                         f"{shape[0]}) float32 to a logit of the same shape") from None
    acc /= len(_FLIPS) if flips else 1
    rows, cols = image.shape[0], image.shape[1]
    # the logit is upsampled (smooth, monotone in the probability), then thresholded
    z = cv2.resize(acc, (cols, rows), interpolation=cv2.INTER_LINEAR)
    if roi is not None:
        x0, y0, x1, y1 = roi
        keep = np.zeros(z.shape, bool)
        keep[y0:y1, x0:x1] = True
        z[~keep] = -40.0
    return z


def predict_proba(image: np.ndarray, *, model: str | os.PathLike | None = None,
                  flips: bool = False, roi=None) -> np.ndarray:
    """Cavitation probability of every pixel.

    Parameters
    ----------
    image : ndarray
        Grey or BGR frame; uint8, uint16 or float [counts].
    model : path-like, optional
        ONNX model (default: the shipped one); see :func:`load_session`.
    flips : bool
        Average the logits of the four flipped copies of the frame (4x the network time, below
        10 frames/s at 1280 x 704; off by default: see the model card for its IoU effect).
    roi : (x0, y0, x1, y1), optional
        Region of interest [px] (x1, y1 exclusive): the frame is blacked out outside it before
        the network, as the training frames are outside the foil, and nothing is marked there.
        For raw footage give the foil's edges (e.g. ``edges.csv``); None: the whole frame.

    Returns
    -------
    proba : ndarray of float32, shape (rows, cols)
        Probability [1] at full resolution (sigmoid of the bilinearly upsampled logit).
    """
    z = _logit(image, model, bool(flips), roi)
    return (1.0 / (1.0 + np.exp(-np.clip(z, -40.0, 40.0)))).astype(np.float32)


def segment_unet(image: np.ndarray, *, model: str | os.PathLike | None = None,
                 threshold: float = 0.5, flips: bool = False, roi=None) -> np.ndarray:
    """Binary cavitation mask of a front-lit frame by the learned model.

    Parameters
    ----------
    image : ndarray
        Grey or BGR frame; uint8, uint16 or float [counts].
    model : path-like, optional
        ONNX model (default: the shipped one); see :func:`load_session`.
    threshold : float
        Probability threshold, in (0, 1) [1].
    flips : bool
        Flip test-time augmentation (see :func:`predict_proba`).
    roi : (x0, y0, x1, y1), optional
        Region of interest [px] (see :func:`predict_proba`).

    Returns
    -------
    mask : ndarray of bool, shape (rows, cols)
        True on cavitation.
    """
    if not (isinstance(threshold, (int, float)) and 0.0 < float(threshold) < 1.0):
        raise InputError(f"`threshold` = {threshold!r}; use a probability in (0, 1), e.g. 0.5")
    t = float(threshold)
    return _logit(image, model, bool(flips), roi) > np.float32(np.log(t / (1.0 - t)))
