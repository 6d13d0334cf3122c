"""Robust statistics and fits: MAD, trimmed and L1 least squares, one RANSAC line.

Used by the fast-stereo scale and position fits (:mod:`cavilib.fastscale`) and the
RANSAC-filtered feature correlations (:func:`cavilib.features.correlations`). All functions take
arrays and return arrays; none modifies its inputs.
"""
from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "mad", "robust_scale", "trimmed_lstsq", "l1_lstsq", "ransac_line"]

#: 1 / Phi^-1(3/4): the median absolute deviation of a normal sample times this is its sigma
MAD_TO_SIGMA = 1.4826


def mad(x, *, centre=None) -> float:
    """Robust standard deviation ``1.4826 * median |x - centre|``.

    Parameters
    ----------
    x : array_like
        Values (any unit; the result has the same unit).
    centre : float, optional
        The centre; default the median of ``x``.

    Returns
    -------
    float
        The scaled median absolute deviation (``sigma`` for normal data).

    Examples
    --------
    >>> round(mad([1.0, 2.0, 3.0, 4.0, 100.0]), 4)
    1.4826
    """
    v = np.asarray(x, float)
    c = np.median(v) if centre is None else centre
    return float(MAD_TO_SIGMA * np.median(np.abs(v - c)))


def robust_scale(x) -> tuple[float, float]:
    """Median and robust spread of ``x`` (:func:`mad`; the standard deviation when the MAD is 0).

    Returns
    -------
    (median, scale) : floats, in the unit of ``x``.
    """
    v = np.asarray(x, float)
    med = np.median(v)
    s = mad(v, centre=med)
    if s <= 0:
        s = v.std()
    return med, s


def trimmed_lstsq(M, y, *, k: float = 3.0, iterations: int = 4):
    """Least squares with iterative rejection of residuals beyond ``k`` robust sigmas.

    The threshold applies to ``|r|`` with the sigma of the kept residuals about their median;
    if fewer than ``p + 1`` residuals pass (a first fit pulled far off by the outliers), the
    current fit is returned with its points.

    Parameters
    ----------
    M : (n, p) ndarray
        Design matrix.
    y : (n,) ndarray
        Observations.
    k : float
        Rejection threshold in robust sigmas (:func:`mad` of the kept residuals).
    iterations : int
        Most refits.

    Returns
    -------
    coef : (p,) ndarray
    keep : (n,) bool ndarray
        The observations of the last fit.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.arange(10.0); y = 2 * x + 1; y[3] = 50.0
    >>> coef, keep = trimmed_lstsq(np.column_stack([np.ones(10), x]), y)
    >>> np.round(coef, 6).tolist(), int(keep.sum())
    ([1.0, 2.0], 9)
    """
    keep = np.ones(y.size, bool)
    coef = np.linalg.lstsq(M, y, rcond=None)[0]
    for _ in range(iterations):
        r = y - M @ coef
        s = mad(r[keep])
        if not np.isfinite(s) or s <= 0:
            break
        new = np.abs(r) <= k * s
        if new.sum() < M.shape[1] + 1 or np.array_equal(new, keep):
            keep = new if new.sum() >= M.shape[1] + 1 else keep
            break
        keep = new
        coef = np.linalg.lstsq(M[keep], y[keep], rcond=None)[0]
    return coef, keep


def l1_lstsq(M, y, *, iterations: int = 30, eps: float = 1e-4):
    """Least absolute deviations by iteratively reweighted least squares (a median fit).

    Parameters
    ----------
    M : (n, p) ndarray
        Design matrix.
    y : (n,) ndarray
        Observations.
    iterations : int
        Most reweighting steps.
    eps : float
        Smallest residual used in the weights ``1 / |r|`` (unit of ``y``).

    Returns
    -------
    coef : (p,) ndarray
    inliers : (n,) bool ndarray
        Residuals within 3 robust sigmas of the fit (all True when the MAD is 0).

    Examples
    --------
    >>> import numpy as np
    >>> y = np.array([1.0, 1.1, 0.9, 1.0, 9.0])
    >>> coef, inl = l1_lstsq(np.ones((5, 1)), y)
    >>> round(float(coef[0]), 3), inl.tolist()
    (1.0, [True, True, True, True, False])
    """
    coef = np.linalg.lstsq(M, y, rcond=None)[0]
    for _ in range(iterations):
        w = 1.0 / np.maximum(np.abs(y - M @ coef), eps)
        sw = np.sqrt(w)
        new = np.linalg.lstsq(M * sw[:, None], y * sw, rcond=None)[0]
        if np.allclose(new, coef, atol=1e-9):
            break
        coef = new
    r = y - M @ coef
    s = MAD_TO_SIGMA * np.median(np.abs(r))
    return coef, np.abs(r) <= 3.0 * s if s > 0 else np.ones(y.size, bool)


def ransac_line(x, y, *, n_iter: int = 300, k: float = 3.0, rng=None):
    """Inliers of a RANSAC straight line with orthogonal residuals in robust units.

    Both variables are centred by their median and scaled by their robust spread
    (:func:`robust_scale`), so the fit is symmetric in x and y. ``n_iter`` lines through random
    point pairs are scored by their median absolute residual (least median of squares); the
    threshold is ``k`` times the robust scale ``1.4826 * median |r|`` of the best line. The
    inliers are refitted by total least squares and the threshold applied once more.

    Parameters
    ----------
    x, y : (n,) ndarray
        Finite values (n >= 2).
    n_iter : int
        Number of random lines.
    k : float
        Threshold in robust sigmas.
    rng : numpy.random.Generator or int, optional
        Randomness (a seed gives a new generator; default seed 0).

    Returns
    -------
    (n,) bool ndarray
        The inliers (all True when x or y has no spread).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> x = np.arange(20.0); y = 3 * x - 2 + rng.normal(0, 0.5, 20); y[[4, 11]] += [40.0, -35.0]
    >>> np.flatnonzero(~ransac_line(x, y, rng=1)).tolist()
    [4, 11]
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else rng)
    mx, sx = robust_scale(x)
    my, sy = robust_scale(y)
    if sx <= 0 or sy <= 0:
        return np.ones(x.size, bool)
    P = np.column_stack([(x - mx) / sx, (y - my) / sy])
    n = P.shape[0]
    i = rng.integers(0, n, n_iter)
    j = (i + rng.integers(1, n, n_iter)) % n
    d = P[j] - P[i]
    nrm = np.column_stack([-d[:, 1], d[:, 0]])
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 0
    nrm, p0 = nrm[ok] / ln[ok, None], P[i][ok]
    if nrm.shape[0] == 0:
        return np.ones(n, bool)
    r = np.abs(P @ nrm.T - np.einsum("kd,kd->k", p0, nrm)).T   # (n_lines, n_points)
    med = np.median(r, axis=1)
    b = int(np.argmin(med))
    scale = MAD_TO_SIGMA * med[b]
    if scale <= 0:
        return r[b] <= 1e-12
    inl = r[b] <= k * scale
    Q = P[inl]
    c = Q.mean(axis=0)
    _, _, vt = np.linalg.svd(Q - c, full_matrices=False)
    r2 = np.abs((P - c) @ vt[-1])
    return r2 <= k * scale
