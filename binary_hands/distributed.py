"""Streaming top-K of one large hand across Dask workers (``binary-hands solve --top K --scheduler|--workers``).

The search is :func:`synth.search.search` (pure, also run in one process); this module is its
:class:`synth.search.Backend` on a Dask client. Every worker builds the task's sub-design tables
and keeps them (:func:`_state`); then, for each block pair of a search:

1. a side's plan (:func:`synth.sides.plan_side`) is counted in ranges by every worker and
   broadcast to all of them;
2. worker ``p`` solves the ``p``-th share of each side's block (:func:`synth.sides.side_part`);
   the shares travel between workers (Dask moves them) and every worker joins the whole block
   (:func:`synth.sides.join_side`) and the pair's schedule;
3. rounds: one step of every partition with the merged K-th (value, id) the client broadcasts,
   until the bound stops them all;
4. a worker recomputes the best K in one canonical batch (:func:`synth.search.finalize`).

The result is the single-process result exactly (:mod:`synth.stream`: ties are broken by id, the
recomputation is the same).

Liveness. No task is tied to one worker: a partition's steps prefer its worker, and run on any
other when that one is gone (Dask reschedules a lost worker's tasks; a worker that holds no
block, a replacement, rebuilds it from the plan, :func:`_held`). Every wait for the workers ends
within ``stall_s`` seconds (``--stall-timeout``, default :data:`STALL_TIMEOUT_S`): after that the
solve stops with one :class:`ComputeError` line (exit status 3), as it does when a task's worker
died :data:`ALLOWED_FAILURES` + 1 times (Dask's ``KilledWorker``). The budget per worker is the
smaller of ``--memory-budget`` and :data:`WORKER_MEMORY_SHARE` of the worker's memory limit (below
Dask's pause at 80 %); a hand that cannot fit is refused before anything is built (exit 2). The
connection is :func:`binary_hands.sweep.connect` (an unreachable scheduler is one
:class:`InputError` line within 5 s). Nothing is written until the solve is complete:
``solve_to_directory`` stages the run directory, so an interruption leaves nothing partial.
"""

from __future__ import annotations

import itertools
import time

from hands_kernel.errors import ComputeError, InputError
from synth.budget import Limits

__all__ = ["DaskStream", "MIN_STAGES", "STALL_TIMEOUT_S", "WORKER_MEMORY_SHARE"]

#: Splitting stages from which a distributed solve is offered: below s = 5 the hand is
#: materialised in one process in about a second.
MIN_STAGES = 5
#: Longest wait for the workers' answer to one round of tasks (a step of every partition, the
#: shares of a block, a plan's counts), in seconds. A task is sized to take seconds (synth.budget
#: bounds what one holds, synth.stream what one step scans and solves); a wait this long means
#: lost, paused or stuck workers.
STALL_TIMEOUT_S = 300.0
#: Share of a worker's Dask memory limit the search may use: below the 80 % at which Dask pauses
#: a worker (a paused worker takes no task: the solve would stall).
WORKER_MEMORY_SHARE = 0.7
#: Times a task may lose its worker before Dask gives up on it (its ``allowed-failures``).
ALLOWED_FAILURES = 3

_STATE: dict = {}


def _state(task_json: dict, chain: str):
    """This worker's synthesis of the task (one task at a time: a new solve starts afresh)."""
    from synth.hand import HandSynthesis
    from synth.task import task_from_dict

    task = task_from_dict(task_json, "<distributed task>")
    key = (task.content_hash, chain)
    if _STATE.get("key") != key:
        _STATE.clear()
        _STATE.update(key=key, hs=HandSynthesis(task, chain=chain), held=[None, None], pair=None)
    return _STATE["hs"]


def _facts_task(task_json: dict, chain: str) -> dict:
    """What a worker has before the tables are built: its memory now, its Dask limit, the tables' size."""
    from synth import budget

    _STATE.clear()  # a new solve builds fresh tables (stage counts start at zero)
    hs = _state(task_json, chain)
    limit = None
    try:
        from distributed import get_worker

        limit = get_worker().memory_manager.memory_limit or None
    except (ImportError, ValueError, AttributeError):
        pass
    return {"rss": budget.current_rss(), "tables": budget.tables_bytes(hs), "limit": limit}


def _tables_task(task_json: dict, chain: str, metric: str, memory_budget: int):
    """Build the sub-design tables; their values (the thresholds) and this worker's limits."""
    from synth import bounds, budget, search

    hs = _state(task_json, chain)
    for e in hs.topology.children[0]:
        for k in hs.topology.children[e - 1]:
            bounds.table_state(hs, k, metric)
    return search.sub_side_values(hs, metric), budget.limits(memory_budget, copies=2)


def _plan_task(task_json: dict, chain: str, metric: str, side: int, cut, limits):
    from synth import search, sides

    hs = _state(task_json, chain)
    e = hs.topology.children[0][side]
    if not hs.topology.children[e - 1]:
        return None
    return sides.plan_side(hs, e, metric, cut, search.chunk_of(limits), counted=False)


def _count_task(task_json: dict, chain: str, plan, c0: int, c1: int):
    from synth import sides

    return sides.count_chunks(_state(task_json, chain), plan, c0, c1)


def _part_task(task_json: dict, chain: str, plan, c0: int, c1: int):
    from synth import sides

    return sides.side_part(_state(task_json, chain), plan, c0, c1)


def _hold_task(task_json: dict, chain: str, metric: str, side: int, key, plan, block, *parts):
    """Hold a block of a side (joined from every worker's share): ``(designs, first number)``."""
    from synth import bounds, sides, stream

    hs = _state(task_json, chain)
    _STATE["held"][side] = _STATE["pair"] = None  # the old block goes before the new one comes
    e = hs.topology.children[0][side]
    if plan is None:
        tab, st = hs.table(e), bounds.table_state(hs, e, metric)
    else:
        tab = sides.join_side(hs, e, metric, list(parts))
        st = tab.state
    _STATE["held"][side] = (key, tab, st)
    return stream.held_numbers(tab)


def _held(hs, metric: str, held_spec):
    """The held blocks and their schedule, rebuilt here from the plans where this worker holds
    other ones (a worker that replaced a lost one, or that missed a hold)."""
    from synth import bounds, search, sides, stream

    for side, (key, plan, block) in enumerate(held_spec):
        h = _STATE["held"][side]
        if h is None or h[0] != key:
            _STATE["held"][side] = _STATE["pair"] = None
            _STATE["held"][side] = (key, *search.side_block(hs, metric, side, plan, block))
    keys = tuple(k for k, _, _ in held_spec)
    if _STATE["pair"] is None or _STATE["pair"][0] != keys:
        (_, A, stA), (_, B, stB) = _STATE["held"]
        sd = sides.Sides(A, B, stA, stB, bounds.value(stA, hs.task), bounds.value(stB, hs.task))
        _STATE["pair"] = (keys, sd, stream.schedule(sd.vA, sd.vB, stream.metric_of(metric)))
    return _STATE["pair"][1], _STATE["pair"][2]


def _pair_task(task_json: dict, chain: str, metric: str, held_spec):
    hs = _state(task_json, chain)
    return _held(hs, metric, held_spec)[1].total_pairs()


def _step_task(task_json: dict, chain: str, metric: str, held_spec, top: int, part: int, parts: int, cursor,
               bound, tol_pos: float, tol_rot: float, limits):
    from synth import stream

    hs = _state(task_json, chain)
    sd, sched = _held(hs, metric, held_spec)
    # A round of all partitions together takes the single process's step size: more partitions
    # split a step's work instead of each doing a whole step before the bound is known.
    return stream.step(hs, sd, sched, stream.metric_of(metric), top, part, parts, cursor, bound, tol_pos, tol_rot,
                       max(1, stream.CHUNK_PAIRS // parts), limits.scan_pairs, limits.batch_pairs)


def _finalize_task(task_json: dict, chain: str, metric: str, ids, tol_pos: float, tol_rot: float):
    from synth import search

    return search.finalize(_state(task_json, chain), metric, ids, tol_pos, tol_rot)


def _stages_task(task_json: dict, chain: str):
    return _state(task_json, chain).stages


class DaskStream:
    """The ``stream`` of :func:`synth.solve.solve_task` on a Dask client (one partition per worker).

    ``stall_s``: the longest wait for one round of the workers' tasks (see the module docstring);
    ``limits``: the search's :class:`synth.budget.Limits` instead of the budget's (tests force
    passes with small ones).
    """

    def __init__(self, client, task_json: dict, chain: str = "shortest", stall_s: float = STALL_TIMEOUT_S,
                 limits: Limits | None = None):
        if not stall_s > 0:
            raise InputError(f"--stall-timeout {stall_s!r}: must be a positive number of seconds")
        self.client, self.task_json, self.chain, self.stall_s = client, task_json, chain, float(stall_s)
        self.limits = limits

    def __call__(self, hs, metric, top: int, tol_pos: float, tol_rot: float, progress: bool, memory_budget: int):
        from synth import bounds, search, sides, stream
        from synth.progress import BoundProgress
        from synth.search import search_facts

        if metric.name not in bounds.INCREMENTAL:
            raise InputError(f"--rank-by {metric.name}: a distributed solve ranks by "
                             f"{', '.join(bounds.INCREMENTAL)} (their values build up stage by stage)")
        run = _DaskSearch(self, metric, top, tol_pos, tol_rot)
        budget_per_worker = run.prepare(memory_budget)
        n_b, c = stream.side_numbers(hs)
        with BoundProgress(progress) as report:
            res = search.search(run, top, metric, n_b, c, report, whole=sides.tabled(hs))
        per_worker = run.on_each(_stages_task, "collecting the stage counts")
        hs.stages[:] = _merge_stages(per_worker, set(hs.topology.children[0]))
        final = run.one(_finalize_task, metric.name, res.best["ids"], tol_pos, tol_rot, what="recomputing the best K")
        return final, res.evaluated, dict(search_facts(res, budget_per_worker), workers=run.parts)


class _DaskSearch:
    """The :class:`synth.search.Backend` of a Dask client."""

    def __init__(self, owner: DaskStream, metric, top: int, tol_pos: float, tol_rot: float):
        self.client, self.tj, self.chain, self.stall_s = owner.client, owner.task_json, owner.chain, owner.stall_s
        self.forced = owner.limits
        self.metric, self.top, self.tol = metric, top, (tol_pos, tol_rot)
        self.workers: list[str] = []
        self.parts = 0
        self.limits: Limits = Limits(1, 1)  # set by prepare()
        self._sub = None
        self._keys = itertools.count()
        self.held: list = [None, None]  # per side: (key, plan future, block, numbers)

    # -- waiting, with a bound ------------------------------------------------------------
    def _submit(self, fn, *args, worker: str | None = None):
        where = {"workers": [worker], "allow_other_workers": True} if worker else {}
        return self.client.submit(fn, self.tj, self.chain, *args, pure=False, **where)

    def _gather(self, futures, what: str):
        """The futures' results, all within ``stall_s`` seconds from now (a task's own error is raised as it is)."""
        from distributed.scheduler import KilledWorker

        deadline = time.monotonic() + self.stall_s
        out = []
        try:
            for f in futures:
                out.append(f.result(timeout=max(0.0, deadline - time.monotonic())))
        except TimeoutError:
            alive = len(self.client.scheduler_info().get("workers", {}))
            raise ComputeError(f"distributed solve: no answer from the Dask workers for {self.stall_s:g} s while "
                               f"{what} ({alive} worker(s) connected); stopped (--stall-timeout)") from None
        except KilledWorker:
            raise ComputeError(f"distributed solve: Dask lost the worker running a task {ALLOWED_FAILURES + 1} "
                               f"times while {what} (out of memory? see the workers' memory limit and "
                               f"--memory-budget)") from None
        finally:
            if len(out) < len(futures):
                self.client.cancel(futures)
        return out

    def on_each(self, fn, what: str, *args):
        return self._gather([self._submit(fn, *args, worker=w) for w in self.workers], what)

    def one(self, fn, *args, what: str):
        return self._gather([self._submit(fn, *args, worker=self.workers[0])], what)[0]

    # -- set-up ----------------------------------------------------------------------------
    def prepare(self, memory_budget: int) -> int:
        """Workers, their budget (refused before anything is built when too small), their tables."""
        from synth import budget

        try:
            self.client.wait_for_workers(1, timeout=self.stall_s)
        except TimeoutError:
            raise ComputeError(f"distributed solve: no Dask worker joined the scheduler within {self.stall_s:g} s; "
                               f"stopped (--stall-timeout)") from None
        self.workers = sorted(self.client.scheduler_info()["workers"])
        self.parts = len(self.workers)
        facts = self.on_each(_facts_task, "checking the workers' memory")
        limits = [f["limit"] for f in facts if f["limit"]]
        per_worker = min([memory_budget] + [int(WORKER_MEMORY_SHARE * lim) for lim in limits])
        need = max(f["rss"] + f["tables"] for f in facts) + budget.RESERVE
        if per_worker < memory_budget and need + budget.MIN_ROOM > per_worker:
            raise InputError(f"the Dask workers' memory limit ({budget.format_size(min(limits))}) leaves "
                             f"{budget.format_size(per_worker)} per worker for the search ({WORKER_MEMORY_SHARE:.0%}, "
                             f"below Dask's pause); this hand needs at least "
                             f"{budget.format_size(need + budget.MIN_ROOM)}: start the workers with a larger "
                             f"--memory-limit")
        budget.check_room(per_worker, need, "a worker with the sub-design tables")
        prepared = self.on_each(_tables_task, "building the sub-design tables", self.metric.name, per_worker)
        self._sub = prepared[0][0]
        lims = [lim for _, lim in prepared]
        self.limits = self.forced or budget.Limits(*(min(getattr(lim, f) for lim in lims)
                                                     for f in ("side_designs", "scan_pairs", "batch_pairs",
                                                               "side_pairs")))
        return per_worker

    # -- the Backend ------------------------------------------------------------------------
    def sub_values(self):
        return self._sub

    def plan(self, side: int, cut):
        plan = self.one(_plan_task, self.metric.name, side, cut, self.limits, what="planning a side")
        if plan is None:
            return None
        n = plan.chunks
        ranges = [((n * k) // self.parts, (n * (k + 1)) // self.parts) for k in range(self.parts)]
        counts = self._gather([self._submit(_count_task, plan, a, b, worker=w)
                               for (a, b), w in zip(ranges, self.workers)], "counting a side's pairs")
        import numpy as np

        plan.counts = np.concatenate([np.zeros(0, np.int64), *counts])
        return plan

    def load(self, side: int, plan, block):
        h = self.held[side]
        if h is not None and h[4] is plan and h[2] == block:
            return h[3]
        self.held[side] = None
        key = next(self._keys)
        plan_f = self.client.scatter(plan, broadcast=True, hash=False) if plan is not None else None
        parts = []
        if plan is not None:
            parts = [self._submit(_part_task, plan_f, a, b, worker=w)
                     for (a, b), w in zip(plan.split(*block, self.parts), self.workers)]
        numbers = self.on_each(_hold_task, "solving a block of a side", self.metric.name, side, key, plan_f, block,
                               *parts)[0]
        del parts  # the shares are joined on every worker: let them go
        self.held[side] = (key, plan_f, block, numbers, plan)
        return numbers

    def _spec(self):
        return tuple((key, plan_f, block) for key, plan_f, block, _, _ in self.held)

    def pair(self) -> int:
        return self.on_each(_pair_task, "scheduling a block pair", self.metric.name, self._spec())[0]

    def run_round(self, jobs):
        spec = self._spec()
        fs = [self._submit(_step_task, self.metric.name, spec, self.top, p, self.parts, cur, bound, *self.tol,
                           self.limits, worker=self.workers[p % len(self.workers)]) for p, cur, bound in jobs]
        return self._gather(fs, "stepping the search")


def _merge_stages(per_worker, side_edges: set[int]):
    """The stages as the workers solved them: the sub-design tables below the sides are every
    worker's full copy (one is reported); the sides' stages, the first split and the wrist were
    shared out, so their problems add up. The wrist and the first split are both at edge 1:
    keyed by (edge, depth)."""
    out = {(st.edge, st.depth): st for st in per_worker[0]}
    for stages in per_worker[1:]:
        for st in stages:
            key = (st.edge, st.depth)
            if st.edge != 1 and st.edge not in side_edges:
                continue
            if key not in out:
                out[key] = st
                continue
            out[key].add(st)
    return list(out.values())
