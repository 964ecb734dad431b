"""The actuated replay: the design's motion tracked by its actuators' servos under gravity.

A position servo per joint with the assigned actuator's figures (:mod:`simgen.sim`: ``kp``,
``kv``, ``forcerange`` its stall torque) follows the planned motion in seconds
(:class:`drive.trajectory.Trajectory`) with ``mj_step``, the set-point interpolated at every
physics step, then holds the last task position. ``mj_inverse`` at each task position gives the
holding torques (gravity and payload).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hands_kernel.errors import InputError
from hands_kernel.limits import MAX_PHYSICS_STEPS, check_cost
from synth import dq

if TYPE_CHECKING:  # for annotations only
    import mujoco

    from drive.trajectory import Trajectory
    from simgen.sim import SimModel

__all__ = ["ActuationResult", "actuated_replay", "holding_torques", "CONTROLLERS", "DEFAULT_CONTROLLER",
           "DEFAULT_SETTLE", "SATURATION"]

#: Seconds each task position is held before its tracking error is read: a servo of ``kp = stall /
#: 0.05 rad`` and ``kv = stall / no-load speed`` settles within a few of its time constants
#: ``kv / kp = 0.05 / no-load speed`` (under 20 ms for every catalogue actuator); half a second is
#: ample, and the settling time is reported.
DEFAULT_SETTLE = 0.5
#: Planned states evaluated at once in the replay (bounds its memory whatever the step count).
PLAN_CHUNK = 4096
#: The servo controllers of the actuated replay (:func:`actuated_replay`): the planned torque fed
#: forward into the position loop, or the position loop alone.
CONTROLLERS = ("feedforward", "pd")
DEFAULT_CONTROLLER = "feedforward"
#: An actuator is at its limit when its force reaches this fraction of its stall torque: MuJoCo
#: clamps the force exactly at the limit, so a saturated servo shows the limit to rounding.
SATURATION = 1.0 - 1e-9


@dataclass(frozen=True)
class ActuationResult:
    """The servos' run (:func:`actuated_replay`)."""

    tracking_position: np.ndarray  # (M, b) metres, at each task position as the motion passes it
    tracking_orientation: np.ndarray  # (M, b) radians
    settling_time: float  # seconds into the final hold until within tolerance; inf if never
    path_error: float  # metres: the largest fingertip distance from the planned motion
    peak_actuator_force: np.ndarray  # (J,) N m, joint-index order
    force_limit: np.ndarray  # (J,) N m: each actuator's stall torque
    saturated: np.ndarray  # (J,) bool
    holding_torque: np.ndarray  # (M, J) N m
    steps: int
    controller: str



def holding_torques(model: mujoco.MjModel, sim: SimModel) -> np.ndarray:
    """``(M, J)`` static joint torques holding each keyframe against gravity (and payload), N m,
    joint-index order (:func:`drive.dynamics.static_torques`: contacts and limits off)."""
    from drive.dynamics import static_torques

    q = np.zeros_like(sim.keyframes)
    q[:, list(sim.joint_order)] = sim.keyframes  # keyframes are in MuJoCo's order
    return static_torques(model, q)


def actuated_replay(model: mujoco.MjModel, sim: SimModel, trajectory: Trajectory, targets: np.ndarray,
                    position_tolerance: float, settle: float = DEFAULT_SETTLE,
                    controller: str = DEFAULT_CONTROLLER) -> ActuationResult:
    """Servo-track ``trajectory`` (:class:`drive.trajectory.Trajectory`, seconds) under gravity with
    ``mj_step``, then hold its last position for ``settle`` seconds. ``targets`` ``(b, M, 8)`` in the
    task's unit (converted with ``sim.unit``); the settling time is the hold's time until every
    fingertip stays within ``position_tolerance`` metres of its last target.

    Each segment runs in equal physics steps of at most the model's timestep, so the state is at each
    knot time exactly; the set-point of every step is the trajectory at the step's start.
    ``controller``: ``"feedforward"`` adds the planned torque (``mj_inverse`` of the planned state,
    the torque the actuators were sized for) and the planned velocity to the servo's position loop,
    the force staying clamped at stall; ``"pd"`` gives the servo the planned position only (a hobby
    servo: it sags by its torque over its stiffness). The tracking error at a task position is the
    fingertips' distance from the target as the motion passes it (the last: after settling); the
    path error is the largest fingertip distance from the planned motion's at any step."""
    import mujoco

    from drive.dynamics import inverse_at, joint_addresses

    if controller not in CONTROLLERS:
        raise InputError(f"--controller {controller!r}: unknown (known: {', '.join(CONTROLLERS)})")
    dt0 = float(model.opt.timestep)
    M, J = targets.shape[1], len(sim.joint_order)
    b = targets.shape[0]
    sites = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"tip{i + 1}") for i in range(b)], int)
    tR, tt = dq.to_rotation_translation(np.swapaxes(targets, 0, 1))  # (M, b, 3, 3), (M, b, 3)
    tt = tt * sim.unit
    order = list(sim.joint_order)
    knots = np.asarray(trajectory.knots, float)
    hold = max(1, int(round(settle / dt0)))
    per_segment = np.maximum(1, np.ceil(np.diff(knots) / dt0 - 1e-9))
    # the rule every simulation goes through: refused before anything is allocated or stepped
    check_cost(f"the actuated replay of {knots[-1] - knots[0]:.3g} s at a {dt0:.3g} s timestep",
               float(per_segment.sum()) + hold, MAX_PHYSICS_STEPS, "MuJoCo steps")
    qadr, dadr = joint_addresses(model, J)
    # ctrl i drives joint order[i]: force = kp (ctrl - q) - kv qd, so a set-point shifted by
    # (tau + kv qd*) / kp gives kp (q* - q) + kv (qd* - qd) + tau.
    kp = np.zeros(J)
    kv = np.zeros(J)
    if model.nu:
        kp[order] = model.actuator_gainprm[:, 0]
        kv[order] = -model.actuator_biasprm[:, 2]
    ff = controller == "feedforward" and model.nu > 0
    # Contacts off: the sweep judges collisions; here a colliding design must still show its
    # servo and tracking figures instead of contact forces fighting the servos.
    saved = model.opt.disableflags, model.opt.timestep
    model.opt.disableflags = saved[0] | mujoco.mjtDisableBit.mjDSBL_CONTACT
    no_limits = model.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    d, plan = mujoco.MjData(model), mujoco.MjData(model)

    def setpoint(q, qd, qdd):
        """The planned state's torque (limits off, as the required torques) and the servo command."""
        flags = model.opt.disableflags
        model.opt.disableflags = no_limits
        tau = inverse_at(model, plan, qadr, dadr, q, qd, qdd)  # also puts plan's sites at q
        model.opt.disableflags = flags
        if not ff:
            return q[order]
        return (q + (tau + kv * qd) / np.where(kp > 0, kp, 1.0))[order]

    def record(act):
        np.maximum(act, np.abs(d.actuator_force), out=act)

    try:
        mujoco.mj_resetDataKeyframe(model, d, 0)
        mujoco.mj_forward(model, d)
        act = np.zeros(J)
        track_p, track_r = np.zeros((M, b)), np.zeros((M, b))
        path = 0.0
        steps = 0
        zero = np.zeros(J)

        def measure(m):
            mujoco.mj_kinematics(model, d)
            track_p[m] = np.linalg.norm(d.site_xpos[sites] - tt[m], axis=-1)
            R = d.site_xmat[sites].reshape(-1, 3, 3)
            rel = np.einsum("bji,bjk->bik", tR[m], R)
            track_r[m] = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))

        q0 = trajectory.evaluate(knots[:1])[0][0]
        measure(0)
        for m in range(1, M):  # segment m-1 -> m in n equal steps
            h, n = knots[m] - knots[m - 1], int(per_segment[m - 1])
            model.opt.timestep = h / n
            # each step's command is the plan at the step's start, the state MuJoCo's step starts
            # from; the plan is evaluated in chunks, so memory does not grow with the step count
            for lo in range(0, n, PLAN_CHUNK):
                q, qd, qdd = trajectory.evaluate(knots[m - 1] + h * np.arange(lo, min(n, lo + PLAN_CHUNK)) / n)
                for i in range(len(q)):
                    d.ctrl[:] = setpoint(q[i], qd[i], qdd[i])
                    mujoco.mj_step(model, d)  # d's sites are at the step's start, as plan's
                    path = max(path, float(np.linalg.norm(d.site_xpos[sites] - plan.site_xpos[sites],
                                                          axis=-1).max(initial=0.0)))
                    record(act)
            steps += n
            measure(m)
        model.opt.timestep = dt0
        last_bad = -1
        d.ctrl[:] = setpoint(q0 if M == 1 else trajectory.evaluate(knots[-1:])[0][0], zero, zero)
        for step in range(hold):
            mujoco.mj_step(model, d)
            record(act)
            if np.linalg.norm(d.site_xpos[sites] - tt[M - 1], axis=-1).max(initial=0.0) > position_tolerance:
                last_bad = step
        steps += hold
        measure(M - 1)
        settle_t = (last_bad + 1) * dt0 if last_bad < hold - 1 else np.inf
    finally:
        model.opt.disableflags, model.opt.timestep = saved
    peak = np.zeros(J)
    peak[order] = act
    limit = np.zeros(J)
    limit[order] = model.actuator_forcerange[:, 1] if model.nu else np.inf
    return ActuationResult(track_p, track_r, float(settle_t), path, peak, limit, peak >= SATURATION * limit,
                           holding_torques(model, sim), steps, controller)


