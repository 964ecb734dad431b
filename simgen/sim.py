"""Simulation-ready MuJoCo models of candidate designs: the embodiment's solids, the actuators, scenes.

Kept apart from the kinematic model of :mod:`simgen.model` (whose XML is a golden file and whose
numbers the replay validates): same bodies, joints and sites at the same places, plus everything
a simulator needs. Written as MJCF text with repr floats (full float64 precision) and compiled
through ``MjSpec.from_string``, so the file on disk and the model in memory are the same model.

The solids are the design's embodiment (:mod:`embody`): every part a capsule (a sphere where it has
no length), visual in group 2 and collision in group 3, mass from the collision solid at the
density. Which pairs can touch is the embodiment's rule (:meth:`embody.parts.Builder.pairs`), in
MuJoCo as explicit contact pairs, never as automatic contacts between the hand's bodies: parts
joined at one joint are paired through extra collision geoms of their checked stretches only
(``<part>_cut<n>``, no mass), so MuJoCo checks exactly the pairs and stretches the embodiment's
certificate covers. The hand's collision geoms still meet the scene's floor.

The actuators (:mod:`drive`): joint ``k``'s actuator (its box, with its datasheet mass) is mounted
in the body joint ``k`` turns in, centred on joint ``k``'s housing with its shaft along the axis
(:mod:`drive.mounts`; the housing is grown to hold it, and is the actuator's case: it adds no mass of
its own); one ``position`` actuator per hinge with
the actuator's figures, none scaled by the hand: ``forcerange`` its stall torque, ``kp`` its stall
torque over :data:`SERVO_STALL_ERROR` (full torque at that position error), ``kv`` its
torque-speed slope (stall torque over no-load speed: the motor's own back-EMF braking), the
joint's ``armature`` its reflected inertia where the datasheet gives one. Without actuators the
model is passive (no ``<actuator>``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from simgen.engine import one_line
from simgen.geometry import RGBA, layout
from simgen.model import ModelError, _num, _topology, _vec, _vec32, compile_spec
from synth import dq
from synth.kinematics import unwrap_angles
from synth.spline import clamped_spline_range

if TYPE_CHECKING:  # annotations only
    from drive.catalogue import Actuator
    from embody.model import Embodiment
    from simgen.options import SimOptions
    from synth.topology import Topology

__all__ = ["motion_range", "SimModel", "sim_model", "compile_sim", "scene_xml", "INERTIA_FLOOR",
           "SERVO_STALL_ERROR", "EMBODIMENT_TEXT"]

#: Position error (rad) at which a servo delivers its stall torque: ``kp = stall / SERVO_STALL_ERROR``.
#: A smart servo's position loop saturates within a few degrees (the DYNAMIXEL X series' default
#: gains reach their current limit within about 3 degrees): 0.05 rad.
SERVO_STALL_ERROR = 0.05
#: Lower bound (kg m^2) on every principal moment of inertia of a simulation model's bodies.
INERTIA_FLOOR = 1e-14
#: Name of the MJCF custom text that says which embodiment (and actuators) a model was built with.
EMBODIMENT_TEXT = "binary_hands.embodiment"
#: The stiffest servo mode must stay below this fraction of the integrator's limit ``omega h < 2``
#: (implicitfast); the timestep is lowered to keep it.
_STEP_MARGIN = 0.5


def motion_range(angles: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` ``(J,)``: the exact extremes of the clamped cubic spline through the unwrapped
    angles ``(M, J)`` (the smooth motion validate replays): the knots and the spline's stationary
    points between them."""
    return clamped_spline_range(unwrap_angles(angles))


@dataclass(frozen=True)
class SimModel:
    """A simulation-ready model: its MJCF text and what the physics checks need to read it.

    ``xml``: the model; ``unit``: metres per task unit; ``joint_order``: joint indices in
    MuJoCo's (depth-first) qpos / ctrl order, so ``qpos_address[k]`` is ``joint_order.index(k)``;
    ``keyframes``: ``(M, J)`` qpos of ``pos1..posM`` in MuJoCo's order; ``body_mass``: each joint's
    body's mass from its solids ``(J,)`` (kg, joint-index order; actuators apart); ``motor_mass``:
    each joint's actuator's mass ``(J,)`` (kg, 0 without); ``pairs``: the contact pairs (geom names);
    ``embodiment``: its name; ``actuators``: each joint's actuator name (``None``: passive);
    ``scale``: the length scale in metres.
    """

    xml: str
    unit: float
    joint_order: tuple[int, ...]
    keyframes: np.ndarray
    body_mass: np.ndarray
    motor_mass: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    embodiment: str
    actuators: tuple[str, ...] | None
    scale: float
    options: SimOptions

    @property
    def qpos_address(self) -> np.ndarray:
        adr = np.empty(len(self.joint_order), dtype=int)
        adr[list(self.joint_order)] = np.arange(len(self.joint_order))
        return adr

    @property
    def hand_mass(self) -> float:
        """The whole hand's mass, actuators included (kg)."""
        return float(self.body_mass.sum() + self.motor_mass.sum())


def _shape(a, b, r, f, L):
    """MJCF attributes of the capsule ``a -> b`` of radius ``r`` (task units; ``f`` metres per
    unit). A segment shorter than 1e-4 L (a finger whose tip is on its line, a link between lines
    that meet) is a sphere: MuJoCo refuses fromto points closer than its absolute minimum, and the
    shapes differ by less than 1e-4 L."""
    if np.linalg.norm(b - a) * f < 2e-4 * L:
        return dict(type="sphere", pos=_vec(0.5 * (a + b) * f), size=_num(r * f))
    return dict(type="capsule", fromto=_vec(np.concatenate([a * f, b * f])), size=_num(r * f))


def _motor_quat(axis: np.ndarray, shaft: int) -> np.ndarray:
    """A rotation taking the box's ``shaft``-th local axis onto ``axis``."""
    local = np.zeros(3)
    local[shaft] = 1.0
    return dq.shortest_arc(local, axis)


def sim_model(topology: Topology, axes: npt.ArrayLike, reference_poses: npt.ArrayLike,
              targets: npt.ArrayLike, angles: npt.ArrayLike, *, options: SimOptions | None = None,
              unit: str = "m", scale: float | None = None, name: str = "sim",
              fingerprint: str | None = None, embodiment: Embodiment | None = None,
              actuators: Sequence[Actuator | None] | None = None,
              joint_range: tuple[npt.ArrayLike, npt.ArrayLike] | None = None) -> SimModel:
    """The simulation-ready model of one design (:class:`SimModel`; module docstring).

    ``axes (J, 6)``, ``reference_poses (b, 8)``, ``targets (b, M, 8)`` and ``angles (M, J)`` (the
    design's joint angles at the task positions, joint-index order) in the task's ``unit`` and
    radians; ``scale``: the task's length scale (default: that of the poses). ``embodiment``: the
    solids (default: :func:`embody.model.default_embodiment` at the default radii);
    ``actuators``: one per joint (``None``: a passive model), their housings grown to hold them
    (:func:`drive.mounts.mounted_embodiment`); ``joint_range``: ``(lo, hi)`` of the motion in
    radians (default :func:`motion_range`), widened by the options' margin. ``fingerprint``: the
    design fingerprint it carries, as ``models/cand_<id>.xml`` does. Lengths are converted to
    metres here, once. Joint anchors, axes, sites and keyframes are the kinematic model's, so the
    kinematics are unchanged.
    """
    from embody.model import Radii, default_embodiment, design_of
    from embody.parts import embodiment_parts
    from simgen.options import SimOptions, unit_factor

    opt = options if options is not None else SimOptions.make()
    f = unit_factor(unit)
    topo = _topology(topology)
    lay = layout(topo, axes, reference_poses, targets, scale=scale)
    pl = lay.plan
    J, b = pl.joint_count, pl.fingertip_count
    ang = np.array(angles, dtype=float)
    if ang.ndim != 2 or ang.shape[1] != J or not np.isfinite(ang).all():
        raise InputError(f"angles: topology {topo.notation} needs finite angles of shape (M, {J}), got {ang.shape}")
    if actuators is not None and len(actuators) != J:
        raise InputError(f"actuators: the design has {J} joints, {len(actuators)} actuators given")
    L = lay.scale * f
    design = design_of(topo, axes, ang, reference_poses, targets, lay.scale)
    emb = embodiment if embodiment is not None else default_embodiment(design, Radii.relative(lay.scale))
    if actuators is not None:
        from drive.mounts import mounted_embodiment

        emb = mounted_embodiment(emb, actuators, f)
    bends = bool(len(emb.bend)) and bool(np.all(np.isfinite(emb.bend)))
    _, parts, pairs = embodiment_parts(design, emb, bends)
    # A housing holding an actuator is the actuator's own case: its mass is the actuator's (on the
    # motor box below), not the capsule's volume at the density.
    carried = np.array([parts.kind[n] == "housing" and actuators is not None and actuators[int(parts.body[n])]
                        is not None for n in range(parts.count)], dtype=bool)
    lo, hi = motion_range(ang) if joint_range is None else (np.asarray(joint_range[0], float),
                                                           np.asarray(joint_range[1], float))
    lo, hi = lo - opt.range_margin, hi + opt.range_margin
    order = []
    stack = list(reversed(pl.roots))
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(reversed(pl.children[k]))
    keys = unwrap_angles(ang)[:, order] if J else np.zeros((len(ang), 0))

    def build(dt: float) -> tuple[str, np.ndarray, np.ndarray, tuple]:
        root = ET.Element("mujoco", model=name)
        # boundinertia: MuJoCo refuses principal moments below mjMINVAL = 1e-15 kg m^2, an absolute
        # limit a real hand under ~5 mm reaches (a capsule's moment about its own axis, 0.5 m r^2,
        # goes as L^5). Raising such moments to 10 mjMINVAL keeps every mass exact.
        ET.SubElement(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="auto",
                      boundinertia=_num(INERTIA_FLOOR))
        custom = ET.SubElement(root, "custom")
        if fingerprint is not None:
            from simgen.files import FINGERPRINT_TEXT

            ET.SubElement(custom, "text", name=FINGERPRINT_TEXT, data=fingerprint)
        said = emb.name + ("" if actuators is None else
                           "; actuators " + ", ".join(f"j{k}={a.name}" for k, a in enumerate(actuators) if a))
        ET.SubElement(custom, "text", name=EMBODIMENT_TEXT, data=said)
        ET.SubElement(root, "option", timestep=_num(dt), integrator="implicitfast",
                      gravity=_vec(np.asarray(opt.gravity) * opt.gravity_magnitude))
        d_hand = ET.SubElement(ET.SubElement(root, "default"), "default", {"class": "hand"})
        ET.SubElement(d_hand, "joint", type="hinge")
        ET.SubElement(ET.SubElement(d_hand, "default", {"class": "visual"}), "geom", group="2", contype="0",
                      conaffinity="0", density="0")
        # Hand-hand contacts only through the explicit pairs below; the floor (contype 1,
        # conaffinity 2) still meets the hand (contype 2, conaffinity 1).
        ET.SubElement(ET.SubElement(d_hand, "default", {"class": "collision"}), "geom", group="3", contype="2",
                      conaffinity="1", density=_num(opt.density), rgba="0.8 0.3 0.3 0.5")
        ET.SubElement(ET.SubElement(d_hand, "default", {"class": "stretch"}), "geom", group="3", contype="0",
                      conaffinity="0", density="0", rgba="0.3 0.8 0.3 0.3")
        world = ET.SubElement(root, "worldbody")
        elems = {-1: world}
        parent = pl.topology.joint_parent
        for k in order:
            el = ET.SubElement(elems[int(parent[k])], "body", name=f"b{k}", childclass="hand")
            jattr = dict(name=f"j{k}", pos=_vec(lay.anchor[k] * f), axis=_vec(lay.axis[k]),
                         range=f"{_num(lo[k])} {_num(hi[k])}")
            act_k = actuators[k] if actuators is not None else None
            if act_k is not None and act_k.reflected_inertia:
                jattr["armature"] = _num(act_k.reflected_inertia)
            ET.SubElement(el, "joint", jattr)
            elems[k] = el
        for n in range(parts.count):
            shape = _shape(parts.a[n], parts.b[n], parts.radius[n], f, L)
            kind = parts.kind[n]
            colour = RGBA["axis"] if kind == "housing" else RGBA[kind]
            el = elems[int(parts.body[n])]
            ET.SubElement(el, "geom", dict(shape, name=f"{parts.name[n]}_visual", rgba=_vec32(colour),
                                           **{"class": "visual"}))
            extra = {"density": "0"} if carried[n] else {}
            ET.SubElement(el, "geom", dict(shape, name=parts.name[n], **extra, **{"class": "collision"}))
        # The checked stretches of joined parts: one geom per distinct stretch of a part.
        stretch: dict[tuple[int, float, float], str] = {}
        pair_names = []
        for (i, j), sp in zip(pairs.index, pairs.span):
            names = []
            for side, part in ((0, int(i)), (1, int(j))):
                lo_s, hi_s = float(sp[side, 0]), float(sp[side, 1])
                if lo_s == 0.0 and hi_s == 1.0:
                    names.append(parts.name[part])
                    continue
                key = (part, lo_s, hi_s)
                if key not in stretch:
                    stretch[key] = f"{parts.name[part]}_cut{sum(1 for k in stretch if k[0] == part)}"
                    a, d = parts.a[part], parts.b[part] - parts.a[part]
                    ET.SubElement(elems[int(parts.body[part])], "geom",
                                  dict(_shape(a + lo_s * d, a + hi_s * d, parts.radius[part], f, L),
                                       name=stretch[key], **{"class": "stretch"}))
                names.append(stretch[key])
            pair_names.append((names[0], names[1]))
        motor = np.zeros(J)
        if actuators is not None:
            from drive.mounts import box_axes

            housing_of = {int(parts.body[n]): n for n in range(parts.count) if parts.kind[n] == "housing"}
            for k, a in enumerate(actuators):
                if a is None:
                    continue
                n = housing_of[k]
                centre = 0.5 * (parts.a[n] + parts.b[n]) * f
                along, w, h, _ = box_axes(a)
                quat = _motor_quat(lay.axis[k], 0)
                ET.SubElement(elems[int(parent[k])], "geom", dict(
                    name=f"motor{k}", type="box", pos=_vec(centre), quat=_vec(quat),
                    size=_vec([0.5 * along, 0.5 * w, 0.5 * h]), mass=_num(a.mass), rgba=_vec32(RGBA["palm"]),
                    group="2", contype="0", conaffinity="0"))
                motor[k] = a.mass
        for g, (gname, body, kind, _gtype) in enumerate(pl.geoms):
            if kind.startswith("frame_"):  # fingertip frames: visual only, as in the display model
                ends = lay.geom_pos[g] * f, dq.matrix_from_quat(lay.geom_quat[g])[:, 2] * lay.geom_size[g, 1] * f
                ET.SubElement(elems[body], "geom", dict(
                    type="capsule", fromto=_vec(np.concatenate([ends[0] - ends[1], ends[0] + ends[1]])), name=gname,
                    size=_num(lay.geom_size[g, 0] * f), rgba=_vec32(RGBA[kind]), **{"class": "visual"}))
        for i, k in enumerate(pl.last_joint):
            ET.SubElement(elems[k], "site", name=f"tip{i + 1}", pos=_vec(lay.tip_pos[i] * f),
                          quat=_vec(lay.tip_quat[i]), size=_num(lay.site_size["tip"] * f), rgba=_vec32(RGBA["tip"]))
            if opt.payload > 0:
                pb = ET.SubElement(elems[k], "body", name=f"payload{i + 1}", pos=_vec(lay.tip_pos[i] * f))
                # A point mass at the fingertip; the tiny inertia (radius of gyration 1e-3 L) only
                # keeps MuJoCo's positive-inertia check happy and adds nothing measurable to any torque.
                I = opt.payload * (1e-3 * L) ** 2
                ET.SubElement(pb, "inertial", pos="0 0 0", mass=_num(opt.payload), diaginertia=_vec([I, I, I]))
        for i in range(b):
            for m in range(lay.target_pos.shape[1]):
                ET.SubElement(world, "site", name=f"target{i + 1}_{m + 1}", pos=_vec(lay.target_pos[i, m] * f),
                              quat=_vec(lay.target_quat[i, m]), size=_num(lay.site_size["target"] * f),
                              rgba=_vec32(RGBA["target"]), group="4")
        if pair_names:
            contact = ET.SubElement(root, "contact")
            for g1, g2 in pair_names:
                ET.SubElement(contact, "pair", geom1=g1, geom2=g2)
        if J:
            if actuators is not None:
                act = ET.SubElement(root, "actuator")
                for k in order:
                    a = actuators[k]
                    if a is None:
                        continue
                    ET.SubElement(act, "position", {
                        "name": f"j{k}", "joint": f"j{k}", "kp": _num(a.stall_torque / SERVO_STALL_ERROR),
                        "kv": _num(a.stall_torque / a.no_load_speed), "forcerange": f"{_num(-a.stall_torque)} "
                        f"{_num(a.stall_torque)}"})  # no ctrlrange: a feedforward set-point leaves the range
            kf = ET.SubElement(root, "keyframe")
            for m, q in enumerate(keys):
                attrs = {"name": f"pos{m + 1}", "qpos": _vec(q)}
                if actuators is not None and all(a is not None for a in actuators):
                    attrs["ctrl"] = _vec(q)
                ET.SubElement(kf, "key", attrs)
        ET.indent(root, space="  ")
        return ET.tostring(root, encoding="unicode") + "\n", motor, np.zeros(0), tuple(pair_names)

    xml, motor, _, pair_names = build(opt.timestep)
    if actuators is not None and J:
        # The stiffest servo mode is kp against the joint's inertia at the first keyframe: keep
        # omega h within the integrator's reach by lowering the timestep where needed.
        model = compile_sim(xml)
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, 0)
        mujoco.mj_forward(model, data)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        kp = np.array([a.stall_torque / SERVO_STALL_ERROR if a is not None else 0.0
                       for a in (actuators[k] for k in order)])
        omega = float(np.sqrt(np.max(kp / np.maximum(np.diag(M), 1e-300)))) if kp.size else 0.0
        dt = min(opt.timestep, _STEP_MARGIN * 2.0 / omega) if omega > 0 else opt.timestep
        if dt < opt.timestep:
            xml, motor, _, pair_names = build(dt)
    body_mass = np.zeros(J)
    np.add.at(body_mass, parts.body, np.where(carried, 0.0, _volume(parts) * f ** 3 * opt.density))
    return SimModel(xml=xml, unit=f, joint_order=tuple(order), keyframes=keys, body_mass=body_mass,
                    motor_mass=motor, pairs=pair_names, embodiment=emb.name,
                    actuators=None if actuators is None else tuple(a.name if a else "" for a in actuators),
                    scale=L, options=opt)


def _volume(parts) -> np.ndarray:
    from embody.parts import capsule_volume

    return capsule_volume(parts.radius, np.linalg.norm(parts.b - parts.a, axis=-1))


def compile_sim(xml: str) -> mujoco.MjModel:
    """Compile simulation-model text through MjSpec; :class:`ModelError` on any error or warning."""
    try:
        spec = mujoco.MjSpec.from_string(xml)
    except ValueError as exc:
        raise ModelError(f"MuJoCo rejected the generated model: {one_line(exc)}") from None
    return compile_spec(spec)


def scene_xml(model_file: str, sim: SimModel, lowest: float) -> str:
    """``scene_<id>.xml``: includes ``model_file`` and adds a floor (normal against gravity) a
    tenth of the hand's size below its lowest point ``lowest`` (metres along ``-gravity``), a
    light and a camera-friendly visual setup."""
    g = np.asarray(sim.options.gravity, dtype=np.float64)
    up = -g
    root = ET.Element("mujoco", model=f"scene {model_file}")
    ET.SubElement(root, "include", file=model_file)
    vis = ET.SubElement(root, "visual")
    ET.SubElement(vis, "headlight", diffuse="0.6 0.6 0.6", ambient="0.3 0.3 0.3", specular="0 0 0")
    ET.SubElement(vis, "global", azimuth="120", elevation="-20")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", type="2d", name="groundplane", builtin="checker", mark="edge",
                  rgb1="0.2 0.3 0.4", rgb2="0.1 0.2 0.3", markrgb="0.8 0.8 0.8", width="300", height="300")
    rep = _num(4.0 / sim.scale)  # texuniform repeats per metre: four checker tiles per hand size
    ET.SubElement(asset, "material", name="groundplane", texture="groundplane", texuniform="true",
                  texrepeat=f"{rep} {rep}", reflectance="0.2")
    wb = ET.SubElement(root, "worldbody")
    floor = (lowest - 0.1 * sim.scale) * up
    q = np.array([1.0 + up[2], -up[1], up[0], 0.0])
    q = q / np.linalg.norm(q) if q[0] > 1e-12 else np.array([0.0, 1.0, 0.0, 0.0])
    ET.SubElement(wb, "light", pos=_vec(floor + 3 * sim.scale * up), dir=_vec(g), directional="true")
    ET.SubElement(wb, "geom", name="floor", type="plane", size=f"0 0 {_num(0.05 * sim.scale)}", pos=_vec(floor),
                  quat=_vec(q), material="groundplane")
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"
