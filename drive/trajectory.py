"""The motion through the task positions in seconds: a clamped C2 cubic spline in time.

The replayed motion (:mod:`synth.motion`) is the clamped cubic spline through the unwrapped task
angles at unit knot spacing. Here the same angles are reached at knot times
``t_0 = 0 < t_1 < ... < t_{M-1}`` (segment durations ``T_k = t_{k+1} - t_k``, seconds): one
cubic per segment and joint, continuous position, velocity and acceleration at the knots, zero
velocity at both ends. Position, velocity and acceleration are the polynomial and its exact
derivatives; every figure below (peaks, extremes) is computed from the polynomials, not sampled.

With equal durations the path is exactly the replayed motion, run at constant phase rate. Scaling
every duration by ``lambda`` keeps the path and divides every velocity by ``lambda`` and every
acceleration by ``lambda^2`` (the slope equations are homogeneous in the durations). The fastest
motion (:func:`fastest_motion`) uses that: for any shape of durations one scale puts the most
loaded joint exactly at its limit, and the shape is then improved by a local search.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hands_kernel.checks import number
from hands_kernel.errors import InputError
from hands_kernel.limits import MAX_PHYSICS_STEPS, check_cost
from synth.kinematics import unwrap_angles

__all__ = ["Trajectory", "MotionPlan", "timed_spline", "fastest_motion", "motion_of_duration", "sample_times",
           "utilisation"]

#: Shortest segment, relative to the longest, that the fastest-motion search may propose: a
#: segment through which no joint moves could otherwise shrink towards a zero-length knot interval.
MIN_SEGMENT_RATIO = 1e-3
#: The search stops when its step in log-duration falls below this (a relative change of 1e-7 of
#: one segment moves the total by less than that).
SEARCH_STEP_MIN = 1e-7
#: Most utilisation evaluations of one search (each costs one tridiagonal solve, O(M J)).
SEARCH_EVALUATIONS_MAX = 20_000


def _slopes(y: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Knot velocities ``(M, J)`` of the clamped C2 spline through ``y (M, J)`` with segment
    durations ``h (M-1,)``: zero at the ends; at interior knot ``i``

        h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1} = 3 (h_i s_{i-1} + h_{i-1} s_i),

    ``s_k`` the chord slope of segment ``k`` (continuity of the second derivative of the Hermite
    cubics). Strictly diagonally dominant, so the Thomas sweep without pivoting is stable."""
    M = y.shape[0]
    m = np.zeros_like(y)
    if M <= 2:
        return m
    s = np.diff(y, axis=0) / h[:, None]
    hl, hr = h[:-1], h[1:]  # h_{i-1}, h_i for interior knots i = 1..M-2
    diag = 2.0 * (hl + hr)
    lower, upper = hr, hl  # coefficient of m_{i-1}, m_{i+1}
    rhs = 3.0 * (hr[:, None] * s[:-1] + hl[:, None] * s[1:])
    n = M - 2
    cp = np.empty(n)
    dp = np.empty_like(rhs)
    cp[0] = upper[0] / diag[0]
    dp[0] = rhs[0] / diag[0]
    for i in range(1, n):
        den = diag[i] - lower[i] * cp[i - 1]
        cp[i] = upper[i] / den
        dp[i] = (rhs[i] - lower[i] * dp[i - 1]) / den
    x = np.empty_like(rhs)
    x[-1] = dp[-1]
    for i in range(n - 2, -1, -1):
        x[i] = dp[i] - cp[i] * x[i + 1]
    m[1:-1] = x
    return m


def _coefficients(y: np.ndarray, h: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per segment ``(a, b, c, d)`` ``(M-1, J)``: ``q = a + b tau + c tau^2 + d tau^3``, ``tau = t - t_k``."""
    hh = h[:, None]
    s = np.diff(y, axis=0) / hh
    m0, m1 = m[:-1], m[1:]
    return y[:-1], m0, (3.0 * s - 2.0 * m0 - m1) / hh, (m0 + m1 - 2.0 * s) / (hh * hh)


def _peak_speed(b, c, d, h):
    """Exact ``max |q'|`` per segment and joint ``(M-1, J)``, and the ``tau`` where it is reached:
    the velocity is a quadratic, so its extremes are at the segment's ends or at its vertex."""
    hh = np.broadcast_to(h[:, None], b.shape)
    v0, v1 = np.abs(b), np.abs(b + (2.0 * c + 3.0 * d * hh) * hh)
    best = np.maximum(v0, v1)
    at = np.where(v1 > v0, hh, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = np.where(d != 0.0, -c / (3.0 * d), np.nan)
    inside = np.isfinite(tv) & (tv > 0.0) & (tv < hh)
    tv = np.where(inside, tv, 0.0)
    vv = np.abs(b + (2.0 * c + 3.0 * d * tv) * tv)
    take = inside & (vv > best)
    return np.where(take, vv, best), np.where(take, tv, at)


def _peak_acceleration(c, d, h):
    """Exact ``max |q''|`` per segment and joint (linear in ``tau``: at an end), and its ``tau``."""
    hh = np.broadcast_to(h[:, None], c.shape)
    a0, a1 = np.abs(2.0 * c), np.abs(2.0 * c + 6.0 * d * hh)
    return np.maximum(a0, a1), np.where(a1 > a0, hh, 0.0)


@dataclass(frozen=True)
class Trajectory:
    """The clamped C2 cubic spline in time through ``angles (M, J)`` (rad, unwrapped, joint-index
    order) at ``knots (M,)`` (s, ``knots[0] == 0``); ``slopes (M, J)`` the knot velocities (rad/s)."""

    knots: np.ndarray
    angles: np.ndarray
    slopes: np.ndarray

    @property
    def durations(self) -> np.ndarray:
        """Segment durations ``(M-1,)``, seconds."""
        return np.diff(self.knots)

    @property
    def duration(self) -> float:
        """The whole motion, seconds."""
        return float(self.knots[-1])

    @property
    def joint_count(self) -> int:
        return int(self.angles.shape[1])

    def _coeffs(self):
        return _coefficients(self.angles, self.durations, self.slopes)

    def evaluate(self, t: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, qd, qdd)``, each ``(F, J)`` (rad, rad/s, rad/s^2), at times ``t (F,)`` in seconds
        (clamped to ``[0, duration]``): the polynomials and their exact derivatives."""
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        a, b, c, d = self._coeffs()
        k = np.clip(np.searchsorted(self.knots, tt, side="right") - 1, 0, len(self.knots) - 2)
        tau = (tt - self.knots[k])[:, None]
        a, b, c, d = a[k], b[k], c[k], d[k]
        q = a + tau * (b + tau * (c + tau * d))
        qd = b + tau * (2.0 * c + 3.0 * d * tau)
        qdd = 2.0 * c + 6.0 * d * tau
        return q, qd, qdd

    def peak_speed(self) -> tuple[np.ndarray, np.ndarray]:
        """``(peak |qd|, time)`` per joint ``(J,)``, rad/s and s, exact (see :func:`_peak_speed`)."""
        _, b, c, d = self._coeffs()
        v, tau = _peak_speed(b, c, d, self.durations)
        k = np.argmax(v, axis=0)
        cols = np.arange(v.shape[1])
        return v[k, cols], self.knots[k] + tau[k, cols]

    def peak_acceleration(self) -> tuple[np.ndarray, np.ndarray]:
        """``(peak |qdd|, time)`` per joint ``(J,)``, rad/s^2 and s, exact (at a knot: the
        acceleration is linear within a segment)."""
        _, _, c, d = self._coeffs()
        acc, tau = _peak_acceleration(c, d, self.durations)
        k = np.argmax(acc, axis=0)
        cols = np.arange(acc.shape[1])
        return acc[k, cols], self.knots[k] + tau[k, cols]

    def range(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` ``(J,)``: the exact extremes of every joint's angle along the motion (the
        knots and the roots of each segment's velocity). Unequal durations move the path between
        the knots, so joint ranges must come from this, not from the unit-spaced spline."""
        a, b, c, d = self._coeffs()
        h = np.broadcast_to(self.durations[:, None], a.shape)
        lo, hi = self.angles.min(axis=0), self.angles.max(axis=0)
        A, B, C = 3.0 * d, 2.0 * c, b  # q' = A tau^2 + B tau + C
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = B * B - 4.0 * A * C
            root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
            # the numerically stable pair of roots: q = -(B + sign(B) root) / 2, roots q / A and C / q
            qq = -0.5 * (B + np.where(B >= 0.0, 1.0, -1.0) * root)
            quad = np.abs(A) > 1e-300
            r1 = np.where(quad, qq / A, -C / B)
            r2 = np.where(quad, C / qq, np.nan)
        for r in (r1, r2):
            inside = np.isfinite(r) & (r > 0.0) & (r < h)
            tau = np.where(inside, r, 0.0)
            v = np.where(inside, a + tau * (b + tau * (c + tau * d)), np.nan)
            lo = np.fmin(lo, np.nanmin(v, axis=0, initial=np.inf))
            hi = np.fmax(hi, np.nanmax(v, axis=0, initial=-np.inf))
        return lo, hi


def _prepare(angles: npt.ArrayLike, unwrap: bool) -> np.ndarray:
    y = np.array(angles, dtype=float)
    if y.ndim != 2 or y.shape[0] < 2 or not np.isfinite(y).all():
        raise InputError(f"angles: expected finite joint angles of shape (M >= 2, J), got shape {y.shape}")
    return unwrap_angles(y) if unwrap else y


def timed_spline(angles: npt.ArrayLike, durations: npt.ArrayLike, *, unwrap: bool = True) -> Trajectory:
    """The spline through ``angles (M, J)`` (task positions, joint-index order; unwrapped as the
    replay does unless ``unwrap=False``) with segment ``durations (M-1,)`` in seconds."""
    y = _prepare(angles, unwrap)
    h = np.array(durations, dtype=float).reshape(-1)
    if h.shape != (y.shape[0] - 1,):
        raise InputError(f"durations: expected {y.shape[0] - 1} segment durations, got {h.size}")
    for k, v in enumerate(h):
        number(f"duration of segment {k + 1}", v)
    knots = np.concatenate([[0.0], np.cumsum(h)])
    return Trajectory(knots, y, _slopes(y, h))


def _limits(name: str, value: npt.ArrayLike | None, J: int) -> np.ndarray | None:
    if value is None:
        return None
    v = np.array(value, dtype=float).reshape(-1)
    if v.size == 1:
        v = np.full(J, float(v[0]))
    if v.shape != (J,):
        raise InputError(f"{name}: expected one limit per joint ({J}), got {v.size}")
    for j, x in enumerate(v):
        number(f"{name} of joint {j}", x)
    return v


def utilisation(y: np.ndarray, h: np.ndarray, speed_limit: np.ndarray,
                accel_limit: np.ndarray | None = None) -> tuple[float, tuple[int, int, str]]:
    """How far the spline through ``y (M, J)`` with durations ``h`` is from the limits: the largest
    over joints and times of ``|qd| / v_j`` and of ``sqrt(|qdd| / a_j)`` (both scale as
    ``1 / lambda`` when every duration is scaled by ``lambda``). Returns it and where it is reached,
    ``(joint, segment, "speed" | "acceleration")``."""
    _, b, c, d = _coefficients(y, h, _slopes(y, h))
    v, _ = _peak_speed(b, c, d, h)
    uv = v / speed_limit
    kv, jv = np.unravel_index(int(np.argmax(uv)), uv.shape)
    best, where = float(uv[kv, jv]), (int(jv), int(kv), "speed")
    if accel_limit is not None:
        acc, _ = _peak_acceleration(c, d, h)
        ua = np.sqrt(acc / accel_limit)
        ka, ja = np.unravel_index(int(np.argmax(ua)), ua.shape)
        if ua[ka, ja] > best:
            best, where = float(ua[ka, ja]), (int(ja), int(ka), "acceleration")
    return best, where


@dataclass(frozen=True)
class MotionPlan:
    """A timed motion and how it was chosen.

    ``method``: ``"fastest"`` (:func:`fastest_motion`) or ``"duration"``
    (:func:`motion_of_duration`); ``speed_limit``, ``accel_limit`` ``(J,)`` (rad/s, rad/s^2) the
    limits it respects (``None`` where none was given); ``binding``: ``(joint, segment, kind)``
    where the largest utilisation is reached; ``utilisation``: that value (1 for the fastest motion,
    to rounding: some joint is at its limit); ``equal_duration``: the fastest motion with equal
    segment durations (the replayed path), seconds, for comparison; ``evaluations``: utilisation
    evaluations the search used."""

    trajectory: Trajectory
    method: str
    speed_limit: np.ndarray | None
    accel_limit: np.ndarray | None
    binding: tuple[int, int, str] | None
    utilisation: float | None
    equal_duration: float | None
    evaluations: int

    @property
    def duration(self) -> float:
        return self.trajectory.duration

    def to_dict(self) -> dict:
        t = self.trajectory
        return {"method": self.method, "duration_s": t.duration, "segment_durations_s": t.durations.tolist(),
                "speed_limit_rad_s": None if self.speed_limit is None else self.speed_limit.tolist(),
                "acceleration_limit_rad_s2": None if self.accel_limit is None else self.accel_limit.tolist(),
                "binding": None if self.binding is None else
                {"joint": self.binding[0], "segment": self.binding[1] + 1, "limit": self.binding[2]},
                "utilisation": self.utilisation, "equal_segments_duration_s": self.equal_duration}


def fastest_motion(angles: npt.ArrayLike, speed_limit: npt.ArrayLike, accel_limit: npt.ArrayLike | None = None,
                   *, unwrap: bool = True) -> MotionPlan:
    """The fastest clamped C2 spline through the task angles ``(M, J)`` within every joint's speed
    limit ``speed_limit`` (``(J,)`` or one number, rad/s) and, optionally, acceleration limit
    ``accel_limit`` (rad/s^2).

    Method. For durations ``h`` let ``u(h)`` be the :func:`utilisation`; ``u(lambda h) = u(h) /
    lambda``, so the shape ``h`` run at scale ``u(h)`` is feasible with some joint exactly at its
    limit, and takes ``D(h) = u(h) sum(h)``. Minimising ``D`` over shapes (a function of ``M - 2``
    ratios) starts from the better of two shapes, equal durations (the replayed path) and the
    per-segment demand ``max_j max(|dq_kj| / v_j, sqrt(|dq_kj| / a_j))``, and runs a coordinate
    pattern search on the log-durations (steps halved from 0.5 to :data:`SEARCH_STEP_MIN`), keeping
    only improvements. The result is feasible and tight by construction; it is a local optimum of
    the shape (exact for ``M = 2``: one segment, ``T = 1.5 |dq| / v``).
    """
    y = _prepare(angles, unwrap)
    M, J = y.shape
    V = _limits("speed limit", speed_limit, J)
    A = _limits("acceleration limit", accel_limit, J)
    assert V is not None
    dq = np.abs(np.diff(y, axis=0))
    if not (dq > 0.0).any():
        raise InputError("the motion moves no joint between its task positions: no speed limit sets a "
                         "duration (give the duration in seconds instead)")
    evals = 0

    def total(logh: np.ndarray) -> float:
        nonlocal evals
        evals += 1
        h = np.exp(logh)
        return utilisation(y, h, V, A)[0] * float(h.sum())

    demand = (dq / V).max(axis=1)
    if A is not None:
        demand = np.maximum(demand, np.sqrt(dq / A).max(axis=1))
    demand = np.maximum(demand, MIN_SEGMENT_RATIO * demand.max())
    equal = np.zeros(M - 1)
    equal_D = total(equal)
    starts = [(equal_D, equal), (total(np.log(demand / demand.max())), np.log(demand / demand.max()))]
    D, x = min(starts, key=lambda s: s[0])
    floor = np.log(MIN_SEGMENT_RATIO)
    step = 0.5
    while M > 2 and step >= SEARCH_STEP_MIN and evals < SEARCH_EVALUATIONS_MAX:
        improved = False
        for k in range(M - 1):
            for s in (step, -step):
                trial = x.copy()
                trial[k] += s
                trial -= trial.max()  # the scale is free: keep the longest segment at 1
                if trial.min() < floor:
                    continue
                Dt = total(trial)
                if Dt < D:
                    D, x, improved = Dt, trial, True
                    break
        if not improved:
            step *= 0.5
    h = np.exp(x)
    u, _ = utilisation(y, h, V, A)
    h = h * u
    # the scale is exact only to rounding: lengthen by an ulp or two until no limit is exceeded at all
    u, where = utilisation(y, h, V, A)
    for _ in range(8):
        if u <= 1.0:
            break
        h = h * (u * (1.0 + 2.0 ** -51))
        u, where = utilisation(y, h, V, A)
    traj = timed_spline(y, h, unwrap=False)
    return MotionPlan(traj, "fastest", V, A, where, u, equal_D, evals)


def motion_of_duration(angles: npt.ArrayLike, duration: object, *, shape: npt.ArrayLike | None = None,
                       speed_limit: npt.ArrayLike | None = None, accel_limit: npt.ArrayLike | None = None,
                       unwrap: bool = True) -> MotionPlan:
    """The spline through the task angles taking ``duration`` seconds in all, shared among the
    segments in proportion to ``shape`` (``(M-1,)`` positive weights; default equal, which is the
    replayed path run at a constant phase rate). ``speed_limit`` / ``accel_limit``, where given,
    are only measured against (``utilisation`` above 1: the motion exceeds them); the duration is
    the user's. :class:`InputError` for a duration that is not a positive finite number."""
    y = _prepare(angles, unwrap)
    M, J = y.shape
    D = number("duration", duration)
    w = np.ones(M - 1) if shape is None else np.array(shape, dtype=float).reshape(-1)
    if w.shape != (M - 1,) or not np.isfinite(w).all() or (w <= 0).any():
        raise InputError(f"shape: expected {M - 1} positive finite segment weights, got {w.tolist()}")
    traj = timed_spline(y, D * w / w.sum(), unwrap=False)
    V = _limits("speed limit", speed_limit, J)
    A = _limits("acceleration limit", accel_limit, J)
    if V is None:
        return MotionPlan(traj, "duration", None, A, None, None, None, 0)
    u, where = utilisation(y, traj.durations, V, A)
    return MotionPlan(traj, "duration", V, A, where, u, None, 1)


def sample_times(trajectory: Trajectory, *, timestep: float | None = None,
                 per_segment: int | None = None) -> np.ndarray:
    """Sample times ``(F,)`` of a motion, seconds: every ``timestep`` from 0 (a physics step) plus the
    end, or ``per_segment`` equal steps in each segment (knots included once). Exactly one of the two."""
    if (timestep is None) == (per_segment is None):
        raise InputError("sample times: give either a timestep or a number of samples per segment")
    T = trajectory.duration
    if timestep is not None:
        dt = number("timestep", timestep)
        steps = np.floor(T / dt + 1e-9)
        check_cost(f"a {T:.3g} s motion sampled every {dt:.3g} s", steps + 1, MAX_PHYSICS_STEPS, "MuJoCo steps")
        n = int(steps)
        t = np.arange(n + 1) * dt
        return t if t[-1] >= T * (1.0 - 1e-12) else np.append(t, T)
    if isinstance(per_segment, bool) or not isinstance(per_segment, (int, np.integer)) or per_segment < 1:
        raise InputError(f"samples per segment {per_segment!r}: expected a positive integer")
    n = int(per_segment)
    kn = trajectory.knots
    check_cost(f"{n} samples in each of {len(kn) - 1} segments", float(n) * (len(kn) - 1) + 1, MAX_PHYSICS_STEPS,
               "MuJoCo steps")
    parts = [kn[k] + (kn[k + 1] - kn[k]) * np.arange(n) / n for k in range(len(kn) - 1)]
    return np.concatenate(parts + [kn[-1:]])
