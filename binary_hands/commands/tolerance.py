"""``binary-hands tolerance RUN``: Monte Carlo manufacturing-tolerance analysis of a run's
candidates (:func:`validate.manufacturing.tolerance_run`) and its terminal summary."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hands_kernel.cli import parse_ids
from hands_kernel.limits import arg
from validate.manufacturing import tolerance_run

__all__ = ["add_parser", "format_summary"]


def format_summary(report: dict, max_rows: int = 12) -> str:
    """The tolerance table of ``tolerance.json``'s content (``report``): at most ``max_rows``
    candidates, then the budget verdict."""
    s = report["sigmas"]
    L = report["task"]["length_scale"]
    out = [(f"tolerance: {report['samples']} samples per candidate, seed {report['seed']}; axis angle "
            f"{s['axis_angle']:.3g} rad, axis offset {s['axis_offset']:.3g}, joint angle {s['joint_angle']:.3g} "
            f"rad (length scale {L:.6g})")]
    hdr = (f"{'id':>7} {'rank':>5} {'p95 pos':>10} {'predicted':>10} {'max pos':>10} {'p95 rot':>10} "
           f"{'predicted':>10} {'max rot':>10}  budget")
    out += [hdr, "-" * len(hdr)]
    for e in report["candidates"][:max_rows]:
        out.append(f"{e['id']:>7} {e['rank']:>5} {e['p95_position']:10.3e} {e['predicted_p95_position']:10.3e} "
                   f"{e['max_position']:10.3e} {e['p95_orientation']:10.3e} {e['predicted_p95_orientation']:10.3e} "
                   f"{e['max_orientation']:10.3e}  {'ok' if e['within_budget'] else 'EXCEEDED'}")
    if len(report["candidates"]) > max_rows:
        out.append(f"... {len(report['candidates']) - max_rows} more candidate(s) in tolerance.json")
    bud = report["budget"]
    if bud["position"] is None and bud["orientation"] is None:
        out.append("no budget given: no verdict (use --budget-pos / --budget-rot)")
    else:
        bad = sum(not e["within_budget"] for e in report["candidates"])
        out.append(("PASS" if report["passed"] else "FAIL") + f": {len(report['candidates']) - bad} of "
                   f"{len(report['candidates'])} candidate(s) within budget (position {bud['position']}, "
                   f"orientation {bud['orientation']})")
    return "\n".join(out)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "tolerance", help="Monte Carlo manufacturing-tolerance analysis of a run's candidates in MuJoCo",
        description="Perturb every joint axis (tilt, offset) and joint angle of the selected candidates, replay "
                    "the samples in one compiled MuJoCo model, and report fingertip error p50/p95/max with the "
                    "first-order prediction. Writes RUN/tolerance.json. Exit 0: within budget (or no budget), "
                    "1: a candidate's p95 exceeds a budget, 2: bad input.")
    p.add_argument("run_dir", metavar="RUN", help="run directory with task.json and candidates.npz")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--ids", metavar="I,J,...", default=None, help="candidate ids")
    g.add_argument("--top", type=arg("--top"), metavar="K", default=None,
                   help="the first K candidates in rank order (default 1)")
    p.add_argument("--axis-angle", metavar="RAD", default=0.0, type=arg("--axis-angle"),
                   help="std of each axis' tilt, radians")
    p.add_argument("--axis-offset", metavar="LEN", default=0.0, type=arg("--axis-offset"),
                   help="std of each axis' perpendicular shift per component, task units")
    p.add_argument("--joint-angle", metavar="RAD", default=0.0, type=arg("--joint-angle"),
                   help="std of the joint-angle errors, radians")
    p.add_argument("--samples", metavar="N", default=1000, type=arg("--samples"),
                   help="Monte Carlo samples per candidate (default 1000; all held in memory at once)")
    p.add_argument("--seed", metavar="S", default=0, type=arg("--seed"), help="random seed (default 0)")
    p.add_argument("--budget-pos", metavar="LEN", default=None, type=arg("--budget-pos"),
                   help="position budget for the p95, task units")
    p.add_argument("--budget-rot", metavar="RAD", default=None, type=arg("--budget-rot"),
                   help="orientation budget for the p95, radians")
    from binary_hands.commands.reports import add_junit

    add_junit(p, checks=("tolerance",))
    p.set_defaults(func=_cmd_tolerance)


def _cmd_tolerance(args: argparse.Namespace) -> int:
    ids = parse_ids(args.ids) if args.ids is not None else None
    res = tolerance_run(args.run_dir, ids=ids, top=args.top, axis_angle=args.axis_angle,
                        axis_offset=args.axis_offset, joint_angle=args.joint_angle,
                        samples=args.samples, seed=args.seed,
                        budget_pos=args.budget_pos, budget_rot=args.budget_rot)
    print(format_summary(res.report))
    print(f"wrote {Path(args.run_dir) / 'tolerance.json'}")
    return 0 if res.passed else 1
