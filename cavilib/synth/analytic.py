"""An analytic chessboard image for detector tests and benchmarks: exact corners by design.

Unlike the twin's supersampled rendering (``synth.pattern``), the blurred checker here is
computed in closed form at every pixel centre, so the saddle of each inner corner sits exactly
at ``H @ corner`` whatever the pose: a truth for measuring corner detectors to 0.01 px.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.special import erf

__all__ = ["analytic_board"]


def analytic_board(H, *, size=(640, 480), inner_corners=(9, 6), square_mm: float = 5.0,
                   blur_px: float = 0.7, noise: float = 1.5,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """Chessboard seen through the plane homography ``H`` (board [mm] -> pixels), Gaussian blur.

    At each pixel centre the board coordinates (u, v) come from the inverse homography; the
    signed distances to the nearest grid lines are converted to pixels with the local gradients
    of u and v, and the blurred checker is g(u) g(v) with g = +-erf(d / (sqrt(2) blur)): zero
    exactly on the grid lines.

    Parameters
    ----------
    H : (3, 3) ndarray
        Board plane [mm] to image [px] homography; the first inner corner is the board origin.
    size : (width, height) [px]
    blur_px : float
        Standard deviation of the Gaussian blur [px].
    noise : float
        Standard deviation of additive Gaussian noise [grey levels].
    rng : numpy.random.Generator, optional
        Noise source (default: seed 0).

    Returns
    -------
    (height, width) uint8 image.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    w, h = size
    gx, gy = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    uv = cv2.perspectiveTransform(np.stack([gx, gy], -1).reshape(-1, 1, 2),
                                  np.linalg.inv(H)).reshape(h, w, 2)
    prod = np.ones((h, w))
    inside = np.ones((h, w), bool)
    for k, n_in in ((0, inner_corners[0]), (1, inner_corners[1])):  # the two board axes
        q = uv[..., k] / square_mm
        n = np.rint(q)
        d_px = (q - n) * square_mm / np.hypot(*np.gradient(uv[..., k]))
        prod *= np.where(n % 2 == 0, 1.0, -1.0) * erf(d_px / (np.sqrt(2) * blur_px))
        inside &= (q >= -1) & (q <= n_in)
    img = np.where(inside, 125.0 - 90.0 * prod, 215.0) + rng.normal(0, noise, (h, w))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
