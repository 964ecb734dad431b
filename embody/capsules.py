"""Exact distances between capsules: segments with a radius (a sphere is a segment of length 0).

The clearance of two capsules is the distance between their axis segments minus both radii. The
segment distance is the closed form of the closest points of two segments (clamped to both,
including parallel and degenerate segments), vectorised over any leading shape, with its
gradient with respect to the four end points (the envelope theorem: the closest points' own
motion does not change the distance to first order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["SegmentDistance", "segment_distance"]

#: Relative size below which a squared length (or the determinant of the closest-point system) is
#: zero: a segment shorter than ~1e-8 of the scale is a point, two segments whose directions
#: differ by less than ~1e-8 rad are parallel.
_TINY = 1e-16


@dataclass(frozen=True)
class SegmentDistance:
    """Closest points of segments ``p1 q1`` and ``p2 q2``: ``distance (...)``, the parameters
    ``s, t (...)`` in ``[0, 1]`` of the closest points ``p1 + s (q1 - p1)`` and ``p2 + t (q2 - p2)``,
    and ``direction (..., 3)``, the unit vector from the second closest point to the first (zero
    where the segments meet)."""

    distance: np.ndarray
    s: np.ndarray
    t: np.ndarray
    direction: np.ndarray

    def gradient(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``d distance / d (p1, q1, p2, q2)``, each ``(..., 3)``."""
        n, s, t = self.direction, self.s[..., None], self.t[..., None]
        return (1.0 - s) * n, s * n, -(1.0 - t) * n, -t * n


def segment_distance(p1: npt.ArrayLike, q1: npt.ArrayLike, p2: npt.ArrayLike,
                     q2: npt.ArrayLike) -> SegmentDistance:
    """Distance between segments ``p1 q1`` and ``p2 q2`` (all ``(..., 3)``, broadcast)."""
    p1, q1, p2, q2 = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (p1, q1, p2, q2)))
    # Component by component: the sweep's inner loop, where einsum's general machinery costs more
    # than the arithmetic.
    d1 = [q1[..., c] - p1[..., c] for c in range(3)]
    d2 = [q2[..., c] - p2[..., c] for c in range(3)]
    r = [p1[..., c] - p2[..., c] for c in range(3)]
    a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
    b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
    c_ = d1[0] * r[0] + d1[1] * r[1] + d1[2] * r[2]
    f = d2[0] * r[0] + d2[1] * r[1] + d2[2] * r[2]
    tiny = np.finfo(float).tiny
    scale = np.maximum(np.maximum(a, e), tiny)
    point1, point2 = a <= _TINY * scale, e <= _TINY * scale
    denom = a * e - b * b
    a_safe = np.where(point1, 1.0, a)
    e_safe = np.where(point2, 1.0, e)
    # Lines' closest point on segment 1 (s), clamped; parallel lines: s = 0.
    skew = denom > _TINY * np.maximum(a * e, tiny)
    s = np.where(skew, np.clip((b * f - c_ * e) / np.where(skew, denom, 1.0), 0.0, 1.0), 0.0)
    # The point of segment 2 nearest to it, then back to segment 1 if that was clamped.
    t = (b * s + f) / e_safe
    s_lo = np.clip(-c_ / a_safe, 0.0, 1.0)
    s = np.where(t < 0.0, s_lo, np.where(t > 1.0, np.clip((b - c_) / a_safe, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments: a point against a segment, or two points.
    s = np.where(point1, 0.0, s)
    t = np.where(point1 & ~point2, np.clip(f / e_safe, 0.0, 1.0), t)
    t = np.where(point2, 0.0, t)
    s = np.where(point2 & ~point1, s_lo, s)
    gap = [r[c] + s * d1[c] - t * d2[c] for c in range(3)]
    dist = np.sqrt(gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2])
    inv = np.where(dist > 0.0, 1.0 / np.where(dist > 0.0, dist, 1.0), 0.0)
    direction = np.stack([g * inv for g in gap], axis=-1)
    return SegmentDistance(dist, s, t, direction)
