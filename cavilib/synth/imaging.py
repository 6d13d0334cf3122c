"""Image formation shared by every part of the twin: per-pixel rays and the sensor.

Rendering is by inverse mapping: each (supersampled) pixel's ray is traced once through the lens
(undistortion), the window (Snell's law at both surfaces, with the bulge) into the water, and kept
in a ray table. A scene (a board, the foil, bubbles) is then only ray-surface intersections, so a
video costs one table per camera and window state, not one trace per frame.
"""
from __future__ import annotations

from dataclasses import dataclass
import cv2
import numpy as np

from ..optics import Camera, Window, pixel_rays, trace_to_water

__all__ = ["RayTable", "ray_table", "sensor_image", "block_mean", "expose_pixels", "lighting_field",
           "intersect_plane"]


@dataclass(frozen=True)
class RayTable:
    """Water-side rays of every supersampled pixel of a camera.

    ``origin`` and ``direction`` have shape (rows * ss, cols * ss, 3), float32 [mm] / [-].
    """

    origin: np.ndarray
    direction: np.ndarray
    ss: int
    image_size: tuple


def _key(camera: Camera, window: Window | None, ss: int):
    return (camera.K.tobytes(), camera.dist.tobytes(), camera.R.tobytes(), camera.T.tobytes(),
            camera.image_size, repr(window), ss)


_CACHE: dict = {}


def ray_table(camera: Camera, window: Window | None, *, ss: int = 2) -> RayTable:
    """Trace the rays of all ``ss x ss`` sub-pixel samples of ``camera`` into the water.

    Sub-pixel sample centres are at (i + (k + 0.5) / ss - 0.5) for pixel i, so a box average over
    each ss x ss block is the pixel's integral. Cached per camera, window and ss.
    """
    key = _key(camera, window, ss)
    if key in _CACHE:
        return _CACHE[key]
    w, h = camera.image_size
    xs = (np.arange(w * ss) + 0.5) / ss - 0.5
    ys = (np.arange(h * ss) + 0.5) / ss - 0.5
    gx, gy = np.meshgrid(xs, ys)
    px = np.stack([gx.ravel(), gy.ravel()], axis=1)
    o, d = pixel_rays(px, camera)
    p, dw = trace_to_water(o, d, window)
    table = RayTable(p.reshape(h * ss, w * ss, 3).astype(np.float32),
                     dw.reshape(h * ss, w * ss, 3).astype(np.float32), ss, (w, h))
    if len(_CACHE) > 8:  # tables are large; keep the few in use
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = table
    return table


def intersect_plane(table: RayTable, point_mm, normal) -> tuple[np.ndarray, np.ndarray]:
    """Intersect every ray of ``table`` with a plane; returns hit points (float32) and ray lengths."""
    n = np.asarray(normal, np.float32)
    p0 = np.asarray(point_mm, np.float32)
    denom = table.direction @ n
    s = ((p0 - table.origin) @ n) / np.where(np.abs(denom) < 1e-9, 1e-9, denom)
    return table.origin + s[..., None] * table.direction, s


def lighting_field(image_size, *, rng: np.random.Generator, strength: float = 0.25):
    """A smooth, uneven illumination field (vignetting plus a tilted strobe lobe), mean ~1."""
    w, h = image_size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    u = (xx - w / 2) / (w / 2)
    v = (yy - h / 2) / (h / 2)
    cx, cy = rng.uniform(-0.4, 0.4, 2)
    lobe = np.exp(-((u - cx) ** 2 + (v - cy) ** 2) / 1.2)
    vignette = 1.0 - 0.18 * (u ** 2 + v ** 2)
    field = vignette * (1 - strength + strength * lobe / lobe.mean())
    return (field / field.mean()).astype(np.float32)


def block_mean(radiance: np.ndarray, ss: int) -> np.ndarray:
    """Pixel integration: the mean of each ``ss`` x ``ss`` block of a supersampled radiance,
    as float32 ((rows // ss, cols // ss)).

    Summed in float32 as ``ss`` strided column slices, then ``ss`` strided row slices (a fixed
    order per block, so a box integrated alone gives exactly the whole image's pixels), ~7x
    faster than a reshaped numpy mean.
    """
    img = np.asarray(radiance, np.float32)
    if ss == 1:
        return img
    h, w = img.shape[0] // ss, img.shape[1] // ss
    img = img[:h * ss, :w * ss]
    cols = img[:, 0::ss].copy()
    for k in range(1, ss):
        cols += img[:, k::ss]
    out = cols[0::ss].copy()
    for k in range(1, ss):
        out += cols[k::ss]
    out *= np.float32(1.0 / (ss * ss))
    return out


def sensor_image(radiance: np.ndarray, ss: int, *, rng: np.random.Generator,
                 lighting: np.ndarray | None = None, blur_px: float = 0.6,
                 full_well_e: float = 8000.0, read_noise_e: float = 12.0,
                 exposure: float = 0.85, bit_depth: int = 8) -> np.ndarray:
    """Turn supersampled scene radiance in [0, 1] into a noisy sensor image.

    Box-average each ss x ss block (pixel integration, :func:`block_mean`), then
    :func:`expose_pixels`: blur (optics and motion), lighting, shot and read noise, quantise.

    Returns
    -------
    (rows, cols) uint8 or uint16 image.
    """
    return expose_pixels(block_mean(radiance, ss), rng=rng, lighting=lighting, blur_px=blur_px,
                         full_well_e=full_well_e, read_noise_e=read_noise_e, exposure=exposure,
                         bit_depth=bit_depth)


def expose_pixels(img: np.ndarray, *, rng: np.random.Generator,
                  lighting: np.ndarray | None = None, blur_px: float = 0.6,
                  full_well_e: float = 8000.0, read_noise_e: float = 12.0,
                  exposure: float = 0.85, bit_depth: int = 8) -> np.ndarray:
    """The sensor's response to a pixel-integrated radiance ``img`` in [0, 1] (float32).

    Blur by ``blur_px`` [px], multiply by the ``lighting`` field, convert to electrons
    (``exposure * full_well_e`` at radiance 1 [e-]), add shot and read noise, quantise to
    ``bit_depth`` bits. The shot noise (Poisson, mean = variance = the electron count) and the
    read noise (``read_noise_e`` [e-] rms) are drawn together as one float32 Gaussian of variance
    ``electrons + read_noise_e**2``: at the counts of a lit pixel (hundreds to thousands of
    electrons, one grey level is ``full_well_e / 255`` = 31 e-) the Poisson law is that Gaussian
    to well below a grey level, and the draw (one float32 standard normal per pixel from
    ``rng``) is 6x cheaper. The arithmetic is float32 in OpenCV, in place, rounded half to even
    and saturated like ``np.clip(np.round(x), 0, top)``.

    Returns
    -------
    (rows, cols) uint8 or uint16 image.
    """
    img = np.asarray(img, np.float32)
    if blur_px > 0:
        e = cv2.GaussianBlur(img, (0, 0), blur_px)
    else:
        e = img.copy()
    if lighting is not None:
        cv2.multiply(e, np.asarray(lighting, np.float32), dst=e,
                     scale=float(exposure) * float(full_well_e))
    else:
        cv2.multiply(e, float(exposure) * float(full_well_e), dst=e)
    np.maximum(e, np.float32(0.0), out=e)
    sigma = cv2.add(e, float(read_noise_e) ** 2)
    cv2.sqrt(sigma, dst=sigma)
    cv2.multiply(sigma, rng.standard_normal(e.shape, dtype=np.float32), dst=sigma)
    cv2.add(e, sigma, dst=e)
    top = 2 ** bit_depth - 1
    cv2.multiply(e, top / float(full_well_e), dst=e)
    if bit_depth <= 8:
        np.maximum(e, np.float32(0.0), out=e)        # then |x| = x: saturating uint8 cast
        return cv2.convertScaleAbs(e)
    return np.clip(np.round(e), 0, top).astype(np.uint16)
