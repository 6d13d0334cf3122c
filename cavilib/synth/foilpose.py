"""The twin's true foil pose: the nominal NACA section displaced by support strain (§3.4).

One draw per condition (the load differs with the cavitation number), shared by every part of the
twin that shows the foil (laser dots, bubbles), so they all see the same surface.
"""
from __future__ import annotations

import numpy as np

from ..foil import FoilPose

__all__ = ["true_foil_pose", "foil_hits"]


def true_foil_pose(params) -> FoilPose:
    """Support-strain pose of the foil for a condition: a sub-millimetre offset and a small
    rotation, scaled by ``twin.laser.pose_offset_mm`` and ``twin.laser.pose_angle_deg``.

    The spanwise offset is drawn too but cannot be observed on an extruded section (the stages fit
    5 degrees of freedom), which is what a real support strain would look like.
    """
    tl = params.twin.laser
    rng = np.random.default_rng([params.seed, 0xF011])
    offset = tl.pose_offset_mm * rng.uniform(-1.0, 1.0, 3)
    angles = tl.pose_angle_deg * rng.uniform(-1.0, 1.0, 3)
    return FoilPose(offset_mm=offset, angles_deg=angles)


def foil_hits(origin, direction, pose: FoilPose, *, t: float = 0.15, chord_mm: float = 200.0,
              iterations: int = 40):
    """Intersect water-side rays with the foil's suction (upper) surface.

    Vectorised bisection on the ray parameter between the plane of the section's maximum
    thickness and the chord plane (in the foil body frame), where the height above the surface
    changes sign; 40 halvings resolve the hit to ~1e-9 of the bracket.

    Parameters
    ----------
    origin, direction : (..., 3) ndarray
        Ray points [mm] and unit directions in the world (e.g. a ``RayTable``'s arrays).
    pose : FoilPose
        True pose of the foil (body -> world).

    Returns
    -------
    hit_mm : (..., 3) float32
        Intersection points in the world [mm] (NaN where the ray misses the foil).
    x_c : (...,) float32
        Chordwise coordinate of the hit (NaN on a miss).
    cos_incidence : (...,) float32
        Cosine between the ray and the surface normal (for shading).
    """
    from ..foil import naca_half_thickness
    shape = np.shape(origin)[:-1]
    o = np.asarray(origin, float).reshape(-1, 3)
    d = np.asarray(direction, float).reshape(-1, 3)
    R = pose.matrix
    ob = (o - pose.offset_mm) @ R          # body frame
    db = d @ R
    zmax = 0.5 * t * chord_mm * 1.0
    dz = np.where(np.abs(db[:, 2]) < 1e-12, -1e-12, db[:, 2])
    s_top = (zmax - ob[:, 2]) / dz
    s_bot = (0.0 - ob[:, 2]) / dz

    def height(s):
        q = ob + s[:, None] * db
        xc = np.clip(q[:, 0] / chord_mm, 0.0, 1.0)
        return q[:, 2] - chord_mm * naca_half_thickness(xc, t), q

    lo, hi = s_top.copy(), s_bot.copy()
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        g, _ = height(mid)
        above = g > 0
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    s = 0.5 * (lo + hi)
    _, q = height(s)
    xb = q[:, 0] / chord_mm
    miss = (xb < 0.0) | (xb > 1.0) | (db[:, 2] >= 0)
    # surface normal in the body frame from the thickness slope (finite difference)
    h = 1e-5
    xcl = np.clip(xb, h, 1 - h)
    slope = (naca_half_thickness(xcl + h, t) - naca_half_thickness(xcl - h, t)) / (2 * h)
    nb = np.stack([-slope, np.zeros_like(slope), np.ones_like(slope)], axis=1)
    nb /= np.linalg.norm(nb, axis=1, keepdims=True)
    cos_inc = np.abs(np.sum(nb * db, axis=1))
    hit = q @ R.T + pose.offset_mm
    hit[miss] = np.nan
    xb = np.where(miss, np.nan, xb)
    cos_inc = np.where(miss, np.nan, cos_inc)
    return (hit.reshape(shape + (3,)).astype(np.float32), xb.reshape(shape).astype(np.float32),
            cos_inc.reshape(shape).astype(np.float32))
