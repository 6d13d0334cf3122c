"""cavilib: measure travelling-bubble cavitation on a hydrofoil from high-speed stereo video.

A thin, tested helper package behind the six notebooks in ``notebooks/``. Modules own one concern
each (see ``ARCHITECTURE`` in the README); notebooks hold narrative and figure calls only.
"""
from .errors import (CavilibError, ChainError, InputError, ModelError, ParamsError,
                     PhysicsError)

__version__ = "0.1.0"

__all__ = ["CavilibError", "ChainError", "InputError", "ModelError", "ParamsError",
           "PhysicsError", "__version__"]
