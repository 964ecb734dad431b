"""The one place for the physical options of simulation-ready models (SI units).

The solids' sizes are the embodiment's (:class:`embody.report.EmbodyOptions`: radii as fractions
of the task's length scale) and the servos' figures the actuators' (:mod:`drive`): nothing here
scales with the hand. Models are in metres: the task's lengths are multiplied by
:func:`unit_factor` once, in :func:`simgen.sim.sim_model`, and nowhere else.

Defaults and why:

- ``density = 2700`` kg/m^3: aluminium, the usual material of hand prototypes.
- ``range_margin = 0.1`` rad on each side of the motion through the task positions: room for the
  servo to overshoot without hitting the limit.
- ``gravity = (0, 0, -1)`` in the task frame, ``9.81`` m/s^2; ``payload`` 0 kg at each fingertip.
- ``timestep = 2 ms``, an upper bound: :func:`simgen.sim.sim_model` lowers it where a stiff servo on
  a light joint needs it.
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
    """Physical options of a simulation-ready model (module docstring). Build with :meth:`make`.

    ``density`` kg/m^3; ``range_margin`` rad; ``gravity`` a direction in the task frame
    (normalised), ``gravity_magnitude`` m/s^2; ``payload`` kg at each fingertip; ``timestep`` s.
    """

    density: float = 2700.0
    range_margin: float = 0.1
    gravity: tuple[float, ...] = (0.0, 0.0, -1.0)
    gravity_magnitude: float = GRAVITY
    payload: float = 0.0
    timestep: float = 2e-3

    @classmethod
    def make(cls, **kw: Any) -> SimOptions:
        """Options with ``kw`` overriding the defaults; :class:`InputError` for a bad value."""
        unknown = set(kw) - set(cls.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown option(s) {sorted(unknown)}")
        kw = {k: v for k, v in kw.items() if v is not None}
        o = replace(cls(), **kw)
        nums: dict[str, Any] = {}  # CLI strings and numbers alike become checked floats
        for name in ("density", "timestep"):
            nums[name] = number(f"--{name.replace('_', '-')}", getattr(o, name))
        for name in ("range_margin", "payload", "gravity_magnitude"):
            nums[name] = number(f"--{name.replace('_', '-')}", getattr(o, name), allow_zero=True)
        o = replace(o, **nums)
        g = np.asarray(o.gravity, dtype=float)
        if g.shape != (3,) or not np.isfinite(g).all() or np.linalg.norm(g) == 0:
            raise InputError(f"--gravity {o.gravity!r}: expected a non-zero direction x,y,z")
        return replace(o, gravity=tuple(float(x) for x in g / np.linalg.norm(g)))

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}
