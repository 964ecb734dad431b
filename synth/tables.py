"""Candidates as stage tables: which table rows a candidate's joints were copied from.

:class:`synth.hand.HandSynthesis` builds every candidate from one row of each stage table (the
subtree designs below the first split, the first split's solution, the wrist's). A candidate's
id alone says which rows (the enumeration order of
:meth:`synth.hand.HandSynthesis.candidates_for_pairs`), so the stored candidates can keep each
distinct row once plus an index per candidate (:class:`hands_kernel.candidates.CandidateTables`,
``candidates.npz``'s compact layout). Everything here is read from the topology and the set of
fixed joints alone: a client of a distributed solve, which never builds the tables, can still
group ids, and a solve can estimate the memory of its tables before it builds any
(:func:`table_bytes`, checked by :func:`synth.solve.check_size` against the memory budget).
"""

from __future__ import annotations

import numpy as np

from hands_kernel.candidates import CandidateTables
from synth.topology import Topology

__all__ = ["candidate_tables", "design_count", "stage_solutions", "subtree_joints", "table_groups", "table_bytes",
           "split_depth", "candidate_bytes"]


def stage_solutions(fixed, ja: int, jb: int) -> int:
    """Designs of one RR stage of joints ``ja``, ``jb``: one where the task fixes both (inverse
    kinematics of the given pair), else the closed form's two."""
    return 1 if {ja, jb} <= set(fixed) else 2


def table_groups(topology: Topology, fixed, ids) -> list[tuple[np.ndarray, np.ndarray]]:
    """The stage tables a candidate's joints come from: ``[(joints, row key per candidate)]``.

    ``fixed``: the joints whose axes the task fixes (a container of joint indices).
    From the id alone (``id = ((ia * n_b + ib) * s_v + sol_v) * s_w + sol_w``, the order of
    :meth:`synth.hand.HandSynthesis.candidates_for_pairs`): the subtree designs ``ia``, ``ib``
    below the first split, the first split's solution ``v = id // s_w`` and the wrist's own
    ``id``. Two candidates with one key hold the same lines and angles for that group's joints
    (they were copied from one table row), which is what lets the groups be stored once.
    """
    ids = np.asarray(ids)
    if ids.dtype != np.uint64:  # uint64: the ids of a hand of more than 2^63 candidates (s = 6)
        ids = ids.astype(np.int64)
    fixed = set(fixed)
    s_w = stage_solutions(fixed, 0, 1)
    kids = topology.children[0]
    if not kids:
        return [(np.array([0, 1]), ids)]
    nB = design_count(topology, fixed, kids[1])
    ja, jb = (topology.edge_joint_indices(k)[0] for k in kids)
    s_v = stage_solutions(fixed, ja, jb)
    v = ids // s_w
    pair = v // s_v
    return [(subtree_joints(topology, kids[0]), pair // nB),
            (subtree_joints(topology, kids[1]), pair % nB),
            (np.array([ja, jb]), v), (np.array([0, 1]), ids)]


def design_count(topology: Topology, fixed, e: int) -> int:
    """Designs of the subtree below edge ``e``'s end vertex (the rows of its stage table)."""
    kids = topology.children[e - 1]
    if not kids:
        return 1
    ja, jb = (topology.edge_joint_indices(k)[0] for k in kids)
    return (stage_solutions(fixed, ja, jb) * design_count(topology, fixed, kids[0])
            * design_count(topology, fixed, kids[1]))


def subtree_joints(topology: Topology, e: int) -> np.ndarray:
    """Joints of every edge below edge ``e`` (not its own), ascending: the columns of its stage
    table."""
    out, stack = [], list(topology.children[e - 1])
    while stack:
        f = stack.pop()
        out.extend(topology.edge_joint_indices(f))
        stack.extend(topology.children[f - 1])
    return np.array(sorted(out), dtype=np.int64)


def candidate_tables(topology: Topology, fixed, ids, columns) -> CandidateTables:
    """The compact form of candidates ``ids``: one row per distinct key of each stage table
    (:func:`table_groups`), and the index tuple that picks them. ``columns(rows, joints)``
    gives the lines ``(n, len(joints), 6)`` and angles ``(n, 3, len(joints))`` of those joints
    of the candidates at positions ``rows`` of ``ids``
    (:meth:`synth.pairs.PairBatch.columns`)."""
    joints, t_axes, t_angles, cols = [], [], [], []
    for j, key in table_groups(topology, fixed, ids):
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        joints.append(j)
        ax, an = columns(first, j)
        t_axes.append(ax)
        t_angles.append(an)
        cols.append(inv.reshape(-1))
    index = np.stack(cols, axis=1) if cols else np.zeros((0, 0), np.int64)
    return CandidateTables(tuple(joints), tuple(t_axes), tuple(t_angles), index)


#: Bytes per row of a stage table beyond its arrays: the pair indices and the three chains of
#: dual quaternions that :meth:`synth.hand.HandSynthesis.table` computes for every row.
_SPLIT_TEMPORARIES = 600


def table_bytes(topology, fixed, e: int) -> int:
    """Estimated bytes of the stage table below edge ``e`` and every table below it (all are kept)."""
    kids = topology.children[e - 1]
    if not kids:
        return 0
    js = len(subtree_joints(topology, e))
    # axes (Js, 6) and angles (3, Js) float64, the chain T (3, 8), the estimate, the status (int32)
    row = 8 * (9 * js + 25) + 4 + _SPLIT_TEMPORARIES
    return design_count(topology, fixed, e) * row + sum(table_bytes(topology, fixed, k) for k in kids)


def split_depth(topology) -> int:
    """``s``: the most splits on a path from the wrist to a fingertip (a binary hand's stages)."""
    def depth(e: int) -> int:
        kids = topology.children[e - 1]
        return (len(kids) > 1) + max((depth(k) for k in kids), default=0)
    return depth(1) if topology.children else 0


def candidate_bytes(joints: int, positions: int, fingertips: int) -> int:
    """Estimated bytes of one kept candidate: its axes and angles, its residuals and figures, twice
    (the search's copy and the result's)."""
    return 2 * 8 * (6 * joints + positions * joints + 2 * fingertips * positions + 8)
