"""The figure check: labelled axes with units, no text over the labels, legends that hide no
title, label or data, no placeholder panels.

:func:`check_figure` is what :meth:`cavilib.stages._common.Context.save` runs on every figure a
notebook saves; the problems are written to ``figures/figure_checks.json`` of the run (one entry
per figure, empty lists for the figures that pass) and logged. A *placeholder panel* (a panel
that says "no run" or "not drawn" instead of showing data, or an axes left empty) is fine in a
small ci run, whose compared conditions may not have run, but a defect in a paper-scale run
(:func:`is_paper_scale`).
"""
from __future__ import annotations

import re

import numpy as np

__all__ = ["figure_problems", "legend_covers_data", "legend_problems", "LEGEND_MAX_SHARE",
           "placeholder_panels", "check_figure",
           "is_paper_scale", "record_check", "check_summary", "CHECKS_FILE", "UNIT", "PLACEHOLDER"]

#: an axis label's unit: "[mm]", "[-]", "[mm²]"
UNIT = re.compile(r"\[[^\]]+\]")
NUMERIC = re.compile(r"^[\s−\-+0-9.,eE×^{}$\\mathdefault()%]*$")
#: text that stands in for a panel's data
PLACEHOLDER = re.compile(r"\bno run\b|\bnot drawn\b|\bno data\b", re.IGNORECASE)


def _is_colorbar(ax):
    return getattr(ax, "_colorbar", None) is not None or ax.get_label() == "<colorbar>"


def _numeric_ticks(labels):
    txt = [t.get_text() for t in labels if t.get_visible() and t.get_text()]
    return bool(txt) and all(NUMERIC.match(t) for t in txt)


def _bbox(artist, renderer):
    if artist is None or not artist.get_visible() or not artist.get_text():
        return None
    bb = artist.get_window_extent(renderer)
    return bb if bb.width > 0 and bb.height > 0 else None


def _overlap(a, b, tol=1.0):
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > tol) and (min(a.y1, b.y1) - max(a.y0, b.y0) > tol)


def figure_problems(fig) -> list[str]:
    """Missing axis labels or units, and text overlapping the axes' labels.

    Every visible, non-3-D axis whose tick labels are numbers must have a label with a unit in
    brackets (``"x/c [-]"``); colour bars likewise on their long axis. Titles, notes, tick labels
    and the labels of the other axes must not overlap an axis label, nor titles each other, and
    no text may run off the figure. Bounding boxes come from the figure's own renderer.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    list of str
        One line per problem (empty: the figure passes), sorted.
    """
    return _figure_problems(fig, _drawn(fig))


def _drawn(fig):
    """Draw the figure once and return its renderer (the extents every check reads)."""
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _figure_problems(fig, r) -> list[str]:
    problems = []
    labels, titles, ticks = [], [], []
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            titles += [(k, b) for b in (_bbox(t, r) for t in (ax.title, ax._left_title,
                                                              ax._right_title)) if b]
            continue
        is3d = hasattr(ax, "get_zlabel")
        axes_list = [("x", ax.xaxis), ("y", ax.yaxis)] + ([("z", ax.zaxis)] if is3d else [])
        for name, axis in axes_list:
            lab = axis.get_label()
            ticklabels = axis.get_ticklabels()
            if _is_colorbar(ax):
                # a colour bar's label is on its long axis
                if name == ("y" if ax.get_position().height > ax.get_position().width else "x") \
                        and not UNIT.search(lab.get_text()):
                    problems.append(f"axes {k} colour bar: label {lab.get_text()!r} without unit")
                continue
            if _numeric_ticks(ticklabels):
                if not lab.get_text():
                    problems.append(f"axes {k}: {name} axis has numbers but no label")
                elif not UNIT.search(lab.get_text()):
                    problems.append(f"axes {k}: {name} label {lab.get_text()!r} has no [unit]")
            b = _bbox(lab, r)
            if b is not None and not is3d:
                labels.append((k, name, b))
            if not is3d:
                ab = ax.get_window_extent(r)
                for bb in (_bbox(t, r) for t in ticklabels):
                    # labels of ticks outside the view are not drawn
                    c = 0.5 * (bb.x0 + bb.x1) if name == "x" else 0.5 * (bb.y0 + bb.y1) \
                        if bb else None
                    lo, hi = (ab.x0, ab.x1) if name == "x" else (ab.y0, ab.y1)
                    if bb and lo - 1 <= c <= hi + 1:
                        ticks.append((k, bb))
        titles += [(k, b) for b in (_bbox(t, r) for t in (ax.title, ax._left_title,
                                                          ax._right_title)) if b]
        if not hasattr(ax, "get_zlabel"):   # free text (notes, annotations) counts as a title
            titles += [(k, b) for b in (_bbox(t, r) for t in ax.texts) if b]
    titles += [(-2, b) for b in (_bbox(t, r) for t in fig.texts
                                 if t is not fig._suptitle and t is not fig._supxlabel) if b]
    sup = _bbox(fig._suptitle, r) if fig._suptitle is not None else None
    if sup is not None:
        titles.append((-1, sup))
    for k, name, b in labels:
        for j, t in titles:
            if _overlap(b, t):
                problems.append(f"title of axes {j} overlaps the {name} label of axes {k}")
        for j, t in ticks:
            if j != k and _overlap(b, t):
                problems.append(f"tick labels of axes {j} overlap the {name} label of axes {k}")
        for j, name2, b2 in labels:
            if (j, name2) != (k, name) and _overlap(b, b2):
                problems.append(f"{name2} label of axes {j} overlaps the {name} label of axes {k}")
    fb = fig.bbox
    for k, t in titles + [(k, b) for k, _, b in labels]:
        if t.x0 < fb.x0 - 1 or t.x1 > fb.x1 + 1 or t.y0 < fb.y0 - 1 or t.y1 > fb.y1 + 1:
            problems.append(f"text of axes {k} runs off the figure")
    for i, (k, t) in enumerate(titles):
        for j, t2 in titles[i + 1:]:
            if _overlap(t, t2):
                problems.append(f"titles/notes of axes {k} and {j} overlap")
    for k, t in titles:
        for j, bb in ticks:
            if _overlap(t, bb):
                problems.append(f"title of axes {k} overlaps tick labels of axes {j}")
    return sorted(set(problems))


#: largest share of an axes' data points a legend may cover [-]
LEGEND_MAX_SHARE = 0.02


def _legends(fig):
    """(axes index or -1 for a figure legend, legend, axes whose data it may cover) of every
    visible 2-D legend."""
    out = []
    for k, ax in enumerate(fig.axes):
        leg = ax.get_legend()
        if leg is not None and leg.get_visible() and not hasattr(ax, "get_zlabel"):
            out.append((k, leg, [ax]))
    flat = [ax for ax in fig.axes if not hasattr(ax, "get_zlabel")]
    out += [(-1, leg, flat) for leg in fig.legends if leg.get_visible()]
    return out


def _data_points(ax) -> np.ndarray:
    """(M, 2) display coordinates of the data an axes draws: line vertices (with a marker or a
    line style), scatter offsets and the top centres of bars (patches in data coordinates)."""
    pts = []
    for line in ax.lines:
        if not line.get_visible():
            continue
        if line.get_marker() not in (None, "None", "", " ") or line.get_linestyle() != "None":
            xy = np.column_stack([np.asarray(line.get_xdata(orig=False), float),
                                  np.asarray(line.get_ydata(orig=False), float)])
            pts.append(line.get_transform().transform(xy) if xy.size else xy)
    for c in ax.collections:
        off = c.get_offsets()
        if c.get_visible() and len(off) and c.get_offset_transform() is ax.transData:
            pts.append(ax.transData.transform(np.asarray(off, float)))
    for pa in ax.patches:
        if pa.get_visible() and hasattr(pa, "get_bbox") and pa.get_transform() is not None \
                and pa.get_data_transform() is ax.transData:
            b = pa.get_bbox()
            top = b.y1 if b.height >= 0 else b.y0
            pts.append(ax.transData.transform([[0.5 * (b.x0 + b.x1), top]]))
    pts = [p for p in pts if len(p)]
    if not pts:
        return np.zeros((0, 2))
    P = np.concatenate(pts)
    P = P[np.isfinite(P).all(axis=1)]
    # only what is drawn: inside the axes' window
    ab = ax.get_window_extent()
    inside = (P[:, 0] >= ab.x0 - 0.5) & (P[:, 0] <= ab.x1 + 0.5) \
        & (P[:, 1] >= ab.y0 - 0.5) & (P[:, 1] <= ab.y1 + 0.5)
    return P[inside]


def _covered(lb, D) -> int:
    return int(((D[:, 0] > lb.x0) & (D[:, 0] < lb.x1) & (D[:, 1] > lb.y0)
                & (D[:, 1] < lb.y1)).sum())


def legend_covers_data(fig) -> int:
    """Number of drawn data points (line vertices, scatter points, bar tops) under legends.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    int
        Data points hidden under legends (0: no legend covers data).
    """
    r = _drawn(fig)
    n = 0
    for _, leg, axes in _legends(fig):
        lb = leg.get_window_extent(r)
        n += sum(_covered(lb, _data_points(ax)) for ax in axes)
    return n


def legend_problems(fig, *, max_share: float = LEGEND_MAX_SHARE) -> list[str]:
    """Legends that hide what the reader needs: a legend box over an axes title (or a note
    placed as one), over an axis label or tick labels, or over more than ``max_share`` of an
    axes' data points.

    Extents are the artists' own after a draw (``legend.get_window_extent()``); data points are
    the drawn line vertices, scatter points and bar tops, transformed to display coordinates
    (:func:`_data_points`). A legend of an axes is held against that axes' data, a figure legend
    against every axes'.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    max_share : float
        Largest share of an axes' data points a legend may cover [-].

    Returns
    -------
    list of str
        One line per problem (empty: the legends pass), sorted.
    """
    return _legend_problems(fig, _drawn(fig), max_share)


def _legend_problems(fig, r, max_share: float) -> list[str]:
    problems = []
    for k, leg, axes in _legends(fig):
        who = "figure legend" if k < 0 else f"legend of axes {k}"
        lb = leg.get_window_extent(r)
        for j, ax in enumerate(fig.axes):
            if not ax.get_visible():
                continue
            for t in (ax.title, ax._left_title, ax._right_title):
                b = _bbox(t, r)
                if b is not None and _overlap(lb, b):
                    problems.append(f"{who} overlaps the title of axes {j}")
            if not ax.axison or hasattr(ax, "get_zlabel"):
                continue
            for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
                b = _bbox(axis.get_label(), r)
                if b is not None and _overlap(lb, b):
                    problems.append(f"{who} overlaps the {name} label of axes {j}")
                if any(b2 is not None and _overlap(lb, b2)
                       for b2 in (_bbox(t, r) for t in axis.get_ticklabels())):
                    problems.append(f"{who} overlaps {name} tick labels of axes {j}")
        sup = _bbox(fig._suptitle, r) if fig._suptitle is not None else None
        if sup is not None and _overlap(lb, sup):
            problems.append(f"{who} overlaps the figure title")
        for ax in axes:
            D = _data_points(ax)
            if len(D):
                n = _covered(lb, D)
                if n > max_share * len(D):
                    problems.append(f"{who} covers {n} of the {len(D)} data points of axes "
                                    f"{fig.axes.index(ax)} (more than {100 * max_share:.0f} %)")
    return sorted(set(problems))


def _texts(fig):
    out = [t for t in fig.texts]
    for extra in (getattr(fig, "_suptitle", None), getattr(fig, "_supxlabel", None),
                  getattr(fig, "_supylabel", None)):
        if extra is not None:
            out.append(extra)
    for ax in fig.axes:
        out += list(ax.texts) + [ax.title, ax._left_title, ax._right_title]
    return [t for t in out if t.get_visible() and t.get_text()]


def placeholder_panels(fig) -> list[str]:
    """Panels that stand in for missing data: placeholder text, or visible axes with nothing drawn.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    list of str
        One line per placeholder text or empty axes.
    """
    problems = [f"placeholder text {t.get_text()!r}" for t in _texts(fig)
                if PLACEHOLDER.search(t.get_text())]
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison or getattr(ax, "_colorbar", None) is not None:
            continue
        drawn = (len(ax.lines) + len(ax.collections) + len(ax.images) + len(ax.patches)
                 + len(ax.tables) + len(ax.texts))
        if drawn == 0:
            problems.append(f"axes {k} is empty")
    return sorted(set(problems))


def is_paper_scale(params) -> bool:
    """A run at the paper's scale: real images, or a twin with the paper's 1280 x 800 sensor."""
    if not params.is_twin:
        return True
    w, h = params.twin.image_size
    return int(w) >= 1280 and int(h) >= 800


def check_figure(fig, *, paper_scale: bool = False) -> list[str]:
    """All checks of one figure: :func:`figure_problems`, :func:`legend_problems` (legends over
    titles, labels or data), and in a paper-scale run the :func:`placeholder_panels`.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    paper_scale : bool
        The run is at the paper's scale (:func:`is_paper_scale`): placeholders are defects.

    Returns
    -------
    list of str
        One line per problem (empty: the figure passes).
    """
    r = _drawn(fig)          # one draw serves both checks
    problems = _figure_problems(fig, r) + _legend_problems(fig, r, LEGEND_MAX_SHARE)
    if paper_scale:
        problems += placeholder_panels(fig)
    return problems


#: the run's record of the checks, in its figures/ folder
CHECKS_FILE = "figure_checks.json"


def record_check(fig, figures_dir, name: str, *, paper_scale: bool = False) -> list[str]:
    """Check a saved figure and record the result in ``figures_dir/figure_checks.json``.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    figures_dir : path
        The run's figures folder (the record is ``{figure name: [problems]}``, sorted by name).
    name : str
        The figure's file stem, e.g. ``"04_global"``.
    paper_scale : bool
        See :func:`check_figure`.

    Returns
    -------
    list of str
        The figure's problems (also logged as a warning).
    """
    import json
    import logging
    from pathlib import Path

    from .io import atomic_path

    problems = check_figure(fig, paper_scale=paper_scale)
    path = Path(figures_dir) / CHECKS_FILE
    try:
        record = json.loads(path.read_text()) if path.is_file() else {}
    except ValueError:      # a damaged record is rewritten
        record = {}
    record[str(name)] = problems
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(dict(sorted(record.items())), indent=1, ensure_ascii=False)
                       + "\n")
    if problems:
        logging.getLogger(__name__).warning("figure %s: %s", name, "; ".join(problems))
    return problems


def check_summary(figures_dir, prefix: str = "") -> str | None:
    """One line on the recorded checks of the figures whose names start with ``prefix``
    (e.g. ``"04_"``): how many have problems and which; None when no check was recorded."""
    import json
    from pathlib import Path

    path = Path(figures_dir) / CHECKS_FILE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except ValueError:
        return f"figure check: {path} is damaged; re-run the notebooks"
    mine = {k: v for k, v in record.items() if k.startswith(prefix)}
    if not mine:
        return None
    bad = sorted(k for k, v in mine.items() if v)
    if not bad:
        return f"figure check: {len(mine)} figures ok"
    return (f"figure check: {len(bad)} of {len(mine)} figures with problems ({', '.join(bad)}; "
            f"see {path})")
