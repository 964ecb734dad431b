"""Plücker lines (joint axes), batched over leading axes.

Layout: ``line : ndarray, shape (..., 6)``, ``(sx, sy, sz, s0x, s0y, s0z)``: unit direction ``s``
and moment ``s0 = c x s`` for any point ``c`` on the line, so ``s . s0 = 0``. ``(s, s0)`` and
``(-s, -s0)`` are the same line with opposite sense.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from synth.dq import qconj, qmul, quat_from_rotvec

__all__ = [
    "from_point_direction",
    "point_on_line",
    "normalize",
    "validity_error",
    "common_normal",
    "common_normal_feet",
    "distance_angle",
    "same_line_error",
    "perpendicular_basis",
    "nearest_point",
    "displace_lines",
]

_PARALLEL_EPS = 1e-12


def _f(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def from_point_direction(point: npt.ArrayLike, direction: npt.ArrayLike) -> np.ndarray:
    """Line through ``point`` ``(..., 3)`` along ``direction`` ``(..., 3)`` (normalised here)."""
    point, d = _f(point), _f(direction)
    s = d / np.linalg.norm(d, axis=-1, keepdims=True)
    point, s = np.broadcast_arrays(point, s)
    return np.concatenate([s, np.cross(point, s)], axis=-1)


def point_on_line(line: npt.ArrayLike) -> np.ndarray:
    """The point of the line closest to the origin, ``s x s0`` (for unit ``s``)."""
    line = _f(line)
    return np.cross(line[..., :3], line[..., 3:])


def normalize(line: npt.ArrayLike) -> np.ndarray:
    """Scale to unit direction and remove the moment's component along ``s`` (Plücker condition)."""
    line = _f(line)
    n = np.linalg.norm(line[..., :3], axis=-1, keepdims=True)
    s, s0 = line[..., :3] / n, line[..., 3:] / n
    s0 = s0 - np.sum(s * s0, axis=-1, keepdims=True) * s
    return np.concatenate([s, s0], axis=-1)


def validity_error(line: npt.ArrayLike, length_scale: float = 1.0) -> np.ndarray:
    """``max(| |s| - 1 |, |s . s0| / L)``: distance from being a unit Plücker line."""
    line = _f(line)
    s, s0 = line[..., :3], line[..., 3:]
    return np.maximum(
        np.abs(np.linalg.norm(s, axis=-1) - 1.0),
        np.abs(np.sum(s * s0, axis=-1)) / length_scale,
    )


def common_normal(a: npt.ArrayLike,
                  b: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Common normal of two lines: feet ``(ca, cb)``, distance ``d >= 0`` and angle ``alpha``.

    ``alpha`` in ``[0, pi]`` is the angle from ``s_a`` to ``s_b``; for (nearly) parallel lines
    the feet are taken from ``a``'s point closest to the origin and the distance is the
    distance between the lines.
    """
    a, b = _f(a), _f(b)
    sa, sa0, sb, sb0 = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    n = np.cross(sa, sb)
    sin_a = np.linalg.norm(n, axis=-1)
    cos_a = np.sum(sa * sb, axis=-1)
    alpha = np.arctan2(sin_a, cos_a)
    pa, pb = point_on_line(a), point_on_line(b)
    parallel = sin_a < 1e-9
    # Skew case: the feet solve pa + u sa = pb + v sb + d n, projected on sa and sb.
    w = pb - pa
    saw, sbw = np.sum(sa * w, -1), np.sum(sb * w, -1)
    den = np.where(parallel, 1.0, sin_a**2)
    u = (saw - cos_a * sbw) / den
    v = (cos_a * saw - sbw) / den
    ca_skew = pa + u[..., None] * sa
    cb_skew = pb + v[..., None] * sb
    # Parallel case: project a's point onto b.
    ca_par = pa
    cb_par = pb + np.sum((pa - pb) * sb, -1)[..., None] * sb
    ca = np.where(parallel[..., None], ca_par, ca_skew)
    cb = np.where(parallel[..., None], cb_par, cb_skew)
    # The reciprocal product gives an accurate distance for skew lines: |sa.sb0 + sb.sa0| / sin.
    recip = np.abs(np.sum(sa * sb0, -1) + np.sum(sb * sa0, -1))
    d_skew = recip / np.where(parallel, 1.0, sin_a)
    d = np.where(parallel, np.linalg.norm(cb - ca, axis=-1), d_skew)
    return ca, cb, d, alpha


def common_normal_feet(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`common_normal`'s feet and distance for lines stored component first.

    ``a``, ``b``: ``(6, ...)`` (``a[i]`` is component ``i`` of every line). Returns ``(ca, cb, d)``,
    ``(3, ...)``, ``(3, ...)`` and ``(...)``: bit for bit :func:`common_normal`'s (the same
    operations in the same order, tested), but on contiguous component arrays rather than
    strided ``(..., 3)`` slices, which is what the ranking of 65,536 candidates x 31 links spends
    its time on.
    """
    sa, sa0, sb, sb0 = a[:3], a[3:], b[:3], b[3:]

    def cross(x, y):
        return (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])

    def dot(x, y):
        return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]

    n = cross(sa, sb)
    sin_a = np.sqrt(dot(n, n))
    cos_a = dot(sa, sb)
    pa, pb = cross(sa, sa0), cross(sb, sb0)
    parallel = sin_a < 1e-9
    w = [pb[i] - pa[i] for i in range(3)]
    saw, sbw = dot(sa, w), dot(sb, w)
    den = np.where(parallel, 1.0, sin_a**2)
    u = (saw - cos_a * sbw) / den
    v = (cos_a * saw - sbw) / den
    t = dot([pa[i] - pb[i] for i in range(3)], sb)
    ca = np.stack([np.where(parallel, pa[i], pa[i] + u * sa[i]) for i in range(3)])
    cb = np.stack([np.where(parallel, pb[i] + t * sb[i], pb[i] + v * sb[i]) for i in range(3)])
    recip = np.abs(dot(sa, sb0) + dot(sb, sa0))
    d_skew = recip / np.where(parallel, 1.0, sin_a)
    e = cb - ca
    d = np.where(parallel, np.sqrt(dot(e, e)), d_skew)
    return ca, cb, d


def distance_angle(a: npt.ArrayLike, b: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Distance along the common normal and angle in ``[0, pi]`` between lines ``a`` and ``b``."""
    _, _, d, alpha = common_normal(a, b)
    return d, alpha


def same_line_error(a: npt.ArrayLike, b: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """How far two lines are from being the same line, orientation-insensitive.

    Returns ``(distance, angle)`` where ``angle`` is in ``[0, pi/2]`` and ``distance`` is the
    larger of the distances of ``b``'s closest-to-origin point from ``a`` and vice versa.
    """
    a, b = _f(a), _f(b)
    sa, sb = a[..., :3], b[..., :3]
    ang = np.arctan2(np.linalg.norm(np.cross(sa, sb), axis=-1), np.abs(np.sum(sa * sb, -1)))

    def dist_point_line(x, line):
        s, s0 = line[..., :3], line[..., 3:]
        return np.linalg.norm(np.cross(x, s) - s0, axis=-1)

    d = np.maximum(dist_point_line(point_on_line(b), a), dist_point_line(point_on_line(a), b))
    return d, ang


def perpendicular_basis(s: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors ``u, v`` ``(..., 3)`` with ``(u, v, s)`` right-handed orthonormal, for unit ``s``.

    ``u`` is built from the coordinate axis least aligned with ``s`` (its component along ``s``
    is at most ``1/sqrt(3)``), so the construction never divides by a near-zero norm.
    """
    s = _f(s)
    k = np.argmin(np.abs(s), axis=-1)
    e = np.zeros_like(s)
    np.put_along_axis(e, k[..., None], 1.0, axis=-1)
    u = e - np.sum(e * s, -1, keepdims=True) * s
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return u, np.cross(s, u)


def nearest_point(line: npt.ArrayLike, x: npt.ArrayLike) -> np.ndarray:
    """The point of ``line`` nearest to the point ``x`` ``(..., 3)``."""
    line, x = _f(line), _f(x)
    s = line[..., :3]
    c = point_on_line(line)
    return c + np.sum((x - c) * s, -1, keepdims=True) * s


def displace_lines(line: npt.ArrayLike, tilt: npt.ArrayLike, shift: npt.ArrayLike,
                   pivot: npt.ArrayLike) -> np.ndarray:
    """Lines tilted about a point of theirs and shifted perpendicular to themselves.

    ``tilt`` ``(..., 2)``: rotation vector ``tilt[0] u + tilt[1] v`` (radians) about the point
    of the line nearest ``pivot`` ``(..., 3)``, with ``(u, v)`` :func:`perpendicular_basis` of the
    direction (a rotation about a perpendicular direction: the tilt angle is ``|tilt|``).
    ``shift`` ``(..., 2)``: then the line moves by ``shift[0] u + shift[1] v`` (task units).
    """
    line = _f(line)
    s = line[..., :3]
    u, v = perpendicular_basis(s)
    tilt, shift = _f(tilt), _f(shift)
    c = nearest_point(line, pivot)
    q = quat_from_rotvec(tilt[..., :1] * u + tilt[..., 1:] * v)
    s2 = qmul(qmul(q, np.concatenate([np.zeros(s.shape[:-1] + (1,)), s], -1)), qconj(q))[..., 1:]
    s2 = s2 / np.linalg.norm(s2, axis=-1, keepdims=True)
    c2 = c + shift[..., :1] * u + shift[..., 1:] * v
    return from_point_direction(c2, s2)
