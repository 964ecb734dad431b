"""The streamed top-K search: thresholds and passes that fit a memory budget.

Sides (``s >= 6``): the two tables the first-split pairs come from are filtered by a
:class:`Threshold` (:mod:`synth.sides`): a value ``t`` and, among the designs of value exactly
``t``, how far in enumeration order (the ranking's tie-break) they are admitted. :func:`search`
runs searches at growing thresholds until one proves its best ``K``: their K-th (value, id) is
within the threshold, so no candidate outside the filtered sides can enter (its value is at
least its sides' values; at equal value its id is larger). A hand whose sides fit a table
(``s <= 5``) is searched the same way, and may end with every design admitted.

Each search pairs the sides block by block (:meth:`synth.sides.SidePlan.blocks`): one pass
(:func:`synth.stream.drive`) per block pair, each with the best ``K`` found so far as its bound,
the blocks sized by :mod:`synth.budget`. A budget that holds the whole sides makes one pass; a
smaller one makes more passes over smaller blocks, with the same result: the best ``K`` of the
candidates a search admits do not depend on how they were visited. The search runs wherever its
:class:`Backend` puts the blocks: this process (:class:`LocalSearch`) or Dask workers
(:mod:`binary_hands.distributed`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hands_kernel.errors import SynthesisError
from synth import bounds, stream
from synth import sides as sides_mod
from synth.budget import Limits
from synth.pairs import PairBatch
from synth.stream import CHUNK_PAIRS, Schedule, StepResult, finish, held_numbers, kth_key, schedule
from synth.tables import design_count, stage_solutions

__all__ = ["Threshold", "SearchResult", "Backend", "LocalSearch", "search", "threshold_at", "sub_side_values",
           "plan_of", "chunk_of", "side_block", "finalize", "search_facts", "FIRST_PAIRS", "EVERYTHING"]

#: Sub-design pairs of each side the first threshold of a filtered search admits.
FIRST_PAIRS = 1 << 14


@dataclass(frozen=True)
class Threshold:
    """The candidates a search of filtered sides admits: value below ``value``; of value exactly
    ``value``, tied A designs up to number ``a_last`` and tied B designs up to ``b_last`` (or, with
    ``pair_last``, those ``b`` with ``a0 * n_B + b <= pair_last``, ``a0`` the first A design
    admitted); ``None``: every one. ``Threshold(inf)`` admits everything."""

    value: float
    a_last: int | None = None
    b_last: int | None = None
    pair_last: int | None = None

    def cut_a(self) -> sides_mod.Cut:
        return sides_mod.Cut(self.value, self.a_last)

    def cut_b(self, a0: int, n_b: int) -> sides_mod.Cut:
        if self.b_last is not None:
            return sides_mod.Cut(self.value, self.b_last)
        if self.pair_last is not None:
            return sides_mod.Cut(self.value, max(-1, self.pair_last - a0 * n_b))
        return sides_mod.Cut(self.value)

    def last_id(self, a0: int | None, n_b: int, c: int) -> int | None:
        """The largest id such that every candidate of value ``value`` up to it is admitted
        (``None``: all of them): the proof of a search's best K (:func:`proves`)."""
        ends = []
        if self.a_last is not None:
            ends.append((self.a_last + 1) * n_b * c)
        if a0 is not None:
            b = self.cut_b(a0, n_b).last
            if b is not None:
                ends.append((a0 * n_b + b + 1) * c)
        return min(ends) - 1 if ends else None


def proves(kth: tuple[float, int] | None, value: float, last_id: int | None) -> bool:
    """Whether a K-th (value, id) is within a threshold (value, last id): nothing outside can beat it."""
    if kth is None:
        return False
    return kth[0] < value or (kth[0] == value and (last_id is None or kth[1] <= last_id))


SubValues = list[tuple[np.ndarray, np.ndarray, int] | None]


def sub_side_values(hs, metric: str) -> SubValues | None:
    """Per side the values of its two sub-design tables and the side's own stage solutions (``None``
    for a fingertip side); ``None``: both sides are fingertips, there is nothing to filter."""
    if all(not hs.topology.children[e - 1] for e in hs.topology.children[0]):
        return None
    out: SubValues = []
    for e in hs.topology.children[0]:
        kids = hs.topology.children[e - 1]
        if not kids:
            out.append(None)
            continue
        vA, vB = (bounds.value(bounds.table_state(hs, k, metric), hs.task) for k in kids)
        ja, jb = (hs.topology.edge_joint_indices(k)[0] for k in kids)
        out.append((vA, vB, stage_solutions(hs.fixed, ja, jb)))
    return out


def threshold_for(sub_values: SubValues, pairs: int) -> float:
    """The smallest value admitting at least ``pairs`` sub-design pairs on each side (all of
    them where there are fewer), counted by the larger of the two values."""
    taus = []
    for sv in sub_values:
        if sv is None:
            continue
        vA, vB, _ = sv
        vA, vB = np.sort(vA[np.isfinite(vA)]), np.sort(vB[np.isfinite(vB)])
        vals = np.unique(np.concatenate([vA, vB]))
        if vals.size == 0:
            continue
        count = np.searchsorted(vA, vals, side="right") * np.searchsorted(vB, vals, side="right")
        taus.append(float(vals[min(int(np.searchsorted(count, pairs)), vals.size - 1)]))
    return max(taus, default=np.inf)


def _tied_last(vA: np.ndarray, vB: np.ndarray, t: float, m: int, s: int) -> int | None:
    """The number of the last design of the first ``m`` sub-design pairs (enumeration order) of
    larger value exactly ``t``; ``None`` when there are no more than ``m``."""
    q_le, q_eq = int(np.sum(vB <= t)), int(np.sum(vB == t))
    per = np.where(vA == t, q_le, np.where(vA < t, q_eq, 0))
    cum = np.cumsum(per)
    if cum.size == 0 or cum[-1] <= m:
        return None
    p = int(np.searchsorted(cum, m, side="left"))
    k = m - int(cum[p] - per[p])
    qs = np.flatnonzero(vB <= t) if vA[p] == t else np.flatnonzero(vB == t)
    return (p * vB.size + int(qs[k - 1]) + 1) * s - 1


def threshold_at(sub_values: SubValues, rnd: int) -> Threshold:
    """Round ``rnd``'s threshold (growing with it): about ``FIRST_PAIRS * 4^rnd`` sub-design pairs
    per side. Where many sub-designs share the threshold's value, only the first of those ties
    are admitted (enough for the count); and when B's ties are cut, A's are cut to its first
    ``2^rnd`` tied pairs, as every B design of that value pairs first with the first A designs
    (ids are A-major)."""
    n = FIRST_PAIRS * 4 ** rnd
    t = threshold_for(sub_values, n)
    lims: list[int | None] = []
    for sv in sub_values:
        if sv is None:
            lims.append(None)
            continue
        vA, vB, s = sv
        le = int(np.sum(vA <= t)) * int(np.sum(vB <= t))
        lt = int(np.sum(vA < t)) * int(np.sum(vB < t))
        lims.append(None if le <= 4 * n else _tied_last(vA, vB, t, max(n - lt, n // 16, 1), s))
    a_last, b_last = lims
    if b_last is not None and sub_values[0] is not None:
        vA, vB, s = sub_values[0]
        a_last = _tied_last(vA, vB, t, 2 ** rnd, s)
    return Threshold(t, a_last, b_last)


# ------------------------------------------------------------------------------ the search

class Backend(Protocol):
    """Where a search runs (:class:`LocalSearch`, :class:`binary_hands.distributed.DaskStream`'s):
    every process holds the same block of each side and its schedule."""

    parts: int
    limits: Limits

    def sub_values(self) -> SubValues | None: ...

    def plan(self, side: int, cut: sides_mod.Cut) -> sides_mod.SidePlan | None: ...

    def load(self, side: int, plan: sides_mod.SidePlan | None, block: tuple[int, int] | None) -> tuple[int, int]:
        """Hold that block of the side in every process: ``(designs, first design's number)``."""
        ...

    def pair(self) -> int:
        """Schedule the held blocks in every process: the pairs of the pass."""
        ...

    def run_round(self, jobs) -> list[StepResult]: ...


@dataclass
class SearchResult:
    best: dict
    evaluated: int
    pairs: int
    searches: int  # thresholds searched
    passes: int  # block pairs evaluated, over every search
    threshold: Threshold | None
    limits: Limits


EVERYTHING = Threshold(np.inf)


def search(backend: Backend, top: int, metric, n_b: int, c: int, report=None, whole: bool = False) -> SearchResult:
    """The best ``top`` of a streamed hand (see the module docstring). ``n_b``: designs of side B's
    full enumeration; ``c``: candidates per first-split pair (the first split's and the wrist's
    solutions); ``report``: a :class:`synth.progress.BoundProgress`; ``whole``: the sides fit a
    table, so that a search may end by admitting every design (then the best ``top`` may hold
    unverified candidates, as a materialised solve's would)."""
    sub_values = backend.sub_values()
    assert not metric.higher_is_better  # the searched metrics (synth.bounds.INCREMENTAL)
    rnd = 0
    th = EVERYTHING if sub_values is None else threshold_at(sub_values, rnd)
    best = None
    evaluated = pairs = passes = searches = 0
    while True:
        best, ev, p, n_pass, a0 = _search_at(backend, th, best, top, metric, n_b, report)
        evaluated, pairs, passes, searches = evaluated + ev, pairs + p, passes + n_pass, searches + 1
        found = kth_key(best, top)
        if th == EVERYTHING or proves(found, th.value, th.last_id(a0, n_b, c)):
            if best is None:  # a hand with no first-split pair
                raise SynthesisError("streaming top-K: no first-split design pair to evaluate")
            return SearchResult(best, evaluated, pairs, searches, passes, th, backend.limits)
        assert sub_values is not None
        rnd += 1
        grown = threshold_at(sub_values, rnd)
        while grown == th and rnd < 64:  # a round that admits nothing new
            rnd += 1
            grown = threshold_at(sub_values, rnd)
        if found is not None and not grown.value < found[0]:
            # Every candidate up to the K-th found so far: the next search proves it (or better).
            nxt = Threshold(found[0], a_last=found[1] // c // n_b, pair_last=found[1] // c)
            if nxt == th:  # it did not: a defect, which must not turn into a search without end
                raise AssertionError(f"streaming top-K: the search at {th} did not prove its own K-th {found}")
            th = nxt
        elif grown != th:
            th = grown
        elif whole:
            th = EVERYTHING
        else:
            raise SynthesisError(f"streaming top-K: fewer than {top} verified candidates among all the sub-designs "
                                 f"of value up to {th.value:.6g}; ask for a smaller --top")


def _search_at(backend: Backend, th: Threshold, best, top: int, metric, n_b: int, report):
    """One search: every block pair of the sides within ``th``: ``(best, evaluated, pairs,
    passes, a0)`` (``a0``: the first A design admitted, ``None`` if none is)."""
    cap = backend.limits.side_designs
    plan_a = backend.plan(0, th.cut_a())
    whole_a = plan_a is None or plan_a.designs_at_most() <= cap // 2
    blocks_a = [None] if plan_a is None else plan_a.blocks(cap if whole_a else cap // 2)
    a0, start = None, 0
    while start < len(blocks_a):  # the first A design admitted: B's tied designs are cut after it
        held, first = backend.load(0, plan_a, blocks_a[start])
        if held:
            a0 = first
            break
        start += 1
    if a0 is None:
        return best, 0, 0, 0, None
    plan_b = backend.plan(1, th.cut_b(a0, n_b))
    cap_b = max(1, cap - plan_a.designs_at_most()) if whole_a and plan_a is not None else cap // 2
    blocks_b = [None] if plan_b is None else plan_b.blocks(cap_b)
    evaluated = pairs = passes = 0
    for i in range(start, len(blocks_a)):
        if i != start and backend.load(0, plan_a, blocks_a[i])[0] == 0:
            continue
        for bb in blocks_b:
            if backend.load(1, plan_b, bb)[0] == 0:
                continue
            total = backend.pair()
            if report is not None:
                report.start(total, th.value)
            best, ev, p = stream.drive(backend.run_round, backend.parts, top, metric, report, best)
            evaluated, pairs, passes = evaluated + ev, pairs + p, passes + 1
    return best, evaluated, pairs, passes, a0


class LocalSearch:
    """The :class:`Backend` of one process (``parts`` partitions stepped in turn)."""

    def __init__(self, hs, metric, top: int, tol_pos: float, tol_rot: float, limits: Limits | None, parts: int = 1,
                 chunk_pairs: int = CHUNK_PAIRS):
        self.hs, self.metric, self.top, self.tol = hs, metric, top, (tol_pos, tol_rot)
        self.limits: Limits = limits  # type: ignore[assignment]  # set before the search when None here
        self.parts, self.chunk_pairs = parts, chunk_pairs
        self.held: list = [None, None]  # per side: (plan, block, table, state)
        self.sides: sides_mod.Sides | None = None
        self.sched: Schedule | None = None
        self._sub: tuple | None = None

    def sub_values(self):
        """The sub-design values of the sides (building every table below them, once)."""
        if self._sub is None:
            hs = self.hs
            for e in hs.topology.children[0]:
                for k in hs.topology.children[e - 1]:
                    bounds.table_state(hs, k, self.metric.name)
            self._sub = (sub_side_values(hs, self.metric.name),)
        return self._sub[0]

    def plan(self, side: int, cut):
        return plan_of(self.hs, self.metric.name, side, cut, self.limits)

    def load(self, side: int, plan, block):
        held = self.held[side]
        if held is None or held[0] is not plan or held[1] != block:
            self.held[side] = self.sides = self.sched = None  # the old block goes before the new one comes
            self.held[side] = held = (plan, block, *side_block(self.hs, self.metric.name, side, plan, block))
        return held_numbers(held[2])

    def pair(self) -> int:
        (_, _, A, stA), (_, _, B, stB) = self.held
        self.sides = sides_mod.Sides(A, B, stA, stB, bounds.value(stA, self.hs.task), bounds.value(stB, self.hs.task))
        self.sched = schedule(self.sides.vA, self.sides.vB, self.metric)
        return self.sched.total_pairs()

    def tabled(self, sub_bounds) -> None:
        """Pair the whole stage tables by a metric not built up by states (one pass)."""
        self.sides = sides_mod.search_sides(self.hs, self.metric.name, sub_bounds)
        self.sched = schedule(self.sides.vA, self.sides.vB, self.metric)

    def run_round(self, jobs):
        lim = self.limits
        return [stream.step(self.hs, self.sides, self.sched, self.metric, self.top, p, self.parts, cur, bound,
                            *self.tol, self.chunk_pairs, lim.scan_pairs, lim.batch_pairs) for p, cur, bound in jobs]


def plan_of(hs, metric: str, side: int, cut, limits: Limits):
    """The plan of side ``side`` (0: A, 1: B) under ``cut``; ``None`` for a fingertip side (its one design)."""
    e = hs.topology.children[0][side]
    if not hs.topology.children[e - 1]:
        return None
    return sides_mod.plan_side(hs, e, metric, cut, chunk_of(limits))


def chunk_of(limits: Limits) -> int:
    """Candidate sub-design pairs per chunk of a side's plan under ``limits``: a chunk keeps at most
    s (2) designs a pair, so that a block of one chunk leaves room for the other side's."""
    return max(1, min(limits.side_pairs, limits.side_designs // 8))


def side_block(hs, metric: str, side: int, plan, block):
    """``(table, state)`` of a block of side ``side`` (the fingertip's own table for a fingertip side)."""
    e = hs.topology.children[0][side]
    if plan is None:
        return hs.table(e), bounds.table_state(hs, e, metric)
    tab = sides_mod.build_side(hs, plan, *block)
    return tab, tab.state


def finalize(hs, metric: str, ids, tol_pos: float, tol_rot: float, tables=None) -> dict:
    """Candidates ``ids`` recomputed in one canonical batch: their first-split pairs, sorted, of
    side designs solved afresh (:func:`synth.sides.designs_of`; ``tables``: the two stage tables
    of a tabled search by another metric).

    The search evaluates candidates in batches whose composition depends on the partition and
    the block; the stored best K are recomputed this one way, whichever search found them (the
    solver lays every batch out alike, so this gives the materialised solve's numbers bit for bit).
    """
    ids = np.asarray(ids)
    groups = hs.table_groups(ids)
    ga, gb = groups[0][1], groups[1][1]
    if tables is None:
        sides = []
        for n, g in enumerate((ga, gb)):
            e = hs.topology.children[0][n]
            sides.append(hs.table(e) if not hs.topology.children[e - 1]
                         else sides_mod.designs_of(hs, e, metric, g))
        A, B = sides
    else:
        A, B = tables
    n_b = design_count(hs.topology, hs.fixed, hs.topology.children[0][1])
    pair = np.unique(np.asarray(ga, np.int64) * n_b + np.asarray(gb, np.int64))
    la, lb = sides_mod.Sides(A, B, None, None, np.zeros(0), np.zeros(0)).local(pair // n_b, pair % n_b)
    c = finish(hs, PairBatch(hs, A, B, la, lb).assemble(), tol_pos, tol_rot)
    pos = {int(i): r for r, i in enumerate(c["ids"].tolist())}
    rows = np.array([pos[int(i)] for i in ids.tolist()], dtype=int)
    return {k: v[rows] for k, v in c.items()}


def search_facts(res, memory_budget: int) -> dict:
    """What candidates.json says of a streamed search: the budget, what it allowed, the passes."""
    th = res.threshold
    return {"memory_budget": int(memory_budget), "side_designs_held": int(res.limits.side_designs),
            "pairs_per_step": int(res.limits.scan_pairs), "thresholds": int(res.searches),
            "passes": int(res.passes), "pairs_evaluated": int(res.pairs),
            "threshold": None if th is None or not np.isfinite(th.value) else float(th.value)}
