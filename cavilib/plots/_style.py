"""Shared figure conventions: one function per figure kind, ``ax=None`` in, axes out."""
from __future__ import annotations


import os

import matplotlib.pyplot as plt

__all__ = ["new_axes", "CAMERA_COLOURS", "PAPER_GREY", "live_kernel", "robust_range", "mark_clipped"]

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


def robust_range(values, *, k: float = 3.0, pad: float = 0.05):
    """(lo, hi, n_above) of finite ``values`` for an axis that follows the bulk of the data:
    from the minimum to the largest value within Tukey's far-out fence (upper quartile +
    ``k`` interquartile ranges), padded by ``pad`` of the span; ``n_above`` values (the
    far-out ones) lie beyond ``hi``.

    Such values are shown by :func:`mark_clipped` (and histograms count them in their last
    bin), never allowed to squash the rest.
    """
    import numpy as np
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0, 0
    lo = float(v.min())
    q25, q75 = np.percentile(v, [25, 75])
    inside = v[v <= q75 + k * (q75 - q25)]
    hi = float(inside.max()) if inside.size and v.size >= 10 else float(v.max())
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    lo_p = lo - pad * span if lo < 0 else max(0.0, lo - pad * span)
    hi_p = hi + pad * span
    return lo_p, hi_p, int((v > hi_p).sum())


def mark_clipped(ax, n: int, *, axis: str = "y", what: str = "points", max_value=None,
                 unit: str = ""):
    """Say on the axes that ``n`` values lie beyond the drawn range (an arrow at the edge and
    a count, with the largest value)."""
    if n <= 0:
        return None
    top = f" (max {max_value:.3g}{(' ' + unit) if unit else ''})" if max_value is not None else ""
    what = what[:-1] if n == 1 and what.endswith("s") else what
    text = f"{n} {what} beyond{top} →" if axis == "x" else f"↑ {n} {what} beyond{top}"
    box = dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85)
    return ax.text(0.98, 0.97, text, transform=ax.transAxes, ha="right", va="top", fontsize=7,
                   color="tab:red", bbox=box, zorder=10)
