"""The links of candidate designs: the common normals between consecutive joint axes.

"Consecutive axes" are a joint and the previous joint on its path to the root
(:attr:`synth.topology.Topology.joint_parent`); the common normal between their lines is the
link between them, with a foot on each line. The ranking metrics (:mod:`synth.ranking`) read
the feet and lengths of every link; the materialised solve computes the links inside each side
table once per table row (:meth:`synth.pairs.PairBatch.links`), which gives the same numbers.
"""

from __future__ import annotations

import numpy as np

from synth import lines
from synth.topology import Topology

__all__ = ["joint_pairs", "link_geometry"]


def joint_pairs(topology: Topology) -> tuple[np.ndarray, np.ndarray]:
    """The links' joints ``(p, k)`` ``(P,)``: every joint ``k`` with a parent, and its parent ``p``."""
    k = np.flatnonzero(topology.joint_parent >= 0)
    return topology.joint_parent[k], k


def link_geometry(topology: Topology, axes, sides=()):
    """Feet ``ca``, ``cb`` ``(3, P, n)`` (component first, then link; on the parent's line and
    on the joint's) and lengths ``d`` ``(n, P)`` of the links (:func:`joint_pairs`) of
    candidates ``axes`` ``(n, J, 6)``.

    ``sides``: ``(joints, lines, row)``: a side's joints ``(Js,)``, its distinct rows' lines
    ``(m, Js, 6)`` (columns in ``joints`` order) and each candidate's row ``(n,)``. A link whose
    two joints are both a side's is computed once per row of that side instead of once per
    candidate. The rows' lines are the candidates' own (copied from them) and every foot and
    length is an elementwise function of its two lines, so the numbers are the same bit for bit
    (tested). The lengths are candidate-major: their sums run along the links in one order.
    """
    p, k = joint_pairs(topology)
    n = axes.shape[0]
    P = k.size
    ca, cb, d = np.empty((3, P, n)), np.empty((3, P, n)), np.empty((n, P))
    rest = np.ones(P, bool)
    for joints, rows_lines, row in sides:
        col = {int(j): c for c, j in enumerate(joints)}
        inside = np.flatnonzero([int(a) in col and int(b) in col for a, b in zip(p, k)])
        if inside.size == 0:
            continue
        comp = np.ascontiguousarray(np.asarray(rows_lines, float).transpose(2, 1, 0))  # (6, Js, m)
        sa, sb, sd = lines.common_normal_feet(comp[:, [col[int(j)] for j in p[inside]]],
                                              comp[:, [col[int(j)] for j in k[inside]]])
        ca[:, inside] = sa[:, :, row]
        cb[:, inside] = sb[:, :, row]
        d[:, inside] = sd[:, row].T
        rest[inside] = False
    if rest.any():
        i = np.flatnonzero(rest)
        comp = np.ascontiguousarray(axes.transpose(2, 1, 0))  # (6, J, n): each joint's components contiguous
        sa, sb, sd = lines.common_normal_feet(comp[:, p[i]], comp[:, k[i]])
        ca[:, i], cb[:, i], d[:, i] = sa, sb, sd.T
    return ca, cb, d
