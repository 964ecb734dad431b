"""Streaming top-K of one large hand across Dask workers (``binary-hands solve --top K --scheduler|--workers``).

The search is :mod:`synth.stream`'s (pure, also run in one process); this module ships its
steps to workers, one partition pinned to each, so that a worker keeps the task's tables and
sides (:func:`_state`) from one call to the next:

1. every worker builds the sub-design tables (``s = 5``: the stages below the sides; cheap,
   built alike everywhere) and returns their values (worker 0's: the thresholds);
2. for each threshold (one for ``s <= 5``): worker ``p`` solves the ``p``-th block of each
   side's sub-design pairs (:func:`synth.sides.filtered_side`); the blocks travel between
   workers (Dask moves them, a few MB) and every worker joins the whole sides
   (:func:`synth.sides.join_side`) and their schedule;
3. rounds: one step of every active partition with the merged K-th value (the bound) the
   client broadcasts, until the bound stops them all;
4. worker 0 recomputes the best K in one canonical batch (:func:`synth.stream.finalize`).

The result is the single-process result exactly (:mod:`synth.stream`: ties are broken by
id, the recomputation is the same). The connection is :func:`binary_hands.sweep.connect` (an
unreachable scheduler is one :class:`InputError` line within 5 s). Nothing is written until the
solve is complete: ``solve_to_directory`` stages the run directory, so an interruption leaves
nothing partial.
"""

from __future__ import annotations

from hands_kernel.errors import InputError

__all__ = ["DaskStream", "MIN_STAGES"]

#: Splitting stages from which a distributed solve is offered: below s = 5 the hand is
#: materialised in one process in about a second.
MIN_STAGES = 5

_STATE: dict = {}


def _state(task_json: dict, chain: str):
    """This worker's synthesis of the task (one task at a time: a new solve starts afresh)."""
    from synth.hand import HandSynthesis
    from synth.task import task_from_dict

    task = task_from_dict(task_json, "<distributed task>")
    key = (task.content_hash, chain)
    if _STATE.get("key") != key:
        _STATE.clear()
        _STATE.update(key=key, hs=HandSynthesis(task, chain=chain))
    return _STATE["hs"]


def _prepare_task(task_json: dict, chain: str, metric: str):
    from synth import stream

    _STATE.clear()  # a new solve builds fresh tables (stage counts start at zero)
    return stream.sub_side_values(_state(task_json, chain), metric)


def _side_block_task(task_json: dict, chain: str, metric: str, tau: float, part: int, parts: int):
    from synth import sides

    hs = _state(task_json, chain)
    out: list[dict | None] = []
    for k in hs.topology.children[0]:
        if hs.topology.children[k - 1]:
            out.append(sides.side_payload(sides.filtered_side(hs, k, metric, tau, part, parts)))
        else:
            out.append(None)
    return out


def _join_task(task_json: dict, chain: str, metric: str, tau: float, *blocks):
    from synth import sides, stream

    hs = _state(task_json, chain)
    payloads = [[b[n] for b in blocks] for n in range(2)]
    sd = sides.search_sides(hs, metric, tau, payloads=payloads)
    sched = stream.schedule(sd.vA, sd.vB, stream.metric_of(metric))
    _STATE["search"] = (sd, sched)
    return sched.total_pairs()


def _step_task(task_json: dict, chain: str, metric: str, top: int, part: int, parts: int, lo: int,
               bound: float, tol_pos: float, tol_rot: float):
    from synth import stream

    hs = _state(task_json, chain)
    sd, sched = _STATE["search"]
    # A round of all partitions together takes the single process's step size: more partitions
    # split a step's work instead of each doing a whole step before the bound is known.
    return stream.step(hs, sd, sched, stream.metric_of(metric), top, part, parts, lo, bound, tol_pos, tol_rot,
                       max(1, stream.CHUNK_PAIRS // parts))


def _finalize_task(task_json: dict, chain: str, ids, tol_pos: float, tol_rot: float):
    from synth import stream

    return stream.finalize(_state(task_json, chain), _STATE["search"][0], ids, tol_pos, tol_rot)


def _stages_task(task_json: dict, chain: str):
    return _state(task_json, chain).stages


class DaskStream:
    """The ``stream`` of :func:`synth.solve.solve_task` on a Dask client (one partition per worker)."""

    def __init__(self, client, task_json: dict, chain: str = "shortest"):
        self.client, self.task_json, self.chain = client, task_json, chain

    def __call__(self, hs, metric, top: int, tol_pos: float, tol_rot: float, progress: bool):
        from synth import bounds, stream
        from synth.progress import BoundProgress

        if metric.name not in bounds.INCREMENTAL:
            raise InputError(f"--rank-by {metric.name}: a distributed solve ranks by "
                             f"{', '.join(bounds.INCREMENTAL)} (their values build up stage by stage)")
        client, tj, chain = self.client, self.task_json, self.chain
        workers = sorted(client.scheduler_info()["workers"])
        if not workers:
            raise InputError("the Dask scheduler has no workers")
        parts = len(workers)

        def on(w):
            return {"workers": [w], "allow_other_workers": False, "pure": False}

        prepared = [client.submit(_prepare_task, tj, chain, metric.name, **on(w)) for w in workers]
        sub_values = prepared[0].result()
        client.gather(prepared)

        with BoundProgress(progress) as report:
            def search_at(tau):
                blocks = [client.submit(_side_block_task, tj, chain, metric.name, tau, p, parts, **on(w))
                          for p, w in enumerate(workers)]
                joined = client.gather([client.submit(_join_task, tj, chain, metric.name, tau, *blocks, **on(w))
                                        for w in workers])
                report.start(joined[0], tau)

                def run_round(jobs):
                    fs = [client.submit(_step_task, tj, chain, metric.name, top, p, parts, lo, bound, tol_pos,
                                        tol_rot, **on(workers[p])) for p, lo, bound in jobs]
                    return client.gather(fs)

                best, evaluated, _ = stream.drive(run_round, parts, top, metric, report)
                return best, evaluated

            best, _, evaluated = stream.threshold_search(sub_values, top, search_at)
        per_worker = client.gather([client.submit(_stages_task, tj, chain, **on(w)) for w in workers])
        hs.stages[:] = _merge_stages(per_worker, set(hs.topology.children[0]))
        final = client.submit(_finalize_task, tj, chain, best["ids"], tol_pos, tol_rot, **on(workers[0]))
        return final.result(), evaluated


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
