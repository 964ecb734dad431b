"""The replay's pass/fail tolerances and the checks of the options that set them.

Default tolerances (``default_tolerance``)
------------------------------------------
``position = 1e-9 * task.length_scale`` and ``orientation = 1e-9`` rad. A correct candidate
replays to round-off: MuJoCo composes at most a few dozen float64 rotations per fingertip
(error ~1e-15 relative) and synth's solutions are exact up to its own round-off (its verified
candidates are at ~1e-12 relative or better), so 1e-9 leaves three orders of magnitude of
margin above what a correct design can show, while a design error as small as 1e-6 of the hand's
size (a joint axis off by a micrometre on a metre hand) is still caught.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hands_kernel.candidates import Candidates
from hands_kernel.checks import number
from hands_kernel.errors import InputError
from hands_kernel.numbers import ACCEPT_RELATIVE
from synth.task import Task
from validate.report import ToleranceInfo

__all__ = ["DEFAULT_RELATIVE_TOLERANCE", "FIT_TOLERANCE_FACTOR", "Tolerance", "default_tolerance", "fit_tolerance",
           "positive_option"]

#: Default tolerance relative to the task's length scale (position) and in radians (orientation):
#: the acceptance tolerance of the numerical contract.
DEFAULT_RELATIVE_TOLERANCE = ACCEPT_RELATIVE


@dataclass(frozen=True)
class Tolerance:
    """Pass/fail thresholds: ``position`` in task units, ``orientation`` in radians."""

    position: float
    orientation: float
    length_scale: float
    #: For fitted candidates (more than three positions): how the tolerance was set.
    fit: dict | None = None

    def info(self) -> ToleranceInfo:
        """The tolerances as the report records them."""
        return ToleranceInfo(self.position, self.orientation, self.position / self.length_scale, self.length_scale,
                             fit=self.fit)

    def to_dict(self) -> dict:
        return self.info().to_json()


def positive_option(value: str | float, flag: str) -> float:
    """``flag``'s ``value`` as a positive finite float (:func:`hands_kernel.checks.number`)."""
    return number(flag, value)


def default_tolerance(task: Task, position: str | float | None = None,
                      orientation: str | float | None = None) -> Tolerance:
    """Tolerances of the module docstring; ``position``/``orientation`` override them (checked).

    The position tolerance is relative to the task's spread (``task.length_scale``), never to
    the distance from the origin, so moving or scaling a task changes no verdict.
    """
    L = task.length_scale
    pos = DEFAULT_RELATIVE_TOLERANCE * L if position is None else positive_option(position, "--tol-pos")
    rot = DEFAULT_RELATIVE_TOLERANCE if orientation is None else positive_option(orientation, "--tol-rot")
    return Tolerance(pos, rot, L)


#: Fitted candidates (synth status FITTED, tasks with more than three positions) reach the task
#: only to their fit residual. Default fit tolerance: this factor times the smallest largest
#: relative residual (``max(position / L, orientation)``) among the run's fitted candidates, and at
#: least DEFAULT_RELATIVE_TOLERANCE: the best fit is the noise floor of the task, designs that fit
#: as well as it (within a factor 3, the spread of the largest of b x M noise terms between equally
#: good designs) pass, poor local minima (residuals orders of magnitude above) fail; for an exactly
#: reachable task the floor is round-off and the exact tolerance applies.
FIT_TOLERANCE_FACTOR = 3.0


def fit_tolerance(task: Task, cands: Candidates,
                  tol_fit: str | float | None = None) -> Tolerance | None:
    """The kinematic tolerance of fitted candidates (``None`` when the run holds none)."""
    from synth.rr import Status

    fitted = np.asarray(cands.status) == int(Status.FITTED)
    if not fitted.any():
        if tol_fit is not None:
            raise InputError(f"--tol-fit {tol_fit!r}: {cands.source} holds no fitted candidates")
        return None
    L = task.length_scale
    if tol_fit is not None:
        rel = positive_option(tol_fit, "--tol-fit")
        basis = "--tol-fit"
    else:
        worst = np.maximum(cands.residual_position / L, cands.residual_orientation)[fitted]
        floor = float(worst.reshape(worst.shape[0], -1).max(axis=1).min())
        rel = max(DEFAULT_RELATIVE_TOLERANCE, FIT_TOLERANCE_FACTOR * floor)
        basis = (f"{FIT_TOLERANCE_FACTOR:g} x the smallest largest relative residual of the fitted candidates "
                 f"({floor:.3g}), at least {DEFAULT_RELATIVE_TOLERANCE:g}")
    return Tolerance(rel * L, rel, L, fit={"relative": rel, "basis": basis, "fitted": int(fitted.sum())})
