"""``binary-hands sweep SPEC -o OUT``: every task of a sweep spec on Dask (:mod:`binary_hands.sweep`).

Prints where the sweep runs, the counts, the table and summary paths, the perturbation figures
and the first errors.

Exit status: 0 every task passed, 1 some task failed its verdict or errored, 2 bad input,
130 interrupted (the table keeps every finished task: rerun with ``--resume``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from binary_hands.commands.reports import add_junit, give_suites
from binary_hands.sweep import (
    SUMMARY,
    TABLE,
    ResultTable,
    check_output,
    check_workers,
    connect,
    dashboard_link,
    load_spec,
    quiet_dask,
    run_sweep,
)
from hands_kernel.limits import arg, nonempty_path

__all__ = ["add_parser"]


def _main(args: argparse.Namespace) -> int:
    if args.workers is not None:  # options first: they cost nothing to check
        check_workers(args.workers)
    spec = load_spec(args.spec, progress=False if args.no_progress else None)
    out = Path(args.output)
    # Refuse a wrong output directory before paying for a cluster.
    check_output(out, spec, args.resume)
    with quiet_dask():
        client, cluster = connect(args.scheduler, args.workers)
        try:
            nworkers = len(client.scheduler_info()["workers"])
            where = args.scheduler or f"local cluster, {nworkers} worker process(es)"
            print(f"sweep: {len(spec.jobs)} task(s) on {where}", file=sys.stderr)
            if spec.duplicates:
                print(f"note: {len(spec.duplicates)} task(s) with identical content run once: "
                      f"{'; '.join(spec.duplicates[:3])}", file=sys.stderr)
            try:
                link = dashboard_link(client)
                if link:
                    print(f"dashboard: {link}")
                summary = run_sweep(spec, out, client, resume=args.resume,
                                    progress=False if args.no_progress else None)
            except KeyboardInterrupt:
                done = len(ResultTable(out / TABLE).load())
                print(f"interrupted: {done} of {len(spec.jobs)} result(s) kept in {out / TABLE}; "
                      f"rerun with --resume to finish", file=sys.stderr)
                return 130
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    r = summary["run"]
    print(f"sweep: {summary['tasks']} task(s): {summary['passed']} passed, {summary['failed']} failed, "
          f"{summary['errors']} error(s); computed {r['computed']}, skipped {r['skipped']} (already in "
          f"the table), {r['elapsed_s']:.1f} s")
    print(f"table: {out / TABLE}")
    print(f"summary: {out / SUMMARY}")
    for p in summary["perturbation"]:
        if p["axis_distance"]:
            per = [f"{x:.3g}" if x is not None else "-" for x in
                   (p["distance_per_sigma_position"], p["angle_per_sigma_rotation"])]
            print(f"perturbation {p['base']} (sigma {p['sigma_position']:g}, {p['sigma_rotation']:g} rad; "
                  f"{p['matched']} of {p['copies']} copies): best-design axes move "
                  f"{p['axis_distance']['mean']:.3g} (max {p['axis_distance']['max']:.3g}) and "
                  f"{p['axis_angle']['mean']:.3g} rad (max {p['axis_angle']['max']:.3g}), {per[0]} and {per[1]} "
                  f"per unit of noise; nearest design not rank 0 in {p['rank_changed']}")
    for e in summary["errors_list"][:5]:
        print(f"error: {e['task']}: {e['error']}", file=sys.stderr)
    if args.junit is not None:
        give_suites(args, sweep_suites(out, [job.hash for job in spec.jobs]))
    if not args.no_plots:
        from validate.plots import plot_sweep

        for path in plot_sweep(out):
            print(f"plot: {path}")
    return 0 if summary["passed"] == summary["tasks"] else 1


def sweep_suites(out: Path, hashes: list[str]) -> list:
    """One JUnit suite per task of the sweep, in the spec's order: the candidates' kinematic cases
    of its kept run directory (OUT/tasks/...), else one case with the task's verdict or error."""
    from validate.junit import Suite, run_suite, single_case

    rows = ResultTable(out / TABLE).load()
    suites = []
    for h in dict.fromkeys(hashes):
        rec = rows.get(h)
        if rec is None:
            continue
        name = f"{rec['name']}-{h[:12]}"
        if rec["status"] == "ok" and rec.get("run_dir") and (out / rec["run_dir"] / "validation.json").is_file():
            # The sweep's verdict is the kinematic one (binary_hands.sweep.worker): the report says the same.
            suites.append(run_suite(out / rec["run_dir"], name=name, checks=("kinematic",)))
        elif rec["status"] == "ok":
            suites.append(Suite(name, [single_case("task", "task", failure=None if rec["verdict"] == "passed"
                                                   else "a candidate failed (the run was not kept)")]))
        else:
            suites.append(Suite(name, [single_case("task", "task", error=str(rec.get("error")))]))
    return suites


def add_parser(sub: Any) -> None:
    p = sub.add_parser("sweep", help="run many tasks (files, generated families, noisy copies) on Dask",
                       description="Run synth -> simgen -> validate for every task of a sweep spec on a "
                                   "Dask cluster (local by default); results in OUT/sweep.jsonl.")
    p.add_argument("spec", help="sweep spec (JSON): tasks, families, perturb, options")
    p.add_argument("-o", "--output", required=True, type=nonempty_path, help="output directory, e.g. runs/NAME")
    p.add_argument("--workers", type=arg("--workers"), default=None,
                   help="local worker processes (default: the number of cores)")
    p.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://host:8786) instead of a local cluster")
    p.add_argument("--resume", action="store_true",
                   help="finish an interrupted sweep: compute only tasks missing from the table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true",
                   help="do not write OUT/plots/*.png (verdicts per family, axis movement against noise)")
    add_junit(p, checks=("kinematic",))
    p.set_defaults(func=_main)

