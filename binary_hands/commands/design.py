"""``binary-hands design TASK``: which hand? The task's poses under every hand type this tool
synthesises, ranked by their best design's verdict (:mod:`binary_hands.design`).

Exit status: 0 some hand type has a design that passes every check, 1 none has, 2 bad input,
130 interrupted (no partial output is kept).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from binary_hands import examples as examples_mod
from binary_hands.design import COLUMNS, DESIGN, PLOT, DesignResult, HandType, design, passes
from hands_kernel.cli import says_on_interrupt
from hands_kernel.errors import InputError
from hands_kernel.limits import arg
from synth.task import Task, load_task, task_from_dict

__all__ = ["add_parser", "format_design"]

ROWS_SHOWN = 40


def _cell(value, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "pass" if value else "FAIL"
    return format(value, fmt)


def format_design(result: DesignResult, rows: int = ROWS_SHOWN) -> str:
    """The ranking table ``design`` prints, then the verdict line."""
    t = result.table
    task = t["task"]
    gates = [c for c in COLUMNS if c.kind == "gate"]
    figures = [c for c in COLUMNS if c.kind != "gate"]
    w = max([8, *(len(r["topology"]) for r in t["types"][:rows])])
    fw = max([10, *(len(",".join(map(str, r["fingertips"]))) + 1 for r in t["types"][:rows])])
    head = (f"{'rank':>4} {'type':>4}  {'topology':<{w}} {'fingertips':<{fw}} {'designs':>7} "
            + " ".join(f"{c.label:>9}" for c in gates) + " " + " ".join(
                f"{c.label + (f' {c.unit}' if c.unit else ''):>13}" for c in figures) + f"  {'best':>5}  verdict")
    lines = [f"design: {task['file']}: {task['fingertips']} fingertip(s), {task['positions']} positions, unit "
             f"{task['unit']}; {len(t['types'])} hand type(s) (topology and fingertip assignment), "
             f"{t['options']['top']} design(s) each checked" + ("" if t["options"]["physics"] else ", no physics"),
             head, "-" * len(head)]
    for r in t["types"][:rows]:
        tips = ",".join(map(str, r["fingertips"])) + ("*" if r["own"] else "")
        designs = "-" if r.get("stored") is None else str(r["stored"])
        base = f"{r['rank']:>4} {r['index']:>4}  {r['topology']:<{w}} {tips:<{fw}} {designs:>7} "
        if r["error"] is not None:
            lines.append(base + f" refused: {r['error']}")
            continue
        best = r["best"] or {}
        g = []
        for c in gates:
            count = r["gates"].get(c.name)
            g.append(f"{count['passed']}/{count['checked']:<3}" if count else "-")
        figs = " ".join(f"{('>=' if c.name in best.get('bounds', ()) else '') + _cell(best.get(c.name), c.fmt):>13}"
                        for c in figures)
        verdict = "PASS" if passes(r["best"]) else "FAIL"
        failing = [c.label for c in gates if best.get(c.name) is False]
        lines.append(base + " ".join(f"{x:>9}" for x in g) + " " + figs
                     + f"  {_cell(best.get('id'), 'd'):>5}  {verdict}"
                     + (f" ({', '.join(failing)})" if failing else ""))
    if len(t["types"]) > rows:
        lines.append(f"... {len(t['types']) - rows} more hand type(s) in {result.out_dir}/{DESIGN}")
    lines.append("* the task's own topology and fingertip order (its row is `binary-hands run` of the task file)")
    dropped = [r for r in t["types"] if r["pre_designed"]["dropped"]]
    if dropped:
        lines.append(f"pre-designed joints dropped where they no longer apply: {len(dropped)} hand type(s) "
                     f"(design.json: pre_designed)")
    lines.append(f"wrote {result.out_dir}/{DESIGN}" + (f", {result.plot}" if result.plot else "")
                 + f", {result.out_dir}/types/NN ({result.seconds:.1f} s)")
    best = t["types"][0] if t["types"] else None
    if t["passed"] and best is not None:
        lines.append(f"PASS: best hand {best['topology']} with fingertips {','.join(map(str, best['fingertips']))}, "
                     f"design {best['best']['id']} ({result.out_dir}/{best['run_dir']})"
                     + ("" if t["options"]["physics"] else "; kinematic checks only (--no-physics)"))
    else:
        lines.append("FAIL: no hand type has a design that passes every check")
    return "\n".join(lines)


@says_on_interrupt("interrupted: no partial output was kept (the design directory is written only when complete)")
def _main(args: argparse.Namespace) -> int:
    types = args.types
    if (args.task is None) == (args.example is None):
        raise InputError("give TASK or --example NAME (one of them)")
    if args.task is not None:
        task = load_task(args.task)
        source: Task | str = args.task
        out = args.output or f"runs/design-{Path(args.task).stem}"
    else:
        ex = examples_mod.get(args.example)
        task = source = task_from_dict(ex.task(), f"example {args.example}")
        out = args.output or f"runs/design-{args.example}"
    if args.workers is not None:  # options first: they cost nothing to check
        from binary_hands.sweep.client import check_workers

        check_workers(args.workers)

    def say(h: HandType, err: str | None) -> None:
        if not args.quiet:
            print(f"{h.run_dir}: {h.topology.notation} fingertips {h.fingertips}"
                  + (f": refused: {err}" if err else ": done"), file=sys.stderr)

    kw: dict[str, Any] = dict(types=types, top=args.top, physics=args.physics, tolerance=args.tolerance,
                              samples=args.samples, force=args.force, on_type=say)
    if args.scheduler is None and args.workers is None:
        result = design(source, out, **kw)
    else:
        from binary_hands.design import hand_types
        from binary_hands.sweep import connect, quiet_dask

        hand_types(task, types)  # bad input is refused before a cluster starts
        with quiet_dask():
            client, cluster = connect(args.scheduler, args.workers)
            try:
                result = design(source, out, client=client, **kw)
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    print(format_design(result))
    return 0 if result.passed else 1


def add_parser(sub: Any) -> None:
    p = sub.add_parser("design", help="which hand? the task under every hand type, ranked by the best design",
                       description="Run the task's fingertip poses through the whole pipeline under every hand "
                                   "type this tool synthesises (each covered topology with the task's fingertip "
                                   "count, with each distinct assignment of the task's fingertips to its leaves) and "
                                   f"rank them by their best design's verdict: DIR/{DESIGN}, DIR/{PLOT}, "
                                   "DIR/types/NN (one run directory each).")
    p.add_argument("task", metavar="TASK", nargs="?", default=None, help="task file (JSON)")
    p.add_argument("--example", metavar="NAME", default=None,
                   help=f"a built-in task instead of TASK: {', '.join(examples_mod.names())}")
    p.add_argument("-o", "--output", metavar="DIR", default=None,
                   help="output directory (default runs/design-<task stem or example>)")
    p.add_argument("--force", action="store_true", help="replace DIR if it holds only this tool's outputs")
    p.add_argument("--types", metavar="T[:ORDER]", action="append", default=None,
                   help="only this topology (repeat for more), with every fingertip assignment, or with ':ORDER' "
                        "one: the task's fingertips 1..B on the notation's leaves, e.g. '2-(1-(1,1),1-(1,1)):1,3,2,4'")
    p.add_argument("--top", type=arg("design --top"), default=4, metavar="K",
                   help="designs of each hand type given models and checks: the best K by synth's rank (default 4)")
    p.add_argument("--physics", action=argparse.BooleanOptionalAction, default=True,
                   help="run the physics checks (default on)")
    p.add_argument("--tolerance", metavar="A,O,J", default=None,
                   help="also the manufacturing-tolerance Monte Carlo of those designs with these sigmas: axis "
                        "angle (rad), axis offset (task units), joint angle (rad); none by default")
    p.add_argument("--samples", type=arg("--samples"), default=1000, metavar="N",
                   help="Monte Carlo samples (with --tolerance)")
    p.add_argument("--quiet", action="store_true", help="no line per hand type as it finishes")
    d = p.add_mutually_exclusive_group()
    d.add_argument("--workers", type=arg("--workers"), metavar="N",
                   help="run the hand types on N local Dask worker processes")
    d.add_argument("--scheduler", metavar="ADDR", help="run them on this Dask scheduler's workers (shared file system)")
    p.set_defaults(func=_main)
