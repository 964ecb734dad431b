"""The two sides of the first split that the streaming top-K pairs, tabled or filtered.

Up to ``s = 5`` each side below the first split is a stage table (:meth:`synth.hand.HandSynthesis.table`,
at most :data:`synth.hand.MAX_TABLE` designs). From ``s = 6`` a side has ``2^31`` designs: too many
to solve, let alone keep. A monotone metric bounds a design by its sub-designs (the metric never
decreases up the tree), so the candidates whose value is at most a threshold ``tau`` only use side
designs of value at most ``tau``, which only use sub-designs of value at most ``tau``.
:func:`filtered_side` solves the side's own stage for just the pairs of its two (tabled)
sub-designs whose bound is at most ``tau`` and keeps the designs whose value is at most ``tau``
(:class:`FilteredSide`). The search over the filtered sides then finds the best ``K`` exactly
if its ``K``-th value is at most ``tau`` (every candidate outside is worse than ``tau``); otherwise
it is rerun with the larger threshold (:mod:`synth.stream`).

Side designs keep their numbers in the side's full enumeration (``index``, rows of pairs in
order, ``s`` solutions each), so candidate ids are the same whatever the threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hands_kernel.errors import SynthesisError
from synth import bounds
from synth.hand import MAX_TABLE
from synth.tables import design_count, stage_solutions

__all__ = ["Sides", "FilteredSide", "search_sides", "filtered_side", "join_side", "side_payload", "tabled",
           "PAIRS_PER_SOLVE"]

#: Sub-design pairs solved per batch while filtering a side: bounds the transient memory
#: (a batch's lines, chains and states, ~1 KB a pair) whatever the threshold.
PAIRS_PER_SOLVE = 1 << 15


@dataclass
class FilteredSide:
    """The designs of one side whose metric is at most ``tau``: own lines and angles, chains,
    and the rows ``ia``, ``ib`` of the two sub-design tables ``A``, ``B`` they are made of
    (columns: ``A``'s joints, ``B``'s joints, the own pair, as a stage table's)."""

    edge: int
    tau: float
    A: Any  # the sub-design tables (synth.hand's stage tables)
    B: Any
    joints: np.ndarray
    own_axes: np.ndarray  # (n, 2, 6)
    own_angles: np.ndarray  # (n, 3, 2)
    status: np.ndarray
    estimate: np.ndarray
    T: np.ndarray
    tip: int
    chain: int
    ia: np.ndarray
    ib: np.ndarray
    index: np.ndarray  # (n,) the designs' numbers in the side's full enumeration, ascending
    total: int
    state: bounds.State

    @property
    def count(self) -> int:
        return self.own_axes.shape[0]

    def rows(self, r):
        axA, anA = self.A.rows(self.ia[r])
        axB, anB = self.B.rows(self.ib[r])
        return (np.concatenate([axA, axB, self.own_axes[r]], axis=1),
                np.concatenate([anA, anB, self.own_angles[r]], axis=2))

    def own_lines(self, r):
        return self.own_axes[r]

    def local(self, full_rows) -> np.ndarray:
        """Rows of designs given by their full numbers (every one must have been kept)."""
        full_rows = np.asarray(full_rows, np.int64)
        r = np.searchsorted(self.index, full_rows)
        if np.any(r >= self.count) or np.any(self.index[np.minimum(r, self.count - 1)] != full_rows):
            raise SynthesisError(f"side design(s) not within the threshold {self.tau!r} of the search")
        return r


@dataclass
class Sides:
    """What the search pairs: side tables, their states and values (the pair bounds), and the
    threshold ``tau`` below which every candidate is a pair of them (inf: the full tables)."""

    A: object
    B: object
    stA: bounds.State | None
    stB: bounds.State | None
    vA: np.ndarray
    vB: np.ndarray
    tau: float

    def local(self, ia, ib):
        return tuple(s.local(x) if isinstance(s, FilteredSide) else np.asarray(x, np.int64)
                     for s, x in ((self.A, ia), (self.B, ib)))


def tabled(hs) -> bool:
    """Whether both sides below the first split fit a stage table."""
    kids = hs.topology.children[0]
    return max(design_count(hs.topology, hs.fixed, k) for k in kids) <= MAX_TABLE


def search_sides(hs, metric: str, tau: float, sub_bounds=None, payloads=None) -> Sides:
    """The sides for a search by ``metric``.

    Incremental metrics (:data:`synth.bounds.INCREMENTAL`): each side's designs by reference to
    its two sub-design tables (:class:`FilteredSide`: own lines, chains, states; no ``(n, Js, 6)``
    copies), all of them for ``tau = inf`` (a hand whose sides fit a table), else those of
    value at most ``tau``. ``payloads``: per side, the parts solved elsewhere
    (:func:`side_payload`, a distributed search) to join instead of solving here.
    Other metrics: the stage tables, ``sub_bounds(hs, metric) -> (vA, vB)`` their values
    (:func:`synth.stream.sub_bounds`); a hand whose sides do not fit a table cannot use them.
    """
    kids = hs.topology.children[0]
    if metric in bounds.INCREMENTAL:
        made = []
        for n, k in enumerate(kids):
            if not hs.topology.children[k - 1]:  # a fingertip: its one empty design
                made.append((hs.table(k), bounds.table_state(hs, k, metric)))
                continue
            side = (join_side(hs, k, metric, tau, payloads[n]) if payloads is not None
                    else filtered_side(hs, k, metric, tau))
            made.append((side, side.state))
        (A, stA), (B, stB) = made
        return Sides(A, B, stA, stB, bounds.value(stA, hs.task), bounds.value(stB, hs.task), tau)
    if not tabled(hs):
        raise SynthesisError(f"--rank-by {metric}: a hand of {hs.count:.3g} candidates streams by "
                             f"{', '.join(bounds.INCREMENTAL)} only (their values build up stage by stage)")
    A, B = hs.top_tables()
    vA, vB = sub_bounds(hs, metric)
    return Sides(A, B, None, None, vA, vB, np.inf)


def _pairs_within(vA: np.ndarray, vB: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Sub-design pairs ``(i, j)`` whose bound ``max(vA[i], vB[j])`` is at most ``tau``, in
    enumeration order."""
    i = np.flatnonzero(vA <= tau)
    j = np.flatnonzero(vB <= tau)
    return np.repeat(i, j.size), np.tile(j, i.size)


_FIELDS = ("own_axes", "own_angles", "status", "estimate", "T", "ia", "ib", "index")
_STATE = ("lo", "hi", "m")


def filtered_side(hs, e: int, metric: str, tau: float, part: int = 0, parts: int = 1) -> FilteredSide:
    """The designs below edge ``e`` whose ``metric`` is at most ``tau`` (see the module docstring);
    with ``parts``, only those of the ``part``-th block of sub-design pairs (in order)."""
    a, b = hs.topology.children[e - 1]
    A, B = hs.table(a), hs.table(b)
    stA, stB = bounds.table_state(hs, a, metric), bounds.table_state(hs, b, metric)
    vA, vB = bounds.value(stA, hs.task), bounds.value(stB, hs.task)
    if np.isfinite(tau):
        ia, ib = _pairs_within(vA, vB, tau)
        within = bounds.pair_value(stA, ia, stB, ib, hs.task) <= tau  # no design of a pair beyond tau is within it
        ia, ib = ia[within], ib[within]
    else:
        ia, ib = np.divmod(np.arange(A.count * B.count), B.count)
    lo, hi = (ia.size * part) // parts, (ia.size * (part + 1)) // parts
    ia, ib = ia[lo:hi], ib[lo:hi]
    kept: list[dict] = []
    for s in range(0, ia.size, PAIRS_PER_SOLVE):
        sp = hs.split(e, A, B, ia[s:s + PAIRS_PER_SOLVE], ib[s:s + PAIRS_PER_SOLVE])
        st = bounds.extend_split(stA, stB, A, B, sp.ia, sp.ib, sp.axes, sp.angles)
        keep = np.flatnonzero(bounds.value(st, hs.task) <= tau) if np.isfinite(tau) else np.arange(sp.count)
        pair = sp.ia[keep] * B.count + sp.ib[keep]
        part_st = bounds.take(st, keep)
        kept.append(dict(own_axes=sp.axes[keep], own_angles=sp.angles[keep], status=sp.status[keep],
                         estimate=sp.estimate[keep], T=sp.T[keep], ia=sp.ia[keep], ib=sp.ib[keep],
                         index=pair * sp.s + keep % sp.s,  # rows are pair-major, s solutions each
                         **{f: getattr(part_st, f) for f in _STATE}))
    return join_side(hs, e, metric, tau, [_joined(kept)])


def _joined(chunks: list[dict]) -> dict:
    if not chunks:
        return {}
    return {k: (None if chunks[0][k] is None else np.concatenate([c[k] for c in chunks])) for k in chunks[0]}


def side_payload(side: FilteredSide) -> dict:
    """A side's own arrays (not its sub-design tables, which every process builds itself): what a
    distributed search ships between workers."""
    out = {f: getattr(side, f) for f in _FIELDS}
    out.update({f: getattr(side.state, f) for f in _STATE})
    return out


def join_side(hs, e: int, metric: str, tau: float, payloads: list[dict]) -> FilteredSide:
    """One side from parts in order (:func:`filtered_side` blocks, here or from other processes)."""
    a, b = hs.topology.children[e - 1]
    A, B = hs.table(a), hs.table(b)
    tip, chain = hs._tip_chain(e)
    ja, jb = (hs.topology.edge_joint_indices(k)[0] for k in (a, b))
    payloads = [p for p in payloads if p and p["index"].size]
    if payloads:
        d = _joined(payloads)
    else:  # nothing within the threshold
        d = dict(own_axes=np.zeros((0, 2, 6)), own_angles=np.zeros((0, 3, 2)), status=np.zeros(0, np.int32),
                 estimate=np.zeros(0), T=np.zeros((0, 3, 8)), ia=np.zeros(0, np.int64), ib=np.zeros(0, np.int64),
                 index=np.zeros(0, np.int64), **{f: getattr(bounds.empty(metric, 0), f) for f in _STATE})
    st = bounds.State(metric, d.pop("lo"), d.pop("hi"), d.pop("m"))
    s_v = stage_solutions(hs.fixed, ja, jb)
    return FilteredSide(e, tau, A, B, np.concatenate([A.joints, B.joints, [ja, jb]]), d["own_axes"], d["own_angles"],
                        d["status"], d["estimate"], d["T"], tip, chain, d["ia"], d["ib"], d["index"],
                        s_v * A.count * B.count, st)
