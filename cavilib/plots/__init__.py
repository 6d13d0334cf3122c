"""Figures: one function per figure kind; each takes ``ax=None`` and returns the axes.

The private modules hold the figures of one notebook each and are re-exported here.
"""
from ._style import CAMERA_COLOURS, live_kernel, new_axes  # noqa: F401
from ._calibration import *  # noqa: F401,F403
from ._dewarp import *  # noqa: F401,F403
from ._bubbles import *  # noqa: F401,F403
from ._foil import *  # noqa: F401,F403
from ._rp import *  # noqa: F401,F403
from ._cavities import *  # noqa: F401,F403
from ._single_cam import *  # noqa: F401,F403
