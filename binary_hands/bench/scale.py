"""``binary-hands bench scale``: the figures of issue 17, each with its baseline in the same run.

- ``s = 4`` ``run`` end to end (synth, models, validate, recordings) with the compact
  candidates file, against the same run writing the flat ``candidates.npz`` (every candidate's
  float64 arrays, the layout before the compact one); the run directory's size for both. Each
  layout runs ``repeat`` times, alternating; the figure is the median run (all are printed: on
  a shared machine one run can be 20 % off another).
- ``s = 5 --top 100`` in one process, against the same solve on 2 Dask worker processes (the
  cluster's start is not timed; it is reported); the two results must be identical.
- ``s = 6 --top 100`` on the same number of Dask workers (the acceptance: at most 60 s, at most
  2 GB per process), and in one process for comparison; the two results must be identical.
- ``s = 6 --top 100`` on tasks the benchmark was not tuned on: random ground-truth tasks (seeds
  1.., not the seed 0 above) and clustered ones (fingertips ten times farther apart than the
  axes: most designs share one size), each in one process and on the Dask workers, under the
  memory budget (default 2 GB per process); the peak RSS of every process against the budget,
  the passes, and identical results. One of them again under a small budget: more passes, the
  peak within that budget, the same result.

Every case runs in a fresh process (``spawn``), so each peak RSS is its own; the first Dask cases
run their client in the benchmark's process and their workers in their own, the s = 6 task
cases their client in a fresh process too. The acceptance lines are the issue's, each marked
pass or FAIL; the last line is one JSON object.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import resource
import shutil
import tempfile
import time
from pathlib import Path

__all__ = ["bench_scale", "run"]


def _dir_bytes(d: Path) -> int:
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file())


def _run_case(args):
    s, flat, work = args
    from binary_hands.pipeline import run_task
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task

    if flat:
        # Today's layout: no tables, so save_candidates writes every candidate's flat arrays.
        from synth.hand import HandSynthesis

        HandSynthesis.candidate_tables = lambda self, ids, columns: None
    task = ground_truth_task(binary_hand(s), 0)[0]
    out = Path(work) / ("flat" if flat else "compact")
    t = time.perf_counter()
    r = run_task(task, out, quiet=True, progress=False)
    seconds = time.perf_counter() - t
    return {"stages": s, "layout": "flat" if flat else "compact", "seconds": seconds, "passed": r.passed,
            "phases": r.seconds, "bytes": _dir_bytes(out),
            "candidates_npz_bytes": (out / "candidates.npz").stat().st_size,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _top_case(args):
    s, top, workers = args
    import numpy as np

    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task
    from synth.solve import solve_task
    from synth.task import task_from_dict

    raw = ground_truth_task(binary_hand(s), 0)[0]
    task = task_from_dict(raw, f"<s={s}>")
    out = {"stages": s, "top": top, "workers": workers}
    if workers == 0:
        t = time.perf_counter()
        r = solve_task(task, top=top)
        out["seconds"] = time.perf_counter() - t
        out["peak_rss_mb"] = [resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0]
    else:
        import logging

        from distributed import Client, LocalCluster

        from binary_hands.distributed import DaskStream

        t = time.perf_counter()
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
        client = Client(cluster, set_as_default=False)
        out["cluster_start_seconds"] = time.perf_counter() - t
        try:
            t = time.perf_counter()
            r = solve_task(task, top=top, stream=DaskStream(client, raw))
            out["seconds"] = time.perf_counter() - t
            rss = client.run(lambda: __import__("resource").getrusage(0).ru_maxrss / 1024.0)
            out["peak_rss_mb"] = [resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, *rss.values()]
        finally:
            client.close()
            cluster.close()
    c = r.candidates
    out["evaluated"] = r.summary["evaluated"]
    out["result"] = {"ids": c.ids.tolist(), "axes_sha": _sha(np.ascontiguousarray(c.axes)),
                     "angles_sha": _sha(np.ascontiguousarray(c.angles))}
    return out


def _s6_task(kind: str, seed: int) -> dict:
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task

    return ground_truth_task(binary_hand(6), seed, tip_range=100.0 if kind == "clustered" else None)[0]


def _s6_case(args, out=None):
    """One s = 6 ``--top 100`` solve of a random or clustered task, under ``budget`` bytes per process."""
    kind, seed, workers, budget = args
    import numpy as np

    from synth.solve import solve_task
    from synth.task import task_from_dict

    raw = _s6_task(kind, seed)
    task = task_from_dict(raw, f"<s=6 {kind} {seed}>")
    res = {"task": f"{kind} {seed}", "workers": workers, "budget_mb": budget / 2 ** 20}
    if workers == 0:
        t = time.perf_counter()
        r = solve_task(task, top=100, memory_budget=budget)
        res["seconds"] = time.perf_counter() - t
        res["peak_rss_mb"] = [resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0]
    else:
        import logging

        from distributed import Client, LocalCluster

        from binary_hands.distributed import DaskStream

        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster, set_as_default=False)
        try:
            t = time.perf_counter()
            r = solve_task(task, top=100, stream=DaskStream(client, raw), memory_budget=budget)
            res["seconds"] = time.perf_counter() - t
            rss = client.run(lambda: __import__("resource").getrusage(0).ru_maxrss / 1024.0)
            res["peak_rss_mb"] = list(rss.values())
            res["client_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        finally:
            client.close()
            cluster.close()
    c = r.candidates
    res["search"] = r.summary["search"]
    res["evaluated"] = r.summary["evaluated"]
    res["tied_best"] = bool(np.all(c.metrics["size"] == c.metrics["size"][0]))
    res["result"] = {"ids_sha": _sha(np.ascontiguousarray(c.ids)), "first_ids": c.ids[:3].tolist(),
                     "axes_sha": _sha(np.ascontiguousarray(c.axes)), "angles_sha": _sha(np.ascontiguousarray(c.angles))}
    if out is not None:
        out.put(res)
    return res


def _in_own_process(fn, arg):
    """``fn(arg)`` in a fresh process that may start processes of its own (a Dask cluster)."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=fn, args=(arg, q))
    p.start()
    res = q.get()
    p.join()
    return res


def bench_s6_tasks(random: int = 5, clustered: int = 2, workers: int = 2, budget: int = 2 << 30,
                   small: int = 640 << 20) -> dict:
    """The s = 6 task cases (see the module docstring)."""
    tasks = [("random", k) for k in range(1, random + 1)] + [("clustered", k) for k in range(1, clustered + 1)]
    cases = []
    for kind, seed in tasks:
        one = _in_fresh_process(_s6_case, (kind, seed, 0, budget))
        many = _in_own_process(_s6_case, (kind, seed, workers, budget))
        cases.append({"one_process": one, f"{workers}_workers": many, "identical": one["result"] == many["result"]})
    out: dict = {"cases": cases}
    if small and tasks:
        kind, seed = tasks[0]
        low = _in_fresh_process(_s6_case, (kind, seed, 0, small))
        out["small_budget"] = {"case": low, "identical": low["result"] == cases[0]["one_process"]["result"]}
    return out


def _sha(a) -> str:
    import hashlib

    return hashlib.sha256(a.tobytes()).hexdigest()


def _in_fresh_process(fn, arg):
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.map(fn, [arg])[0]


def _median_run(runs: list[dict]) -> dict:
    """The run of median time, with every run's seconds beside it (a shared machine's noise)."""
    ranked = sorted(runs, key=lambda x: x["seconds"])
    return dict(ranked[(len(ranked) - 1) // 2], runs_seconds=[x["seconds"] for x in runs])


def bench_scale(with_s5: bool = True, workers: int = 2, with_s6: bool = True, repeat: int = 3,
                with_s4: bool = True) -> dict:
    work = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    try:
        out: dict = {}
        if with_s4:
            runs: dict[bool, list[dict]] = {False: [], True: []}
            for _ in range(repeat):  # alternating, so a slow spell of the machine hits both layouts
                for flat_layout in (False, True):
                    runs[flat_layout].append(_in_fresh_process(_run_case, (4, flat_layout, str(work))))
                    shutil.rmtree(work / ("flat" if flat_layout else "compact"), ignore_errors=True)
            out["s4_run"] = {"compact": _median_run(runs[False]), "flat_baseline": _median_run(runs[True])}
        if with_s5:
            one = _in_fresh_process(_top_case, (5, 100, 0))
            # In this process: a pool worker is a daemon and may not start the cluster's workers
            # (they are fresh processes anyway; the client's RSS is this process's).
            many = _top_case((5, 100, workers))
            out["s5_top100"] = {"one_process": one, f"{workers}_workers": many,
                                "identical": one["result"] == many["result"]}
        if with_s6:
            # s = 6 on the workers (the acceptance), and in one process for comparison.
            s6 = _top_case((6, 100, workers))
            s6_one = _in_fresh_process(_top_case, (6, 100, 0))
            out["s6_top100"] = {f"{workers}_workers": s6, "one_process": s6_one,
                                "identical": s6["result"] == s6_one["result"]}
        return out
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _mark(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def run(args) -> int:
    from synth.budget import parse_size

    budget = parse_size(args.memory_budget)
    small = 0 if args.small_budget.strip() == "0" else parse_size(args.small_budget, "--small-budget")
    r = bench_scale(not args.no_s5, args.workers, not args.no_s6, args.repeat, not args.no_s4)
    if args.random or args.clustered:
        r["s6_tasks"] = bench_s6_tasks(args.random, args.clustered, args.workers, budget, small)
    if "s4_run" in r:
        _print_s4(r["s4_run"])
    if "s5_top100" in r:
        s5 = r["s5_top100"]
        one = s5["one_process"]
        many = next(v for k, v in s5.items() if k.endswith("_workers"))
        speed = one["seconds"] / many["seconds"]
        print(f"s = 5 --top 100, 1 process : {one['seconds']:6.2f} s, {one['evaluated']} candidates evaluated, "
              f"peak RSS {max(one['peak_rss_mb']):.0f} MB")
        print(f"s = 5 --top 100, {many['workers']} workers : {many['seconds']:6.2f} s, {many['evaluated']} candidates "
              f"evaluated, peak RSS per process {', '.join(f'{m:.0f}' for m in many['peak_rss_mb'])} MB "
              f"(cluster start {many['cluster_start_seconds']:.1f} s, not timed)")
        print(f"acceptance s = 5 --top 100 <= 5 s on one process: {one['seconds']:.2f} s "
              f"{_mark(one['seconds'] <= 5)}; >= 1.6x on {many['workers']} workers: {speed:.2f}x "
              f"{_mark(speed >= 1.6)}; identical results: {_mark(s5['identical'])}")
    if "s6_top100" in r:
        s6 = r["s6_top100"]
        many = next(v for k, v in s6.items() if k.endswith("_workers"))
        one = s6["one_process"]
        print(f"s = 6 --top 100, {many['workers']} workers : {many['seconds']:6.2f} s, {many['evaluated']} candidates "
              f"evaluated, peak RSS per process {', '.join(f'{m:.0f}' for m in many['peak_rss_mb'])} MB "
              f"(cluster start {many['cluster_start_seconds']:.1f} s, not timed)")
        print(f"s = 6 --top 100, 1 process : {one['seconds']:6.2f} s, peak RSS {max(one['peak_rss_mb']):.0f} MB "
              f"({one['seconds'] / many['seconds']:.2f}x the workers' time)")
        print(f"acceptance s = 6 --top 100 <= 60 s on {many['workers']} workers: {many['seconds']:.2f} s "
              f"{_mark(many['seconds'] <= 60)}; peak memory <= 2 GB per process: "
              f"{max(many['peak_rss_mb']):.0f} MB {_mark(max(many['peak_rss_mb']) <= 2048)}; "
              f"identical to one process: {_mark(s6['identical'])}")
    if "s6_tasks" in r:
        _print_s6_tasks(r["s6_tasks"], budget)
    print(json.dumps(r))
    return 0


def _print_s4(r: dict) -> None:
    c, f = r["compact"], r["flat_baseline"]
    for x in (c, f):
        ph = x["phases"]
        spread = x["runs_seconds"]
        print(f"s = 4 run, {x['layout']:<7}: {x['seconds']:6.2f} s, median of {len(spread)} "
              f"({min(spread):.2f}-{max(spread):.2f}; this run: synth {ph['synth']:.2f}, "
              f"simgen {ph['simgen']:.2f}, validate+record {ph['validate']:.2f}, physics+plots {ph['physics']:.2f}); "
              f"run directory {x['bytes'] / 1e6:7.1f} MB "
              f"(candidates.npz {x['candidates_npz_bytes'] / 1e6:.1f} MB); peak RSS {x['peak_rss_mb']:.0f} MB")
    print(f"s = 4 run: compact {f['seconds'] / c['seconds']:.2f}x faster, {f['bytes'] / c['bytes']:.1f}x smaller "
          f"than the flat baseline")
    print(f"acceptance s = 4 run <= 4 s: {c['seconds']:.2f} s {_mark(c['seconds'] <= 4)}; "
          f"run directory <= 50 MB: {c['bytes'] / 1e6:.1f} MB {_mark(c['bytes'] <= 50e6)}")


def _describe(x: dict) -> str:
    s = x["search"]
    rss = ", ".join(f"{m:.0f}" for m in x["peak_rss_mb"])
    return (f"{x['seconds']:6.2f} s, peak RSS {rss} MB of {x['budget_mb']:.0f}, {s['passes']} pass(es) over "
            f"{s['thresholds']} threshold(s), {x['evaluated']} candidates evaluated")


def _print_s6_tasks(r: dict, budget: int) -> None:
    ok_mem = ok_same = True
    for case in r["cases"]:
        one = case["one_process"]
        many = next(v for k, v in case.items() if k.endswith("_workers"))
        tied = " (best 100 all of one size)" if one["tied_best"] else ""
        print(f"s = 6 --top 100, {one['task']:<11}{tied}: 1 process {_describe(one)}")
        print(f"{'':>29}{many['workers']} workers {_describe(many)}; client {many['client_rss_mb']:.0f} MB; "
              f"identical: {_mark(case['identical'])}")
        ok_mem &= max(one["peak_rss_mb"] + many["peak_rss_mb"]) <= budget / 2 ** 20
        ok_same &= case["identical"]
    peak = max(max(c[k]["peak_rss_mb"]) for c in r["cases"] for k in c if k != "identical")
    print(f"acceptance s = 6 --top 100 on {len(r['cases'])} random and clustered tasks, 1 process and workers: "
          f"peak RSS <= {budget / 2 ** 20:.0f} MB per process: {peak:.0f} MB {_mark(ok_mem)}; "
          f"identical results: {_mark(ok_same)}")
    if "small_budget" in r:
        low = r["small_budget"]["case"]
        fits = max(low["peak_rss_mb"]) <= low["budget_mb"]
        print(f"s = 6 --top 100, {low['task']} under a small budget: {_describe(low)}; within it: {_mark(fits)}; "
              f"identical to the default budget's: {_mark(r['small_budget']['identical'])}")
