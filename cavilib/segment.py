"""Segmentation of cavitation bubbles and the object filter of paper §3.5.1.

Three segmenters produce the same output, a label image (int32, 0 = background, 1..n = objects):

* ``method="unet"`` (default): a compact U-Net shipped with cavilib and run by onnxruntime
  (:mod:`cavilib.unet`), trained on real front-lit hydrofoil sheet / cloud cavitation; what a
  user with real footage and no reference frame should call first.
* ``method="classical"``: background estimate (a running median, or a reference
  image of the non-cavitating foil x a fitted gain, ``background=``) + robust local contrast +
  hysteresis threshold + closing + hole filling. It is built for strobe front-lit bubbles, which show bright
  rims / specular highlights *and* cores darker than a mid-grey, unevenly lit foil surface (so no
  single grey-level threshold works), and for backlit shadowgraphy (dark blobs on a light field).
* ``method="sam"``: Segment Anything through onnxruntime (:mod:`cavilib.sam`), as in the paper.

SAM (and the classical segmenter, on real frames) also returns the foil surface, window
reflections and glints. :func:`regionprops_table` measures every object (vectorised) and
:func:`filter_objects` removes such objects with a robust z-score on log pixel size plus a RANSAC
fit of the size-shape relation of the bulk population, reporting what it removed and why.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pandas as pd

from .errors import InputError, ParamsError

__all__ = ["as_gray", "estimate_background", "contrast_map", "reference_gain",
           "Reference", "prepare_reference",
           "detect_polarity", "segment",
           "masks_to_labels", "regionprops_table", "filter_objects", "relabel",
           "deconvolve_gaussian", "consistent_margin", "sample_labels", "sample_margin"]

log = logging.getLogger(__name__)

_POLARITIES = ("auto", "bright", "dark", "both")
_MAD_TO_SIGMA = 1.4826


# ----------------------------------------------------------------------------------------------
# input handling
# ----------------------------------------------------------------------------------------------
def as_gray(image: np.ndarray, *, name: str = "image") -> np.ndarray:
    """Return a float32 grey copy of ``image``.

    Parameters
    ----------
    image : ndarray
        Grey ``(rows, cols)`` or colour ``(rows, cols, 3|4)`` image in OpenCV's BGR(A) channel
        order; uint8, uint16 or float. Grey levels are kept in the input's own units
        [counts] (no rescaling), so thresholds stated in noise units are dtype-independent.
    name : str
        Argument name used in error messages.

    Returns
    -------
    gray : ndarray of float32, shape (rows, cols)
        Grey image [counts]. A new array; the input is never modified.
    """
    if not isinstance(image, np.ndarray):
        raise InputError(f"`{name}` must be a numpy array (rows, cols) or (rows, cols, 3), "
                         f"got {type(image).__name__}")
    if image.dtype == bool or not (np.issubdtype(image.dtype, np.integer)
                                   or np.issubdtype(image.dtype, np.floating)):
        raise InputError(f"`{name}` has dtype {image.dtype}; use uint8, uint16 or float")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 2:
        gray = image.astype(np.float32, copy=True)
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        src = image.astype(np.float32, copy=False)
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        gray = cv2.cvtColor(np.ascontiguousarray(src), code)
    else:
        raise InputError(f"`{name}` has shape {image.shape}; expected (rows, cols) grey or "
                         f"(rows, cols, 3) BGR")
    if gray.shape[0] < 8 or gray.shape[1] < 8:
        raise InputError(f"`{name}` is {gray.shape[0]}x{gray.shape[1]} px; need at least 8x8")
    if np.issubdtype(image.dtype, np.floating) and not np.all(np.isfinite(gray)):
        raise InputError(f"`{name}` contains NaN or inf; replace them (e.g. np.nan_to_num) first")
    return gray


def _odd(n: float) -> int:
    n = max(1, int(round(n)))
    return n if n % 2 else n + 1


# ----------------------------------------------------------------------------------------------
# classical segmenter
# ----------------------------------------------------------------------------------------------
def estimate_background(gray: np.ndarray, *, size_px: float = 64.0) -> np.ndarray:
    """Smooth background (illumination + foil surface) estimate, robust to bubbles.

    A running median over a ``size_px`` window computed on an area-downsampled copy (factor
    ``~size_px/8``, so the window is ~9 px there), upsampled bilinearly and lightly smoothed. The
    median ignores bubbles as long as they cover less than half of any window, i.e. ``size_px``
    should be about 2-3 bubble diameters or more.

    Parameters
    ----------
    gray : ndarray, shape (rows, cols)
        Grey image [counts].
    size_px : float
        Side of the median window [px].

    Returns
    -------
    background : ndarray of float32, shape (rows, cols)
        Background grey level [counts].
    """
    if not np.isfinite(size_px) or size_px < 3:
        raise ParamsError(f"`background_px` = {size_px}; use a window of >= 3 px (about 2-3 "
                          f"bubble diameters)")
    g = np.asarray(gray, dtype=np.float32)
    rows, cols = g.shape
    f = max(1, int(size_px // 8))
    rs, cs = max(1, rows // f), max(1, cols // f)
    small = cv2.resize(g, (cs, rs), interpolation=cv2.INTER_AREA)
    k = _odd(size_px / f)
    # Point-symmetric ("odd") padding continues a linear illumination ramp exactly, so the
    # median and the smoothing are unbiased up to the frame border (an even reflection would
    # bias the background at the border by ~ gradient x window / 4).
    pad = k // 2 + 4
    sp = np.pad(small, pad, mode="reflect", reflect_type="odd")
    med = _median_filter(sp, k)
    med = cv2.GaussianBlur(med, (0, 0), sigmaX=max(0.5, size_px / (8.0 * f)))
    core = med[pad - 1:pad + rs + 1, pad - 1:pad + cs + 1].astype(np.float32)
    # separable bilinear upsampling, pixel centres aligned, linear beyond the outer centres
    def axis_map(n_full, n_small):
        u = (np.arange(n_full) + 0.5) * n_small / n_full - 0.5 + 1.0
        i0 = np.clip(np.floor(u).astype(np.int64), 0, n_small)
        return i0, (u - i0).astype(np.float32)
    ix, wx = axis_map(cols, cs)
    iy, wy = axis_map(rows, rs)
    tmp = core[:, ix] * (1 - wx) + core[:, ix + 1] * wx
    out = tmp[iy]                                   # the full-size rows, combined in place
    out *= (1 - wy)[:, None]
    low = tmp[iy + 1]
    low *= wy[:, None]
    out += low
    return out


def _median_filter(a: np.ndarray, k: int) -> np.ndarray:
    """Running median over k x k windows (odd k), edges replicated: the same values as
    ``scipy.ndimage.median_filter(a, size=k, mode="nearest")``, by one partition of all
    windows at once (several times faster on the small images of the background)."""
    h = k // 2
    win = np.lib.stride_tricks.sliding_window_view(np.pad(a, h, mode="edge"), (k, k))
    win = win.reshape(a.shape[0], a.shape[1], k * k)     # a copy: partitioned in place
    mid = (k * k) // 2
    win.partition(mid, axis=-1)
    return win[..., mid].copy()


def _median_inplace(a: np.ndarray):
    """``np.median`` of a 1-D array that may be reordered (the same value, several times faster).

    Large arrays: a bracket ``[lo, hi]`` around the median from the quantiles of a 1/8 subsample
    (+-4 standard errors), checked by counting the values below and inside it; only the values
    inside (a few %) are partitioned (the full partition runs out of the cache). Then, or when
    the bracket misses, one partition at the upper middle, the lower middle as the maximum
    below it."""
    n = a.size
    if n == 0:
        return np.float64(np.nan)
    h = n // 2
    ranks = (h - 1, h) if n % 2 == 0 else (h, h)
    if n >= 8192:
        s = a[::8].copy()
        d = int(np.ceil(4.0 * np.sqrt(s.size) / 2.0))
        klo, khi = max(0, s.size // 2 - d), min(s.size - 1, s.size // 2 + d)
        s.partition((klo, khi))
        lo, hi = s[klo], s[khi]
        below = int(np.count_nonzero(a < lo))
        inner = a[(a >= lo) & (a <= hi)]
        if below <= ranks[0] and below + inner.size > ranks[1]:
            r0, r1 = ranks[0] - below, ranks[1] - below
            inner.partition(r1)
            if r0 == r1:
                return inner[r1]
            return (inner[:r1].max() + inner[r1]) / a.dtype.type(2)
    a.partition(h)
    if n % 2:
        return a[h]
    return (a[:h].max() + a[h]) / a.dtype.type(2)


def _robust_sigma(res: np.ndarray, scale_ref: np.ndarray) -> float:
    r = np.asarray(res).ravel()
    d = np.abs(r - _median_inplace(r.copy()))            # the MAD with two partitions in place
    mad = float(_median_inplace(d))
    sigma = _MAD_TO_SIGMA * mad
    if sigma <= 0:  # perfectly flat or quantised image: fall back to a tiny positive floor
        sigma = max(float(np.std(res)), 1e-6 * max(1.0, float(np.abs(scale_ref).max())), 1e-12)
    return sigma


def contrast_map(gray: np.ndarray, *, background_px: float = 64.0, clip: float = 3.0,
                 passes: int = 2, reference: np.ndarray | None = None,
                 fit_gain: bool = True, return_gain: bool = False):
    """Signed residual ``(I - bg) / sigma`` in units of a robust noise estimate.

    Without ``reference`` the background is the running median of :func:`estimate_background`,
    estimated ``passes`` times: after each pass, pixels whose residual exceeds ``clip`` sigma
    (bubbles, glints; dilated by 2 px) are replaced by the current background before the next
    median, so dense or border-clipped bubbles do not bias the background. The median absorbs
    any structure larger than about half its window (a sheet cavity of condition C).

    With ``reference`` (an image of the non-cavitating foil taken with the same cameras and
    light, e.g. the median of a few frames before the run) the background is ``gain x
    reference``, which has no size limit. The gain (strobe-to-strobe flicker of the light) is
    estimated robustly by :func:`reference_gain`: started at the mode of ``I / reference`` and
    refitted by least squares on the pixels that are not objects, with objects (``|residual| >
    clip`` sigma, dilated by 2 px) masked out and the noise re-estimated on the remaining
    pixels, iterated until the mask settles.

    Parameters
    ----------
    gray : ndarray, shape (rows, cols)
        Grey image [counts].
    background_px : float
        Median window of :func:`estimate_background` [px] (not used with ``reference``).
    clip : float
        Outlier level between passes [noise sigma].
    passes : int
        Number of background passes (>= 1; with ``reference`` at least 3 and until the
        object mask settles, at most ``passes + 4``).
    reference : ndarray, optional
        Background image of the same shape [counts] (float, any integer dtype).
    fit_gain : bool
        With ``reference``: fit the per-frame gain (True) or use gain 1.
    return_gain : bool
        Also return the gain (1.0 without ``reference``).

    Returns
    -------
    z : ndarray of float32
        Signed normalised residual [noise sigma]; > 0 brighter than the background.
    sigma : float
        Noise estimate ``1.4826 * MAD(I - bg)`` [counts], on a regular subsample of ~65k pixels
        for larger images (the MAD ignores the few bubble pixels;
        with ``reference``, it is taken over the pixels outside the object mask, so a sheet
        covering most of the frame does not inflate it).
    gain : float
        Only with ``return_gain``: the fitted gain [-].
    """
    g = np.asarray(gray, dtype=np.float32)
    if reference is not None:
        ref = _check_reference(reference, g.shape)
        gain, sigma, _ = reference_gain(g, ref, clip=clip, passes=passes, fit=fit_gain)
        z = np.multiply(ref, np.float32(gain))       # (g - gain ref) / sigma, in place
        np.subtract(g, z, out=z)
        np.divide(z, np.float32(sigma), out=z)
        return (z, sigma, gain) if return_gain else (z, sigma)
    bg = estimate_background(g, size_px=background_px)
    k = _sample_step(g.shape, 65_536)      # the noise from a regular ~65k-pixel subsample
    for _ in range(max(1, int(passes)) - 1):
        res = g - bg
        out = (np.abs(res) > clip * _robust_sigma(res[::k, ::k], g)).astype(np.uint8)
        out = cv2.dilate(out, np.ones((5, 5), np.uint8)).astype(bool)
        bg = estimate_background(np.where(out, bg, g), size_px=background_px)
    res = g - bg
    sigma = _robust_sigma(res[::k, ::k], g)
    z = np.divide(res, np.float32(sigma), out=res)      # in place (float32)
    return (z, sigma, 1.0) if return_gain else (z, sigma)


def _check_reference(reference, shape=None) -> np.ndarray:
    """The reference image as float32, checked (against the frame's shape, if given)."""
    if not isinstance(reference, np.ndarray):
        raise InputError(f"`background` (reference image) must be a numpy array of shape "
                         f"{tuple(shape)}, got {type(reference).__name__}")
    if reference.dtype == bool or not (np.issubdtype(reference.dtype, np.integer)
                                       or np.issubdtype(reference.dtype, np.floating)):
        raise InputError(f"`background` (reference image) has dtype {reference.dtype}; use "
                         "uint8, uint16 or float grey levels [counts]")
    ref = reference[..., 0] if reference.ndim == 3 and reference.shape[2] == 1 else reference
    if shape is None and ref.ndim != 2:
        raise InputError(f"`background` (reference image) must be a grey (rows, cols) image; "
                         f"got shape {ref.shape}")
    if shape is not None and ref.shape != tuple(shape):
        raise InputError(f"`background` (reference image) is {ref.shape[:2]} "
                         f"{'(colour)' if ref.ndim == 3 else ''} but the frame is "
                         f"{tuple(shape)}; give a grey reference of the same (corrected) size")
    ref = ref.astype(np.float32, copy=False)
    if not np.all(np.isfinite(ref)):
        raise InputError("`background` (reference image) contains NaN or inf")
    if float(ref.max(initial=0.0)) <= 0:
        raise InputError("`background` (reference image) is black (max <= 0); use an image "
                         "of the lit, non-cavitating foil")
    return ref


@dataclass(frozen=True)
class Reference:
    """A reference background prepared once for a whole video (:func:`prepare_reference`):
    the image and the two filtered copies the classical segmenter compares frames with.

    Attributes
    ----------
    image : (rows, cols) float32 ndarray
        The reference [counts].
    smoothed : (rows, cols) float32 ndarray
        With the detection's pre-smoothing (``smooth_px``).
    deconvolved : (rows, cols) float32 ndarray
        Through the edge placement's Wiener deconvolution (``psf_sigma_px``; the image when 0).
    smooth_px, psf_sigma_px, psf_regularisation : float
        The options the copies were made with; :func:`segment` checks they match its own.
    """

    image: np.ndarray
    smoothed: np.ndarray
    deconvolved: np.ndarray
    smooth_px: float
    psf_sigma_px: float
    psf_regularisation: float

    @property
    def options(self) -> tuple:
        return (self.smooth_px, self.psf_sigma_px, self.psf_regularisation)


def prepare_reference(reference: np.ndarray, *, smooth_px: float = 0.7, psf_sigma_px: float = 0.0,
                      psf_regularisation: float = 0.01) -> Reference:
    """Filter a reference background once for many frames (pass it as ``segment(background=)``).

    Each frame is compared with ``gain x reference`` twice: smoothed like the frame for the
    detection, and deconvolved like the frame for the edge placement. Passing the raw image
    to :func:`segment` repeats both filters on every frame (a deconvolution of a 1280x800 image
    takes ~0.1 s); this does them once. The options must be those given to :func:`segment`.

    Parameters
    ----------
    reference : (rows, cols) ndarray
        Grey reference of the non-cavitating foil [counts].
    smooth_px, psf_sigma_px, psf_regularisation : float
        As in :func:`segment` (its defaults).

    Returns
    -------
    Reference
    """
    ref = _check_reference(reference)
    sm = ref if smooth_px <= 0 else cv2.GaussianBlur(ref, (0, 0), sigmaX=smooth_px)
    dc = ref if psf_sigma_px <= 0 else deconvolve_gaussian(ref, psf_sigma_px,
                                                           regularisation=psf_regularisation)
    for a in (ref, sm, dc):
        a.setflags(write=False)
    return Reference(ref, sm, dc, float(smooth_px), float(psf_sigma_px), float(psf_regularisation))


def _as_reference(background, shape, smooth_px, psf_sigma_px, psf_regularisation) -> Reference:
    """``background`` (an image or a :class:`Reference`) as a Reference for these options."""
    opts = (float(smooth_px), float(psf_sigma_px), float(psf_regularisation))
    if not isinstance(background, Reference):
        _check_reference(background, shape)
        return prepare_reference(background, smooth_px=smooth_px, psf_sigma_px=psf_sigma_px,
                                 psf_regularisation=psf_regularisation)
    if background.options != opts:
        raise ParamsError(f"the prepared reference was filtered with (smooth_px, psf_sigma_px, "
                          f"psf_regularisation) = {background.options} but segment() got "
                          f"{opts}; prepare it with the same options")
    if background.image.shape != tuple(shape):
        raise InputError(f"`background` (prepared reference) is {background.image.shape} but "
                         f"the frame is {tuple(shape)}; give a reference of the same (corrected) "
                         "size")
    return background


def _densest(values: np.ndarray, frac: float) -> float:
    """Centre (median) of the shortest interval holding ``frac`` of ``values`` (a mode).

    A small ``frac`` (0.2) follows the narrow noise-only peak of the background population
    even when wide, textured objects (a sheet) are the majority of the pixels."""
    v = np.sort(values)
    n = v.size
    h = max(2, int(frac * n))
    if n <= h:
        return float(np.median(v))
    i = int(np.argmin(v[h - 1:] - v[:n - h + 1]))
    return float(v[i + h // 2])


def _lag_sigma(g: np.ndarray, ref: np.ndarray, gain: np.float32, lit: float,
               lag: int = 3, step: int = 1) -> float:
    """Noise from differences of pixels ``lag`` apart (rows and columns), robust (MAD).

    Extended objects (a sheet covering most of the frame) barely change over a few pixels, so
    this does not depend on how much of the frame they cover (the MAD of the residual itself
    breaks down beyond 50 %). At 3 px the blur of the optics and of the remap no longer
    correlates the noise, so ``MAD / sqrt(2)`` is close to the pixel noise (textured objects
    only raise it: a safe start for the object mask). ``step`` > 1: only the pairs starting
    on every ``step``-th row and column (a regular ``1 / step**2`` subsample). The residual
    is ``g - gain ref`` on the support ``ref >= lit``, evaluated only at the pixels the pairs
    use, not over the whole frame."""
    def at(r0, c0):
        gg, rr = g[r0::step, c0::step], ref[r0::step, c0::step]
        return gg - gain * rr, rr >= lit
    r, s_ = at(0, 0)
    h, hs = at(0, lag)
    v, vs = at(lag, 0)
    d = [h - r[:, :h.shape[1]], v - r[:v.shape[0]]]
    m = [hs & s_[:, :h.shape[1]], vs & s_[:vs.shape[0]]]
    vals = np.concatenate([di[mi] for di, mi in zip(d, m)])
    return _robust_sigma(vals, g) / np.sqrt(2.0)


def _sample_step(shape, max_samples: int) -> int:
    """Stride of a regular grid subsample holding at most about ``max_samples`` pixels."""
    return max(1, int(np.ceil(np.sqrt(shape[0] * shape[1] / max(1, max_samples)))))


def reference_gain(gray: np.ndarray, reference: np.ndarray, *, clip: float = 3.0,
                   passes: int = 2, fit: bool = True, max_samples: int = 65_536
                   ) -> tuple[float, float, np.ndarray]:
    """Gain of a frame against a reference background, with objects masked out.

    Model: ``I = gain x reference + objects + noise``. Support: pixels where the reference is
    at least a quarter of its 95th percentile (the lit foil; not the dark tunnel or the
    zero border of a remapped image). Start: gain = the mode of ``I / reference`` on the
    support (:func:`_densest`, robust to objects covering most of it), noise from differences
    of pixels 3 px apart (:func:`_lag_sigma`, also robust to extended objects). Then, per pass:
    object mask ``|I - gain ref| > clip sigma`` dilated by 2 px, gain refitted by least squares
    ``sum(I ref) / sum(ref**2)`` over the support outside the mask, noise ``sigma = 1.4826
    MAD`` of the residual there. At least 3 passes, then until the mask changes by < 0.1 % of
    the pixels (at most ``passes + 4``).

    The object mask is made at full resolution; the two scalars (gain, noise) are estimated on
    a regular grid subsample of about ``max_samples`` pixels (every k-th row and column), whose
    statistical error (~0.5 % of sigma for 65k pixels) is far below the spread of the noise
    from frame to frame, at 1/16 of the cost for a 1280 x 800 frame.

    Parameters
    ----------
    gray, reference : ndarray, same shape
        Frame and reference [counts] (float32).
    clip : float
        Object level [noise sigma].
    passes : int
        Minimum number of passes (see above).
    fit : bool
        False: gain fixed at 1 (mask and noise are still estimated).
    max_samples : int
        Pixels of the subsample the gain and noise are estimated on (all pixels when the image
        is smaller).

    Returns
    -------
    gain : float
        [-]
    sigma : float
        Noise of the residual [counts].
    objects : ndarray of bool
        The final object mask (dilated).
    """
    g = np.asarray(gray, dtype=np.float32)
    ref = np.asarray(reference, dtype=np.float32)
    k = _sample_step(g.shape, max_samples)
    gs, rs = g[::k, ::k], ref[::k, ::k]
    lit = 0.25 * float(np.quantile(rs, 0.95))
    sup_s = rs >= lit
    if np.count_nonzero(sup_s) < 64:
        raise InputError("`background` (reference image): fewer than 64 lit pixels; use an "
                         "image of the lit foil")
    gain = 1.0
    if fit:
        gain = _densest(gs[sup_s] / rs[sup_s], 0.2)
    sigma = _lag_sigma(g, ref, np.float32(gain), lit, step=k)
    mask = np.full(g.shape, 255, np.uint8)          # background (not objects) = 255
    se = np.ones((5, 5), np.uint8)
    n_pass = max(3, int(passes))
    for it in range(n_pass + 4):
        # full-resolution object mask |I - gain ref| > clip sigma, dilated by 2 px
        # (as its complement: the background band |res| <= clip sigma, eroded)
        res = cv2.scaleAdd(ref, -float(gain), g)
        new = cv2.erode(cv2.inRange(res, -clip * sigma, clip * sigma), se,
                        borderType=cv2.BORDER_REPLICATE)
        changed = cv2.countNonZero(cv2.bitwise_xor(new, mask))
        use = sup_s & (new[::k, ::k] > 0)
        if np.count_nonzero(use) < 64:      # objects everywhere: keep the last estimate
            log.warning("reference_gain: fewer than 64 background pixels left; gain %.4f "
                        "and noise %.3g kept from the previous pass", gain, sigma)
            break
        mask = new
        gu, ru = gs[use], rs[use]
        if fit:
            rr = ru.astype(np.float64)    # sums, not np.dot: no BLAS threads, same
            gain = float(np.sum(gu * rr) / np.sum(rr * rr))   # answer on every machine
        sigma = _robust_sigma(gu - np.float32(gain) * ru, g)
        if it + 1 >= n_pass and changed < 1e-3 * mask.size:
            break
    mask = mask == 0
    return float(gain), float(sigma), mask


def detect_polarity(z: np.ndarray, *, high: float = 6.0, tail_fraction: float = 0.1) -> str:
    """Decide front-lit vs backlit from the tails of the normalised residual.

    Counts pixels with ``z > high`` (bright tail ``n+``) and ``z < -high`` (dark tail ``n-``).
    Backlit shadowgraphy has a dark tail only: ``n+ < tail_fraction * (n+ + n-)`` -> ``"dark"``.
    A bright-only scene (glints on black) gives ``"bright"``. Strobe front-lit bubbles have both
    bright rims/highlights and darker cores -> ``"both"`` (contrast ``|z|``). No tail at all
    (empty frame) gives ``"both"``.

    Parameters
    ----------
    z : ndarray
        Normalised residual from :func:`contrast_map` [noise sigma].
    high : float
        Tail threshold [noise sigma].
    tail_fraction : float
        Share below which a tail counts as absent [-].

    Returns
    -------
    polarity : {"bright", "dark", "both"}
    """
    n_pos = int(np.count_nonzero(z > high))
    n_neg = int(np.count_nonzero(z < -high))
    total = n_pos + n_neg
    if total == 0:
        return "both"
    if n_pos < tail_fraction * total:
        return "dark"
    if n_neg < tail_fraction * total:
        return "bright"
    return "both"


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill enclosed holes of a uint8 0/1 mask by flood-filling the outside from the border."""
    rows, cols = mask.shape
    pad = np.zeros((rows + 2, cols + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    ff_mask = np.zeros((rows + 4, cols + 4), np.uint8)
    cv2.floodFill(pad, ff_mask, (0, 0), 2)
    return (pad[1:-1, 1:-1] != 2).astype(np.uint8)


def _hysteresis(strength: np.ndarray, low: float, high: float) -> np.ndarray:
    """Pixels above ``low`` connected (8-neighbourhood) to at least one pixel above ``high``."""
    weak = cv2.compare(strength, float(low), cv2.CMP_GT)          # 255 / 0
    n, lab = cv2.connectedComponents(weak, connectivity=8, ltype=cv2.CV_32S)
    has_strong = np.zeros(n, bool)
    strong = np.flatnonzero(cv2.compare(strength, float(high), cv2.CMP_GT))
    has_strong[np.take(lab.ravel(), strong)] = True   # the few strong pixels mark their regions
    has_strong[0] = False
    return np.take(has_strong.view(np.uint8), lab)


def _group_quantile(values: np.ndarray, groups: np.ndarray, n_groups: int,
                    q: float) -> np.ndarray:
    """Per-group ``q`` quantile (lower, nearest rank) of ``values``; groups are 0..n_groups-1."""
    if values.size == 0:
        return np.zeros(n_groups, values.dtype)
    # one sort on a combined key (group, value) instead of a two-key lexsort: groups occupy
    # disjoint intervals of width > the value range (exact in float64 for float32 values)
    v = values.astype(np.float64)
    lo = float(v.min())
    order = np.argsort(groups * (float(v.max()) - lo + 1.0) + (v - lo))
    counts = np.bincount(groups, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    idx = starts + np.floor(q * np.maximum(counts - 1, 0)).astype(np.int64)
    out = np.zeros(n_groups, values.dtype)
    has = counts > 0
    out[has] = values[order][idx[has]]
    return out


def _refine_edges(strength: np.ndarray, mask: np.ndarray, frac: float, q: float) -> np.ndarray:
    """Cut each hysteresis region at ``frac`` of its own peak contrast (``q`` quantile).

    The hysteresis ``low`` threshold sits in the far tail of a blurred edge, so regions come out
    too large by the blur width; the half-contrast level is where the true edge lies, for a dark
    disk (backlit) as for a bright rim (front-lit; the core is restored by hole filling).
    """
    n, lab = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return mask
    fg = lab.ravel() > 0
    peak = _group_quantile(strength.ravel()[fg], lab.ravel()[fg] - 1, n - 1, q)
    level = np.concatenate([[np.inf], frac * peak]).astype(np.float32)
    return ((strength >= level[lab]) & (mask > 0)).astype(np.uint8)


def deconvolve_gaussian(gray: np.ndarray, sigma_px: float, *,
                        regularisation: float = 0.01) -> np.ndarray:
    """Wiener deconvolution of a Gaussian point-spread function of width ``sigma_px``.

    ``G = F(I) H / (H**2 + k)`` with ``H = exp(-2 pi**2 sigma**2 |f|**2)`` (the Gaussian's
    transfer function) and ``k = regularisation`` (noise-to-signal power; 0.01 lets the
    transfer function be inverted down to ~10 % of its DC gain). The image is padded by
    point-symmetric reflection (``4 sigma + 8`` px) so the periodic FFT does not wrap edges.

    Why: a front-lit bubble's outline is a bright specular rim whose OUTER boundary is the bubble
    edge. At a few px per bubble the rim is narrower than the optics' blur, so the image shows a
    ridge, not a step; a ridge's half-maximum lies ``~1.2 sigma - w/2`` outside the rim (width
    ``w``). Undoing the known blur restores the rim's plateau, whose half-contrast level is the
    edge again. The PSF is a property of the optics (lens, sensor, pixel integration, the
    bilinear remap of the correction), measured once, e.g. from the edge spread of a
    calibration-board image; it is not tuned on bubbles.

    Parameters
    ----------
    gray : ndarray, shape (rows, cols)
        Grey image [counts].
    sigma_px : float
        Standard deviation of the Gaussian PSF [px] (> 0).
    regularisation : float
        Wiener constant k [-] (> 0).

    Returns
    -------
    ndarray of float32, same shape [counts].
    """
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ParamsError(f"`psf_sigma_px` = {sigma_px}; use the PSF width of the corrected "
                          "images in px (> 0), or 0 to switch deconvolution off")
    if not (np.isfinite(regularisation) and regularisation > 0):
        raise ParamsError(f"`psf_regularisation` = {regularisation}; use k > 0 (e.g. 0.01)")
    g = np.asarray(gray, dtype=np.float32)
    pad = int(np.ceil(4 * sigma_px)) + 8
    rows, cols = g.shape
    # padded to a fast DFT size; the extra rows/cols continue the point-symmetric reflection
    h = cv2.getOptimalDFTSize(rows + 2 * pad)
    w = cv2.getOptimalDFTSize(cols + 2 * pad)
    bt, bl = pad, pad
    bb, br = h - rows - pad, w - cols - pad
    if max(bb, br) >= min(rows, cols):   # reflection longer than the image: numpy's padding
        gp = np.pad(g, ((bt, bb), (bl, br)), mode="reflect", reflect_type="odd")
    else:   # odd reflection = 2 x edge - even reflection, rows then columns (as np.pad):
        # one even reflection of both axes, then only the border strips are corrected
        gp = cv2.copyMakeBorder(g, bt, bb, bl, br, cv2.BORDER_REFLECT_101)
        for sl, edge in ((np.s_[:bt], np.s_[bt:bt + 1]),
                         (np.s_[h - bb:], np.s_[h - bb - 1:h - bb])):
            gp[sl] = 2.0 * gp[edge] - gp[sl]         # rows (full width, corners included)
        for sl, edge in ((np.s_[:, :bl], np.s_[:, bl:bl + 1]),
                         (np.s_[:, w - br:], np.s_[:, w - br - 1:w - br])):
            gp[sl] = 2.0 * gp[edge] - gp[sl]         # then columns
    spec = cv2.dft(gp)                   # real input: packed (CCS) spectrum, float32
    spec = cv2.mulSpectrums(spec, _wiener_ccs(h, w, float(sigma_px), float(regularisation)), 0)
    out = cv2.idft(spec, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
    return np.ascontiguousarray(out[bt:bt + rows, bl:bl + cols])


_WIENER: dict = {}


def _wiener_ccs(h: int, w: int, sigma_px: float, k: float) -> np.ndarray:
    """The Wiener filter ``H / (H**2 + k)`` of a Gaussian PSF on an h x w DFT grid, in OpenCV's
    packed (CCS) spectrum layout (cached): the DFT of the filter's real, even kernel."""
    key = (h, w, sigma_px, k)
    if key not in _WIENER:
        fy = np.fft.fftfreq(h)[:, None]
        fx = np.fft.fftfreq(w)[None, :]
        H = np.exp(-2.0 * np.pi ** 2 * sigma_px ** 2 * (fx ** 2 + fy ** 2))
        kernel = np.fft.ifft2(H / (H * H + k)).real.astype(np.float32)
        if len(_WIENER) > 8:
            _WIENER.pop(next(iter(_WIENER)))
        _WIENER[key] = cv2.dft(kernel)
    return _WIENER[key]


def _local_edge(strength_e: np.ndarray, region: np.ndarray, frac: float,
                window_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Cut a detected region at ``frac`` of the LOCAL inside plateau; return (mask, margin).

    The plateau next to an edge point is the largest edge strength within ``window_px`` of it
    (a grey dilation restricted to the detected region): on the inner side of a step edge or
    of a rim that is the rim's level, while a specular highlight further inside, or a brighter
    part of the same bubble, does not raise the level of this edge. The outside plateau is the
    background (residual 0). ``margin = strength - frac * plateau`` is > 0 inside; it varies
    smoothly across the edge, so its zero crossing locates the edge to a fraction of a pixel.
    """
    k = _odd(2 * window_px + 1)
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    inside = region > 0
    plateau = np.zeros(strength_e.shape, np.float32)
    np.copyto(plateau, strength_e, where=inside)
    plateau = cv2.dilate(plateau, se)
    # ratio - frac, in place (float32 throughout)
    d = np.divide(strength_e, np.maximum(plateau, np.float32(1e-6), out=plateau), out=plateau)
    np.subtract(d, np.float32(frac), out=d)
    # normalised to [-1, 1]: -1 at the outside plateau, 0 at the edge level, +1 at the inside
    # plateau, so that the margin looks like a blurred unit step whatever the contrast
    pos = d >= 0
    margin = np.divide(d, np.float32(frac))
    np.divide(d, np.float32(1.0 - frac), out=margin, where=pos)
    np.clip(margin, np.float32(-1.0), np.float32(1.0), out=margin)
    mask = (inside & pos).view(np.uint8)
    return mask, margin


def _watershed_split(mask: np.ndarray, min_distance_px: float) -> np.ndarray:
    """Split touching blobs of a 0/1 mask between the maxima of its distance transform.

    Seeds are local maxima of the distance transform (window ``2 min_distance_px + 1``) at least
    ``min_distance_px`` deep; every pixel goes to the nearest seed of its own connected
    component (a Voronoi split, from ``cv2.distanceTransformWithLabels``), which cuts two
    touching round bubbles at their neck. Components without a seed stay whole.
    """
    n_c, comp = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    k = _odd(2 * min_distance_px + 1)
    peaks = (dist >= cv2.dilate(dist, np.ones((k, k), np.uint8))) & (dist >= min_distance_px) \
        & (mask > 0)
    n_s, seeds = cv2.connectedComponents(peaks.astype(np.uint8), connectivity=8,
                                         ltype=cv2.CV_32S)
    if n_s <= 2:
        return comp
    _, vlab = cv2.distanceTransformWithLabels(np.where(peaks, 0, 255).astype(np.uint8),
                                              cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_CCOMP)
    lut = np.zeros(int(vlab.max()) + 1, np.int32)
    lut[vlab[peaks]] = seeds[peaks]                  # Voronoi cell id -> seed id (1..n_s-1)
    seed_comp = np.zeros(n_s, np.int32)
    seed_comp[seeds[peaks]] = comp[peaks]            # seed id -> its connected component
    nearest = lut[vlab]
    same = seed_comp[nearest] == comp
    out = np.where(same, nearest, n_s + comp)       # seedless components keep one label
    return np.where(mask > 0, out, 0).astype(np.int32)


def _compact_labels(lab: np.ndarray, min_area_px: int) -> np.ndarray:
    """Drop labels smaller than ``min_area_px`` and renumber the rest 1..n (int32)."""
    counts = np.bincount(lab.ravel())
    keep = counts >= max(1, min_area_px)
    keep[0] = False
    if keep[1:].all() and lab.dtype == np.int32:    # already 1..n, nothing to drop
        return lab
    lut = np.zeros(counts.size, np.int32)
    lut[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return np.take(lut, lab)                         # a gather (faster than lut[lab])


def _segment_classical(gray: np.ndarray, *, polarity: str, min_area_px: int,
                       background_px: float = 64.0, low: float = 3.0, high: float = 6.0,
                       closing_px: int = 3, fill_holes: bool = True, smooth_px: float = 0.7,
                       split_touching: bool = False, split_min_distance_px: float = 4.0,
                       edge_fraction: float = 0.5, edge_quantile: float = 0.9,
                       background_passes: int = 2, edge_mode: str = "object",
                       edge_window_px: float = 2.0, psf_sigma_px: float = 0.0,
                       psf_regularisation: float = 0.01, return_margin: bool = False,
                       background=None, fit_gain: bool = True):
    if not (0 < low <= high):
        raise ParamsError(f"hysteresis thresholds `low`={low}, `high`={high} [noise sigma]; need "
                          f"0 < low <= high (e.g. low=3, high=6)")
    ref = None if background is None else _as_reference(background, gray.shape, smooth_px,
                                                        psf_sigma_px, psf_regularisation)
    g = gray if smooth_px <= 0 else cv2.GaussianBlur(gray, (0, 0), sigmaX=smooth_px)
    z, sigma, gain = contrast_map(g, background_px=background_px, passes=background_passes,
                                  reference=None if ref is None else ref.smoothed,
                                  fit_gain=fit_gain, return_gain=True)
    if polarity == "auto":
        polarity = detect_polarity(z, high=high)
        log.info("segment: auto polarity -> %s (noise sigma %.3g counts)", polarity, sigma)
    strength = {"bright": z, "dark": -z, "both": np.abs(z)}[polarity]
    mask = _hysteresis(strength, low, high)
    margin = None
    if edge_mode not in ("object", "local"):
        raise ParamsError(f"`edge_mode`={edge_mode!r}; use 'object' (cut at a fraction of each "
                          "object's contrast quantile) or 'local' (of the local plateau)")
    if edge_mode == "local":
        if not (0 < edge_fraction < 1) or not edge_window_px > 0:
            raise ParamsError(f"edge_mode='local' needs 0 < edge_fraction < 1 and "
                              f"edge_window_px > 0; got {edge_fraction}, {edge_window_px}")
        # the edge is placed on the unsmoothed (optionally deconvolved) image: detection above
        # may smooth, but any blur moves the half-level of a curved or ridge-like edge outward
        e = gray if psf_sigma_px <= 0 else deconvolve_gaussian(
            gray, psf_sigma_px, regularisation=psf_regularisation)
        if ref is None:
            ze, se_ = contrast_map(e, background_px=background_px, passes=background_passes)
            ze = ze * (se_ / sigma)                      # in the detection's noise units
        else:   # the same reference through the same (linear) deconvolution, the same gain
            ze = np.multiply(ref.deconvolved, np.float32(gain))    # in place, as contrast_map
            np.subtract(e, ze, out=ze)
            np.divide(ze, np.float32(sigma), out=ze)
        strength_e = {"bright": ze, "dark": -ze, "both": np.abs(ze)}[polarity]
        mask, margin = _local_edge(strength_e, mask, edge_fraction, edge_window_px)
    elif edge_fraction > 0:
        mask = _refine_edges(strength, mask, edge_fraction, edge_quantile)
    if closing_px > 0:
        se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * closing_px + 1,) * 2)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, se)
    if fill_holes:
        mask = _fill_holes(mask)
    if split_touching:
        lab = _watershed_split(mask, split_min_distance_px)
    else:
        _, lab = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    lab = _compact_labels(lab, min_area_px)
    if not return_margin:
        return lab
    if margin is None:       # object mode: a margin that only encodes the pixel mask
        margin = np.where(lab > 0, 1.0, -1.0).astype(np.float32)
    return lab, consistent_margin(lab, margin)


def consistent_margin(labels: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """Make a sub-pixel edge margin agree in sign with a label image at the pixel centres.

    ``margin`` in [-1, 1] is > 0 inside objects. Pixels of ``labels`` whose margin is not
    positive (filled holes such as a dark core, gaps closed by the closing) are interior by
    construction and get +1 (the inside plateau); pixels outside ``labels`` whose margin is not
    negative (objects removed later, e.g. by :func:`filter_objects` + :func:`relabel`: call this
    again with the new labels) get -1. Interpolating the result between pixel centres
    reproduces the label image at the centres and locates the edge between them
    (:func:`sample_labels`); a margin that only jumped to a tiny positive value inside would
    let the interpolation's negative lobes cut into the interior.
    """
    lab = np.asarray(labels)
    m = np.clip(np.asarray(margin, dtype=np.float32), -1.0, 1.0)
    if m.shape != lab.shape:
        raise InputError(f"`margin` is {m.shape}, `labels` is {lab.shape}; they must match")
    inside = lab > 0
    np.copyto(m, np.float32(1.0), where=inside & (m <= 0))
    np.copyto(m, np.float32(-1.0), where=~inside & (m >= 0))
    return m


def _keys_weights(t: np.ndarray) -> np.ndarray:
    """Keys' cubic convolution weights (a = -0.5) of the 4 taps at offsets -1, 0, 1, 2."""
    t2, t3 = t * t, t * t * t
    return np.stack([-0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1.0,
                     -1.5 * t3 + 2.0 * t2 + 0.5 * t, 0.5 * t3 - 0.5 * t2], axis=-1)


def _interp_cubic(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bicubic (Keys) interpolation of ``img`` at (x, y), pixel centres at integers, edges
    replicated. Vectorised over the points (16 taps each)."""
    rows, cols = img.shape
    x = np.clip(np.asarray(x, float), 0, cols - 1)
    y = np.clip(np.asarray(y, float), 0, rows - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    wx, wy = _keys_weights(x - x0), _keys_weights(y - y0)
    flat = img.ravel()
    cc = [np.clip(x0 + i - 1, 0, cols - 1) for i in range(4)]   # the 4 columns, once
    out = np.zeros(x.shape, np.float64)
    for j in range(4):                          # 4 x 4 taps, each vectorised over all points
        base = np.clip(y0 + j - 1, 0, rows - 1) * cols
        for i in range(4):
            out += wy[:, j] * wx[:, i] * np.take(flat, base + cc[i])
    return out


def _nearest_pixels(px, shape):
    """(points, inside, rows, cols) of sub-pixel points (x, y): the nearest pixel
    ``floor(x + 0.5)`` of each point inside an image of ``shape`` (rows, cols)."""
    p = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    rows, cols = shape
    c = np.floor(p[:, 0] + 0.5)
    r = np.floor(p[:, 1] + 0.5)
    # NaN compares False and +-inf falls outside: non-finite points are not inside
    inside = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
    return p, inside, r[inside].astype(np.int64), c[inside].astype(np.int64)


def sample_margin(labels: np.ndarray, margin: np.ndarray, px: np.ndarray):
    """Candidate label and interpolated edge margin under sub-pixel points ``px`` (x, y).

    The label is that of the point's nearest pixel in ``labels`` dilated by one pixel (so that
    a point just outside an object's outer pixel centres, but perhaps inside its sub-pixel
    edge, has a candidate); the margin is ``margin`` interpolated bicubically (Keys) with pixel
    centres at integer coordinates, at the points that have a candidate label (the others,
    and points outside the image, get label 0 and margin -1: no object is within a pixel).

    Returns
    -------
    labels : (N,) int64
        Candidate label (0 = no object within one pixel).
    margin : (N,) float64
        Interpolated margin [-] (> 0 inside the sub-pixel edge).
    """
    lab = np.asarray(labels)
    m = np.asarray(margin, dtype=np.float32)
    if m.shape != lab.shape:
        raise InputError(f"`margin` is {m.shape}, `labels` is {lab.shape}; they must match")
    p, inside, ri, ci = _nearest_pixels(px, lab.shape)
    # the labels dilated by one pixel (exact in float32 below 2**24), read only at the points
    grown = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8))
    at = ri * lab.shape[1] + ci                      # flat pixel index of each inside point
    own = np.take(lab.ravel(), at).astype(np.int64)
    out_lab = np.zeros(len(p), np.int64)
    out_m = np.full(len(p), -1.0)
    out_lab[inside] = np.where(own > 0, own, np.take(grown.ravel(), at).astype(np.int64))
    # the margin only matters where there is a candidate label: interpolate only there
    cand = np.flatnonzero(inside)[out_lab[inside] > 0]
    out_m[cand] = _interp_cubic(m, p[cand, 0], p[cand, 1])
    return out_lab, out_m


def sample_labels(labels: np.ndarray, margin: np.ndarray | None, px: np.ndarray) -> np.ndarray:
    """Label under sub-pixel points ``px`` (x, y), from labels + a sub-pixel edge margin.

    Without ``margin``: the label of the nearest pixel (``floor(x + 0.5)``). With it: a point is
    inside where the interpolation of ``margin`` (pixel centres at integer coordinates) is
    > 0, and takes the label of its nearest pixel in the label image dilated by
    one pixel (so that a point just outside an object's outer pixel centres but inside its
    sub-pixel edge is labelled; :func:`sample_margin`). Points outside the image get 0. The
    margin is interpolated bicubically (Keys): linear interpolation would cut a curved edge by
    chords between pixel centres, an inscribed polygon that loses ~1/(6 R**2) of a bubble of
    radius R [px] per view.

    Why: testing a point against a pixel mask displaces each edge by a random -0.5..0.5 px.
    Intersecting two such masks (shape-by-silhouette) keeps a point near the edge with
    probability ~p**2 instead of p, an expected loss of ~perimeter / 6 px**2 per object (18 % of
    a 9 px bubble, 4 % of a 300 px one) that no better segmentation removes; the sub-pixel edge
    reduces the per-view displacement to the edge-location noise (and
    :func:`cavilib.silhouette.joint_edge_labels` removes what is left of the bias).

    Returns
    -------
    (N,) int64 labels (0 = background).
    """
    lab = np.asarray(labels)
    if margin is None:
        p, inside, ri, ci = _nearest_pixels(px, lab.shape)
        out = np.zeros(len(p), np.int64)
        out[inside] = lab[ri, ci]
        return out
    cand, val = sample_margin(lab, margin, px)
    return np.where(val > 0, cand, 0)


def segment(image: np.ndarray, *, method: str = "unet", polarity: str = "auto",
            min_area_px: int = 12, **options: Any) -> np.ndarray:
    """Segment cavitation into a label image.

    Parameters
    ----------
    image : ndarray
        Grey (rows, cols) or BGR (rows, cols, 3) frame, uint8 / uint16 / float [counts].
    method : {"unet", "classical", "sam"}
        Segmenter. ``"unet"`` (default): the learned model shipped for real front-lit sheet and
        cloud cavitation on a hydrofoil (:mod:`cavilib.unet`; options ``model`` = path of another
        ONNX model, ``threshold`` = probability threshold 0.5, ``flips`` = flip test-time
        augmentation, False; ``roi`` = (x0, y0, x1, y1) [px]: black out the frame outside it
        first, e.g. the foil's edges on raw footage); each connected region of its mask is one
        object. Use ``"classical"`` for backlit bubbles, strobe-lit bubble fields and the digital twin (whose
        stages pass it explicitly). ``"sam"`` needs ``model=`` (a :class:`cavilib.sam.SamModel`);
        its other options are passed to :func:`cavilib.sam.generate_masks`, and masks are
        painted by decreasing area so that smaller masks lie on top (:func:`masks_to_labels`).
    polarity : {"auto", "bright", "dark", "both"}
        Classical only. Which residual sign marks a bubble: ``"both"`` = ``|I - bg|`` (front-lit:
        bright rims + dark cores), ``"dark"`` (backlit shadowgraphy), ``"bright"``; ``"auto"``
        chooses with :func:`detect_polarity` (tails of the residual beyond ``high``).
    min_area_px : int
        Objects smaller than this are removed [px].
    **options
        Classical: ``background_px`` (median window, 64 [px]; >= 2-3 bubble diameters),
        ``low`` / ``high`` (hysteresis thresholds, 3 / 6 [noise sigma]), ``closing_px``
        (closing radius, 3 [px]), ``fill_holes`` (True), ``smooth_px`` (pre-smoothing Gaussian
        sigma, 0.7 [px]), ``split_touching`` (watershed split of touching bubbles, False),
        ``split_min_distance_px`` (minimum seed radius, 4 [px]), ``edge_fraction`` /
        ``edge_quantile`` (each region is cut at ``edge_fraction`` x its ``edge_quantile``
        contrast quantile, i.e. the edge at half the object's own contrast; 0.5 / 0.9),
        ``background_passes`` (background re-estimated with bubbles masked out, 2).
        ``background`` (None): a reference image of the non-cavitating foil (same shape,
        same cameras and light, e.g. the median of frames recorded before the run) [counts];
        the background is then ``gain x background`` with the per-frame gain (light flicker)
        fitted robustly with the objects masked out (:func:`reference_gain`; ``fit_gain``
        True, False = gain 1), instead of the running median, which absorbs any structure
        larger than about half of ``background_px`` (a sheet cavity). Both images get the
        same pre-smoothing and deconvolution; for a video, pass a :class:`Reference`
        (:func:`prepare_reference`) so that the reference is filtered once, not per frame.
        Edge placement: ``edge_mode="object"`` (default; the cut above) or ``"local"``: each
        detected region is cut at ``edge_fraction`` of the LOCAL inside plateau (the largest
        edge strength within ``edge_window_px`` [px], 2), measured on the unsmoothed image,
        Wiener-deconvolved by a Gaussian PSF of ``psf_sigma_px`` [px] if > 0 (0; see
        :func:`deconvolve_gaussian`, ``psf_regularisation`` 0.01). This is the half-contrast
        point between the outside (background) and inside plateaus of the edge itself, which is
        where a blurred step lies; ``"object"`` mode puts the edge of small or rim-lit bubbles
        0.3-0.7 px outside the footprint (their own contrast quantile is blurred down).
        ``return_margin`` (False): also return the sub-pixel edge margin (see below).

    Returns
    -------
    labels : ndarray of int32, shape (rows, cols)
        0 background, objects numbered 1..n.
    margin : ndarray of float32, shape (rows, cols)
        Only with ``return_margin=True``: in [-1, 1], > 0 inside objects, < 0 outside,
        consistent with ``labels`` at pixel centres and varying smoothly across the edges
        (``"local"`` mode: the edge strength relative to its local level, -1 at the background,
        0 at the edge, +1 at the inside plateau) so that :func:`sample_labels` can test
        sub-pixel points; ``"object"`` mode gives a +-1 margin (edges halfway between centres).
    """
    gray = as_gray(image)
    if polarity not in _POLARITIES:
        raise ParamsError(f"`polarity`={polarity!r}; use one of {_POLARITIES}")
    if not isinstance(min_area_px, (int, np.integer)) or min_area_px < 0:
        raise ParamsError(f"`min_area_px`={min_area_px!r}; use a non-negative integer [px]")
    if method == "unet":
        from .unet import segment_unet
        bad = sorted(set(options) - {"model", "threshold", "flips", "roi"})
        if bad or polarity != "auto":
            raise ParamsError(f"option(s) {bad or ['polarity']} are not used by the default "
                              f"method='unet' (allowed: model, threshold, flips, roi); pass "
                              f"method='classical' for the classical segmenter's options")
        mask = segment_unet(image, **options)
        _, lab = cv2.connectedComponents(mask.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        return _compact_labels(lab, int(min_area_px))
    if method == "classical":
        allowed = {"background_px", "low", "high", "closing_px", "fill_holes", "smooth_px",
                   "split_touching", "split_min_distance_px", "edge_fraction", "edge_quantile",
                   "background_passes", "edge_mode", "edge_window_px", "psf_sigma_px",
                   "psf_regularisation", "return_margin", "background", "fit_gain"}
        bad = sorted(set(options) - allowed)
        if bad:
            raise ParamsError(f"unknown option(s) {bad} for method='classical'; allowed: "
                              f"{sorted(allowed)}")
        return _segment_classical(gray, polarity=polarity, min_area_px=int(min_area_px),
                                  **options)
    if method == "sam":
        from . import sam as _sam
        model = options.pop("model", None)
        if not isinstance(model, _sam.SamModel):
            raise ParamsError("method='sam' needs `model=cavilib.sam.load_sam(encoder.onnx, "
                              "decoder.onnx)`")
        masks, _ = _sam.generate_masks(image, model, **options)
        lab = masks_to_labels(masks, shape=gray.shape)
        return _compact_labels(lab, int(min_area_px))
    raise ParamsError(f"`method`={method!r}; use 'unet' (default), 'classical' or 'sam'")


def masks_to_labels(masks: np.ndarray, *, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Paint boolean masks into a label image, larger masks first so smaller ones stay on top.

    Parameters
    ----------
    masks : ndarray of bool, shape (k, rows, cols)
        Object masks (may overlap).
    shape : tuple of int, optional
        (rows, cols) of the output when ``k == 0``.

    Returns
    -------
    labels : ndarray of int32, shape (rows, cols)
        Label ``i + 1`` for mask ``i`` where it is visible; 0 elsewhere.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3:
        if masks.size == 0 and shape is not None:
            return np.zeros(shape, np.int32)
        raise InputError(f"`masks` must have shape (k, rows, cols), got {masks.shape}")
    k = masks.shape[0]
    if k == 0:
        return np.zeros(shape if shape is not None else masks.shape[1:], np.int32)
    areas = masks.reshape(k, -1).sum(axis=1)
    order = np.argsort(-areas, kind="stable")          # largest painted first
    out = np.zeros(masks.shape[1:], np.int32)
    for i in order:                                    # loop over masks, not pixels
        out[masks[i]] = i + 1
    return out


# ----------------------------------------------------------------------------------------------
# measurement
# ----------------------------------------------------------------------------------------------
_PROP_COLUMNS = ["label", "area_px", "x_px", "y_px", "x0_px", "y0_px", "x1_px", "y1_px",
                 "major_axis_px", "minor_axis_px", "eccentricity", "orientation_rad",
                 "touches_border", "mean_intensity"]


def regionprops_table(labels: np.ndarray, *, image: np.ndarray | None = None) -> pd.DataFrame:
    """Per-object measurements of a label image, vectorised (bincount moments).

    Parameters
    ----------
    labels : ndarray of int, shape (rows, cols)
        Label image, 0 = background; labels need not be contiguous.
    image : ndarray, optional
        Grey or BGR frame of the same size for ``mean_intensity`` [counts] (NaN column if None).

    Returns
    -------
    props : DataFrame
        One row per label, sorted by label: ``label``, ``area_px`` [px], centroid ``x_px`` (col),
        ``y_px`` (row) [px], bounding box ``x0_px, y0_px`` (first col/row) and ``x1_px, y1_px``
        (last + 1, exclusive, as OpenCV's x + w) [px], ``major_axis_px`` / ``minor_axis_px``
        (axes of the ellipse with the same second moments, ``4 sqrt(eigenvalue)``; a disk of
        radius R gives 2R) [px], ``eccentricity`` [-], ``orientation_rad`` (major axis from +x
        towards +y) [rad], ``touches_border`` (bool), ``mean_intensity`` [counts].
    """
    lab = np.asarray(labels)
    if lab.ndim != 2 or not np.issubdtype(lab.dtype, np.integer):
        raise InputError(f"`labels` must be a 2-D integer label image, got shape {lab.shape} "
                         f"dtype {lab.dtype}")
    if lab.size and lab.min() < 0:
        raise InputError("`labels` has negative values; use 0 for background and 1..n")
    rows, cols = lab.shape
    gray = None
    if image is not None:
        gray = as_gray(image)
        if gray.shape != lab.shape:
            raise InputError(f"`image` is {gray.shape}, `labels` is {lab.shape}; they must match")
    flat = lab.ravel()
    fg = np.flatnonzero(flat)
    if fg.size == 0:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in _PROP_COLUMNS}).astype(
            {"label": np.int64, "area_px": np.int64, "touches_border": bool})
    # label -> row without sorting the pixels (labels are small integers: a lookup table)
    vals = flat[fg]
    present = np.bincount(vals)
    ids = np.flatnonzero(present)
    lut = np.zeros(present.size, np.int64)
    lut[ids] = np.arange(ids.size)
    inv = np.take(lut, vals)
    n = ids.size
    y, x = np.divmod(fg, cols)
    xf, yf = x.astype(np.float64), y.astype(np.float64)
    area = np.bincount(inv, minlength=n).astype(np.float64)
    xc = np.bincount(inv, xf, n) / area
    yc = np.bincount(inv, yf, n) / area
    dx, dy = xf - xc[inv], yf - yc[inv]
    mxx = np.bincount(inv, dx * dx, n) / area
    myy = np.bincount(inv, dy * dy, n) / area
    mxy = np.bincount(inv, dx * dy, n) / area
    half_tr, det_term = 0.5 * (mxx + myy), np.sqrt(0.25 * (mxx - myy) ** 2 + mxy ** 2)
    l1, l2 = half_tr + det_term, np.maximum(half_tr - det_term, 0.0)
    major, minor = 4.0 * np.sqrt(l1), 4.0 * np.sqrt(l2)
    ecc = np.where(l1 > 0, np.sqrt(1.0 - l2 / np.where(l1 > 0, l1, 1.0)), 0.0)
    orient = 0.5 * np.arctan2(2.0 * mxy, mxx - myy)
    # bounding boxes: unbuffered min / max per label (no sort of the pixels)
    big = np.iinfo(np.int64).max
    x0, y0 = np.full(n, big, np.int64), np.full(n, big, np.int64)
    x1, y1 = np.full(n, -1, np.int64), np.full(n, -1, np.int64)
    np.minimum.at(x0, inv, x)
    np.minimum.at(y0, inv, y)
    np.maximum.at(x1, inv, x)
    np.maximum.at(y1, inv, y)
    x1 += 1
    y1 += 1
    border = (x0 == 0) | (y0 == 0) | (x1 == cols) | (y1 == rows)
    if gray is not None:
        mean_i = np.bincount(inv, gray.ravel()[fg].astype(np.float64), n) / area
    else:
        mean_i = np.full(n, np.nan)
    return pd.DataFrame({
        "label": ids.astype(np.int64), "area_px": area.astype(np.int64), "x_px": xc, "y_px": yc,
        "x0_px": x0.astype(np.int64), "y0_px": y0.astype(np.int64),
        "x1_px": x1.astype(np.int64), "y1_px": y1.astype(np.int64),
        "major_axis_px": major, "minor_axis_px": minor, "eccentricity": ecc,
        "orientation_rad": orient, "touches_border": border, "mean_intensity": mean_i})


# ----------------------------------------------------------------------------------------------
# object filter (§3.5.1)
# ----------------------------------------------------------------------------------------------
def _ransac_line(x: np.ndarray, y: np.ndarray, *, tol: float, n_trials: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Robust line ``y = a + b x``: all 2-point hypotheses at once, best consensus, LSQ refit.

    Returns (coef [a, b], inlier mask).
    """
    n = x.size
    i = rng.integers(0, n, n_trials)
    j = rng.integers(0, n, n_trials)
    ok = np.abs(x[i] - x[j]) > 1e-9
    i, j = i[ok], j[ok]
    if i.size == 0:  # all x equal: a constant model
        a = np.median(y)
        return np.array([a, 0.0]), np.abs(y - a) <= tol
    b = (y[j] - y[i]) / (x[j] - x[i])
    a = y[i] - b * x[i]
    resid = np.abs(y[None, :] - a[:, None] - b[:, None] * x[None, :])
    inl = resid <= tol
    count = inl.sum(axis=1)
    # ties broken by the smaller summed inlier residual (MSAC-like)
    cost = np.where(inl, resid, tol).sum(axis=1)
    best = np.lexsort((cost, -count))[0]
    mask = inl[best]
    for _ in range(2):  # least-squares refit on the consensus set, then re-classify
        if mask.sum() >= 2 and np.ptp(x[mask]) > 1e-9:
            coef_b, coef_a = np.polyfit(x[mask], y[mask], 1)
        else:
            coef_a, coef_b = a[best], b[best]
        mask = np.abs(y - coef_a - coef_b * x) <= tol
    return np.array([coef_a, coef_b]), mask


def filter_objects(props: pd.DataFrame, *, z_max: float = 3.0, z_side: str = "upper",
                   ransac: bool = True, ransac_tol: float = 0.35, ransac_trials: int = 200,
                   max_elongation: float = 4.0, drop_border: bool = True,
                   max_area_px: float | None = None, min_objects: int = 5,
                   seed: int | np.random.Generator = 0
                   ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Separate the cavity population from the foil surface, reflections and other outliers.

    The paper (§3.5.1) filters SAM's objects by the standard score and RANSAC on their pixel
    extent. Here, each object is tested by (all reasons found are reported, joined by ``+``):

    * ``border``: touches the image border (foil surface, truncated objects), if ``drop_border``;
    * ``elongated``: ``major_axis_px / minor_axis_px > max_elongation`` (reflection streaks);
    * ``area``: ``area_px > max_area_px`` (optional absolute bound);
    * ``zscore``: robust standard score of ``log(area_px)``, ``z = (v - median) / (1.4826 MAD)``
      over the objects not flagged above, beyond ``z_max`` (``z_side="upper"``: only too large,
      since small cavities are real, e.g. near inception; ``"both"``: either side). A robust score
      is used because with n objects a plain z-score can never exceed ``(n - 1) / sqrt(n)``
      (2.85 for n = 10), so one huge foil region would mask itself;
    * ``ransac``: the bulk follows a size-shape law ``log(area) = a + b log(major_axis)``
      (``b ~ 2`` for compact bubbles); a RANSAC line fit (2-point hypotheses, consensus within
      ``ransac_tol`` [log units], least-squares refit) flags objects off that law (ragged,
      ring-like or streak-like objects of any size).

    The z-score and RANSAC steps need at least ``min_objects`` candidates; below that they are
    skipped (logged).

    Parameters
    ----------
    props : DataFrame
        Output of :func:`regionprops_table` (needs ``area_px``, ``major_axis_px``,
        ``minor_axis_px``; ``touches_border`` for the border test).
    z_max : float
        Robust z-score limit [-].
    z_side : {"upper", "both"}
        Which tail of the size distribution is an outlier.
    ransac : bool
        Apply the RANSAC size-shape test.
    ransac_tol : float
        Inlier band of the RANSAC fit [natural-log units of area]; 0.35 ~ a factor 1.4.
    ransac_trials : int
        Number of 2-point hypotheses.
    max_elongation : float
        Largest accepted axis ratio [-].
    drop_border : bool
        Remove objects touching the image border.
    max_area_px : float, optional
        Absolute upper bound on the area [px].
    min_objects : int
        Minimum number of candidates for the statistical tests.
    seed : int or numpy.random.Generator
        Randomness of RANSAC.

    Returns
    -------
    kept : DataFrame
        Rows of ``props`` that pass, plus ``z_log_area`` and ``ransac_resid`` columns.
    removed : DataFrame
        Rows removed, same columns plus ``reason``.
    """
    if not isinstance(props, pd.DataFrame):
        raise InputError("`props` must be the DataFrame of regionprops_table")
    need = ["area_px", "major_axis_px", "minor_axis_px"] + (["touches_border"] if drop_border
                                                            else [])
    missing = [c for c in need if c not in props.columns]
    if missing:
        raise InputError(f"`props` lacks column(s) {missing}; build it with "
                         f"cavilib.segment.regionprops_table")
    if z_side not in ("upper", "both"):
        raise ParamsError(f"`z_side`={z_side!r}; use 'upper' or 'both'")
    if not z_max > 0 or not ransac_tol > 0 or not max_elongation >= 1:
        raise ParamsError(f"need z_max > 0, ransac_tol > 0, max_elongation >= 1; got "
                          f"{z_max}, {ransac_tol}, {max_elongation}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = len(props)
    area = props["area_px"].to_numpy(np.float64)
    major = props["major_axis_px"].to_numpy(np.float64)
    minor = props["minor_axis_px"].to_numpy(np.float64)
    flags: dict[str, np.ndarray] = {}
    flags["border"] = (props["touches_border"].to_numpy(bool) if drop_border
                       else np.zeros(n, bool))
    elong = major / np.maximum(minor, 1e-9)
    flags["elongated"] = elong > max_elongation
    flags["area"] = area > max_area_px if max_area_px is not None else np.zeros(n, bool)
    cand = ~(flags["border"] | flags["elongated"] | flags["area"])
    log_a = np.log(np.maximum(area, 1.0))
    log_m = np.log(np.maximum(major, 1.0))
    z = np.full(n, np.nan)
    resid = np.full(n, np.nan)
    flags["zscore"] = np.zeros(n, bool)
    flags["ransac"] = np.zeros(n, bool)
    if cand.sum() >= min_objects:
        med = np.median(log_a[cand])
        s = _MAD_TO_SIGMA * np.median(np.abs(log_a[cand] - med))
        s = max(s, 0.05)  # floor: a population of near-identical sizes (~5 % spread)
        z = (log_a - med) / s
        flags["zscore"] = cand & ((z > z_max) if z_side == "upper" else (np.abs(z) > z_max))
        cand2 = cand & ~flags["zscore"]
        if ransac and cand2.sum() >= min_objects:
            coef, _ = _ransac_line(log_m[cand2], log_a[cand2], tol=ransac_tol,
                                   n_trials=int(ransac_trials), rng=rng)
            resid = log_a - coef[0] - coef[1] * log_m
            flags["ransac"] = cand2 & (np.abs(resid) > ransac_tol)
    else:
        log.info("filter_objects: %d candidates < min_objects=%d; z-score/RANSAC skipped",
                 int(cand.sum()), min_objects)
    reason = np.full(n, "", dtype=object)
    for name, f in flags.items():
        reason = np.where(f, np.where(reason == "", name, reason + "+" + name), reason)
    removed_mask = reason != ""
    out = props.copy()
    out["z_log_area"] = z
    out["ransac_resid"] = resid
    kept = out.loc[~removed_mask].reset_index(drop=True)
    removed = out.loc[removed_mask].assign(reason=reason[removed_mask].astype(str))
    if len(removed) and log.isEnabledFor(logging.INFO):     # (value_counts costs ~1 ms)
        log.info("filter_objects removed %d of %d objects: %s", len(removed), n,
                 removed["reason"].value_counts().to_dict())
    return kept, removed.reset_index(drop=True)


def relabel(labels: np.ndarray, keep_labels, *, renumber: bool = True) -> np.ndarray:
    """Keep only some labels of a label image.

    Parameters
    ----------
    labels : ndarray of int, shape (rows, cols)
        Label image, 0 = background.
    keep_labels : array_like of int
        Labels to keep (e.g. ``kept["label"]`` from :func:`filter_objects`).
    renumber : bool
        Renumber the kept labels 1..k in increasing order of their old value; otherwise keep
        the old values.

    Returns
    -------
    out : ndarray of int32
        New label image (input unchanged).
    """
    lab = np.asarray(labels)
    if lab.ndim != 2 or not np.issubdtype(lab.dtype, np.integer) or (lab.size and lab.min() < 0):
        raise InputError("`labels` must be a 2-D non-negative integer label image")
    keep = np.unique(np.asarray(keep_labels, dtype=np.int64).ravel())
    keep = keep[keep > 0]
    ids, inv = np.unique(lab.ravel(), return_inverse=True)
    pos = np.searchsorted(keep, ids)
    present = (pos < keep.size) & (keep[np.minimum(pos, max(keep.size - 1, 0))] == ids) \
        if keep.size else np.zeros(ids.size, bool)
    present &= ids > 0
    if renumber:
        new_ids = np.where(present, np.cumsum(present), 0)
    else:
        new_ids = np.where(present, ids, 0)
    return new_ids.astype(np.int32)[inv].reshape(lab.shape)
