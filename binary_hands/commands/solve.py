"""``binary-hands solve TASK -o DIR``: every candidate design of a task (:func:`synth.solve.solve_to_directory`)."""

from __future__ import annotations

import argparse
from typing import Any

from hands_kernel.cli import progress_enabled, says_on_interrupt
from hands_kernel.errors import InputError
from hands_kernel.limits import arg, nonempty_path
from synth.hand import MAX_MATERIALISED
from synth.ranking import DEFAULT_METRIC, METRICS
from synth.solve import solve_to_directory


def format_solve_summary(s: dict, rows: int = 10) -> str:
    """The table ``synth solve`` prints: counts, verification, pre-designed stages, the best candidates."""
    lines = [
        f"topology {s['topology']}: {s['fingertips']} fingertip(s), {s['joints']} joints, "
        f"{s['candidate_count']} candidate(s)"
        + (f", {s['stored']} kept" if s["stored"] != s["candidate_count"] else ""),
        f"verified {s['verified']} of {s['stored']} stored; worst residual {s['max_position_error']:.2e} "
        f"(position, tolerance {s['tolerance']['position']:.1e}), {s['max_orientation_error']:.2e} rad; "
        f"{s['seconds']:.2f} s",
    ]
    if s["input"]["pose_projection_error"] > 1e-12 or s["input"]["fixed_axis_projection_error"] > 1e-12:
        lines.append(
            f"note: input poses were off a rigid displacement by up to {s['input']['pose_projection_error']:.2e}, "
            f"pre-designed axes off a unit line by up to {s['input']['fixed_axis_projection_error']:.2e}; "
            f"both were projected")
    if "fit" in s:
        f = s["fit"]
        lines.append(f"fitted {s['positions']} positions from {f['seeds']} seed(s) of triple(s) "
                     f"{' '.join(','.join(map(str, t)) for t in f['seed_triples'])} ({f['triples']}); "
                     f"{f['merged_duplicates']} duplicate(s) merged; best RMS residual {f['best_rms']:.2e} (relative)")
    for st in s["stages"]:
        if st["pre_designed"]:
            lines.append(f"pre-designed {st['stage']}: reaches its relative motion within "
                         f"{st['ik_position_error']:.3g} (position), {st['ik_orientation_error']:.3g} rad")
    fit = "fit" in s
    w = max([8, *(len(str(c["id"])) for c in s["candidates"][:rows])])  # s = 6 ids have 19 or 20 digits
    hdr = f"{'rank':>4} {'id':>{w}} {'status':<16} {s['rank_by']:>14} {'max pos err':>12} {'max rot err':>12}"
    lines.append(hdr + (f" {'fit rms':>10} {'seed':>12}" if fit else ""))
    for c in s["candidates"][:rows]:
        v = c["metrics"][s["rank_by"]]
        row = (f"{c['rank']:>4} {c['id']:>{w}} {c['status']:<16} {v if v is None else format(v, '14.6g'):>14} "
               f"{c['max_position_error']:>12.2e} {c['max_orientation_error']:>12.2e}")
        if fit:
            seed = f"{','.join(map(str, c['seed']['triple']))}#{c['seed']['id']}"
            row += f" {c['fit_rms']:>10.2e} {seed:>12}"
        lines.append(row)
    if "out_dir" in s:
        lines.append(f"wrote {s['out_dir']}/candidates.npz, candidates.json, task.json")
    return "\n".join(lines)


def add_parser(sub: Any) -> None:
    p = sub.add_parser("solve", help="synthesise every candidate design of a task",
                       description="Exact synthesis of a wristed binary (or pruned-by-pairs) hand: every candidate, "
                                   "verified by forward kinematics and ranked.")
    p.add_argument("task", help="task file (JSON, docs/CONVENTIONS.md)")
    p.add_argument("-o", "--output", required=True, type=nonempty_path, help="run directory to create (e.g. runs/NAME)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--rank-by", default=DEFAULT_METRIC, choices=list(METRICS), help="ranking metric (default: size)")
    p.add_argument("--top", type=arg("--top"),
                   help="keep the best K candidates (streams hands too large to materialise)")
    p.add_argument("--limit", type=arg("--limit"), help="keep the first K candidates of the enumeration")
    p.add_argument("--chain", default="shortest", choices=["shortest", "last"],
                   help="fingertip chain used by the middle stages (Eq. 18): shortest (default) or last")
    p.add_argument("--triples", default=None,
                   help="tasks with more than 3 positions: seed triples of positions, spread (default: first, "
                        "middle, last), all, or random:K")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (they show on a terminal only)")
    p.add_argument("--memory-budget", default=None, metavar="SIZE",
                   help="peak memory per process of the --top K search of a streamed hand, e.g. 2G or 512M "
                        "(default 2G); past it the search makes more passes over smaller blocks, with the same result")
    p.add_argument("--stall-timeout", type=arg("--stall-timeout"), default=None, metavar="SECONDS",
                   help="with --workers/--scheduler: stop with one line (exit 3) when the Dask workers answer "
                        "nothing for this long (default 300)")
    d = p.add_mutually_exclusive_group()
    d.add_argument("--scheduler", metavar="ADDR", help="stream --top K across the workers of this Dask scheduler "
                                                       "(s >= 5; the result is the single-process one)")
    d.add_argument("--workers", type=arg("--workers"), metavar="N",
                   help="stream --top K across N local Dask worker processes")
    p.set_defaults(func=_main)


@says_on_interrupt("interrupted: no partial output was kept (the run directory is written only "
                   "when complete)")
def _main(args: argparse.Namespace) -> int:
    from synth.budget import DEFAULT_BUDGET, parse_size

    budget = DEFAULT_BUDGET if args.memory_budget is None else parse_size(args.memory_budget)
    kw = dict(force=args.force, rank_by=args.rank_by, top=args.top, limit=args.limit, chain=args.chain,
              progress=progress_enabled(args), triples=args.triples, memory_budget=budget)
    if args.scheduler is None and args.workers is None:
        if args.stall_timeout is not None:
            raise InputError("--stall-timeout: applies to a distributed solve (--workers N or --scheduler ADDR)")
        summary = solve_to_directory(args.task, args.output, **kw)
    else:
        summary = _distributed(args, kw)
    if not args.quiet:
        print(format_solve_summary(summary))
    return 0


def _distributed(args: argparse.Namespace, kw: dict) -> dict:
    """``--scheduler``/``--workers``: the streaming top-K on Dask (checked before connecting)."""
    from binary_hands.distributed import MIN_STAGES, STALL_TIMEOUT_S, DaskStream
    from binary_hands.sweep import connect
    from synth.hand import HandSynthesis
    from synth.task import load_task

    flag = "--scheduler" if args.scheduler is not None else "--workers"
    if args.workers is not None:
        from binary_hands.sweep.client import check_workers

        check_workers(args.workers)
    if args.top is None:
        raise InputError(f"{flag}: a distributed solve streams the best K: give --top K")
    stall = STALL_TIMEOUT_S if args.stall_timeout is None else args.stall_timeout
    task = load_task(args.task)
    count = HandSynthesis(task).count
    # HandSynthesis refuses the topologies it does not cover, the only ones without a count.
    assert count is not None
    if count <= MAX_MATERIALISED:
        raise InputError(f"{flag}: {args.task} has {count} candidates, materialised in one process; a "
                         f"distributed solve is for hands streamed with --top (s >= {MIN_STAGES}): drop {flag}")
    from synth.bounds import INCREMENTAL

    if args.rank_by not in INCREMENTAL:
        raise InputError(f"{flag} with --rank-by {args.rank_by}: a distributed solve ranks by "
                         f"{', '.join(INCREMENTAL)} (their values build up stage by stage); drop {flag}")
    client, cluster = connect(args.scheduler, args.workers)
    try:
        return solve_to_directory(args.task, args.output, stream=DaskStream(client, task.raw, args.chain, stall),
                                  **kw)
    finally:
        # Bounded: a cluster whose workers are stuck must not keep the command waiting either.
        client.close(timeout=10)
        if cluster is not None:
            cluster.close(timeout=10)


