"""The joint torques a planned motion needs, by MuJoCo's inverse dynamics.

For a compiled model of a hand (hinge joints named ``j<k>``, one per joint ``k`` of the design;
MuJoCo orders them depth-first, so every value is placed by name) and a :class:`Trajectory`,
``mj_inverse`` gives at each sample time the generalised force that produces the planned
acceleration at the planned position and velocity, with everything the model holds: gravity,
every body's mass and inertia (the actuators' included, as the model builder put them), payloads,
joint armature and joint damping. Contacts and joint limits are switched off for the call (the
collision sweep judges contacts; a limit force is not something an actuator should supply).

The torque is split, exactly, into three parts by three calls at each sample:

- ``gravity`` = ``inverse(q, 0, 0)``: the torque holding the pose at rest (``qfrc_bias`` at zero
  velocity, plus any joint spring);
- ``inertia`` = ``inverse(q, 0, qdd) - inverse(q, 0, 0)`` = ``M(q) qdd`` (armature included);
- ``velocity`` = ``inverse(q, qd, qdd) - inverse(q, 0, qdd)``: Coriolis and centrifugal terms and the
  model's joint damping;

and, optionally, an actuator ``friction`` part added outside MuJoCo: ``c sign(qd) + b qd`` per
joint (Coulomb ``c`` N m, viscous ``b`` N m s/rad). Where the joint is at rest (``qd == 0``, the
motion's ends) the Coulomb part takes the sign of the rest of the torque: static friction has to be
overcome before the joint moves, the worst case for the actuator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from drive.trajectory import Trajectory, sample_times
from hands_kernel.errors import InputError

if TYPE_CHECKING:  # annotations only: mujoco is imported where it is used
    import mujoco

__all__ = ["Friction", "TorqueProfile", "joint_addresses", "required_torques", "inverse_at", "static_torques"]


@dataclass(frozen=True)
class Friction:
    """Actuator friction per joint (joint-index order): ``coulomb`` ``(J,)`` N m, ``viscous`` ``(J,)``
    N m s/rad, both 0 or more."""

    coulomb: np.ndarray
    viscous: np.ndarray

    @classmethod
    def make(cls, coulomb: npt.ArrayLike, viscous: npt.ArrayLike, J: int) -> Friction:
        out = []
        for name, v in (("coulomb friction", coulomb), ("viscous friction", viscous)):
            a = np.array(v, dtype=float).reshape(-1)
            if a.size == 1:
                a = np.full(J, float(a[0]))
            if a.shape != (J,) or not np.isfinite(a).all() or (a < 0).any():
                raise InputError(f"{name}: expected {J} finite values of 0 or more, got {a.tolist()}")
            out.append(a)
        return cls(out[0], out[1])

    def torque(self, qd: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """``(F, J)`` friction torques at velocities ``qd``; ``rest`` the torque without friction."""
        sign = np.where(qd != 0.0, np.sign(qd), np.sign(rest))
        return self.coulomb * sign + self.viscous * qd


def joint_addresses(model: mujoco.MjModel, J: int) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos address, dof address)`` ``(J,)`` of the hinges ``j0 .. j<J-1>``: joint ``k`` of the
    design is the model's joint named ``j<k>``. :class:`InputError` when one is missing, is not a
    hinge, or the model has degrees of freedom that are not these hinges."""
    import mujoco

    qadr, dadr = np.empty(J, dtype=int), np.empty(J, dtype=int)
    for k in range(J):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
        if jid < 0:
            raise InputError(f"model: no joint named 'j{k}' (the design has {J} joints j0..j{J - 1})")
        if model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            raise InputError(f"model: joint 'j{k}' is not a hinge")
        qadr[k], dadr[k] = model.jnt_qposadr[jid], model.jnt_dofadr[jid]
    if model.nv != J or model.nq != J:
        raise InputError(f"model: {model.nv} degrees of freedom, but the design has {J} joints: the model must "
                         f"hold exactly the hinges j0..j{J - 1}")
    return qadr, dadr


def inverse_at(model: mujoco.MjModel, data: mujoco.MjData, qadr: np.ndarray, dadr: np.ndarray,
               q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """``mj_inverse`` at one state (joint-index order in and out, N m); the caller sets the flags."""
    import mujoco

    data.qpos[qadr] = q
    data.qvel[dadr] = qd
    data.qacc[dadr] = qdd
    mujoco.mj_inverse(model, data)
    return data.qfrc_inverse[dadr].copy()


@dataclass(frozen=True)
class TorqueProfile:
    """The torques along a motion, joint-index order.

    ``times (F,)`` s; ``q, qd, qdd (F, J)`` the planned state (rad, rad/s, rad/s^2); ``total (F, J)``
    N m the required torque, ``gravity``, ``inertia``, ``velocity``, ``friction`` ``(F, J)`` its parts
    (module docstring; they sum to ``total``); ``peak_speed``, ``peak_speed_time`` ``(J,)`` the
    trajectory's exact peak joint speeds (rad/s) and their times (s)."""

    times: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    total: np.ndarray
    gravity: np.ndarray
    inertia: np.ndarray
    velocity: np.ndarray
    friction: np.ndarray
    peak_speed: np.ndarray
    peak_speed_time: np.ndarray

    @property
    def peak_torque(self) -> np.ndarray:
        """``(J,)`` the largest ``|total|`` over the samples, N m."""
        return np.abs(self.total).max(axis=0)

    @property
    def peak_torque_time(self) -> np.ndarray:
        """``(J,)`` the sample time of :attr:`peak_torque`, s."""
        return self.times[np.argmax(np.abs(self.total), axis=0)]

    @property
    def rms_torque(self) -> np.ndarray:
        """``(J,)`` the root mean square torque over the motion's time, N m: ``sqrt(int tau^2 dt / T)``
        by the trapezoidal rule over the samples (exact for a piecewise linear ``tau^2``)."""
        t = self.times
        if len(t) < 2 or t[-1] <= t[0]:
            return np.abs(self.total[0]) if len(t) else np.zeros(self.total.shape[1])
        w = np.zeros_like(t)
        dt = np.diff(t)
        w[:-1] += 0.5 * dt
        w[1:] += 0.5 * dt
        return np.sqrt((w[:, None] * self.total ** 2).sum(axis=0) / (t[-1] - t[0]))

    def part_peaks(self) -> dict[str, np.ndarray]:
        """``{part: (J,)}`` the largest ``|part|`` of each part over the samples, N m."""
        return {name: np.abs(getattr(self, name)).max(axis=0)
                for name in ("gravity", "inertia", "velocity", "friction")}

    def to_dict(self) -> list[dict]:
        """Per joint: peak and RMS torque (N m), their times, peak speed (rad/s), the parts' peaks."""
        parts = self.part_peaks()
        pk, pt, rms = self.peak_torque, self.peak_torque_time, self.rms_torque
        return [{"joint": k, "peak_torque_nm": float(pk[k]), "peak_torque_time_s": float(pt[k]),
                 "rms_torque_nm": float(rms[k]), "peak_speed_rad_s": float(self.peak_speed[k]),
                 "peak_speed_time_s": float(self.peak_speed_time[k]),
                 "part_peaks_nm": {name: float(v[k]) for name, v in parts.items()}}
                for k in range(self.total.shape[1])]


def static_torques(model: mujoco.MjModel, q: npt.ArrayLike) -> np.ndarray:
    """``(F, J)`` the torques holding each pose ``q (F, J)`` (joint-index order) at rest: gravity,
    payload and springs, by ``mj_inverse`` at zero velocity and acceleration, contacts and limits off
    as for :func:`required_torques`. The model's flags are restored."""
    import mujoco

    q = np.atleast_2d(np.asarray(q, dtype=float))
    J = q.shape[1]
    qadr, dadr = joint_addresses(model, J)
    data = mujoco.MjData(model)
    zero = np.zeros(J)
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        return np.array([inverse_at(model, data, qadr, dadr, row, zero, zero) for row in q]).reshape(len(q), J)
    finally:
        model.opt.disableflags = saved


def required_torques(model: mujoco.MjModel, trajectory: Trajectory, *, timestep: float | None = None,
                     per_segment: int | None = None, friction: Friction | None = None) -> TorqueProfile:
    """The torques along ``trajectory`` in ``model`` (see the module docstring), sampled every
    ``timestep`` seconds (default: the model's own physics timestep, ``model.opt.timestep``) or at
    ``per_segment`` equal steps per segment; ``friction`` adds actuator friction. The model is left
    as it was given (its flags are restored)."""
    import mujoco

    J = trajectory.joint_count
    qadr, dadr = joint_addresses(model, J)
    if timestep is None and per_segment is None:
        timestep = float(model.opt.timestep)
    t = sample_times(trajectory, timestep=timestep, per_segment=per_segment)
    q, qd, qdd = trajectory.evaluate(t)
    F = len(t)
    g, gi, tot = np.empty((F, J)), np.empty((F, J)), np.empty((F, J))
    data = mujoco.MjData(model)
    zero = np.zeros(J)
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        for i in range(F):
            g[i] = inverse_at(model, data, qadr, dadr, q[i], zero, zero)
            gi[i] = inverse_at(model, data, qadr, dadr, q[i], zero, qdd[i])
            tot[i] = inverse_at(model, data, qadr, dadr, q[i], qd[i], qdd[i])
    finally:
        model.opt.disableflags = saved
    fr = friction.torque(qd, tot) if friction is not None else np.zeros((F, J))
    peak_v, peak_vt = trajectory.peak_speed()
    return TorqueProfile(t, q, qd, qdd, tot + fr, g, gi - g, tot - gi, fr, peak_v, peak_vt)
