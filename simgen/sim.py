"""Simulation-ready MuJoCo models of candidate designs (issue 13): masses, actuators, collision solids, scenes.

Kept apart from the kinematic model of :mod:`simgen.model` (whose XML is a golden file and whose
numbers the replay validates): same bodies, joints and sites at the same places, plus everything
a simulator needs. Written as MJCF text with repr floats (full float64 precision) and compiled
through ``MjSpec.from_string``, so the file on disk and the model in memory are the same model.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from simgen.engine import one_line
from simgen.geometry import RGBA, Layout, layout
from simgen.model import ModelError, _num, _topology, _vec, _vec32, compile_spec
from synth import dq
from synth.kinematics import unwrap_angles
from synth.spline import clamped_spline_range

if TYPE_CHECKING:  # annotations only (simgen.options is imported lazily at run time)
    from simgen.options import SimOptions
    from synth.topology import Topology

__all__ = ["motion_range", "SimModel", "SimGeom", "sim_geometry", "sim_model", "compile_sim", "scene_xml",
           "INERTIA_FLOOR", "MIN_SHAFT_RADII"]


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
    ``keyframes``: ``(M, J)`` qpos of ``pos1..posM`` in MuJoCo's order; ``body_mass``: the mass
    of each joint's body ``(J,)``, joint-index order, from the collision geometry (kg);
    ``weight_unit``: ``W = m g L`` (N m); ``excludes``: body-name pairs excluded explicitly.
    """

    xml: str
    unit: float
    joint_order: tuple[int, ...]
    keyframes: np.ndarray
    body_mass: np.ndarray
    weight_unit: float
    excludes: tuple[tuple[str, str], ...]
    scale: float  # L in metres
    options: SimOptions

    @property
    def qpos_address(self) -> np.ndarray:
        adr = np.empty(len(self.joint_order), dtype=int)
        adr[list(self.joint_order)] = np.arange(len(self.joint_order))
        return adr


def _segment_distance(p1, q1, p2, q2) -> float:
    """Distance between segments ``p1 q1`` and ``p2 q2`` (closest points, clamped; Ericson 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    den = a * e - b * b
    s = np.clip((b * f - c * e) / den, 0.0, 1.0) if den > 1e-12 * a * e else 0.0
    t = (b * s + f) / e
    if t < 0.0 or t > 1.0:
        t = float(np.clip(t, 0.0, 1.0))
        s = float(np.clip((b * t - c) / a, 0.0, 1.0))
    return float(np.linalg.norm(p1 + s * d1 - (p2 + t * d2)))


#: Lower bound (kg m^2) on every principal moment of inertia of a simulation model's bodies.
INERTIA_FLOOR = 1e-14


def _capsule_volume(r, h):
    return np.pi * r * r * 2.0 * h + 4.0 / 3.0 * np.pi * r ** 3


#: Shortest housing of a joint, in shaft radii, between its capsule's cap centres (the capsule is
#: then 4 radii = two diameters long): a bearing shorter than about its bore cannot carry the
#: link's bending moment, so a joint whose attachment feet coincide still gets a real housing.
MIN_SHAFT_RADII = 2.0


@dataclass(frozen=True)
class SimGeom:
    """One solid of a simulation model: ``kind`` (``shaft``, ``link``, ``palm``, ``finger``), the
    joint index of its ``body``, ``shape`` (``capsule`` / ``sphere``), the segment ``a -> b``
    (task units, world frame at ``qpos = 0``; ``a == b`` for a sphere) and its ``radius``."""

    name: str
    body: int
    kind: str
    shape: str
    a: np.ndarray
    b: np.ndarray
    radius: float


def sim_geometry(lay: Layout, options: SimOptions) -> list:
    """The solids a designer builds for the design of ``lay`` (:class:`SimGeom`, task units).

    Attachment points come from the design itself: the feet of the common normal
    (:func:`synth.lines.common_normal`) of each joint line with its parent's and its children's
    lines, and the foot of the perpendicular from a fingertip to its last joint's line. Unlike the
    display layout nothing is clamped: a link is built where the common normal is.

    - ``shaft<k>`` (the bearing / housing on joint ``k``'s line, ``shaft_radius``): a capsule over
      the segment of the line between its extreme attachment feet (incoming link, outgoing links,
      finger); its hemispherical ends are the margin of one shaft radius beyond the outermost feet.
      A segment shorter than ``MIN_SHAFT_RADII`` radii is lengthened symmetrically to it.
    - ``link<c>`` (``link_radius``, body of ``c``'s parent): the common normal from the parent's
      line to ``c``'s line.
    - ``palm<k>`` (``palm_radius``) at a split: a sphere at the mean of the outgoing feet.
    - ``finger<i>`` (``link_radius``): from the fingertip's foot on its last line to the fingertip.

    Parallel lines have a whole family of common normals; the one through the parent's anchor is
    taken (the layout's incoming foot), which keeps the parent's housing shortest.
    """
    from synth import lines as _lines

    pl = lay.plan
    J = pl.joint_count
    s, anchor, L = lay.axis, lay.anchor, lay.scale
    r_shaft, r_link, r_palm = (options.shaft_radius * L, options.link_radius * L, options.palm_radius * L)
    plk = np.concatenate([s, np.cross(anchor, s)], axis=-1) if J else np.zeros((0, 6))
    pp, pc = pl.pair_parent, pl.pair_child
    if len(pp):
        fa, fb, _, alpha = _lines.common_normal(plk[pp], plk[pc])
        fa, fb = np.array(fa), np.array(fb)
        # common_normal's own parallel test (sin < 1e-9); for those pairs it picks a point near
        # the origin, arbitrary here: slide the normal to the parent's anchor instead.
        par = np.abs(np.sin(alpha)) < 1e-9
        if par.any():
            fa[par] = anchor[pp[par]]
            d = s[pc[par]]
            fb[par] = anchor[pc[par]] + np.sum((fa[par] - anchor[pc[par]]) * d, -1)[:, None] * d
    else:
        fa = fb = np.zeros((0, 3))
    feet: list[list[np.ndarray]] = [[] for _ in range(J)]
    for n in range(len(pp)):
        feet[pp[n]].append(fa[n])
        feet[pc[n]].append(fb[n])
    tip_foot = {}
    for i, k in enumerate(pl.last_joint):
        if k >= 0:
            tip_foot[i] = anchor[k] + float((lay.tip_pos[i] - anchor[k]) @ s[k]) * s[k]
            feet[k].append(tip_foot[i])
    out = []
    link_of = {int(c): n for n, c in enumerate(pc)}
    for k in range(J):
        t = np.array([(x - anchor[k]) @ s[k] for x in feet[k]]) if feet[k] else np.zeros(1)
        lo, hi = float(t.min()), float(t.max())
        short = MIN_SHAFT_RADII * r_shaft - (hi - lo)
        if short > 0:
            lo, hi = lo - 0.5 * short, hi + 0.5 * short
        out.append(SimGeom(f"shaft{k}", k, "shaft", "capsule", anchor[k] + lo * s[k], anchor[k] + hi * s[k], r_shaft))
        kids = pl.children[k]
        for c in kids:
            n = link_of[c]
            out.append(SimGeom(f"link{c}", k, "link", "capsule", fa[n], fb[n], r_link))
        if len(kids) >= 2:
            centre = np.mean([fa[link_of[c]] for c in kids], axis=0)
            out.append(SimGeom(f"palm{k}", k, "palm", "sphere", centre, centre, r_palm))
    for i, k in enumerate(pl.last_joint):
        if k >= 0:
            out.append(SimGeom(f"finger{i + 1}", k, "finger", "capsule", tip_foot[i], lay.tip_pos[i].copy(), r_link))
    return out


def sim_model(topology: Topology, axes: npt.ArrayLike, reference_poses: npt.ArrayLike,
              targets: npt.ArrayLike, angles: npt.ArrayLike, *, options: SimOptions | None = None,
              unit: str = "m", scale: float | None = None, name: str = "sim",
              fingerprint: str | None = None) -> SimModel:
    """The simulation-ready model of one design (:class:`SimModel`).

    ``fingerprint``: the design fingerprint (:func:`simgen.files.design_fingerprint`) it carries,
    as ``models/cand_<id>.xml`` does, so that a reader can tell it is the design of the run.

    Same arguments as :func:`build_spec` plus ``angles`` ``(M, J)`` (the design's joint angles at
    the task positions, joint-index order: joint ranges and keyframes), ``options`` a
    :class:`simgen.options.SimOptions` and the task's ``unit``. Lengths in the task's unit are
    converted to metres here, once. Menagerie conventions: classes ``visual`` (group 2, no
    contacts, no mass) and ``collision`` (group 3, density), capsules by ``fromto``, limited
    joints with damping and armature, one ``position`` actuator per hinge named after it, keyframes
    ``pos1..posM``, gravity on.

    Geometry (:func:`sim_geometry`): what a designer builds, not the display model's constants.
    Each joint's housing ``shaft<k>`` (``shaft_radius``) is a capsule on its line over the
    segment between its attachment points: the foot of the incoming link's common normal and the
    feet of the outgoing links / the finger (:func:`synth.lines.common_normal`, unclamped); the
    capsule's round ends add one shaft radius beyond the outermost feet, and a housing shorter
    than ``MIN_SHAFT_RADII`` (2) radii between its end centres is lengthened to that about its
    middle. Links (``link_radius``) are capsules along the common normals (``fromto``), palms
    spheres at splits, fingers capsules from the fingertip's foot on its line to the fingertip.
    Visual and collision geoms are the same solids; masses and inertias are MuJoCo's, from the
    collision solids at ``density`` (``body_mass`` repeats the sum). Joint anchors, axes, sites
    and keyframes are the kinematic model's, so the kinematics are unchanged.

    Contact exclusions (the shared-joint rule): bodies rigidly connected through a joint whose line
    passes through both bodies' geoms touch at that joint for every angle, by construction, and are
    excluded. That is parent-child (MuJoCo's own filter: the parent's link ends on the child's
    line, where the child's shaft lies), siblings whose joint housings overlap at ``qpos = 0``
    (each housing is fixed relative to the common parent, so they overlap at every angle), and
    grandparent-child when the child's line passes within ``2 max(shaft, link radius)``
    of the middle joint's line (a near-zero link: the child's shaft sits inside the middle joint,
    where the grandparent's link arrives). Every other pair of the hand's bodies is checked.
    """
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
    L = lay.scale * f
    solids = sim_geometry(lay, opt)
    body_mass = np.zeros(J)
    for sg in solids:
        r = sg.radius * f
        half = 0.5 * float(np.linalg.norm(sg.b - sg.a)) * f
        body_mass[sg.body] += opt.density * (4.0 / 3.0 * np.pi * r ** 3 if sg.shape == "sphere"
                                             else _capsule_volume(r, half))
    total = float(body_mass.sum())
    g_mag = opt.gravity_magnitude
    W = max(total, 1e-300) * (g_mag if g_mag > 0 else 9.81) * L  # actuator scale even in zero gravity
    lo, hi = motion_range(ang) if J else (np.zeros(0), np.zeros(0))
    lo, hi = lo - opt.range_margin, hi + opt.range_margin
    order = []
    stack = list(reversed(pl.roots))
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(reversed(pl.children[k]))
    keys = unwrap_angles(ang)[:, order] if J else np.zeros((len(ang), 0))

    # The stiffest mode is a servo against the armature alone: omega = sqrt(kp / armature). The
    # semi-implicit integrator needs omega h < 2 for that spring; 1 keeps 6 steps per period.
    omega = np.sqrt(opt.kp * W / max(opt.armature * total * L * L, 1e-300)) if opt.armature > 0 else np.inf
    dt = min(opt.timestep, 1.0 / omega) if np.isfinite(omega) else opt.timestep
    root = ET.Element("mujoco", model=name)
    # boundinertia: MuJoCo refuses principal moments below mjMINVAL = 1e-15 kg m^2, an absolute
    # limit a real hand under ~5 mm reaches (a capsule's moment about its own axis, 0.5 m r^2,
    # goes as L^5: 3e-16 for a 3 mm hand). Raising such moments to 10 mjMINVAL keeps every
    # mass (hence every gravity and payload torque) exact and adds less than the armature.
    ET.SubElement(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="auto",
                  boundinertia=_num(INERTIA_FLOOR))
    if fingerprint is not None:
        from simgen.files import FINGERPRINT_TEXT

        ET.SubElement(ET.SubElement(root, "custom"), "text", name=FINGERPRINT_TEXT, data=fingerprint)
    ET.SubElement(root, "option", timestep=_num(dt), integrator="implicitfast",
                  gravity=_vec(np.asarray(opt.gravity) * g_mag))
    d_hand = ET.SubElement(ET.SubElement(root, "default"), "default", {"class": "hand"})
    # Damping in units of W T, T = sqrt(L / g) the hand's pendulum time (the time unit the motion is
    # scaled to): the servo's time constant damping / kp is then the same fraction of the motion at
    # every size, and so is the damping torque at the motion's joint speeds (~1 / T).
    T = math.sqrt(L / (g_mag if g_mag > 0 else 9.81))
    ET.SubElement(d_hand, "joint", type="hinge", damping=_num(opt.damping * W * T),
                  armature=_num(opt.armature * total * L * L))
    F = opt.force_limit * W
    ET.SubElement(d_hand, "position", kp=_num(opt.kp * W), forcerange=f"{_num(-F)} {_num(F)}")
    ET.SubElement(ET.SubElement(d_hand, "default", {"class": "visual"}), "geom", group="2", contype="0",
                  conaffinity="0", density="0")
    ET.SubElement(ET.SubElement(d_hand, "default", {"class": "collision"}), "geom", group="3",
                  density=_num(opt.density), rgba="0.8 0.3 0.3 0.5")
    world = ET.SubElement(root, "worldbody")
    elems = {-1: world}
    parent = pl.topology.joint_parent
    for k in order:
        el = ET.SubElement(elems[int(parent[k])], "body", name=f"b{k}", childclass="hand")
        ET.SubElement(el, "joint", name=f"j{k}", pos=_vec(lay.anchor[k] * f), axis=_vec(lay.axis[k]),
                      range=f"{_num(lo[k])} {_num(hi[k])}")
        elems[k] = el
    for sg in solids:
        parent_el = elems[sg.body]
        if sg.shape == "sphere":
            shape = dict(type="sphere", pos=_vec(sg.a * f))
        else:
            shape = dict(type="capsule", fromto=_vec(np.concatenate([sg.a * f, sg.b * f])))
            # A segment shorter than 1e-4 L (a finger whose tip is on its line, a link between
            # lines that meet) is a sphere: MuJoCo refuses fromto points closer than its absolute
            # minimum, and the shapes differ by < 1e-4 L.
            if np.linalg.norm(sg.b - sg.a) * f < 2e-4 * L:
                shape = dict(type="sphere", pos=_vec(0.5 * (sg.a + sg.b) * f))
        vis = dict(shape, size=_num(sg.radius * f))
        # A housing is the joint itself: drawn in the joint colour of the kinematic model's axes.
        colour = RGBA["axis"] if sg.kind == "shaft" else RGBA[sg.kind]
        ET.SubElement(parent_el, "geom", dict(vis, name=f"{sg.name}_visual", rgba=_vec32(colour),
                                               **{"class": "visual"}))
        ET.SubElement(parent_el, "geom", dict(vis, name=sg.name, **{"class": "collision"}))
    for g, (gname, body, kind, _gtype) in enumerate(pl.geoms):
        if kind.startswith("frame_"):  # fingertip frames: visual only, as in the display model
            ends = lay.geom_pos[g] * f, dq.matrix_from_quat(lay.geom_quat[g])[:, 2] * lay.geom_size[g, 1] * f
            ET.SubElement(elems[body], "geom", dict(
                type="capsule", fromto=_vec(np.concatenate([ends[0] - ends[1], ends[0] + ends[1]])), name=gname,
                size=_num(lay.geom_size[g, 0] * f), rgba=_vec32(RGBA[kind]), **{"class": "visual"}))
    for i, k in enumerate(pl.last_joint):
        ET.SubElement(elems[k], "site", name=f"tip{i + 1}", pos=_vec(lay.tip_pos[i] * f), quat=_vec(lay.tip_quat[i]),
                      size=_num(lay.site_size["tip"] * f), rgba=_vec32(RGBA["tip"]))
        if opt.payload > 0:
            pb = ET.SubElement(elems[k], "body", name=f"payload{i + 1}", pos=_vec(lay.tip_pos[i] * f))
            # A point mass at the fingertip; the tiny inertia (radius of gyration 1e-3 L) only keeps
            # MuJoCo's positive-inertia check happy and adds nothing measurable to any torque.
            I = opt.payload * (1e-3 * L) ** 2
            ET.SubElement(pb, "inertial", pos="0 0 0", mass=_num(opt.payload), diaginertia=_vec([I, I, I]))
    for i in range(b):
        for m in range(lay.target_pos.shape[1]):
            ET.SubElement(world, "site", name=f"target{i + 1}_{m + 1}", pos=_vec(lay.target_pos[i, m] * f),
                          quat=_vec(lay.target_quat[i, m]), size=_num(lay.site_size["target"] * f),
                          rgba=_vec32(RGBA["target"]), group="4")
    excludes: list[tuple[str, str]] = []
    # Siblings (children of one joint k) are two joints apart, so in general they can collide and
    # are checked. Each one's housing (shaft<u>) is a capsule on its own line: rotating about that
    # line leaves it in place, so relative to body k both housings never move. Housings that
    # overlap at qpos = 0 therefore overlap at every angle: excluded.
    housing = {sg.body: sg for sg in solids if sg.kind == "shaft"}
    for k in range(J):
        kids = pl.children[k]
        for x in range(len(kids)):
            for y in range(x + 1, len(kids)):
                hu, hv = housing[kids[x]], housing[kids[y]]
                if _segment_distance(hu.a, hu.b, hv.a, hv.b) < hu.radius + hv.radius:
                    excludes.append((f"b{kids[x]}", f"b{kids[y]}"))
    # The shared-joint rule: a body whose line passes closer to its parent joint's line than two
    # collision radii (a link shorter than 2 max(shaft, link radius)) has its shaft inside the
    # joint's geometry, where the grandparent's link arrives (it ends on that line): the two touch
    # at the joint for every angle, by construction, so the pair is excluded like parent-child.
    near = 2.0 * max(opt.shaft_radius, opt.link_radius) * lay.scale  # task units, as the lines
    plk = np.concatenate([lay.axis, np.cross(lay.anchor, lay.axis)], axis=-1) if J else np.zeros((0, 6))
    from synth import lines as _lines

    for c in range(J):
        pj = int(parent[c])
        if pj < 0 or parent[pj] < 0:
            continue
        fa, fb, _, _ = _lines.common_normal(plk[pj], plk[c])
        if float(np.linalg.norm(np.asarray(fa) - np.asarray(fb))) < near:
            excludes.append((f"b{int(parent[pj])}", f"b{c}"))
    if excludes:
        contact = ET.SubElement(root, "contact")
        for a, other in excludes:
            ET.SubElement(contact, "exclude", body1=a, body2=other)
    if J:
        act = ET.SubElement(root, "actuator")
        for k in order:
            ET.SubElement(act, "position", {"name": f"j{k}", "joint": f"j{k}", "class": "hand",
                                            "ctrlrange": f"{_num(lo[k])} {_num(hi[k])}"})
        kf = ET.SubElement(root, "keyframe")
        for m, q in enumerate(keys):
            ET.SubElement(kf, "key", name=f"pos{m + 1}", qpos=_vec(q), ctrl=_vec(q))
    ET.indent(root, space="  ")
    xml = ET.tostring(root, encoding="unicode") + "\n"
    return SimModel(xml=xml, unit=f, joint_order=tuple(order), keyframes=keys, body_mass=body_mass, weight_unit=W,
                    excludes=tuple(excludes), scale=L, options=opt)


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
