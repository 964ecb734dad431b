"""The collision sweep of an embodiment along the whole motion, and its certificate.

The motion is the design's smooth motion (:func:`synth.motion.motion_angles`: the clamped cubic
spline through the unwrapped task angles, ``frames`` per segment). At every frame each body's
displacement from task position 1 (:func:`synth.kinematics.joint_displacements`) carries its
parts; the clearance of a checked pair (:func:`embody.parts.Builder.pairs`) is the distance of
the two capsules' axis segments minus both radii (:mod:`embody.capsules`).

Between frames (:func:`certify`). Two parts' distance depends only on the joints on the tree path
between their bodies (a motion of both by a common ancestor is rigid). A point ``x`` of body ``u``
moves, relative to the lowest common body ``w``, at a speed of at most ``sum_j |dtheta_j/dt|
l_j(x)`` over the joints ``j`` from ``w`` down to ``u``, where ``l_j(x)`` bounds ``x``'s distance
from axis ``j`` in every configuration: the length of the path from ``x`` to the body's attachment
point on its own line and on through the attachment points of the joints up to ``j`` (each step
within one rigid body). A pair whose clearance at the ends of a frame interval exceeds what its
parts can move in half the interval (the joint speeds bounded exactly: each joint's spline slope
is a quadratic) clears the whole interval. Intervals that cannot be proved so are halved, and
the new frames evaluated, until each is proved clear or a contact is found. The clearance
:func:`certify` returns is then a lower bound over the whole motion, not a sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from embody.capsules import segment_distance
from embody.model import Design, structure
from embody.parts import Pairs, Parts
from synth import dq
from synth.kinematics import joint_displacements, unwrap_angles
from synth.motion import motion_angles
from synth.spline import clamped_spline, clamped_spline_slope_bound

__all__ = ["DEFAULT_FRAMES", "Sweep", "Certificate", "certify", "closest_approach", "pair_clearance", "MAX_HALVINGS",
           "APPROACH_EVALUATIONS", "TOLERANCE"]

#: Frames per segment of the sweep (the search's sampled constraints; :func:`certify` covers the
#: time between them).
DEFAULT_FRAMES = 60
#: How close (length scales) the certified bound comes to the smallest clearance evaluated.
TOLERANCE = 1e-3
#: Halvings of a frame interval before :func:`certify` gives up proving it (an interval 2^-24 of a
#: segment long: a pair that close to touching for that long is reported with its bound).
MAX_HALVINGS = 24


@dataclass(frozen=True, eq=False)
class Sweep:
    """The motion of a design sampled at ``phase (F,)`` (spline parameter, task position ``k`` at
    ``k - 1``): the bodies' rotations ``R (F, J, 3, 3)`` and translations ``t (F, J, 3)``."""

    design: Design
    phase: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @classmethod
    def of(cls, design: Design, frames: int = DEFAULT_FRAMES) -> Sweep:
        phase, qpos, _ = motion_angles(design.angles, frames)
        return cls.at(design, phase - 1.0, qpos)

    @classmethod
    def at(cls, design: Design, x: np.ndarray, qpos: np.ndarray | None = None) -> Sweep:
        """The bodies at spline parameters ``x (F,)`` (``qpos`` given: those angles)."""
        x = np.asarray(x, float)
        if qpos is None:
            u = unwrap_angles(design.angles)
            qpos = clamped_spline(u, x) if u.shape[0] > 1 else np.broadcast_to(u, (x.size, u.shape[1]))
        J = design.topology.joint_count
        if J == 0:
            return cls(design, x, np.zeros((x.size, 0, 3, 3)), np.zeros((x.size, 0, 3)))
        D = joint_displacements(design.topology, design.axes, qpos)
        R, t = dq.to_rotation_translation(D)
        return cls(design, x, R, t)

    @property
    def frames(self) -> int:
        return int(self.phase.size)

    def ends(self, parts: Parts) -> tuple[np.ndarray, np.ndarray]:
        """End centres of every part at every frame, ``(F, N, 3)`` each."""
        R, t = self.R[:, parts.body], self.t[:, parts.body]
        return (np.einsum("fnij,nj->fni", R, parts.a) + t, np.einsum("fnij,nj->fni", R, parts.b) + t)

    def clearance(self, parts: Parts, pairs: Pairs, ends=None) -> np.ndarray:
        """``(F, K)`` clearance of every checked pair at every frame (negative: overlap depth)."""
        A, B = self.ends(parts) if ends is None else ends
        return pair_clearance(A, B, parts, pairs)


def pair_clearance(A: np.ndarray, B: np.ndarray, parts: Parts, pairs: Pairs, frame=slice(None),
                   which=slice(None), below: float | None = None) -> np.ndarray:
    """Clearance of the checked stretches of pairs ``which`` given the parts' end centres
    ``A, B (F, N, 3)`` at frames ``frame`` (broadcast with ``which``).

    ``below``: only clearances below it are wanted: a pair whose bounding spheres (about each
    stretch's midpoint) are that far apart is not measured, and gets ``inf`` (it is known to be
    at least ``below``).
    """
    i, j = pairs.index[which, 0], pairs.index[which, 1]
    sp = pairs.span[which]
    Ai, Bi, Aj, Bj = A[frame, i], B[frame, i], A[frame, j], B[frame, j]
    di, dj = Bi - Ai, Bj - Aj
    p1, q1 = Ai + sp[..., 0, 0, None] * di, Ai + sp[..., 0, 1, None] * di
    p2, q2 = Aj + sp[..., 1, 0, None] * dj, Aj + sp[..., 1, 1, None] * dj
    rad = parts.radius[i] + parts.radius[j]
    if below is None:
        return segment_distance(p1, q1, p2, q2).distance - rad
    # Lower bound: the distance of the midpoints less both half-lengths (rigid parts: the half
    # lengths are the reference's).
    half = 0.5 * (np.linalg.norm(q1 - p1, axis=-1) + np.linalg.norm(q2 - p2, axis=-1))
    lower = np.linalg.norm(0.5 * (p1 + q1 - p2 - q2), axis=-1) - half - rad
    out = np.full(lower.shape, np.inf)
    near = lower < below
    if near.any():
        out[near] = segment_distance(p1[near], q1[near], p2[near], q2[near]).distance - \
            np.broadcast_to(rad, lower.shape)[near]
    return out


#: Golden-section steps of :func:`closest_approach`: the bracket of two frame intervals shrinks to
#: 0.618^10 ~ 1e-2 of itself (the distance is quadratic in the time error near a minimum).
_GOLDEN_STEPS = 10
#: Clearance evaluations one :func:`closest_approach` makes (the sampled frame, the bracket's two
#: first points, one per golden-section step): each a forward kinematics of the hand.
APPROACH_EVALUATIONS = _GOLDEN_STEPS + 3


def closest_approach(design: Design, parts: Parts, pairs: Pairs, which: np.ndarray, phase: np.ndarray,
                     frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times of closest approach of pairs ``which (S,)`` near their closest sampled frames ``frame
    (S,)`` of the sweep at ``phase (F,)``: golden-section search of each pair's clearance over the
    two frame intervals around that frame (the motion is twice continuously differentiable, so
    the clearance is smooth there but where the closest points switch features). Returns
    ``(phases (S,), clearances (S,))``, never worse than the sampled frame's."""
    which = np.asarray(which, int)
    if which.size == 0:
        return np.zeros(0), np.zeros(0)
    F = phase.size
    a = phase[np.maximum(frame - 1, 0)].astype(float)
    b = phase[np.minimum(frame + 1, F - 1)].astype(float)
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    s = np.arange(which.size)

    def clearance_at(x):
        A, B = Sweep.at(design, x).ends(parts)
        return pair_clearance(A, B, parts, pairs, frame=s, which=which)

    x0 = phase[frame].astype(float)
    f0 = clearance_at(x0)
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = clearance_at(c), clearance_at(d)
    for _ in range(_GOLDEN_STEPS):
        left = fc < fd  # the minimum is in [a, d]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        x = np.where(left, b - g * (b - a), a + g * (b - a))
        fx = clearance_at(x)
        c, d = np.where(left, x, d), np.where(left, c, x)
        fc, fd = np.where(left, fx, fd), np.where(left, fc, fx)
    x = np.where(fc < fd, c, d)
    fx = np.minimum(fc, fd)
    worse = f0 < fx
    return np.where(worse, x0, x), np.where(worse, f0, fx)


@dataclass(frozen=True)
class Certificate:
    """What :func:`certify` proved: ``clearance`` a lower bound of the clearance of every checked
    pair at every time of the motion (metres or task units, as the parts); ``pair`` (part
    indices) and ``phase`` where the smallest value was found (a sampled frame or a halving);
    ``sampled``: the smallest clearance at a sampled time; ``evaluations``: pair distances computed."""

    clearance: float
    sampled: float
    pair: tuple[int, int]
    phase: float
    evaluations: int


def _reach(design: Design, parts: Parts, emb_in: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    """Per part and joint ``(N, J)``: the path bound ``l_j`` (module docstring) of the part's farthest
    end, for every joint ``j`` on the path from the root to the part's body (0 elsewhere); and
    each joint's path from the root (joints, root first)."""
    topo = design.topology
    J = topo.joint_count
    parent = topo.joint_parent
    st = structure(topo)
    # Attachment point of each joint on its own line: where the incoming link arrives (a root's:
    # its reference point).
    q = design.origins.copy()
    for n, c in enumerate(st.link_child):
        q[c] = design.point(int(c), emb_in[n])
    paths: list[list[int]] = []
    for k in range(J):
        path, j = [], k
        while j >= 0:
            path.append(j)
            j = int(parent[j])
        paths.append(path[::-1])
    # rigid[k]: |q[k] - q[parent(k)]|, both fixed in the parent body.
    rigid = np.array([np.linalg.norm(q[k] - q[parent[k]]) if parent[k] >= 0 else 0.0 for k in range(J)])
    ell = np.zeros((parts.count, J))
    for n in range(parts.count):
        k = int(parts.body[n])
        far = max(np.linalg.norm(parts.a[n] - q[k]), np.linalg.norm(parts.b[n] - q[k]))
        acc = far
        for j in reversed(paths[k]):  # from the body's own joint up to the root
            ell[n, j] = acc
            acc += rigid[j]
    return ell, paths


def _path_masks(paths: list[list[int]], J: int, bi: np.ndarray, bj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(K, J)`` masks of the joints that move part ``i``'s body (resp. ``j``'s) relative to their
    lowest common body: the joints on its root path that are not on the other's."""
    on = np.zeros((J, J), dtype=bool)
    for k, p in enumerate(paths):
        on[k, p] = True
    oi, oj = on[bi], on[bj]
    common = oi & oj
    return oi & ~common, oj & ~common


def certify(design: Design, parts: Parts, pairs: Pairs, emb_in: np.ndarray,
            frames: int = DEFAULT_FRAMES, sweep: Sweep | None = None, tolerance: float | None = None) -> Certificate:
    """A lower bound of the clearance over the whole motion (module docstring), within
    ``tolerance`` (task units; default :data:`TOLERANCE` of the length scale) of the smallest
    clearance found at any time evaluated: intervals are halved until each is proved above the
    smallest found less the tolerance, or a contact is found.

    ``emb_in``: the embodiment's ``t_in`` (the attachment points the path bounds go through).
    """
    tol = TOLERANCE * design.scale if tolerance is None else float(tolerance)
    sweep = Sweep.of(design, frames) if sweep is None else sweep
    K = pairs.count
    if K == 0:
        return Certificate(np.inf, np.inf, (-1, -1), 0.0, 0)
    J = design.topology.joint_count
    u = unwrap_angles(design.angles)
    ell, paths = _reach(design, parts, emb_in)
    i, j = pairs.index[:, 0], pairs.index[:, 1]
    mi, mj = _path_masks(paths, J, parts.body[i], parts.body[j])
    li, lj = ell[i] * mi, ell[j] * mj  # (K, J): zero off the moving paths
    C = sweep.clearance(parts, pairs)  # (F, K)
    evaluations = C.size
    f0 = int(np.argmin(C.min(axis=1)))
    k0 = int(np.argmin(C[f0]))
    sampled, best_pair, best_x = float(C[f0, k0]), (int(i[k0]), int(j[k0])), float(sweep.phase[f0])
    bound = sampled
    # Intervals (lo, hi, pair, C_lo, C_hi) still to prove.
    x = sweep.phase
    F = x.size
    lo_x = np.repeat(x[:-1], K)
    hi_x = np.repeat(x[1:], K)
    pk = np.tile(np.arange(K), F - 1)
    c_lo, c_hi = C[:-1].reshape(-1), C[1:].reshape(-1)
    for _ in range(MAX_HALVINGS + 1):
        if lo_x.size == 0:
            break
        slope = clamped_spline_slope_bound(u, lo_x, hi_x) if u.shape[0] > 1 else np.zeros((lo_x.size, J))
        move = 0.5 * (hi_x - lo_x)[:, None] * slope  # (n, J) joint travel from the nearer end
        delta = np.einsum("nj,nj->n", move, li[pk]) + np.einsum("nj,nj->n", move, lj[pk])
        low = np.minimum(c_lo, c_hi) - delta
        # Prove each interval above the smallest clearance found less the tolerance (above half
        # of it where that is within the tolerance of zero: then at least the sign is proved).
        target = sampled - tol if (sampled <= 0.0 or sampled > 2.0 * tol) else 0.5 * sampled
        proved = low >= target
        done = proved.copy()
        if _ == MAX_HALVINGS:
            done[:] = True
        if done.any():
            m = int(np.argmin(low[done]))
            if low[done][m] < bound:
                idx = np.flatnonzero(done)[m]
                bound = float(low[done][m])
                best_pair = (int(i[pk[idx]]), int(j[pk[idx]]))
                best_x = float(lo_x[idx] if c_lo[idx] <= c_hi[idx] else hi_x[idx])
        keep = ~done
        lo_x, hi_x, pk, c_lo, c_hi = lo_x[keep], hi_x[keep], pk[keep], c_lo[keep], c_hi[keep]
        if lo_x.size == 0:
            break
        mid = 0.5 * (lo_x + hi_x)
        # One body evaluation per distinct midpoint, then each interval's own pair.
        xs, inv = np.unique(mid, return_inverse=True)
        A, B = Sweep.at(design, xs).ends(parts)
        c_mid = pair_clearance(A, B, parts, pairs, frame=inv, which=pk)
        evaluations += c_mid.size
        m = int(np.argmin(c_mid))
        if c_mid[m] < sampled:
            sampled = float(c_mid[m])
        lo_x, hi_x = np.concatenate([lo_x, mid]), np.concatenate([mid, hi_x])
        pk = np.concatenate([pk, pk])
        c_lo, c_hi = np.concatenate([c_lo, c_mid]), np.concatenate([c_mid, c_hi])
    return Certificate(bound, sampled, best_pair, best_x, evaluations)
