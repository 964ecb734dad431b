"""``binary-hands cad RUN -o DIR``: printable parts of a run's designs (:mod:`cad`), checked, with
their assembly, bill of materials and a picture (docs/CONVENTIONS.md, Section 20)."""

from __future__ import annotations

import argparse
from typing import Any

from hands_kernel.cli import add_selection, parse_ids
from hands_kernel.errors import InputError
from hands_kernel.limits import arg, check, nonempty_path

__all__ = ["add_parser", "parse_bore", "format_cad"]


def parse_bore(text: str) -> tuple[float, str]:
    """``--bore``: a fraction of each housing's radius (``0.4``) or a diameter in millimetres (``3mm``)."""
    t = str(text).strip()
    if t.lower().endswith("mm"):
        v = float(check("--bore mm", t[:-2], "--bore"))
        return v, "mm"
    return float(check("--bore", t)), "fraction"


def _bore_type(text: str) -> tuple[float, str]:
    from hands_kernel.limits import WHOLE_LINE

    try:
        return parse_bore(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(f"{WHOLE_LINE}{exc}") from None


def add_parser(sub: Any) -> None:
    from cad.options import DEFAULT_BORE, DEFAULT_FRAMES, DEFAULT_JOINT_CLEARANCE, DEFAULT_PRINT_TOLERANCE

    p = sub.add_parser(
        "cad", help="printable parts of a run's designs: STL per body, assembly, bill of materials, checks",
        description="Build one watertight solid per rigid body of each selected candidate from the capsules its "
                    "embodiment certified (with the housings physics grew for the actuators), with shaft bores, "
                    "actuator pockets, joint gaps and fingertip pads; check them (watertight, masses against "
                    "MuJoCo's, pads on the task's fingertips, no mesh collision along the motion) and write "
                    "<id>_b<k>.stl (millimetres, world frame at task position 1), assembly_<id>.xml, bom.csv, "
                    "cad.json and parts.png into DIR. Exit 0: every check passed, 1: a check failed, 2: bad "
                    "input (a run without embodiment.json included).")
    p.add_argument("run_dir", metavar="RUN", help="run directory with task.json, candidates.npz and embodiment.json")
    p.add_argument("-o", "--output", required=True, metavar="DIR", type=nonempty_path, help="folder to write into")
    add_selection(p, "the best one")
    p.add_argument("--bore", type=_bore_type, default=(DEFAULT_BORE, "fraction"), metavar="B",
                   help=f"shaft bore: a fraction of each housing's radius, or a diameter such as 3mm (default "
                        f"{DEFAULT_BORE:g})")
    p.add_argument("--joint-clearance", type=arg("--joint-clearance"), default=DEFAULT_JOINT_CLEARANCE, metavar="MM",
                   help=f"gap between a parent's part and its child's housing, mm (default "
                        f"{DEFAULT_JOINT_CLEARANCE:g})")
    p.add_argument("--print-tolerance", type=arg("--print-tolerance"), default=DEFAULT_PRINT_TOLERANCE,
                   metavar="MM", help=f"growth of bores and pockets for the printer, mm (default "
                                      f"{DEFAULT_PRINT_TOLERANCE:g})")
    p.add_argument("--density", type=arg("--density"), default=None, metavar="KG_M3",
                   help="the printed material's density (default: the simulation's, from physics.json)")
    p.add_argument("--frames", type=arg("--frames"), default=DEFAULT_FRAMES, metavar="N",
                   help=f"frames per segment of the motion in the mesh collision sweep (default {DEFAULT_FRAMES})")
    p.set_defaults(func=_cad)


def format_cad(result: Any) -> str:
    hdr = f"{'id':>6} {'parts':>5} {'printed g':>10} {'mass err':>9} {'clear mm':>9} {'pad um':>7} {'s':>6}  verdict"
    lines = [hdr, "-" * len(hdr)]
    for d in result.designs:
        c = d.report["checks"]
        pad = max(c["pads_m"].values(), default=0.0) * 1e6
        verdict = "pass" if not d.failures else "FAIL: " + ", ".join(d.failures)
        lines.append(f"{d.hand.id:>6} {len(d.parts):>5} {sum(c['mass']['printed_kg']) * 1e3:10.1f} "
                     f"{c['mass']['error_vs_mujoco_without_overlaps']:9.2%} {c['collision']['clearance_mm']:9.3f} "
                     f"{pad:7.3f} {d.seconds:6.2f}  {verdict}")
    n_ok = sum(not d.failures for d in result.designs)
    lines.append(f"{'PASS' if result.passed else 'FAIL'}: {n_ok} of {len(result.designs)} candidate(s) pass the CAD "
                 f"checks")
    return "\n".join(lines)


def _cad(args: argparse.Namespace) -> int:
    import time

    from cad.files import cad_run, write_cad
    from cad.options import CadOptions
    from cad.picture import draw_parts
    from validate.figures import png, pyplot

    opt = CadOptions(bore=args.bore, joint_clearance=float(args.joint_clearance),
                     print_tolerance=float(args.print_tolerance), density=args.density, frames=int(args.frames))
    ids = parse_ids(args.ids) if args.ids is not None else None
    t0 = time.perf_counter()
    result = cad_run(args.run_dir, ids=ids, top=args.top, all=args.all, options=opt)
    picture = png(draw_parts(pyplot(), result.designs))
    written = write_cad(args.output, result, picture)
    print(format_cad(result))
    print(f"wrote {len(written)} file(s) into {args.output} ({time.perf_counter() - t0:.2f} s)")
    return 0 if result.passed else 1
