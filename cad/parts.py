"""The printable parts of a hand: one watertight solid per rigid body, in millimetres at task position 1.

Body ``k`` (the one joint ``k`` turns; :mod:`embody.model`) is printed as one part, ``b<k>``:

1. the union of its capsules, the parts the embodiment certified (:attr:`Part.certified`: what the
   simulation's masses are of), and a spherical **pad** at each of its fingertips, centred on the
   fingertip at task position 1, :data:`PAD_RADII` link radii in radius;
2. minus the **bore** of joint ``k``'s shaft: a cylinder on line ``k`` through the whole housing,
   of the bore radius plus the print tolerance;
3. minus, where joint ``k`` has an actuator, its **pocket**: the actuator's box from the catalogue
   (:func:`drive.mounts.box_axes`: shaft along the line, centred on the housing as the simulation
   mounts it), grown by the print tolerance on every side; the housing is the actuator's case
   (its radius is the box's half-diagonal, so the grown pocket opens the housing along the box's
   four edges parallel to the shaft: slots, the part stays one closed solid);
4. minus, for every child joint ``c``, the **joint gap**: child ``c``'s housing capsule grown by
   the joint clearance, so that the parent's link stops short of the child's housing, which turns
   about the shaft inside it.

The mesh frame of every part is the world frame of the task at task position 1 (the frame the
embodiment's parts and the simulation model's bodies are written in), so the parts assembled at
task position 1 are the STL files as they are; at any other configuration part ``k`` moves by its
body's pose from MuJoCo's kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as mf
import numpy as np

from cad import geometry as geo
from cad.options import CadOptions

__all__ = ["PAD_RADII", "CadOptions", "Part", "hand_parts", "bore_radius"]

#: A fingertip pad's radius, in link radii.
PAD_RADII = 1.5
@dataclass(eq=False)
class Part:
    """One printed body: ``joint`` (its index), ``name`` (``b<k>``), ``solid`` (the printed part),
    ``certified`` (its capsules' union, no cuts, no pads), ``primitives`` ``(a, b, r)`` arrays in mm
    (every capsule and pad of the part: the printed part lies inside their union), ``pads``
    ``{fingertip index: centre (mm)}``, ``bore`` (mm, 0 without a housing), ``actuator`` (name or
    ``None``)."""

    joint: int
    name: str
    solid: mf.Manifold
    certified: mf.Manifold
    primitives: tuple[np.ndarray, np.ndarray, np.ndarray]
    pads: dict
    bore: float
    actuator: str | None


def bore_radius(hand, joint: int, options: CadOptions) -> float:
    """The shaft's radius (mm) in joint ``joint``'s housing (without the print tolerance)."""
    value, kind = options.bore
    return value * hand.embodiment.housing_radius(joint) * hand.unit * 1e3 if kind == "fraction" else value / 2.0


def _pocket(hand, k: int, centre: np.ndarray, tol: float) -> mf.Manifold:
    from drive.mounts import box_axes
    from simgen.sim import _motor_quat
    from synth import dq

    along, w, h, _ = box_axes(hand.actuators[k])
    rot = dq.matrix_from_quat(_motor_quat(hand.design.directions[k], 0))
    return geo.box(centre, rot, np.array([along, w, h]) * 1e3 + 2.0 * tol)


def hand_parts(hand, options: CadOptions) -> list[Part]:
    """The printed parts of ``hand`` (:class:`cad.hand.Hand`), one per body in joint order."""
    p, mm = hand.parts, hand.unit * 1e3
    J = hand.design.topology.joint_count
    parent = hand.design.topology.joint_parent
    a, b, r = p.a * mm, p.b * mm, p.radius * mm
    housing = {int(p.body[n]): n for n in range(p.count) if p.kind[n] == "housing"}
    out = []
    for k in range(J):
        mine = [n for n in range(p.count) if p.body[n] == k]
        certified = geo.union([geo.capsule(a[n], b[n], r[n]) for n in mine])
        pads = {int(p.name[n][6:]) - 1: hand.design.tips[int(p.name[n][6:]) - 1] * mm
                for n in mine if p.kind[n] == "finger"}
        pad_r = PAD_RADII * hand.embodiment.radii.link * mm
        solid = geo.union([certified, *(geo.sphere(c, pad_r) for c in pads.values())])
        cuts, bore = [], 0.0
        if k in housing:
            n = housing[k]
            bore = bore_radius(hand, k, options)
            d = hand.design.directions[k]
            reach = r[n] + 1.0
            cuts.append(geo.cylinder(a[n] - reach * d, b[n] + reach * d, bore + options.print_tolerance))
            act = hand.actuators[k] if hand.actuators is not None else None
            if act is not None:
                cuts.append(_pocket(hand, k, 0.5 * (a[n] + b[n]), options.print_tolerance))
        for c in (c for c in range(J) if parent[c] == k):
            n = housing[c]
            cuts.append(geo.capsule(a[n], b[n], r[n] + options.joint_clearance))
        prims = (np.concatenate([a[mine], np.array(list(pads.values())).reshape(-1, 3)]),
                 np.concatenate([b[mine], np.array(list(pads.values())).reshape(-1, 3)]),
                 np.concatenate([r[mine], np.full(len(pads), pad_r)]))
        name = hand.actuators[k].name if hand.actuators is not None and hand.actuators[k] is not None else None
        out.append(Part(k, f"b{k}", geo.subtract(solid, cuts), certified, prims, pads, bore, name))
    return out
