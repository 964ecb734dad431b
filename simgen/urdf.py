"""URDF of a simulation-ready model: ``RUN/models/sim_<id>.urdf`` (the built, driven hand the physics
checks, written beside ``sim_<id>.xml``) and ``RUN/models/cand_<id>.urdf`` (``models --urdf``: the
embodiment of ``embodiment.json``, else the default one, without actuators).

Written from the compiled MuJoCo model (:func:`simgen.sim.sim_model`), so the URDF has the
same joints, limits, masses and inertias as the MJCF by construction. Frames: link ``b<k>``'s
origin is joint ``k``'s anchor (a point on the candidate's line) with world orientation at the
reference configuration (task position 1), so each revolute joint's ``origin`` is the anchor's
offset from the parent link's anchor and its ``axis`` the line's direction. Fingertips are links
``tip<i>`` on fixed joints. Every geom of the model is there, collision geoms (group 3) as
``<collision>``, the others as ``<visual>``, named after the geom (an actuator's box ``motor<k>`` a
visual box); URDF has no capsule: a capsule is a cylinder (``<geom>_cylinder``) plus its two end
spheres (``<geom>_end1``, ``<geom>_end2``). The MJCF's checked stretches of joined parts
(``<part>_cut<n>``, massless copies that only name what the contact pairs check) are left out: URDF
has no contact pairs. Lengths in metres (SI, as the MJCF); every float written with ``repr`` (full
precision).

Joint limits: ``effort`` the joint's actuator's stall torque (its MJCF ``forcerange``; 0 for a
joint without an actuator), ``velocity`` its no-load speed where the caller gives the speeds (the
physics check does), else :data:`VELOCITY_LIMIT` (URDF requires one; a passive model has none).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from hands_kernel.outputs import Outputs, outputs_of
from simgen.model import ModelError
from synth import dq

if TYPE_CHECKING:  # for annotations only
    import mujoco

    from simgen.options import SimOptions

__all__ = ["urdf_from_model", "matrix_to_rpy", "write_urdfs", "VELOCITY_LIMIT"]

#: rad/s written as every joint's URDF velocity limit: two turns a second, above any motion
#: simgen's actuated replay asks for (a segment of at most ~2 rad over seconds).
VELOCITY_LIMIT = 4.0 * np.pi


def _v(x) -> str:
    return " ".join(repr(float(a) + 0.0) for a in np.atleast_1d(x))


def matrix_to_rpy(R: npt.ArrayLike) -> np.ndarray:
    """URDF roll, pitch, yaw of rotation matrix ``R`` (``R = Rz(yaw) Ry(pitch) Rx(roll)``)."""
    R = np.asarray(R, float)
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    if np.hypot(R[0, 0], R[1, 0]) < 1e-12:  # gimbal lock: put the whole turn into yaw
        return np.array([0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])])
    return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])


def _origin(parent, xyz, quat=None):
    attrs = {"xyz": _v(xyz)}
    if quat is not None:
        attrs["rpy"] = _v(matrix_to_rpy(dq.matrix_from_quat(np.asarray(quat, float))))
    else:
        attrs["rpy"] = "0 0 0"
    ET.SubElement(parent, "origin", attrs)


def urdf_from_model(model: mujoco.MjModel, name: str = "hand", speeds: npt.ArrayLike | None = None) -> str:
    """URDF text of a compiled simgen simulation model (see the module docstring); ``speeds``
    ``(J,)`` rad/s: each joint's actuator's no-load speed, its URDF velocity limit."""
    import mujoco

    root = ET.Element("robot", name=name)
    base = ET.SubElement(root, "link", name="base")
    for g in range(model.body_geomadr[0], model.body_geomadr[0] + model.body_geomnum[0]):
        _shapes(base, "collision" if model.geom_group[g] == 3 else "visual", model, g, np.zeros(3))  # root motors
    origin_of = {0: np.zeros(3)}  # body id -> link origin (world coordinates at qpos = 0)
    link_of = {0: "base"}
    for bid in range(1, model.nbody):
        bname = model.body(bid).name
        if model.body_jntnum[bid] != 1:  # payload point masses: fixed to their parent link
            parent = int(model.body_parentid[bid])
            origin_of[bid] = origin_of[parent] + model.body_pos[bid]
            link_of[bid] = link_of[parent]
            continue
        j = int(model.body_jntadr[bid])
        anchor = model.jnt_pos[j].copy()  # body frames are the world frame at qpos = 0
        origin_of[bid], link_of[bid] = anchor, bname
        parent = int(model.body_parentid[bid])
        link = ET.SubElement(root, "link", name=bname)
        inertial = ET.SubElement(link, "inertial")
        _origin(inertial, model.body_ipos[bid] - anchor, model.body_iquat[bid])
        ET.SubElement(inertial, "mass", value=_v(model.body_mass[bid]))
        I = model.body_inertia[bid]
        ET.SubElement(inertial, "inertia", ixx=_v(I[0]), iyy=_v(I[1]), izz=_v(I[2]), ixy="0", ixz="0", iyz="0")
        for g in range(model.body_geomadr[bid], model.body_geomadr[bid] + model.body_geomnum[bid]):
            if model.geom_group[g] == 3 and not model.geom_contype[g] and not model.geom_conaffinity[g]:
                continue  # a checked stretch: a copy of part of a collision geom (module docstring)
            kind = "collision" if model.geom_group[g] == 3 else "visual"
            _shapes(link, kind, model, g, anchor)
        joint = ET.SubElement(root, "joint", name=model.joint(j).name, type="revolute")
        ET.SubElement(joint, "parent", link=link_of[parent])
        ET.SubElement(joint, "child", link=bname)
        _origin(joint, anchor - origin_of[parent])
        ET.SubElement(joint, "axis", xyz=_v(model.jnt_axis[j]))
        lo, hi = model.jnt_range[j]
        aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, model.joint(j).name)
        effort = model.actuator_forcerange[aid, 1] if aid >= 0 else 0.0
        k = int(model.joint(j).name[1:])
        speed = VELOCITY_LIMIT if speeds is None else float(np.asarray(speeds, float)[k])
        ET.SubElement(joint, "limit", lower=_v(lo), upper=_v(hi), effort=_v(effort), velocity=_v(speed))
        ET.SubElement(joint, "dynamics", damping=_v(model.dof_damping[model.jnt_dofadr[j]]), friction="0")
    for s in range(model.nsite):
        sname = model.site(s).name
        if not sname.startswith("tip"):
            continue
        bid = int(model.site_bodyid[s])
        ET.SubElement(root, "link", name=sname)
        joint = ET.SubElement(root, "joint", name=f"{sname}_fixed", type="fixed")
        ET.SubElement(joint, "parent", link=link_of[bid])
        ET.SubElement(joint, "child", link=sname)
        _origin(joint, model.site_pos[s] - origin_of[bid], model.site_quat[s])  # simgen body frames = world
    ET.indent(root, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _shapes(link, kind, model, g, anchor):
    import mujoco

    # As plain ints: MuJoCo's enum members do not compare equal to the numpy integers of
    # geom_type inside a tuple (``in`` asks the enum, which knows only Python ints).
    t = int(model.geom_type[g])
    sphere, capsule, cylinder, box = (int(x) for x in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                                                        mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX))
    pos, quat, size = model.geom_pos[g] - anchor, model.geom_quat[g], model.geom_size[g]
    R = dq.matrix_from_quat(quat)
    parts = []
    if t == sphere:
        parts.append(("sphere", pos, None, {"radius": _v(size[0])}))
    elif t in (cylinder, capsule):
        parts.append(("cylinder", pos, quat, {"radius": _v(size[0]), "length": _v(2 * size[1])}))
        if t == capsule:
            for sign in (-1.0, 1.0):
                parts.append(("sphere", pos + sign * size[1] * R[:, 2], None, {"radius": _v(size[0])}))
    elif t == box:
        parts.append(("box", pos, quat, {"size": _v(2 * size)}))
    else:
        raise ModelError(f"geom {model.geom(g).name}: type {t} has no URDF shape (simgen writes spheres, "
                         f"capsules, cylinders and boxes)")
    name = model.geom(g).name or f"geom{g}"
    for n, (shape, p, q, attrs) in enumerate(parts):
        # A capsule is three shapes: "<geom>_cylinder" and its ends "<geom>_end1", "<geom>_end2".
        part = name if len(parts) == 1 else f"{name}_cylinder" if n == 0 else f"{name}_end{n}"
        el = ET.SubElement(link, kind, name=part)
        _origin(el, p, q)
        ET.SubElement(ET.SubElement(el, "geometry"), shape, attrs)
        if kind == "visual":
            ET.SubElement(ET.SubElement(el, "material", name=f"rgba_{g}"), "color", rgba=_v(model.geom_rgba[g]))


def write_urdfs(run_dir: str | Path, ids: Iterable[int] | None = None, top: int | None = None,
                all: bool = False, options: SimOptions | None = None, out: Outputs | None = None) -> list[Path]:
    """Write ``models/cand_<id>.urdf`` for the selected candidates (selection as
    :meth:`hands_kernel.rundir.Run.select`), each with its embodiment of ``embodiment.json`` (else
    the default one) and no actuators; everything is generated before the first file is written.
    ``out``: the command's :class:`~hands_kernel.outputs.Outputs` (it commits), as :func:`simgen.write_models`."""
    from embody.files import load_embodiments
    from hands_kernel.rundir import RunDir
    from simgen.options import task_unit
    from simgen.sim import compile_sim, sim_model
    from synth.task import load_task

    run = RunDir.open(run_dir).load(load_task)
    task, cands = run.task, run.candidates
    rows = run.select(ids, top, all, default_top=1).rows
    unit = task_unit(task)
    chosen = load_embodiments(run, rows)
    texts = []
    for r in rows:
        cid = int(cands.ids[r])
        emb = chosen[cid][0] if cid in chosen else None
        try:
            sim = sim_model(task.topology, cands.axes[r], task.reference_poses, task.poses, cands.angles[r],
                            options=options, unit=unit, scale=task.length_scale, name=f"cand_{cid}",
                            embodiment=emb)
        except InputError as exc:
            raise InputError(f"{cands.source}: candidate id {cid}: {exc}") from None
        path = run.model_path(cid, suffix=".urdf")
        texts.append((path, urdf_from_model(compile_sim(sim.xml), path.stem)))
    with outputs_of(out, run.dir.path) as o:
        for path, text in texts:
            o.write_text(path, text)
    return [p for p, _ in texts]
