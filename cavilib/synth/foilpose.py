"""The twin's true foil pose: the nominal NACA section displaced by support strain (§3.4).

One draw per condition (the load differs with the cavitation number), shared by every part of the
twin that shows the foil (laser dots, bubbles), so they all see the same surface.
"""
from __future__ import annotations

import numpy as np

from ..foil import FoilPose

__all__ = ["true_foil_pose"]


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
