"""``binary-hands physics RUN``: self-collision, actuated replay and holding torques of a run's
candidates (:func:`validate.physics.physics_run`), and the terminal tables of a physics report
(also the physics part of ``run``'s output)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.cli import add_selection
from hands_kernel.errors import InputError
from hands_kernel.limits import arg, check
from validate.physics import (
    DEFAULT_DURATION,
    DEFAULT_FRAMES,
    DEFAULT_HORIZON,
    DEFAULT_SETTLE,
    RANK_METRICS,
    PhysicsReport,
    physics_run,
    rank_candidates,
)
from validate.report import ValidationReport

__all__ = ["add_parser", "format_physics", "physics_verdict_lines", "joined_summary"]


def format_physics(rep: PhysicsReport, rank_by: str | None = None) -> str:
    """The physics table, in the report's (synth rank) order or ordered by ``rank_by`` (:data:`RANK_METRICS`)."""
    cands = rep.candidates if rank_by is None else rank_candidates(rep.candidates, rank_by)
    lines = [f"{'id':>6} {'clearance m':>12} {'peak N m':>12} {'limit N m':>12} {'track m':>10} "
             f"{'track rad':>10} verdict"]
    for c in cands:
        a = c.actuation
        lines.append(f"{c.id:>6} {c.collision.min_clearance:>12.4g} {a.peak_actuator_force.max(initial=0):>12.4g} "
                     f"{a.force_limit:>12.4g} {a.tracking_position.max(initial=0):>10.3g} "
                     f"{a.tracking_orientation.max(initial=0):>10.3g} "
                     f"{'pass' if c.passed else 'FAIL ' + ','.join(c.failures)}")
    return "\n".join(lines + physics_verdict_lines(rep))


def physics_verdict_lines(rep: PhysicsReport) -> list:
    """The verdict line and one line per failed check, naming the candidate."""
    lines = []
    n_bad = sum(not c.passed for c in rep.candidates)
    lines.append(f"{'PASS' if not n_bad else 'FAIL'}: {len(rep.candidates) - n_bad} of {len(rep.candidates)} "
                 f"candidate(s) pass the physics checks")
    for c in rep.candidates:
        if c.collision.first_contact:
            fc = c.collision.first_contact
            lines.append(f"candidate {c.id}: self-collision at frame {fc['frame']} between {fc['bodies'][0]} and "
                         f"{fc['bodies'][1]} (depth {fc['depth']:.3g} m)")
        if c.actuation.saturated.any():
            lines.append(f"candidate {c.id}: actuator(s) at the force limit: "
                         + ", ".join(f"j{j}" for j in np.flatnonzero(c.actuation.saturated)))
        if "tracking" in c.failures:
            lines.append(f"candidate {c.id}: tracking error {c.actuation.tracking_position.max():.3g} m / "
                         f"{c.actuation.tracking_orientation.max():.3g} rad exceeds the tolerance")
    return lines


def joined_summary(validation: ValidationReport, rep: PhysicsReport) -> str:
    """One table of the candidates with both a kinematic replay (``validation``, the typed
    ``validation.json``) and physics checks: kinematic residual, minimum clearance, peak actuator
    torque, tracking error under gravity and both verdicts, in synth rank order."""
    # One lookup table rather than ValidationReport.entry per row (a linear scan each).
    kin = {e.id: e for e in validation.candidates}
    hdr = (f"{'id':>6} {'rank':>5} {'kin pos err':>12} {'clearance m':>12} {'peak N m':>10} {'track m':>10} "
           f"{'track rad':>10}  kinematic  physics")
    lines = [hdr, "-" * len(hdr)]
    big = len(kin) + len(rep.candidates)  # candidates without a kinematic entry go last
    for c in sorted(rep.candidates, key=lambda c: kin[c.id].rank if c.id in kin else big):
        e, a = kin.get(c.id), c.actuation
        rank = f"{e.rank:>5}" if e else f"{'-':>5}"
        err = f"{e.max_position_error:12.3e}" if e else f"{'-':>12}"
        verdict = ("pass" if e.passed else "FAIL") if e else "-"
        lines.append(f"{c.id:>6} {rank} {err} {c.collision.min_clearance:12.4g} {c.peak_torque:10.4g} "
                     f"{a.tracking_position.max(initial=0):10.3g} {a.tracking_orientation.max(initial=0):10.3g}  "
                     f"{verdict:<9}  {'pass' if c.passed else 'FAIL ' + ','.join(c.failures)}")
    return "\n".join(lines)


def _floats3(text: str):
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three numbers x,y,z such as 0,0,-1")
    try:
        return tuple(float(check("--gravity", x)) for x in parts)
    except InputError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {str(exc).split(': ', 1)[-1]}") from None


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "physics", help="self-collision, actuated replay under gravity and holding torques of a run's candidates",
        description="Writes RUN/models/sim_<id>.xml and scene_<id>.xml (simulation-ready, SI units) and "
                    "RUN/physics.json. Exit 0: every candidate passes, 1: a candidate fails (named with the "
                    "check), 2: bad input.")
    p.add_argument("run_dir", metavar="RUN", help="run directory with task.json and candidates.npz (runs/NAME)")
    add_selection(p, "the candidates with a model in RUN/models")
    p.add_argument("--frames", type=arg("--frames"), default=DEFAULT_FRAMES,
                   help=f"frames per segment (default {DEFAULT_FRAMES})")
    p.add_argument("--duration", default=DEFAULT_DURATION, metavar="T", type=arg("--duration"),
                   help=f"seconds per segment in units of sqrt(L/g) (default {DEFAULT_DURATION:g})")
    p.add_argument("--settle", default=DEFAULT_SETTLE, metavar="T", type=arg("--settle"),
                   help=f"hold at each task position, units of sqrt(L/g) (default {DEFAULT_SETTLE:g})")
    p.add_argument("--payload", default=None, metavar="KG", type=arg("--payload"),
                   help="point mass at each fingertip (default 0)")
    p.add_argument("--density", default=None, metavar="KG_M3", type=arg("--density"),
                   help="link density (default 2700, aluminium)")
    for name in ("link-radius", "shaft-radius", "palm-radius"):
        p.add_argument(f"--{name}", default=None, metavar="R", type=arg(f"--{name}"),
                       help=f"{name.replace('-', ' ')} / length scale")
    p.add_argument("--gravity", type=_floats3, default=None, metavar="X,Y,Z", help="gravity direction (default 0,0,-1)")
    p.add_argument("--horizon", default=None, metavar="H", type=arg("--horizon"),
                   help=f"clearance horizon / length scale (default {DEFAULT_HORIZON:g})")
    p.add_argument("--tol-pos", default=None, metavar="X", type=arg("--tol-pos"),
                   help="tracking tolerance in task units, as run's --tol-pos (default 1e-2 x the task's length "
                        "scale L, the spread of its fingertip positions about their centroid)")
    p.add_argument("--tol-rot", default=None, metavar="RAD", type=arg("--tol-rot"),
                   help="tracking tolerance, radians (default 1e-2)")
    p.add_argument("--rank-by", choices=RANK_METRICS, default=None,
                   help="print the table by minimum clearance (largest first) or peak torque (smallest first)")
    p.set_defaults(func=_cmd_physics)


def _cmd_physics(args: argparse.Namespace) -> int:
    from hands_kernel.cli import parse_ids
    from simgen.options import SimOptions

    opt = SimOptions.make(payload=args.payload, density=args.density, link_radius=args.link_radius,
                          shaft_radius=args.shaft_radius, palm_radius=args.palm_radius, gravity=args.gravity)
    ids = parse_ids(args.ids) if args.ids is not None else None
    rep = physics_run(args.run_dir, ids=ids, top=args.top, all=args.all, options=opt, frames=args.frames,
                      duration=args.duration, settle=args.settle, horizon=args.horizon,
                      tol_pos=args.tol_pos, tol_rot=args.tol_rot)
    print(format_physics(rep, rank_by=args.rank_by))
    print(f"wrote {Path(args.run_dir) / 'physics.json'}")
    return 0 if rep.passed else 1
