"""Scale and position of an uncalibrated fast camera from a synchronous stereo pair (§3.5.2).

The fast camera has no calibration. Every ``stereo_every``-th fast frame has a stereo frame whose
cavities are measured in mm² on the foil surface. :func:`pair_with_stereo` pairs the fast
bubbles of those frames with the stereo cavities (a similarity found from two-point hypotheses,
then a RANSAC homography fast image -> foil plane, refined by a low-order polynomial);
:func:`fit_scale` fits ``log(area_mm2 / area_px)`` as a polynomial of the fast-image position
(with the segmenter's edge offset), :func:`fit_position` the positions ``x_c, x_mm, y_mm``; and
:func:`apply_calibration` applies both to any fast-camera rows. :class:`ImageScale` is the
single-camera alternative: a user-given mm/px and the foil's edge columns.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from .errors import InputError
from .robust import l1_lstsq, trimmed_lstsq

__all__ = ["ScaleFit", "PositionFit", "ImageScale", "monomials", "pair_with_stereo",
           "best_similarity", "apply_similarity", "match_instants", "assign_within",
           "fit_scale", "fit_position", "apply_calibration"]

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class ScaleFit:
    """``log(area_mm2 / area_px) = sum_k coef_k * m_k(u, v)``, ``(u, v)`` the normalised
    fast-image position ``((x_px - cx) / s, (y_px - cy) / s)``.

    ``coefficient_mm2_px`` is the scale at the image centre [mm2/px]; ``scatter_pct`` the robust
    spread (1.4826 MAD) of the pairs' relative residuals [%].

    ``edge_px`` is the segmenter's edge offset [px]: a region's equivalent radius exceeds the
    bubble's by about a constant (the blurred bright rim is cut outside the true edge), so the
    calibrated area is ``k(u, v) * (sqrt(area_px) - edge_px)**2`` and ``k`` is the scale of
    that corrected area (0: plain proportionality).
    """

    degree: int
    coef: tuple
    centre_px: tuple
    norm_px: float
    coefficient_mm2_px: float
    scatter_pct: float
    n_pairs: int
    n_inliers: int
    edge_px: float = 0.0

    def mm2_per_px(self, x_px, y_px) -> np.ndarray:
        """The fitted scale at fast-image positions [mm2/px] (of the edge-corrected area)."""
        M = monomials(np.asarray(x_px, float), np.asarray(y_px, float), self.degree,
                       self.centre_px, self.norm_px)
        return np.exp(M @ np.asarray(self.coef))

    def corrected_px(self, area_px) -> np.ndarray:
        """Edge-corrected pixel area ``(sqrt(area_px) - edge_px)**2`` [px] (>= 1/4 px)."""
        r = np.sqrt(np.maximum(np.asarray(area_px, float), 0.0)) - self.edge_px
        return np.maximum(r, 0.5) ** 2

    def area_mm2(self, area_px, x_px, y_px) -> np.ndarray:
        """Calibrated area of fast-camera regions [mm2]."""
        return self.corrected_px(area_px) * self.mm2_per_px(x_px, y_px)

    def as_dict(self) -> dict:
        return {"coefficient": self.coefficient_mm2_px, "scatter_pct": self.scatter_pct,
                "edge_px": self.edge_px,
                "degree": self.degree, "coef": list(self.coef), "centre_px": list(self.centre_px),
                "norm_px": self.norm_px, "n_pairs": self.n_pairs, "n_inliers": self.n_inliers}


@dataclass(frozen=True)
class PositionFit:
    """Polynomial maps of the fast-image position to ``x_c`` [-], ``x_mm``, ``y_mm`` [mm]."""

    degree: int
    coef: dict
    centre_px: tuple
    norm_px: float
    rms: dict

    def __call__(self, x_px, y_px) -> dict:
        M = monomials(np.asarray(x_px, float), np.asarray(y_px, float), self.degree,
                       self.centre_px, self.norm_px)
        return {k: M @ np.asarray(c) for k, c in self.coef.items()}

    def as_dict(self) -> dict:
        return {"degree": self.degree, "coef": {k: list(v) for k, v in self.coef.items()},
                "centre_px": list(self.centre_px), "norm_px": self.norm_px, "rms": self.rms}


@dataclass(frozen=True)
class ImageScale:
    """A single camera's user-given scale (``bubbles.scale``), without the stereo rig.

    ``mm_per_px`` [mm/px] (None: pixels only); ``leading_edge_px`` / ``trailing_edge_px`` the
    foil's edge columns in the oriented image [px] (None: no x/c); ``chord_mm`` the chord that
    gave ``mm_per_px`` from the edges [mm] (None when ``mm_per_px`` was given); ``source`` one
    of ``"mm_per_px"``, ``"edges"``, ``"edges (x/c only)"``, ``"none"``.
    """

    mm_per_px: float | None
    leading_edge_px: float | None
    trailing_edge_px: float | None
    chord_mm: float | None
    source: str

    @property
    def units(self) -> dict:
        """The units of the run's areas, positions and features."""
        mm = self.mm_per_px is not None
        return {"area": "mm2" if mm else "px2", "position": "mm" if mm else "px",
                "x_c": self.leading_edge_px is not None, "speed": "m/s" if mm else "px/s",
                "scale": self.source}

    def apply(self, rows: pd.DataFrame) -> pd.DataFrame:
        """Add ``area_mm2``, ``x_mm``, ``y_mm`` (with a mm scale; x from the leading edge when
        it is given, else from the image's left column; y from the top row) and ``x_c`` (with
        the edges) to fast-camera rows (a copy)."""
        out = rows.copy()
        x = rows["x_px"].to_numpy(float)
        if self.leading_edge_px is not None:
            out["x_c"] = (x - self.leading_edge_px) / (self.trailing_edge_px
                                                       - self.leading_edge_px)
        if self.mm_per_px is not None:
            k = float(self.mm_per_px)
            out["area_mm2"] = rows["area_px"].to_numpy(float) * k * k
            out["x_mm"] = (x - (self.leading_edge_px or 0.0)) * k
            out["y_mm"] = rows["y_px"].to_numpy(float) * k
        return out

    def as_dict(self) -> dict:
        return {"source": self.source, "mm_per_px": self.mm_per_px,
                "leading_edge_px": self.leading_edge_px,
                "trailing_edge_px": self.trailing_edge_px, "chord_mm": self.chord_mm}



# ----------------------------------------------------------------------------- helpers
def monomials(x, y, degree, centre, norm):
    """The monomials ``u**(d-j) v**j`` (d = 0..degree, j = 0..d) of the normalised position
    ``u = (x - centre[0]) / norm``, ``v = (y - centre[1]) / norm``.

    Parameters
    ----------
    x, y : (n,) ndarray
        Fast-image position [px].
    degree : int
        Polynomial degree.
    centre : (2,) sequence of float
        Normalisation centre [px].
    norm : float
        Normalisation length [px].

    Returns
    -------
    (n, (degree + 1)(degree + 2) / 2) ndarray

    Examples
    --------
    >>> import numpy as np
    >>> monomials(np.array([3.0]), np.array([1.0]), 1, (1.0, 1.0), 2.0).tolist()
    [[1.0, 1.0, 0.0]]
    """
    u = (x - centre[0]) / norm
    v = (y - centre[1]) / norm
    cols = [u ** (d - j) * v ** j for d in range(degree + 1) for j in range(d + 1)]
    return np.column_stack(cols) if cols else np.ones((u.size, 1))



# ----------------------------------------------------------------------------- pairing
def assign_within(pred, target, gate):
    """One-to-one nearest pairs within ``gate`` (minimum total distance).

    Parameters
    ----------
    pred, target : (n, 2), (m, 2) ndarray
        Points [any length unit].
    gate : float
        Largest pair distance [same unit].

    Returns
    -------
    (i, j, dist) : rows of ``pred``, rows of ``target`` and their distances.

    Examples
    --------
    >>> import numpy as np
    >>> i, j, d = assign_within(np.array([[0.0, 0.0], [5.0, 0.0]]),
    ...                         np.array([[5.5, 0.0], [0.2, 0.0], [40.0, 0.0]]), 1.0)
    >>> i.tolist(), j.tolist(), np.round(d, 3).tolist()
    ([0, 1], [1, 0], [0.2, 0.5])
    """
    if len(pred) == 0 or len(target) == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    D = np.linalg.norm(pred[:, None, :] - target[None, :, :], axis=2)
    C = np.where(D <= gate, D, 1e6)
    r, c = linear_sum_assignment(C)
    ok = C[r, c] < 1e6
    return r[ok], c[ok], D[r[ok], c[ok]]


def match_instants(pred, inst_d, target, inst_c, gate):
    """One-to-one matching (:func:`assign_within`) within ``gate`` inside each instant.

    ``inst_d`` / ``inst_c`` are the instants of the rows of ``pred`` / ``target``; returns
    ``(i, j, dist)`` over all instants (a loop over instants, vectorised inside).
    """
    order_d, order_c = np.argsort(inst_d, kind="stable"), np.argsort(inst_c, kind="stable")
    ud, sd = np.unique(inst_d[order_d], return_index=True)
    uc, sc = np.unique(inst_c[order_c], return_index=True)
    ed, ec = np.r_[sd[1:], len(order_d)], np.r_[sc[1:], len(order_c)]
    where_c = dict(zip(uc, zip(sc, ec)))
    di, ci, res = [np.zeros(0, int)], [np.zeros(0, int)], [np.zeros(0)]
    for k, a0, a1 in zip(ud, sd, ed):
        if k not in where_c:
            continue
        c0, c1 = where_c[k]
        ia, ib = order_d[a0:a1], order_c[c0:c1]
        r, c, dist = assign_within(pred[ia], target[ib], gate)
        di.append(ia[r]), ci.append(ib[c]), res.append(dist)
    return np.concatenate(di), np.concatenate(ci), np.concatenate(res)


def apply_similarity(xy, a, b, refl):
    """``w = a z + b`` (``a conj(z) + b`` if ``refl``) of the points ``xy`` (n, 2), ``z = x + iy``.

    Examples
    --------
    >>> import numpy as np
    >>> apply_similarity(np.array([[1.0, 0.0]]), 2j, 1.0, False).tolist()
    [[1.0, 2.0]]
    """
    z = xy[:, 0] + 1j * xy[:, 1]
    w = a * (np.conj(z) if refl else z) + b
    return np.column_stack([w.real, w.imag])


def best_similarity(d, cav, *, gate_mm, n_top=8, n_hyp_instants=40, n_eval_instants=12):
    """The similarity (with or without reflection) fast px -> foil mm that explains most
    bubbles of the synchronous instants.

    ``d``: fast detections with ``stereo_frame``, ``x_px``, ``y_px``, ``area_px``; ``cav``:
    stereo cavities with ``frame``, ``centroid_x_mm``, ``centroid_y_mm``, ``area_mm2``.
    Hypotheses come from two fast bubbles and two stereo cavities of one instant (among the
    ``n_top`` largest of each), kept only when the two area ratios ``mm2 / px`` agree with
    each other and with the squared scale of the similarity (a strong filter: wrong pairings
    rarely pass). Each hypothesis is scored by the number of fast bubbles of
    ``n_eval_instants`` instants that land within ``gate_mm`` of a stereo cavity of the same
    instant.

    Returns (a, b, reflected) of ``w = a z + b`` (``a conj(z) + b`` if reflected), or None.
    """
    inst = np.intersect1d(np.unique(d["stereo_frame"]), np.unique(cav["frame"]))
    if inst.size == 0:
        return None
    pick = lambda n: inst[np.unique(np.linspace(0, inst.size - 1, min(n, inst.size)).round()
                                    .astype(int))]
    A, B, R = [], [], []
    for k in pick(n_hyp_instants):       # loop over a few dozen instants
        f = d[d["stereo_frame"] == k].nlargest(n_top, "area_px")
        c = cav[cav["frame"] == k].nlargest(n_top, "area_mm2")
        if len(f) < 2 or len(c) < 2:
            continue
        zf = (f["x_px"] + 1j * f["y_px"]).to_numpy()
        zc = (c["centroid_x_mm"] + 1j * c["centroid_y_mm"]).to_numpy()
        af, ac = f["area_px"].to_numpy(float), c["area_mm2"].to_numpy(float)
        i1, i2 = np.triu_indices(len(f), 1)
        j1, j2 = np.nonzero(~np.eye(len(c), dtype=bool))
        I1, J1 = np.meshgrid(i1, j1, indexing="ij")
        I2, J2 = np.meshgrid(i2, j2, indexing="ij")
        I1, I2, J1, J2 = I1.ravel(), I2.ravel(), J1.ravel(), J2.ravel()
        r1, r2 = np.log(ac[J1] / af[I1]), np.log(ac[J2] / af[I2])
        dz = zf[I2] - zf[I1]
        dw = zc[J2] - zc[J1]
        ok = np.abs(dz) > 3.0
        ls2 = 2 * np.log(np.abs(dw[ok]) / np.abs(dz[ok]))
        I1, I2, J1, J2, r1, r2, dz, dw = (v[ok] for v in (I1, I2, J1, J2, r1, r2, dz, dw))
        good = (np.abs(r1 - r2) < 0.35) & (np.abs(0.5 * (r1 + r2) - ls2) < 0.45)
        for refl in (False, True):
            den = np.conj(dz[good]) if refl else dz[good]
            a = dw[good] / den
            z1 = np.conj(zf[I1[good]]) if refl else zf[I1[good]]
            A.append(a), B.append(zc[J1[good]] - a * z1), R.append(np.full(a.size, refl))
    if not A or sum(len(a) for a in A) == 0:
        return None
    A, B, R = np.concatenate(A), np.concatenate(B), np.concatenate(R)
    ev = pick(n_eval_instants)
    fe = d[d["stereo_frame"].isin(ev)]
    ce = cav[cav["frame"].isin(ev)]
    big = 1e6
    tree = cKDTree(np.column_stack([ce["centroid_x_mm"], ce["centroid_y_mm"],
                                    ce["frame"].to_numpy(float) * big]))
    zf = (fe["x_px"] + 1j * fe["y_px"]).to_numpy()
    kf = fe["stereo_frame"].to_numpy(float) * big
    score = np.zeros(A.size)
    for s0 in range(0, A.size, 500):      # blocks of hypotheses, vectorised inside
        sl = slice(s0, min(s0 + 500, A.size))
        Z = np.where(R[sl, None], np.conj(zf)[None, :], zf[None, :])
        W = A[sl, None] * Z + B[sl, None]
        q = np.column_stack([W.real.ravel(), W.imag.ravel(), np.tile(kf, W.shape[0])])
        dist, _ = tree.query(q, distance_upper_bound=gate_mm)
        score[sl] = np.isfinite(dist).reshape(W.shape).sum(axis=1)
    best = int(np.argmax(score))
    log.info("pairing: %d similarity hypotheses, best explains %d of %d bubbles", A.size,
             int(score[best]), len(fe))
    return A[best], B[best], bool(R[best])


def pair_with_stereo(det: pd.DataFrame, cavities: pd.DataFrame, *, stereo_every: int,
                     stereo_offset: int = 0, pair_gate_mm: float = 3.0,
                     pair_ransac_mm: float = 1.5, position_degree: int = 2,
                     min_pairs: int = 12) -> tuple[pd.DataFrame, dict]:
    """Pair the fast bubbles of the synchronous frames with the stereo cavities (§3.5.2).

    The fast camera is uncalibrated, so the pairing needs no camera model:

    1. putative pairs are all (fast bubble, stereo cavity) pairs of the same instant (fast frame
       ``stereo_offset + stereo_every * k`` with stereo frame ``k``), bubbles touching the
       border left out;
    2. they are pre-filtered on the scale: the true pairs share (up to the smooth variation
       across the image and the measurement noise) one ratio ``area_mm2 / area_px``, so pairs
       whose log ratio is farther than ``log(2)`` from the mode of all putative log ratios are
       dropped;
    3. a homography fast pixel -> foil plane ``(centroid_x_mm, centroid_y_mm)`` is fitted by
       RANSAC (``pair_ransac_mm``) to the putative pairs: wrong pairs are inconsistent
       between instants, the true ones share one mapping. RANSAC runs first on the sparse
       instants (<= 4 bubbles each), where true pairs are at least a quarter of the candidates;
    4. each instant is then matched one-to-one within ``pair_gate_mm`` of the
       prediction, the map is refitted as a polynomial of degree ``position_degree``
       (the foil is curved and the window refracts, so a plane homography is only the first
       step) and the instant matched again.

    Parameters
    ----------
    det : DataFrame
        Fast-camera detections: ``frame``, ``x_px``, ``y_px``, ``area_px`` [px, px2],
        ``touches_border`` (e.g. :func:`cavilib.segment.regionprops_table` per frame).
    cavities : DataFrame
        Stereo cavities: ``frame`` (stereo frame), ``area_mm2`` [mm2], ``centroid_x_mm``,
        ``centroid_y_mm`` [mm] on the foil plane, ``x_c`` [-].
    stereo_every : int
        Fast frames per stereo frame.
    stereo_offset : int
        Fast frame of stereo frame 0.
    pair_gate_mm : float
        Gate of the one-to-one matching per instant [mm] (3x for the similarity step).
    pair_ransac_mm : float
        RANSAC threshold of the homography [mm].
    position_degree : int
        Degree of the polynomial refinement of the map.
    min_pairs : int
        Fewest pairs accepted.

    Returns
    -------
    pairs : DataFrame
        One row per pair: ``frame`` (fast), ``stereo_frame``, ``x_px, y_px, area_px`` (fast),
        ``area_mm2, x_c, x_mm, y_mm`` (stereo), ``residual_mm``, ``det_index`` (row of
        ``det``), ``cavity_index`` (row of ``cavities``).
    report : dict
        ``n_sync_frames``, ``n_putative``, ``n_ransac_inliers``, ``n_pairs``,
        ``median_residual_mm``, ``homography`` (3x3 list).

    Raises
    ------
    InputError
        No fast bubble at the stereo instants, no consistent mapping, or fewer than
        ``min_pairs`` pairs (the messages name the ``bubbles.*`` key to change).
    Examples
    --------
    Twenty instants of four bubbles each, seen by the stereo rig through ``w = 0.3 z - 60``
    (mm) with 0.1 mm2 per px:

    >>> import numpy as np, pandas as pd
    >>> rng = np.random.default_rng(0)
    >>> k = np.repeat(np.arange(20), 4)
    >>> xy = rng.uniform(20, 300, (80, 2)); a_px = rng.uniform(30, 300, 80)
    >>> det = pd.DataFrame({"frame": 10 * k, "x_px": xy[:, 0], "y_px": xy[:, 1],
    ...                     "area_px": a_px, "touches_border": False})
    >>> cav = pd.DataFrame({"frame": k, "centroid_x_mm": 0.3 * xy[:, 0] - 60,
    ...                     "centroid_y_mm": 0.3 * xy[:, 1], "area_mm2": 0.1 * a_px,
    ...                     "x_c": (0.3 * xy[:, 0] - 60) / 200})
    >>> pairs, report = pair_with_stereo(det, cav, stereo_every=10, position_degree=1)
    >>> report["n_pairs"], bool(np.allclose(pairs["area_mm2"] / pairs["area_px"], 0.1))
    (80, True)
    """
    every, off = int(stereo_every), int(stereo_offset)
    gate, min_pairs = float(pair_gate_mm), int(min_pairs)
    d = det[~det["touches_border"].astype(bool)]
    d = d[(d["frame"] - off) % every == 0]
    d = d.assign(stereo_frame=(d["frame"] - off) // every)
    cav = cavities[cavities["frame"].isin(np.unique(d["stereo_frame"]))]
    if len(d) == 0 or len(cav) == 0:
        raise InputError(f"no fast bubble at the instants of the stereo frames "
                         f"({len(d)} fast detections on synchronous frames, {len(cav)} stereo "
                         "cavities there): check `bubbles.stereo_every`, `bubbles.stereo_offset` "
                         "and that the fast video and data/cavities.parquet cover the same time")
    # 1. putative pairs: every fast bubble with every stereo cavity of the same instant
    nd = d["stereo_frame"].value_counts()
    nc = cav["frame"].value_counts()
    n_put = int((nd * nc.reindex(nd.index).fillna(0)).sum())
    # 2.-3. two-point similarity hypotheses with a consistent scale, scored over many
    # instants; then RANSAC homography on the pairs the best one explains
    S0 = best_similarity(d, cav, gate_mm=3.0 * gate)
    if S0 is None:
        raise InputError("no consistent fast-image -> foil mapping found among the bubbles of "
                         "the synchronous frames; check `bubbles.stereo_every` / "
                         "`stereo_offset` or analyse more frames")
    a_sim, b_sim, refl = S0
    pd_xy = apply_similarity(d[["x_px", "y_px"]].to_numpy(float), a_sim, b_sim, refl)
    di0, ci0 = match_instants(pd_xy, d["stereo_frame"].to_numpy(),
                               cav[["centroid_x_mm", "centroid_y_mm"]].to_numpy(float),
                               cav["frame"].to_numpy(), 3.0 * gate)[:2]
    if len(di0) < max(8, min_pairs // 2):
        raise InputError(f"only {len(di0)} fast-stereo pairs agree with the best mapping; "
                         "analyse more frames or raise `bubbles.pair_gate_mm`")
    src = d[["x_px", "y_px"]].to_numpy(np.float64)[di0]
    dst = cav[["centroid_x_mm", "centroid_y_mm"]].to_numpy(np.float64)[ci0]
    Hs, mask = cv2.findHomography(src, dst, cv2.RANSAC, float(pair_ransac_mm),
                                  maxIters=5000, confidence=0.999)
    if Hs is None:
        raise InputError("the fast-image -> foil homography failed on the candidate pairs; "
                         "raise `bubbles.pair_ransac_mm`")
    H = Hs / Hs[2, 2]
    n_ransac = int(np.count_nonzero(
        np.linalg.norm(cv2.perspectiveTransform(src[None], H)[0] - dst, axis=1)
        <= pair_ransac_mm))
    n_sim = int(len(di0))
    # 4. per-instant one-to-one matching, polynomial refinement
    det_xy = d[["x_px", "y_px"]].to_numpy(float)
    cav_xy = cav[["centroid_x_mm", "centroid_y_mm"]].to_numpy(float)
    predict = lambda xy: cv2.perspectiveTransform(xy[None].astype(np.float64), H)[0]
    sf_d, sf_c = d["stereo_frame"].to_numpy(), cav["frame"].to_numpy()
    centre = (float(det["x_px"].mean()), float(det["y_px"].mean()))
    norm = float(max(np.ptp(det["x_px"]), np.ptp(det["y_px"]), 1.0)) / 2
    poly = None
    for _ in range(3):
        pred = predict(det_xy)
        di, ci, res = match_instants(pred, sf_d, cav_xy, sf_c, gate)
        deg = int(position_degree)
        if len(di) < max(min_pairs, 3 * (deg + 1) * (deg + 2) // 2):
            break
        M = monomials(det_xy[di, 0], det_xy[di, 1], deg, centre, norm)
        cx, kx = trimmed_lstsq(M, cav_xy[ci, 0])
        cy, ky = trimmed_lstsq(M, cav_xy[ci, 1])
        poly = (cx, cy)
        predict = lambda xy, cx=cx, cy=cy: np.column_stack([
            monomials(xy[:, 0], xy[:, 1], deg, centre, norm) @ cx,
            monomials(xy[:, 0], xy[:, 1], deg, centre, norm) @ cy])
    if len(di) < min_pairs:
        raise InputError(f"only {len(di)} fast-stereo pairs within `bubbles.pair_gate_mm` = "
                         f"{pair_gate_mm} mm; need `bubbles.min_pairs` = {min_pairs}")
    drow, crow = d.iloc[di], cav.iloc[ci]
    pairs = pd.DataFrame({
        "frame": drow["frame"].to_numpy(), "stereo_frame": drow["stereo_frame"].to_numpy(),
        "x_px": drow["x_px"].to_numpy(float), "y_px": drow["y_px"].to_numpy(float),
        "area_px": drow["area_px"].to_numpy(float),
        "area_mm2": crow["area_mm2"].to_numpy(float), "x_c": crow["x_c"].to_numpy(float),
        "x_mm": crow["centroid_x_mm"].to_numpy(float),
        "y_mm": crow["centroid_y_mm"].to_numpy(float), "residual_mm": res,
        "det_index": drow.index.to_numpy(), "cavity_index": crow.index.to_numpy()})
    report = {"n_sync_frames": int(np.unique(sf_d).size), "n_putative": int(n_put),
              "n_similarity_pairs": n_sim, "n_ransac_inliers": n_ransac, "n_pairs": int(len(pairs)),
              "median_residual_mm": float(np.median(res)), "homography": H.tolist(),
              "refined_polynomial": poly is not None}
    return pairs.sort_values(["frame", "x_px"]).reset_index(drop=True), report


def fit_scale(pairs: pd.DataFrame, *, degree: int = 1, centre_px=None, norm_px=None,
              fit_edge: bool = False, edge_range_px=(-1.0, 3.0)) -> ScaleFit:
    """Fit the pixel-area -> mm2 scale on the fast-stereo pairs (robust, log-ratio polynomial).

    The polynomial of ``log(area_mm2 / area_px)`` is fitted by least absolute deviations (a
    median fit), so stereo cavities that hold several bubbles, or a skewed stereo area error,
    do not pull the scale; ``scatter_pct`` is the robust spread of the residuals.

    Parameters
    ----------
    pairs : DataFrame
        ``x_px, y_px, area_px`` (fast) and ``area_mm2`` (stereo), e.g. :func:`pair_with_stereo`.
    degree : int
        Degree of the polynomial in the normalised fast-image position (0 = one constant ratio).
    fit_edge : bool
        Also fit the segmenter's edge offset ``edge_px`` (see :class:`ScaleFit`) by a search
        over ``edge_range_px`` [px] minimising the absolute log residuals: small bubbles are
        inflated more than big ones by a rim of constant width, which a single ratio cannot
        follow. False: ``edge_px = 0``.
    centre_px : (2,) tuple of float, optional
        Normalisation centre [px]; default the pairs' mean position.
    norm_px : float, optional
        Normalisation length [px]; default half the larger extent of the pairs.
    edge_range_px : (2,) tuple of float
        Search range of ``edge_px`` [px].

    Returns
    -------
    ScaleFit

    Raises
    ------
    InputError
        Missing columns, non-positive areas or too few pairs for ``degree``.

    Examples
    --------
    A uniform 0.2 mm2/px, with one agglomerate (three times too large) among the pairs:

    >>> import numpy as np, pandas as pd
    >>> rng = np.random.default_rng(0)
    >>> a_px = rng.uniform(20, 200, 40)
    >>> pairs = pd.DataFrame({"x_px": rng.uniform(0, 300, 40), "y_px": rng.uniform(0, 200, 40),
    ...                       "area_px": a_px, "area_mm2": 0.2 * a_px})
    >>> pairs.loc[0, "area_mm2"] *= 3
    >>> f = fit_scale(pairs, degree=0)
    >>> round(f.coefficient_mm2_px, 4), f.n_inliers
    (0.2, 39)
    """
    need = ["x_px", "y_px", "area_px", "area_mm2"]
    if not isinstance(pairs, pd.DataFrame) or any(c not in pairs for c in need):
        raise InputError(f"`pairs` must be a DataFrame with columns {need}")
    x, y = pairs["x_px"].to_numpy(float), pairs["y_px"].to_numpy(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        lr = np.log(pairs["area_mm2"].to_numpy(float) / pairs["area_px"].to_numpy(float))
    if not np.all(np.isfinite(lr)):
        raise InputError("`pairs` holds non-positive areas; drop those rows first")
    n_coef = (degree + 1) * (degree + 2) // 2
    if len(pairs) < max(4, 2 * n_coef):
        raise InputError(f"{len(pairs)} pairs are too few for a degree-{degree} scale fit "
                         f"(need >= {max(4, 2 * n_coef)}); lower `bubbles.scale_degree`")
    centre = centre_px or (float(x.mean()), float(y.mean()))
    norm = norm_px or float(max(np.ptp(x), np.ptp(y), 1.0)) / 2
    M = monomials(x, y, degree, centre, norm)
    a_px = pairs["area_px"].to_numpy(float)
    log_mm2 = np.log(pairs["area_mm2"].to_numpy(float))

    def _fit(edge):
        lr_e = log_mm2 - 2 * np.log(np.maximum(np.sqrt(a_px) - edge, 0.5))
        coef_e, keep_e = l1_lstsq(M, lr_e)
        return coef_e, keep_e, lr_e - M @ coef_e

    edge = 0.0
    if fit_edge:
        grid = np.linspace(float(edge_range_px[0]), float(edge_range_px[1]), 81)
        cost = [np.abs(_fit(e)[2]).sum() for e in grid]
        edge = float(grid[int(np.argmin(cost))])
    coef, keep, r = _fit(edge)
    scatter = 100 * 1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep]))))
    return ScaleFit(degree=int(degree), coef=tuple(float(c) for c in coef),
                    centre_px=tuple(centre), norm_px=float(norm),
                    coefficient_mm2_px=float(np.exp(coef[0])), scatter_pct=scatter,
                    n_pairs=int(len(pairs)), n_inliers=int(keep.sum()), edge_px=edge)


def fit_position(pairs: pd.DataFrame, *, degree: int = 2, centre_px=None,
                 norm_px=None) -> PositionFit:
    """Fit ``x_c``, ``x_mm``, ``y_mm`` of the stereo cavities as polynomials of the fast-image
    position of their partners (trimmed least squares, :func:`cavilib.robust.trimmed_lstsq`).

    Parameters
    ----------
    pairs : DataFrame
        ``x_px, y_px`` [px] (fast) and ``x_c`` [-], ``x_mm, y_mm`` [mm] (stereo).
    degree : int
        Polynomial degree in the normalised fast-image position.
    centre_px, norm_px : optional
        Normalisation (see :func:`fit_scale`).

    Returns
    -------
    PositionFit
        Callable: ``fit(x_px, y_px)`` gives ``{'x_c', 'x_mm', 'y_mm'}``; ``rms`` per output on
        the kept pairs.

    Raises
    ------
    InputError
        Missing columns or too few pairs for ``degree``.

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> x, y = np.meshgrid(np.arange(0.0, 300, 30), np.arange(0.0, 200, 40))
    >>> x, y = x.ravel(), y.ravel()
    >>> pairs = pd.DataFrame({"x_px": x, "y_px": y, "x_mm": 0.35 * x - 90, "y_mm": 0.33 * y,
    ...                       "x_c": (0.35 * x - 90) / 200})
    >>> f = fit_position(pairs, degree=1)
    >>> round(float(f(np.array([150.0]), np.array([100.0]))["x_mm"][0]), 6)
    -37.5
    """
    need = ["x_px", "y_px", "x_c", "x_mm", "y_mm"]
    if not isinstance(pairs, pd.DataFrame) or any(c not in pairs for c in need):
        raise InputError(f"`pairs` must be a DataFrame with columns {need}")
    x, y = pairs["x_px"].to_numpy(float), pairs["y_px"].to_numpy(float)
    n_coef = (degree + 1) * (degree + 2) // 2
    if len(pairs) < 2 * n_coef:
        raise InputError(f"{len(pairs)} pairs are too few for a degree-{degree} position fit; "
                         "lower `bubbles.position_degree`")
    centre = centre_px or (float(x.mean()), float(y.mean()))
    norm = norm_px or float(max(np.ptp(x), np.ptp(y), 1.0)) / 2
    M = monomials(x, y, degree, centre, norm)
    coef, rms = {}, {}
    for k in ("x_c", "x_mm", "y_mm"):
        v = pairs[k].to_numpy(float)
        c, keep = trimmed_lstsq(M, v)
        coef[k] = tuple(float(t) for t in c)
        rms[k] = float(np.sqrt(np.mean((v - M @ c)[keep] ** 2)))
    return PositionFit(int(degree), coef, tuple(centre), float(norm), rms)


def apply_calibration(tracks: pd.DataFrame, scale: ScaleFit, position: PositionFit) -> pd.DataFrame:
    """Add ``area_mm2``, ``x_c``, ``x_mm``, ``y_mm`` to fast-camera rows (a copy).

    Parameters
    ----------
    tracks : DataFrame
        Rows with ``x_px, y_px`` [px] and ``area_px`` [px2] (detections or tracks).
    scale : ScaleFit
        From :func:`fit_scale`.
    position : PositionFit
        From :func:`fit_position`.

    Returns
    -------
    DataFrame
        A copy of ``tracks`` with ``area_mm2`` [mm2], ``x_c`` [-], ``x_mm``, ``y_mm`` [mm].

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> x, y = np.meshgrid(np.arange(0.0, 300, 30), np.arange(0.0, 200, 40))
    >>> pairs = pd.DataFrame({"x_px": x.ravel(), "y_px": y.ravel(), "area_px": 50.0,
    ...                       "area_mm2": 10.0, "x_mm": 0.3 * x.ravel(), "y_mm": 0.3 * y.ravel(),
    ...                       "x_c": 0.3 * x.ravel() / 200})
    >>> rows = pd.DataFrame({"x_px": [100.0], "y_px": [20.0], "area_px": [80.0]})
    >>> out = apply_calibration(rows, fit_scale(pairs, degree=0), fit_position(pairs, degree=1))
    >>> out[["area_mm2", "x_mm", "y_mm"]].round(6).values.tolist()
    [[16.0, 30.0, 6.0]]
    """
    x = tracks["x_px"].to_numpy(float)
    y = tracks["y_px"].to_numpy(float)
    out = tracks.copy()
    out["area_mm2"] = scale.area_mm2(tracks["area_px"].to_numpy(float), x, y)
    for k, v in position(x, y).items():
        out[k] = v
    return out
