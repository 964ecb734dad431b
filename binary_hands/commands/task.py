"""``binary-hands task new|random|from-csv|to-csv|check|convert``: writing and checking task files.

The tasks are built and validated by :mod:`synth.authoring` (through the one parser,
:func:`synth.task.task_from_dict`); this module writes them (:func:`write_outputs`, the one
place every ``task`` file goes through) and prints.

Exit status: 0 done (``check``: the task is valid and this tool solves it), 1 ``check`` found a
valid task this tool does not solve (the reason is printed), 2 bad input (one line), 130
interrupted (nothing partial is kept).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from hands_kernel import fileio
from hands_kernel.errors import InputError
from hands_kernel.limits import MAX_TASK_BYTES, arg, nonempty_path
from hands_kernel.numbers import UNITS
from hands_kernel.outputs import Outputs
from synth import authoring
from synth.task import Task, canonical_json, load_task
from synth.topology import parse

__all__ = ["add_parser", "write_outputs", "format_check"]


def write_outputs(files: list[tuple[Path, str]], *, force: bool, inputs: tuple[Path, ...] = ()) -> None:
    """Write every ``(path, text)`` of one command, all or none, through the one output rule
    (:class:`hands_kernel.outputs.Outputs`, docs/CONVENTIONS.md Section 10): an existing file is
    replaced only with ``force`` and only when it is this tool's unchanged output, an input of the
    command never, and every file is recorded in its folder's manifest. The files of one command
    share a folder (a task and its ground truth)."""
    folders = {Path(os.path.abspath(p)).parent for p, _ in files}
    if len(folders) != 1:  # every caller writes into one folder
        raise AssertionError(f"outputs in {len(folders)} folders")
    with Outputs.into(folders.pop(), replace=force, protect=inputs) as out:
        for path, text in files:
            out.write_text(path, text)


def _json_text(obj: Any) -> str:
    return fileio.dumps_json(obj) + "\n"


def _topology(text: str):
    return parse(text)


def _unit(text: str | None, option: str = "--unit") -> str | None:
    if text is not None and text not in UNITS:
        raise InputError(f"{option} {text!r}: unknown unit (known: {', '.join(UNITS)})")
    return text


# -- subcommands ----------------------------------------------------------------------------------
def _cmd_new(args) -> int:
    topo = _topology(args.topology)
    out = Path(args.output)
    task = authoring.template_task(topo, _unit(args.unit) or "cm", args.positions, str(out))
    write_outputs([(out, _json_text(task))], force=args.force)
    print(f"wrote {out}: a template for {topo.notation} ({topo.fingertip_count} fingertip(s), {args.positions} "
          f"positions, unit {task['unit']}); its poses are placeholders: replace them, then "
          f"`binary-hands task check {out}`")
    return 0


def _cmd_random(args) -> int:
    topo = _topology(args.topology)
    out = Path(args.output)
    task, truth = authoring.random_task(topo, args.seed, args.positions, args.pre_designed, _unit(args.unit) or "cm",
                                        str(out))
    tpath = authoring.truth_path(out)
    from synth.task import task_from_dict

    parsed = task_from_dict(task, str(out))
    truth = {"format": truth["format"], "task": out.name, "task_hash": parsed.content_hash,
             **{k: v for k, v in truth.items() if k != "format"}}
    write_outputs([(out, _json_text(task)), (tpath, _json_text(truth))], force=args.force)
    fixed = truth["generator"]["fixed_joints"]
    print(f"wrote {out}: exactly reachable task of a random {topo.notation} hand (seed {args.seed}, "
          f"{args.positions} positions, unit {task['unit']}, length scale {parsed.length_scale:.6g}"
          + (f", joints {','.join(map(str, fixed))} pre-designed" if fixed else "") + ")")
    print(f"wrote {tpath}: its ground truth (axes ({topo.joint_count}, 6), angles ({args.positions}, "
          f"{topo.joint_count}))")
    return 0


def _read_text(path: Path, what: str) -> str:
    """A text input, through the one input rule (a regular file within the task-file size limit)."""
    data = fileio.read_bounded(path, what, MAX_TASK_BYTES)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: cannot read {what} (not UTF-8 text: {exc.reason} at byte {exc.start})") from None


def _cmd_from_csv(args) -> int:
    topo = _topology(args.topology)
    src = Path(args.csv)
    task = authoring.task_from_csv(_read_text(src, "CSV file"), str(src), topo, _unit(args.unit))
    out = Path(args.output)
    write_outputs([(out, _json_text(task))], force=args.force, inputs=(src,))
    M = len(task["fingertips"][0]["poses"])
    print(f"wrote {out}: {topo.notation}, {topo.fingertip_count} fingertip(s), {M} positions, unit {task['unit']}")
    return 0


def _cmd_to_csv(args) -> int:
    src = Path(args.task)
    task = load_task(src)
    out = Path(args.output)
    write_outputs([(out, authoring.task_to_csv(task))], force=args.force, inputs=(src,))
    left = [k for k in ("fixed_axes", "name", "description") if k in task.raw]
    left += ["fingertip descriptions"] if any("description" in t for t in task.raw["fingertips"]) else []
    print(f"wrote {out}: {task.fingertip_count * task.position_count} pose row(s)")
    if left:
        print(f"note: a CSV holds poses and fingertip names only; not written: {', '.join(left)}", file=sys.stderr)
    return 0


def format_check(rep: dict) -> str:
    """The text of ``task check``."""
    u = rep["unit"]
    lines = [f"{rep['file']}: {rep['topology']}, {rep['fingertips']} fingertip(s), {rep['positions']} positions, "
             f"{rep['joints']} joints, unit {u}",
             f"  length scale L = {rep['length_scale']:.6g} {u} (largest distance of a fingertip position from "
             f"their centroid; tolerances are relative to it)"]
    r = rep["rigid"]
    if r["exact"]:
        lines.append("  poses: rigid displacements (unit dual quaternions to round-off)")
    else:
        lines.append(f"  poses: within {r['correction']:.2e} of rigid displacements (tolerance {r['tolerance']:g}, "
                     f"relative); projected onto the nearest before use")
    if rep["fixed_axes"]:
        lines.append(f"  pre-designed joints: {', '.join(map(str, rep['fixed_axes']))}"
                     + (f" (lines corrected by up to {rep['axis_correction']:.2e})"
                        if rep["axis_correction"] > authoring.RIGID_ROUNDOFF else ""))
    s = rep["solvability"]
    lines.append(f"  Eq. (2): m = {s['m']}; {'SOLVABLE' if s['solvable'] else 'NOT SOLVABLE'}: {s['reason']}")
    if rep["ok"]:
        lines.append(f"  solve: {rep['method']}, {rep['candidates']} candidate design(s)")
        lines.append(f"OK: `binary-hands solve {rep['file']} -o DIR` (or `run`, `design`) takes it")
    else:
        lines.append(f"NOT SOLVED BY THIS TOOL: {rep['problem']}")
    return "\n".join(lines)


def _cmd_check(args) -> int:
    task = load_task(args.task)
    rep = authoring.check_task(task)
    if args.json:
        sys.stdout.write(canonical_json(rep) + "\n")
    else:
        print(format_check(rep))
    return 0 if rep["ok"] else 1


def _cmd_convert(args) -> int:
    src = Path(args.task)
    task: Task = load_task(src)
    unit = _unit(args.unit)
    assert unit is not None  # required option
    out_task = authoring.convert_task(task, unit)
    out = Path(args.output)
    write_outputs([(out, _json_text(out_task))], force=args.force, inputs=(src,))
    print(f"wrote {out}: {task.unit} -> {unit} (lengths times {UNITS[task.unit] / UNITS[unit]:g})")
    return 0


def _no_subcommand(args) -> int:
    raise InputError("task: give a subcommand: new, random, from-csv, to-csv, check or convert "
                     "(see binary-hands task --help)")


def add_parser(sub: Any) -> None:
    p = sub.add_parser("task", help="write and check task files: a template, a random exact task, CSV poses, units",
                       description="Write task files (docs/CONVENTIONS.md, Section 7) and check them.")
    p.set_defaults(func=_no_subcommand)
    ts = p.add_subparsers(metavar="SUBCOMMAND")
    units = ", ".join(UNITS)

    def output(q):
        q.add_argument("-o", "--output", required=True, metavar="FILE", type=nonempty_path, help="the file to write")
        q.add_argument("--force", action="store_true",
                       help="replace FILE if it exists and binary-hands wrote it (a file of yours is never replaced)")

    q = ts.add_parser("new", help="a documented template for a topology (placeholder poses)",
                      description="Write a task template: every key, a description of each, and placeholder poses "
                                  "(an exactly reachable task of a random hand whose axes and fingertips start within "
                                  "10 cm of the origin) to replace.")
    q.add_argument("topology", metavar="TOPOLOGY", help="notation, e.g. '2-(1-(1,1),1-(1,1))'")
    q.add_argument("--unit", default=None, metavar="U", help=f"length unit of the file ({units}; default cm)")
    q.add_argument("--positions", type=arg("task --positions"), default=3, metavar="M",
                   help="task positions per fingertip (default 3)")
    output(q)
    q.set_defaults(func=_cmd_new)

    q = ts.add_parser("random", help="an exactly reachable task of a random hand, and its ground truth",
                      description="Write the task of a random ground-truth hand (positions by forward kinematics) "
                                  "and the hand itself beside it (FILE with .truth.json).")
    q.add_argument("topology", metavar="TOPOLOGY", help="notation, e.g. '2-(1,1)'")
    q.add_argument("--seed", type=arg("--seed"), required=True, metavar="N",
                   help="random seed (a non-negative integer)")
    q.add_argument("--positions", type=arg("task --positions"), default=3, metavar="M",
                   help="task positions per fingertip (default 3)")
    q.add_argument("--pre-designed", type=arg("--pre-designed"), default=0, metavar="K",
                   help="pre-design K joint pairs (the deepest splits first, the wrist last): their true axes go "
                        "into fixed_axes")
    q.add_argument("--unit", default=None, metavar="U", help=f"length unit ({units}; default cm)")
    output(q)
    q.set_defaults(func=_cmd_random)

    q = ts.add_parser("from-csv", help="a task from poses in a CSV file",
                      description="Read poses from CSV rows (header row; fingertip, position, x, y, z and qw, qx, "
                                  "qy, qz or r11..r33; optional name, unit columns: docs/CONVENTIONS.md Section 7).")
    q.add_argument("csv", metavar="FILE", help="the CSV file")
    q.add_argument("--topology", required=True, metavar="T", help="the hand's notation")
    q.add_argument("--unit", default=None, metavar="U",
                   help=f"unit of x, y, z where the CSV has no unit column ({units})")
    output(q)
    q.set_defaults(func=_cmd_from_csv)

    q = ts.add_parser("to-csv", help="a task's poses as CSV rows (the format from-csv reads)",
                      description="Write a task's poses as CSV: fingertip, name, position, x, y, z, qw, qx, qy, qz, "
                                  "unit; numbers written exactly (shortest round-trip text).")
    q.add_argument("task", metavar="TASK", help="task file (JSON)")
    output(q)
    q.set_defaults(func=_cmd_to_csv)

    q = ts.add_parser("check", help="validate a task: solvability, length scale, rigidity",
                      description="Validate a task file and report its Eq. (2) verdict, length scale, whether its "
                                  "poses are rigid, and whether this tool solves it. Exit 0 it does, 1 it does not "
                                  "(the reason is printed), 2 the file is invalid.")
    q.add_argument("task", metavar="TASK", help="task file (JSON)")
    q.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    q.set_defaults(func=_cmd_check)

    q = ts.add_parser("convert", help="the same task in another length unit",
                      description="Rewrite every length of a task (positions, dual parts, pre-designed axes' moments) "
                                  "in another unit.")
    q.add_argument("task", metavar="TASK", help="task file (JSON)")
    q.add_argument("--unit", required=True, metavar="U", help=f"the new unit ({units})")
    output(q)
    q.set_defaults(func=_cmd_convert)
