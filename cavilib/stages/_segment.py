"""One translation of a params segmentation section into :func:`cavilib.segment.segment` calls.

``cavities.segment`` (stage 04) and ``bubbles.segment`` (stage 05) have the same shape
(:class:`cavilib.params.SegmentParams`); :func:`segment_kwargs` turns either into the segmenter's
keywords and :func:`segment_roi` segments the section's region of interest of a frame.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ..errors import ParamsError
from ..segment import Reference, segment

__all__ = ["segment_kwargs", "segment_roi", "check_roi", "mark_roi_border"]

#: keywords of the classical segmenter taken from the section
_CLASSICAL = ("background_px", "low", "high", "closing_px", "split_touching",
              "split_min_distance_px", "edge_mode", "psf_sigma_px")


def segment_kwargs(section, *, key: str, path=None, return_margin: bool = False) -> dict:
    """Keywords of :func:`cavilib.segment.segment` for a params segmentation section.

    Parameters
    ----------
    section : cavilib.params.SegmentParams
        ``cavities.segment`` or ``bubbles.segment``.
    key : str
        The section's dotted key (``"bubbles.segment"``), named in errors.
    path : str, optional
        The params file, named in errors.
    return_margin : bool
        Classical only: also ask for the sub-pixel edge margin (stage 04).

    Returns
    -------
    dict
        ``method``, ``min_area_px`` and the method's own options: classical: ``polarity``, the
        background window, hysteresis thresholds, closing, split, edge placement and
        ``fit_gain``; sam: the loaded model and its mask-generator options; any other method
        (e.g. ``unet``): ``method`` and ``min_area_px`` only (its own defaults). The
        ``roi`` and ``reference`` are not keywords: see :func:`segment_roi` and the stages.

    Raises
    ------
    ParamsError
        ``method: sam`` without ``sam.encoder`` / ``sam.decoder``, naming the key.
    """
    s = section
    kw = {"method": str(s.method), "min_area_px": int(s.min_area_px)}
    if s.method == "classical":
        kw["polarity"] = str(s.polarity)
        for k in _CLASSICAL:
            v = getattr(s, k)
            kw[k] = v if isinstance(v, (bool, str)) else (int(v) if k == "closing_px" else float(v))
        kw["fit_gain"] = bool(s.reference_gain)
        if return_margin:
            kw["return_margin"] = True
    elif s.method == "sam":
        from .. import sam as _sam
        if not (s.sam.encoder and s.sam.decoder):
            raise ParamsError(f"{path or 'params'}: `{key}.method: sam` needs `{key}.sam.encoder` "
                              "and `.decoder` (ONNX files)")
        kw.update(model=_sam.load_sam(s.sam.encoder, s.sam.decoder),
                  points_per_side=s.sam.points_per_side, pred_iou_thresh=s.sam.pred_iou_thresh,
                  stability_score_thresh=s.sam.stability_score_thresh,
                  box_nms_thresh=s.sam.nms_thresh, min_mask_region_area=s.sam.min_region_px)
    return kw


def check_roi(roi, shape, *, key: str, path=None):
    """The roi ``(x0, y0, x1, y1)`` [px] clipped to an image of ``shape`` (rows, cols), or None.

    Raises
    ------
    ParamsError
        An empty roi (x1 <= x0 or y1 <= y0 after clipping), naming the key and the image size.
    """
    if roi is None:
        return None
    rows, cols = int(shape[0]), int(shape[1])
    x0, y0, x1, y1 = (int(v) for v in roi)
    x0, x1 = max(x0, 0), min(x1, cols)
    y0, y1 = max(y0, 0), min(y1, rows)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ParamsError(f"{path or 'params'}: `{key}.roi`: {list(roi)} leaves no region of the "
                          f"{cols}x{rows} image; give [x0, y0, x1, y1] inside it "
                          "(x1 > x0, y1 > y0)")
    return (x0, y0, x1, y1)


def _crop_reference(ref, roi):
    x0, y0, x1, y1 = roi
    if isinstance(ref, Reference):
        return dataclasses.replace(ref, image=ref.image[y0:y1, x0:x1],
                                   smoothed=ref.smoothed[y0:y1, x0:x1],
                                   deconvolved=ref.deconvolved[y0:y1, x0:x1])
    return np.asarray(ref)[y0:y1, x0:x1]


def segment_roi(image: np.ndarray, roi=None, **kwargs):
    """:func:`cavilib.segment.segment` on the region of interest of ``image``; full-size output.

    Parameters
    ----------
    image : (rows, cols) ndarray
        The frame [counts].
    roi : (x0, y0, x1, y1) or None
        Checked region (:func:`check_roi`) [px]; None segments the whole image. The classical
        and SAM segmenters get the cropped region; the U-Net (``method="unet"``) the whole frame
        blacked out outside it (``segment(..., roi=)``), at the scale it was trained at.
    **kwargs
        :func:`cavilib.segment.segment` keywords (:func:`segment_kwargs`); a ``background``
        (array or :class:`cavilib.segment.Reference`) of the full image is cropped alike.

    Returns
    -------
    labels (and margin with ``return_margin``) of the full image: 0 (margin -1) outside the roi.
    """
    if roi is None:
        return segment(image, **kwargs)
    if kwargs.get("method", "unet") == "unet":
        # the learned model sees the whole frame, blacked out outside the roi (as its training
        # frames): a crop would change the scale it was trained at
        return segment(image, roi=roi, **kwargs)
    x0, y0, x1, y1 = roi
    kw = dict(kwargs)
    if kw.get("background") is not None:
        kw["background"] = _crop_reference(kw["background"], roi)
    out = segment(np.asarray(image)[y0:y1, x0:x1], **kw)
    lab, margin = out if isinstance(out, tuple) else (out, None)
    shape = np.asarray(image).shape[:2]
    full = np.zeros(shape, lab.dtype)
    full[y0:y1, x0:x1] = lab
    if margin is None:
        return full
    m = np.full(shape, -1.0, margin.dtype)
    m[y0:y1, x0:x1] = margin
    return full, m


def mark_roi_border(props: pd.DataFrame, roi) -> pd.DataFrame:
    """``touches_border`` also for objects cut by the roi's edge (a copy; needs the bounding box
    columns of :func:`cavilib.segment.regionprops_table`)."""
    if roi is None or not len(props):
        return props
    x0, y0, x1, y1 = roi
    out = props.copy()
    cut = ((out["x0_px"] <= x0) | (out["y0_px"] <= y0) | (out["x1_px"] >= x1)
           | (out["y1_px"] >= y1)).to_numpy(bool)
    out["touches_border"] = out["touches_border"].to_numpy(bool) | cut
    return out
