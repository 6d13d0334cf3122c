"""Shared figure conventions: one function per figure kind, ``ax=None`` in, axes out."""
from __future__ import annotations


import os

import matplotlib.pyplot as plt

__all__ = ["new_axes", "CAMERA_COLOURS", "PAPER_GREY", "live_kernel"]

CAMERA_COLOURS = {"cam1": "tab:blue", "cam2": "tab:orange", "fast": "tab:green"}
PAPER_GREY = "0.35"


def new_axes(ax=None, *, figsize=(6.4, 4.2), nrows=1, ncols=1, **kw):
    """Return (fig, ax): the given axes' figure, or a new figure."""
    if ax is not None:
        return (ax.figure if not hasattr(ax, "__len__") else ax.flat[0].figure), ax
    fig, ax = plt.subplots(nrows, ncols, figsize=figsize, constrained_layout=True, **kw)
    return fig, ax


def _request_allows_stdin() -> bool:
    """Whether the kernel's current execute request allows stdin.

    Interactive front-ends (JupyterLab, Notebook 7, VS Code) send ``allow_stdin: true`` because
    a person can answer ``input()``; headless executors send ``false``: nbclient (hence
    papermill, ``cavilib run`` and tools/build_notebooks.py) sets ``allow_stdin = False`` and nbval
    executes every cell with ``allow_stdin=False``.
    """
    try:
        from IPython import get_ipython
        kernel = getattr(get_ipython(), "kernel", None)
        if kernel is None:
            return False
        parent = kernel.get_parent("shell") if hasattr(kernel, "get_parent") else {}
        content = (parent or {}).get("content", {})
        if "allow_stdin" in content:
            return bool(content["allow_stdin"])
        return bool(getattr(kernel, "_allow_stdin", False))
    except Exception:  # noqa: BLE001 - any doubt means: no widgets
        return False


def live_kernel() -> bool:
    """True when a person is at the notebook, so interactive widgets should be built.

    Rule: ``CAVILIB_WIDGETS=1`` / ``0`` in the environment forces the answer. Otherwise the code
    must run in an IPython ZMQ kernel with ipywidgets installed **and** the current cell must
    have been sent by a front end that allows stdin. Interactive front ends (JupyterLab,
    Notebook 7, VS Code) send ``allow_stdin: true``; headless executors (nbclient, hence
    papermill, ``cavilib run`` and tools/build_notebooks.py, and nbval) always send ``false``,
    whatever process started them, so batch runs draw the static figure instead.
    """
    env = os.environ.get("CAVILIB_WIDGETS")
    if env is not None:
        return env.strip().lower() not in ("0", "false", "no", "")
    try:
        from IPython import get_ipython
        ip = get_ipython()
        if ip is None or type(ip).__name__ != "ZMQInteractiveShell":
            return False
        import ipywidgets  # noqa: F401
    except ImportError:
        return False
    return _request_allows_stdin()
