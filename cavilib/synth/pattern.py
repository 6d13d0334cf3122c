"""Calibration-pattern images of the twin (paper §3.2): a chessboard moving through the volume.

The board is rendered through the true optics by inverse mapping (see ``imaging``): every
supersampled pixel's water-side ray is intersected with the board plane, and the checker value at
the hit point is box-averaged into the pixel (anti-aliasing), then blurred, unevenly lit and
noised. The true corner pixels are the exact forward projections through the window.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..optics import Camera, Window, project_through_window
from .imaging import intersect_plane, lighting_field, ray_table, sensor_image

__all__ = ["BoardPose", "board_corners_mm", "sample_board_poses", "render_board",
           "true_corner_pixels", "pose_to_world"]


@dataclass(frozen=True)
class BoardPose:
    """Pose of the board: world point of its first inner corner [mm] and its rotation (columns =
    board x, board y, board normal in world)."""

    origin_mm: np.ndarray
    R: np.ndarray

    def to_dict(self):
        return {"origin_mm": np.asarray(self.origin_mm).tolist(), "R": np.asarray(self.R).tolist()}


def board_corners_mm(inner_corners=(9, 6), square_mm: float = 5.0) -> np.ndarray:
    """Inner corners in the board frame, OpenCV's row-major order (x fastest) [mm], shape (N, 3)."""
    nx, ny = inner_corners
    gx, gy = np.meshgrid(np.arange(nx) * square_mm, np.arange(ny) * square_mm)
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(nx * ny)], axis=1)


def pose_to_world(pose: BoardPose, pts_board: np.ndarray) -> np.ndarray:
    """Board-frame points [mm] to world [mm]."""
    return pts_board @ np.asarray(pose.R).T + np.asarray(pose.origin_mm)


def _rot(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def sample_board_poses(n: int, cameras: list[Camera], window: Window | None, *,
                       rng: np.random.Generator, inner_corners=(9, 6), square_mm: float = 5.0,
                       volume_mm=((20.0, 150.0), (-35.0, 35.0), (-5.0, 25.0)),
                       max_tilt_deg: float = 38.0, margin_px: float = 12.0) -> list[BoardPose]:
    """Poses along a smooth random motion of the board through the measurement volume.

    The motion is a sum of low-frequency sinusoids in position and in three rotation angles (tilt
    up to ``max_tilt_deg``, as a hand moving a board does); ``n`` instants are sampled at random
    from it (§3.2: images "randomly sampled from a video showing the pattern in motion"). Instants
    where the board leaves any camera's field (``margin_px``) are passed over.
    """
    lo = np.array([v[0] for v in volume_mm])
    hi = np.array([v[1] for v in volume_mm])
    freqs = rng.uniform(0.5, 2.5, (6, 3))
    phases = rng.uniform(0, 2 * np.pi, (6, 3))
    amps = rng.dirichlet(np.ones(3), 6)
    nx, ny = inner_corners
    centre_board = np.array([(nx - 1) * square_mm / 2, (ny - 1) * square_mm / 2, 0.0])
    corners = board_corners_mm(inner_corners, square_mm)
    poses: list[BoardPose] = []
    tries = 0
    while len(poses) < n and tries < 50 * n:
        tries += 1
        t = rng.uniform(0, 10.0)
        wave = (amps * np.sin(2 * np.pi * freqs * t / 10.0 * 3 + phases)).sum(axis=1)  # in [-1,1]
        pos = lo + (hi - lo) * (0.5 + 0.5 * wave[:3])
        ang = np.deg2rad(max_tilt_deg) * wave[3:5]
        rz = np.deg2rad(25.0) * wave[5]
        R = _rot(ang[0], ang[1], rz)
        if R[2, 2] < 0:
            R = R @ np.diag([1, -1, -1])
        origin = pos - R @ centre_board
        pose = BoardPose(origin, R)
        pw = pose_to_world(pose, corners)
        ok = True
        for cam in cameras:
            if window is not None and np.any(pw[:, 2] >= window.z_water_mm - 1):
                ok = False
                break
            px = project_through_window(pw, cam, window)
            w, h = cam.image_size
            if (px[:, 0].min() < margin_px or px[:, 1].min() < margin_px
                    or px[:, 0].max() > w - margin_px or px[:, 1].max() > h - margin_px):
                ok = False
                break
        if ok:
            poses.append(pose)
    if len(poses) < n:
        raise RuntimeError("could not place the board in every camera's view; check the rig")
    return poses


def true_corner_pixels(pose: BoardPose, camera: Camera, window: Window | None, *,
                       inner_corners=(9, 6), square_mm: float = 5.0) -> np.ndarray:
    """Exact pixel positions (x, y) of the inner corners through the true optics."""
    return project_through_window(pose_to_world(pose, board_corners_mm(inner_corners, square_mm)),
                                  camera, window)


def render_board(pose: BoardPose, camera: Camera, window: Window | None, *,
                 rng: np.random.Generator, inner_corners=(9, 6), square_mm: float = 5.0,
                 ss: int = 3, white: float = 0.92, black: float = 0.08,
                 background: float = 0.30, blur_px: float = 0.7, lighting_strength: float = 0.3,
                 noise: dict | None = None) -> np.ndarray:
    """Render one image of the chessboard at ``pose`` in ``camera`` through ``window``.

    Returns
    -------
    (rows, cols) uint8 image.
    """
    table = ray_table(camera, window, ss=ss)
    R = np.asarray(pose.R, np.float32)
    hit, s = intersect_plane(table, pose.origin_mm, R[:, 2])
    rel = hit - np.asarray(pose.origin_mm, np.float32)
    u = rel @ R[:, 0]
    v = rel @ R[:, 1]
    nx, ny = inner_corners
    iu = np.floor(u / square_mm).astype(np.int32)
    iv = np.floor(v / square_mm).astype(np.int32)
    on_squares = (iu >= -1) & (iu <= nx - 1) & (iv >= -1) & (iv <= ny - 1)
    on_board = ((u > -2.0 * square_mm) & (u < (nx + 1) * square_mm)
                & (v > -2.0 * square_mm) & (v < (ny + 1) * square_mm) & (s > 0))
    checker = np.where(((iu + iv) & 1) == 0, black, white)
    radiance = np.where(on_squares, checker, white)
    radiance = np.where(on_board, radiance, background).astype(np.float32)
    light = lighting_field(camera.image_size, rng=rng, strength=lighting_strength)
    return sensor_image(radiance, ss, rng=rng, lighting=light, blur_px=blur_px, **(noise or {}))
