"""Physical validation of candidates in MuJoCo (issue 13): self-collision, actuated replay, holding torques.

Each selected candidate gets its simulation-ready model (:func:`simgen.sim.sim_model`, SI units),
written to ``RUN/models/sim_<id>.xml`` with ``scene_<id>.xml`` beside it, and then:

- **Self-collision sweep.** The smooth motion (:func:`synth.motion.motion_angles`, ``frames``
  per segment) is replayed kinematically; at every frame ``mj_collision`` lists the contacts between
  the candidate's own bodies (parent-child pairs filtered by MuJoCo, siblings excluded by the
  model). For the sweep only, every contact gets a margin of ``horizon = clearance_horizon * L``
  (MuJoCo's contact override), so that MuJoCo also reports each pair closer than the horizon with its signed distance:
  ``dist < 0`` is a penetration, the smallest ``dist`` over the motion is the clearance. Pairs
  farther apart than the horizon cannot set the minimum unless none is nearer; then the clearance
  is reported as the horizon (a lower bound, flagged ``clearance_is_bound``).
- **Actuated replay under gravity** (``mj_step``). Starting at keyframe ``pos1``, position servos
  hold each task position for ``settle`` seconds and move along the smooth motion, ``duration``
  seconds per segment, with ``payload`` kg at each fingertip. At the end of each hold the fingertip
  pose error against the task (metres, radians) is the tracking error; the settling time is the
  time into the hold after which the position error stays within tolerance.
- **Holding torque** per joint at each task position: ``mj_inverse`` at the keyframe with zero
  velocity and acceleration, i.e. gravity plus payload (N m).

Default tolerances (:class:`PhysicsTolerance`): tracking position ``1e-2 L`` and orientation
``1e-2`` rad. A servo of stiffness ``kp = 400 W`` sags by ``tau / kp <= 1 / 400`` rad under the
hand's own weight ``W``; over a lever of up to ``~2 L`` that is ``5e-3 L``, so a design that can be
held passes with a factor 2, while one whose servos saturate or that collides misses by far more.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from hands_kernel.checks import number
from hands_kernel.errors import InputError
from hands_kernel.limits import MAX_PHYSICS_STEPS, check_cost
from synth import dq
from synth.motion import check_frames, motion_angles

if TYPE_CHECKING:  # for annotations only
    import mujoco

    from simgen.options import SimOptions
    from simgen.sim import SimModel

__all__ = [
    "PhysicsTolerance", "CollisionResult", "ActuationResult", "CandidatePhysics", "PhysicsReport",
    "collision_sweep", "holding_torques", "actuated_replay", "check_candidate", "check_physics",
    "physics_run", "PhysicsResult", "write_physics",
    "rank_candidates", "ranking", "RANK_METRICS", "DEFAULT_FRAMES", "DEFAULT_DURATION", "DEFAULT_SETTLE",
    "DEFAULT_HORIZON",
]

#: Frames per segment of the swept motion (the issue asks for at least 60).
DEFAULT_FRAMES = 60
#: Seconds per segment of the actuated motion, and seconds each task position is held, in units
#: of the hand's pendulum time sqrt(L / g): inertial torques of a motion of duration T scale as
#: m L^2 / T^2 = W (L / g) / T^2, so 2 sqrt(L / g) keeps them to ~10 W (a joint swinging 2 rad
#: with inertia up to ~4 m L^2), within the force limit of 50 W, for a hand of any size. The servo
#: time constant is damping / kp = T / 40 (simgen.options; 3.5 ms on the paper's 19 cm hand, up
#: to twice that at the joints that carry the rest of the hand), so the hold of half a pendulum
#: time is 20 such time constants of settling at any size.
DEFAULT_DURATION = 2.0
DEFAULT_SETTLE = 0.5
#: Clearance horizon relative to the length scale (see the module docstring): pairs nearer than a
#: tenth of the hand's size are measured; a larger horizon makes MuJoCo's narrow phase test
#: every pair of the hand at every frame (0.5: 5x the cost of the s = 4 sweep).
DEFAULT_HORIZON = 0.1
#: Set-point updates per segment of the actuated motion (a 60-sample digital servo per segment).
CONTROL_SAMPLES = 60
#: Relative tracking tolerances (see the module docstring).
DEFAULT_TRACK_POSITION = 1e-2
DEFAULT_TRACK_ORIENTATION = 1e-2
#: An actuator is at its limit when its force reaches this fraction of the limit: MuJoCo clamps
#: the force exactly at the limit, so a saturated servo shows the limit to rounding.
SATURATION = 1.0 - 1e-9


@dataclass(frozen=True)
class PhysicsTolerance:
    """Tracking tolerances: ``position`` metres (``--tol-pos`` gives it in task units), ``orientation`` radians."""

    position: float
    orientation: float

    def to_dict(self) -> dict:
        return {"position": self.position, "position_unit": "m", "orientation": self.orientation,
                "rule": "no self-contact along the motion, no saturated actuator, and every fingertip within "
                        "both tracking tolerances at every task position after settling"}


@dataclass(frozen=True)
class CollisionResult:
    frames: int
    contact_frames: tuple  # frames (0-based) with at least one penetrating contact
    first_contact: dict | None  # {"frame", "bodies": [a, b], "geoms": [a, b], "depth"}
    min_clearance: float  # metres; negative: the deepest penetration
    clearance_is_bound: bool
    closest_bodies: tuple

    @property
    def self_collision(self) -> bool:
        return bool(self.contact_frames)


@dataclass(frozen=True)
class ActuationResult:
    tracking_position: np.ndarray  # (M, b) metres
    tracking_orientation: np.ndarray  # (M, b) radians
    settling_time: np.ndarray  # (M,) seconds, inf if never settled
    peak_actuator_force: np.ndarray  # (J,) N m, joint-index order
    force_limit: float
    saturated: np.ndarray  # (J,) bool
    holding_torque: np.ndarray  # (M, J) N m
    steps: int


@dataclass(frozen=True)
class CandidatePhysics:
    id: int
    collision: CollisionResult
    actuation: ActuationResult
    failures: tuple  # check names that failed

    @property
    def passed(self) -> bool:
        return not self.failures

    @property
    def peak_torque(self) -> float:
        """The largest peak actuator torque over the joints (N m; 0 for a hand without joints)."""
        return float(self.actuation.peak_actuator_force.max(initial=0.0))

    def to_dict(self) -> dict:
        c, a = self.collision, self.actuation
        return {
            "id": self.id,
            "self_collision": c.self_collision,
            "first_contact": c.first_contact,
            "contact_frames": list(c.contact_frames),
            "min_clearance": c.min_clearance,
            "clearance_is_bound": c.clearance_is_bound,
            "closest_bodies": list(c.closest_bodies),
            "holding_torque": a.holding_torque.tolist(),
            "peak_actuator_force": a.peak_actuator_force.tolist(),
            "force_limit": a.force_limit,
            "saturated": [int(j) for j in np.flatnonzero(a.saturated)],
            "tracking_error": [{"position": a.tracking_position[m].tolist(),
                                "orientation": a.tracking_orientation[m].tolist()}
                               for m in range(len(a.settling_time))],
            "settling_time": [float(x) if np.isfinite(x) else None for x in a.settling_time],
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


#: Physics orderings of checked candidates. They need MuJoCo (a sweep, a dynamic replay), so they
#: are orderings of a physics report, not synth ranking metrics computed at solve time.
RANK_METRICS = ("clearance", "peak_torque")


def rank_candidates(candidates: Sequence[CandidatePhysics], metric: str) -> list:
    """``candidates`` (:class:`CandidatePhysics`) best first: by minimum clearance over the motion,
    largest first (``clearance``), or by the largest peak actuator torque, smallest first
    (``peak_torque``); ties keep the given (synth rank) order. :class:`InputError` for another metric."""
    if metric == "clearance":
        return sorted(candidates, key=lambda c: -c.collision.min_clearance)
    if metric == "peak_torque":
        return sorted(candidates, key=lambda c: c.peak_torque)
    raise InputError(f"--rank-by {metric!r}: unknown physics metric (known: {', '.join(RANK_METRICS)})")


def ranking(candidates: Sequence[CandidatePhysics]) -> dict:
    """``physics.json``'s ``ranking`` block: for each of :data:`RANK_METRICS` the ids best first and
    the metric's values in that order (metres, N m)."""
    out = {}
    for metric in RANK_METRICS:
        ordered = rank_candidates(candidates, metric)
        out[metric] = {"ids": [c.id for c in ordered],
                       "values": [c.collision.min_clearance if metric == "clearance" else c.peak_torque
                                  for c in ordered],
                       "order": "descending" if metric == "clearance" else "ascending"}
    return out


# --------------------------------------------------------------------------------------------
def collision_sweep(model: mujoco.MjModel, sim: SimModel, angles: npt.ArrayLike,
                    frames: int = DEFAULT_FRAMES, horizon: float | None = None) -> CollisionResult:
    """Self-collision along the smooth motion of a compiled simulation model (``sim``: its
    :class:`simgen.sim.SimModel`; ``angles`` ``(M, J)`` joint-index order)."""
    import mujoco

    H = (DEFAULT_HORIZON if horizon is None else horizon) * sim.scale
    _, qpos, _ = motion_angles(angles, frames)
    adr = sim.qpos_address
    # The margin goes in through MuJoCo's contact override: per-geom margins written after
    # compilation are ignored by the mid-phase (its bounding boxes were built with the compiled
    # margins). The override also replaces solver parameters, which a kinematic sweep never uses.
    saved = model.opt.o_margin, model.opt.enableflags
    model.opt.o_margin = H
    model.opt.enableflags = saved[1] | mujoco.mjtEnableBit.mjENBL_OVERRIDE
    d = mujoco.MjData(model)
    contact_frames: list[int] = []
    first: dict[str, object] | None = None
    best = np.inf
    best_pair: tuple[str, ...] = ()
    try:
        for f, q in enumerate(qpos):
            d.qpos[adr] = q
            mujoco.mj_kinematics(model, d)
            mujoco.mj_collision(model, d)
            n = d.ncon
            if not n:
                continue
            dist = d.contact.dist[:n]
            i = int(np.argmin(dist))
            if dist[i] < best:
                best = float(dist[i])
                g1, g2 = d.contact.geom1[i], d.contact.geom2[i]
                best_pair = (model.body(model.geom_bodyid[g1]).name, model.body(model.geom_bodyid[g2]).name)
            if dist[i] < 0:
                contact_frames.append(f)
                if first is None:
                    g1, g2 = int(d.contact.geom1[i]), int(d.contact.geom2[i])
                    first = {"frame": f, "bodies": [model.body(model.geom_bodyid[g1]).name,
                                                    model.body(model.geom_bodyid[g2]).name],
                             "geoms": [model.geom(g1).name, model.geom(g2).name], "depth": float(-dist[i])}
    finally:
        model.opt.o_margin, model.opt.enableflags = saved
    bound = not np.isfinite(best)
    return CollisionResult(len(qpos), tuple(contact_frames), first, float(H if bound else best), bound, best_pair)


def holding_torques(model: mujoco.MjModel, sim: SimModel) -> np.ndarray:
    """``(M, J)`` static joint torques holding each keyframe against gravity (and payload), N m."""
    import mujoco

    d = mujoco.MjData(model)
    J = len(sim.joint_order)
    out = np.zeros((model.nkey, J))
    dof = np.array([model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")]
                    for k in range(J)], dtype=int)
    for m in range(model.nkey):
        mujoco.mj_resetDataKeyframe(model, d, m)
        d.qvel[:] = 0.0
        d.qacc[:] = 0.0
        mujoco.mj_inverse(model, d)
        out[m] = d.qfrc_inverse[dof]
    return out


def actuated_replay(model: mujoco.MjModel, sim: SimModel, angles: np.ndarray, targets: np.ndarray,
                    tol: PhysicsTolerance, duration: float = DEFAULT_DURATION,
                    settle: float = DEFAULT_SETTLE,
                    control_rate: int = CONTROL_SAMPLES) -> ActuationResult:
    """Servo-track the smooth motion under gravity with ``mj_step``; ``targets`` ``(b, M, 8)`` in
    the task's unit (converted with ``sim.unit``); ``duration`` and ``settle`` in seconds.

    The set-point is updated ``control_rate`` times per segment (and as often while holding) and
    held in between (a digital servo); the physics runs at the model's timestep underneath.
    """
    import mujoco

    dt = model.opt.timestep
    sub, seg, hold = _schedule(dt, duration, settle, control_rate)
    _, qpos, _ = motion_angles(angles, seg)
    M, J = len(angles), len(sim.joint_order)
    b = targets.shape[0]
    sites = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"tip{i + 1}") for i in range(b)], int)
    tR, tt = dq.to_rotation_translation(np.swapaxes(targets, 0, 1))  # (M, b, 3, 3), (M, b, 3)
    tt = tt * sim.unit
    # Contacts off: the sweep judges collisions; here a colliding design must still show its
    # servo and tracking figures instead of contact forces fighting the servos.
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONTACT
    try:
        return _replay(model, sim, qpos[:, list(sim.joint_order)], seg, hold, sub, sites, tR, tt, tol, M, J, b, dt)
    finally:
        model.opt.disableflags = saved


def _schedule(dt: float, duration: float, settle: float, control_rate: int = CONTROL_SAMPLES) -> tuple[int, int, int]:
    """Physics steps per control period, control periods per segment and per hold."""
    sub = max(1, int(round(duration / control_rate / dt)))
    seg = max(1, int(round(duration / (sub * dt))))
    hold = max(1, int(round(settle / (sub * dt))))
    return sub, seg, hold


def replay_steps(model: mujoco.MjModel, positions: int, duration: float, settle: float) -> int:
    """MuJoCo steps of :func:`actuated_replay` through ``positions`` task positions."""
    sub, seg, hold = _schedule(float(model.opt.timestep), duration, settle)
    return ((positions - 1) * seg + positions * hold) * sub


def _replay(model, sim, ctrl, seg, hold, sub, sites, tR, tt, tol, M, J, b, dt):
    import mujoco

    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    mujoco.mj_forward(model, d)
    act = np.zeros(J)  # peak |force| per actuator (actuators are in qpos order)
    track_p, track_r, settle_t = np.zeros((M, b)), np.zeros((M, b)), np.full(M, np.inf)
    step = mujoco.mj_step

    def period(c):
        # A servo's force peaks right after its set-point moves (largest lag), so it is read after
        # the first physics step of the period as well as at its end.
        d.ctrl[:] = c
        step(model, d)
        np.maximum(act, np.abs(d.actuator_force), out=act)
        if sub > 1:
            step(model, d, sub - 1)
            np.maximum(act, np.abs(d.actuator_force), out=act)

    for m in range(M):
        if m:  # move along segment m-1 -> m
            for c in ctrl[(m - 1) * seg + 1: m * seg + 1]:
                period(c)
        last_bad = -1
        for h in range(hold):
            period(ctrl[m * seg])
            mujoco.mj_kinematics(model, d)
            if np.linalg.norm(d.site_xpos[sites] - tt[m], axis=-1).max(initial=0.0) > tol.position:
                last_bad = h
        track_p[m] = np.linalg.norm(d.site_xpos[sites] - tt[m], axis=-1)
        R = d.site_xmat[sites].reshape(-1, 3, 3)
        rel = np.einsum("bji,bjk->bik", tR[m], R)
        track_r[m] = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
        if last_bad < hold - 1:
            settle_t[m] = (last_bad + 1) * sub * dt
    peak = np.zeros(J)
    peak[list(sim.joint_order)] = act
    limit = float(model.actuator_forcerange[0, 1]) if model.nu else math.inf
    steps = ((M - 1) * seg + M * hold) * sub
    return ActuationResult(track_p, track_r, settle_t, peak, limit, peak >= SATURATION * limit,
                           holding_torques(model, sim), steps)


def check_candidate(cid: int, sim: SimModel, model: mujoco.MjModel, angles: np.ndarray,
                    targets: np.ndarray, tol: PhysicsTolerance, *, frames: int = DEFAULT_FRAMES,
                    horizon: float | None = None, duration: float = DEFAULT_DURATION,
                    settle: float = DEFAULT_SETTLE) -> CandidatePhysics:
    col = collision_sweep(model, sim, angles, frames, horizon)
    act = actuated_replay(model, sim, angles, targets, tol, duration, settle)
    fails = []
    if col.self_collision:
        fails.append("self_collision")
    if act.saturated.any():
        fails.append("force_limit")
    if (act.tracking_position > tol.position).any() or (act.tracking_orientation > tol.orientation).any():
        fails.append("tracking")
    return CandidatePhysics(int(cid), col, act, tuple(fails))


def physics_run(run_dir: str | Path, *, write: bool = True, **options) -> PhysicsReport:
    """Physics checks of a run's candidates (:func:`check_physics`, with its ``options``); writes
    ``models/sim_<id>.xml``, ``scene_<id>.xml`` and ``physics.json`` (``write=False``: nothing)."""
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


#: The files of one physics check, replaced as a group (no earlier model stays beside a new report).
PHYSICS_FILES = ("physics.json", "models/sim_*.xml", "models/scene_*.xml")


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
                  all: bool = False, options: SimOptions | None = None, frames: int = DEFAULT_FRAMES,
                  duration: float = DEFAULT_DURATION, settle: float = DEFAULT_SETTLE,
                  horizon: float | None = None, tol_pos: str | float | None = None,
                  tol_rot: str | float | None = None) -> PhysicsResult:
    """Physics checks of a run's candidates, writing nothing (:func:`write_physics` does).
    Selection as ``python -m simgen`` (default: the candidates with a model in ``RUN/models``,
    else the best one). Reads only ``task.json``, ``candidates.npz`` and the model folder's
    names: the pipeline runs it beside the replay."""
    from hands_kernel.rundir import RunDir
    from simgen.engine import watched
    from simgen.files import design_fingerprint
    from simgen.model import ModelError
    from simgen.options import SimOptions, task_unit, unit_factor
    from simgen.sim import compile_sim, scene_xml, sim_model
    from synth.task import load_task

    run_dir = Path(run_dir)
    frames = check_frames(frames)
    horizon = DEFAULT_HORIZON if horizon is None else number("--horizon", horizon)
    opt = options if options is not None else SimOptions.make()
    duration = number("--duration", duration)
    settle = number("--settle", settle)
    tol_rot = DEFAULT_TRACK_ORIENTATION if tol_rot is None else number("--tol-rot", tol_rot)
    tol_pos = None if tol_pos is None else number("--tol-pos", tol_pos)
    run = RunDir.open(run_dir).load(load_task)
    task, cands = run.task, run.candidates
    pendulum = math.sqrt(task.length_scale * unit_factor(task_unit(task)) / opt.gravity_magnitude) \
        if opt.gravity_magnitude > 0 else 1.0
    if ids is None and top is None and not all:
        have = sorted((run_dir / "models").glob("cand_*.xml"))
        if not have:
            raise InputError(f"{run_dir / 'models'}: no candidate models (cand_<id>.xml); run python -m simgen "
                             f"{run_dir} first or select candidates with --ids/--top/--all")
        ids = [int(p.stem.split("_")[1]) for p in have]
    rows = run.select(ids, top, all, default_top=1).rows
    unit = task_unit(task)
    L = task.length_scale
    # --tol-pos is in task units, as everywhere; the tracking errors are measured in metres.
    tol = PhysicsTolerance((DEFAULT_TRACK_POSITION * L if tol_pos is None else tol_pos) * unit_factor(unit),
                           tol_rot)
    # What replay checks, first: a design that does not reach its task is not simulated.
    from validate.replay import verify_designs

    verify_designs(run, rows, "physics")
    out, files = [], []
    t0 = time.perf_counter()
    # Only the selected rows: materialising every candidate of a compact file (65,536 at s = 4)
    # costs more than the checks of the few candidates simulated.
    sel_axes, sel_angles = cands.axes_of(rows)
    for r, axes, angles in zip(rows, sel_axes, sel_angles):
        cid = int(cands.ids[r])
        sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles,
                        options=opt, unit=unit, scale=L, name=f"sim_{cid}",
                        fingerprint=design_fingerprint(axes, angles, task.topology.notation, task.content_hash))
        try:
            model = compile_sim(sim.xml)
        except ModelError as exc:
            raise InputError(f"{cands.source}: candidate {cid}: the simulation model of this "
                             f"{L * unit_factor(unit):.3g} m hand cannot be built ({exc}); MuJoCo's limits on "
                             f"masses and inertias rule out such a hand with these options") from None
        check_cost(f"--duration {duration:g} and --settle {settle:g} (candidate {cid})",
                   replay_steps(model, task.position_count, duration * pendulum, settle * pendulum),
                   MAX_PHYSICS_STEPS, "MuJoCo steps")
        with watched() as unstable:
            checked = check_candidate(cid, sim, model, angles, task.poses, tol, frames=frames,
                                      horizon=horizon, duration=duration * pendulum, settle=settle * pendulum)
        if unstable:
            raise InputError(f"{cands.source}: candidate {cid}: MuJoCo could not simulate it ({unstable[0]}): with "
                             f"these options (--density, --payload, radii, --gravity) it cannot be integrated")
        out.append(checked)
        # The scene's floor goes below the lowest point of the hand at any task position.
        stem = run.model_path(cid).stem.split("_", 1)[1]
        up = -np.asarray(opt.gravity)
        import mujoco

        d = mujoco.MjData(model)
        lowest = np.inf
        for m in range(model.nkey):
            mujoco.mj_resetDataKeyframe(model, d, m)
            mujoco.mj_kinematics(model, d)
            lowest = min(lowest, float(((d.geom_xpos - np.abs(model.geom_rbound)[:, None] * up) @ up).min()))
        files.append((run.model_path(cid, kind="sim"), sim.xml))
        files.append((run.model_path(cid, kind="scene"), scene_xml(f"sim_{stem}.xml", sim, lowest)))
    settings = dict(frames=frames, duration_s=duration * pendulum, settle_s=settle * pendulum, horizon=horizon,
                    unit=unit, options=opt.to_dict(), task_hash=task.content_hash)
    return PhysicsResult(PhysicsReport(out, tol, settings, {"seconds": time.perf_counter() - t0}), files)
