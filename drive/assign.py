"""An actuator for every joint: the lightest in the catalogue that drives the motion, to a fixed point.

For each joint the motion asks a torque ``tau(t)`` (:func:`drive.dynamics.required_torques`) at a
speed ``w(t)``. An actuator with stall torque ``S``, no-load speed ``W`` and continuous torque
``C`` drives the joint when

- **torque at speed** (the linear torque-speed line of a DC motor: at speed ``|w|`` it can supply at
  most ``S (1 - |w| / W)``): ``f |tau(t)| / S + |w(t)| / W <= 1`` at every sample, ``f`` the safety
  factor on torque. This includes the stall check (``f |tau| <= S`` at rest) and the speed check
  (``|w| <= W`` with no load);
- **continuous torque**: the RMS torque over the motion is at most ``C``. Where the datasheet gives no
  continuous rating, ``C = continuous_fraction * S`` is assumed (stated in the result as the basis);
- **speed**: the peak joint speed is at most ``W`` (implied by the first, reported on its own).

Among the actuators that pass, the lightest is taken (ties: the larger torque-speed margin, then the
catalogue's order). The actuators' masses and inertias change the torques (the wrist carries every
motor), and with the fastest motion their speeds set the duration, so the choice is repeated: build
the model with the current actuators, plan the motion, compute the torques, choose again, until the
choice no longer changes. The first pass puts the lightest catalogue actuator on every free joint.

That lightest-choice iteration can cycle: with the fastest motion a faster actuator speeds the whole
motion up, which raises the torques, which asks for a stronger, slower actuator, which slows the
motion down again. When a choice repeats, the iteration continues monotonically from the heaviest
choice of each joint over the cycle: a joint that passes keeps its actuator, a joint that fails takes
the lightest heavier one that passes. Every such pass moves some joint up the catalogue's mass
order, so it ends; the result says it was settled that way (``settled_by``), since a lighter set may
then exist. :data:`MAX_PASSES` bounds both phases; reaching it is reported as not converged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from drive.catalogue import Actuator, Catalogue
from drive.dynamics import Friction, TorqueProfile, required_torques
from drive.trajectory import MotionPlan, fastest_motion, motion_of_duration
from hands_kernel.checks import number
from hands_kernel.errors import InputError

__all__ = ["DEFAULT_SAFETY_FACTOR", "DEFAULT_SPEED_FRACTION", "DEFAULT_CONTINUOUS_FRACTION", "MAX_PASSES",
           "JointCheck", "Assignment", "check_actuator", "assign_actuators"]

#: Safety factor on the required torque against the torque-speed line. A datasheet's stall torque is
#: a momentary maximum (ROBOTIS: the maximum of its N-T performance graph lies below it), the
#: servo needs headroom beyond the planned feed-forward torque to correct tracking errors, and the
#: model's masses are estimates (horns, cables, fasteners are not in it): 1.5, the low end of the
#: usual 1.5-2 of drive sizing, since the torque-speed line is already stricter than a stall check.
DEFAULT_SAFETY_FACTOR = 1.5
#: The fastest motion runs each joint up to this fraction of its actuator's no-load speed: on a
#: linear torque-speed line the power peaks at half the no-load speed (half the stall torque), so
#: 0.5 leaves the actuator half its stall torque at the fastest point.
DEFAULT_SPEED_FRACTION = 0.5
#: Continuous torque assumed, as a fraction of stall, where a datasheet gives none: ROBOTIS' own
#: guideline ("stable motions are possible with robots designed for loads with 1/5 or less of the
#: stall torque", e-Manual, XL-320 and AX series pages).
DEFAULT_CONTINUOUS_FRACTION = 0.2
#: Most passes (model builds) of the fixed point, both phases together.
MAX_PASSES = 24


@dataclass(frozen=True)
class JointCheck:
    """One joint against one actuator (N m, rad/s, s; joint-index ``joint``).

    ``peak_torque``/``rms_torque``/``peak_speed`` what the motion asks (with their times);
    ``line_margin`` = ``1 - max_t (f |tau| / S + |w| / W)``, the unused share of the torque-speed line
    (negative: short), reached at ``worst_time`` with ``worst_torque`` (``f |tau|``) and ``worst_speed``;
    ``stall_margin`` = ``S - f peak_torque``; ``continuous_torque`` and its ``continuous_basis``
    (``"datasheet"`` or ``"assumed <fraction> x stall"``), ``continuous_margin`` = ``C - rms_torque``;
    ``speed_margin`` = ``W - peak_speed``; ``shortfall``: ``None`` or the one line saying which figure
    falls short and by how much."""

    joint: int
    actuator: Actuator
    fixed: bool
    peak_torque: float
    peak_torque_time: float
    rms_torque: float
    peak_speed: float
    peak_speed_time: float
    line_margin: float
    worst_time: float
    worst_torque: float
    worst_speed: float
    stall_margin: float
    continuous_torque: float
    continuous_basis: str
    continuous_margin: float
    speed_margin: float
    shortfall: str | None

    @property
    def ok(self) -> bool:
        return self.shortfall is None

    def to_dict(self) -> dict[str, Any]:
        return {"joint": self.joint, "actuator": self.actuator.name, "fixed": self.fixed, "ok": self.ok,
                "peak_torque_nm": self.peak_torque, "peak_torque_time_s": self.peak_torque_time,
                "rms_torque_nm": self.rms_torque, "peak_speed_rad_s": self.peak_speed,
                "peak_speed_time_s": self.peak_speed_time,
                "margins": {"torque_speed_line": self.line_margin, "stall_nm": self.stall_margin,
                            "continuous_nm": self.continuous_margin, "speed_rad_s": self.speed_margin},
                "worst_point": {"time_s": self.worst_time, "torque_nm": self.worst_torque,
                                "speed_rad_s": self.worst_speed},
                "continuous_torque_nm": self.continuous_torque, "continuous_basis": self.continuous_basis,
                "stall_torque_nm": self.actuator.stall_torque, "no_load_speed_rad_s": self.actuator.no_load_speed,
                "shortfall": self.shortfall}


def _g(x: float) -> str:
    return f"{x:.3g}"


def check_actuator(joint: int, actuator: Actuator, torque: npt.ArrayLike, speed: npt.ArrayLike,
                   times: npt.ArrayLike, rms: float, peak_speed: float, peak_speed_time: float, *,
                   safety_factor: float = DEFAULT_SAFETY_FACTOR,
                   continuous_fraction: float = DEFAULT_CONTINUOUS_FRACTION, fixed: bool = False) -> JointCheck:
    """Whether ``actuator`` drives ``joint`` through the samples ``torque (F,)`` N m at ``speed (F,)``
    rad/s, ``times (F,)`` s, with RMS torque ``rms`` and the trajectory's exact ``peak_speed`` (see the
    module docstring for the three criteria)."""
    tau = np.abs(np.asarray(torque, dtype=float))
    w = np.abs(np.asarray(speed, dtype=float))
    t = np.asarray(times, dtype=float)
    f, S, W = safety_factor, actuator.stall_torque, actuator.no_load_speed
    line = f * tau / S + w / W
    i = int(np.argmax(line))
    ip = int(np.argmax(tau))
    if actuator.continuous_torque is not None:
        C, basis = actuator.continuous_torque, "datasheet"
    else:
        C, basis = continuous_fraction * S, f"assumed {continuous_fraction:g} x stall"
    short = []
    if peak_speed > W:
        short.append(f"speed: needs {_g(peak_speed)} rad/s, no-load speed {_g(W)} rad/s, short by "
                     f"{_g(peak_speed - W)} rad/s")
    elif line[i] > 1.0:
        avail = S * (1.0 - w[i] / W)
        short.append(f"torque at speed: needs {_g(f)} x {_g(tau[i])} = {_g(f * tau[i])} N m at {_g(w[i])} rad/s "
                     f"(t = {_g(t[i])} s), supplies {_g(avail)} N m there (stall {_g(S)} N m), short by "
                     f"{_g(f * tau[i] - avail)} N m")
    if rms > C:
        short.append(f"continuous torque: RMS {_g(rms)} N m exceeds {_g(C)} N m ({basis}) by {_g(rms - C)} N m")
    shortfall = None if not short else f"joint {joint}, {actuator.name}: " + "; ".join(short)
    return JointCheck(joint, actuator, fixed, float(tau[ip]), float(t[ip]), float(rms), float(peak_speed),
                      float(peak_speed_time), float(1.0 - line[i]), float(t[i]), float(f * tau[i]), float(w[i]),
                      float(S - f * tau[ip]), float(C), basis, float(C - rms), float(W - peak_speed), shortfall)


def _worst_ratio(c: JointCheck) -> float:
    """How far from passing (1 or less: passes): the largest of the line's load and the RMS over C."""
    return max(1.0 - c.line_margin, c.rms_torque / c.continuous_torque, c.peak_speed / c.actuator.no_load_speed)


@dataclass(frozen=True)
class Assignment:
    """The outcome of :func:`assign_actuators`.

    ``joints``: one :class:`JointCheck` per joint, joint-index order, for the final actuators;
    ``drivable``: converged and every joint passes; ``converged``; ``passes``: model builds it took;
    ``settled_by``: ``"lightest"`` (the lightest-choice fixed point), ``"monotone after a cycle"``
    (module docstring) or ``None`` (not converged); ``cycle``: the choices of the cycle, if one occurred;
    ``history``: the actuator names of every pass (what each pass's model was built with);
    ``plan``: the motion (:class:`MotionPlan`, seconds); ``torques``: its :class:`TorqueProfile` in the
    final model; ``model`` and ``built`` (everything ``build`` returned) for that model;
    ``hand_mass`` (kg): the model's total body mass, actuators included as the builder put them;
    ``actuator_mass`` (kg): the sum of the assigned actuators' datasheet masses; ``message``: one
    line (the verdict, or the first joint's shortfall); ``settings``: the options used."""

    joints: tuple[JointCheck, ...]
    drivable: bool
    converged: bool
    passes: int
    settled_by: str | None
    cycle: tuple[tuple[str, ...], ...]
    history: tuple[tuple[str, ...], ...]
    plan: MotionPlan
    torques: TorqueProfile
    model: Any
    built: tuple[Any, ...]
    hand_mass: float
    actuator_mass: float
    message: str
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def actuators(self) -> tuple[Actuator, ...]:
        return tuple(c.actuator for c in self.joints)

    @property
    def shortfalls(self) -> tuple[str, ...]:
        return tuple(c.shortfall for c in self.joints if c.shortfall is not None)

    def to_dict(self) -> dict[str, Any]:
        return {"drivable": self.drivable, "converged": self.converged, "passes": self.passes,
                "settled_by": self.settled_by, "cycle": [list(c) for c in self.cycle],
                "message": self.message, "hand_mass_kg": self.hand_mass, "actuator_mass_kg": self.actuator_mass,
                "motion": self.plan.to_dict(), "joints": [c.to_dict() for c in self.joints],
                "history": [list(h) for h in self.history], "settings": self.settings}


def _as_model(built: Any) -> tuple[Any, tuple[Any, ...]]:
    import mujoco

    if isinstance(built, mujoco.MjModel):
        return built, (built,)
    if isinstance(built, tuple) and built and isinstance(built[0], mujoco.MjModel):
        return built[0], built
    raise TypeError(f"build must return a mujoco.MjModel or a tuple starting with one, got {type(built).__name__}")


def _fixed(fixed: Mapping[int, str] | None, catalogue: Catalogue, J: int) -> dict[int, Actuator]:
    out: dict[int, Actuator] = {}
    for k, name in (fixed or {}).items():
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < J:
            raise InputError(f"fixed actuator for joint {k!r}: the design has joints 0..{J - 1}")
        out[int(k)] = catalogue.get(name, what=f"--actuator j{k}=NAME: the fixed actuator of joint {k},")
    return out


def assign_actuators(build: Callable[[tuple[Actuator, ...]], Any], angles: npt.ArrayLike, catalogue: Catalogue, *,
                     duration: float | None = None, speed_fraction: float = DEFAULT_SPEED_FRACTION,
                     accel_limit: npt.ArrayLike | None = None, fixed: Mapping[int, str] | None = None,
                     safety_factor: float = DEFAULT_SAFETY_FACTOR,
                     continuous_fraction: float = DEFAULT_CONTINUOUS_FRACTION, friction: bool = False,
                     timestep: float | None = None, per_segment: int | None = None,
                     max_passes: int = MAX_PASSES, same_path: bool = False) -> Assignment:
    """Choose an actuator per joint (module docstring) for the motion through ``angles (M, J)`` (the
    design's task angles, joint-index order).

    ``build(actuators)`` gets one :class:`Actuator` per joint (joint-index order) and returns the
    compiled ``mujoco.MjModel`` of the hand carrying them (hinges ``j<k>``; the actuator's mass, box
    and reflected inertia where the builder puts them), or a tuple starting with it.
    ``duration`` (s): the motion's total time, shared equally by the segments
    (:func:`drive.trajectory.motion_of_duration`); ``None``: the fastest motion within each joint's
    ``speed_fraction`` of its actuator's no-load speed and the optional ``accel_limit`` (rad/s^2),
    replanned at every pass. ``fixed``: ``{joint: actuator name}`` kept as given (checked, never
    replaced). ``friction``: add each actuator's catalogue ``coulomb_friction`` /
    ``viscous_friction`` (0 where the entry has none). ``timestep`` / ``per_segment``: the torque
    samples (default: the model's timestep). ``max_passes``: the bound on the fixed point.
    ``same_path``: the fastest motion keeps the replayed path (equal segment durations, the one
    scale at which a joint reaches its limit), so that what was checked along that path (the
    embodiment's collision sweep) holds for the motion driven; otherwise the segments' durations
    are free too (a faster motion along another path between the task positions).
    """
    y = np.asarray(angles, dtype=float)
    if y.ndim != 2 or y.shape[0] < 2:
        raise InputError(f"angles: expected joint angles of shape (M >= 2, J), got shape {y.shape}")
    J = y.shape[1]
    if len(catalogue) == 0:
        raise InputError(f"{catalogue.where}: the catalogue is empty")
    f = number("--safety-factor", safety_factor)  # at least 1 (the limits table)
    cf = number("--continuous-fraction", continuous_fraction)
    if cf > 1.0:
        raise InputError(f"--continuous-fraction {continuous_fraction!r}: must be at most 1 (continuous torque "
                         f"cannot exceed stall)")
    sf = number("--speed-fraction", speed_fraction)  # below 1 (the limits table)
    if isinstance(max_passes, bool) or not isinstance(max_passes, (int, np.integer)) or max_passes < 1:
        raise InputError(f"max passes {max_passes!r}: expected a positive integer")
    given: MotionPlan | None = None
    if duration is not None:
        given = motion_of_duration(y, duration)
    pinned = _fixed(fixed, catalogue, J)
    order = sorted(catalogue, key=lambda a: (a.mass, -a.stall_torque))  # the catalogue's mass order
    rank = {a.name: i for i, a in enumerate(order)}
    current: tuple[Actuator, ...] = tuple(pinned.get(k, order[0]) for k in range(J))
    history: list[tuple[str, ...]] = []
    cycle: tuple[tuple[str, ...], ...] = ()
    monotone = False
    converged = False
    kw: dict[str, Any] = dict(safety_factor=f, continuous_fraction=cf)
    while True:
        names = tuple(a.name for a in current)
        history.append(names)
        model, built = _as_model(build(current))
        if given is not None:
            plan = given
        else:
            plan = fastest_motion(y, [sf * a.no_load_speed for a in current], accel_limit)
            if same_path and plan.equal_duration is not None:
                plan = motion_of_duration(y, plan.equal_duration)
        fr = None
        if friction:
            fr = Friction.make([a.coulomb_friction or 0.0 for a in current],
                               [a.viscous_friction or 0.0 for a in current], J)
        prof = required_torques(model, plan.trajectory, timestep=timestep, per_segment=per_segment, friction=fr)

        def check(k: int, a: Actuator, prof: TorqueProfile = prof) -> JointCheck:
            return check_actuator(k, a, prof.total[:, k], prof.qd[:, k], prof.times, float(prof.rms_torque[k]),
                                  float(prof.peak_speed[k]), float(prof.peak_speed_time[k]), fixed=k in pinned,
                                  **kw)

        choice: list[Actuator] = []
        for k in range(J):
            if k in pinned:
                choice.append(pinned[k])
                continue
            if monotone:
                here = check(k, current[k])
                if here.ok:
                    choice.append(current[k])
                    continue
                cands = [here] + [check(k, a) for a in order[rank[current[k].name] + 1:]]
            else:
                cands = [check(k, a) for a in catalogue]
            ok = [c for c in cands if c.ok]
            # no actuator passes: the nearest to passing carries the next pass and names the shortfall
            best = min(ok, key=lambda c: (c.actuator.mass, -c.line_margin)) if ok else min(cands, key=_worst_ratio)
            choice.append(best.actuator)
        new_names = tuple(a.name for a in choice)
        if new_names == names:
            converged = True
            break
        if len(history) >= max_passes:
            break
        if not monotone and new_names in history:
            cycle = tuple(history[history.index(new_names):])
            monotone = True
            # continue from each joint's heaviest choice over the cycle
            choice = [max((catalogue.get(c[k]) for c in cycle), key=lambda a: rank[a.name]) for k in range(J)]
        current = tuple(choice)
    # the checks of the actuators the last model was built with (after convergence: the choice itself)
    final = tuple(check(k, current[k]) for k in range(J))
    drivable = converged and all(c.ok for c in final)
    settled_by = None if not converged else ("monotone after a cycle" if monotone else "lightest")
    if drivable:
        message = f"drivable: {J} joints, {len(history)} passes, {plan.duration:.4g} s"
        if monotone:
            message += (f" (the lightest choice cycled through {len(cycle)} choices; settled keeping no joint "
                        f"lighter than in the cycle, so a lighter set may exist)")
    elif not converged:
        message = f"not drivable: the actuator choice did not settle in {len(history)} passes"
    else:
        first = next(c for c in final if not c.ok)
        message = f"not drivable with this catalogue ({catalogue.where}): {first.shortfall}"
    settings = {"safety_factor": f, "continuous_fraction": cf, "speed_fraction": None if given else sf,
                "duration_s": None if duration is None else float(plan.duration),
                "friction": bool(friction), "max_passes": int(max_passes), "catalogue": catalogue.where,
                "fixed": {str(k): a.name for k, a in sorted(pinned.items())}}
    return Assignment(final, drivable, converged, len(history), settled_by, cycle, tuple(history), plan, prof,
                      model, built,
                      float(np.sum(model.body_mass)), float(sum(c.actuator.mass for c in final)), message, settings)

