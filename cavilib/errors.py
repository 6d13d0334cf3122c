"""The one family of errors cavilib raises for a user's mistake.

Every message names the file, the key or the argument at fault and says how to fix it.
"""


class CavilibError(Exception):
    """Base class of every error cavilib raises on purpose."""


class ParamsError(CavilibError, ValueError):
    """A params file is malformed: unknown key, wrong type, out-of-range value, missing file."""


class InputError(CavilibError, ValueError):
    """An input file or array is unusable: missing, corrupt, wrong size, board not found, ..."""


class ModelError(CavilibError):
    """A model file (e.g. an ONNX segmenter) is missing or does not have the expected interface."""


class ChainError(CavilibError):
    """A notebook of the chain failed, or an upstream result it needs is missing."""


class PhysicsError(CavilibError, ValueError):
    """A physical argument is out of its domain (R0 <= 0, negative density, ...)."""


class CalibrationError(CavilibError):
    """A calibration ran but its verdict is ``failed``: its numbers must not be used.

    The message gives the verdict's reasons and the fix (look at the pairs listed in
    ``01_summary.json``, retake or remove them, or set ``calibration.accept_poor: true``).
    """


class OutputError(CavilibError, OSError):
    """A result cannot be written: the output folder is read-only, under a regular file, or the
    disk is full."""


class StaleError(ChainError):
    """An upstream result was made from different params than the stage now reading it."""


class InterruptedRun(CavilibError):
    """``cavilib run`` was stopped by SIGINT or SIGTERM; ``exit_code`` is 128 + the signal."""

    def __init__(self, message: str, *, exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code
