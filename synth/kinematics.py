"""Forward kinematics of tree hands: the product of exponentials of Eq. (1).

``P^i_k = exp(th_0/2 S_0) ... exp(th_n/2 S_n) P^i_1`` over the joints of branch ``i``, root first,
every axis in the fixed frame at the reference configuration (task position 1).

The products run in a component-first layout (eight contiguous arrays, one per dual-quaternion
component): verifying the 65,536 candidates of an ``s = 4`` hand is 32 joint products over
~200,000 poses, and contiguous vectors make that several times faster than ``(..., 8)`` slices.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hands_kernel.numbers import wrap_angle
from synth import dq
from synth.topology import Topology

__all__ = ["joint_displacements", "relative_fingertip_displacements", "fingertip_poses", "moved_axes",
           "unwrap_angles"]


_q = dq.qmul_components  # the one Hamilton product, on component-first operands


def _mul_cf(a, b):
    """Dual quaternion product in component-first form: ``a, b`` are sequences of 8 arrays."""
    p = _q(*a[:4], *b[:4])
    u = _q(*a[:4], *b[4:])
    v = _q(*a[4:], *b[:4])
    return p + tuple(ui + vi for ui, vi in zip(u, v))


def _chain_cf(topology: Topology, axes, angles, needed=None):
    """Cumulative displacements of joints, component-first: ``dict k -> 8 arrays`` of the batch shape.

    Only the joints in ``needed`` (default: all) are kept in the result; intermediate products
    are dropped as soon as all their children are done, which bounds memory by the tree's width.
    """
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    J = topology.joint_count
    shape = np.broadcast_shapes(axes.shape[:-2], angles.shape[:-1])
    # (J, 6, *batch) for axes and (J, *batch) for angles, each joint contiguous; the axes keep
    # their own (smaller) batch shape and broadcast against the angles in the products.
    ax = np.ascontiguousarray(np.moveaxis(axes, (-2, -1), (0, 1)))
    half = 0.5 * np.ascontiguousarray(np.moveaxis(angles, -1, 0))
    c, s = np.cos(half), np.sin(half)
    zero = np.zeros(())
    parent = topology.joint_parent
    keep = set(range(J)) if needed is None else set(needed)
    compute = _ancestors_closure(topology, keep)
    pending = {k: 0 for k in compute}
    for k in compute:
        if parent[k] >= 0:
            pending[parent[k]] += 1
    out: dict[int, tuple] = {}
    for k in range(J):
        if k not in compute:
            continue
        sk = s[k]
        l = ax[k]
        e = (c[k], sk * l[0], sk * l[1], sk * l[2], zero, sk * l[3], sk * l[4], sk * l[5])
        p = parent[k]
        out[k] = e if p < 0 else _mul_cf(out[p], e)
        if p >= 0:
            pending[p] -= 1
            if pending[p] == 0 and p not in keep:
                del out[p]
    out = {k: tuple(np.broadcast_to(x, shape) for x in v) for k, v in out.items()}
    return out, shape


def _ancestors_closure(topology: Topology, joints) -> set:
    keep = set()
    parent = topology.joint_parent
    for k in joints:
        while k >= 0 and k not in keep:
            keep.add(k)
            k = parent[k]
    return keep


#: Candidates per block in :func:`fingertip_errors`: blocks of ~4,000 keep the ~12 operand
#: arrays of each quaternion product in cache, which halves the time of an s = 4 verification.
BLOCK = 4096


def fingertip_errors(topology: Topology, axes: npt.ArrayLike, angles: npt.ArrayLike,
                     targets: npt.ArrayLike,
                     reference_poses: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Position and orientation error of every fingertip against its task poses.

    ``axes (..., J, 6)``, ``angles (..., M, J)``, ``targets (b, M, 8)``, ``reference_poses (b, 8)``.
    Returns ``(position_error, orientation_error)``, each ``(..., b, M)``: ``|t_FK - t_task|`` in
    task units and the rotation angle of ``R_task^T R_FK`` in radians (sign-invariant,
    ``2 atan2(|v|, |w|)``, accurate for tiny angles). Computed component-first, fingertip by
    fingertip, in blocks of :data:`BLOCK` candidates, so that 65,536 candidates x 16 fingertips
    x 3 positions stay cheap.
    """
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    batch = np.broadcast_shapes(axes.shape[:-2], angles.shape[:-2])
    J, M = axes.shape[-2], angles.shape[-2]
    if len(batch) == 1 and batch[0] > BLOCK:
        axes = np.broadcast_to(axes, batch + (J, 6))
        angles = np.broadcast_to(angles, batch + (M, J))
        parts = [_fingertip_errors(topology, axes[s:s + BLOCK], angles[s:s + BLOCK], targets, reference_poses)
                 for s in range(0, batch[0], BLOCK)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    return _fingertip_errors(topology, axes, angles, targets, reference_poses)


def _fingertip_errors(topology: Topology, axes, angles, targets, reference_poses):
    axes = np.asarray(axes, float)[..., None, :, :]  # broadcast over positions
    angles = np.asarray(angles, float)
    targets = np.asarray(targets, float)
    b, M = targets.shape[:2]
    batch = np.broadcast_shapes(axes.shape[:-3], angles.shape[:-2])
    pos = np.empty(batch + (b, M))
    rot = np.empty(batch + (b, M))
    # Position 1 is the reference configuration: where every angle there is exactly 0, each
    # exponential is exactly the identity (cos 0 = 1, sin 0 = 0 in floating point), so its
    # forward kinematics is exactly the reference pose and needs no products.
    first = 1 if M and np.all(angles[..., 0, :] == 0.0) else 0
    if first:
        pe0, re0 = dq.pose_error(np.asarray(reference_poses, float), targets[:, 0])
        pos[..., 0] = pe0
        rot[..., 0] = re0
        angles = angles[..., 1:, :]
        targets = targets[:, 1:]
    ends = [br[-1] for br in topology.branches if br]
    out, shape = _chain_cf(topology, axes, angles, needed=ends)
    for i, br in enumerate(topology.branches):
        ref = tuple(np.asarray(reference_poses, float)[i])
        g = _mul_cf(out[br[-1]], ref) if br else tuple(np.broadcast_to(x, shape) for x in ref)
        tg = tuple(targets[i, :, c] for c in range(8))  # each (M,), broadcasts over the last axis
        # t = 2 p0 p*: vector parts of both, then the difference.
        tf = _q(g[4], g[5], g[6], g[7], g[0], -g[1], -g[2], -g[3])
        tt = _q(tg[4], tg[5], tg[6], tg[7], tg[0], -tg[1], -tg[2], -tg[3])
        pos[..., i, first:] = 2.0 * np.sqrt((tf[1] - tt[1]) ** 2 + (tf[2] - tt[2]) ** 2 + (tf[3] - tt[3]) ** 2)
        r = _q(tg[0], -tg[1], -tg[2], -tg[3], *g[:4])
        rot[..., i, first:] = 2.0 * np.arctan2(np.sqrt(r[1] ** 2 + r[2] ** 2 + r[3] ** 2), np.abs(r[0]))
    return pos, rot


def _stack_cf(parts, shape) -> np.ndarray:
    return np.stack(np.broadcast_arrays(*parts), axis=-1).reshape(shape + (8,))


def joint_displacements(topology: Topology, axes: npt.ArrayLike,
                        angles: npt.ArrayLike) -> np.ndarray:
    """Displacement of the link after each joint, relative to the reference configuration.

    ``axes``: ``(..., J, 6)``; ``angles``: ``(..., J)`` (broadcast). Returns ``(..., J, 8)``:
    entry ``k`` is the product of exponentials along the path from the root to joint ``k``.
    """
    out, shape = _chain_cf(topology, axes, angles)
    J = topology.joint_count
    return np.stack([_stack_cf(out[k], shape) for k in range(J)], axis=-2) if J else np.zeros(shape + (0, 8))


def relative_fingertip_displacements(topology: Topology, axes: npt.ArrayLike,
                                     angles: npt.ArrayLike) -> np.ndarray:
    """``P^i_{1k} = P^i_k (P^i_1)^-1`` of every fingertip, ``(..., b, 8)``."""
    ends = [br[-1] for br in topology.branches if br]
    out, shape = _chain_cf(topology, axes, angles, needed=ends)
    res = np.empty(shape + (topology.fingertip_count, 8))
    for i, br in enumerate(topology.branches):
        res[..., i, :] = _stack_cf(out[br[-1]], shape) if br else dq.IDENTITY
    return res


def fingertip_poses(topology: Topology, axes: npt.ArrayLike, angles: npt.ArrayLike,
                    reference_poses: npt.ArrayLike) -> np.ndarray:
    """Absolute fingertip poses ``(..., b, 8)`` given their position-1 poses ``(..., b, 8)``."""
    rel = relative_fingertip_displacements(topology, axes, angles)
    return dq.mul(rel, reference_poses)


def moved_axes(topology: Topology, axes: npt.ArrayLike, angles: npt.ArrayLike) -> np.ndarray:
    """Each joint axis in the fixed frame at the given angles, ``(..., J, 6)``.

    Joint ``k`` is moved by the product of exponentials of the joints before it on its path
    (its own rotation leaves it in place). The columns of a fingertip's Jacobian are these lines.
    """
    axes = np.asarray(axes, float)
    chain = joint_displacements(topology, axes, angles)
    parent = topology.joint_parent
    J = topology.joint_count
    out = np.empty(chain.shape[:-1] + (6,))
    ax = np.broadcast_to(axes, chain.shape[:-1] + (6,))
    for k in range(J):
        p = parent[k]
        out[..., k, :] = ax[..., k, :] if p < 0 else dq.transform_line(chain[..., p, :], ax[..., k, :])
    return out


def unwrap_angles(angles: npt.ArrayLike) -> np.ndarray:
    """Equivalent angles ``(M, J)`` with each row within ``pi`` of the previous (row 0 kept).

    Joint angles are defined modulo ``2 pi``; a motion through the task positions should take
    the short way from each to the next. This is the rule of the replayed motion, and the models
    (joint ranges, keyframes) use it too so that model and replay agree.
    """
    a = np.asarray(angles, float)
    step = wrap_angle(np.diff(a, axis=0))
    return np.concatenate([a[:1], a[:1] + np.cumsum(step, axis=0)], axis=0)
