"""Streaming top-K by first-split pairs, partitioned: the pure logic of one and of many workers.

A hand too large to materialise is evaluated by first-split design pairs ``(ia, ib)`` in
increasing order of a lower bound of the ranking metric (the sub-designs' values: their sum or
their max, :attr:`synth.ranking.Metric.bound`). The pairs are partitioned by the A side: with
``parts`` partitions, partition ``p`` holds the A designs at sorted positions ``p, p + parts,
...`` (interleaved, so every partition sees the small bounds first and the work is even) and
every B design. Each partition walks the same increasing thresholds ``tau`` of the bound; after
a step it has evaluated every one of its pairs whose bound is at most ``tau``.

The driver (:func:`drive`) keeps the merged best ``K`` and their bound (the K-th value) and hands
it to every step: a partition is finished once the merged best ``K`` are all verified and the
K-th value is at most its ``tau`` (no pair left in it can beat the K-th, as its value is at least
its bound ``> tau``). Candidates are ordered by (status class, metric, id): the id breaks ties,
so the best ``K`` are one set whatever the partition, and the result of any number of partitions
is the single-process result exactly. ``run_round`` runs one step of each active partition: in
this process (:func:`local_round`) or on Dask workers (:mod:`binary_hands.distributed`).

Sides: the two tables the pairs come from are :mod:`synth.sides`' (by reference to their
sub-design tables, filtered by a threshold for ``s >= 6``, :func:`threshold_search`); a
candidate's metric is built from the sides' states (:mod:`synth.bounds`), and only the
candidates that can enter the best K are assembled and verified (:func:`best_of_batch`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hands_kernel.errors import SynthesisError
from synth import bounds
from synth import sides as sides_mod
from synth.pairs import PairBatch
from synth.ranking import METRICS, compute_metrics
from synth.rr import Status
from synth.tables import design_count

__all__ = ["Schedule", "StepResult", "order", "merge_top", "sub_bounds", "schedule", "step", "drive",
           "local_round", "finalize", "status_class", "CHUNK_PAIRS"]

#: First-split pairs per step: 4 candidates each (2 split x 2 wrist solutions), i.e. ~16,000
#: candidates verified and ranked per step (about a second): large enough that a Dask round trip
#: is noise, small enough that the bound stops a partition early.
CHUNK_PAIRS = 1 << 12
#: First-split pairs solved and ranked in one batch (~4 candidates each): bounds a step's memory.
BATCH_PAIRS = 1 << 14
#: Sub-design pairs of each side the first threshold of a filtered search admits (s >= 6).
FIRST_PAIRS = 1 << 14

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
    """The best ``top`` of two candidate dicts (each with ``status``, ``metric``, ``ids``)."""
    if new is None or new["ids"].shape[0] == 0:
        return best
    if best is not None:
        new = {k: np.concatenate([best[k], new[k]]) for k in new}
    keep = order(new["status"], new["metric"], new["ids"], metric)[:top]
    return {k: v[keep] for k, v in new.items()}


def kth_bound(best: dict | None, top: int) -> float:
    """The K-th value when the best ``top`` are all verified, else ``inf`` (nothing can stop yet)."""
    if best is None or best["ids"].shape[0] < top or np.any(status_class(best["status"]) != 0):
        return np.inf
    return float(best["metric"][-1])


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
    values = np.unique(np.concatenate([sa, sb]) if not additive else np.concatenate([sa + sb[0], sa[0] + sb]))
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


@dataclass
class StepResult:
    part: int
    lo: int  # next threshold index
    tau: float  # every pair of the partition with bound <= tau is evaluated
    pairs: int  # pairs evaluated in this step
    candidates: int
    best: dict | None  # this step's best `top` (merged by the driver)
    exhausted: bool


def step(hs, sides, sched: Schedule, metric, top: int, part: int, parts: int, lo: int, bound: float,
         tol_pos: float, tol_rot: float, chunk_pairs: int = CHUNK_PAIRS) -> StepResult:
    """One step of partition ``part``: the next thresholds adding at least ``chunk_pairs`` pairs
    (doubling over the threshold list), evaluated, verified and cut to their best ``top``.

    ``bound``: the merged K-th value; candidates worse than it are dropped here already.
    """
    rows_all = sched.rows(part, parts)
    vals = sched.values
    if lo >= vals.size or rows_all.size == 0:
        return StepResult(part, lo, np.inf, 0, 0, None, True)
    done = sched.counts(rows_all, vals[lo - 1]) if lo > 0 else np.zeros(rows_all.size, np.int64)
    base = int(done.sum())
    hi = lo
    stride = 1
    while hi < vals.size - 1 and int(sched.counts(rows_all, vals[hi]).sum()) - base < chunk_pairs:
        hi = min(vals.size - 1, hi + stride)
        stride *= 2
    tau = float(vals[hi])
    c_new = sched.counts(rows_all, tau)
    add = c_new - done
    rows = np.repeat(rows_all, add)
    cols = np.repeat(done, add) + (np.arange(rows.size) - np.repeat(np.cumsum(add) - add, add))
    best, n = None, 0
    ia, ib = sched.oa[rows], sched.ob[cols]
    pv = None
    if sides.stA is not None:
        # The joined states bound each pair better than the schedule's separable bound (for
        # size: the union of the two boxes): best pairs first, and pairs that cannot beat the
        # K-th value so far are never solved.
        pv = metric.sort_key(bounds.pair_value(sides.stA, ia, sides.stB, ib, hs.task))
        by = np.lexsort((ib, ia, pv))
        ia, ib, pv = ia[by], ib[by], pv[by]
    # In batches of at most BATCH_PAIRS (one threshold may admit millions of pairs): memory stays
    # bounded, and each batch is cut by the best K so far (this step's and the merged ones).
    s = 0
    while s < ia.size:
        cut = min(bound, kth_bound(best, top), key=lambda v: metric.sort_key(np.array([v]))[0])
        e = min(ia.size, s + BATCH_PAIRS)
        if pv is not None and np.isfinite(cut):
            e = min(e, int(np.searchsorted(pv, metric.sort_key(np.array([cut]))[0], side="right")))
            if e <= s:
                break  # every pair left is worse than the K-th value
        batch = PairBatch(hs, sides.A, sides.B, ia[s:e], ib[s:e])
        best = merge_top(best, best_of_batch(hs, sides, batch, metric, top, cut, tol_pos, tol_rot), top, metric)
        n += batch.count
        s = e
    return StepResult(part, hi + 1, tau, int(rows.size), n, best, hi + 1 >= vals.size)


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


RoundRunner = Callable[[list[tuple[int, int, float]]], list[StepResult]]


def drive(run_round: RoundRunner, parts: int, top: int, metric, progress=None) -> tuple[dict, int, int]:
    """Run partitions to the end: ``(best, candidates evaluated, pairs evaluated)``.

    ``run_round([(part, lo, bound), ...])`` runs one step of each listed partition.
    ``progress(pairs, tau, kth)`` is told after every round.
    """
    best = None
    lo = {p: 0 for p in range(parts)}
    active = set(range(parts))
    evaluated = pairs = 0
    while active:
        kth = kth_bound(best, top)
        for r in run_round([(p, lo[p], kth) for p in sorted(active)]):
            best = merge_top(best, r.best, top, metric)
            lo[r.part] = r.lo
            evaluated += r.candidates
            pairs += r.pairs
            if r.exhausted:
                active.discard(r.part)
            r_tau = r.tau
            kth = kth_bound(best, top)
            if r.part in active and metric.sort_key(np.array([kth]))[0] <= metric.sort_key(np.array([r_tau]))[0] \
                    and np.isfinite(kth):
                active.discard(r.part)
        if progress is not None:
            progress(pairs, kth)
    if best is None:  # every partition ran without a candidate: a hand with no first-split pair
        raise SynthesisError("streaming top-K: no first-split design pair to evaluate")
    return best, evaluated, pairs


def local_round(hs, sides, sched: Schedule, metric, top: int, parts: int, tol_pos, tol_rot,
                chunk_pairs: int = CHUNK_PAIRS) -> RoundRunner:
    """A round runner stepping every partition in this process."""
    def run(jobs):
        return [step(hs, sides, sched, metric, top, p, parts, lo, bound, tol_pos, tol_rot, chunk_pairs)
                for p, lo, bound in jobs]
    return run


def finalize(hs, sides, ids, tol_pos: float, tol_rot: float) -> dict:
    """Candidates ``ids`` recomputed in one canonical batch: their first-split pairs, sorted.

    The search evaluates candidates in batches whose composition depends on the partition; the
    stored best K are recomputed this one way, whichever search found them (the solver lays
    every batch out alike, so this gives the materialised solve's numbers bit for bit).
    """
    ids = np.asarray(ids)
    groups = hs.table_groups(ids)
    ia, ib = groups[0][1], groups[1][1]
    nB = design_count(hs.topology, hs.fixed, hs.topology.children[0][1])
    pair = np.unique(ia * nB + ib)
    la, lb = sides.local(pair // nB, pair % nB)
    c = finish(hs, PairBatch(hs, sides.A, sides.B, la, lb).assemble(), tol_pos, tol_rot)
    pos = {int(i): r for r, i in enumerate(c["ids"].tolist())}
    rows = np.array([pos[int(i)] for i in ids.tolist()], dtype=int)
    return {k: v[rows] for k, v in c.items()}


def sub_side_values(hs, metric: str) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """The values of the sub-designs of each side a filtered search pairs (``None``: the sides
    are tabled, the search needs no threshold)."""
    if sides_mod.tabled(hs):
        return None
    out = []
    for e in hs.topology.children[0]:
        out.append(tuple(bounds.value(bounds.table_state(hs, k, metric), hs.task) for k in hs.topology.children[e - 1]))
    return out  # type: ignore[return-value]


def threshold_for(sub_values, pairs: int) -> float:
    """The smallest bound admitting at least ``pairs`` sub-design pairs on each side (all of
    them where there are fewer)."""
    taus = []
    for vA, vB in sub_values:
        vA, vB = np.sort(vA[np.isfinite(vA)]), np.sort(vB[np.isfinite(vB)])
        vals = np.unique(np.concatenate([vA, vB]))
        count = np.searchsorted(vA, vals, side="right") * np.searchsorted(vB, vals, side="right")
        taus.append(float(vals[min(int(np.searchsorted(count, pairs)), vals.size - 1)]))
    return max(taus)


def threshold_search(sub_values, top: int, search_at) -> tuple[dict, float, int]:
    """Run ``search_at(tau) -> (best, evaluated)`` at increasing thresholds until one proves its
    best ``top``: their K-th value is at most the threshold, so no candidate outside the filtered
    sides (each worse than the threshold) can enter. Returns ``(best, tau, evaluated)``.

    After a search that proves nothing the next threshold is the K-th value it found (the next
    search finds the same K within it, and proves them) or, with fewer than K verified, the
    threshold of 4 times as many pairs.
    """
    if sub_values is None:
        best, evaluated = search_at(np.inf)
        return best, np.inf, evaluated
    pairs = FIRST_PAIRS
    tau = threshold_for(sub_values, pairs)
    total = 0
    while True:
        best, evaluated = search_at(tau)
        total += evaluated
        kth = kth_bound(best, top)
        if kth <= tau:
            return best, tau, total
        if np.isfinite(kth):
            tau = kth
            continue
        pairs *= 4
        nxt = threshold_for(sub_values, pairs)
        if nxt <= tau:
            raise SynthesisError(f"streaming top-K: fewer than {top} verified candidates among all the sub-designs "
                                 f"of value up to {tau:.6g}; ask for a smaller --top")
        tau = nxt


def metric_of(name: str):
    return METRICS[name]
