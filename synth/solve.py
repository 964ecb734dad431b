"""``python -m synth solve TASK.json -o runs/NAME``: every candidate design, verified and ranked.

Input: a task file (``CONVENTIONS.md``). Output, in a run directory created atomically:
``task.json`` (the task as given), ``candidates.npz`` (arrays, :mod:`synth.candidates`) and
``candidates.json`` (summary: counts, stages, statuses, tolerances, the ranked top candidates
with their metrics). The command prints a short table of the best candidates.

Large hands: without ``--top``/``--limit`` at most :data:`synth.hand.MAX_MATERIALISED`
candidates are materialised (``s = 4``: 65,536). With ``--top K`` a larger hand is streamed by
first-split design pairs in increasing order of a lower bound of the ranking metric (the
metric of the two sub-designs; monotone metrics only, see :mod:`synth.ranking`), keeping the
best ``K`` and stopping once no remaining pair can beat the ``K``-th; with ``--limit K`` the first
``K`` candidates of the enumeration are computed.

Tasks with more than three positions per fingertip are fitted (:mod:`synth.fit`, seeded by the
exact designs of chosen position triples, ``triples``); three positions never reach that module
and give exactly the exact synthesis' output. A fitted run's candidates all have status
``FITTED``, are ranked by fit residual and then the metric, and ``candidates.npz`` gains the
arrays of :data:`FIT_ARRAYS`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hands_kernel.candidates import Candidates, save_candidates
from hands_kernel.errors import InputError, SynthesisError
from hands_kernel.fileio import write_npz
from hands_kernel.forked import in_parts
from hands_kernel.limits import check_memory
from hands_kernel.numbers import ACCEPT_RELATIVE
from hands_kernel.outputs import Outputs
from hands_kernel.staging import staged_directory
from synth.budget import DEFAULT_BUDGET
from synth.hand import MAX_MATERIALISED, HandSynthesis
from synth.materialised import solve_materialised
from synth.pairs import Assembled
from synth.progress import BoundProgress, StepsProgress, count_progress
from synth.ranking import DEFAULT_METRIC, METRICS, compute_metrics
from synth.rr import Status
from synth.stream import USABLE, finish, status_class
from synth.stream import order as rank_order
from synth.tables import candidate_bytes, split_depth, table_bytes
from synth.task import Task, read_task, task_from_dict

__all__ = ["SolveResult", "solve_task", "solve_into", "solve_to_directory", "SINGULAR_VALUE_ROWS", "FIT_ARRAYS"]

#: ``min_singular_value`` costs an SVD per fingertip and position; unless it is the ranking
#: metric it is computed for the best this many stored candidates only (NaN for the rest).
SINGULAR_VALUE_ROWS = 1000
#: Candidates listed in candidates.json (all stored ones when --top K is given).
LISTED = 20
#: Extra arrays of a fitted run's candidates.npz (``N`` stored candidates), all in rank order:
#: ``fit_rms (N,)`` RMS of the fit's residual vector (position errors / L and orientation errors
#: in rad, over every fingertip and position 2..M); ``fit_max_residual (N,)`` the largest of
#: ``max(position error / L, orientation error)`` over every fingertip and position;
#: ``fit_seed_triple (N, 3)`` the 1-based task positions of the seed's triple; ``fit_seed_id (N,)``
#: the seed's candidate id in that triple's exact synthesis; ``fit_seed_rms (N,)`` the seed's RMS
#: residual before the fit (its IK angles at the other positions); ``fit_iterations (N,)``
#: residual evaluations of the fit.
FIT_ARRAYS = ("fit_rms", "fit_max_residual", "fit_seed_triple", "fit_seed_id", "fit_seed_rms", "fit_iterations")

_SOLVED_NAMES = {Status.OK.name} | {s.name for s in USABLE}


@dataclass
class SolveResult:
    task: Task
    candidates: Candidates
    summary: dict
    fit_arrays: dict | None = None


def _take(c: dict, rows) -> dict:
    return {k: v[rows] for k, v in c.items()}


def _concat(a: dict | None, b: dict) -> dict:
    if a is None:
        return b
    return {k: np.concatenate([a[k], b[k]]) for k in b}


def _stream_top(hs: HandSynthesis, metric, top: int, tol_pos, tol_rot, progress: bool,
                memory_budget: int = DEFAULT_BUDGET, parts: int = 1, limits=None):
    """Best ``top`` candidates of a hand too large to materialise (branch and bound, in this
    process, within ``memory_budget`` bytes; :mod:`synth.stream` has the partitioned form the
    Dask path runs too): ``(candidates, evaluated, search facts)``. ``limits``: the search's
    :class:`synth.budget.Limits` instead of the budget's (tests force passes with small ones)."""
    from synth import bounds, budget, search, sides, stream

    budget.check_room(memory_budget, budget.current_rss() + budget.tables_bytes(hs) + budget.RESERVE,
                      "the sub-design tables and the fixed transients")
    run = search.LocalSearch(hs, metric, top, tol_pos, tol_rot, limits, parts)
    n_b, c = stream.side_numbers(hs)
    with BoundProgress(progress) as report:
        if metric.name in bounds.INCREMENTAL:
            run.sub_values()  # the sub-design tables, before the budget is measured
            run.limits = limits or budget.limits(memory_budget)
            res = search.search(run, top, metric, n_b, c, report, whole=sides.tabled(hs))
            best = search.finalize(hs, metric.name, res.best["ids"], tol_pos, tol_rot)
        else:
            run.tabled(stream.sub_bounds)
            run.limits = limits or budget.limits(memory_budget)
            assert run.sched is not None
            report.start(run.sched.total_pairs(), np.inf)
            found, ev, pairs = stream.drive(run.run_round, parts, top, metric, report)
            if found is None:
                raise SynthesisError("streaming top-K: no first-split design pair to evaluate")
            res = search.SearchResult(found, ev, pairs, 1, 1, None, run.limits)
            best = search.finalize(hs, metric.name, found["ids"], tol_pos, tol_rot, hs.top_tables())
    return best, res.evaluated, search.search_facts(res, memory_budget)


def _stream_limit(hs: HandSynthesis, limit: int, tol_pos, tol_rot, progress: bool, chunk_pairs: int = 1 << 12):
    """The first ``limit`` candidates of the enumeration order, streamed by pairs."""
    A, B = _top_tables(hs)
    total = A.count * B.count
    out = None
    start = 0
    bar = count_progress(limit, "candidates", progress)
    while start < total and (out is None or out["ids"].shape[0] < limit):
        p = np.arange(start, min(total, start + chunk_pairs))
        c = hs.candidates_for_pairs(p // B.count, p % B.count)
        c = finish(hs, c, tol_pos, tol_rot)
        out = _concat(out, c)
        bar.update(c["ids"].shape[0])
        start = p[-1] + 1
    bar.close()
    if out is None:
        raise SynthesisError(f"{hs.task.source}: the enumeration holds no first-split design pair")
    return _take(out, np.arange(min(limit, out["ids"].shape[0])))


def _top_tables(hs: HandSynthesis):
    """The two sub-design tables below the first split (every streamed hand has a split)."""
    tables = hs.top_tables()
    if tables is None:
        raise SynthesisError(f"{hs.task.source}: topology {hs.topology.notation} has no split to stream over")
    return tables


def check_size(task: Task, *, top: int | None = None, limit: int | None = None, streamed: bool) -> None:
    """Refuse, before any work, a solve whose estimated memory exceeds the budget
    (:data:`hands_kernel.limits.MEMORY_BUDGET`): the candidates kept (``--top``/``--limit``) and,
    for a streamed hand, the stage tables it builds below the first split (``s``)."""
    topo = task.topology
    per = candidate_bytes(topo.joint_count, task.position_count, task.fingertip_count)
    for flag, k in (("--top", top), ("--limit", limit)):
        if k is not None:
            check_memory(f"{flag} {k}", k * per)
    if not streamed or not topo.children or not topo.children[0]:
        return
    fixed = set(task.fixed_axes)
    # --top searches the sub-designs of each side (the tables below the first split's two
    # children); --limit enumerates pairs of the sides' own tables.
    sides = list(topo.children[0])
    tables = sides if top is None else [g for e in sides for g in topo.children[e - 1]]
    need = sum(table_bytes(topo, fixed, e) for e in tables)
    check_memory(f"{task.source}: s = {split_depth(topo)} ({topo.fingertip_count} fingertips)", need,
                 purpose="for the stage tables of its streamed solve")


def solve_task(task: Task, *, rank_by: str = DEFAULT_METRIC, top: int | None = None, limit: int | None = None,
               chain: str = "shortest", progress: bool = False,
               materialise_limit: int = MAX_MATERIALISED, triples: str | None = None,
               stream=None, memory_budget: int = DEFAULT_BUDGET) -> SolveResult:
    """Synthesise, verify and rank every candidate of ``task`` (see the module docstring).

    ``materialise_limit``: hands with more candidates are streamed (``--top``/``--limit``).
    ``triples``: the seed triples of a task with more than three positions (:func:`synth.fit.choose_triples`;
    default ``spread``); a three-position task has one triple, itself, and refuses any other value.
    ``stream``: runs the streaming top-K instead of this process, called as
    ``stream(hs, metric, top, tol_pos, tol_rot, progress, memory_budget) -> (best, evaluated, facts)``
    (``binary_hands.distributed.DaskStream``); the result is the same.
    ``memory_budget``: bytes per process the streamed search may hold (:mod:`synth.budget`);
    past it the search makes more passes.
    """
    every: dict = {}
    if rank_by not in METRICS:
        raise InputError(f"--rank-by {rank_by!r}: unknown metric (choose from {', '.join(METRICS)})")
    for name, v in (("--top", top), ("--limit", limit), ("--memory-budget", memory_budget)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise InputError(f"{name} {v!r}: must be a positive integer")
    check_size(task, top=top, limit=limit, streamed=False)  # the kept candidates, before any work
    metric = METRICS[rank_by]
    t0 = time.perf_counter()
    if task.position_count > 3:
        return _solve_fit(task, rank_by, top, limit, triples, t0)
    if triples is not None:
        raise InputError(f"--triples {triples!r}: {task.source} has 3 positions per fingertip, solved exactly "
                         f"(seed triples apply to tasks with more)")
    hs = HandSynthesis(task, chain=chain)
    L = task.length_scale
    tol_pos, tol_rot = ACCEPT_RELATIVE * L, ACCEPT_RELATIVE
    streamed = hs.count > materialise_limit
    check_size(task, top=top, limit=limit, streamed=streamed)
    evaluated = hs.count
    facts = None
    steps = StepsProgress(progress and not streamed, hs.count)
    if not streamed:
        steps("synthesis and verification")
        names = [] if metric.on_request else [rank_by, *_stored_metrics(rank_by)]
        src, c, every = solve_materialised(hs, limit, names, tol_pos, tol_rot)
    elif top is not None:
        if not metric.monotone:
            raise InputError(
                f"--rank-by {rank_by}: {hs.count} candidates can only be streamed with a monotone metric "
                f"({', '.join(m for m in METRICS if METRICS[m].monotone)}); use one of them or --limit K"
            )
        c, evaluated, facts = (stream or _stream_top)(hs, metric, top, tol_pos, tol_rot, progress, memory_budget)
    elif limit is not None:
        c = _stream_limit(hs, limit, tol_pos, tol_rot, progress)
        evaluated = c["ids"].shape[0]
    else:
        hs.all_candidates(materialise_limit)  # raises the explanation
    if streamed:
        # Streamed candidates come assembled (a few); their lines are read through src.
        src = Assembled(c)
        c = {k: v for k, v in c.items() if k not in ("axes", "angles")}
    # Rank: status class first (verified, usable-but-flagged, failed), then the metric.
    steps("ranking")
    names = _stored_metrics(rank_by)
    if metric.on_request:
        a = src.assemble(np.arange(c["ids"].shape[0]))
        rv = compute_metrics(hs.topology, a["axes"], a["angles"], task, [rank_by])[rank_by]
    else:
        if streamed:
            # One pass for the ranking metric and the others: they share the common normals of
            # every link, which a second call would compute again for every candidate.
            a = src.assemble()
            every = compute_metrics(hs.topology, a["axes"], a["angles"], task, [rank_by, *names])
        rv = every.pop(rank_by)
    order = rank_order(c["status"], rv, c["ids"], metric)
    if top is not None:
        order = order[:top]
    # The stage tables of the unordered candidates, then their index rows in rank order: the
    # same tables as those of the reordered candidates (a table row is found by its key, not by
    # the order of the candidates), without assembling every candidate's flat axes and angles
    # (the stage tables' rows come from the solved stages, src.columns); the flat arrays are
    # then materialised on demand.
    # Row k of c is candidate k of src (src may hold a few more: the last pair's beyond --limit).
    tables = hs.candidate_tables(c["ids"], src.columns)
    flat = tables is None or metric.on_request
    if tables is not None:
        tables = tables.select(order)
    c = _take(c, order)
    if flat:
        a = src.assemble(order)
        c["axes"], c["angles"] = a["axes"], a["angles"]
    steps("metrics")
    if metric.on_request:
        metrics = compute_metrics(hs.topology, c["axes"], c["angles"], task, names)
    else:
        metrics = {k: v[order] for k, v in every.items()}
    metrics[rank_by] = rv[order]
    if "min_singular_value" not in metrics:
        sv = np.full(c["ids"].shape[0], np.nan)
        k = min(SINGULAR_VALUE_ROWS, sv.shape[0])
        best = order[:k]

        def singular(a: int, b: int) -> np.ndarray:
            d = src.assemble(best[a:b])
            return compute_metrics(hs.topology, d["axes"], d["angles"], task, ["min_singular_value"])[
                "min_singular_value"]

        # One SVD per fingertip, position and candidate: the rows' values do not depend on the
        # split, which shares them among the CPUs (~0.3 s of 1,000 rows of an s = 4 hand).
        sv[:k] = np.concatenate(in_parts(singular, k, min_rows=256))
        metrics["min_singular_value"] = sv
    metrics = {m: metrics[m] for m in METRICS}
    steps.close()
    n = c["ids"].shape[0]
    cands = Candidates(
        axes=c.get("axes"), angles=c.get("angles"), ids=c["ids"], status=c["status"],
        residual_position=c["residual_position"], residual_orientation=c["residual_orientation"],
        rank=np.arange(n), metrics=metrics, topology=hs.topology.notation, task_hash=task.content_hash,
        candidate_count=hs.count, stage_error_estimate=c["estimate"], tables=tables,
    )
    seconds = time.perf_counter() - t0
    summary = _summary(task, hs, cands, rank_by, top, limit, streamed, evaluated, seconds, tol_pos, tol_rot)
    if facts is not None:
        summary["search"] = facts
    if not np.any(status_class(cands.status) < 2):
        raise SynthesisError(_no_design_message(task, hs, cands))
    return SolveResult(task, cands, summary)


def _stored_metrics(rank_by: str) -> list[str]:
    """The metrics stored beside the ranking one (min_singular_value comes for the best rows only)."""
    return [m for m in METRICS if m != rank_by and m != "min_singular_value"]


def _solve_fit(task: Task, rank_by, top, limit, triples, t0) -> SolveResult:
    """The fitted candidates of a task with more than three positions (:mod:`synth.fit`)."""
    from synth.fit import DEFAULT_TRIPLES, fit_task, residual_key

    if METRICS[rank_by].on_request:
        raise InputError(f"--rank-by {rank_by}: computed by re-solving the exact three-position synthesis; "
                         f"{task.source} has {task.position_count} positions (choose another metric)")
    triples = DEFAULT_TRIPLES if triples is None else triples
    fr = fit_task(task, triples)
    if fr.ids.size == 0:
        raise SynthesisError(f"{task.source}: no design: no triple of positions ({', '.join(map(str, fr.triples))}) "
                             f"has an exact design to seed the fit")
    topo = task.topology
    rows = np.arange(fr.ids.size)
    if limit is not None:
        rows = rows[:limit]  # the first K fits in seed order
    rv = compute_metrics(topo, fr.axes[rows], fr.angles[rows], task, [rank_by])[rank_by]
    order = np.lexsort((METRICS[rank_by].sort_key(rv), residual_key(fr.rms[rows])))
    if top is not None:
        order = order[:top]
    sel = rows[order]
    names = [m for m in METRICS if m != rank_by]
    metrics = compute_metrics(topo, fr.axes[sel], fr.angles[sel], task, names)
    metrics[rank_by] = rv[order]
    metrics = {m: metrics[m] for m in METRICS}
    n = sel.size
    cands = Candidates(
        axes=fr.axes[sel], angles=fr.angles[sel], ids=fr.ids[sel].astype(np.int64),
        status=np.full(n, Status.FITTED, np.int32), residual_position=fr.residual_position[sel],
        residual_orientation=fr.residual_orientation[sel], rank=np.arange(n), metrics=metrics,
        topology=topo.notation, task_hash=task.content_hash, candidate_count=fr.seeds,
        stage_error_estimate=np.full(n, np.nan),
    )
    arrays = {"fit_rms": fr.rms[sel], "fit_max_residual": fr.max_residual[sel],
              "fit_seed_triple": fr.seed_triple[sel], "fit_seed_id": fr.seed_id[sel],
              "fit_seed_rms": fr.seed_rms[sel], "fit_iterations": fr.iterations[sel].astype(np.int64)}
    seconds = time.perf_counter() - t0
    L = task.length_scale
    listed = n if top is not None else min(LISTED, n)
    exact = fr.max_residual[sel] <= ACCEPT_RELATIVE
    summary = {
        "topology": topo.notation, "task": task.source, "task_hash": task.content_hash,
        "positions": task.position_count, "fingertips": task.fingertip_count, "joints": topo.joint_count,
        "candidate_count": fr.seeds, "evaluated": fr.seeds, "stored": n, "streamed": False,
        "rank_by": rank_by, "top": top, "limit": limit,
        "tolerance": {"position": ACCEPT_RELATIVE * L, "orientation": ACCEPT_RELATIVE,
                      "relative_position": ACCEPT_RELATIVE},
        "length_scale": L,
        "input": {"pose_projection_error": task.projection_error,
                  "fixed_axis_projection_error": task.axis_projection_error,
                  "fixed_axes": sorted(task.fixed_axes)},
        "status_counts": {Status.FITTED.name: n},
        # "verified": fits that reach every position within the exact synthesis' acceptance.
        "verified": int(np.sum(exact)),
        "max_position_error": float(cands.max_position_error.max(initial=0.0)),
        "max_orientation_error": float(cands.max_orientation_error.max(initial=0.0)),
        "seconds": seconds,
        "stages": [],
        "fit": {"triples": triples, "seed_triples": fr.triples, "seeds": fr.seeds, "merged_duplicates": fr.merged,
                "best_rms": float(fr.rms[sel].min()), "arrays": list(FIT_ARRAYS)},
        "candidates": [dict(row, fit_rms=float(arrays["fit_rms"][i]),
                            fit_max_residual=float(arrays["fit_max_residual"][i]),
                            seed={"triple": [int(k) for k in arrays["fit_seed_triple"][i]],
                                  "id": int(arrays["fit_seed_id"][i])}) for i, row in enumerate(_rows(cands, listed))],
    }
    return SolveResult(task, cands, summary, arrays)


def _no_design_message(task: Task, hs: HandSynthesis, c: Candidates) -> str:
    bad = [st for st in sorted(hs.stages, key=lambda s: -s.depth) if any(
        k not in _SOLVED_NAMES for k in st.status_counts)]
    for st in bad:
        worst = next(k for k in st.status_counts if k not in _SOLVED_NAMES)
        return (f"{task.source}: no design: {st.describe()}: {Status[worst].description} "
                f"({st.status_counts[worst]} of {st.problems} stage problems)")
    p = c.residual_position.max()
    return (f"{task.source}: no candidate reaches the task within tolerance (worst position error "
            f"{p:.3g}); check the task's poses")


def _summary(task, hs, c: Candidates, rank_by, top, limit, streamed, evaluated, seconds, tol_pos, tol_rot) -> dict:
    names, counts = np.unique(c.status, return_counts=True)
    listed = c.count if top is not None else min(LISTED, c.count)
    stages = []
    for st in sorted(hs.stages, key=lambda s: (-s.depth, s.edge)):
        d = {"stage": st.describe(), "depth": st.depth, "joints": list(st.joints),
             "fingertips": sorted({f + 1 for f in st.fingertips}), "problems": st.problems,
             "status_counts": st.status_counts, "pre_designed": st.fixed}
        if st.fixed:
            d["ik_position_error"] = st.ik_position_error
            d["ik_orientation_error"] = st.ik_orientation_error
        stages.append(d)
    return {
        "topology": hs.topology.notation,
        "task": task.source,
        "task_hash": task.content_hash,
        "positions": task.position_count,
        "fingertips": task.fingertip_count,
        "joints": hs.J,
        "candidate_count": hs.count,
        "evaluated": int(evaluated),
        "stored": c.count,
        "streamed": bool(streamed),
        "rank_by": rank_by,
        "top": top,
        "limit": limit,
        "tolerance": {"position": tol_pos, "orientation": tol_rot, "relative_position": ACCEPT_RELATIVE},
        "length_scale": task.length_scale,
        "input": {"pose_projection_error": task.projection_error,
                  "fixed_axis_projection_error": task.axis_projection_error,
                  "fixed_axes": sorted(task.fixed_axes)},
        "status_counts": {Status(int(s)).name: int(n) for s, n in zip(names, counts)},
        "verified": int(np.sum(c.status == 0)),
        "max_position_error": float(c.max_position_error.max(initial=0.0)),
        "max_orientation_error": float(c.max_orientation_error.max(initial=0.0)),
        "seconds": seconds,
        "stages": stages,
        "candidates": _rows(c, listed),
    }


def _rows(c: Candidates, count: int) -> list[dict]:
    """The first ``count`` candidates' summary entries."""
    # The per-candidate maxima once for every row (each is a reduction over all candidates).
    worst_p, worst_r = c.max_position_error[:count], c.max_orientation_error[:count]
    return [_row(c, i, worst_p[i], worst_r[i]) for i in range(count)]


def _row(c: Candidates, i: int, worst_p, worst_r) -> dict:
    return {
        "id": int(c.ids[i]),
        "rank": int(c.rank[i]),
        "status": Status(int(c.status[i])).name,
        "max_position_error": float(worst_p),
        "max_orientation_error": float(worst_r),
        "metrics": {k: (None if np.isnan(v[i]) else float(v[i])) for k, v in c.metrics.items()},
    }


def _add_arrays(path: Path, extra: dict) -> None:
    """Rewrite ``candidates.npz`` with the fit's extra arrays (atomically, like every output)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(extra)
    write_npz(path, **arrays)


def _task_of(task_or_path) -> tuple[Task, bytes]:
    if isinstance(task_or_path, Task):
        return task_or_path, (json.dumps(task_or_path.raw, indent=2) + "\n").encode()
    if isinstance(task_or_path, dict):
        t = task_from_dict(task_or_path)
        return t, (json.dumps(task_or_path, indent=2) + "\n").encode()
    return read_task(task_or_path)


def solve_to_directory(task_or_path, out_dir, *, force: bool = False, in_place: bool = False, **options) -> dict:
    """Solve and write ``out_dir/{task.json, candidates.npz, candidates.json}``; return the summary.

    ``out_dir`` is created atomically (:func:`hands_kernel.staging.staged_directory`: ``force``
    replaces only a directory of this tool's outputs, never the task file's folder). With
    ``in_place`` it is an existing directory of this tool being staged by the caller and the
    files are written straight into it (:func:`solve_into`). ``options``: :func:`solve_into`'s.
    """
    task, raw = _task_of(task_or_path)  # a bad task fails first
    if in_place:
        result = _solve_into(task, raw, Path(out_dir), **options)
    else:
        protect = [] if isinstance(task_or_path, (Task, dict)) else [task_or_path]
        # The directory is staged before the work: an unusable -o fails before minutes of solving.
        with staged_directory(out_dir, force=force, protect=protect) as tmp:
            result = _solve_into(task, raw, tmp, **options)
    return dict(result.summary, out_dir=str(out_dir))


def solve_into(task_or_path, run_dir, **options) -> SolveResult:
    """Solve and write ``run_dir/{task.json, candidates.npz, candidates.json}`` into ``run_dir``,
    an existing directory of this tool (the pipeline's staging directory); return the result,
    whose candidates are the ones written (the pipeline's models are made from them; validate
    checks every model file against candidates.npz). ``options``: :func:`solve_task`'s."""
    task, raw = _task_of(task_or_path)
    return _solve_into(task, raw, Path(run_dir), **options)


def _solve_into(task: Task, raw: bytes, run_dir: Path, *, rank_by: str = DEFAULT_METRIC, top: int | None = None,
                limit: int | None = None, chain: str = "shortest", progress: bool = False,
                triples: str | None = None, stream=None, memory_budget: int = DEFAULT_BUDGET) -> SolveResult:
    result = solve_task(task, rank_by=rank_by, top=top, limit=limit, chain=chain, progress=progress,
                        triples=triples, stream=stream, memory_budget=memory_budget)
    with Outputs(run_dir) as out:
        out.write_bytes(out / "task.json", raw)
        with out.writing(out / "candidates.npz") as tmp:
            save_candidates(tmp, result.candidates)
            if result.fit_arrays is not None:
                _add_arrays(tmp, result.fit_arrays)
        # Not the seconds it took: the same inputs give the same bytes (docs/CONVENTIONS.md, section 1).
        out.write_json(out / "candidates.json", {k: v for k, v in result.summary.items() if k != "seconds"})
    return result
