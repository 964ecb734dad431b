"""Physical validation of candidates in MuJoCo: built, driven, held.

Each selected candidate is checked as the hand a designer would build (docs/method.md, Sections 13
and 14):

- **Built.** Its embodiment is the one ``embodiment.json`` chose for it (:mod:`embody`; the default,
  common-normal one where the run has none). The housings are grown to hold the actuators below
  (:mod:`drive.mounts`), and the embodiment with those housings is certified again along the whole
  motion (:func:`embody.sweep.certify`); where the bigger housings collide, the search runs again
  with them (:func:`embody.search.search`). MuJoCo then sweeps the built model along the motion
  (``frames`` per segment, ``mj_collision`` on the model's explicit contact pairs with a margin of
  ``horizon`` L): the contacts it finds, and the smallest clearance.
- **Driven.** An actuator per joint is chosen from the catalogue (:mod:`drive.catalogue`; the
  built-in one or ``--catalogue``) by the torques the motion needs by inverse dynamics, repeated
  until the actuators' own masses change the choice no more (:func:`drive.assign.assign_actuators`).
  The motion runs in seconds: the fastest within the actuators' speeds, or ``duration`` seconds.
- **Held.** Position servos with the actuators' figures track that motion under gravity (with the
  ``payload`` at each fingertip), their set-points interpolated at every physics step, then hold
  each task position for ``settle`` seconds: the fingertip error after settling is the tracking
  error, and a servo at its stall torque is saturated. ``mj_inverse`` at each task position gives
  the holding torques (gravity and payload).

A candidate passes when no checked pair touches along the motion (certified and in MuJoCo), every
joint is drivable by its actuator, no servo saturates, and every fingertip tracks within the
tolerances: ``1e-2 L`` and ``1e-2`` rad (a servo holding against gravity sags by its torque over its
stiffness, ``kp = stall / 0.05 rad``, so a drivable design, whose torques stay below two thirds of
stall, sags by under 0.033 rad times its lever).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hands_kernel.checks import number
from hands_kernel.errors import InputError
from hands_kernel.limits import MAX_PHYSICS_STEPS, CostError, check_cost
from synth.motion import check_frames

if TYPE_CHECKING:  # for annotations only
    import mujoco

    from drive.assign import Assignment
    from embody.report import EmbodyOptions
    from simgen.options import SimOptions
    from simgen.sim import SimModel

from validate.contacts import DEFAULT_FRAMES, DEFAULT_HORIZON, CollisionResult, collision_sweep
from validate.servo import DEFAULT_CONTROLLER, DEFAULT_SETTLE, ActuationResult, actuated_replay

__all__ = [
    "PhysicsTolerance", "Built", "CandidatePhysics", "PhysicsReport", "check_physics", "physics_run",
    "PhysicsResult", "write_physics", "rank_candidates", "ranking", "RANK_METRICS", "PHYSICS_FILES",
    "DriveOptions", "DEFAULT_TRACK_POSITION", "DEFAULT_TRACK_ORIENTATION",
]

#: Relative tracking tolerances (module docstring).
DEFAULT_TRACK_POSITION = 1e-2
DEFAULT_TRACK_ORIENTATION = 1e-2
#: Rounds of growing the housings to the actuators and choosing the actuators again: the second
#: round sees the housings the first chose, and a third change is reported, not chased.
MOUNT_ROUNDS = 3
#: The files of one physics check, replaced as a group (no earlier model stays beside a new report).
PHYSICS_FILES = ("physics.json", "models/sim_*.xml", "models/sim_*.urdf", "models/scene_*.xml")


@dataclass(frozen=True)
class PhysicsTolerance:
    """Tracking tolerances: ``position`` metres (``--tol-pos`` gives it in task units), ``orientation`` radians."""

    position: float
    orientation: float

    def to_dict(self) -> dict:
        return {"position": self.position, "position_unit": "m", "orientation": self.orientation,
                "rule": "no checked pair of parts touches along the motion (certified and in MuJoCo), every joint "
                        "drivable by its actuator, no servo saturated, and every fingertip within both tracking "
                        "tolerances at every task position after settling"}


@dataclass(frozen=True)
class DriveOptions:
    """How the hand is driven: ``catalogue`` (a file, ``None``: the built-in one), ``fixed``
    ``{joint: actuator name}``, ``duration`` (s, ``None``: the fastest motion), ``safety_factor``,
    ``speed_fraction`` (of each actuator's no-load speed, for the fastest motion), ``friction``,
    ``controller`` (:data:`CONTROLLERS`, the servos of the actuated replay)."""

    catalogue: str | None = None
    fixed: dict[int, str] = field(default_factory=dict)
    duration: float | None = None
    safety_factor: float | None = None
    speed_fraction: float | None = None
    friction: bool = False
    controller: str = DEFAULT_CONTROLLER

    def to_dict(self) -> dict:
        return {"catalogue": self.catalogue or "built-in", "fixed": {f"j{k}": v for k, v in self.fixed.items()},
                "duration_s": self.duration, "safety_factor": self.safety_factor,
                "speed_fraction": self.speed_fraction, "friction": self.friction, "controller": self.controller}


@dataclass(frozen=True, eq=False)
class Built:
    """The hand as built for the checks: the embodiment (its name, certificate with the actuators'
    housings, and the default's and the search's clearances from ``embodiment.json``), the
    actuators' assignment and the motion."""

    embodiment: str
    certified_clearance: float  # metres, the embodiment with the actuators' housings
    closest_parts: tuple[str, str]
    frame: int
    default_clearance: float | None
    searched_clearance: float | None
    researched: bool
    assignment: Assignment
    rounds: int

    def to_dict(self) -> dict:
        a = self.assignment
        return {
            "embodiment": {"used": self.embodiment, "certified_clearance": self.certified_clearance,
                           "closest_parts": list(self.closest_parts), "frame": self.frame,
                           "default_clearance": self.default_clearance,
                           "searched_clearance": self.searched_clearance,
                           "searched_again_for_the_actuators": self.researched},
            "drive": {"drivable": a.drivable, "message": a.message, "converged": a.converged, "passes": a.passes,
                      "settled_by": a.settled_by, "rounds": self.rounds, "duration_s": a.plan.duration,
                      "hand_mass_kg": a.hand_mass, "actuator_mass_kg": a.actuator_mass,
                      "motion": a.plan.to_dict(), "joints": [c.to_dict() for c in a.joints]},
        }


@dataclass(frozen=True, eq=False)
class CandidatePhysics:
    id: int
    built: Built
    collision: CollisionResult
    actuation: ActuationResult
    failures: tuple  # check names that failed

    @property
    def passed(self) -> bool:
        return not self.failures

    @property
    def peak_torque(self) -> float:
        """The largest required torque over the joints and the motion, by inverse dynamics (N m; 0
        without joints): what the actuators are sized for, apart from the servos' tracking."""
        return float(self.built.assignment.torques.peak_torque.max(initial=0.0))

    @property
    def min_clearance(self) -> float:
        """The smaller of the certified clearance and MuJoCo's (metres)."""
        return float(min(self.built.certified_clearance, self.collision.min_clearance))

    def to_dict(self) -> dict:
        c, a = self.collision, self.actuation
        return {
            "id": self.id,
            **self.built.to_dict(),
            "self_collision": c.self_collision,
            "first_contact": c.first_contact,
            "contact_frames": list(c.contact_frames),
            "min_clearance": self.min_clearance,
            "mujoco_clearance": c.min_clearance,
            "clearance_is_bound": c.clearance_is_bound,
            "closest": list(c.closest),
            "holding_torque": a.holding_torque.tolist(),
            "peak_actuator_force": a.peak_actuator_force.tolist(),
            "force_limit": a.force_limit.tolist(),
            "saturated": [int(j) for j in np.flatnonzero(a.saturated)],
            "controller": a.controller,
            "tracking_error": [{"position": a.tracking_position[m].tolist(),
                                "orientation": a.tracking_orientation[m].tolist()}
                               for m in range(a.tracking_position.shape[0])],
            "path_error": a.path_error,
            "settling_time": a.settling_time if np.isfinite(a.settling_time) else None,
            "failures": list(self.failures),
            "passed": self.passed,
        }


@dataclass
class PhysicsReport:
    candidates: list
    tolerance: PhysicsTolerance
    settings: dict
    timings: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.candidates)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "tolerance": self.tolerance.to_dict(), "settings": self.settings,
                "ranking": ranking(self.candidates), "candidates": [c.to_dict() for c in self.candidates]}


#: Physics orderings of checked candidates (they need the physics: not synth ranking metrics).
RANK_METRICS = ("clearance", "peak_torque", "mass")


def _metric(c: CandidatePhysics, metric: str) -> float:
    if metric == "clearance":
        return c.min_clearance
    if metric == "peak_torque":
        return c.peak_torque
    return float(c.built.assignment.hand_mass)


def rank_candidates(candidates: Sequence[CandidatePhysics], metric: str) -> list:
    """``candidates`` best first: largest clearance, smallest peak torque, or lightest hand
    (actuators included); ties keep the given (synth rank) order. :class:`InputError` otherwise."""
    if metric not in RANK_METRICS:
        raise InputError(f"--rank-by {metric!r}: unknown physics metric (known: {', '.join(RANK_METRICS)})")
    sign = -1.0 if metric == "clearance" else 1.0
    return sorted(candidates, key=lambda c: sign * _metric(c, metric))


def ranking(candidates: Sequence[CandidatePhysics]) -> dict:
    """``physics.json``'s ``ranking`` block: for each of :data:`RANK_METRICS` the ids best first and
    the values in that order (metres, N m, kg)."""
    out = {}
    for metric in RANK_METRICS:
        ordered = rank_candidates(candidates, metric)
        out[metric] = {"ids": [c.id for c in ordered], "values": [_metric(c, metric) for c in ordered],
                       "order": "descending" if metric == "clearance" else "ascending"}
    return out


# --------------------------------------------------------------------------------------------
def _build_hand(task, axes, angles, opt: SimOptions, emb, cid: int, fingerprint: str, cache: dict):
    """``build(actuators)`` for the assignment: the compiled model with those actuators (cached)."""
    from simgen.model import ModelError
    from simgen.options import task_unit
    from simgen.sim import compile_sim, sim_model

    def build(actuators):
        key = (tuple(a.name for a in actuators), id(emb[0]))
        if key not in cache:
            sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles, options=opt,
                            unit=task_unit(task), scale=task.length_scale, name=f"sim_{cid}",
                            fingerprint=fingerprint, embodiment=emb[0], actuators=actuators)
            try:
                model = compile_sim(sim.xml)
            except ModelError as exc:
                raise InputError(f"candidate {cid}: the simulation model of this {sim.scale:.3g} m hand cannot be "
                                 f"built ({exc}); MuJoCo's limits on masses and inertias rule out such a hand with "
                                 f"these options") from None
            cache[key] = (model, sim)
        return cache[key]

    return build


def _check_one(task, cand, cid: int, axes, angles, opt: SimOptions, embody_opt: EmbodyOptions,
               drive_opt: DriveOptions, entry, tol: PhysicsTolerance, frames: int, horizon: float,
               settle: float, catalogue) -> tuple[CandidatePhysics, SimModel, mujoco.MjModel]:
    from drive.assign import assign_actuators
    from drive.mounts import mounted_embodiment
    from embody.model import default_embodiment, design_of
    from embody.parts import embodiment_parts
    from embody.search import search
    from embody.sweep import certify
    from hands_kernel.identity import design_fingerprint
    from simgen.engine import watched
    from simgen.options import task_unit, unit_factor

    f = unit_factor(task_unit(task))
    design = design_of(task.topology, axes, angles, task.reference_poses, task.poses, task.length_scale)
    if entry is not None:
        emb0, default_c, searched_c = entry
    else:
        radii = embody_opt.radii(task.length_scale)
        emb0 = default_embodiment(design, radii, embody_opt.min_housing * radii.housing)
        default_c = searched_c = None
    fp = design_fingerprint(axes, angles, task.topology.notation, task.content_hash)
    holder = [emb0]
    cache: dict = {}
    build = _build_hand(task, axes, angles, opt, holder, cid, fp, cache)
    kw: dict[str, Any] = dict(duration=drive_opt.duration, fixed=drive_opt.fixed, friction=drive_opt.friction)
    if drive_opt.safety_factor is not None:
        kw["safety_factor"] = drive_opt.safety_factor
    if drive_opt.speed_fraction is not None:
        kw["speed_fraction"] = drive_opt.speed_fraction
    researched = False
    rounds = 0
    emb = emb0
    with watched() as unstable:
        while True:
            rounds += 1
            assignment = assign_actuators(build, angles, catalogue, same_path=True, **kw)
            mounted = mounted_embodiment(emb, assignment.actuators, f)
            _, parts, pairs = embodiment_parts(design, mounted, bool(np.all(np.isfinite(mounted.bend))) and
                                               bool(len(mounted.bend)))
            cert = certify(design, parts, pairs, mounted.t_in, embody_opt.frames)
            if cert.clearance <= 0 and embody_opt.search != "none" and not researched:
                res = search(design, mounted, embody_opt.search_options(design.scale, f))
                researched = True
                if res.certificate.clearance > cert.clearance:
                    emb = res.embodiment
                    holder[0] = emb
                    cache.clear()
                    if rounds < MOUNT_ROUNDS:
                        continue
                    cert, parts = res.certificate, res.parts
            break
        model, sim = build(assignment.actuators)
        col = collision_sweep(model, sim, angles, frames, horizon)
        act = actuated_replay(model, sim, assignment.plan.trajectory, task.poses, tol.position, settle,
                              drive_opt.controller)
    if unstable:
        raise InputError(f"{cand.source}: candidate {cid}: MuJoCo could not simulate it ({unstable[0]}): with "
                         f"these options (--density, --payload, radii, --gravity) it cannot be integrated")
    i, j = cert.pair
    closest = (parts.name[i], parts.name[j]) if i >= 0 else ("", "")
    built = Built(emb.name, cert.clearance * f, closest, int(round(cert.phase * embody_opt.frames)),
                  default_c, searched_c, researched, assignment, rounds)
    fails = []
    if cert.clearance <= 0 or col.self_collision:
        fails.append("self_collision")
    if not assignment.drivable:
        fails.append("not_drivable")
    if act.saturated.any():
        fails.append("force_limit")
    if (act.tracking_position > tol.position).any() or (act.tracking_orientation > tol.orientation).any():
        fails.append("tracking")
    return CandidatePhysics(int(cid), built, col, act, tuple(fails)), sim, model


def physics_run(run_dir: str | Path, *, write: bool = True, **options) -> PhysicsReport:
    """Physics checks of a run's candidates (:func:`check_physics`, with its ``options``); writes
    ``models/sim_<id>.xml``, ``sim_<id>.urdf``, ``scene_<id>.xml`` and ``physics.json``
    (``write=False``: nothing)."""
    result = check_physics(run_dir, **options)
    if write:
        write_physics(run_dir, result)
    return result.report


@dataclass
class PhysicsResult:
    """What :func:`check_physics` found: the report, and the files it would write ``(path, text)``
    (the simulation and scene models of every candidate checked)."""

    report: PhysicsReport
    files: list[tuple[Path, str]]


def write_physics(run_dir: str | Path, result: PhysicsResult) -> None:
    """Put ``result``'s model files and ``physics.json`` into the run directory, in one commit
    (:class:`hands_kernel.outputs.Outputs`: all of them or none, replacing every file of an
    earlier physics check)."""
    from hands_kernel.outputs import Outputs
    from hands_kernel.rundir import PHYSICS, RunDir

    run = RunDir.open(run_dir)
    with Outputs(run.path, owns=PHYSICS_FILES, shown=run_dir) as out:
        for path, text in result.files:
            out.write_text(path, text)
        out.write_json(out / PHYSICS, result.report.to_dict())


def check_physics(run_dir: str | Path, *, ids: Iterable[int] | None = None, top: int | None = None,
                  all: bool = False, options: SimOptions | None = None, embody: EmbodyOptions | None = None,
                  drive: DriveOptions | None = None, frames: int = DEFAULT_FRAMES,
                  settle: float = DEFAULT_SETTLE, horizon: float | None = None, tol_pos: str | float | None = None,
                  tol_rot: str | float | None = None) -> PhysicsResult:
    """Physics checks of a run's candidates, writing nothing (:func:`write_physics` does).
    Selection as ``binary-hands models`` (default: the candidates with a model in ``RUN/models``,
    else the best one). Reads ``task.json``, ``candidates.npz``, ``embodiment.json`` (where the
    run has one) and the model folder's names: the pipeline runs it beside the replay."""
    import mujoco

    from drive.catalogue import load_catalogue
    from embody.files import load_embodiments
    from embody.report import EmbodyOptions
    from hands_kernel.rundir import RunDir
    from simgen.options import SimOptions, task_unit, unit_factor
    from simgen.sim import scene_xml
    from simgen.urdf import urdf_from_model
    from synth.task import load_task
    from validate.replay import verify_designs

    run_dir = Path(run_dir)
    frames = check_frames(frames)
    horizon = DEFAULT_HORIZON if horizon is None else number("--horizon", horizon)
    opt = options if options is not None else SimOptions.make()
    embody_opt = embody if embody is not None else EmbodyOptions()
    drive_opt = drive if drive is not None else DriveOptions()
    settle = number("--settle", settle)
    tol_rot = DEFAULT_TRACK_ORIENTATION if tol_rot is None else number("--tol-rot", tol_rot)
    tol_pos = None if tol_pos is None else number("--tol-pos", tol_pos)
    run = RunDir.open(run_dir).load(load_task)
    task, cands = run.task, run.candidates
    catalogue = load_catalogue(drive_opt.catalogue)
    if ids is None and top is None and not all:
        have = sorted((run_dir / "models").glob("cand_*.xml"))
        if not have:
            raise InputError(f"{run_dir / 'models'}: no candidate models (cand_<id>.xml); run binary-hands models "
                             f"{run_dir} first or select candidates with --ids/--top/--all")
        ids = [int(p.stem.split("_")[1]) for p in have]
    rows = run.select(ids, top, all, default_top=1).rows
    unit = task_unit(task)
    L = task.length_scale
    tol = PhysicsTolerance((DEFAULT_TRACK_POSITION * L if tol_pos is None else tol_pos) * unit_factor(unit),
                           tol_rot)
    # What replay checks, first: a design that does not reach its task is not simulated.
    verify_designs(run, rows, "physics")
    entries = load_embodiments(run, rows)
    if drive_opt.duration is not None:
        check_cost(f"--duration {drive_opt.duration:g}", int(drive_opt.duration / opt.timestep) * task.position_count,
                   MAX_PHYSICS_STEPS, "MuJoCo steps")
    out, files = [], []
    t0 = time.perf_counter()
    sel_axes, sel_angles = cands.axes_of(rows)
    for r, axes, angles in zip(rows, sel_axes, sel_angles):
        cid = int(cands.ids[r])
        try:
            checked, sim, model = _check_one(task, cands, cid, axes, angles, opt, embody_opt, drive_opt,
                                             entries.get(cid), tol, frames, horizon, settle, catalogue)
        except CostError as exc:  # a simulation of this candidate over the step limit
            raise InputError(f"candidate {cid} ({task.length_scale * unit_factor(unit):.3g} m hand): {exc}") from None
        out.append(checked)
        # The scene's floor goes below the lowest point of the hand at any task position.
        stem = run.model_path(cid).stem.split("_", 1)[1]
        up = -np.asarray(opt.gravity)
        d = mujoco.MjData(model)
        lowest = np.inf
        for m in range(model.nkey):
            mujoco.mj_resetDataKeyframe(model, d, m)
            mujoco.mj_kinematics(model, d)
            lowest = min(lowest, float(((d.geom_xpos - np.abs(model.geom_rbound)[:, None] * up) @ up).min()))
        files.append((run.model_path(cid, kind="sim"), sim.xml))
        speeds = [a.no_load_speed for a in checked.built.assignment.actuators]
        files.append((run.model_path(cid, kind="sim", suffix=".urdf"), urdf_from_model(model, f"sim_{stem}", speeds)))
        files.append((run.model_path(cid, kind="scene"), scene_xml(f"sim_{stem}.xml", sim, lowest)))
    settings = dict(frames=frames, settle_s=settle, horizon=horizon, unit=unit, options=opt.to_dict(),
                    embodiment=embody_opt.to_dict(), drive=drive_opt.to_dict(), catalogue=catalogue.where,
                    task_hash=task.content_hash)
    return PhysicsResult(PhysicsReport(out, tol, settings, {"seconds": time.perf_counter() - t0}), files)
