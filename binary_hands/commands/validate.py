"""``python -m validate replay | run | regress``: the headless validation commands.

Exit status: 0 every selected candidate passes (``regress``: no example regressed), 1 a
candidate fails (naming candidate, fingertip and position) or an example regressed, 2 bad
input or an unwritable output (one line on stderr), 130 interrupted: ``run`` keeps no partial run
directory; ``replay`` keeps the files it completed (validation.npz, then validation.json, then
the recordings), never a partial one.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from binary_hands import examples as examples_mod
from binary_hands.commands.reports import add_json, add_junit, give_json, give_run, give_suites
from hands_kernel.cli import add_selection, parse_ids, says_on_interrupt
from hands_kernel.errors import InputError
from hands_kernel.limits import arg, nonempty_path
from synth.motion import DEFAULT_FRAMES
from validate.report import MotionFailure, ValidationReport, failing_after
from validate.tolerance import DEFAULT_RELATIVE_TOLERANCE

__all__ = ["add_parsers", "format_validation", "format_run"]

#: Pose projections below this (relative) are the round-off of exactly written poses (~1e-16);
#: above it the input was changed, and the table says so.
PROJECTION_SHOWN = 1e-12
#: Failures printed one by one (validation.json lists up to its own limit).
FAILURES_SHOWN = 20


def _add_tolerance(p) -> None:
    p.add_argument("--tol-pos", metavar="X", default=None, type=arg("--tol-pos"),
                   help=f"position tolerance in task units (default {DEFAULT_RELATIVE_TOLERANCE:g} x the task's "
                        "length scale L: the largest distance of a fingertip position, over all fingertips and "
                        "task positions, from their centroid)")
    p.add_argument("--tol-rot", metavar="Y", default=None, type=arg("--tol-rot"),
                   help=f"orientation tolerance in radians (default {DEFAULT_RELATIVE_TOLERANCE:g})")


def _add_replay_options(p) -> None:
    _add_tolerance(p)
    p.add_argument("--frames", type=arg("--frames"), default=DEFAULT_FRAMES, metavar="N",
                   help=f"frames of the smooth motion between consecutive task positions (default {DEFAULT_FRAMES})")
    p.add_argument("--motion-top", type=arg("--motion-top"), default=16, metavar="K",
                   help="replay the smooth motion (continuity check, path lengths) for the first K candidates "
                        "in rank order (default 16; recorded candidates always)")
    p.add_argument("--record-top", type=arg("--record-top"), default=4, metavar="K",
                   help="write recording.mcap / recording.rrd of the first K candidates (default 4)")
    p.add_argument("--no-record", action="store_true", help="write no recordings")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it shows only on a terminal anyway)")


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "replay", help="replay a run's candidates in MuJoCo and check the fingertip residuals",
        description="For each selected candidate and task position: set the joint angles, run MuJoCo "
                    "kinematics, compare every fingertip site with the task pose. Writes RUN/validation.json "
                    "(and validation.npz). Exit 0: all pass, 1: a candidate fails, 2: bad input.")
    p.add_argument("run_dir", metavar="RUN", help="run directory with task.json and candidates.npz (runs/NAME)")
    add_selection(p, "every stored candidate")
    _add_replay_options(p)
    p.add_argument("--tol-fit", metavar="R", default=None, type=arg("--tol-fit"),
                   help="relative tolerance of fitted candidates (tasks with more than 3 positions; default: 3 x the "
                        "best fit's largest relative residual, at least 1e-9)")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser(
        "run", help="the whole pipeline: synth, simgen and validate in sequence",
        description="Synthesize TASK (or a built-in --example), write the top candidates' MuJoCo models and "
                    "validate every candidate. Without TASK or --example: the built-in "
                    f"'{examples_mod.DEFAULT_EXAMPLE}' example into runs/example-{examples_mod.DEFAULT_EXAMPLE}.")
    p.add_argument("task", nargs="?", metavar="TASK", help="task file (JSON, see CONVENTIONS.md)")
    p.add_argument("--example", metavar="NAME", default=None,
                   help=f"built-in task instead of TASK: {', '.join(examples_mod.names())}")
    p.add_argument("-o", "--output", metavar="DIR", default=None, type=nonempty_path,
                   help="run directory (default runs/<task file stem> or runs/example-<NAME>)")
    p.add_argument("--force", action="store_true", help="replace an existing run directory")
    p.add_argument("--rank-by", metavar="METRIC", default=None, help="ranking metric (synth's default if omitted)")
    p.add_argument("--top", type=arg("--top"), metavar="K", default=None,
                   help="store (and validate) the best K candidates only")
    p.add_argument("--limit", type=arg("--limit"), metavar="N", default=None, help="enumerate at most N candidates")
    p.add_argument("--models-top", type=arg("--models-top"), metavar="K", default=4,
                   help="write MuJoCo models of the best K candidates (default 4)")
    # On by default: a design that self-collides or cannot be held fails `run` (--no-physics: the
    # kinematic replay alone).
    p.add_argument("--physics", action=argparse.BooleanOptionalAction, default=True,
                   help="run the physics checks (self-collision, actuated replay under gravity) on the "
                        "candidates with a model; a failing check fails the run (default on; --no-physics: off)")
    p.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True,
                   help="write RUN/plots/*.png (residuals, ranking metrics, physics; default on)")
    p.add_argument("--embody", action=argparse.BooleanOptionalAction, default=True,
                   help="certify the embodiment of the candidates with a model and search one where the default "
                        "collides, RUN/embodiment.json (default on; --no-embody: the default embodiment)")
    p.add_argument("--payload", default=None, metavar="KG", type=arg("--payload"),
                   help="point mass at each fingertip in the physics checks (default 0)")
    _add_replay_options(p)
    from binary_hands.commands.embody import add_embody_options
    from binary_hands.commands.physics import add_drive_options

    add_drive_options(p)
    add_embody_options(p)
    add_junit(p)
    add_json(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "regress", help="run the built-in examples and compare with the stored baselines",
        description="Runs every built-in example in a temporary directory and compares candidate counts, "
                    "residual bounds and verdicts with the baselines shipped in binary_hands/baselines/<name>.json. "
                    "Exit 1 on a regression.")
    p.add_argument("--examples", metavar="A,B", default=None,
                   help=f"comma-separated examples (default all: {','.join(examples_mod.names())})")
    p.add_argument("--update", action="store_true", help="write the baselines from this run instead of comparing")
    add_junit(p, checks=("kinematic",))
    add_json(p)
    p.set_defaults(func=_cmd_regress)


def _replay_kwargs(args) -> dict:
    return dict(tol_pos=args.tol_pos, tol_rot=args.tol_rot, frames=args.frames, record_top=args.record_top,
                record=not args.no_record, motion_top=args.motion_top, progress=False if args.no_progress else None)


@says_on_interrupt("interrupted: nothing was written (the validation files are put in place together, "
                   "when all are complete)")
def _cmd_replay(args) -> int:
    from validate.replay import replay_run

    ids = parse_ids(args.ids) if args.ids is not None else None
    res = replay_run(args.run_dir, ids=ids, top=args.top, tol_fit=args.tol_fit, **_replay_kwargs(args))
    print(format_validation(res.report))
    for p in res.recordings:
        print(f"recording: {p}")
    print(f"wrote {Path(args.run_dir) / 'validation.json'}")
    return 0 if res.passed else 1


@says_on_interrupt("interrupted: no partial output was kept (the run directory is written only "
                   "when complete)")
def _cmd_run(args) -> int:
    from binary_hands import pipeline

    if args.task is not None and args.example is not None:
        raise InputError(f"give TASK ({args.task}) or --example {args.example}, not both")
    force = args.force
    if args.task is None:
        name = args.example or examples_mod.DEFAULT_EXAMPLE
        ex = examples_mod.get(name)
        out = args.output or f"runs/example-{name}"
        if args.example is None and args.output is None:
            # The embedded default writes the tool's own example directory: rerunning replaces it.
            force = True
            print(f"no TASK or --example given: running the built-in '{name}' example ({ex.description})")
        from synth.task import task_from_dict

        task = task_from_dict(ex.task(), f"example {name}")
    else:
        task = args.task
        out = args.output or f"runs/{Path(args.task).stem}"
    from binary_hands.commands.embody import embody_options
    from binary_hands.commands.physics import drive_options, sim_options

    physics_options = {"options": sim_options(args), "embody": embody_options(args), "drive": drive_options(args)}
    summary = pipeline.run_task(task, out, force=force, rank_by=args.rank_by, top=args.top, limit=args.limit,
                                models_top=args.models_top, physics=args.physics, plots=args.plots, on_stage=print,
                                embody=args.embody, physics_options=physics_options, **_replay_kwargs(args))
    print(format_run(summary))
    give_run(args, summary.run_dir)
    give_json(args, summary.to_json())
    return 0 if summary.passed else 1




def _cmd_regress(args) -> int:
    from binary_hands import pipeline

    names = [n.strip() for n in args.examples.split(",") if n.strip()] if args.examples else None
    if args.examples is not None and not names:
        raise InputError(f"--examples {args.examples!r}: no example named")
    ok, rows = pipeline.regress(names, update=args.update, on_row=lambda row: print(format_regress_row(row)),
                                junit=args.junit is not None)
    if args.junit is not None:
        give_suites(args, [r["suite"] for r in rows])
    give_json(args, {"passed": ok if not args.update else True, "update": args.update,
                     "examples": [{k: v for k, v in r.items() if k != "suite"} for r in rows]})
    if args.update:
        print(f"updated {len(rows)} baseline(s) in {pipeline.BASELINE_DIR}")
        return 0
    bad = [r for r in rows if r["status"] not in ("ok", "updated")]
    if bad:
        for r in bad:
            print(f"REGRESSION {r['example']}: " + "; ".join(r["changes"]), file=sys.stderr)
        print(f"FAIL: {len(bad)} of {len(rows)} example(s) regressed")
        return 1
    print(f"PASS: {len(rows)} example(s) match their baselines")
    return 0


def format_validation(report: ValidationReport, max_rows: int = 12) -> str:
    """A readable table of the report, then the verdict and the failures."""
    tol = report.tolerance
    t = report.task
    lines_ = [
        f"task {t.topology}: {t.fingertips} fingertip(s), {t.positions} positions, {t.joints} joints, "
        f"length scale {t.length_scale:.6g}",
        f"tolerance: position {tol.position:.3g} ({tol.position_relative:.3g} x scale), "
        f"orientation {tol.orientation:.3g} rad",
    ]
    proj = t.pose_projection_error
    if proj > PROJECTION_SHOWN:
        lines_.append(f"input: poses projected onto rigid displacements by up to {proj:.2e} (relative)")
    cands = report.candidates
    if not cands:
        lines_.append("FAIL: no candidates to validate")
        return "\n".join(lines_)
    shown = list(cands[:max_rows])
    extra = failing_after(cands, max_rows, max_rows)
    hdr = f"{'id':>7} {'rank':>5} {'max pos err':>12} {'relative':>10} {'max rot err':>12} {'tip paths':>10}  verdict"
    lines_ += [hdr, "-" * len(hdr)]
    for e in shown + extra:
        path = e.motion.path_length if e.motion is not None else None
        ps = f"{sum(path):10.4g}" if path else f"{'-':>10}"
        lines_.append(
            f"{e.id:>7} {e.rank:>5} {e.max_position_error:12.3e} "
            f"{e.max_position_error / tol.length_scale:10.2e} {e.max_orientation_error:12.3e} {ps}  "
            f"{'pass' if e.passed else 'FAIL'}"
        )
    if len(cands) > len(shown) + len(extra):
        lines_.append(f"... {len(cands) - len(shown) - len(extra)} more candidate(s) (all in validation.json)")
    c = report.counts
    w = report.worst
    if w is not None:
        lines_.append(
            f"worst: position {w.position.value:.3e} (candidate {w.position.id}, fingertip "
            f"{w.position.fingertip}, position {w.position.position}), orientation "
            f"{w.orientation.value:.3e} rad (candidate {w.orientation.id})"
        )
    m = report.motion
    if m is not None and m.candidates_checked:
        lines_.append(f"motion: {m.candidates_checked} candidate(s) replayed through {m.frames_per_segment} "
                      f"frames per segment, joint step bound {m.max_joint_step_bound:.3g} rad")
    for f in report.failures[:FAILURES_SHOWN]:
        if isinstance(f, MotionFailure):
            lines_.append(f"FAIL candidate {f.id}: motion: {f.motion}")
        else:
            lines_.append(
                f"FAIL candidate {f.id} fingertip {f.fingertip} ({f.name}) position {f.position}: "
                f"position error {f.position_error:.3e} (tol {tol.position:.3g}), "
                f"orientation error {f.orientation_error:.3e} rad (tol {tol.orientation:.3g})"
            )
    for mf in (report.model_failures or [])[:FAILURES_SHOWN]:
        for problem in mf.problems:
            lines_.append(f"FAIL candidate {mf.id}: model {mf.path}: {problem}")
    if report.failures_total > FAILURES_SHOWN:
        lines_.append(f"... {report.failures_total - FAILURES_SHOWN} more failure(s) in validation.json")
    verdict = "PASS" if report.passed else "FAIL"
    lines_.append(f"{verdict}: {c.passed} of {c.passed + c.failed} candidate(s) passed")
    return "\n".join(lines_)


def format_run(summary) -> str:
    """The end of ``run``'s output: the validation table, the recordings and the verdict line
    (a :class:`binary_hands.pipeline.RunSummary`)."""
    out = [format_validation(summary.report)]
    if summary.physics is not None:
        from binary_hands.commands.physics import joined_summary, physics_verdict_lines

        out.append(joined_summary(summary.report, summary.physics))
        out.append("\n".join(physics_verdict_lines(summary.physics)))
    out += [f"recording: {p}" for p in summary.recordings]
    out.append(f"{'PASS' if summary.passed else 'FAIL'}: {summary.run_dir} "
               f"({sum(summary.seconds.values()):.2f} s in all)")
    return "\n".join(out)


def format_regress_row(row: dict) -> str:
    """One example of ``regress``: its status, counts and worst residuals, then its changes."""
    n, now = row["example"], row["summary"]
    c = now["candidates"]
    out = [(f"{n:8s} {row['status']:11s} {c['passed']}/{c['stored']} passed (enumerated {c['enumerated']}), "
            f"worst {now['max_position_error'] / now['length_scale']:.2e} x scale, "
            f"{now['max_orientation_error']:.2e} rad ({row['seconds']:.1f} s)")]
    out += [f"  {n}: {ch}" for ch in row["changes"]]
    return "\n".join(out)
