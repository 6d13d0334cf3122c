"""Figures: one function per figure kind; each takes ``ax=None`` and returns the axes.

The private modules hold the figures of one notebook each and are re-exported here.
"""
from ._style import CAMERA_COLOURS, new_axes  # noqa: F401
from ._calibration import *  # noqa: F401,F403
