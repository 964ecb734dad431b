"""The monotone ranking metrics, built up stage by stage from the sub-designs' states.

A streamed hand is ranked without recomputing every link of every candidate: a design's
``size`` is the bounding box of its link feet (and the fingertips), which is the union of its
two sub-designs' boxes and the feet of the few links its own stage adds; ``max_link_length``
and ``max_angle_range`` are likewise the larger of the sub-designs' values and the new links'
or joints'. A :class:`State` holds that per design (a box, or one number), kept per row of a
stage table and extended by each stage above (:func:`extend`), so one candidate costs the links
of the first split and the wrist only (seven of the ``J - 1`` links).

The values are exactly :func:`synth.ranking.compute_metrics`' (same common normals of the same
lines, and min/max/union of the same floats, which no order of evaluation changes); the tests
check it bit for bit. The other monotone metrics (``total_link_length``, a sum whose rounding
depends on its order, and ``max_offset``, a spread along each axis that crosses the stages)
are computed by :func:`synth.ranking.compute_metrics` on assembled designs instead
(:data:`INCREMENTAL` says which is which).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from synth import dq, lines

__all__ = ["INCREMENTAL", "State", "empty", "take", "extend", "value", "pair_value", "table_state"]

INCREMENTAL = ("size", "max_link_length", "max_angle_range")


@dataclass
class State:
    """Per design: the box of its link feet (``size``) or its largest link / angle range."""

    metric: str
    # Arrays, or None where the metric has no use for them (Any: numpy's stubs reject an
    # Optional array in every ufunc call below).
    lo: Any = None  # (n, 3) size: smallest foot coordinates (+inf: no link yet)
    hi: Any = None  # (n, 3)
    m: Any = None  # (n,) the other metrics (0: none yet, as compute_metrics' initial)

    @property
    def count(self) -> int:
        return (self.lo if self.lo is not None else self.m).shape[0]


def empty(metric: str, n: int) -> State:
    if metric == "size":
        return State(metric, lo=np.full((n, 3), np.inf), hi=np.full((n, 3), -np.inf))
    return State(metric, m=np.zeros(n))


def take(st: State, rows) -> State:
    if st.lo is not None and st.hi is not None:
        return State(st.metric, lo=st.lo[rows], hi=st.hi[rows])
    assert st.m is not None
    return State(st.metric, m=st.m[rows])


def extend(parts: list[State], parent: Any, child: Any, joint_angles: Any) -> State:
    """The state of designs made of ``parts`` (states of the same rows) and their new links
    (lines ``parent``, ``child``: ``(n, L, 6)``, the parent joint first, as compute_metrics
    takes them) and new joints (``joint_angles (n, M, Jn)``)."""
    metric = parts[0].metric
    n = parts[0].count
    has_links = parent is not None and child is not None and parent.shape[1] > 0
    with np.errstate(invalid="ignore"):
        if metric == "size":
            lo = parts[0].lo
            hi = parts[0].hi
            for p in parts[1:]:
                lo, hi = np.fmin(lo, p.lo), np.fmax(hi, p.hi)
            if has_links:
                ca, cb, _, _ = lines.common_normal(parent, child)
                for f in (ca, cb):
                    lo = np.fmin(lo, np.fmin.reduce(f, axis=1, initial=np.inf))
                    hi = np.fmax(hi, np.fmax.reduce(f, axis=1, initial=-np.inf))
            return State(metric, lo=lo, hi=hi)
        m = parts[0].m
        for p in parts[1:]:
            m = np.fmax(m, p.m)
        if metric == "max_link_length" and has_links:
            _, _, d, _ = lines.common_normal(parent, child)
            m = np.fmax(m, np.fmax.reduce(d, axis=1, initial=0.0))
        elif metric == "max_angle_range" and joint_angles is not None and joint_angles.shape[2]:
            r = np.fmax.reduce(joint_angles, axis=1, initial=-np.inf) - np.fmin.reduce(joint_angles, axis=1,
                                                                                       initial=np.inf)
            r = np.where(np.all(np.isnan(joint_angles), axis=1), np.nan, r)  # as nanmax of an all-NaN joint
            m = np.fmax(m, np.fmax.reduce(r, axis=1, initial=0.0))
        assert m.shape[0] == n
        return State(metric, m=m)


def value(st: State, task) -> np.ndarray:
    """The metric of designs in state ``st`` (``size`` adds every fingertip's position-1 point)."""
    if st.metric != "size":
        assert st.m is not None
        return st.m
    t, _ = dq.to_position_quaternion(task.reference_poses)
    span = np.fmax(st.hi, t.max(axis=0)) - np.fmin(st.lo, t.min(axis=0))
    return np.linalg.norm(span, axis=-1)


def pair_value(stA: State, ia, stB: State, ib, task) -> np.ndarray:
    """A lower bound of the metric of any design made of sub-designs ``stA[ia]`` and ``stB[ib]``
    (their states joined, no new link yet): tighter than the larger of their two values for
    ``size`` (the union of two boxes), equal to it for the others; no stage need be solved."""
    return value(extend([take(stA, ia), take(stB, ib)], None, None, None), task)


def table_state(hs, e: int, metric: str) -> State:
    """The state of every row of ``hs.table(e)`` (memoised on ``hs``): the rows are the child
    pairs in order, ``s`` solutions each (:meth:`synth.hand.HandSynthesis.table`)."""
    cache = hs.__dict__.setdefault("_bound_states", {})
    if (e, metric) in cache:
        return cache[(e, metric)]
    T = hs.table(e)
    kids = hs.topology.children[e - 1]
    if not kids:
        st = empty(metric, T.count)
    else:
        A, B = hs.table(kids[0]), hs.table(kids[1])
        pair = np.arange(T.count) // (T.count // (A.count * B.count))
        ia, ib = np.divmod(pair, B.count)
        st = extend_split(table_state(hs, kids[0], metric), table_state(hs, kids[1], metric),
                          A, B, ia, ib, T.axes[:, -2:], T.angles[:, :, -2:])
    cache[(e, metric)] = st
    return st


def own(tab, rows):
    """The own pair's lines ``(m, 2, 6)`` of table rows (``None`` for a fingertip's empty table)."""
    if tab.joints.size == 0:
        return None
    return tab.own_lines(rows)


def extend_split(stA: State, stB: State, A, B, ia, ib, lines2, angles2) -> State:
    """States of split designs: child rows ``ia``, ``ib`` and the split's own lines ``lines2 (m, 2, 6)``
    and angles ``angles2 (m, 3, 2)``: links from each own joint to its child table's own pair."""
    parent, child = [], []
    for x, tab, rows in ((0, A, ia), (1, B, ib)):
        o = own(tab, rows)
        if o is not None:
            parent.append(np.repeat(lines2[:, x:x + 1], 2, axis=1))
            child.append(o)
    P = np.concatenate(parent, axis=1) if parent else None
    C = np.concatenate(child, axis=1) if child else None
    return extend([take(stA, ia), take(stB, ib)], P, C, angles2)


def candidate_state(batch, stA: State, stB: State, k=None) -> State:
    """States of candidates ``k`` of a :class:`synth.pairs.PairBatch` (``None``: all) from the side
    tables' states: the first split's and the wrist's links and joints added."""
    V, s_w = batch.V, batch.s_w
    k = np.arange(batch.count) if k is None else np.asarray(k, np.int64)
    r, w = np.divmod(k, s_w)
    W, Wa, own2, ang2 = batch.wrist_axes[r, w], batch.wrist_angles[r, w], V.axes[r], V.angles[r]
    ia, ib = V.ia[r], V.ib[r]
    parent = [W[:, 0:1], W[:, 1:2], W[:, 1:2]]
    child = [W[:, 1:2], own2[:, 0:1], own2[:, 1:2]]
    for x, tab, rows in ((0, batch.A, ia), (1, batch.B, ib)):
        o = own(tab, rows)
        if o is not None:
            parent.append(np.repeat(own2[:, x:x + 1], 2, axis=1))
            child.append(o)
    return extend([take(stA, ia), take(stB, ib)], np.concatenate(parent, axis=1), np.concatenate(child, axis=1),
                  np.concatenate([Wa, ang2], axis=2))
