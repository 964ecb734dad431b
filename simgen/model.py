"""MuJoCo models of candidate designs: MjSpec, compiled MjModel, full-precision MJCF, in-place mapping.

Model structure (``CONVENTIONS.md``, issue 5): one body ``b<k>`` per joint following the tree
(joint ``k``'s body is a child of joint ``joint_parent[k]``'s body, root joints' bodies are
children of the world body); hinge joints ``j<k>`` with ``ref = 0`` in radians, so that
``qpos = 0`` is task position 1; every body frame is the world frame at ``qpos = 0``
(``pos = 0``, ``quat = 1``), so a joint's ``pos``/``axis`` are the candidate's line and the
site poses at any ``qpos`` are the product of exponentials of the paper's Eq. (1); fingertip
sites ``tip<i>`` (1-based) at the position-1 poses in the body of the branch's last joint (the
world body for an empty branch); the task's poses as world sites ``target<i>_<m>`` (fingertip
``i``, task position ``m``, both 1-based) for display.

Visual geometry (see :mod:`simgen.geometry`): a cylinder ``axis<k>`` on each joint line, a
capsule ``shaft<k>`` along the line over its attachment points, capsules ``link<c>`` along the
common normal from a joint's line to its child ``c``'s line, a sphere ``palm<k>`` at each split,
a capsule ``finger<i>`` from the last line to the fingertip and a small frame (capsules
``tip<i>_x``, ``_y``, ``_z``) at each fingertip. ``contype = conaffinity = 0`` unless
``collision=True`` (then every geom but the fingertip frames collides; MuJoCo's default
parent-child filter leaves adjacent links alone). Each body has an explicit inertial (unit
mass at its anchor, radius of gyration ``0.05 L``) and gravity is off: the models are
kinematic, nothing depends on masses.

Precision. ``MjSpec.to_xml`` prints about 6 significant digits (MuJoCo's precision switch
for it is a private C symbol); :func:`model_xml` serialises the spec itself, every float with
``repr`` (the shortest string that reads back to the identical float64), so that
``MjModel.from_xml_string(model_xml(spec))`` compiles to exactly ``spec.compile()`` (tested
array by array). MuJoCo's compiler normalises ``jnt_axis`` and site / geom quaternions
(float64, ``mjtNum``) but keeps a vector that is already unit to rounding bit for bit
(checked on mujoco 4.0.1); :mod:`simgen.geometry` normalises every axis and quaternion first,
so compiled fields equal the design's numbers.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import numpy.typing as npt

from hands_kernel.errors import HandError, InputError
from simgen.engine import one_line, watched
from simgen.geometry import COLLIDING, RGBA, Layout, layout, plan
from synth.topology import Topology, parse

__all__ = ["build_spec", "build_model", "model_xml", "compile_spec", "ModelError", "DesignMapping"]


class ModelError(HandError):
    """MuJoCo refused a generated model or warned while compiling it (a bug, not bad input)."""


def _topology(topology) -> Topology:
    return topology if isinstance(topology, Topology) else parse(topology)


_GEOM_TYPES = {
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}


def build_spec(topology: Topology, axes: npt.ArrayLike, reference_poses: npt.ArrayLike,
               targets: npt.ArrayLike | None = None, *, collision: bool = False, name: str = "cand",
               scale: float | None = None) -> mujoco.MjSpec:
    """The model of one design as an (uncompiled) ``mujoco.MjSpec``.

    ``topology``: :class:`~synth.topology.Topology` or notation; ``axes``: ``(J, 6)`` Plücker
    lines ``(s, s0)`` at the reference configuration; ``reference_poses``: ``(b, 8)`` position-1
    fingertip poses (dual quaternions); ``targets``: ``(b, M, 8)`` task poses shown as world
    sites, or ``None``; ``scale``: the length scale of the geometry (default: the largest
    fingertip distance from the origin, as ``Task.length_scale``). Raises :class:`InputError`
    on wrong shapes, NaN, zero-length or non-unit axes.
    """
    topo = _topology(topology)
    lay = layout(topo, axes, reference_poses, targets, scale=scale)
    return _spec_from_layout(lay, collision, name)


def _spec_from_layout(lay: Layout, collision: bool, name: str) -> mujoco.MjSpec:
    pl = lay.plan
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.compiler.degree = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.gravity = [0.0, 0.0, 0.0]
    world = spec.worldbody
    bodies: dict[int, mujoco.MjsBody] = {-1: world}
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    stack = list(reversed(pl.roots))
    parent_of = pl.topology.joint_parent
    order = []
    while stack:  # depth-first, the order MuJoCo numbers bodies in
        k = stack.pop()
        order.append(k)
        stack.extend(reversed(pl.children[k]))
    # Attribute assignment is about twice as fast as add_*(**kwargs) in mujoco's bindings.
    for k in order:
        body = bodies[int(parent_of[k])].add_body()
        body.name, body.explicitinertial, body.mass = f"b{k}", True, lay.mass
        body.ipos, body.inertia = lay.body_ipos[k], lay.body_inertia[k]
        joint = body.add_joint()
        joint.name, joint.type, joint.pos, joint.axis, joint.ref = f"j{k}", hinge, lay.anchor[k], lay.axis[k], 0.0
        bodies[k] = body
    sphere = mujoco.mjtGeom.mjGEOM_SPHERE

    def site(parent, sname, pos, quat, size, rgba):
        st = parent.add_site()
        st.name, st.type, st.pos, st.quat, st.size, st.rgba = sname, sphere, pos, quat, size, rgba

    tip_size, target_size = [lay.site_size["tip"], 0.0, 0.0], [lay.site_size["target"], 0.0, 0.0]
    for i, k in enumerate(pl.last_joint):
        site(bodies[k], f"tip{i + 1}", lay.tip_pos[i], lay.tip_quat[i], tip_size, RGBA["tip"])
    spec.default.geom.contype = spec.default.geom.conaffinity = 0
    for g, (gname, body, kind, gtype) in enumerate(pl.geoms):
        geom = bodies[body].add_geom()
        geom.name, geom.type, geom.pos, geom.quat = gname, _GEOM_TYPES[gtype], lay.geom_pos[g], lay.geom_quat[g]
        geom.size, geom.rgba = lay.geom_size[g], RGBA[kind]
        if collision and kind in COLLIDING:
            geom.contype = geom.conaffinity = 1
    for i in range(pl.fingertip_count):
        for m in range(lay.target_pos.shape[1]):
            site(world, f"target{i + 1}_{m + 1}", lay.target_pos[i, m], lay.target_quat[i, m], target_size,
                 RGBA["target"])
    return spec


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """Compile, turning any MuJoCo compiler error or warning into :class:`ModelError`."""
    with warnings.catch_warnings(record=True) as caught, watched() as mj_warnings:
        warnings.simplefilter("always")
        try:
            model = spec.compile()
        except ValueError as exc:
            raise ModelError(f"MuJoCo rejected the generated model: {one_line(exc)}") from None
    if caught or mj_warnings:
        raise ModelError(f"MuJoCo warned while compiling the generated model: "
                         f"{one_line(caught[0].message) if caught else mj_warnings[0]}")
    return model


def build_model(topology: Topology, axes: npt.ArrayLike, reference_poses: npt.ArrayLike,
                targets: npt.ArrayLike | None = None, *, collision: bool = False,
                name: str = "cand", scale: float | None = None) -> mujoco.MjModel:
    """:func:`build_spec`, compiled (same arguments); :class:`InputError` on bad input."""
    return compile_spec(build_spec(topology, axes, reference_poses, targets, collision=collision,
                                   name=name, scale=scale))


def _num(x) -> str:
    return repr(float(x) + 0.0)  # + 0.0 turns -0.0 into 0.0


def _vec(v) -> str:
    return " ".join(repr(float(x) + 0.0) for x in v)


def _vec32(v) -> str:
    """float32 fields (``rgba``): the shortest string that reads back to the same float32."""
    return " ".join(str(np.float32(x) + np.float32(0.0)) for x in v)



def model_xml(source: mujoco.MjSpec | Layout | Topology, axes: npt.ArrayLike | None = None,
              reference_poses: npt.ArrayLike | None = None, targets: npt.ArrayLike | None = None, *,
              collision: bool = False, name: str = "cand", scale: float | None = None,
              comment: str | None = None, texts: dict[str, str] | None = None) -> str:
    """MJCF text of a model with every number at full float64 precision.

    ``source``: an ``MjSpec`` made by :func:`build_spec` (then no other positional argument),
    a :class:`~simgen.geometry.Layout`, or a topology followed by the arguments of
    :func:`build_spec`. The spec is serialised element by element (bodies, inertials, hinge
    joints, sites, geoms and the attributes simgen sets) with ``repr`` floats, which read back
    to the identical float64, so ``MjModel.from_xml_string(model_xml(spec))`` equals
    ``spec.compile()`` array for array (tested). ``comment``: a line put at the top of the file
    (provenance). ``texts``: MJCF ``<custom><text name=... data=.../></custom>`` entries (the
    design fingerprint of :mod:`simgen.files`); MuJoCo stores them as model texts, no kinematic
    field reads them. Raises ``ValueError`` for a spec holding elements simgen does not make.
    """
    if isinstance(source, mujoco.MjSpec):
        if axes is not None or reference_poses is not None:
            raise TypeError("model_xml(spec) takes no design arguments")
        spec = source
    elif isinstance(source, Layout):
        spec = _spec_from_layout(source, collision, name)
    else:
        if axes is None or reference_poses is None:
            raise TypeError("model_xml needs a spec, a Layout, or topology, axes and reference_poses")
        spec = build_spec(source, axes, reference_poses, targets, collision=collision, name=name, scale=scale)
    return _spec_xml(spec, comment, texts)


_UNSUPPORTED = ("actuators", "sensors", "tendons", "equalities", "cameras", "lights", "meshes", "materials",
                "textures", "keys", "frames", "flexes", "pairs", "excludes", "hfields", "skins", "numerics",
                "texts", "tuples", "plugins")
_XML_GEOM = {v: k for k, v in _GEOM_TYPES.items()}
_XML_INERTIA = {
    mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE: "false",
    mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE: "true",
    mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO: "auto",
}


def _spec_xml(spec: mujoco.MjSpec, comment: str | None, texts: dict[str, str] | None = None) -> str:
    for field in _UNSUPPORTED:
        if len(getattr(spec, field)):
            raise ValueError(f"model_xml writes simgen's models only; the spec holds {field}")
    root = ET.Element("mujoco", model=spec.modelname)
    ET.SubElement(root, "compiler", angle="degree" if spec.compiler.degree else "radian",
                  inertiafromgeom=_XML_INERTIA[spec.compiler.inertiafromgeom])
    ET.SubElement(root, "option", gravity=_vec(spec.option.gravity))
    dflt = spec.default.geom
    ET.SubElement(ET.SubElement(root, "default"), "geom", contype=str(dflt.contype),
                  conaffinity=str(dflt.conaffinity))
    if texts:
        custom = ET.SubElement(root, "custom")
        for tname, data in texts.items():
            ET.SubElement(custom, "text", name=tname, data=data)
    identity = np.array([1.0, 0.0, 0.0, 0.0])

    def frame(attrs, el, quat="quat"):
        if np.any(el.pos != 0):
            attrs["pos"] = _vec(el.pos)
        q = getattr(el, quat)
        if np.any(q != identity):
            attrs[quat] = _vec(q)
        return attrs

    def fill(elem, body):
        if body.explicitinertial:
            attrs = dict(pos=_vec(body.ipos), mass=_num(body.mass), diaginertia=_vec(body.inertia))
            if np.any(body.iquat != identity):
                attrs["quat"] = _vec(body.iquat)
            ET.SubElement(elem, "inertial", attrs)
        for j in body.joints:
            if j.type != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"model_xml writes hinge joints only; joint {j.name!r} is {j.type.name}")
            ET.SubElement(elem, "joint", name=j.name, type="hinge", pos=_vec(j.pos), axis=_vec(j.axis),
                          ref=_num(j.ref))
        for st in body.sites:
            ET.SubElement(elem, "site", name=st.name, type=_XML_GEOM[st.type], pos=_vec(st.pos), quat=_vec(st.quat),
                          size=_vec(st.size), rgba=_vec32(st.rgba))
        for g in body.geoms:
            if g.type not in _XML_GEOM:
                raise ValueError(f"model_xml writes cylinders, capsules and spheres only; "
                                 f"geom {g.name!r} is {g.type.name}")
            attrs = dict(name=g.name, type=_XML_GEOM[g.type], size=_vec(g.size), pos=_vec(g.pos), quat=_vec(g.quat),
                         rgba=_vec32(g.rgba))
            if g.contype != dflt.contype or g.conaffinity != dflt.conaffinity:
                attrs.update(contype=str(g.contype), conaffinity=str(g.conaffinity))
            ET.SubElement(elem, "geom", attrs)
        for child in body.bodies:
            fill(ET.SubElement(elem, "body", frame(dict(name=child.name), child)), child)

    fill(ET.SubElement(root, "worldbody"), spec.worldbody)
    ET.indent(root, space="  ")
    head = "<!-- " + comment.replace("--", "- -") + " -->\n" if comment else ""
    return head + ET.tostring(root, encoding="unicode") + "\n"


class DesignMapping:
    """Writes a design into a compiled simgen model of the same topology, in place.

    Lets a validator compile one model per topology and replay thousands of candidates without
    recompiling. Index attributes (``numpy`` int arrays, joint-index / fingertip order):
    ``joint_ids`` ``(J,)``, ``body_ids`` ``(J,)``, ``qpos_addresses`` ``(J,)``,
    ``dof_addresses`` ``(J,)``, ``site_ids`` ``(b,)`` (``tip<i>``), ``target_site_ids``
    ``(b, M)`` (``target<i>_<m>``), ``geom_ids`` ``(G,)`` in :attr:`simgen.geometry.Plan.geoms` order.

    Raises :class:`InputError` if ``model`` is not a simgen model of ``topology``.
    """

    def __init__(self, model: mujoco.MjModel, topology):
        self.topology = topo = _topology(topology)
        self.plan = pl = plan(topo)

        def ids(kind, names):
            out = []
            for n in names:
                i = mujoco.mj_name2id(model, kind, n)
                if i < 0:
                    raise InputError(f"model has no {kind.name[6:].lower()} named {n!r}: "
                                     f"not a simgen model of {topo.notation}")
                out.append(i)
            return np.array(out, dtype=int)

        J, b = pl.joint_count, pl.fingertip_count
        if model.njnt != J or model.nbody != J + 1:
            raise InputError(f"model has {model.njnt} joints and {model.nbody - 1} bodies, "
                             f"topology {topo.notation} has {J}")
        self.joint_ids = ids(mujoco.mjtObj.mjOBJ_JOINT, [f"j{k}" for k in range(J)])
        self.body_ids = ids(mujoco.mjtObj.mjOBJ_BODY, [f"b{k}" for k in range(J)])
        if J and (model.jnt_type[self.joint_ids] != mujoco.mjtJoint.mjJNT_HINGE).any():
            raise InputError("model joints are not all hinges: not a simgen model")
        moved = np.any(model.body_pos[self.body_ids] != 0) or np.any(model.body_quat[self.body_ids] != (1, 0, 0, 0))
        if moved:
            raise InputError("model body frames are not the world frame at qpos = 0: not a simgen model")
        self.qpos_addresses = np.asarray(model.jnt_qposadr[self.joint_ids], dtype=int)
        self.dof_addresses = np.asarray(model.jnt_dofadr[self.joint_ids], dtype=int)
        self.site_ids = ids(mujoco.mjtObj.mjOBJ_SITE, [f"tip{i + 1}" for i in range(b)])
        M = 0
        while mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"target1_{M + 1}") >= 0:
            M += 1
        names = [f"target{i + 1}_{m + 1}" for i in range(b) for m in range(M)]
        self.target_site_ids = ids(mujoco.mjtObj.mjOBJ_SITE, names).reshape(b, M)
        self.geom_ids = ids(mujoco.mjtObj.mjOBJ_GEOM, [g[0] for g in pl.geoms])
        self._data = None

    @property
    def target_count(self) -> int:
        return self.target_site_ids.shape[1]

    def apply(self, model: mujoco.MjModel, axes: npt.ArrayLike, reference_poses: npt.ArrayLike,
              targets: npt.ArrayLike | None = None, *, geometry: bool = True,
              constants: bool = False, scale: float | None = None) -> Layout:
        """Write design ``axes`` ``(J, 6)`` / ``reference_poses`` ``(b, 8)`` into ``model`` in place.

        Always writes what kinematics reads: ``jnt_pos``, ``jnt_axis``, ``site_pos`` and
        ``site_quat`` of the fingertip sites and, if ``targets`` ``(b, M, 8)`` is given, of the
        target sites. ``geometry=True`` also writes the visual
        geometry (geom pose, size, bounding radius and box), the site sizes and the bodies'
        inertial positions, so that the model equals a freshly compiled one of this design
        (sizes follow the new length scale). ``constants=True`` then calls ``mj_setConst`` to
        refresh the derived dynamics constants (``dof_invweight0`` ...); kinematics
        (``mj_kinematics``) does not need it. Returns the :class:`~simgen.geometry.Layout`.

        The values are written as computed: :func:`~simgen.geometry.layout` normalises axes and
        quaternions, and MuJoCo's compiler keeps vectors that are unit to rounding unchanged,
        so the fields equal those of a fresh :func:`build_model` bit for bit (tested).
        """
        if targets is not None and np.shape(targets)[1:2] != (self.target_count,):
            raise InputError(f"targets: the model has {self.target_count} target positions, "
                             f"got shape {np.shape(targets)}")
        lay = layout(self.topology, axes, reference_poses, targets, scale=scale, geometry=geometry)
        j = self.joint_ids
        model.jnt_pos[j] = lay.anchor
        model.jnt_axis[j] = lay.axis
        model.site_pos[self.site_ids] = lay.tip_pos
        model.site_quat[self.site_ids] = lay.tip_quat
        if targets is not None:
            t = self.target_site_ids.reshape(-1)
            model.site_pos[t] = lay.target_pos.reshape(-1, 3)
            model.site_quat[t] = lay.target_quat.reshape(-1, 4)
        if geometry:
            g = self.geom_ids
            model.geom_pos[g] = lay.geom_pos
            model.geom_quat[g] = lay.geom_quat
            model.geom_size[g] = lay.geom_size
            r, h = lay.geom_size[:, 0], lay.geom_size[:, 1]
            types = model.geom_type[g]
            cyl = types == mujoco.mjtGeom.mjGEOM_CYLINDER
            cap = types == mujoco.mjtGeom.mjGEOM_CAPSULE
            # Bounding sphere and box exactly as MuJoCo's compiler derives them from the size.
            model.geom_rbound[g] = np.where(cyl, np.sqrt(r * r + h * h), np.where(cap, r + h, r))
            aabb = np.zeros((len(g), 6))
            long_axis = np.stack([r, r, h + np.where(cap, r, 0.0)], -1)
            aabb[:, 3:] = np.where((cyl | cap)[:, None], long_axis, r[:, None])
            model.geom_aabb[g] = aabb
            model.site_size[self.site_ids, 0] = lay.site_size["tip"]
            if self.target_count:
                model.site_size[self.target_site_ids.reshape(-1), 0] = lay.site_size["target"]
            model.body_ipos[self.body_ids] = lay.body_ipos
            model.body_inertia[self.body_ids] = lay.body_inertia
        if constants:
            if self._data is None:
                self._data = mujoco.MjData(model)
            mujoco.mj_setConst(model, self._data)
        return lay
