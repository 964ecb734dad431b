"""Where an actuator sits on the hand, and the room it takes: its mount at the joint's housing.

Joint ``k``'s actuator is fixed in the body its joint turns in (the parent's; the world for a root
joint), centred on the middle of joint ``k``'s housing with its output shaft along the joint's
axis: its mass loads the joints above, and only its reflected inertia the joint itself. Its body
box then turns about nothing relative to that body, but the child's parts turn about the shaft
next to it, so the housing (the capsule on the axis the embodiment checks) must hold the box: the
housing's radius is at least the box's half-diagonal across the shaft, and its length at least
the box's extent along the shaft (:func:`housing_envelope`). Where the datasheet does not say
which side the shaft leaves, the box is taken with its longest side along the shaft (the slimmest
envelope), and the result says so.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drive.catalogue import Actuator
from embody.model import Embodiment

__all__ = ["box_axes", "housing_envelope", "mounted_embodiment"]


def box_axes(a: Actuator) -> tuple[float, float, float, bool]:
    """``(along, across_1, across_2, assumed)`` (m): the box's extent along the shaft and across
    it; ``assumed`` true where the shaft's side was not given (the longest side taken)."""
    size = [float(x) for x in a.size]
    if a.shaft_axis is not None:
        k = int(a.shaft_axis)
        across = [size[i] for i in range(3) if i != k]
        return size[k], across[0], across[1], False
    s = sorted(size)
    return s[2], s[0], s[1], True


def housing_envelope(a: Actuator) -> tuple[float, float]:
    """``(radius, length)`` (m) of the capsule that holds the actuator's box about its shaft:
    the radius the half-diagonal across the shaft, the length between the capsule's end centres
    the box's extent along the shaft."""
    along, w, h, _ = box_axes(a)
    return 0.5 * float(np.hypot(w, h)), along


def mounted_embodiment(emb: Embodiment, actuators: Sequence[Actuator | None], unit: float) -> Embodiment:
    """``emb`` with every joint's housing grown to hold its actuator (``None``: none); ``unit``:
    metres per task unit. A housing already larger keeps its size."""
    from dataclasses import replace

    J = len(actuators)
    hous = np.array([[emb.housing_radius(k), emb.housing_length(k)] for k in range(J)], float).reshape(J, 2)
    for k, a in enumerate(actuators):
        if a is not None:
            r, length = housing_envelope(a)
            hous[k] = np.maximum(hous[k], [r / unit, length / unit])
    return replace(emb, housing=hous)
