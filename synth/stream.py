"""Streaming top-K by first-split pairs, one pass: the pure logic of one and of many workers.

A hand too large to materialise is evaluated by first-split design pairs ``(ia, ib)`` in
increasing order of a lower bound of the ranking metric (the sub-designs' values: their sum or
their max, :attr:`synth.ranking.Metric.bound`). The pairs are partitioned by the A side: with
``parts`` partitions, partition ``p`` holds the A designs at sorted positions ``p, p + parts,
...`` (interleaved, so every partition sees the small bounds first and the work is even) and
every B design. Each partition walks the same increasing thresholds ``tau`` of the bound; after
a step it has evaluated every one of its pairs whose bound is at most ``tau`` (a step may end
inside a threshold: its cursor says how far).

The driver (:func:`drive`) keeps the merged best ``K`` and their bound (the K-th (value, id))
and hands it to every step: a partition is finished once the merged best ``K`` are all verified
and the K-th value is at most its ``tau`` (no pair left in it can beat the K-th, as its value is
at least its bound ``> tau``); within a threshold of the K-th's value, pairs whose ids all come
after the K-th's are skipped in bulk (ties are broken by id). Candidates are ordered by (status
class, metric, id), so the best ``K`` are one set whatever the partition, the block or the pass,
and the result of any of them is the single-process result exactly. ``run_round`` runs one step
of each active partition: in this process (:class:`synth.search.LocalSearch`) or on Dask workers
(:mod:`binary_hands.distributed`). :mod:`synth.search` runs passes: thresholds, blocks.

A candidate's metric is built from the sides' states (:mod:`synth.bounds`), and only the
candidates that can enter the best K are assembled and verified (:func:`best_of_batch`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from synth import bounds
from synth.pairs import PairBatch
from synth.ranking import METRICS, compute_metrics
from synth.rr import Status
from synth.tables import design_count, stage_solutions

__all__ = ["Schedule", "StepResult", "Bound", "order", "merge_top", "sub_bounds", "schedule", "step", "drive",
           "status_class", "kth", "kth_key", "side_numbers", "held_numbers", "CHUNK_PAIRS", "START"]

#: First-split pairs solved per step: 4 candidates each (2 split x 2 wrist solutions), i.e.
#: ~16,000 candidates verified and ranked per step (about a second): large enough that a Dask
#: round trip is noise, small enough that the bound stops a partition early. Pairs the bound
#: skips unsolved cost far less; a step scans on until the budget's scan limit.
CHUNK_PAIRS = 1 << 12
#: First-split pairs solved and ranked in one batch (~4 candidates each): bounds a step's memory.
BATCH_PAIRS = 1 << 14

#: Solved, but flagged: ranked after the verified candidates and before the failed ones.
USABLE = (Status.ILL_CONDITIONED, Status.IK_APPROXIMATE)


def verified(hs, c: dict, tol_pos: float, tol_rot: float):
    """Forward kinematics of candidates ``c``: residual arrays and which reach every task pose."""
    pe, re = hs.verify(c["axes"], c["angles"])
    worst_p = pe.reshape(pe.shape[0], -1).max(axis=1, initial=0.0)
    worst_r = re.reshape(re.shape[0], -1).max(axis=1, initial=0.0)
    return pe, re, (worst_p <= tol_pos) & (worst_r <= tol_rot)


def finish(hs, c: dict, tol_pos: float, tol_rot: float) -> dict:
    """Verify candidates by forward kinematics and fold the verdict into their status.

    Lives here rather than in :mod:`synth.solve` because both the materialised solve and every
    streaming step (in this process or on a Dask worker) verify the same way, and
    :mod:`synth.solve` drives the streaming search, so the shared helper sits below both.
    """
    return fold_verdict(c, *verified(hs, c, tol_pos, tol_rot))


def fold_verdict(c: dict, pe, re, ok) -> dict:
    """Store the residuals of candidates ``c`` and fail the solved ones that ``ok`` says miss the task."""
    c["residual_position"], c["residual_orientation"] = pe, re
    c["status"] = np.where((c["status"] == 0) & ~ok, Status.VERIFY_FAILED, c["status"]).astype(np.int32)
    return c


def status_class(status: np.ndarray) -> np.ndarray:
    """0 verified, 1 usable but flagged, 2 failed."""
    return np.where(status == 0, 0, np.where(np.isin(status, USABLE), 1, 2))


def order(status, values, ids, metric) -> np.ndarray:
    """Rows best first: status class, then the metric, then the id (ties are one order everywhere)."""
    return np.lexsort((np.asarray(ids), metric.sort_key(values), status_class(status)))


def merge_top(best: dict | None, new: dict | None, top: int, metric) -> dict | None:
    """The best ``top`` of two candidate dicts (each with ``status``, ``metric``, ``ids``); a
    candidate in both (a later search evaluates the earlier one's best again) counts once."""
    if new is None or new["ids"].shape[0] == 0:
        return best
    if best is not None:
        new = {k: np.concatenate([best[k], new[k]]) for k in new}
    keep = order(new["status"], new["metric"], new["ids"], metric)
    _, first = np.unique(new["ids"][keep], return_index=True)
    keep = keep[np.sort(first)][:top]
    return {k: v[keep] for k, v in new.items()}


def kth_bound(best: dict | None, top: int) -> float:
    """The K-th value when the best ``top`` are all verified, else ``inf`` (nothing can stop yet)."""
    if best is None or best["ids"].shape[0] < top or np.any(status_class(best["status"]) != 0):
        return np.inf
    return float(best["metric"][-1])


def kth_key(best: dict | None, top: int) -> tuple[float, int] | None:
    """The K-th (value, id) when the best ``top`` are all verified, else ``None``."""
    v = kth_bound(best, top)
    return None if not np.isfinite(v) else (v, int(best["ids"][-1]))  # type: ignore[index]


#: A bound on what can still enter the best K: the K-th (value, id); ``(inf, None)``: none yet.
Bound = tuple[float, int | None]
NO_BOUND: Bound = (np.inf, None)


def kth(best: dict | None, top: int) -> Bound:
    return kth_key(best, top) or NO_BOUND


def tighter(metric, a: Bound, b: Bound) -> Bound:
    """The smaller of two bounds (by value, then id)."""
    ka, kb = (_key(metric, a[0]), np.inf if a[1] is None else a[1]), (_key(metric, b[0]),
                                                                        np.inf if b[1] is None else b[1])
    return a if ka <= kb else b


@dataclass
class Schedule:
    """The sorted sub-design bounds and the thresholds every partition walks."""

    oa: np.ndarray  # A design indices, by increasing bound
    ob: np.ndarray
    sa: np.ndarray  # their bounds (inf: no value)
    sb: np.ndarray
    additive: bool
    values: np.ndarray  # increasing thresholds; the last is inf

    def rows(self, part: int, parts: int) -> np.ndarray:
        return np.arange(part, self.sa.shape[0], parts)

    def counts(self, rows: np.ndarray, tau: float) -> np.ndarray:
        """For each A row (sorted position), how many B designs pair with it at bound <= tau."""
        sa = self.sa[rows]
        lim = tau - sa if self.additive else np.where(sa <= tau, tau, -np.inf)
        return np.searchsorted(self.sb, lim, side="right")

    def total_pairs(self) -> int:
        return int(self.sa.shape[0]) * int(self.sb.shape[0])


def schedule(mA: np.ndarray, mB: np.ndarray, metric) -> Schedule:
    """The schedule from the sub-designs' bounds (a sub-design without a value bounds nothing: inf)."""
    mA, mB = (np.nan_to_num(np.asarray(m, dtype=float), nan=np.inf) for m in (mA, mB))
    oa, ob = np.argsort(mA, kind="stable"), np.argsort(mB, kind="stable")
    sa, sb = mA[oa], mB[ob]
    additive = metric.bound == "sum"
    if sa.size == 0 or sb.size == 0:
        values = np.zeros(0)
    elif additive:
        values = np.unique(np.concatenate([sa + sb[0], sa[0] + sb]))
    else:
        values = np.unique(np.concatenate([sa, sb]))
    values = np.append(values[np.isfinite(values)], np.inf)
    return Schedule(oa, ob, sa, sb, additive, values)


def sub_bounds(hs, metric_name: str) -> tuple[np.ndarray, np.ndarray]:
    """The metric of every A and B sub-design of a tabled hand, for the metrics not built up by
    states (:mod:`synth.bounds`): :func:`synth.ranking.compute_metrics` on the sub-designs alone
    (joints outside the subtree are NaN, which the monotone metrics skip)."""
    A, B = hs.top_tables()
    out = []
    for T in (A, B):
        axes = np.full((T.count, hs.J, 6), np.nan)
        angles = np.full((T.count, 3, hs.J), np.nan)
        axes[:, T.joints] = T.axes
        angles[:, :, T.joints] = T.angles
        out.append(compute_metrics(hs.topology, axes, angles, hs.task, [metric_name])[metric_name])
    return out[0], out[1]


#: Where a partition stands: (threshold index, row, column): every pair of the thresholds before
#: is evaluated, and of this threshold the rows before ``row`` (positions in the partition's
#: rows) and of row ``row`` the columns before ``column`` (B's sorted positions). A tighter bound
#: only removes pairs after it, so a cursor stays valid whatever bound the next step has.
Cursor = tuple[int, int, int]
START: Cursor = (0, 0, 0)


@dataclass
class StepResult:
    part: int
    cursor: Cursor  # where the partition's next step starts
    tau: float  # every pair of the partition with bound <= tau is evaluated
    pairs: int  # pairs evaluated in this step
    candidates: int
    best: dict | None  # this step's best `top` (merged by the driver)
    exhausted: bool


def _pairs_of(rows: np.ndarray, c_from: np.ndarray, c_to: np.ndarray, o0: int, o1: int):
    """Positions ``o0 .. o1 - 1`` of the pairs ``(rows[r], col)``, ``c_from[r] <= col < c_to[r]``,
    in row-major order: ``(A positions, B positions)``, nothing else of that order materialised."""
    add = c_to - c_from
    end = np.cumsum(add)
    start = end - add
    r0, r1 = int(np.searchsorted(end, o0, side="right")), int(np.searchsorted(start, o1, side="left"))
    rr = np.arange(r0, r1)
    lo, hi = np.maximum(start[rr], o0), np.minimum(end[rr], o1)
    n = hi - lo
    first = np.repeat(c_from[rr] + (lo - start[rr]), n)
    return np.repeat(rows[rr], n), first + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))


def _reach(sched: Schedule, rows, base: int, lo: int, want: int, room: int) -> int:
    """The last threshold index ``h >= lo - 1`` whose pairs from ``lo`` (beyond ``base``) add at
    least ``want`` but at most ``room`` (doubling over the list, then halving back)."""
    vals = sched.values

    def pairs_to(h: int) -> int:
        return int(sched.counts(rows, vals[h]).sum()) - base

    prev, h, stride = lo - 1, lo, 1
    while True:
        n = pairs_to(h)
        if n > room:
            a, b = prev, h
            while b - a > 1:
                mid = (a + b) // 2
                a, b = (mid, b) if pairs_to(mid) <= room else (a, mid)
            return a
        if n >= want or h == vals.size - 1:
            return h
        prev, h, stride = h, min(vals.size - 1, h + stride), stride * 2


def _tied_counts(hs, sides, sched: Schedule, rows, done, upto, value: float, cut_pair: int) -> np.ndarray:
    """``upto`` (the pairs of threshold ``value``, per A row) without the pairs whose pair number
    ``a * n_B + b`` (and so every candidate id) is beyond ``cut_pair``, where that skips them in
    bulk: the bound's value is this threshold's, and ties are broken by id.

    Rows are A designs sorted by value, then number; B columns likewise. A row of value below
    ``value`` meets this threshold in the B designs of value exactly ``value``: a prefix of them
    (numbers ascending) is kept. A row of value ``value`` (numbers ascending down the rows) is
    dropped whole once ``a * n_B > cut_pair``; its other pairs are cut one by one later.
    """
    n_b, _ = side_numbers(hs)
    sa = sched.sa[rows]
    lim = cut_pair - full_rows(sides.A, sched.oa[rows]) * n_b
    b_lo, b_hi = int(np.searchsorted(sched.sb, value, "left")), int(np.searchsorted(sched.sb, value, "right"))
    tied_b = full_rows(sides.B, sched.ob[b_lo:b_hi])
    out = upto.copy()
    below = sa < value
    out[below] = np.minimum(upto[below], b_lo + np.searchsorted(tied_b, lim[below], side="right"))
    gone = (sa == value) & (lim < 0)
    out[gone] = done[gone]
    return np.maximum(out, done)


def step(hs, sides, sched: Schedule, metric, top: int, part: int, parts: int, cursor: Cursor, bound: Bound,
         tol_pos: float, tol_rot: float, chunk_pairs: int = CHUNK_PAIRS, scan_pairs: int = 1 << 20,
         batch_pairs: int = BATCH_PAIRS) -> StepResult:
    """One step of partition ``part`` from ``cursor``: pairs in threshold order until ``chunk_pairs``
    of them are solved or ``scan_pairs`` are scanned (pairs the bound skips are scanned, not
    solved), evaluated, verified and cut to their best ``top``.

    ``bound``: the merged K-th (value, id); candidates worse than it are dropped here already.
    ``batch_pairs``: pairs solved at once (:data:`BATCH_PAIRS` at most, less under a small budget).
    """
    rows_all = sched.rows(part, parts)
    vals = sched.values
    lo, r0, c0 = cursor
    if lo >= vals.size or rows_all.size == 0:
        return StepResult(part, cursor, np.inf, 0, 0, None, True)
    c = side_numbers(hs)[1]
    done = sched.counts(rows_all, vals[lo - 1]) if lo > 0 else np.zeros(rows_all.size, np.int64)
    best, n_cand, scanned, solved = None, 0, 0, 0
    while lo < vals.size and solved < chunk_pairs and scanned < scan_pairs:
        room = scan_pairs - scanned
        cut = tighter(metric, bound, kth(best, top))
        upto = sched.counts(rows_all, vals[lo])
        last = cut[1]
        tied = last is not None and vals[lo] == cut[0] and not sched.additive and sides.stA is not None
        if tied and last is not None:  # a threshold of the bound's value: its ties beyond the bound's id go in bulk
            upto = _tied_counts(hs, sides, sched, rows_all, done, upto, float(vals[lo]), last // c)
        h = lo - 1
        if (r0, c0) == (0, 0) and not tied:
            h = _reach(sched, rows_all, int(done.sum()), lo, max(chunk_pairs - solved, scanned), room)
        if h >= lo:  # whole thresholds lo .. h
            upto = sched.counts(rows_all, vals[h])
            rows, cols = _pairs_of(rows_all, done, upto, 0, int((upto - done).sum()))
            lo, r0, c0, done = h + 1, 0, 0, upto
        else:  # threshold lo from the cursor on, as far as the room goes
            start = done.copy()
            start[:r0] = upto[:r0]
            if r0 < start.size:
                start[r0] = max(start[r0], c0)
            upto = np.maximum(upto, start)
            add = upto - start
            cum = np.cumsum(add)
            take = min(int(cum[-1]), room)
            rows, cols = _pairs_of(rows_all, start, upto, 0, take)
            if take == int(cum[-1]):
                lo, r0, c0, done = lo + 1, 0, 0, sched.counts(rows_all, vals[lo])
            else:
                r0 = int(np.searchsorted(cum, take, side="left"))
                c0 = int(start[r0] + take - (cum[r0] - add[r0]))
                if c0 >= upto[r0]:
                    r0, c0 = r0 + 1, 0
        scanned += rows.size
        got, n, k = _evaluate(hs, sides, sched, metric, top, rows, cols, tighter(metric, bound, kth(best, top)),
                              tol_pos, tol_rot, batch_pairs)
        best = merge_top(best, got, top, metric)
        n_cand += n
        solved += k
        if _stops(metric, tighter(metric, bound, kth(best, top))[0], _done(vals, lo)):
            break  # nothing left in this partition can beat the K-th value
    return StepResult(part, (lo, r0, c0), _done(vals, lo), scanned, n_cand, best, lo >= vals.size)


def _key(metric, v: float) -> float:
    return float(metric.sort_key(np.array([v]))[0])


def _done(vals: np.ndarray, lo: int) -> float:
    """The bound up to which a partition at threshold index ``lo`` has evaluated every pair."""
    return float(vals[lo - 1]) if lo > 0 else -np.inf


def _stops(metric, kth: float, tau: float) -> bool:
    """Whether a partition that evaluated every pair of bound up to ``tau`` is finished."""
    return bool(np.isfinite(kth)) and _key(metric, kth) <= _key(metric, tau)


def _evaluate(hs, sides, sched: Schedule, metric, top: int, rows, cols, bound: Bound, tol_pos, tol_rot,
              batch_pairs: int):
    """The best ``top`` of the pairs at sorted positions ``(rows, cols)``: ``(best, candidates
    evaluated, pairs solved)``."""
    ia, ib = sched.oa[rows], sched.ob[cols]
    del rows, cols
    pv = None
    if sides.stA is not None:
        # The joined states bound each pair better than the schedule's separable bound (for
        # size: the union of the two boxes): best pairs first, and pairs that cannot beat the
        # K-th value so far are never solved.
        pv = metric.sort_key(bounds.pair_value(sides.stA, ia, sides.stB, ib, hs.task))
        if np.isfinite(bound[0]):  # most scanned pairs fail the bound: dropped before the sort
            near = np.flatnonzero(pv <= _key(metric, bound[0]))
            ia, ib, pv = ia[near], ib[near], pv[near]
        by = np.lexsort((ib, ia, pv))
        ia, ib, pv = ia[by], ib[by], pv[by]
        # Rows are in enumeration order within a side, so pairs of one bound are in id order.
    # In batches of at most batch_pairs: memory stays bounded, and each batch is cut by the best
    # K so far (this step's and the merged ones).
    best, n, solved, s = None, 0, 0, 0
    while s < ia.size:
        cut = tighter(metric, bound, kth(best, top))
        e = min(ia.size, s + batch_pairs)
        if pv is not None and np.isfinite(cut[0]):
            e = min(e, _within(hs, sides, ia, ib, pv, _key(metric, cut[0]), cut[1]))
            if e <= s:
                break  # every pair left is worse than the K-th (value, id)
        batch = PairBatch(hs, sides.A, sides.B, ia[s:e], ib[s:e])
        best = merge_top(best, best_of_batch(hs, sides, batch, metric, top, cut[0], tol_pos, tol_rot), top, metric)
        n += batch.count
        solved += e - s
        s = e
    return best, n, solved


def _within(hs, sides, ia, ib, pv, value: float, last_id: int | None) -> int:
    """How many of the pairs ``(ia, ib)`` (sorted by bound ``pv``, then in id order) can hold a
    candidate up to (``value``, ``last_id``): those of smaller bound, and of equal bound those
    whose first candidate's id is at most ``last_id`` (ties are broken by id)."""
    e = int(np.searchsorted(pv, value, side="left"))
    f = int(np.searchsorted(pv, value, side="right"))
    if last_id is None or f == e:
        return f
    n_b, c = side_numbers(hs)
    pair = full_rows(sides.A, ia[e:f]) * n_b + full_rows(sides.B, ib[e:f])
    return e + int(np.searchsorted(pair, last_id // c, side="right"))


def full_rows(tab, rows) -> np.ndarray:
    """The full enumeration numbers of a side's rows (a stage table's rows are their own)."""
    index = getattr(tab, "index", None)
    return np.asarray(rows, np.int64) if index is None else index[rows]


def _values(hs, sides, batch, metric):
    """The ranking metric of every candidate of ``batch`` (and the assembled candidates, where
    the metric needed them)."""
    if sides.stA is not None:
        return bounds.value(bounds.candidate_state(batch, sides.stA, sides.stB), hs.task), None
    c = batch.assemble()
    return compute_metrics(hs.topology, c["axes"], c["angles"], hs.task, [metric.name])[metric.name], c


def best_of_batch(hs, sides, batch, metric, top: int, bound: float, tol_pos: float, tol_rot: float) -> dict | None:
    """The best ``top`` candidates of a :class:`synth.pairs.PairBatch`, verified, in the order
    of :func:`order` (``bound``: the merged K-th value; anything strictly worse is dropped).

    Only what can enter the best ``top`` is assembled and verified by forward kinematics: the
    solved candidates in metric order until ``top`` of them pass (verification can only move a
    candidate down, to the failed class), then the chosen rows once more through :func:`finish`.
    """
    vals, full = _values(hs, sides, batch, metric)
    key = metric.sort_key(vals)
    cls = status_class(batch.status)
    keep = np.arange(batch.count)
    if np.isfinite(bound):
        keep = keep[key <= metric.sort_key(np.array([bound]))[0]]
    if keep.size == 0:
        return None

    def rows_of(k):
        return {n: v[k] for n, v in full.items()} if full is not None else batch.assemble(k)

    ranked = keep[np.lexsort((batch.ids[keep], key[keep], cls[keep]))]
    solved = ranked[cls[ranked] == 0]
    passed: list[np.ndarray] = []
    failed: list[np.ndarray] = []
    n_pass = pos = 0
    while n_pass < top and pos < solved.size:
        chunk = solved[pos:pos + max(2 * (top - n_pass), 256)]
        ok = verified(hs, rows_of(chunk), tol_pos, tol_rot)[2]
        passed.append(chunk[ok])
        failed.append(chunk[~ok])
        n_pass += int(ok.sum())
        pos += chunk.size
    if n_pass >= top:
        sel = np.concatenate(passed)[:top]
    else:  # every solved candidate is verified: the failures rank with the failed class
        cls = cls.copy()
        if failed:
            cls[np.concatenate(failed)] = 2
        sel = keep[np.lexsort((batch.ids[keep], key[keep], cls[keep]))][:top]
    c = finish(hs, rows_of(sel), tol_pos, tol_rot)
    c["metric"] = vals[sel]
    return c


RoundRunner = Callable[[list[tuple[int, Cursor, Bound]]], list[StepResult]]


def drive(run_round: RoundRunner, parts: int, top: int, metric, progress=None,
          best: dict | None = None) -> tuple[dict | None, int, int]:
    """Run partitions to the end: ``(best, candidates evaluated, pairs evaluated)``.

    ``run_round([(part, cursor, bound), ...])`` runs one step of each listed partition.
    ``progress(pairs, kth)`` is told after every round. ``best``: candidates found before (an
    earlier pass), merged in and bounding from the start.
    """
    cur: dict[int, Cursor] = {p: START for p in range(parts)}
    active = set(range(parts))
    evaluated = pairs = 0
    while active:
        bound = kth(best, top)
        for r in run_round([(p, cur[p], bound) for p in sorted(active)]):
            best = merge_top(best, r.best, top, metric)
            cur[r.part] = r.cursor
            evaluated += r.candidates
            pairs += r.pairs
            if r.exhausted:
                active.discard(r.part)
            if r.part in active and _stops(metric, kth_bound(best, top), r.tau):
                active.discard(r.part)
        if progress is not None:
            progress(pairs, kth_bound(best, top))
    return best, evaluated, pairs


def held_numbers(tab) -> tuple[int, int]:
    """``(designs, first design's number)`` of a held block (a fingertip's table: its one design)."""
    index = getattr(tab, "index", None)
    return tab.count, (int(index[0]) if tab.count and index is not None else 0)


def side_numbers(hs) -> tuple[int, int]:
    """``(n_b, c)``: designs of side B's enumeration, candidates per first-split pair."""
    kids = hs.topology.children[0]
    ja, jb = (hs.topology.edge_joint_indices(k)[0] for k in kids)
    return design_count(hs.topology, hs.fixed, kids[1]), stage_solutions(hs.fixed, ja, jb) * \
        stage_solutions(hs.fixed, 0, 1)


def metric_of(name: str):
    return METRICS[name]
