"""Forward kinematics of tree hands: the product of exponentials of Eq. (1).

``P^i_k = exp(th_0/2 S_0) ... exp(th_n/2 S_n) P^i_1`` over the joints of branch ``i``, root first,
every axis in the fixed frame at the reference configuration (task position 1).
"""

from __future__ import annotations

import numpy as np

from . import dq
from .topology import Topology

__all__ = ["joint_displacements", "relative_fingertip_displacements", "fingertip_poses"]


def joint_displacements(topology: Topology, axes, angles) -> np.ndarray:
    """Displacement of the link after each joint, relative to the reference configuration.

    ``axes``: ``(..., J, 6)``; ``angles``: ``(..., J)`` (broadcast). Returns ``(..., J, 8)``:
    entry ``k`` is the product of exponentials along the path from the root to joint ``k``.
    """
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    e = dq.exp_line(angles, axes)
    out = np.empty(e.shape)
    parent = topology.joint_parent
    for k in range(topology.joint_count):
        p = parent[k]
        out[..., k, :] = e[..., k, :] if p < 0 else dq.mul(out[..., p, :], e[..., k, :])
    return out


def relative_fingertip_displacements(topology: Topology, axes, angles) -> np.ndarray:
    """``P^i_{1k} = P^i_k (P^i_1)^-1`` of every fingertip, ``(..., b, 8)``."""
    chain = joint_displacements(topology, axes, angles)
    out = np.empty(chain.shape[:-2] + (topology.fingertip_count, 8))
    for i, br in enumerate(topology.branches):
        out[..., i, :] = chain[..., br[-1], :] if br else dq.IDENTITY
    return out


def fingertip_poses(topology: Topology, axes, angles, reference_poses) -> np.ndarray:
    """Absolute fingertip poses ``(..., b, 8)`` given their position-1 poses ``(..., b, 8)``."""
    rel = relative_fingertip_displacements(topology, axes, angles)
    return dq.mul(rel, reference_poses)
