"""The one place for the physical options of simulation-ready models (issue 13).

Geometry sizes are fractions of the hand's length scale ``L`` (so a model of any size looks and
weighs right); everything else is SI. Models are in metres: the task's lengths are multiplied by
:func:`unit_factor` once, in :func:`simgen.model.sim_model`, and nowhere else.

Defaults and why:

- ``link_radius = 0.02 L``, ``shaft_radius = 0.035 L`` (the joint housing on each line),
  ``palm_radius = 0.06 L`` (``L`` the task's spread, about half the hand's span): for a hand 20 cm
  across, 2 mm links, 3.5 mm housings and a 6 mm palm node, the proportions of aluminium rod
  prototypes.
- The solids (:func:`simgen.model.sim_geometry`): a joint's housing spans only the segment of its
  line where its links attach, from the foot of the incoming link's common normal to the feet of
  the outgoing links / finger (``synth.lines.common_normal``, not the display model's clamped
  points), plus one shaft radius at each end (the capsule's round ends); a housing whose feet
  coincide gets the minimum length ``2 * shaft_radius`` between its end centres (4 radii overall).
  Links run along the common normals, fingers from the line to the fingertip. Measured on the
  built-in examples with these radii (``binary-hands run --example NAME``, top 4 by synth rank):
  hand4 0 of 4 pass (deepest overlaps 0.053-0.070 L against 0.055-0.07 L of summed radii: centre
  lines all but crossing), pruned 1 of 4, hand8 0 of 4, paper 1 of 4 (candidate 0, clear by
  0.011 L; candidates 1-3 overlap by 0.0025-0.069 L), rr 2 of 2.
- ``density = 2700`` kg/m^3: aluminium, the usual material of hand prototypes.
- ``range_margin = 0.1`` rad on each side of the motion through the three positions: room for the
  servo to overshoot without hitting the limit.
- ``damping``, ``armature``, ``kp``: per joint, in units of the hand's own weight ``W = m g L`` (N m)
  and its pendulum time ``T = sqrt(L / g)`` (the unit the motion's duration is given in), so they fit
  a 2 cm and a 2 m hand alike. ``kp = 400 W`` per radian gives a gravity sag of ``1/400`` rad at
  full lever; ``damping = 10 W T`` per rad/s gives the servo a time constant ``damping / kp = T / 40``
  at any size (3.5 ms on the paper's hand, ``L = 19.1 cm``, ``T = 0.14 s``: MuJoCo's step response
  of a fingertip joint reaches 63 % then; a joint that carries more of the hand, the wrist, takes
  up to twice as long, its inertia no longer small against ``damping * T / 40``) and costs about
  ``10 W`` at the motion's joint speeds (about 1 rad per ``T``), within the force limit; ``armature
  = 0.01 m L^2`` models a rotor's reflected inertia and keeps light distal joints stable.
- ``force_limit = 50 W``: an actuator strong enough for 50 times the hand's weight at full lever.
- ``gravity = (0, 0, -1)`` in the task frame, ``9.81`` m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hands_kernel.checks import number
from hands_kernel.errors import InputError
from hands_kernel.numbers import UNITS, unit_factor

if TYPE_CHECKING:  # for annotations only
    from synth.task import Task

__all__ = ["SimOptions", "UNITS", "unit_factor", "task_unit", "GRAVITY"]

#: Standard gravity, m/s^2.
GRAVITY = 9.81


def task_unit(task: Task) -> str:
    """The task's length unit, ``Task.unit`` (the task parser has already refused anything but
    ``m``, ``cm``, ``mm``; checked again so that a hand-made Task cannot slip a bad one through)."""
    unit_factor(task.unit, f"{task.source}: field 'unit'")
    return task.unit


@dataclass(frozen=True)
class SimOptions:
    """Physical options of a simulation-ready model. Build with :meth:`make` to validate.

    Radii are fractions of the length scale; ``density`` kg/m^3; ``range_margin`` rad;
    ``kp``, ``force_limit`` in units of the hand weight ``W = m g L`` (per rad), ``damping`` in
    units of ``W T`` with ``T = sqrt(L / g)`` (per rad/s); ``armature`` in units of ``m L^2``;
    ``gravity`` a direction in the task frame (normalised), ``gravity_magnitude`` m/s^2;
    ``payload`` kg at each fingertip.
    """

    link_radius: float = 0.02
    shaft_radius: float = 0.035
    palm_radius: float = 0.06
    density: float = 2700.0
    range_margin: float = 0.1
    damping: float = 10.0
    armature: float = 0.01
    kp: float = 400.0
    force_limit: float = 50.0
    gravity: tuple[float, ...] = (0.0, 0.0, -1.0)
    gravity_magnitude: float = GRAVITY
    payload: float = 0.0
    timestep: float = 1e-2  # upper bound: sim_model lowers it for stiff servos

    @classmethod
    def make(cls, **kw: Any) -> SimOptions:
        """Options with ``kw`` overriding the defaults; :class:`InputError` for a bad value."""
        unknown = set(kw) - set(cls.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown option(s) {sorted(unknown)}")
        kw = {k: v for k, v in kw.items() if v is not None}
        o = replace(cls(), **kw)
        nums: dict[str, Any] = {}  # CLI strings and numbers alike become checked floats
        for name in ("link_radius", "shaft_radius", "palm_radius", "density", "kp", "force_limit", "timestep"):
            nums[name] = number(f"--{name.replace('_', '-')}", getattr(o, name))
        for name in ("range_margin", "damping", "armature", "payload", "gravity_magnitude"):
            nums[name] = number(f"--{name.replace('_', '-')}", getattr(o, name), allow_zero=True)
        o = replace(o, **nums)
        g = np.asarray(o.gravity, dtype=float)
        if g.shape != (3,) or not np.isfinite(g).all() or np.linalg.norm(g) == 0:
            raise InputError(f"--gravity {o.gravity!r}: expected a non-zero direction x,y,z")
        return replace(o, gravity=tuple(float(x) for x in g / np.linalg.norm(g)))

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}
