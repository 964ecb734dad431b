"""The clamped cubic spline through a joint's angles at the task positions.

Validate replays every candidate along it (:func:`synth.motion.motion_angles`), and simgen's
joint ranges are its exact extremes (:func:`simgen.sim.motion_range`). Knots ``0..M-1`` (unit
spacing), zero slope at both ends (the joints start and stop at rest), continuous second
derivative. A few lines of numpy rather than scipy's ``CubicSpline``, whose import (~0.5 s)
would dominate a validation; the tests hold both against scipy's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["clamped_spline", "clamped_spline_range", "clamped_spline_slope_bound"]


def _slopes(y: np.ndarray) -> np.ndarray:
    """Knot slopes ``(M, J)``: zero at the ends; inside, ``m[i-1] + 4 m[i] + m[i+1] = 3 (y[i+1] - y[i-1])``."""
    M = y.shape[0]
    m = np.zeros_like(y)
    if M > 2:
        A = 4.0 * np.eye(M - 2) + np.eye(M - 2, k=1) + np.eye(M - 2, k=-1)
        m[1:-1] = np.linalg.solve(A, 3.0 * (y[2:] - y[:-2]))
    return m


def _hermite(y0, m0, y1, m1, t):
    t2, t3 = t * t, t * t * t
    return (2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * m1


def clamped_spline(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The spline through ``y (M, J)`` (``M >= 2``) at ``x (F,)`` in ``[0, M-1]``: ``(F, J)``;
    each segment is the Hermite cubic of its end values and slopes."""
    y = np.asarray(y, float)
    m = _slopes(y)
    k = np.minimum(np.floor(x).astype(int), y.shape[0] - 2)
    t = (x - k)[:, None]
    return _hermite(y[k], m[k], y[k + 1], m[k + 1], t)


def clamped_spline_range(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` ``(J,)``: the exact extremes of the spline through ``y (M, J)``, the knots
    and the stationary points inside the segments (roots of each segment's quadratic slope)."""
    y = np.asarray(y, float)
    lo, hi = y.min(axis=0), y.max(axis=0)
    if y.shape[0] < 2:
        return lo, hi
    m = _slopes(y)
    y0, y1, m0, m1 = y[:-1], y[1:], m[:-1], m[1:]  # (M-1, J) per segment
    # p'(t) = a t^2 + b t + c on t in [0, 1]
    a = 6.0 * (y0 - y1) + 3.0 * (m0 + m1)
    b = 6.0 * (y1 - y0) - 4.0 * m0 - 2.0 * m1
    c = m0
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4.0 * a * c
        root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
        quad = np.abs(a) > 1e-12 * (np.abs(b) + np.abs(c))
        t1 = np.where(quad, (-b - root) / (2.0 * a), -c / b)
        t2 = np.where(quad, (-b + root) / (2.0 * a), np.nan)
    for t in (t1, t2):
        inside = np.isfinite(t) & (t > 0.0) & (t < 1.0)
        v = np.where(inside, _hermite(y0, m0, y1, m1, np.where(inside, t, 0.0)), np.nan)
        lo = np.fmin(lo, np.nanmin(v, axis=0, initial=np.inf))
        hi = np.fmax(hi, np.nanmax(v, axis=0, initial=-np.inf))
    return lo, hi


def clamped_spline_slope_bound(y: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """``(n, J)``: the largest ``|dy/dx|`` of the spline through ``y (M, J)`` over each interval
    ``[x0[i], x1[i]]`` (``x0 <= x1``, each inside one segment ``[k, k + 1]``), exactly: the slope
    is a quadratic per segment, so its extremes are at the interval's ends or at its vertex."""
    y = np.asarray(y, float)
    x0, x1 = np.asarray(x0, float), np.asarray(x1, float)
    if y.shape[0] < 2:
        return np.zeros((x0.size, y.shape[1]))
    m = _slopes(y)
    k = np.minimum(np.floor(0.5 * (x0 + x1)).astype(int), y.shape[0] - 2)
    y0, y1, m0, m1 = y[k], y[k + 1], m[k], m[k + 1]
    a = 6.0 * (y0 - y1) + 3.0 * (m0 + m1)
    b = 6.0 * (y1 - y0) - 4.0 * m0 - 2.0 * m1
    c = m0
    t0, t1 = (x0 - k)[:, None], (x1 - k)[:, None]

    def slope(t):
        return np.abs((a * t + b) * t + c)

    best = np.maximum(slope(t0), slope(t1))
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = np.where(a != 0.0, -b / (2.0 * a), np.nan)
    inside = np.isfinite(tv) & (tv > t0) & (tv < t1)
    return np.where(inside, np.maximum(best, slope(np.where(inside, tv, 0.0))), best)
