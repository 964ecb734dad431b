"""The numerical contract every stage shares (``docs/CONVENTIONS.md``, section 1), in one place.

- **Units.** A task names the unit of its lengths (``m``, ``cm`` or ``mm``); :data:`UNITS` maps each
  to metres by the SI prefixes (centi = 10^-2, milli = 10^-3) and :func:`unit_factor` is the only
  way the code turns a unit name into that factor.
- **Acceptance.** A design is exact when every fingertip reaches every task pose within
  :data:`ACCEPT_RELATIVE` times the task's length scale (position) and :data:`ACCEPT_RELATIVE`
  radians (orientation): synth's verification, the replay's default tolerance, the sweep's
  recovery test and the benchmarks all use this one number.
- **Angles.** :func:`wrap_angle` puts angles in ``(-pi, pi]``, leaving every angle already there
  unchanged to the bit (so wrapping an angle twice, or wrapping a solver's in-range output,
  changes nothing).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError

__all__ = ["UNITS", "unit_factor", "ACCEPT_RELATIVE", "wrap_angle"]

#: Length unit of a task file -> metres per unit (SI prefixes).
UNITS: dict[str, float] = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}

#: The acceptance tolerance: relative to the task's length scale for positions, radians for
#: orientations. A correct design is exact to round-off (~1e-15..1e-12 relative: float64 through a
#: few dozen rotations per fingertip), so 1e-9 leaves three orders of magnitude above what a
#: correct design shows, while an axis off by a millionth of the hand's size is still caught.
ACCEPT_RELATIVE = 1e-9


def unit_factor(unit: object, where: str = "unit") -> float:
    """Metres per task unit; :class:`InputError` naming ``where`` for anything but ``m``, ``cm``, ``mm``."""
    if isinstance(unit, str) and unit in UNITS:
        return UNITS[unit]
    raise InputError(f"{where}: unknown unit {unit!r} (known: {', '.join(UNITS)})")


def wrap_angle(angle: npt.ArrayLike) -> np.ndarray:
    """``angle`` (any shape, radians) moved by whole turns into ``(-pi, pi]``.

    Angles already in the interval are returned unchanged (bit for bit); the others are shifted
    by ``2 pi k``, computed with one multiplication so that no rounding of ``angle + pi`` enters.
    Non-finite angles stay non-finite.
    """
    a = np.asarray(angle, dtype=np.float64)
    inside = (a > -np.pi) & (a <= np.pi)
    if np.all(inside | ~np.isfinite(a)):
        return a.copy()
    turns = np.ceil((a - np.pi) / (2.0 * np.pi))
    w = a - 2.0 * np.pi * turns
    # Rounding of the quotient can leave w one turn off at the interval's edges.
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, np.where(w > np.pi, w - 2.0 * np.pi, w))
    return np.where(inside | ~np.isfinite(a), a, w)
