"""Per-bubble key events and the features of Table 4, their distributions and correlations (§4.2).

Key events of one bubble's life (Fig. 14): first detection, maximum extension, first collapse,
maximum of the rebound (if any) and disappearance. From them, Table 4:

=====================  ======================================================================
``max_area_mm2``       maximum cavity extension
``max_rebound_area_mm2``  maximum area of the rebound (0 where no rebound)
``growth_time_s``      first detection -> maximum
``collapse_time_s``    maximum -> first collapse
``rebound_time_s``     first collapse -> rebound maximum (0 where no rebound)
``lifetime_s``         first -> last detection
``growth_slope_mm2_s`` slope of a straight-line fit of area against time during growth
``speed_m_s``          mean convection speed from the centroid displacement, reliable part only
=====================  ======================================================================

The same events along the chord for the R-P comparison (notebook 06, Fig. 13): a track table
tidied by :func:`validate_tracks`, each curve's events (:func:`curve_events`,
:func:`measured_events`), the bubbles whose whole first life was seen (:func:`select_complete`),
the median curve (:func:`median_curve`), the Fig. 13(b) normalisation (:func:`normalise`) and the
bubbles' speeds (:func:`measured_speeds`). :func:`key_events` is the one event finder behind both.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import pandas as pd

from . import robust
from . import rp as _rp
from .errors import InputError

log = logging.getLogger(__name__)

__all__ = ["KeyEvents", "key_events", "area_noise", "rebound_count", "speed_curve", "bubble_features", "correlations",
           "correlation_matrix", "distribution_summary", "FEATURE_COLUMNS",
           "TRACK_COLUMNS", "SPEED_COLUMNS", "validate_tracks", "curve_events", "measured_events",
           "select_complete", "measured_speeds", "median_curve", "normalise"]

FEATURE_COLUMNS = ("max_area_mm2", "max_rebound_area_mm2", "growth_time_s", "collapse_time_s",
                   "rebound_time_s", "lifetime_s", "growth_slope_mm2_s", "speed_m_s")


# ----------------------------------------------------------------------------- helpers
def _as_1d(x, name):
    try:
        a = np.asarray(x, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"`{name}` must be a numeric 1-D array") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"`{name}` holds NaN/inf values; drop those samples first")
    return a


def _check_columns(df, columns, argname):
    if not isinstance(df, pd.DataFrame):
        raise InputError(f"`{argname}` must be a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(f"`{argname}` lacks column(s) {missing}; it has {list(df.columns)}. "
                         f"Rename the columns or pass the matching `*_column` option.")


def _smooth(a, n):
    if n <= 1:
        return a
    k = np.ones(n) / n
    pad = n // 2
    ap = np.pad(a, pad, mode="edge")
    return np.convolve(ap, k, mode="valid")[: a.size]


def area_noise(area_mm2):
    """Robust noise model of a track's area from its own second differences [mm2].

    For a smooth curve plus white noise of deviation s, the second difference has the deviation
    ``s sqrt(6)``; its median absolute deviation (times 1.4826) is insensitive to the few large
    second differences at the maximum and the collapse. Segmentation noise grows with the size of
    the bubble (its perimeter), so the model is ``s(A) = s_abs + s_rel A``: ``s_abs`` from the
    smaller half of the samples, ``s_rel`` from the relative second differences of the larger
    half. Non-finite and non-positive samples (gaps, undetected frames) are dropped first.

    Parameters
    ----------
    area_mm2 : array_like
        Areas in frame order [mm2].

    Returns
    -------
    (float, float)
        ``(s_abs, s_rel)``: absolute [mm2] and relative [-] noise (0, 0 for fewer than 8
        detected samples).
    """
    a = np.asarray(area_mm2, float)
    a = a[np.isfinite(a) & (a > 0)]
    if a.size < 8:
        return 0.0, 0.0
    d2 = np.diff(a, 2)
    mid = a[1:-1]
    k = 1.4826 / np.sqrt(6.0)
    small = mid <= np.median(mid)
    mad = lambda v: float(np.median(np.abs(v - np.median(v))))   # noqa: E731
    s_abs = k * mad(d2[small])
    s_rel = k * mad(d2[~small] / mid[~small]) if (~small).sum() >= 3 else 0.0
    return s_abs, s_rel


def rebound_count(area_mm2, *, k_noise=4.0, min_share=0.05, min_samples=2):
    """Rebounds of one track counted from measured regrowth above its own noise.

    A rebound is a minimum after the maximum followed by a *regrowth*: the area rises above that
    minimum by more than ``max(k_noise * hypot(s(A_min), s(A)), min_share * max area)`` (the noise
    model ``s(A)`` of :func:`area_noise`), after it had fallen by more than the same threshold
    from the previous peak, each for ``min_samples`` samples. Gaps,
    NaN and zero areas (undetected frames) are dropped before: a bubble that is not seen is not a
    minimum, so detection gaps cannot invent rebounds.

    Parameters
    ----------
    area_mm2 : array_like
        Areas in frame order [mm2] (NaN / 0 where not detected).
    k_noise : float, optional
        Regrowth threshold in units of the track's area noise [-].
    min_share : float, optional
        Smallest regrowth as a share of the track's maximum area [-].
    min_samples : int, optional
        The fall and the regrowth must each hold for this many consecutive detected samples: a
        single frame in which part of the bubble was missed is not a collapse and a rebound.

    Returns
    -------
    dict
        ``n_rebounds`` (int), ``i_collapse`` (index into ``area_mm2`` of the first collapse
        minimum, None without a rebound), ``i_rebounds`` (indices of the rebound maxima),
        ``threshold_mm2`` (at the maximum) and ``noise_mm2`` (noise at the maximum area).
    """
    a_all = np.asarray(area_mm2, float)
    idx = np.flatnonzero(np.isfinite(a_all) & (a_all > 0))
    out = {"n_rebounds": 0, "i_collapse": None, "i_rebounds": [], "threshold_mm2": np.nan,
           "noise_mm2": np.nan}
    if idx.size < 3:
        return out
    a = a_all[idx]
    s_abs, s_rel = area_noise(a)
    floor = min_share * float(a.max())

    def thr_of(u, v):            # a change from level u to level v is real above this [mm2]
        return max(k_noise * np.hypot(s_abs + s_rel * u, s_abs + s_rel * v), floor)
    out["threshold_mm2"] = float(thr_of(a.max(), a.max()))
    out["noise_mm2"] = float(s_abs + s_rel * a.max())
    i_max = int(np.argmax(a))
    # hysteresis walk over the track's samples after its maximum (tens of samples per track)
    peak, i_peak = a[i_max], i_max
    low, i_low = np.inf, None
    falling_seen = False
    rebounds, first_col = [], None
    m = max(int(min_samples), 1)
    for i in range(i_max + 1, a.size):
        v = a[i]
        win = a[i:i + m]                           # a fall / regrowth must last m samples
        if not falling_seen:
            hi_w = float(win.max())
            if win.size == m and hi_w <= peak - thr_of(peak, hi_w):
                falling_seen, low, i_low = True, hi_w, i + int(np.argmin(win))
            elif v > peak:
                peak, i_peak = v, i
            continue
        lo_w = float(win.min())
        level = float(win.max()) if win.size == m else v   # the level held for m samples
        if level < low:
            low, i_low = level, i + int(np.argmin(win))
        elif win.size == m and lo_w >= low + thr_of(low, lo_w):   # regrowth: a rebound
            if first_col is None:
                first_col = i_low
            rebounds.append(i)
            falling_seen, peak, i_peak = False, v, i
    # each rebound's maximum: the largest sample before the next fall (or the end)
    peaks = []
    for k, i0 in enumerate(rebounds):
        i1 = rebounds[k + 1] if k + 1 < len(rebounds) else a.size
        seg = a[i0:i1]
        run = np.maximum.accumulate(seg)
        stop = np.flatnonzero(seg <= run - k_noise * np.sqrt(2) * (s_abs + s_rel * run))
        seg_end = i0 + (stop[0] if stop.size else seg.size)
        peaks.append(i0 + int(np.argmax(a[i0:seg_end])))
    out["n_rebounds"] = len(rebounds)
    out["i_collapse"] = int(idx[first_col]) if first_col is not None else None
    out["i_rebounds"] = [int(idx[p]) for p in peaks]
    return out


def _refine(t, a, i):
    """Parabolic refinement of a sampled extremum at index ``i`` -> (t, value)."""
    if i <= 0 or i >= a.size - 1:
        return float(t[i]), float(a[i])
    t0, t1, t2 = t[i - 1:i + 2]
    y0, y1, y2 = a[i - 1:i + 2]
    # vertex of the parabola through the three points (non-uniform spacing allowed)
    d = (t0 - t1) * (t0 - t2) * (t1 - t2)
    A = (t2 * (y1 - y0) + t1 * (y0 - y2) + t0 * (y2 - y1)) / d
    B = (t2 ** 2 * (y0 - y1) + t1 ** 2 * (y2 - y0) + t0 ** 2 * (y1 - y2)) / d
    if A == 0:
        return float(t1), float(y1)
    tv = -B / (2 * A)
    if not (t0 <= tv <= t2):
        return float(t1), float(y1)
    C = y1 - A * t1 ** 2 - B * t1
    return float(tv), float(A * tv ** 2 + B * tv + C)


def _trough_events(a, i_max, prominence_ratio, rebound_ratio):
    """``trough`` rule of :func:`key_events`: (index of the first collapse or None, index of the
    first rebound maximum or None)."""
    from scipy.signal import find_peaks

    amax = float(a[i_max])
    if amax <= 0:
        return None, None
    prom = prominence_ratio * amax
    peaks = find_peaks(np.concatenate([[0.0], a, [0.0]]), prominence=prom)[0] - 1   # ends can peak
    troughs = find_peaks(-a, prominence=prom)[0]
    troughs = troughs[troughs > i_max]
    zeros = np.flatnonzero((a <= 0) & (np.arange(a.size) > i_max))
    cand = [c for c in (troughs[:1], zeros[:1]) if c.size]
    if not cand:
        return None, None
    ic = int(min(c[0] for c in cand))
    reb = peaks[(peaks > ic) & (a[np.clip(peaks, 0, a.size - 1)] >= rebound_ratio * amax)]
    return ic, (int(reb[0]) if reb.size else None)


# ----------------------------------------------------------------------------- key events
@dataclass(frozen=True)
class KeyEvents:
    """Key instants of one bubble's life [s] and the areas there [mm2].

    ``t_rebound_s`` is NaN and ``area_rebound_mm2`` 0 when ``has_rebound`` is False.
    """

    t_start_s: float
    t_max_s: float
    area_max_mm2: float
    t_collapse_s: float
    area_collapse_mm2: float
    has_rebound: bool
    t_rebound_s: float
    area_rebound_mm2: float
    t_end_s: float


def key_events(t_s, area_mm2, *, smooth=1, rebound_prominence=0.05, refine=True,
               collapse="running_min", prominence_ratio=0.05):
    """Find the key events of one bubble's life cycle: the one event finder of cavilib.

    Stage 05's features (Table 4, Fig. 14) use the default collapse rule; stage 06's curves along
    the chord (:func:`curve_events`, Fig. 13) the ``trough`` rule.

    Parameters
    ----------
    t_s : array_like
        Sample times [s], strictly increasing.
    area_mm2 : array_like
        Cavity area at each sample [mm2] (any area unit works; values come back in it).
    smooth : int
        Width of a centred moving average applied to the area before the search [samples];
        1 = none. Reported areas are read on the smoothed curve.
    rebound_prominence : float
        A rebound exists when, after the maximum, the area rises above its running minimum by
        more than ``rebound_prominence * max area`` [-]. The first collapse is then the minimum
        before that rise; the rebound maximum is the largest area after the first collapse.
        Without a rebound the first collapse is the minimum after the maximum (usually the last
        sample, the disappearance).
    refine : bool
        Refine the maximum, collapse and rebound instants and values by a parabola through the
        sample and its two neighbours (sub-frame accuracy).
    collapse : {'running_min', 'trough'}
        ``running_min``: the rule of ``rebound_prominence`` above. ``trough``: the first collapse
        is the first trough after the maximum with a prominence of at least
        ``prominence_ratio * max area`` (:func:`scipy.signal.find_peaks`, so that pixel noise
        makes no events) or the first zero area after the maximum, whichever comes first; NaN
        (``t_collapse_s``) when there is neither. The rebound is then the first peak after the
        collapse of that prominence and larger than ``rebound_prominence * max area``.
    prominence_ratio : float
        Smallest prominence of a trough or peak of the ``trough`` rule, a share of the maximum
        area [-].

    Returns
    -------
    KeyEvents

    Raises
    ------
    InputError
        Fewer than 3 samples, mismatched lengths, non-increasing times, NaNs, bad options.
    """
    t = _as_1d(t_s, "t_s")
    a = _as_1d(area_mm2, "area_mm2")
    if t.size != a.size:
        raise InputError(f"`t_s` ({t.size}) and `area_mm2` ({a.size}) differ in length")
    if t.size < 3:
        raise InputError(f"a life cycle needs >= 3 samples, got {t.size}")
    if np.any(np.diff(t) <= 0):
        raise InputError("`t_s` must be strictly increasing; sort the samples by time")
    if isinstance(smooth, bool) or not isinstance(smooth, (int, np.integer)) or smooth < 1:
        raise InputError(f"`smooth` must be an integer >= 1 [samples], got {smooth!r}")
    lo_ok = rebound_prominence >= 0 if collapse == "trough" else rebound_prominence > 0
    if not (lo_ok and rebound_prominence < 1):
        raise InputError(f"`rebound_prominence` must be in (0, 1) ([0, 1) with collapse='trough'), "
                         f"got {rebound_prominence!r}")
    if collapse not in ("running_min", "trough"):
        raise InputError(f"`collapse` must be 'running_min' or 'trough', got {collapse!r}")
    s = _smooth(a, int(smooth))
    ref = _refine if refine else (lambda tt, aa, i: (float(tt[i]), float(aa[i])))
    i_max = int(np.argmax(s))
    t_max, a_max = ref(t, s, i_max)
    if collapse == "trough":
        i_col, i_reb = _trough_events(s, i_max, prominence_ratio, rebound_prominence)
        t_col, a_col = ref(t, s, i_col) if i_col is not None else (float("nan"), float("nan"))
        t_reb, a_reb = ref(t, s, i_reb) if i_reb is not None else (float("nan"), 0.0)
        return KeyEvents(t_start_s=float(t[0]), t_max_s=t_max, area_max_mm2=a_max,
                         t_collapse_s=t_col, area_collapse_mm2=a_col, has_rebound=i_reb is not None,
                         t_rebound_s=t_reb, area_rebound_mm2=a_reb, t_end_s=float(t[-1]))
    post = s[i_max:]
    run_min = np.minimum.accumulate(post)
    rise = post - run_min
    above = np.flatnonzero(rise > rebound_prominence * a_max)
    if above.size:
        k = int(above[0])
        i_col = i_max + int(np.argmin(post[:k]))
        i_reb = i_col + int(np.argmax(s[i_col:]))
        t_col, a_col = ref(t, s, i_col)
        t_reb, a_reb = ref(t, s, i_reb)
        has = True
    else:
        i_col = i_max + int(np.argmin(post))
        t_col, a_col = ref(t, s, i_col)
        t_reb, a_reb, has = float("nan"), 0.0, False
    return KeyEvents(t_start_s=float(t[0]), t_max_s=t_max, area_max_mm2=a_max,
                     t_collapse_s=t_col, area_collapse_mm2=a_col, has_rebound=has,
                     t_rebound_s=t_reb, area_rebound_mm2=a_reb, t_end_s=float(t[-1]))


# ----------------------------------------------------------------------------- speed
def _positions_mm(life, pos_columns, chord_mm, argname):
    if pos_columns is None:
        if "x_mm" in life.columns:
            pos_columns = ["x_mm"] + (["y_mm"] if "y_mm" in life.columns else [])
        elif "x_c" in life.columns:
            pos_columns = ["x_c"]
        else:
            raise InputError(f"`{argname}` needs a position column: 'x_mm' (and optionally "
                             f"'y_mm') [mm] or 'x_c' [chord fraction], or pass `pos_columns`")
    pos_columns = list(pos_columns)
    _check_columns(life, pos_columns, argname)
    p = np.column_stack([_as_1d(life[c].to_numpy(), c) for c in pos_columns])
    scale = np.array([chord_mm if c == "x_c" else 1.0 for c in pos_columns])
    return p * scale


def speed_curve(life, *, t_column="t_s", area_column="area_mm2", pos_columns=None,
                chord_mm=200.0, max_rel_area_rate_1_s=1000.0, rebound_prominence=0.05):
    """Per-sample convection speed of one bubble, with a reliability flag (Fig. 14).

    The speed is the magnitude of the centroid velocity, by central differences of the
    position over time (one-sided at the ends). The centroid moves with the flow only while the
    bubble keeps its shape, so a sample is ``reliable`` when both

    - the relative area rate ``|dA/dt| / A`` is at most ``max_rel_area_rate_1_s``, and
    - it lies before the first collapse (:func:`key_events`): collapse and rebound come with
      roto-translation and fragmentation that move the centroid independently of convection.

    Parameters
    ----------
    life : DataFrame
        One bubble's samples: ``t_column`` [s], ``area_column`` [mm2] and positions: ``x_mm``
        (and ``y_mm`` if present) [mm], or ``x_c`` [chord fraction] scaled by ``chord_mm``.
    t_column, area_column : str
        Column names.
    pos_columns : sequence of str, optional
        Position columns [mm, or chord fraction for 'x_c']; default chosen as above.
    chord_mm : float
        Chord [mm] used to scale an ``x_c`` column.
    max_rel_area_rate_1_s : float
        Threshold on ``|dA/dt|/A`` [1/s]. The default, 1000 1/s, is 9 % area change per frame
        at 11 000 fps.
    rebound_prominence : float
        Passed to :func:`key_events` to place the first collapse.

    Returns
    -------
    DataFrame
        Columns ``t_s``, ``speed_m_s`` [m/s], ``rel_area_rate_1_s`` [1/s], ``reliable`` (bool),
        in time order.
    """
    _check_columns(life, [t_column, area_column], "life")
    if not (np.isfinite(max_rel_area_rate_1_s) and max_rel_area_rate_1_s > 0):
        raise InputError(f"`max_rel_area_rate_1_s` must be > 0, got {max_rel_area_rate_1_s!r}")
    life = life.sort_values(t_column, kind="stable")
    t = _as_1d(life[t_column].to_numpy(), t_column)
    a = _as_1d(life[area_column].to_numpy(), area_column)
    if t.size < 3:
        raise InputError(f"`life` needs >= 3 samples for a speed curve, got {t.size}")
    if np.any(np.diff(t) <= 0):
        raise InputError(f"column '{t_column}' of `life` has repeated times; one row per instant")
    p = _positions_mm(life, pos_columns, chord_mm, "life")
    v = np.gradient(p, t, axis=0) * 1e-3
    speed = np.linalg.norm(v, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.abs(np.gradient(a, t)) / a
    rate = np.where(a > 0, rate, np.inf)
    ev = key_events(t, a, rebound_prominence=rebound_prominence, refine=False)
    reliable = (rate <= max_rel_area_rate_1_s) & (t <= ev.t_collapse_s)
    return pd.DataFrame({"t_s": t, "speed_m_s": speed, "rel_area_rate_1_s": rate,
                         "reliable": reliable})


# ----------------------------------------------------------------------------- features
def bubble_features(tracks, *, id_column="bubble", t_column="t_s", area_column="area_mm2",
                    pos_columns=None, chord_mm=200.0, min_samples=5, smooth=1,
                    rebound_prominence=0.05, max_rel_area_rate_1_s=1000.0,
                    use_interpolated=False):
    """The Table 4 features, one row per bubble.

    Parameters
    ----------
    tracks : DataFrame
        Samples of one or many bubbles: ``t_column`` [s], ``area_column`` [mm2], positions
        (see :func:`speed_curve`), and ``id_column`` (optional for a single bubble's life).
    id_column, t_column, area_column : str
        Column names.
    pos_columns : sequence of str, optional
        Position columns; default ``x_mm`` (+ ``y_mm``) or ``x_c``.
    chord_mm : float
        Chord [mm] to scale ``x_c``.
    min_samples : int
        Bubbles with fewer samples are dropped (logged) [samples]; must be >= 3.
    smooth, rebound_prominence : see :func:`key_events`.
    max_rel_area_rate_1_s : float
        Speed reliability threshold (see :func:`speed_curve`) [1/s].
    use_interpolated : bool
        Keep rows flagged ``interpolated`` by :func:`cavilib.tracking.link` (default: drop).

    Returns
    -------
    DataFrame
        Index ``id_column``; columns :data:`FEATURE_COLUMNS`, plus ``has_rebound``,
        ``n_samples`` and ``n_speed_samples`` (reliable samples averaged into ``speed_m_s``;
        ``speed_m_s`` is NaN exactly where this is 0). ``growth_slope_mm2_s`` is NaN where the
        growth phase has fewer than 2 samples (maximum at the first detection).
    """
    _check_columns(tracks, [t_column, area_column], "tracks")
    if isinstance(min_samples, bool) or not isinstance(min_samples, (int, np.integer)) \
            or min_samples < 3:
        raise InputError(f"`min_samples` must be an integer >= 3, got {min_samples!r}")
    df = tracks
    if not use_interpolated and "interpolated" in df.columns:
        df = df[~df["interpolated"].to_numpy(dtype=bool)]
    if id_column not in df.columns:
        df = df.assign(**{id_column: 0})
    rows = []
    dropped = 0
    for bid, life in df.groupby(id_column, sort=True):
        if len(life) < min_samples:
            dropped += 1
            continue
        life = life.sort_values(t_column, kind="stable")
        t = _as_1d(life[t_column].to_numpy(), t_column)
        a = _as_1d(life[area_column].to_numpy(), area_column)
        ev = key_events(t, a, smooth=smooth, rebound_prominence=rebound_prominence)
        g = t <= ev.t_max_s
        slope = float(np.polyfit(t[g], a[g], 1)[0]) if g.sum() >= 2 else float("nan")
        sc = speed_curve(life, t_column=t_column, area_column=area_column,
                         pos_columns=pos_columns, chord_mm=chord_mm,
                         max_rel_area_rate_1_s=max_rel_area_rate_1_s,
                         rebound_prominence=rebound_prominence)
        rel = sc["reliable"].to_numpy()
        spd = float(sc["speed_m_s"].to_numpy()[rel].mean()) if rel.any() else float("nan")
        rows.append({id_column: bid,
                     "max_area_mm2": ev.area_max_mm2,
                     "max_rebound_area_mm2": ev.area_rebound_mm2 if ev.has_rebound else 0.0,
                     "growth_time_s": ev.t_max_s - ev.t_start_s,
                     "collapse_time_s": ev.t_collapse_s - ev.t_max_s,
                     "rebound_time_s": (ev.t_rebound_s - ev.t_collapse_s) if ev.has_rebound
                     else 0.0,
                     "lifetime_s": ev.t_end_s - ev.t_start_s,
                     "growth_slope_mm2_s": slope,
                     "speed_m_s": spd,
                     "has_rebound": ev.has_rebound,
                     "n_samples": int(t.size),
                     "n_speed_samples": int(rel.sum())})
    if dropped:
        log.info("bubble_features: dropped %d bubble(s) with < %d samples", dropped, min_samples)
    cols = [id_column, *FEATURE_COLUMNS, "has_rebound", "n_samples", "n_speed_samples"]
    return pd.DataFrame(rows, columns=cols).set_index(id_column)


# ----------------------------------------------------------------------------- statistics
def _feature_columns(features, columns):
    if not isinstance(features, pd.DataFrame):
        raise InputError(f"`features` must be a DataFrame, got {type(features).__name__}")
    if columns is None:
        columns = [c for c in FEATURE_COLUMNS if c in features.columns]
        if not columns:
            columns = [c for c in features.columns
                       if pd.api.types.is_numeric_dtype(features[c])
                       and not pd.api.types.is_bool_dtype(features[c])]
    columns = list(columns)
    _check_columns(features, columns, "features")
    if len(columns) < 1:
        raise InputError("`features` has no numeric feature column")
    return columns


def _pearson(x, y):
    if x.size < 3:
        return float("nan")
    xs, ys = x - x.mean(), y - y.mean()
    den = np.sqrt((xs ** 2).sum() * (ys ** 2).sum())
    return float((xs * ys).sum() / den) if den > 0 else float("nan")


def _ransac_inliers(x, y, *, n_iter, mad_k, rng):
    """Inliers of a RANSAC straight-line fit (:func:`cavilib.robust.ransac_line`)."""
    return robust.ransac_line(x, y, n_iter=n_iter, k=mad_k, rng=rng)


def correlations(features, *, columns=None, ransac=True, n_iter=300, mad_k=3.0, seed=0):
    """Pearson correlation of each pair of features, on all data and after RANSAC purification.

    Parameters
    ----------
    features : DataFrame
        One row per bubble (e.g. :func:`bubble_features`).
    columns : sequence of str, optional
        Features to correlate; default the :data:`FEATURE_COLUMNS` present.
    ransac : bool
        Also compute ``r_ransac`` on the RANSAC inliers (see Notes); else it is NaN.
    n_iter : int
        RANSAC candidate lines per pair.
    mad_k : float
        Residual threshold in robust standard deviations (1.4826 x median absolute residual).
    seed : int
        Seed of the RANSAC sampling.

    Returns
    -------
    DataFrame
        Tidy: ``feature_a``, ``feature_b``, ``r_all``, ``r_ransac``, ``n_all``, ``n_inliers``.
        Rows with a non-finite value in either feature are left out of that pair. ``r`` is NaN
        when a feature is constant over the pair's rows or fewer than 3 rows remain.

    Notes
    -----
    Each pair is put in robust units (median-centred, MAD-scaled), a line is fitted by RANSAC
    with orthogonal residuals (symmetric in a and b) scored by least median of residuals, and
    points farther than ``mad_k`` robust sigmas are outliers.
    """
    columns = _feature_columns(features, columns)
    if len(columns) < 2:
        raise InputError("`correlations` needs at least two feature columns")
    rng = np.random.default_rng(seed)
    out = []
    for fa, fb in combinations(columns, 2):
        x = features[fa].to_numpy(dtype=float)
        y = features[fb].to_numpy(dtype=float)
        m = np.isfinite(x) & np.isfinite(y)
        x, y = x[m], y[m]
        r_all = _pearson(x, y)
        if ransac and x.size >= 3 and np.isfinite(r_all):
            inl = _ransac_inliers(x, y, n_iter=n_iter, mad_k=mad_k, rng=rng)
            r_r, n_in = _pearson(x[inl], y[inl]), int(inl.sum())
        else:
            r_r, n_in = float("nan"), 0
        out.append((fa, fb, r_all, r_r, int(x.size), n_in))
    return pd.DataFrame(out, columns=["feature_a", "feature_b", "r_all", "r_ransac", "n_all",
                                      "n_inliers"])


def correlation_matrix(features, *, columns=None, ransac=False, **kwargs):
    """Square matrix of the Pearson r of :func:`correlations` (``r_ransac`` if ``ransac``).

    Returns
    -------
    DataFrame
        Symmetric, features on index and columns, 1 on the diagonal.
    """
    columns = _feature_columns(features, columns)
    tidy = correlations(features, columns=columns, ransac=ransac, **kwargs)
    key = "r_ransac" if ransac else "r_all"
    M = pd.DataFrame(np.eye(len(columns)), index=columns, columns=columns)
    for fa, fb, r in tidy[["feature_a", "feature_b", key]].itertuples(index=False):
        M.loc[fa, fb] = M.loc[fb, fa] = r
    return M


def distribution_summary(features, *, columns=None):
    """Mean, standard deviation, median and skewness of each feature (Fig. 15).

    Returns
    -------
    DataFrame
        Index the feature names; columns ``mean``, ``std`` (ddof=1), ``median``, ``skew``
        (adjusted Fisher–Pearson, as ``pandas.Series.skew``) and ``n`` (finite values).
    """
    columns = _feature_columns(features, columns)
    f = features[columns].astype(float)
    return pd.DataFrame({"mean": f.mean(), "std": f.std(), "median": f.median(),
                         "skew": f.skew(), "n": f.notna().sum()})


# ----------------------------------------------------------------------------- curves along the chord
# single-bubble tracks as area against x/c, for the R-P comparison (notebook 06, Fig. 13)
#: columns of a features table that may hold a bubble's mean convection speed [m/s]
SPEED_COLUMNS = ("speed_m_s", "mean_speed_m_s", "cavity_speed_m_s", "velocity_m_s", "u_m_s")
#: columns every single-bubble track table needs (:func:`validate_tracks`)
TRACK_COLUMNS = ("bubble", "x_c", "area_mm2")


def validate_tracks(tracks, *, what: str = "tracks") -> pd.DataFrame:
    """Check and tidy a single-bubble track table.

    Parameters
    ----------
    tracks : DataFrame
        Columns ``bubble`` (id), ``x_c`` [-] (centroid position, chord fraction), ``area_mm2``
        [mm2]; optional ``t_s`` [s] (then rows are ordered by time within a bubble, otherwise
        the given row order is kept). Other columns are ignored. If a ``kind`` column is
        present only rows with ``kind == 'single'`` are kept; if an ``interpolated`` column is
        present (gap rows filled by the tracker) those rows are dropped: they are not
        measurements.
    what : str
        Name of the input in messages (e.g. the file).

    Returns
    -------
    DataFrame
        ``bubble, x_c, area_mm2[, t_s]``, a copy, rows with NaN dropped (counted in the log),
        bubbles with fewer than 3 points or no positive area dropped.

    Raises
    ------
    InputError
        Not a DataFrame, a missing column (named, with the fix), negative or non-numeric values,
        or nothing usable left.
    """
    if not isinstance(tracks, pd.DataFrame):
        raise InputError(f"{what}: expected a DataFrame with columns {', '.join(TRACK_COLUMNS)} "
                         f"(t_s optional); got {type(tracks).__name__}")
    missing = [c for c in TRACK_COLUMNS if c not in tracks.columns]
    if missing:
        raise InputError(f"{what}: missing column(s) {missing}; a track table needs one row per "
                         "bubble and frame with columns bubble (id), x_c (centroid position as a "
                         "chord fraction), area_mm2 (cavity area), optionally t_s (time)")
    df = tracks
    if "kind" in df.columns:
        df = df[df["kind"].astype(str) == "single"]
    if "interpolated" in df.columns:
        df = df[~df["interpolated"].fillna(False).astype(bool)]
    cols = list(TRACK_COLUMNS) + (["t_s"] if "t_s" in df.columns else [])
    df = df[cols].copy()
    try:
        for c in cols[1:]:
            df[c] = pd.to_numeric(df[c]).astype(float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: columns {cols[1:]} must be numbers ({exc})") from None
    bad = ~np.isfinite(df[cols[1:]].to_numpy()).all(axis=1)
    if bad.any():
        log.info("%s: %d of %d rows with NaN/inf dropped", what, int(bad.sum()), len(df))
        df = df[~bad]
    if (df["area_mm2"] < 0).any():
        raise InputError(f"{what}: area_mm2 must be >= 0 [mm2] (found {df['area_mm2'].min():g})")
    if len(df) and (df["x_c"].abs() > 2).any():
        raise InputError(f"{what}: x_c must be a chord fraction (found up to "
                         f"{df['x_c'].abs().max():g}); convert mm to x/c = x_mm / chord_mm")
    if "t_s" in df.columns:
        df = df.sort_values(["bubble", "t_s"], kind="stable")
    else:
        df = df.sort_values("bubble", kind="stable")
    g = df.groupby("bubble")["area_mm2"]
    keep = (g.transform("size") >= 3) & (g.transform("max") > 0)
    if (~keep).any():
        log.info("%s: %d bubbles with < 3 points or no area dropped", what,
                 int(df.loc[~keep, "bubble"].nunique()))
    df = df[keep].reset_index(drop=True)
    if df.empty:
        raise InputError(f"{what}: no bubble with at least 3 points and a positive area; "
                         "check the single-bubble selection of notebook 05")
    return df


def curve_events(x, a, t=None, *, rebound_ratio=0.1):
    """Events of one measured area curve along the chord, in frame order.

    Maximum and first collapse from :func:`key_events` (``collapse='trough'``) on the frame sequence, with
    undetected gaps in ``t`` (steps longer than 1.5 median steps) counted as area 0 (below the
    detection limit); rebounds from measured regrowth above the track's own noise
    (:func:`rebound_count`), never from gaps, counted when larger than ``rebound_ratio`` of the
    maximum.

    Parameters
    ----------
    x : ndarray
        Centroid positions [-] (chord fraction), frame order.
    a : ndarray
        Areas [mm2], same length.
    t : ndarray, optional
        Times [s]; without them no gaps are inserted.
    rebound_ratio : float
        Smallest rebound as a share of the maximum area [-].

    Returns
    -------
    events : dict
        ``n_points, x_start, x_end, first_area_ratio, x_max, area_max_mm2, x_collapse,
        collapse_at_end, n_rebounds, rebound1_ratio, rebound_max_ratio, x_rebound1``.
    last : int
        Index of the last sample up to the first collapse (the whole track without one).

    Examples
    --------
    >>> import numpy as np
    >>> x = np.linspace(0.05, 0.4, 36)
    >>> a = np.r_[np.linspace(1, 20, 18), np.linspace(18, 1, 12), [3, 6, 8, 6, 3, 1]]
    >>> ev, last = curve_events(x, a)
    >>> round(ev["x_max"], 2), ev["n_rebounds"], last
    (0.22, 1, 29)
    """
    n = a.size
    seq_x, seq_a, orig = x, a, np.arange(n)
    if t is not None and n >= 3:
        dt = np.diff(t)
        step = np.median(dt)
        gap = np.flatnonzero(dt > 1.5 * step) if step > 0 else np.empty(0, int)
        if gap.size:
            seq_x = np.insert(x, gap + 1, 0.5 * (x[gap] + x[gap + 1]))
            seq_a = np.insert(a, gap + 1, 0.0)
            orig = np.insert(orig, gap + 1, -1)
    ke = key_events(np.arange(seq_a.size, dtype=float), seq_a, refine=False, collapse="trough",
                    rebound_prominence=rebound_ratio)
    amax = ke.area_max_mm2
    i_max = int(ke.t_max_s)
    out = {"n_points": n, "x_start": float(x[0]), "x_end": float(x[-1]),
           "first_area_ratio": float(a[0] / amax), "x_max": float(seq_x[i_max]),
           "area_max_mm2": float(amax), "x_collapse": np.nan, "collapse_at_end": False,
           "n_rebounds": 0, "rebound1_ratio": np.nan, "rebound_max_ratio": np.nan,
           "x_rebound1": np.nan}
    if np.isfinite(ke.t_collapse_s):
        ic = int(ke.t_collapse_s)
    elif a[-1] <= 0.5 * amax:      # the track ends while collapsing: the bubble vanished
        ic = seq_a.size - 1
        out["collapse_at_end"] = True
    else:
        ic = None
    if ic is not None:
        out["x_collapse"] = float(seq_x[ic])
        # rebounds: measured regrowth above the track's own noise, never detection gaps
        rc = rebound_count(a)
        ri = [i for i in rc["i_rebounds"] if a[i] >= rebound_ratio * amax]
        out["n_rebounds"] = int(len(ri))
        if ri:
            rr = a[ri] / amax
            out["rebound1_ratio"], out["rebound_max_ratio"] = float(rr[0]), float(rr.max())
            out["x_rebound1"] = float(x[ri[0]])
        last = int(orig[: ic + 1][orig[: ic + 1] >= 0].max())
    else:
        last = n - 1
    return out, last


def measured_events(tracks: pd.DataFrame, *, rebound_ratio: float = 0.1) -> tuple[pd.DataFrame, pd.Series]:
    """Key events of every measured curve (:func:`curve_events` on each).

    Events are found along the frame order (time), so a centroid that wobbles back and forth
    does not break them; with ``t_s`` a gap of undetected frames counts as area 0 (the bubble is
    below the detection limit, e.g. at a collapse before a rebound). A track that ends below half
    of its maximum without a trough collapses at its last point (``collapse_at_end``); one that
    ends above it has no collapse (NaN: it left the view or its track was cut).

    Parameters
    ----------
    tracks : DataFrame
        From :func:`validate_tracks`.
    rebound_ratio : float
        A peak after the first collapse is a rebound if its area exceeds this share of the
        maximum [-].

    Returns
    -------
    events : DataFrame
        One row per bubble: ``bubble, n_points, x_start, x_end, first_area_ratio, x_max,
        area_max_mm2, x_collapse, collapse_at_end, n_rebounds, rebound1_ratio,
        rebound_max_ratio, x_rebound1`` (positions [-], areas [mm2], ratios of the maximum [-]).
    before_collapse : Series of bool
        Aligned with ``tracks``: the row precedes (or is) the bubble's first collapse.
    """
    rows, flags = [], np.zeros(len(tracks), bool)
    has_t = "t_s" in tracks.columns
    for b, g in tracks.groupby("bubble", sort=True):      # a loop over bubbles, not points
        t = g["t_s"].to_numpy() if has_t else None
        ev, last = curve_events(g["x_c"].to_numpy(), g["area_mm2"].to_numpy(), t,
                                rebound_ratio=rebound_ratio)
        rows.append({"bubble": b, **ev})
        idx = tracks.index.get_indexer(g.index)
        flags[idx[: last + 1]] = True
    return pd.DataFrame(rows), pd.Series(flags, index=tracks.index, name="before_collapse")


def select_complete(events: pd.DataFrame, *, max_first_area_ratio: float = 0.5,
                    k_mad: float = 3.0) -> tuple[np.ndarray, dict]:
    """Bubbles whose whole first life was seen: the ones the R-P comparison can use.

    A bubble is kept if (1) it was first detected at no more than ``max_first_area_ratio`` of
    its maximum (its growth was observed, it is not a rebound or a fragment tracked on its own),
    (2) a first collapse was found, and (3) its maximum area is not a size outlier (log area
    beyond ``k_mad`` scaled MADs (at least 0.15) from the median: an agglomerate labelled
    single).

    Returns
    -------
    keep : ndarray of bubble ids
    excluded : dict
        Counts per reason (a bubble counts under its first failing reason).
    """
    e = events
    grow = e["first_area_ratio"] <= max_first_area_ratio
    col = np.isfinite(e["x_collapse"])
    la = np.log(e["area_max_mm2"].clip(lower=1e-9))
    med = np.median(la[grow & col]) if (grow & col).any() else np.median(la)
    mad = 1.4826 * np.median(np.abs(la[grow & col] - med)) if (grow & col).sum() >= 3 else np.inf
    size = np.abs(la - med) <= k_mad * max(mad, 0.15)     # floor: +-45 % in area at k_mad = 3
    keep = grow & col & size
    excluded = {"growth_not_seen": int((~grow).sum()), "no_collapse": int((grow & ~col).sum()),
                "size_outlier": int((grow & col & ~size).sum())}
    return e.loc[keep, "bubble"].to_numpy(), excluded


def measured_speeds(tracks: pd.DataFrame, features: pd.DataFrame | None = None, *,
                    chord: float = 0.2) -> pd.Series | None:
    """Each bubble's mean convection speed [m/s], indexed by bubble.

    From the features table (first of :data:`SPEED_COLUMNS` present, matched on ``bubble``),
    else the least-squares slope of ``x_c * chord`` against ``t_s`` of each track; None if
    neither is available.
    """
    if features is not None and "bubble" in features.columns:
        col = next((c for c in SPEED_COLUMNS if c in features.columns), None)
        if col is not None:
            s = features.set_index("bubble")[col].astype(float)
            s = s[np.isfinite(s) & (s > 0)]
            if len(s):
                return s.rename("speed_m_s")
    if "t_s" not in tracks.columns:
        return None
    x = tracks["x_c"].to_numpy() * chord
    t = tracks["t_s"].to_numpy()
    g = tracks["bubble"].to_numpy()
    df = pd.DataFrame({"b": g, "x": x, "t": t, "xt": x * t, "tt": t * t})
    m = df.groupby("b").mean()
    var = m["tt"] - m["t"] ** 2
    slope = (m["xt"] - m["x"] * m["t"]) / var.where(var > 0)
    slope = slope[np.isfinite(slope) & (slope > 0)]
    return slope.rename("speed_m_s") if len(slope) else None


def median_curve(tracks: pd.DataFrame, grid, *, x: str = "x_c", area: str = "area_mm2",
                 min_bubbles: int | None = None) -> pd.DataFrame:
    """Median, quartiles and count of the measured areas on a common position grid.

    Each bubble is interpolated linearly within its own observed range (its positions made
    non-decreasing along the frame order) and counts only there; a grid point is kept when at
    least ``min_bubbles`` bubbles cover it (default ``max(min(3, n), ceil(0.1 n))``). Bubbles
    are absent outside their range; the population fit's target, which ranks the undetected
    ones lowest, is :func:`cavilib.rp.population_median_curve`; both interpolate with
    :func:`cavilib.rp.curves_on_grid`.

    Parameters
    ----------
    tracks : DataFrame
        ``bubble`` and the ``x`` and ``area`` columns, rows of a bubble in frame order.
    grid : array_like
        Positions of the curve, in the unit of ``x``.
    x, area : str
        Column names (e.g. ``x_n, area_n`` for the normalised curves of Fig. 13(b)).
    min_bubbles : int, optional
        Fewest bubbles covering a kept grid point.

    Returns
    -------
    DataFrame
        ``x, median, q25, q75, n`` (``x`` in the unit of the ``x`` column).
    """
    grid = np.asarray(grid, float)
    nb = tracks["bubble"].nunique()
    if min_bubbles is None:
        min_bubbles = max(min(3, nb), math.ceil(0.1 * nb))
    M, _ = _rp.curves_on_grid(_rp.bubble_curves(tracks, x=x, area=area), grid)
    n = np.sum(np.isfinite(M), axis=0)
    ok = n >= min_bubbles
    with np.errstate(all="ignore"):
        q = np.full((3, grid.size), np.nan)
        if ok.any():
            q[:, ok] = np.nanpercentile(M[:, ok], [50, 25, 75], axis=0)
    return pd.DataFrame({"x": grid[ok], "median": q[0, ok], "q25": q[1, ok], "q75": q[2, ok],
                         "n": n[ok]})


def normalise(tracks: pd.DataFrame, events: pd.DataFrame) -> pd.DataFrame:
    """Fig. 13(b): ``x_n = (x - x_start)/(x_collapse - x_start)``, ``area_n = A / A_max``.

    ``x_start``: first detection, ``x_collapse``: first collapse, ``A_max``: maximum (from
    :func:`measured_events`). Bubbles without a collapse (or with x_collapse <= x_start) are left
    out. Returns ``tracks`` rows with the extra columns ``x_n``, ``area_n`` [-].
    """
    ev = events.set_index("bubble")
    ev = ev[np.isfinite(ev["x_collapse"]) & (ev["x_collapse"] > ev["x_start"])]
    t = tracks[tracks["bubble"].isin(ev.index)].copy()
    e = ev.loc[t["bubble"]]
    t["x_n"] = (t["x_c"].to_numpy() - e["x_start"].to_numpy()) / (
        e["x_collapse"].to_numpy() - e["x_start"].to_numpy())
    t["area_n"] = t["area_mm2"].to_numpy() / e["area_max_mm2"].to_numpy()
    return t.reset_index(drop=True)
