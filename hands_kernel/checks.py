"""Checks of numeric options (``--density 2700``, ``--tol-pos 1e-6``, ``--axis-angle 0``), shared by every stage.

Options arrive as strings from the command line or as numbers from library callers; each is
turned into a finite float here or refused with one :class:`~hands_kernel.errors.InputError`
line naming the option and the value.
"""

from __future__ import annotations

import math

from hands_kernel.errors import InputError
from hands_kernel.limits import LIMITS

__all__ = ["number"]


def number(name: str, value: object, *, allow_zero: bool = False) -> float:
    """``value`` as a finite float above 0 (``allow_zero``: 0 or more); ``name`` names it in the error.

    An option with a row in the limits table (:data:`hands_kernel.limits.LIMITS`) is checked
    against that row instead: the one statement of its range.
    """
    if name in LIMITS:
        return float(LIMITS[name].check(value))
    try:
        v = float(value)  # type: ignore[arg-type]  # anything float() takes; the rest is refused below
    except (TypeError, ValueError):
        raise InputError(f"{name} {value!r}: expected a number") from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        wanted = "finite number, 0 or more" if allow_zero else "positive finite number"
        raise InputError(f"{name} {value!r}: must be a {wanted}")
    return v
