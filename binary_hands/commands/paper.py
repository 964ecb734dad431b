"""``binary-hands paper``: what the tool finds in the paper's Section 9 example (:mod:`synth.paper`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from binary_hands import examples
from hands_kernel.limits import nonempty_path
from synth.paper import consistent_task, paper_task, section9_report


def format_report(rep: dict) -> str:
    """The text report of :func:`synth.paper.section9_report`."""
    p, a, t1 = rep["printed_poses"], rep["printed_axes"], rep["table1"]
    s, c = rep["projected_solve"], rep["consistent_solve"]
    lines_ = [
        "Section 9 example, data as printed (Tables 1-3, two or three significant digits):",
        f"  pose quaternion norms {p['quaternion_norm_range'][0]:.4f}..{p['quaternion_norm_range'][1]:.4f}; "
        f"axis direction norms {a['direction_norm_range'][0]:.4f}..{a['direction_norm_range'][1]:.4f}, "
        f"|s . s0| up to {a['max_plucker_condition']:.3g} (rounding; normalised before use)",
    ]
    for r in p["invalid"]:
        lines_.append(f"  fingertip {r['fingertip']} pose {r['pose']}: p . p0 = {r['study']:.3g}, far beyond rounding: "
                      f"not a rigid displacement (projection keeps its rotation and the vector part of 2 p0 p*, "
                      f"and drops the scalar part {2 * r['study']:.3g})")
    if rep["printed_load_error"]:
        lines_.append(f"  so the task file as printed is refused: {rep['printed_load_error']}")
    lines_ += [
        f"  Table 2's relative rotations between paired fingertips match Table 1 within "
        f"{t1['table2_vs_table1_rotation']:.3g} rad, but its relative translations differ by up to "
        f"{t1['table2_vs_table1_translation']:.3g}",
        f"  Table 3's S4..S7 reproduce Table 1's relative motions within {t1['table3_reaches_table1_position']:.3g} "
        f"(position), {t1['table3_reaches_table1_orientation']:.3g} rad: Tables 1 and 3 agree with each other "
        f"and with our conventions; Table 2's translations do not",
        "Table 2 projected onto rigid displacements and solved with S4..S7 pre-designed:",
    ]
    for st in s["pre_designed"]:
        lines_.append(f"  pre-designed {st['stage']}: reaches Table 2's relative motion only within "
                      f"{st['ik_position_error']:.3g} (position), {st['ik_orientation_error']:.3g} rad")
    lines_ += [
        f"  {s['candidates']} candidates {s['status_counts']}; "
        f"best fingertip residual {s['best_max_position_error']:.3g} "
        f"(position), {s['best_max_orientation_error']:.3g} rad",
        f"  candidate nearest Table 3's S0..S3: id {s['nearest_to_table3']['id']} (line distance "
        f"{s['nearest_to_table3']['line_distance']:.3g}, angle {s['nearest_to_table3']['line_angle']:.3g} rad)",
        "Consistent version (Table 3 axes, Table 2 position 1, angles fitted to Table 2's orientations, "
        "poses by forward kinematics):",
        f"  differs from Table 2 by up to {c['difference_from_table2']['position']:.3g} (position), "
        f"{c['difference_from_table2']['orientation']:.3g} rad",
        f"  {c['candidates']} candidates {c['status_counts']}, worst residual {c['max_position_error']:.2e} "
        f"(position), {c['max_orientation_error']:.2e} rad",
        f"  the Table 3 design is candidate {c['table3_candidate']['id']} (line distance "
        f"{c['table3_candidate']['line_distance']:.2e}, angle {c['table3_candidate']['line_angle']:.2e} rad)",
    ]
    return "\n".join(lines_)


def add_parser(sub: Any) -> None:
    p = sub.add_parser("paper", help="what the tool finds in the paper's Section 9 example",
                       description="Solve the paper's Section 9 example as printed and a consistent version of it.")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--write-task", metavar="FILE", type=nonempty_path,
                   help="write the task file (as printed) to FILE")
    p.add_argument("--write-projected-task", metavar="FILE", type=nonempty_path,
                   help="write the task with Table 2 projected onto rigid displacements")
    p.add_argument("--write-consistent-task", metavar="FILE", type=nonempty_path,
                   help="write the consistent task file to FILE")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from hands_kernel.outputs import Outputs

    wanted = [(path, make) for path, make in ((args.write_task, paper_task),
                                              (args.write_projected_task, lambda: paper_task(projected=True)),
                                              (args.write_consistent_task, lambda: consistent_task()[0]))
              if path is not None]
    # In the unit the built-in example reads the paper's hand in (the paper states none): without
    # it a task is in metres, a 19 m hand.
    unit = examples.get("paper").unit
    for path, make in wanted:  # each file is its own commit: they may lie in different folders
        with Outputs.into(Path(path).parent) as out:
            out.write_json(path, {"unit": unit, **make()})
    rep = section9_report()
    print(json.dumps(rep) if args.json else format_report(rep))
    return 0
