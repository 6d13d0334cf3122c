"""Shared figure conventions: one function per figure kind, ``ax=None`` in, axes out."""
from __future__ import annotations


import matplotlib.pyplot as plt

__all__ = ["new_axes", "CAMERA_COLOURS", "PAPER_GREY"]

CAMERA_COLOURS = {"cam1": "tab:blue", "cam2": "tab:orange", "fast": "tab:green"}
PAPER_GREY = "0.35"


def new_axes(ax=None, *, figsize=(6.4, 4.2), nrows=1, ncols=1, **kw):
    """Return (fig, ax): the given axes' figure, or a new figure."""
    if ax is not None:
        return (ax.figure if not hasattr(ax, "__len__") else ax.flat[0].figure), ax
    fig, ax = plt.subplots(nrows, ncols, figsize=figsize, constrained_layout=True, **kw)
    return fig, ax
