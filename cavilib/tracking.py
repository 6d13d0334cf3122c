"""Linking bubble detections over time, gap filling, track classification and scoring (§3.5.2).

The fast camera sees each bubble convected over the foil, growing, collapsing and rebounding.
Every frame is segmented on its own; this module links the centroids frame to frame:

1. each live track's position is predicted from its last displacement
   (``position + velocity * frames_elapsed``, ``velocity`` = last displacement per frame;
   optionally a displacement across an area jump, i.e. a shape change, is not taken as one),
2. candidates are the detections within ``search_range_px`` of the prediction (``cKDTree``),
3. a one-to-one assignment maximises the number of links and then minimises the sum of squared
   distances (``linear_sum_assignment`` per connected component of the candidate graph),
4. unmatched detections start new tracks; a track missing for up to ``memory`` frames is kept,
   and when re-found its missing frames are filled with linearly interpolated rows,
5. past ``memory`` missed frames the track has ended.

The behaviours are small objects, as trackpy does with its predictors: :class:`Gate` (search
radius, size-scaled gate), :class:`Predictor` (last displacement or none, prior velocity, velocity
freeze across area jumps), :class:`AreaRule` (area ratio, radius slack, rebound share) and
:class:`FragmentRule` (fragment absorption); :func:`link` builds them from its keywords or takes
them directly.

Merges and splits are flagged by :func:`classify_tracks`; the trackpy-style filters
:func:`border_tracks`, :func:`free_tracks` and :func:`incomplete_tracks` (masks over the track
classes, applied with :func:`relabel_tracks`) mark cut and free tracks; :func:`tracking_scores`
rates a linking against ground-truth identities.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy import sparse
from scipy.optimize import linear_sum_assignment
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import InputError

log = logging.getLogger(__name__)

__all__ = ["link", "Gate", "Predictor", "AreaRule", "FragmentRule", "classify_tracks",
           "tracking_scores", "TrackingScores", "PREDICTORS",
           "free_tracks", "border_tracks", "incomplete_tracks", "relabel_tracks", "kind_counts",
           "track_isolation_px", "structure_table", "flow_prior"]

PREDICTORS = ("last_displacement", "none")

#: number of established neighbours whose median velocity seeds a newborn track
_N_SEED_NEIGHBOURS = 5


# ----------------------------------------------------------------------------- validation
def _check_frame(df, argname):
    if not isinstance(df, pd.DataFrame):
        raise InputError(f"`{argname}` must be a pandas DataFrame, got {type(df).__name__}")


def _check_columns(df, columns, argname):
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(f"`{argname}` lacks column(s) {missing}; it has {list(df.columns)}. "
                         f"Rename your columns or pass the matching `*_column(s)` option.")


def _finite_column(df, col, argname):
    try:
        v = df[col].to_numpy(dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"column '{col}' of `{argname}` must be numeric ({exc})") from None
    if not np.all(np.isfinite(v)):
        n = int((~np.isfinite(v)).sum())
        raise InputError(f"column '{col}' of `{argname}` holds {n} NaN/inf value(s); drop or fix "
                         f"those rows first")
    return v


def _frames_column(df, col, argname):
    v = _finite_column(df, col, argname)
    iv = np.rint(v)
    if np.any(np.abs(v - iv) > 1e-9):
        raise InputError(f"column '{col}' of `{argname}` must hold integer frame numbers")
    return iv.astype(np.int64)


# ----------------------------------------------------------------------------- assignment
def _assign(ti, dj, d2, n_t, n_d, big):
    """One-to-one assignment on a sparse candidate set.

    Maximises the number of pairs, then minimises the sum of ``d2``. Edges whose track and
    detection both have a single candidate are accepted directly; the rest is solved per
    connected component of the bipartite candidate graph with a dense matrix over that
    component only (non-edges cost ``big``).
    """
    if ti.size == 0:
        return ti, dj
    deg_t = np.bincount(ti, minlength=n_t)
    deg_d = np.bincount(dj, minlength=n_d)
    simple = (deg_t[ti] == 1) & (deg_d[dj] == 1)
    out_t = [ti[simple]]
    out_d = [dj[simple]]
    rest = ~simple
    if np.any(rest):
        rt, rd, rc = ti[rest], dj[rest], d2[rest]
        g = sparse.coo_matrix((np.ones(rt.size), (rt, rd + n_t)), shape=(n_t + n_d,) * 2)
        _, comp = connected_components(g, directed=False)
        ec = comp[rt]
        order = np.argsort(ec, kind="stable")
        rt, rd, rc, ec = rt[order], rd[order], rc[order], ec[order]
        cuts = np.flatnonzero(np.diff(ec)) + 1
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, ec.size]):
            ut, it = np.unique(rt[a:b], return_inverse=True)
            ud, id_ = np.unique(rd[a:b], return_inverse=True)
            p = min(ut.size, ud.size)
            big_c = big * (p + 1) + 1.0
            cost = np.full((ut.size, ud.size), big_c)
            cost[it, id_] = rc[a:b]
            r, c = linear_sum_assignment(cost)
            ok = cost[r, c] < big_c
            out_t.append(ut[r[ok]])
            out_d.append(ud[c[ok]])
    return np.concatenate(out_t), np.concatenate(out_d)


def _seed_velocity(new_pos, est_pos, est_vel, v0):
    """Median velocity of the nearest established tracks, the prior of a newborn track."""
    if est_pos.shape[0] == 0:
        return np.broadcast_to(v0, new_pos.shape).copy()
    k = min(_N_SEED_NEIGHBOURS, est_pos.shape[0])
    _, idx = cKDTree(est_pos).query(new_pos, k=k)
    idx = np.asarray(idx).reshape(new_pos.shape[0], k)
    return np.median(est_vel[idx], axis=1)


#: fragments of one bubble: area ratio of the two lobes at most this, and together at most
#: FRAGMENT_AREA_GROWTH x the bubble's previous area
FRAGMENT_AREA_RATIO = 3.0
FRAGMENT_AREA_GROWTH = 1.5


# ----------------------------------------------------------------------------- behaviours
@dataclass(frozen=True)
class Gate:
    """Where a track looks for its next detection (in the manner of trackpy's search range).

    Unsized detections (no ``area_column``): within ``search_range_px`` of the prediction.
    Sized: within ``min(search_range_px, (min_px + radius_factor * r_last) * sqrt(dt))`` [px],
    ``r_last`` the track's last equivalent radius [px], ``dt`` the frames elapsed.
    """

    search_range_px: float
    min_px: float = 3.0
    radius_factor: float = 1.0

    def radius_px(self, r_last, dt):
        """The gate [px] of tracks of last radius ``r_last`` [px] seen ``dt`` frames ago."""
        return np.minimum(self.search_range_px,
                          (self.min_px + self.radius_factor * r_last) * np.sqrt(dt))


@dataclass(frozen=True)
class Predictor:
    """Where a track is expected (as trackpy's predictors): ``kind`` ``'last_displacement'``
    (last position + last displacement per frame x frames elapsed; newborns seeded from their
    neighbours or ``initial_velocity_px`` [px/frame]) or ``'none'`` (the last position).
    ``velocity_area_jump`` (sized links only): a link whose relative area change exceeds it
    keeps the velocity of a track that has measured one."""

    kind: str = "last_displacement"
    initial_velocity_px: tuple | None = None
    velocity_area_jump: float | None = None

    @property
    def moves(self) -> bool:
        return self.kind == "last_displacement"

    def predict(self, pos, vel, dt):
        """Predicted positions [px] of tracks at ``pos`` with velocity ``vel``, ``dt`` frames on."""
        return pos + vel * dt[:, None] if self.moves else pos

    def updates_velocity(self, r_last, r_new, has_velocity):
        """Which links update the track's velocity (radii [px] before and after the link)."""
        if self.velocity_area_jump is None:
            return np.ones(np.shape(r_last), bool)
        a0 = np.maximum(r_last, 1e-9) ** 2
        a1 = np.maximum(r_new, 1e-9) ** 2
        return (np.abs(a1 - a0) / np.minimum(a0, a1) <= self.velocity_area_jump) | ~has_velocity


@dataclass(frozen=True)
class AreaRule:
    """Which detections a sized track may take: an equivalent radius up to
    ``sqrt(max_area_ratio) * r_last + radius_slack_px`` [px], or, with ``rebound_area_share``,
    up to ``sqrt(rebound_area_share) * r_max`` (``r_max``: the track's largest radius so far)."""

    max_area_ratio: float
    radius_slack_px: float = 0.0
    rebound_area_share: float | None = None

    def admits(self, r_new, r_last, r_max):
        """Bool mask of the candidate links (radii [px])."""
        ok = r_new <= self.max_area_ratio ** 0.5 * r_last + self.radius_slack_px
        if self.rebound_area_share is not None:
            ok |= r_new <= self.rebound_area_share ** 0.5 * r_max
        return ok


@dataclass(frozen=True)
class FragmentRule:
    """Fragment absorption: a detection no track takes, within ``L/2 + r + margin_px`` of a
    detection a track took (``L``: that track's previous major axis [px], ``r``: the
    fragment's equivalent radius [px]), within a factor ``area_ratio`` in area of it and
    together at most ``area_growth`` x the track's previous area, is a piece of that bubble."""

    margin_px: float
    area_ratio: float = FRAGMENT_AREA_RATIO
    area_growth: float = FRAGMENT_AREA_GROWTH


def _link_sorted(frames, pos, *, memory, gate, predictor, v0, area_rule=None, radius=None,
                 fragments=None, extent=None):
    """Core linker on rows sorted by frame, with the behaviours as objects.

    ``gate`` (:class:`Gate`), ``predictor`` (:class:`Predictor`, with the prior velocity ``v0``
    [px/frame]), ``area_rule`` (:class:`AreaRule`, sized only), ``fragments``
    (:class:`FragmentRule`, with ``extent``: per-row half length [px]). With ``radius`` (per
    row [px]) candidate costs are squared distances normalised by the squared gate. Returns
    labels, gap records and the fragment flags.
    """
    n_rows, dim = pos.shape
    sized = radius is not None
    a_rad = np.empty(0)
    a_rmax = np.empty(0)
    a_ext = np.empty(0)
    frags = extent is not None and fragments is not None and sized
    fragment = np.zeros(n_rows, bool)
    labels = np.empty(n_rows, dtype=np.int64)
    uf, starts = np.unique(frames, return_index=True)
    ends = np.r_[starts[1:], n_rows]
    a_id = np.empty(0, np.int64)
    a_pos = np.empty((0, dim))
    a_vel = np.empty((0, dim))
    a_has = np.empty(0, bool)
    a_last = np.empty(0, np.int64)
    a_row = np.empty(0, np.int64)
    gaps = []  # (track id, row_from, row_to, frame_from, frame_to)
    next_id = 0
    search = float(gate.search_range_px)
    big = search ** 2
    for f, s, e in zip(uf, starts, ends):
        alive = (f - a_last - 1) <= memory
        a_id, a_pos, a_vel, a_has, a_last, a_row = (v[alive] for v in
                                                    (a_id, a_pos, a_vel, a_has, a_last, a_row))
        if sized:
            a_rad, a_rmax = a_rad[alive], a_rmax[alive]
        if frags:
            a_ext = a_ext[alive]
        det = pos[s:e]
        n_t, n_d = a_id.size, det.shape[0]
        if n_t:
            dt = (f - a_last).astype(float)
            pred = predictor.predict(a_pos, a_vel, dt)
            sdm = cKDTree(pred).sparse_distance_matrix(cKDTree(det), search,
                                                       output_type="ndarray")
            ti = sdm["i"].astype(np.int64)
            dj = sdm["j"].astype(np.int64)
            d2 = sdm["v"] ** 2
            if sized:
                g = gate.radius_px(a_rad, dt)
                inside = sdm["v"] <= g[ti]
                if area_rule is not None:      # radii ratio = sqrt(area ratio)
                    inside &= area_rule.admits(radius[s + dj], a_rad[ti], a_rmax[ti])
                ti, dj = ti[inside], dj[inside]
                d2 = d2[inside] / g[ti] ** 2
                mt, md = _assign(ti, dj, d2, n_t, n_d, 1.0)
            else:
                mt, md = _assign(ti, dj, d2, n_t, n_d, big)
        else:
            mt = md = np.empty(0, np.int64)
        new = np.ones(n_d, bool)
        new[md] = False
        eff_pos = det[md]                     # the matched bubble: its detection, or its pieces
        eff_rad = radius[s + md] if sized else None
        has = np.zeros(mt.size, bool)
        if frags and mt.size and new.any():
            # fragments: a collapsing, spanwise-stretched bubble often segments into two lobes;
            # the lobe the track did not take lies within the bubble's previous extent
            uj = np.flatnonzero(new)
            r_u = radius[s + uj]
            ext_prev = a_ext[mt]
            frag_margin = fragments.margin_px
            reach = float(ext_prev.max() + r_u.max() + frag_margin)
            sd = cKDTree(det[md]).sparse_distance_matrix(cKDTree(det[uj]), reach,
                                                         output_type="ndarray")
            ok = sd["v"] <= ext_prev[sd["i"]] + r_u[sd["j"]] + frag_margin
            # lobes of one bubble are of comparable size and together no larger than the
            # bubble was (a small bubble passing a large region is no fragment of it)
            a_main = radius[s + md[sd["i"]]] ** 2
            a_frag = r_u[sd["j"]] ** 2
            ratio = fragments.area_ratio
            ok &= (a_frag <= ratio * a_main) & (a_main <= ratio * a_frag)
            ok &= a_main + a_frag <= fragments.area_growth * a_rad[mt[sd["i"]]] ** 2
            if ok.any():
                ii, jj, vv = sd["i"][ok], sd["j"][ok], sd["v"][ok]
                o = np.lexsort((vv, jj))                    # nearest matched lobe per fragment
                first = np.r_[True, jj[o][1:] != jj[o][:-1]]
                ii, jj = ii[o][first].astype(np.int64), jj[o][first].astype(np.int64)
                labels[s + uj[jj]] = a_id[mt[ii]]
                fragment[s + uj[jj]] = True
                new[uj[jj]] = False
                # the bubble is all its pieces: total area, area-weighted centroid
                w = radius[s + md] ** 2
                num = det[md] * w[:, None]
                np.add.at(w, ii, r_u[jj] ** 2)
                np.add.at(num, ii, det[uj[jj]] * (r_u[jj] ** 2)[:, None])
                eff_pos = num / w[:, None]
                eff_rad = np.sqrt(w)
                has[ii] = True
        # update matched tracks
        if mt.size:
            gap = f - a_last[mt]
            long = gap > 1
            if np.any(long):
                gaps.append(np.column_stack([a_id[mt][long], a_row[mt][long], s + md[long],
                                             a_last[mt][long], np.full(long.sum(), f)]))
            moved = np.ones(mt.size, bool)
            if sized:
                # across an area jump (merge into a blob, collapse, rebound) the centroid's
                # displacement is the shape change, not the bubble's motion: keep the velocity
                # of a track that has measured one (a newborn's seed is only a prior)
                moved = predictor.updates_velocity(a_rad[mt], eff_rad, a_has[mt])
            a_vel[mt[moved]] = (eff_pos[moved] - a_pos[mt[moved]]) / gap[moved, None]
            a_has[mt[moved]] = True
            a_pos[mt] = eff_pos
            a_last[mt] = f
            a_row[mt] = s + md
            if sized:
                a_rad[mt] = eff_rad
                a_rmax[mt] = np.maximum(a_rmax[mt], eff_rad)
            if frags:
                # the extent does not shrink while the bubble is in pieces
                a_ext[mt] = np.where(has, np.maximum(a_ext[mt], extent[s + md]), extent[s + md])
            labels[s + md] = a_id[mt]
        # newborn tracks, ids in order of (sorted) appearance
        nj = np.flatnonzero(new)
        if nj.size:
            nid = next_id + np.arange(nj.size)
            next_id += nj.size
            labels[s + nj] = nid
            if predictor.moves:
                est = mt[a_has[mt]]
                vel0 = _seed_velocity(det[nj], a_pos[est], a_vel[est], v0)
            else:
                vel0 = np.zeros((nj.size, dim))
            a_id = np.r_[a_id, nid]
            a_pos = np.vstack([a_pos, det[nj]])
            a_vel = np.vstack([a_vel, vel0])
            a_has = np.r_[a_has, np.zeros(nj.size, bool)]
            a_last = np.r_[a_last, np.full(nj.size, f)]
            a_row = np.r_[a_row, s + nj]
            if sized:
                a_rad = np.r_[a_rad, radius[s + nj]]
                a_rmax = np.r_[a_rmax, radius[s + nj]]
            if frags:
                a_ext = np.r_[a_ext, extent[s + nj]]
    gaps = np.vstack(gaps) if gaps else np.empty((0, 5), np.int64)
    return labels, gaps, fragment


def _gap_rows(sorted_df, gaps, t_column, id_column):
    """Linearly interpolated rows for the missed frames of re-found tracks."""
    lf, lt = gaps[:, 3], gaps[:, 4]
    n_miss = lt - lf - 1
    rep = np.repeat(np.arange(gaps.shape[0]), n_miss)
    k = np.arange(rep.size) - np.repeat(np.cumsum(n_miss) - n_miss, n_miss) + 1
    w = k / (lt - lf)[rep]
    src_a = sorted_df.iloc[gaps[rep, 1]]
    src_b = sorted_df.iloc[gaps[rep, 2]]
    out = {}
    for col in sorted_df.columns:
        dtype = sorted_df[col].dtype
        if col == t_column:
            out[col] = (lf[rep] + k).astype(dtype) if dtype.kind in "iuf" else lf[rep] + k
        elif col == id_column:
            out[col] = gaps[rep, 0]
        elif dtype.kind == "f":
            a = src_a[col].to_numpy()
            b = src_b[col].to_numpy()
            out[col] = (1.0 - w) * a + w * b
        elif dtype.kind in "iu":
            out[col] = pd.array([pd.NA] * rep.size, dtype="Int64")
        elif dtype.kind == "b":
            out[col] = pd.array([pd.NA] * rep.size, dtype="boolean")
        else:
            out[col] = pd.Series([None] * rep.size, dtype=object)
    gdf = pd.DataFrame({c: (v.to_numpy() if isinstance(v, pd.Series) else v)
                        for c, v in out.items()})
    return gdf


def flow_prior(detections, gate_px, *, pos_columns=("x_px", "y_px"), t_column="frame"):
    """The median displacement of the detections between consecutive frames [px/frame]: each
    detection's nearest neighbour in the next frame within ``gate_px`` [px] (zeros with fewer
    than 5 such neighbours). A prior velocity for :func:`link`'s ``initial_velocity_px``.

    Examples
    --------
    >>> import pandas as pd
    >>> det = pd.DataFrame({"frame": [0, 0, 1, 1, 2, 2, 3, 3],
    ...                     "x_px": [0.0, 50, 2, 52, 4, 54, 6, 56], "y_px": [0.0] * 8})
    >>> flow_prior(det, 5.0).tolist()
    [2.0, 0.0]
    """
    f = detections[t_column].to_numpy()
    P = detections[list(pos_columns)].to_numpy(float)
    big = 10.0 * (np.ptp(P) + 10.0 * gate_px)
    A = np.column_stack([P, f * big])
    B = np.column_stack([P, (f - 1) * big])    # frame f+1 placed on top of frame f
    d, j = cKDTree(B).query(A, distance_upper_bound=gate_px)
    ok = np.isfinite(d)
    if ok.sum() < 5:
        return np.zeros(2)
    return np.median(P[j[ok]] - P[ok], axis=0)


def link(detections, *, search_range_px=None, memory=3, predictor="last_displacement",
         pos_columns=("x", "y"), t_column="frame", id_column="bubble", fill_gaps=True,
         initial_velocity_px=None, area_column=None, gate_min_px=3.0, gate_radius_factor=1.0,
         max_area_ratio=None, radius_slack_px=0.0, velocity_area_jump=None, rebound_area_share=None,
         extent_column=None, fragment_margin_px=None, gate=None, area_rule=None, fragments=None):
    """Link per-frame detections into tracks, in the manner of ``trackpy.link``.

    Parameters
    ----------
    detections : DataFrame
        One row per detection with integer frame numbers in ``t_column`` and centroid
        coordinates in ``pos_columns`` [px] (any number of dimensions). Not modified.
    search_range_px : float
        Gate [px]: a track links only to a detection within this distance of its predicted
        position. Must be > 0 and finite.
    memory : int
        Number of consecutive frames a track may go undetected and still be continued
        (>= 0). A track missing for more frames has ended; its bubble gets a new id if seen.
    predictor : {'last_displacement', 'none'}
        ``'last_displacement'``: predicted position = last position + last displacement per frame
        x frames elapsed (§3.5.2). A newborn track's velocity is seeded with the median velocity
        of the (up to 5) nearest tracks that have a measured velocity, or
        ``initial_velocity_px`` when none.
        ``'none'``: the predicted position is the last position (nearest-neighbour linking).
    pos_columns : sequence of str
        Coordinate columns [px].
    t_column : str
        Frame-number column.
    id_column : str
        Name of the track id column added.
    fill_gaps : bool
        If True, add one row per missed frame of every track that was re-found within
        ``memory``: coordinates and every other float column (e.g. area) are linearly
        interpolated between the two detections bracketing the gap; integer, boolean and
        other columns are missing (``pd.NA``; integer columns become nullable ``Int64``).
    initial_velocity_px : sequence of float, optional
        Prior displacement per frame [px/frame] of a newborn track when no neighbour has a
        measured velocity (e.g. the free-stream convection); default 0. Only with the
        ``'last_displacement'`` predictor; without it, the first link of each track needs
        ``search_range_px`` larger than one frame's displacement.
    area_column : str, optional
        Area column [px2]. When given, the gate scales with the bubble's size: a track whose
        last detection has the equivalent radius ``r = sqrt(area / pi)`` [px] and was seen
        ``dt`` frames ago links only within
        ``min(search_range_px, (gate_min_px + gate_radius_factor * r) * sqrt(dt))`` of its
        prediction (a big bubble's centroid jumps more when it changes shape or fragments at
        collapse; a small one's hardly moves off the prediction), and the assignment minimises
        the squared distances normalised by each track's squared gate. ``search_range_px``
        is then the largest gate. Default None: one gate ``search_range_px`` for all.
    gate_min_px, gate_radius_factor : float
        Gate of a sized track [px] and [-] (only with ``area_column``).
    max_area_ratio : float, optional
        With ``area_column``: a track links only to a detection at most ``max_area_ratio``
        times its last area (> 1): a bubble does not grow that much between two detections, a
        blob of merged bubbles does. Shrinking is not limited (a collapse is fast). Default
        None: no area check.
    radius_slack_px : float
        With ``max_area_ratio``: the check admits an equivalent radius up to
        ``sqrt(max_area_ratio) * r_last + radius_slack_px`` [px] (>= 0). A region's edge is
        uncertain by about a pixel, so a pure ratio wrongly rejects the first frames of a
        rebound from a few-pixel collapse minimum (7 px -> 29 px is a radius change of only
        1.5 px). Default 0.
    rebound_area_share : float, optional
        With ``max_area_ratio``: a detection is also admitted when its area is at most this
        share (> 0) of the track's largest area so far. A rebound regrows from a collapse
        minimum of a few pixels by far more than ``max_area_ratio`` in one frame, but stays
        below the bubble's maximum (the paper's rebounds: about a third of it); a blob of
        merged bubbles is usually larger. Default None: the ratio check alone.
    extent_column : str, optional
        With ``area_column`` and ``fragment_margin_px``: the detections' major-axis length
        [px] (e.g. ``major_axis_px``), which sets a track's extent for the fragment test.
    fragment_margin_px : float, optional
        With ``extent_column``: a detection that no track takes and that lies within
        ``L/2 + r + fragment_margin_px`` of a detection a track did take (L: that track's
        previous major axis, r: the detection's equivalent radius) is a fragment of the same
        bubble (a collapsing, spanwise-stretched bubble often segments into two lobes), if the
        two pieces are within a factor 3 in area and together at most 1.5 x the track's
        previous area (a small bubble passing a large region is no fragment). It starts no track: its area is added to the track's row of that frame and the centroid
        becomes the area-weighted one of the pieces; ``out.attrs['n_fragments']`` counts them.
        Default None: every unmatched detection starts a track.
    velocity_area_jump : float, optional
        With ``area_column``: a link whose relative area change
        ``|A_new - A_last| / min(A_new, A_last)`` exceeds this (> 0) does not update the
        velocity of a track that has measured one (a newborn's seeded velocity is only a prior
        and is always replaced), which keeps its previous value. The centroid of a bubble that
        merges into a blob, collapses into fragments or rebounds jumps with the shape, not
        with the flow; taking that jump as the velocity sends the prediction astray for the
        rest of a gap, where it can catch an unrelated bubble. Default None: every link
        updates it.
    gate : Gate, optional
        The gate as an object (``search_range_px``, ``gate_min_px``, ``gate_radius_factor``
        together); overrides those keywords.
    area_rule : AreaRule, optional
        The area check as an object (``max_area_ratio``, ``radius_slack_px``,
        ``rebound_area_share``); overrides those keywords. Only with ``area_column``.
    fragments : FragmentRule, optional
        Fragment absorption as an object (``fragment_margin_px`` and the area limits);
        overrides ``fragment_margin_px``. Needs ``area_column`` and ``extent_column``.

    ``predictor`` may also be a :class:`Predictor` (kind, ``initial_velocity_px`` and
    ``velocity_area_jump`` together), which overrides those keywords.

    Returns
    -------
    DataFrame
        A copy of ``detections`` (original index labels kept) with ``id_column`` (int track id,
        numbered by order of first appearance) and ``interpolated`` (bool, True for gap rows),
        sorted by (``t_column``, ``id_column``). Gap rows get new integer index labels after the
        largest existing one (or after ``len(detections)`` for a non-integer index).

    Notes
    -----
    Per frame the work is a k-d tree query of the gate and a linear assignment only over the
    non-trivial connected components of the candidate graph, so the cost grows like
    ``n log n`` in detections per frame. Rows are processed sorted by (frame, coordinates), so
    the result does not depend on the input row order, and only frame differences matter, so
    a constant offset of the frame numbers does not change it.

    Raises
    ------
    InputError
        Missing columns, non-numeric or non-finite coordinates, non-integer frames, a
        non-positive ``search_range_px``, a negative ``memory`` or an unknown ``predictor``.

    Examples
    --------
    Two bubbles convected at 5 px/frame, one missed in frame 2: the predictor keeps their
    identities and the gap is filled.

    >>> import pandas as pd
    >>> det = pd.DataFrame({"frame": [0, 0, 1, 1, 2, 3, 3],
    ...                     "x": [0.0, 3.0, 5.0, 8.0, 13.0, 15.0, 18.0],
    ...                     "y": [0.0, 6.0, 0.0, 6.0, 6.0, 0.0, 6.0]})
    >>> tr = link(det, search_range_px=4.0, memory=1, initial_velocity_px=(5.0, 0.0))
    >>> tr.groupby("bubble")["y"].first().tolist(), int(tr["interpolated"].sum())
    ([0.0, 6.0], 1)

    The same with the behaviours as objects:

    >>> tr2 = link(det, gate=Gate(4.0), memory=1,
    ...            predictor=Predictor("last_displacement", initial_velocity_px=(5.0, 0.0)))
    >>> tr2["bubble"].tolist() == tr["bubble"].tolist()
    True
    """
    _check_frame(detections, "detections")
    pos_columns = list(pos_columns)
    if not pos_columns:
        raise InputError("`pos_columns` must name at least one coordinate column")
    _check_columns(detections, pos_columns + [t_column], "detections")
    if gate is None:
        gate = Gate(search_range_px, gate_min_px, gate_radius_factor)
    try:
        search = float(gate.search_range_px)
    except (TypeError, ValueError):
        raise InputError(f"`search_range_px` must be a number [px], got "
                         f"{gate.search_range_px!r}") from None
    if not np.isfinite(search) or search <= 0:
        raise InputError(f"`search_range_px` must be > 0 and finite [px], got "
                         f"{gate.search_range_px!r}")
    gate = Gate(search, gate.min_px, gate.radius_factor)
    if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 0:
        raise InputError(f"`memory` must be an integer >= 0 [frames], got {memory!r}")
    if not isinstance(predictor, Predictor):
        if predictor not in PREDICTORS:
            raise InputError(f"`predictor` must be one of {PREDICTORS}, got {predictor!r}")
        predictor = Predictor(predictor, initial_velocity_px, velocity_area_jump)
    elif predictor.kind not in PREDICTORS:
        raise InputError(f"`predictor.kind` must be one of {PREDICTORS}, got {predictor.kind!r}")
    if id_column in detections.columns or "interpolated" in detections.columns:
        raise InputError(f"`detections` already has a '{id_column}' or 'interpolated' column; "
                         f"drop it or pass another `id_column`")

    iv = predictor.initial_velocity_px
    v0 = np.zeros(len(pos_columns)) if iv is None else np.asarray(iv, dtype=float).reshape(-1)
    if v0.shape != (len(pos_columns),) or not np.all(np.isfinite(v0)):
        raise InputError(f"`initial_velocity_px` must hold {len(pos_columns)} finite values "
                         f"[px/frame], one per pos column, got {iv!r}")
    radius = None
    if area_column is not None:
        _check_columns(detections, [area_column], "detections")
        area = _finite_column(detections, area_column, "detections")
        if np.any(area < 0):
            raise InputError(f"column '{area_column}' of `detections` holds negative areas")
        for name, v in (("gate_min_px", gate.min_px), ("gate_radius_factor", gate.radius_factor)):
            if not np.isfinite(v) or v < 0:
                raise InputError(f"`{name}` must be >= 0 and finite, got {v!r}")
        if gate.min_px <= 0 and gate.radius_factor <= 0:
            raise InputError("`gate_min_px` and `gate_radius_factor` cannot both be 0")
        gate = Gate(search, float(gate.min_px), float(gate.radius_factor))
        rule = area_rule or AreaRule(max_area_ratio, radius_slack_px, rebound_area_share)
        if rule.max_area_ratio is not None and not (np.isfinite(rule.max_area_ratio)
                                                    and rule.max_area_ratio > 1):
            raise InputError(f"`max_area_ratio` must be > 1, got {rule.max_area_ratio!r}")
        if not (np.isfinite(rule.radius_slack_px) and rule.radius_slack_px >= 0):
            raise InputError(f"`radius_slack_px` must be >= 0 and finite, got "
                             f"{rule.radius_slack_px!r}")
        vj = predictor.velocity_area_jump
        if vj is not None and not (np.isfinite(vj) and vj > 0):
            raise InputError(f"`velocity_area_jump` must be > 0, got {vj!r}")
        share = rule.rebound_area_share
        if share is not None and not (np.isfinite(share) and share > 0):
            raise InputError(f"`rebound_area_share` must be > 0, got {share!r}")
        area_rule = None if rule.max_area_ratio is None else AreaRule(
            float(rule.max_area_ratio), float(rule.radius_slack_px),
            None if share is None else float(share))
        predictor = Predictor(predictor.kind, predictor.initial_velocity_px,
                              None if vj is None else float(vj))
        radius = np.sqrt(area / np.pi)
    else:
        predictor = Predictor(predictor.kind, predictor.initial_velocity_px, None)
    extent = None
    margin = fragments.margin_px if fragments is not None else fragment_margin_px
    if margin is not None:
        if area_column is None or extent_column is None:
            raise InputError("`fragment_margin_px` needs `area_column` and `extent_column` (the "
                             "detections' major-axis length [px])")
        if not (np.isfinite(margin) and margin >= 0):
            raise InputError(f"`fragment_margin_px` must be >= 0 and finite, got {margin!r}")
        _check_columns(detections, [extent_column], "detections")
        extent = 0.5 * _finite_column(detections, extent_column, "detections")
        fragments = fragments or FragmentRule(float(margin))
    frames = _frames_column(detections, t_column, "detections")
    pos = np.column_stack([_finite_column(detections, c, "detections") for c in pos_columns])
    order = np.lexsort(tuple(pos[:, k] for k in range(pos.shape[1] - 1, -1, -1)) + (frames,))
    labels, gaps, frag = _link_sorted(
        frames[order], pos[order], memory=int(memory), gate=gate, predictor=predictor, v0=v0,
        area_rule=area_rule if radius is not None else None,
        radius=None if radius is None else radius[order],
        fragments=fragments, extent=None if extent is None else extent[order])
    sorted_df = detections.iloc[order].copy()
    sorted_df[id_column] = labels
    sorted_df["interpolated"] = False
    n_frag = int(frag.sum())
    if fill_gaps and gaps.shape[0]:
        gdf = _gap_rows(sorted_df.drop(columns="interpolated"), gaps, t_column, id_column)
        gdf["interpolated"] = True
        idx = sorted_df.index
        start = (int(idx.max()) + 1 if len(idx) and pd.api.types.is_integer_dtype(idx)
                 else len(idx))
        gdf.index = pd.RangeIndex(start, start + len(gdf))
        for col in sorted_df.columns:
            if sorted_df[col].dtype.kind in "iu" and col not in (t_column, id_column):
                sorted_df[col] = sorted_df[col].astype("Int64")
        out = pd.concat([sorted_df, gdf], axis=0)
        out[id_column] = out[id_column].astype(np.int64)
        out["interpolated"] = out["interpolated"].astype(bool)
    else:
        out = sorted_df
    if n_frag:
        out = _absorb_fragments(out, np.r_[frag, np.zeros(len(out) - len(frag), bool)],
                                area_column, list(pos_columns), t_column, id_column)
    key_t = out[t_column].to_numpy()
    key_id = out[id_column].to_numpy()
    out = out.iloc[np.lexsort((key_id, key_t))]
    out.attrs["n_fragments"] = n_frag
    return out


def _absorb_fragments(df, frag, area_column, pos_columns, t_column, id_column):
    """Add each fragment row's area to its track's row of the same frame, with the area-weighted
    centroid of the pieces, and drop the fragment rows."""
    ids = df[id_column].to_numpy(np.int64)
    fr = df[t_column].to_numpy(np.int64)
    main = np.flatnonzero(~frag)
    code = ids * (int(fr.max()) + 1) + fr
    o = np.argsort(code[main], kind="stable")
    sm = code[main][o]
    fj = np.flatnonzero(frag)
    at = main[o][np.minimum(np.searchsorted(sm, code[fj]), len(sm) - 1)]
    a = df[area_column].to_numpy(float).copy()
    num = {c: df[c].to_numpy(float) * a for c in pos_columns}
    np.add.at(a, at, a[fj])
    out = df.copy()
    for c in pos_columns:
        np.add.at(num[c], at, num[c][fj])
        out[c] = num[c] / np.where(a > 0, a, 1.0)
    out[area_column] = a.astype(df[area_column].dtype, copy=False) \
        if df[area_column].dtype.kind == "f" else a
    return out.iloc[np.flatnonzero(~frag)]


# ----------------------------------------------------------------------------- classification
def classify_tracks(tracks, *, min_length=8, max_area_jump=0.5, neighbour_px=30.0,
                    event_frames=2, area_column="area_px", pos_columns=("x", "y"),
                    t_column="frame", id_column="bubble", contact_margin_px=None,
                    partner_area_ratio=None):
    """Classify tracks as single bubbles, merges, splits or short tracks.

    A merge leaves a signature: one track ends and, within ``event_frames`` frames and
    ``neighbour_px`` of its last position, a neighbour's area jumps up. A split is the mirror
    image: a track's area drops while a new track starts next to it.

    Parameters
    ----------
    tracks : DataFrame
        Output of :func:`link` (``interpolated`` rows, if any, are ignored), with an area
        column [px or mm2].
    min_length : int
        Tracks with fewer detected (non-interpolated) frames are ``'short'`` [frames].
    max_area_jump : float
        Relative area jump ``|A_k - A_{k-1}| / min(A_k, A_{k-1})`` between consecutive
        detections of a track above which the step is an area jump [-].
    neighbour_px : float
        Distance between the jump and the ending / starting track [same unit as positions].
    event_frames : int
        Largest frame difference between the area jump and the other track's end / start.
    area_column, pos_columns, t_column, id_column : str
        Column names.
    contact_margin_px : float, optional
        Size-aware neighbourhood (areas in px2 of the same pixels as the positions): the other
        track must also lie within ``r_a + r_b + contact_margin_px`` of the jump, ``r`` the
        equivalent radii ``sqrt(area / pi)`` of the two objects there, i.e. the two must
        (nearly) touch. Default None: ``neighbour_px`` only.
    partner_area_ratio : float, optional
        The other track must be able to explain the jump: its area there (last for a merge,
        first for a split) within ``[|dA| / ratio, ratio * |dA|]`` of the area change ``dA``
        (> 1). A collapsing bubble shrinks fast, and the birth of an unrelated small bubble
        next to it is then no split. Default None: no check.

    Returns
    -------
    DataFrame
        One row per track: ``id_column``, ``kind`` in {'single', 'merge', 'split', 'short'},
        ``reason`` (text), ``partner`` (id of the other track of the merge/split, -1 if none),
        ``n_frames``, ``first_frame``, ``last_frame``, ``max_area``. Merge/split take
        precedence over short. Both tracks of a merge (the absorbed one and the survivor) are
        ``'merge'``, both of a split ``'split'``. ``DataFrame.attrs['counts']`` holds the count
        per kind.
    """
    _check_frame(tracks, "tracks")
    pos_columns = list(pos_columns)
    _check_columns(tracks, [id_column, t_column, area_column] + pos_columns, "tracks")
    for name, v in (("min_length", min_length), ("event_frames", event_frames)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InputError(f"`{name}` must be an integer >= 0, got {v!r}")
    for name, v in (("max_area_jump", max_area_jump), ("neighbour_px", neighbour_px)):
        if not np.isfinite(v) or v <= 0:
            raise InputError(f"`{name}` must be > 0 and finite, got {v!r}")
    if contact_margin_px is not None and not (np.isfinite(contact_margin_px)
                                              and contact_margin_px >= 0):
        raise InputError(f"`contact_margin_px` must be >= 0 and finite, got {contact_margin_px!r}")
    if partner_area_ratio is not None and not (np.isfinite(partner_area_ratio)
                                               and partner_area_ratio > 1):
        raise InputError(f"`partner_area_ratio` must be > 1, got {partner_area_ratio!r}")
    df = tracks
    if "interpolated" in df.columns:
        df = df[~df["interpolated"].to_numpy(dtype=bool)]
    tid = df[id_column].to_numpy(dtype=np.int64)
    fr = _frames_column(df, t_column, "tracks")
    area = _finite_column(df, area_column, "tracks")
    pos = np.column_stack([_finite_column(df, c, "tracks") for c in pos_columns])
    o = np.lexsort((fr, tid))
    tid, fr, area, pos = tid[o], fr[o], area[o], pos[o]

    ids, first_i, counts = np.unique(tid, return_index=True, return_counts=True)
    last_i = first_i + counts - 1
    n = ids.size
    kind = np.full(n, "single", dtype=object)
    reason = np.full(n, "", dtype=object)
    partner = np.full(n, -1, dtype=np.int64)

    same = np.r_[False, tid[1:] == tid[:-1]]
    prev_a = np.r_[np.nan, area[:-1]]
    rel = np.abs(area - prev_a) / np.minimum(area, prev_a)
    jump = same & (rel > max_area_jump)
    up = np.flatnonzero(jump & (area > prev_a))
    down = np.flatnonzero(jump & (area < prev_a))
    slot = np.searchsorted(ids, tid)

    def _pair(ev, other_rows, label):
        if ev.size == 0 or other_rows.size == 0:
            return
        sdm = cKDTree(pos[ev]).sparse_distance_matrix(cKDTree(pos[other_rows]), neighbour_px,
                                                      output_type="ndarray")
        e = ev[sdm["i"]]
        r = other_rows[sdm["j"]]
        if label == "merge":   # the other track ended 1..event_frames frames before the jump
            dfr = fr[e] - fr[r]
            ok = (dfr >= 1) & (dfr <= event_frames)
        else:                  # the other track started within event_frames of the drop
            ok = np.abs(fr[r] - fr[e]) <= event_frames
        ok &= tid[e] != tid[r]
        if contact_margin_px is not None:
            rad = lambda k: np.sqrt(np.maximum(area[k], 0.0) / np.pi)
            dist = np.linalg.norm(pos[e] - pos[r], axis=1)
            ok &= dist <= rad(e) + rad(r) + contact_margin_px
        if partner_area_ratio is not None:
            da = np.abs(area[e] - prev_a[e])
            ok &= (area[r] >= da / partner_area_ratio) & (area[r] <= da * partner_area_ratio)
        for ee, rr in zip(e[ok], r[ok]):
            a, b = slot[ee], slot[rr]
            for s_, p_ in ((a, b), (b, a)):
                if kind[s_] == "single":
                    kind[s_] = label
                    partner[s_] = ids[p_]
            verb = "up" if label == "merge" else "down"
            reason[a] = f"area jump {verb} at frame {fr[ee]} next to track {ids[b]}"
            reason[b] = (f"ended next to track {ids[a]}, whose area then jumped up"
                         if label == "merge" else
                         f"started next to track {ids[a]}, whose area dropped")

    _pair(up, last_i, "merge")
    _pair(down, first_i, "split")
    short = (counts < min_length) & (kind == "single")
    kind[short] = "short"
    reason[short] = [f"{c} frames < min_length={min_length}" for c in counts[short]]
    reason[kind == "single"] = "no merge/split signature, long enough"
    max_area = np.maximum.reduceat(area, first_i) if n else np.empty(0)
    out = pd.DataFrame({id_column: ids, "kind": kind.astype(str), "reason": reason.astype(str),
                        "partner": partner, "n_frames": counts, "first_frame": fr[first_i],
                        "last_frame": fr[last_i], "max_area": max_area})
    out.attrs["counts"] = {k: int((out["kind"] == k).sum())
                           for k in ("single", "merge", "split", "short")}
    return out


# ----------------------------------------------------------------------------- filters
def _real_rows(tracks):
    if "interpolated" in tracks.columns:
        return tracks[~tracks["interpolated"].to_numpy(bool)]
    return tracks


def free_tracks(classes, tracks, *, min_max_area, area_column="area_mm2", id_column="bubble",
                kind="single"):
    """Tracks of kind ``kind`` whose largest area stays below ``min_max_area``: free bubbles off
    the wall and clutter, which have no growth-collapse life cycle (§4.2).

    A filter in the manner of ``trackpy.filter_stubs``, marking instead of dropping.

    Parameters
    ----------
    classes : DataFrame
        One row per track (:func:`classify_tracks`): ``id_column``, ``kind``.
    tracks : DataFrame
        Track rows (:func:`link`) with ``area_column``; ``interpolated`` rows are ignored.
    min_max_area : float
        Smallest accepted largest area [unit of ``area_column``].
    area_column, id_column, kind : str
        Column names and the kind the filter applies to.

    Returns
    -------
    (len(classes),) bool ndarray
        True for the rows of ``classes`` that are free bubbles.

    Examples
    --------
    >>> import pandas as pd
    >>> tr = pd.DataFrame({"bubble": [0, 0, 1, 1], "area_mm2": [1.0, 2.0, 5.0, 9.0]})
    >>> cls = pd.DataFrame({"bubble": [0, 1], "kind": ["single", "single"]})
    >>> free_tracks(cls, tr, min_max_area=3.0).tolist()
    [True, False]
    """
    _check_columns(tracks, [id_column, area_column], "tracks")
    amax = _real_rows(tracks).groupby(id_column)[area_column].max()
    small = amax.index[amax < min_max_area]
    return ((classes["kind"] == kind) & classes[id_column].isin(small)).to_numpy(bool)


def border_tracks(classes, tracks, *, border_column="touches_border", id_column="bubble",
                  kinds=("single", "short")):
    """Tracks of ``kinds`` with a detection flagged in ``border_column`` (a bubble entering or
    leaving the image: its areas are cut).

    Returns
    -------
    (len(classes),) bool ndarray

    Examples
    --------
    >>> import pandas as pd
    >>> tr = pd.DataFrame({"bubble": [0, 0, 1], "touches_border": [False, True, False]})
    >>> cls = pd.DataFrame({"bubble": [0, 1], "kind": ["single", "single"]})
    >>> border_tracks(cls, tr).tolist()
    [True, False]
    """
    _check_columns(tracks, [id_column, border_column], "tracks")
    real = _real_rows(tracks)
    ids = np.unique(real.loc[real[border_column].astype(bool).to_numpy(), id_column])
    return (classes[id_column].isin(ids).to_numpy() & classes["kind"].isin(list(kinds)).to_numpy())


def incomplete_tracks(classes, tracks, *, max_end_fraction, max_start_x_c=None,
                      margin_frames=0, area_column="area_px", x_c_column="x_c",
                      t_column="frame", id_column="bubble", kind="single"):
    """Tracks of kind ``kind`` whose life was cut.

    A bubble's life begins and ends below the detection limit (inception, final collapse), so
    a track whose first or last detected area exceeds ``max_end_fraction`` x its largest one
    was cut (by a merge or split the classification missed, a tracking loss); a life begins at
    inception near the leading edge, so a track first seen downstream of ``max_start_x_c``
    (when ``tracks`` has ``x_c_column``) is the continuation of a lost one; tracks seen within
    ``margin_frames`` of the first or last frame of ``tracks`` may be cut by the video's ends.

    Parameters
    ----------
    classes : DataFrame
        One row per track: ``id_column``, ``kind``.
    tracks : DataFrame
        Track rows with ``t_column``, ``area_column`` (and ``x_c_column``); interpolated rows
        are ignored.
    max_end_fraction : float
        Largest first or last area as a share of the track's largest [-].
    max_start_x_c : float, optional
        Most downstream first position [x/c] (None: not tested).
    margin_frames : int
        Frames at either end of the video whose tracks count as cut.

    Returns
    -------
    (len(classes),) bool ndarray
        True for the rows of ``classes`` whose life was cut.

    Examples
    --------
    >>> import pandas as pd
    >>> tr = pd.DataFrame({"bubble": [0, 0, 0, 1, 1, 1, 2, 2],
    ...                    "frame": [5, 6, 7, 5, 6, 7, 0, 9],
    ...                    "area_px": [1.0, 9.0, 1.0, 8.0, 9.0, 1.0, 3.0, 3.0]})
    >>> cls = pd.DataFrame({"bubble": [0, 1, 2], "kind": ["single", "single", "merge"]})
    >>> incomplete_tracks(cls, tr, max_end_fraction=0.35).tolist()
    [False, True, False]
    """
    _check_columns(tracks, [id_column, t_column, area_column], "tracks")
    real = _real_rows(tracks).sort_values([id_column, t_column])
    g = real.groupby(id_column)[area_column]
    amax, a0, a1 = g.max(), g.first(), g.last()
    cut = set(amax.index[(a0 > max_end_fraction * amax) | (a1 > max_end_fraction * amax)])
    if max_start_x_c is not None and x_c_column in real.columns:
        x0 = real.groupby(id_column)[x_c_column].first()
        cut |= set(x0.index[x0 > max_start_x_c])
    first, last = int(real[t_column].min()), int(real[t_column].max())
    fr = real.groupby(id_column)[t_column]
    video_end = set(fr.min().index[(fr.min() <= first + margin_frames)
                                   | (fr.max() >= last - margin_frames)])
    return ((classes["kind"] == kind) & classes[id_column].isin(cut | video_end)).to_numpy(bool)


def relabel_tracks(classes, tracks, mask, *, kind, reason, id_column="bubble"):
    """Give the tracks of ``mask`` (rows of ``classes``) a new ``kind`` and ``reason``.

    Returns
    -------
    (classes, tracks) : copies, the kind of every track row following its class.
    """
    cls = classes.copy()
    m = np.asarray(mask, bool)
    cls.loc[m, "kind"] = kind
    cls.loc[m, "reason"] = reason
    tr = tracks.copy()
    tr["kind"] = tr[id_column].map(dict(zip(cls[id_column], cls["kind"]))).astype(str)
    return cls, tr


def kind_counts(classes, kinds) -> dict:
    """``{kind: number of tracks}`` for each of ``kinds`` (0 when absent)."""
    return {k: int((classes["kind"] == k).sum()) for k in kinds}


# ----------------------------------------------------------------------------- per-track tables
def track_isolation_px(tracks, ids, *, pos_columns=("x_px", "y_px"), area_column="area_px",
                       t_column="frame", id_column="bubble") -> pd.Series:
    """Per track of ``ids``: the smallest gap [px] between its detections and any other
    detection of the same frame over its life (centre distance minus both equivalent radii;
    the 8 nearest neighbours are searched).

    Returns
    -------
    Series indexed by track id [px] (inf without a neighbour).
    """
    real = _real_rows(tracks)
    P = real[list(pos_columns)].to_numpy(float)
    r = np.sqrt(np.maximum(real[area_column].to_numpy(float), 1.0) / np.pi)
    big = 1e6
    tree = cKDTree(np.column_stack([P, real[t_column].to_numpy(float) * big]))
    bub = real[id_column].to_numpy()
    sel = np.flatnonzero(np.isin(bub, np.asarray(list(ids))))
    gap = np.full(len(real), np.inf)
    if sel.size and len(real) > 1:
        q = np.column_stack([P[sel], real[t_column].to_numpy(float)[sel] * big])
        d, k = tree.query(q, k=min(8, len(real)))
        d, k = np.atleast_2d(d), np.atleast_2d(k)
        ok = (k < len(real)) & (d < big / 2)
        kk = np.where(ok, k, 0)
        other = ok & (bub[kk] != bub[sel][:, None])
        g = np.where(other, d - r[sel][:, None] - r[kk], np.inf)
        gap[sel] = g.min(axis=1)
    return pd.Series(gap[sel], index=bub[sel]).groupby(level=0).min()


def structure_table(tracks: pd.DataFrame, *, fps: float) -> pd.DataFrame:
    """One row per track, whatever its kind: the per-structure numbers of a video where few
    objects are single bubbles (sheet and cloud cavitation), in the run's units.

    Parameters
    ----------
    tracks : DataFrame
        Stage 05's tracks (``bubble``, ``frame``, ``kind``, ``interpolated``, ``area_px``,
        ``x_px``, ``y_px``, and ``area_mm2`` / ``x_mm`` / ``x_c`` when scaled).
    fps : float
        Frame rate [1/s].

    Returns
    -------
    DataFrame indexed by ``bubble``: ``kind``, ``first_frame``, ``n_frames`` (detected),
    ``lifetime_s`` [s], ``max_area_px`` [px2] (and ``max_area_mm2`` [mm2]),
    ``frame_of_max``, ``x_first_px`` / ``x_last_px`` [px] (and ``x_c_first`` / ``x_c_last``
    [-]), ``speed_px_s`` [px/s] (and ``speed_m_s`` [m/s]): the mean centroid speed from the
    first to the last detection.
    """
    real = tracks[~tracks["interpolated"].to_numpy(bool)].sort_values(["bubble", "frame"])
    if not len(real):
        return pd.DataFrame(columns=["kind", "first_frame", "n_frames", "lifetime_s",
                                     "max_area_px", "frame_of_max", "x_first_px", "x_last_px",
                                     "speed_px_s"]).rename_axis("bubble")
    g = real.groupby("bubble", sort=True)
    first, last = g.first(), g.last()
    dt = (last["frame"] - first["frame"]).to_numpy(float) / float(fps)
    imax = g["area_px"].idxmax()
    out = pd.DataFrame({
        "kind": first["kind"], "first_frame": first["frame"].astype(int),
        "n_frames": g.size(), "lifetime_s": dt,
        "max_area_px": g["area_px"].max(),
        "frame_of_max": real.loc[imax.values, "frame"].to_numpy(),
        "x_first_px": first["x_px"], "x_last_px": last["x_px"]})
    d_px = np.hypot(last["x_px"] - first["x_px"], last["y_px"] - first["y_px"]).to_numpy(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["speed_px_s"] = np.where(dt > 0, d_px / np.where(dt > 0, dt, 1.0), np.nan)
    if "area_mm2" in real.columns:
        out["max_area_mm2"] = g["area_mm2"].max()
    if "x_c" in real.columns:
        out["x_c_first"], out["x_c_last"] = first["x_c"], last["x_c"]
    if "x_mm" in real.columns:
        d_mm = np.hypot(last["x_mm"] - first["x_mm"], last["y_mm"] - first["y_mm"]).to_numpy(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["speed_m_s"] = np.where(dt > 0, 1e-3 * d_mm / np.where(dt > 0, dt, 1.0), np.nan)
    return out


# ----------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class TrackingScores:
    """Quality of a linking against ground truth (see :func:`tracking_scores`)."""

    completeness: float
    purity: float
    id_switches: int
    n_tracks: int
    n_true: int
    n_detections: int

    def as_dict(self):
        return asdict(self)


def tracking_scores(tracks, truth_id_column, *, id_column="bubble", t_column="frame"):
    """Score a linking against true bubble identities.

    Only real detections are scored (``interpolated`` rows are dropped) and only rows with a
    valid truth id (not NaN, >= 0; NaN/negative marks clutter).

    Definitions, with ``N`` the number of scored detections:

    - completeness = sum over true bubbles T of ``|T ∩ D(T)|`` / N, where D(T) is T's dominant
      track (the track holding most of T's detections). 1 means every true bubble is one track.
    - purity = sum over tracks K of ``|K ∩ G(K)|`` / N, where G(K) is K's dominant true bubble.
      1 means no track mixes bubbles.
    - id_switches = number of consecutive detection pairs along each true trajectory (in frame
      order) whose track ids differ: each fragmentation or swap counts once per change.
    - n_tracks, n_true: number of distinct tracks / true bubbles among the scored rows.

    Parameters
    ----------
    tracks : DataFrame
        Output of :func:`link` with a truth column.
    truth_id_column : str
        Column with the true bubble id.
    id_column, t_column : str
        Track id and frame columns.

    Returns
    -------
    TrackingScores
    """
    _check_frame(tracks, "tracks")
    _check_columns(tracks, [truth_id_column, id_column, t_column], "tracks")
    df = tracks
    if "interpolated" in df.columns:
        df = df[~df["interpolated"].to_numpy(dtype=bool)]
    truth = pd.to_numeric(df[truth_id_column], errors="coerce").to_numpy(dtype=float)
    keep = np.isfinite(truth) & (truth >= 0)
    truth = truth[keep].astype(np.int64)
    trk = df[id_column].to_numpy(dtype=np.int64)[keep]
    fr = _frames_column(df, t_column, "tracks")[keep]
    n = truth.size
    if n == 0:
        raise InputError(f"`tracks` has no row with a valid '{truth_id_column}' to score")
    pairs = pd.DataFrame({"T": truth, "K": trk}).value_counts()
    comp = pairs.groupby(level="T").max().sum() / n
    pur = pairs.groupby(level="K").max().sum() / n
    o = np.lexsort((fr, truth))
    t_o, k_o = truth[o], trk[o]
    sw = int(np.sum((t_o[1:] == t_o[:-1]) & (k_o[1:] != k_o[:-1])))
    return TrackingScores(completeness=float(comp), purity=float(pur), id_switches=sw,
                          n_tracks=int(np.unique(trk).size), n_true=int(np.unique(truth).size),
                          n_detections=int(n))
