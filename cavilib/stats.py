"""Statistics of the stereo cavity measurements (paper §4.1, Figs. 9-12).

* :func:`chordwise_distribution` — median / interquartile range / mean of cavity area per x/c bin
  (Figs. 9b-11b).
* Total cavitation extent T_ce (Fig. 12 left): :func:`occupancy_extent` from per-surface-point
  occupancy (preferred: it sees the cavities' edges), or :func:`total_extent` from the cavity
  centroids' x/c quantiles (when only the cavity table is available; biased inwards by about
  half a cavity length at each end).
* I_ca / T_ca (Fig. 12 middle): I_ca is the surface area covered by cavities in one frame, T_ca
  the area of the union of every surface point covered in any frame. :class:`Occupancy` is
  accumulated frame by frame (:func:`occupancy_update`) or chunk by chunk
  (:func:`occupancy_merge`), so a video never needs to be held in memory.
* :func:`collapse_region` — the chordwise band where the median cavity area drops from its
  maximum towards its downstream minimum (Fig. 12 right).

Cavity tables are those of :func:`cavilib.silhouette.cavity_areas` (columns ``x_c`` [chord
fraction], ``area_mm2`` [mm2]), concatenated over frames.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .errors import InputError, ParamsError

__all__ = ["Occupancy", "chordwise_distribution", "total_extent", "occupancy_init",
           "occupancy_update", "occupancy_merge", "occupancy", "occupancy_extent",
           "instantaneous_area", "total_cavitation_area", "area_ratio", "ica_tca",
           "collapse_region", "occupancy_profile", "DISTRIBUTION_COLUMNS"]

log = logging.getLogger(__name__)

DISTRIBUTION_COLUMNS = ["x_c_lo", "x_c_hi", "x_c_mid", "n", "median", "q25", "q75", "mean"]


def _table(cavities, columns) -> pd.DataFrame:
    if not isinstance(cavities, pd.DataFrame):
        raise InputError(f"`cavities` must be a pandas DataFrame; got {type(cavities).__name__}")
    missing = [c for c in columns if c not in cavities.columns]
    if missing:
        raise InputError(f"`cavities` lacks column(s) {missing}; pass the table of "
                         "cavilib.silhouette.cavity_areas (columns x_c, area_mm2, ...)")
    return cavities


def _bins(bins) -> np.ndarray:
    b = np.asarray(bins, dtype=float).reshape(-1)
    if b.size < 2 or not np.all(np.isfinite(b)) or np.any(np.diff(b) <= 0):
        raise ParamsError("`bins` must be at least two finite, strictly increasing x/c edges")
    return b


# --------------------------------------------------------------------------------------------
# chordwise distribution
# --------------------------------------------------------------------------------------------

def chordwise_distribution(cavities: pd.DataFrame, *, bins=np.linspace(0.0, 1.0, 51),
                           column: str = "area_mm2", x_column: str = "x_c",
                           min_count: int = 5) -> pd.DataFrame:
    """Distribution of a cavity quantity along the chord, per x/c bin.

    Parameters
    ----------
    cavities : DataFrame
        Cavity table with ``x_column`` [chord fraction] and ``column`` (e.g. ``area_mm2``).
    bins : (B+1,) array_like
        Bin edges in x/c [chord fraction]; bins are [lo, hi), the last one closed.
    column : str
        Quantity to summarise.
    x_column : str
        Chordwise position column.
    min_count : int
        Bins with fewer cavities get NaN statistics (their ``n`` is still reported): too few
        samples for a median and quartiles. Plots show them as gaps.

    Returns
    -------
    DataFrame, one row per bin: ``x_c_lo``, ``x_c_hi``, ``x_c_mid`` [chord fraction], ``n``,
    ``median``, ``q25``, ``q75``, ``mean`` (units of ``column``).
    """
    df = _table(cavities, [x_column, column])
    b = _bins(bins)
    if int(min_count) < 1:
        raise ParamsError(f"`min_count` must be >= 1; got {min_count}")
    x = df[x_column].to_numpy(float)
    v = df[column].to_numpy(float)
    ok = np.isfinite(x) & np.isfinite(v)
    if not ok.all():
        log.warning("chordwise_distribution: %d rows with NaN %s/%s ignored", int((~ok).sum()),
                    x_column, column)
    x, v = x[ok], v[ok]
    idx = np.searchsorted(b, x, side="right") - 1
    idx[x == b[-1]] = len(b) - 2
    inside = (idx >= 0) & (idx < len(b) - 1)
    g = pd.Series(v[inside]).groupby(idx[inside])
    nb = len(b) - 1
    stats = pd.DataFrame({"n": g.size(), "median": g.median(), "q25": g.quantile(0.25),
                          "q75": g.quantile(0.75), "mean": g.mean()}).reindex(range(nb))
    n = stats["n"].fillna(0).to_numpy(np.int64)
    out = pd.DataFrame({"x_c_lo": b[:-1], "x_c_hi": b[1:], "x_c_mid": 0.5 * (b[:-1] + b[1:]),
                        "n": n})
    few = n < int(min_count)
    for c in ("median", "q25", "q75", "mean"):
        col = stats[c].to_numpy(float, copy=True)
        col[few] = np.nan
        out[c] = col
    return out[DISTRIBUTION_COLUMNS]


# --------------------------------------------------------------------------------------------
# extent
# --------------------------------------------------------------------------------------------

def total_extent(cavities: pd.DataFrame, *, quantiles=(0.005, 0.995),
                 x_column: str = "x_c") -> tuple[float, float]:
    """Total cavitation extent T_ce from the cavity table: x/c quantiles of the centroids.

    The quantiles trim a few spurious detections. Centroids lie inside the cavities, so this
    underestimates the extent by about half a cavity length at each end; when per-point
    membership is available prefer :func:`occupancy_extent`.

    Parameters
    ----------
    cavities : DataFrame
        Cavity table with column ``x_column`` [chord fraction], all frames.
    quantiles : (float, float)
        Lower and upper quantile, 0 <= lo < hi <= 1.

    Returns
    -------
    (x_c_start, x_c_end) [chord fraction]
    """
    df = _table(cavities, [x_column])
    lo, hi = (float(q) for q in quantiles)
    if not 0.0 <= lo < hi <= 1.0:
        raise ParamsError(f"`quantiles` must satisfy 0 <= lo < hi <= 1; got {quantiles}")
    x = df[x_column].to_numpy(float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise InputError("`cavities` has no cavity with a finite x_c; no extent can be computed")
    q = np.quantile(x, [lo, hi])
    return float(q[0]), float(q[1])


def occupancy_extent(member_counts, x_c, *, n_frames: int, min_fraction: float = 0.0
                     ) -> tuple[float, float]:
    """Total cavitation extent T_ce from per-surface-point occupancy (preferred).

    A surface point is in the cavitating region if it was covered in more than
    ``min_fraction`` of the frames (and at least once); the extent spans the x/c of those points.

    Parameters
    ----------
    member_counts : (N,) int ndarray
        Number of frames in which each surface point was inside a cavity (``Occupancy.count``).
    x_c : (N,) ndarray
        Chordwise coordinate of each surface point [chord fraction].
    n_frames : int
        Number of frames counted.
    min_fraction : float
        Occupancy threshold in [0, 1): points covered in at most this fraction of the frames are
        treated as noise (e.g. 0.001 ignores points hit in fewer than 1 frame in 1000).

    Returns
    -------
    (x_c_start, x_c_end) [chord fraction]
    """
    c = np.asarray(member_counts).reshape(-1)
    x = np.asarray(x_c, dtype=float).reshape(-1)
    if c.shape != x.shape:
        raise InputError(f"`member_counts` has {c.size} entries but `x_c` has {x.size}; pass the "
                         "arrays of the same surface grid")
    if int(n_frames) < 1:
        raise InputError(f"`n_frames` must be >= 1; got {n_frames}")
    if not 0.0 <= float(min_fraction) < 1.0:
        raise ParamsError(f"`min_fraction` must be in [0, 1); got {min_fraction}")
    sel = (c > 0) & (c > float(min_fraction) * int(n_frames)) & np.isfinite(x)
    if not sel.any():
        raise InputError("no surface point is covered often enough (`min_fraction`="
                         f"{min_fraction}); lower it or check the segmentation")
    return float(x[sel].min()), float(x[sel].max())


# --------------------------------------------------------------------------------------------
# occupancy (streaming) and I_ca / T_ca
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Occupancy:
    """Running per-surface-point cavity occupancy over the frames seen so far.

    Attributes
    ----------
    count : (N,) int64 ndarray
        Frames in which each surface point was inside a matched cavity.
    area_mm2 : (N,) ndarray
        Area element of each surface point [mm2].
    instantaneous_mm2 : (F,) ndarray
        I_ca, the covered area in each frame, in the order the frames were added [mm2].
    """

    count: np.ndarray
    area_mm2: np.ndarray
    instantaneous_mm2: np.ndarray

    @property
    def n_frames(self) -> int:
        """Number of frames accumulated."""
        return int(self.instantaneous_mm2.shape[0])

    @property
    def ever(self) -> np.ndarray:
        """(N,) bool: the point was covered in at least one frame."""
        return self.count > 0

    @property
    def total_mm2(self) -> float:
        """T_ca, the area of the union of all covered points [mm2]."""
        return float(self.area_mm2[self.ever].sum())

    @property
    def fraction(self) -> np.ndarray:
        """(N,) fraction of the frames in which each point was covered [-]."""
        return self.count / max(self.n_frames, 1)


def _as_area(area_mm2) -> np.ndarray:
    a = np.array(area_mm2, dtype=float).reshape(-1)
    if not (np.all(np.isfinite(a)) and np.all(a >= 0)):
        raise InputError("`area_mm2` must be finite and >= 0 [mm2]")
    return a


def occupancy_init(area_mm2) -> Occupancy:
    """An empty occupancy for a surface grid with the given area elements [mm2]."""
    a = _as_area(area_mm2)
    a.setflags(write=False)
    return Occupancy(count=np.zeros(a.size, np.int64), area_mm2=a,
                     instantaneous_mm2=np.zeros(0))


def _member(member, n) -> np.ndarray:
    m = np.asarray(member)
    if m.dtype != bool:
        raise InputError(f"`member` must be a boolean array (from silhouette_mask); got dtype "
                         f"{m.dtype}")
    if m.shape[-1] != n:
        raise InputError(f"`member` has {m.shape[-1]} points per frame but the occupancy has "
                         f"{n}; use the same surface grid")
    return m


def occupancy_update(occ: Occupancy, member) -> Occupancy:
    """Add one frame (or a (F, N) block of frames) to an occupancy; returns a new Occupancy.

    Parameters
    ----------
    occ : Occupancy
    member : (N,) or (F, N) bool ndarray
        Per-point membership of any matched cavity (:func:`cavilib.silhouette.silhouette_mask`).

    Returns
    -------
    Occupancy
    """
    if not isinstance(occ, Occupancy):
        raise InputError("`occ` must be an Occupancy from occupancy_init()")
    m = _member(member, occ.count.size)
    m2 = m.reshape(-1, occ.count.size)
    inst = m2 @ occ.area_mm2 if m2.shape[0] else np.zeros(0)
    return Occupancy(count=occ.count + m2.sum(axis=0, dtype=np.int64), area_mm2=occ.area_mm2,
                     instantaneous_mm2=np.concatenate([occ.instantaneous_mm2, inst]))


def occupancy_merge(first: Occupancy, second: Occupancy) -> Occupancy:
    """Combine two occupancies of the same surface (e.g. from parallel chunks), ``first`` first."""
    if first.count.shape != second.count.shape or not np.array_equal(first.area_mm2,
                                                                      second.area_mm2):
        raise InputError("occupancy_merge: the occupancies are of different surface grids")
    return Occupancy(count=first.count + second.count, area_mm2=first.area_mm2,
                     instantaneous_mm2=np.concatenate([first.instantaneous_mm2,
                                                       second.instantaneous_mm2]))


def occupancy(members, area_mm2) -> Occupancy:
    """Occupancy of a sequence of frames, streamed one frame (or block) at a time.

    Parameters
    ----------
    members : iterable of (N,) or (F, N) bool ndarray, or a (F, N) bool ndarray
        Per-frame membership; a generator keeps memory at one frame.
    area_mm2 : (N,) ndarray
        Area element per surface point [mm2].

    Returns
    -------
    Occupancy
    """
    occ = occupancy_init(area_mm2)
    if isinstance(members, np.ndarray):
        return occupancy_update(occ, members)
    for m in members:
        occ = occupancy_update(occ, m)
    return occ


def instantaneous_area(member, area_mm2) -> np.ndarray | float:
    """I_ca: surface area covered by cavities in a frame [mm2] ((N,) -> float, (F, N) -> (F,))."""
    a = _as_area(area_mm2)
    m = _member(member, a.size)
    out = m @ a
    return float(out) if m.ndim == 1 else out


def total_cavitation_area(occ: Occupancy) -> float:
    """T_ca: area of the union of all surface points ever covered [mm2]."""
    return occ.total_mm2


def area_ratio(instantaneous_area_mm2_per_frame, total_cavitation_area_mm2) -> np.ndarray:
    """I_ca / T_ca per frame [-].

    Parameters
    ----------
    instantaneous_area_mm2_per_frame : (F,) ndarray
        Covered area per frame [mm2].
    total_cavitation_area_mm2 : float
        Area ever covered over the whole measurement [mm2], > 0.

    Returns
    -------
    (F,) ndarray in [0, 1].
    """
    i = np.asarray(instantaneous_area_mm2_per_frame, dtype=float).reshape(-1)
    t = float(total_cavitation_area_mm2)
    if not (np.isfinite(t) and t > 0):
        raise InputError(f"`total_cavitation_area_mm2` must be > 0; got {t} (no cavitation was "
                         "detected in any frame?)")
    if not np.all(np.isfinite(i)) or np.any(i < 0):
        raise InputError("`instantaneous_area_mm2_per_frame` must be finite and >= 0 [mm2]")
    if np.any(i > t * (1 + 1e-9)):
        raise InputError("an instantaneous area exceeds the total cavitation area; both must come "
                         "from the same frames and surface grid")
    return i / t


def ica_tca(occ: Occupancy) -> float:
    """Mean I_ca / T_ca over the frames of an occupancy [-] (Fig. 12 middle)."""
    if occ.n_frames == 0:
        raise InputError("the occupancy holds no frames; add frames with occupancy_update()")
    return float(np.mean(area_ratio(occ.instantaneous_mm2, occ.total_mm2)))


# --------------------------------------------------------------------------------------------
# collapse region
# --------------------------------------------------------------------------------------------

def occupancy_profile(occ: Occupancy, x_c, *, bins=np.linspace(0.0, 1.0, 51)) -> pd.DataFrame:
    """Chordwise profile of the cavitation occupancy: the share of the foil surface at each x/c
    that is inside a cavity, averaged over the frames.

    Per x/c bin: ``sum(area_i * fraction_i) / sum(area_i)`` over the surface points i in the
    bin (area elements from ``occ``). Unlike the per-cavity median of
    :func:`chordwise_distribution`, it follows the vapour itself, so a sheet or agglomerate that
    is one cavity spanning half the chord counts at every x/c it covers, not at its centroid.

    Parameters
    ----------
    occ : Occupancy
        Accumulated occupancy (:func:`occupancy_update`).
    x_c : (N,) ndarray
        Chordwise coordinate of each surface point [chord fraction].
    bins : array_like
        Bin edges in x/c.

    Returns
    -------
    DataFrame with columns ``x_c_lo, x_c_hi, x_c_mid, occupancy`` [-] (NaN for bins without
    surface points) and ``count`` (surface points in the bin).
    """
    if not isinstance(occ, Occupancy):
        raise InputError("`occ` must be a stats.Occupancy (occupancy_init / occupancy_update)")
    x = np.asarray(x_c, dtype=float).reshape(-1)
    if x.shape != occ.count.shape:
        raise InputError(f"`x_c` has {x.size} entries but the occupancy has {occ.count.size} "
                         "points; pass the x/c of the same surface grid")
    edges = _bins(bins)
    idx = np.digitize(x, edges) - 1
    ok = np.isfinite(x) & (idx >= 0) & (idx < len(edges) - 1)
    nb = len(edges) - 1
    w = np.bincount(idx[ok], weights=occ.area_mm2[ok], minlength=nb)
    cov = np.bincount(idx[ok], weights=occ.area_mm2[ok] * occ.fraction[ok], minlength=nb)
    n = np.bincount(idx[ok], minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(w > 0, cov / w, np.nan)
    return pd.DataFrame({"x_c_lo": edges[:-1], "x_c_hi": edges[1:],
                         "x_c_mid": 0.5 * (edges[:-1] + edges[1:]), "occupancy": share,
                         "count": n.astype(np.int64)})


def collapse_region(cavities: pd.DataFrame | None = None, *, bins=np.linspace(0.0, 1.0, 51),
                    column: str = "area_mm2", min_count: int = 5, low_fraction: float = 0.1,
                    distribution: pd.DataFrame | None = None,
                    value_column: str = "median") -> tuple[float, float]:
    """Chordwise band where cavities collapse: the drop of a chordwise profile after its maximum.

    The profile m(x) is the binned median cavity area of :func:`chordwise_distribution` (the
    paper's Figs. 9-11; default), or any profile passed as ``distribution`` with its
    ``value_column``, e.g. the occupancy of :func:`occupancy_profile` (follows the vapour of an
    agglomerate or sheet, which the per-cavity median places at its centroid).

    Rule (on m(x)):

    1. x_peak is the bin centre of the largest median, m_peak its value. Bins downstream of
       x_peak with fewer than ``min_count`` cavities count as m = 0 (no cavitation there).
    2. x_low is the centre of the first bin downstream of x_peak whose m is below
       ``low_fraction * m_peak`` (the last bin considered if none is).
    3. Refinement by the steepest descent: at the midpoint x_s of the pair of neighbouring bin
       centres with the most negative slope s of m between x_peak and x_low, the tangent
       m(x_s) + s (x - x_s) meets m_peak at x_start and zero at x_end. The region is
       [x_start, x_end] clipped to [x_peak, next bin centre after x_low]. For a linear drop
       from m_peak to 0 that spans at least two bins this returns the drop itself.

    Parameters
    ----------
    cavities : DataFrame
        Cavity table (``x_c``, ``column``), all frames. Ignored if ``distribution`` is given.
    bins, column, min_count
        As in :func:`chordwise_distribution`.
    low_fraction : float
        Fraction of the peak median that marks the downstream end, in (0, 1).
    distribution : DataFrame, optional
        A precomputed :func:`chordwise_distribution` or :func:`occupancy_profile`.
    value_column : str
        Column of ``distribution`` holding the profile (``"median"``; ``"occupancy"``).

    Returns
    -------
    (x_c_start, x_c_end) [chord fraction]
    """
    if not 0.0 < float(low_fraction) < 1.0:
        raise ParamsError(f"`low_fraction` must be in (0, 1); got {low_fraction}")
    if distribution is None and cavities is None:
        raise InputError("collapse_region needs `cavities` or a precomputed `distribution`")
    dist = (chordwise_distribution(cavities, bins=bins, column=column, min_count=min_count)
            if distribution is None else distribution)
    missing = [c for c in ("x_c_mid", value_column) if c not in dist.columns]
    if missing:
        raise InputError(f"`distribution` lacks column(s) {missing}; pass the output of "
                         "chordwise_distribution() or occupancy_profile()")
    x = dist["x_c_mid"].to_numpy(float)
    m = dist[value_column].to_numpy(float)
    valid = np.isfinite(m)
    if valid.sum() < 2:
        raise InputError(f"fewer than 2 x/c bins hold >= {min_count} cavities; use wider `bins` "
                         "or a lower `min_count`")
    ip = int(np.nanargmax(np.where(valid, m, -np.inf)))
    m_peak = m[ip]
    if not m_peak > 0:
        raise InputError("the peak median area is not positive; nothing collapses")
    last_valid = len(m) - 1 - int(np.argmax(valid[::-1]))
    xs = x[ip:]
    ms = np.where(np.isfinite(m[ip:]), m[ip:], 0.0)
    # trim trailing empty bins beyond the last populated one + 1 (a drop to zero needs one bin)
    stop = min(len(xs), last_valid - ip + 2)
    xs, ms = xs[:stop], ms[:stop]
    if len(xs) < 2:
        raise InputError("the median area peaks in the last populated bin; no downstream drop "
                         "is visible — extend `bins` downstream")
    thr = float(low_fraction) * m_peak
    below = np.nonzero(ms < thr)[0]
    if below.size:
        j = int(below[0])
    else:
        j = len(xs) - 1
        log.warning("collapse_region: the median never drops below %.0f%% of its peak; the end is "
                    "the last bin", 100 * low_fraction)
    slopes = np.diff(ms[: j + 1]) / np.diff(xs[: j + 1])
    k = int(np.argmin(slopes))
    s = slopes[k]
    if not s < 0:
        raise InputError("the median area does not decrease after its peak; no collapse region")
    x_s = 0.5 * (xs[k] + xs[k + 1])
    m_s = 0.5 * (ms[k] + ms[k + 1])
    x_start = x_s + (m_peak - m_s) / s
    x_end = x_s - m_s / s
    x_low = xs[min(j + 1, len(xs) - 1)]
    return float(np.clip(x_start, xs[0], x_low)), float(np.clip(x_end, xs[0], x_low))
