"""``binary-hands physics RUN``: the hand built, driven and held, per candidate
(:func:`validate.physics.physics_run`), and the terminal tables of a physics report (also the
physics part of ``run``'s output)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.cli import add_selection
from hands_kernel.errors import InputError
from hands_kernel.limits import arg, check
from validate.contacts import DEFAULT_FRAMES, DEFAULT_HORIZON
from validate.physics import (
    RANK_METRICS,
    PhysicsReport,
    physics_run,
    rank_candidates,
)
from validate.report import ValidationReport
from validate.servo import CONTROLLERS, DEFAULT_CONTROLLER, DEFAULT_SETTLE

__all__ = ["add_parser", "format_physics", "physics_verdict_lines", "joined_summary", "add_drive_options",
           "drive_options"]


def _actuators(c) -> str:
    names = [j.actuator.name for j in c.built.assignment.joints]
    uniq = sorted(set(names), key=names.index)
    return ", ".join(f"{names.count(n)}x {n}" for n in uniq)


def format_physics(rep: PhysicsReport, rank_by: str | None = None) -> str:
    """The physics table, in the report's (synth rank) order or ordered by ``rank_by`` (:data:`RANK_METRICS`):
    per candidate the embodiment and its certified clearance, the hand's mass with its actuators,
    the motion's duration, the largest share of an actuator's torque-speed line the motion needs,
    the tracking error, the verdict; then the actuators."""
    cands = rep.candidates if rank_by is None else rank_candidates(rep.candidates, rank_by)
    hdr = (f"{'id':>6} {'embodiment':>10} {'clear mm':>9} {'mass g':>8} {'motion s':>9} {'load':>6} {'track mm':>9} "
           f"{'track rad':>10}  verdict")
    lines = [hdr, "-" * len(hdr)]
    for c in cands:
        a, b = c.actuation, c.built
        load = max((1.0 - j.line_margin for j in b.assignment.joints), default=0.0)
        lines.append(f"{c.id:>6} {b.embodiment:>10} {c.min_clearance * 1e3:9.3f} {b.assignment.hand_mass * 1e3:8.1f} "
                     f"{b.assignment.plan.duration:9.3g} {load:6.2f} {a.tracking_position.max(initial=0) * 1e3:9.3g} "
                     f"{a.tracking_orientation.max(initial=0):10.3g}  "
                     f"{'pass' if c.passed else 'FAIL ' + ','.join(c.failures)}")
    for c in cands:
        lines.append(f"candidate {c.id}: actuators {_actuators(c)}")
    return "\n".join(lines + physics_verdict_lines(rep))


def physics_verdict_lines(rep: PhysicsReport) -> list:
    """The verdict line and one line per failed check, naming the candidate and what failed."""
    lines = []
    n_bad = sum(not c.passed for c in rep.candidates)
    lines.append(f"{'PASS' if not n_bad else 'FAIL'}: {len(rep.candidates) - n_bad} of {len(rep.candidates)} "
                 f"candidate(s) pass the physics checks")
    for c in rep.candidates:
        b = c.built
        if b.certified_clearance <= 0:
            lines.append(f"candidate {c.id}: no collision-free embodiment found: {b.closest_parts[0]} and "
                         f"{b.closest_parts[1]} at frame {b.frame} (certified clearance "
                         f"{b.certified_clearance * 1e3:.3g} mm)")
        if c.collision.first_contact:
            fc = c.collision.first_contact
            lines.append(f"candidate {c.id}: MuJoCo contact at frame {fc['frame']} between {fc['geoms'][0]} and "
                         f"{fc['geoms'][1]} (depth {fc['depth'] * 1e3:.3g} mm)")
        if not b.assignment.drivable:
            lines.append(f"candidate {c.id}: not drivable with this catalogue: {b.assignment.message}")
        if c.actuation.saturated.any():
            lines.append(f"candidate {c.id}: servo(s) at their stall torque while tracking: "
                         + ", ".join(f"j{j}" for j in np.flatnonzero(c.actuation.saturated)))
        if "tracking" in c.failures:
            lines.append(f"candidate {c.id}: tracking error {c.actuation.tracking_position.max() * 1e3:.3g} mm / "
                         f"{c.actuation.tracking_orientation.max():.3g} rad exceeds the tolerance")
    return lines


def joined_summary(validation: ValidationReport, rep: PhysicsReport, actuator_lines: int = 8) -> str:
    """One table of the candidates with both a kinematic replay (``validation``, the typed
    ``validation.json``) and physics checks: kinematic residual, certified clearance, mass, motion,
    the peak required torque and the largest load on an actuator's torque-speed line, the tracking
    error under gravity and both verdicts, in synth rank order; then the actuators of the first
    ``actuator_lines`` of them."""
    # One lookup table rather than ValidationReport.entry per row (a linear scan each).
    kin = {e.id: e for e in validation.candidates}
    hdr = (f"{'id':>6} {'rank':>5} {'kin pos err':>12} {'embodiment':>10} {'clear mm':>9} {'mass g':>8} "
           f"{'motion s':>9} {'peak N m':>9} {'load':>5} {'track mm':>9}  kinematic  physics")
    lines = [hdr, "-" * len(hdr)]
    big = len(kin) + len(rep.candidates)  # candidates without a kinematic entry go last
    ordered = sorted(rep.candidates, key=lambda c: kin[c.id].rank if c.id in kin else big)
    for c in ordered:
        e, a, b = kin.get(c.id), c.actuation, c.built
        rank = f"{e.rank:>5}" if e else f"{'-':>5}"
        err = f"{e.max_position_error:12.3e}" if e else f"{'-':>12}"
        verdict = ("pass" if e.passed else "FAIL") if e else "-"
        load = max((1.0 - j.line_margin for j in b.assignment.joints), default=0.0)
        lines.append(f"{c.id:>6} {rank} {err} {b.embodiment:>10} {c.min_clearance * 1e3:9.3f} "
                     f"{b.assignment.hand_mass * 1e3:8.1f} {b.assignment.plan.duration:9.3g} "
                     f"{c.peak_torque:9.3g} {load:5.2f} {a.tracking_position.max(initial=0) * 1e3:9.3g}  "
                     f"{verdict:<9}  {'pass' if c.passed else 'FAIL ' + ','.join(c.failures)}")
    for c in ordered[:actuator_lines]:
        lines.append(f"candidate {c.id}: actuators {_actuators(c)}")
    if len(ordered) > actuator_lines:
        lines.append(f"(the actuators of the other {len(ordered) - actuator_lines} candidate(s): physics.json)")
    return "\n".join(lines)


def add_drive_options(p: argparse.ArgumentParser) -> None:
    """The actuators and the motion in seconds (``physics`` and ``run``)."""
    g = p.add_argument_group("actuators and motion")
    g.add_argument("--catalogue", default=None, metavar="FILE",
                   help="actuator catalogue (docs/CONVENTIONS.md, Section 16; default: the built-in one)")
    g.add_argument("--actuator", action="append", default=[], metavar="jK=NAME",
                   help="fix joint K's actuator to the catalogue's NAME (repeatable)")
    g.add_argument("--duration", default=None, metavar="S", type=arg("--duration"),
                   help="the motion through the task positions, seconds (default: the fastest the actuators allow "
                        "along the replayed path)")
    g.add_argument("--safety-factor", default=None, metavar="F", type=arg("--safety-factor"),
                   help="stall torque over the torque needed (default 1.5)")
    g.add_argument("--speed-fraction", default=None, metavar="F", type=arg("--speed-fraction"),
                   help="share of an actuator's no-load speed the fastest motion may use (default 0.5)")
    g.add_argument("--friction", action="store_true", help="add the catalogue's actuator friction to the torques")
    g.add_argument("--controller", choices=CONTROLLERS, default=DEFAULT_CONTROLLER,
                   help="the servos in the actuated replay: the planned torque fed forward into the position loop "
                        "(feedforward, the default), or the position loop alone (pd: a servo that sags by its "
                        "torque over its stiffness)")


def drive_options(args: argparse.Namespace) -> Any:
    """The :class:`validate.physics.DriveOptions` of parsed arguments."""
    from validate.physics import DriveOptions

    fixed: dict[int, str] = {}
    for item in args.actuator:
        key, sep, name = item.partition("=")
        if not sep or not key.startswith("j") or not key[1:].isascii() or not key[1:].isdigit() or not name:
            raise InputError(f"--actuator {item!r}: expected jK=NAME, such as j3=XM430-W350")
        fixed[int(key[1:])] = name
    return DriveOptions(catalogue=args.catalogue, fixed=fixed, duration=args.duration,
                        safety_factor=args.safety_factor, speed_fraction=args.speed_fraction, friction=args.friction,
                        controller=args.controller)


def _floats3(text: str):
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: expected three numbers x,y,z such as 0,0,-1")
    try:
        return tuple(float(check("--gravity", x)) for x in parts)
    except InputError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {str(exc).split(': ', 1)[-1]}") from None


def add_parser(sub: Any) -> None:
    from binary_hands.commands.embody import add_embody_options

    p = sub.add_parser(
        "physics", help="each candidate built, driven by real actuators and held under gravity",
        description="Builds each selected candidate with its embodiment (RUN/embodiment.json, else the default "
                    "one) and housings sized to its actuators, chooses the actuators from the catalogue by the "
                    "torques the motion needs (inverse dynamics), sweeps MuJoCo's contacts along the motion, "
                    "tracks the motion with the actuators' servos under gravity and holds each task position. "
                    "Writes RUN/models/sim_<id>.xml and scene_<id>.xml (SI units) and RUN/physics.json. Exit 0: "
                    "every candidate passes, 1: a candidate fails (named with the check), 2: bad input.")
    p.add_argument("run_dir", metavar="RUN", help="run directory with task.json and candidates.npz (runs/NAME)")
    add_selection(p, "the candidates with a model in RUN/models")
    p.add_argument("--frames", type=arg("--frames"), default=DEFAULT_FRAMES,
                   help=f"frames per segment of MuJoCo's collision sweep (default {DEFAULT_FRAMES})")
    p.add_argument("--settle", default=DEFAULT_SETTLE, metavar="S", type=arg("--settle"),
                   help=f"hold at the last task position, seconds (default {DEFAULT_SETTLE:g})")
    p.add_argument("--payload", default=None, metavar="KG", type=arg("--payload"),
                   help="point mass at each fingertip (default 0)")
    p.add_argument("--gravity", type=_floats3, default=None, metavar="X,Y,Z", help="gravity direction (default 0,0,-1)")
    p.add_argument("--horizon", default=None, metavar="H", type=arg("--horizon"),
                   help=f"MuJoCo's clearance horizon / length scale (default {DEFAULT_HORIZON:g})")
    p.add_argument("--tol-pos", default=None, metavar="X", type=arg("--tol-pos"),
                   help="tracking tolerance in task units, as run's --tol-pos (default 1e-2 x the task's length "
                        "scale L, the spread of its fingertip positions about their centroid)")
    p.add_argument("--tol-rot", default=None, metavar="RAD", type=arg("--tol-rot"),
                   help="tracking tolerance, radians (default 1e-2)")
    p.add_argument("--rank-by", choices=RANK_METRICS, default=None,
                   help="print the table by clearance (largest first), peak torque or mass (smallest first)")
    add_drive_options(p)
    add_embody_options(p)
    from binary_hands.commands.reports import add_junit

    add_junit(p, checks=("collision", "actuation"))
    p.set_defaults(func=_cmd_physics)


def sim_options(args: argparse.Namespace) -> Any:
    """The :class:`simgen.options.SimOptions` of parsed arguments (``physics`` and ``run``)."""
    from simgen.options import SimOptions

    return SimOptions.make(payload=getattr(args, "payload", None), density=getattr(args, "density", None),
                           gravity=getattr(args, "gravity", None))


def _cmd_physics(args: argparse.Namespace) -> int:
    from binary_hands.commands.embody import embody_options
    from hands_kernel.cli import parse_ids

    ids = parse_ids(args.ids) if args.ids is not None else None
    rep = physics_run(args.run_dir, ids=ids, top=args.top, all=args.all, options=sim_options(args),
                      embody=embody_options(args), drive=drive_options(args), frames=args.frames,
                      settle=args.settle, horizon=args.horizon, tol_pos=args.tol_pos, tol_rot=args.tol_rot)
    print(format_physics(rep, rank_by=args.rank_by))
    print(f"wrote {Path(args.run_dir) / 'physics.json'}")
    return 0 if rep.passed else 1
