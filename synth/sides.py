"""The two sides of the first split that the streaming top-K pairs, tabled or filtered.

Up to ``s = 5`` each side below the first split is a stage table (:meth:`synth.hand.HandSynthesis.table`,
at most :data:`synth.hand.MAX_TABLE` designs). From ``s = 6`` a side has ``2^31`` designs: too many
to solve, let alone keep. A monotone metric bounds a design by its sub-designs (the metric never
decreases up the tree), so the candidates whose value is at most a threshold ``t`` only use side
designs of value at most ``t``, which only use sub-designs of value at most ``t``. A side is
filtered by a :class:`Cut`: the designs of value below ``t``, and of those of value exactly ``t``
only the first ones in enumeration order (many designs can share one value: a task whose links
all lie inside the fingertips' bounding box gives most of them the box's diagonal as ``size``;
the ranking breaks such ties by id, i.e. by enumeration order, so the first ones are the ones
that can rank first).

A side is solved from a :class:`SidePlan`: its candidate sub-design pairs (the rows of its two
sub-design tables admitted by the cut, all pairs of them in enumeration order) in chunks of
:data:`PAIRS_PER_SOLVE`, and per chunk how many pairs the cut admits by their joined bound
(:func:`synth.bounds.pair_value`; each gives at most ``s`` designs). Nothing here holds an array
of the candidate pairs: the plan's size is one number per chunk, a chunk is enumerated when it
is solved, and the chunks a process holds at once are a block of the plan (:meth:`SidePlan.blocks`)
whose designs fit the memory budget (:mod:`synth.budget`); the search pairs blocks
(:mod:`synth.stream`).

Side designs keep their numbers in the side's full enumeration (``index``, rows of pairs in
order, ``s`` solutions each), so candidate ids are the same whatever the threshold or the block.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hands_kernel.errors import SynthesisError
from synth import bounds
from synth.hand import MAX_TABLE
from synth.tables import design_count, stage_solutions

__all__ = ["Cut", "Sides", "FilteredSide", "SidePlan", "search_sides", "plan_side", "count_chunks", "side_part",
           "join_side", "build_side", "designs_of", "side_payload", "tabled", "PAIRS_PER_SOLVE"]

#: Candidate sub-design pairs enumerated, bounded and solved per chunk while filtering a side (at
#: most; a small budget makes chunks smaller, synth.budget): bounds the transient memory (a
#: chunk's lines, chains and states, ~5 KB an admitted pair) whatever the threshold.
PAIRS_PER_SOLVE = 1 << 15


@dataclass(frozen=True)
class Cut:
    """Which designs of one level a search admits: value below ``t``, or exactly ``t`` with an
    index of at most ``last`` (``None``: any index). ``t = inf`` with ``last = None`` admits
    every design, even one without a value (a hand whose sides are tabled whole)."""

    t: float
    last: int | None = None

    @property
    def everything(self) -> bool:
        return self.t == np.inf and self.last is None

    def admits(self, values: np.ndarray, index: Any = None) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        if self.everything:
            return np.ones(values.shape, bool)
        with np.errstate(invalid="ignore"):
            ok = values < self.t
            if self.last is None:
                return ok | (values == self.t)
            if self.last >= 0:
                ok |= (values == self.t) & (np.asarray(index) <= self.last)
        return ok

    def coarser(self, per: int) -> Cut:
        """The cut of a level whose item ``i`` covers the items ``i * per .. i * per + per - 1`` of
        this one (a sub-design pair and its ``s`` solutions, a sub-design and its pairs)."""
        return self if self.last is None else Cut(self.t, self.last // per if self.last >= 0 else -1)


@dataclass
class FilteredSide:
    """Designs of one side: own lines and angles, chains, and the rows ``ia``, ``ib`` of the two
    sub-design tables ``A``, ``B`` they are made of (columns: ``A``'s joints, ``B``'s joints, the
    own pair, as a stage table's)."""

    edge: int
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
        """Rows of designs given by their full numbers (every one must be held)."""
        full_rows = np.asarray(full_rows, np.int64)
        r = np.searchsorted(self.index, full_rows)
        if np.any(r >= self.count) or np.any(self.index[np.minimum(r, self.count - 1)] != full_rows):
            raise SynthesisError("side design(s) not held by this side")
        return r


@dataclass
class Sides:
    """What the search pairs: side tables, their states and values (the pair bounds)."""

    A: object
    B: object
    stA: bounds.State | None
    stB: bounds.State | None
    vA: np.ndarray
    vB: np.ndarray

    def local(self, ia, ib):
        return tuple(s.local(x) if isinstance(s, FilteredSide) else np.asarray(x, np.int64)
                     for s, x in ((self.A, ia), (self.B, ib)))


def tabled(hs) -> bool:
    """Whether both sides below the first split fit a stage table."""
    kids = hs.topology.children[0]
    return max(design_count(hs.topology, hs.fixed, k) for k in kids) <= MAX_TABLE


def search_sides(hs, metric: str, sub_bounds) -> Sides:
    """The tabled sides of a search by a metric outside :data:`synth.bounds.INCREMENTAL`:
    ``sub_bounds(hs, metric) -> (vA, vB)`` their values (:func:`synth.stream.sub_bounds`); a hand
    whose sides do not fit a table cannot use them."""
    if not tabled(hs):
        raise SynthesisError(f"--rank-by {metric}: a hand of {hs.count:.3g} candidates streams by "
                             f"{', '.join(bounds.INCREMENTAL)} only (their values build up stage by stage)")
    A, B = hs.top_tables()
    vA, vB = sub_bounds(hs, metric)
    return Sides(A, B, None, None, vA, vB)


@dataclass
class SidePlan:
    """How side ``edge`` is solved under ``cut``: candidate sub-design pairs ``p x q`` (rows of the
    two sub-design tables, ascending; pairs in row-major order, i.e. enumeration order), chunks of
    ``chunk`` candidates, and per chunk the pairs the cut admits by their joined bound."""

    edge: int
    metric: str
    cut: Cut
    p: np.ndarray
    q: np.ndarray
    chunk: int
    counts: np.ndarray  # (chunks,) admitted pairs per chunk
    s: int  # designs per pair (the side's own stage solutions)

    @property
    def chunks(self) -> int:
        return int(self.counts.size)

    def designs_at_most(self, c0: int = 0, c1: int | None = None) -> int:
        """An upper bound of the designs chunks ``c0 .. c1 - 1`` keep (``s`` per admitted pair)."""
        return int(self.counts[c0:c1].sum()) * self.s

    def blocks(self, cap: int) -> list[tuple[int, int]]:
        """Consecutive chunk ranges of at most ``cap`` designs each (a chunk holds at most
        ``chunk * s`` of them, which the budget always allows); at least one range."""
        if self.chunks == 0:
            return [(0, 0)]
        out, start, held = [], 0, 0
        for k, n in enumerate((self.counts * self.s).tolist()):
            if held and held + n > cap:
                out.append((start, k))
                start, held = k, 0
            held += n
        out.append((start, self.chunks))
        return out

    def split(self, c0: int, c1: int, parts: int) -> list[tuple[int, int]]:
        """Chunks ``c0 .. c1 - 1`` in ``parts`` consecutive ranges of about equal admitted pairs
        (what each of ``parts`` processes solves of a block)."""
        cum = np.concatenate([[0], np.cumsum(self.counts[c0:c1])])
        cuts = [c0] + [c0 + int(np.searchsorted(cum, cum[-1] * k / parts, side="left")) for k in range(1, parts)]
        cuts.append(c1)
        cuts = np.maximum.accumulate(np.clip(cuts, c0, c1)).tolist()
        return [(cuts[k], cuts[k + 1]) for k in range(parts)]

    def pairs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The candidate pairs of chunk ``k``: rows of the two sub-design tables."""
        nq = self.q.size
        idx = np.arange(k * self.chunk, min((k + 1) * self.chunk, self.p.size * nq), dtype=np.int64)
        return self.p[idx // nq], self.q[idx % nq]


def _sub(hs, e: int, metric: str):
    a, b = hs.topology.children[e - 1]
    A, B = hs.table(a), hs.table(b)
    stA, stB = bounds.table_state(hs, a, metric), bounds.table_state(hs, b, metric)
    ja, jb = (hs.topology.edge_joint_indices(k)[0] for k in (a, b))
    return A, B, stA, stB, stage_solutions(hs.fixed, ja, jb)


def _admitted_pairs(hs, plan: SidePlan, stA, stB, nB: int, k: int):
    """The pairs of chunk ``k`` the plan's cut admits by their joined bound."""
    ia, ib = plan.pairs(k)
    if plan.cut.everything:
        return ia, ib
    pv = bounds.pair_value(stA, ia, stB, ib, hs.task)
    ok = plan.cut.coarser(plan.s).admits(pv, ia * nB + ib)
    return ia[ok], ib[ok]


def plan_side(hs, e: int, metric: str, cut: Cut, chunk: int = PAIRS_PER_SOLVE, counted: bool = True) -> SidePlan:
    """The plan of side ``e`` under ``cut`` (see :class:`SidePlan`): nothing is solved, the
    chunks' admitted pairs are counted from the sub-designs' states (``counted=False``: not yet,
    :func:`count_chunks` counts them, a range at a time)."""
    A, B, stA, stB, s = _sub(hs, e, metric)
    vA, vB = bounds.value(stA, hs.task), bounds.value(stB, hs.task)
    pair_cut = cut.coarser(s)
    p = np.flatnonzero(pair_cut.coarser(B.count).admits(vA, np.arange(A.count)))
    q = np.flatnonzero(Cut(cut.t).admits(vB))
    n = -(-(p.size * q.size) // chunk)
    plan = SidePlan(e, metric, cut, p, q, chunk, np.full(n, -1, np.int64), s)
    if counted:
        plan.counts = count_chunks(hs, plan, 0, n)
    return plan


def count_chunks(hs, plan: SidePlan, c0: int, c1: int) -> np.ndarray:
    """The admitted pairs of chunks ``c0 .. c1 - 1`` of ``plan``."""
    _, B, stA, stB, _ = _sub(hs, plan.edge, plan.metric)
    return np.array([_admitted_pairs(hs, plan, stA, stB, B.count, k)[0].size for k in range(c0, c1)], np.int64)


_FIELDS = ("own_axes", "own_angles", "status", "estimate", "T", "ia", "ib", "index")
_STATE = ("lo", "hi", "m")


def side_part(hs, plan: SidePlan, c0: int, c1: int) -> dict:
    """The designs of chunks ``c0 .. c1 - 1`` of ``plan`` that its cut admits, as the arrays a
    process ships (:func:`side_payload`'s; :func:`join_side` puts parts together)."""
    e = plan.edge
    A, B, stA, stB, _ = _sub(hs, e, plan.metric)
    kept: list[dict] = []
    for k in range(c0, c1):
        ia, ib = _admitted_pairs(hs, plan, stA, stB, B.count, k)
        if ia.size == 0:
            continue
        sp = hs.split(e, A, B, ia, ib)
        st = bounds.extend_split(stA, stB, A, B, sp.ia, sp.ib, sp.axes, sp.angles)
        index = (sp.ia * B.count + sp.ib) * sp.s + np.arange(sp.count) % sp.s  # rows are pair-major
        keep = np.flatnonzero(plan.cut.admits(bounds.value(st, hs.task), index))
        part_st = bounds.take(st, keep)
        kept.append(dict(own_axes=sp.axes[keep], own_angles=sp.angles[keep], status=sp.status[keep],
                         estimate=sp.estimate[keep], T=sp.T[keep], ia=sp.ia[keep], ib=sp.ib[keep],
                         index=index[keep], **{f: getattr(part_st, f) for f in _STATE}))
    return _joined(kept)


def build_side(hs, plan: SidePlan, c0: int = 0, c1: int | None = None) -> FilteredSide:
    """The designs of chunks ``c0 .. c1 - 1`` (default: all) of ``plan``, in this process."""
    return join_side(hs, plan.edge, plan.metric, [side_part(hs, plan, c0, plan.chunks if c1 is None else c1)])


def designs_of(hs, e: int, metric: str, index) -> FilteredSide:
    """Side ``e``'s designs of full numbers ``index`` (and the other solutions of their pairs),
    solved afresh: what the final recomputation pairs, whatever blocks the search held."""
    A, B, stA, stB, s = _sub(hs, e, metric)
    pair = np.unique(np.asarray(index, np.int64) // s)
    ia, ib = np.divmod(pair, B.count)
    sp = hs.split(e, A, B, ia, ib)
    st = bounds.extend_split(stA, stB, A, B, sp.ia, sp.ib, sp.axes, sp.angles)
    d = dict(own_axes=sp.axes, own_angles=sp.angles, status=sp.status, estimate=sp.estimate, T=sp.T, ia=sp.ia,
             ib=sp.ib, index=(sp.ia * B.count + sp.ib) * sp.s + np.arange(sp.count) % sp.s,
             **{f: getattr(st, f) for f in _STATE})
    return join_side(hs, e, metric, [d])


def _joined(chunks: list[dict]) -> dict:
    if not chunks:
        return {}
    if len(chunks) == 1:
        return chunks[0]
    return {k: (None if chunks[0][k] is None else np.concatenate([c[k] for c in chunks])) for k in chunks[0]}


def side_payload(side: FilteredSide) -> dict:
    """A side's own arrays (not its sub-design tables, which every process builds itself)."""
    out = {f: getattr(side, f) for f in _FIELDS}
    out.update({f: getattr(side.state, f) for f in _STATE})
    return out


def join_side(hs, e: int, metric: str, payloads: list[dict]) -> FilteredSide:
    """One side from parts in enumeration order (:func:`side_part`, here or from other processes)."""
    a, b = hs.topology.children[e - 1]
    A, B = hs.table(a), hs.table(b)
    tip, chain = hs._tip_chain(e)
    ja, jb = (hs.topology.edge_joint_indices(k)[0] for k in (a, b))
    payloads = [p for p in payloads if p and p["index"].size]
    if payloads:
        d = dict(_joined(payloads))
    else:  # nothing admitted
        d = dict(own_axes=np.zeros((0, 2, 6)), own_angles=np.zeros((0, 3, 2)), status=np.zeros(0, np.int32),
                 estimate=np.zeros(0), T=np.zeros((0, 3, 8)), ia=np.zeros(0, np.int64), ib=np.zeros(0, np.int64),
                 index=np.zeros(0, np.int64), **{f: getattr(bounds.empty(metric, 0), f) for f in _STATE})
    st = bounds.State(metric, d.pop("lo"), d.pop("hi"), d.pop("m"))
    s_v = stage_solutions(hs.fixed, ja, jb)
    return FilteredSide(e, A, B, np.concatenate([A.joints, B.joints, [ja, jb]]), d["own_axes"], d["own_angles"],
                        d["status"], d["estimate"], d["T"], tip, chain, d["ia"], d["ib"], d["index"],
                        s_v * A.count * B.count, st)
