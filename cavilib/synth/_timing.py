"""Time spent in the twin (rendering, parts), for benchmarks/bench_chain.py's split of each
notebook into twin time and analysis time.

Functions decorated with :func:`twin_time` add their wall time (outermost call only, so nested
twin calls count once) to a per-process total. When the environment variable
``CAVILIB_TWIN_TIMES`` names a file, each process appends one JSON line ``{"pid", "twin_s"}``
to it at exit (kernels of the chain and their worker processes inherit the variable).
Without it the decorator only reads a clock twice per call.
"""
from __future__ import annotations

import atexit
import functools
import json
import os
import time

__all__ = ["twin_time", "twin_seconds"]

_STATE = {"depth": 0, "total": 0.0}


def twin_seconds() -> float:
    """Wall time spent in the twin by this process so far [s]."""
    return _STATE["total"]


def twin_time(func):
    """Decorator: count ``func``'s wall time as twin time (outermost twin call only)."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        if _STATE["depth"]:
            return func(*args, **kwargs)
        _STATE["depth"] = 1
        t0 = time.perf_counter()
        try:
            return func(*args, **kwargs)
        finally:
            _STATE["total"] += time.perf_counter() - t0
            _STATE["depth"] = 0
    return wrapper


def _write():
    path = os.environ.get("CAVILIB_TWIN_TIMES")
    if path and _STATE["total"] > 0:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"pid": os.getpid(), "twin_s": _STATE["total"]}) + "\n")


atexit.register(_write)
