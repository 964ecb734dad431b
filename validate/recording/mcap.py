"""``recording.mcap`` for Foxglove, written with Foxglove's own SDK (``foxglove-sdk``).

One writer (:func:`foxglove.open_mcap`) writes the whole file, messages, metadata and
attachments alike. A private :class:`foxglove.Context` keeps these channels apart from any
other Foxglove logging in the process. Messages of all candidates are logged in one merged
log-time order (strict readers and ``mcap doctor`` refuse log times that run back).

Topics, per candidate ``/cand_<id>/`` (schemas are Foxglove's well-known ones where one exists):

=============================== ============================ ==================================
topic                           schema                       messages
=============================== ============================ ==================================
``/cand_<id>/tf``               ``foxglove.FrameTransforms`` one per frame: the body tree
                                                             (parent -> body), body -> fingertip
``/cand_<id>/tf_static``        ``foxglove.FrameTransforms`` one: ``world`` -> each target
``/cand_<id>/targets``          ``foxglove.PosesInFrame``    one: all ``b * M`` target poses
``/cand_<id>/scene``            ``foxglove.SceneUpdate``     one: the MJCF geoms (cylinders,
                                                             capsules as cylinder + 2 spheres,
                                                             spheres) frame-locked to their
                                                             bodies, fingertip labels, the base
``/cand_<id>/joint_states``     ``foxglove.JointStates``     one per frame: joint angles
``/cand_<id>/residuals``        ``binary_hands.Residual``    one per frame (JSON)
``/cand_<id>/task_residuals``   ``binary_hands.TaskResidual`` one per task position (JSON)
``/cand_<id>/contacts``         ``binary_hands.Contact``     one per contact frame of
                                                             physics.json and one for the
                                                             closest approach (JSON)
``/cand_<id>/log``              ``foxglove.Log``             one per failure, at its frame
``/robot_description``          ``binary_hands.RobotDescription`` one per candidate with a URDF
                                                             (``models/sim_<id>.urdf``, else
                                                             ``cand_<id>.urdf``): its text
=============================== ============================ ==================================

Every length is in metres (translations, scene sizes, residuals), converted once from the task's
unit (:mod:`validate.recording.prepare`); the metadata says so (``length_unit``, ``task_unit``,
``unit_factor``).

Frame ids: ``world`` (shared root), ``cand_<id>/<body>`` with ``<body>`` the MJCF body name,
each a child of its MJCF parent body (``world`` for the wrist's first body),
``cand_<id>/fingertip/<name>`` below the body that carries it, ``cand_<id>/target/<name>/<k>``
(task position ``k`` from 1). Log times are ``start_ns`` (default 0) plus the replay's time.
Metadata record ``binary_hands`` holds the run's metadata (task hash, package versions,
candidate ids, the run's verdict ``passed``, ...), one record ``cand_<id>`` per candidate its
verdict (``passed``: the replay's and, where recorded, physics'; ``validation_passed``,
``physics_passed``), residual maxima (metres) and (``physics``, JSON) its physics figures;
attachments are the task file and the MJCF models.
"""

from __future__ import annotations

import heapq
import json
import math
import mimetypes
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import foxglove
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm

from synth import dq
from validate.recording.prepare import WORLD, PreparedCandidate, flat_metadata

if TYPE_CHECKING:  # for annotations only
    from synth.task import Task

__all__ = ["write_mcap", "residual_schema", "task_residual_schema", "contact_schema", "WORLD_FRAME", "body_frame",
           "fingertip_frame", "ROBOT_DESCRIPTION"]

#: The topic of the candidates' URDF texts (the name ROS tools look for).
ROBOT_DESCRIPTION = "/robot_description"

WORLD_FRAME = WORLD
_NUMBER_OR_NULL = {"type": ["number", "null"]}


def body_frame(candidate: str, body: str) -> str:
    """Frame id of an MJCF body of a candidate (``world`` is shared)."""
    return WORLD_FRAME if body == WORLD else f"{candidate}/{body}"


def fingertip_frame(candidate: str, name: str) -> str:
    return f"{candidate}/fingertip/{name}"


def _by_fingertip(names, description: str) -> dict:
    # Named properties (not just additionalProperties) so that Foxglove offers them as plot paths.
    return {"type": "object", "description": description,
            "properties": {n: _NUMBER_OR_NULL for n in names}, "additionalProperties": False}


def residual_schema(fingertips: Sequence[str]) -> dict:
    """JSON schema of ``/cand_<id>/residuals``; its ``title`` is the schema name Foxglove shows."""
    return {
        "title": "binary_hands.Residual",
        "description": "Fingertip residuals along the replayed motion (metres)",
        "type": "object",
        "properties": {
            "time": {"type": "number", "description": "seconds from the start of the replay"},
            "frame": {"type": "integer"},
            "phase": {"type": "number", "description": "1.0 at task position 1, 2.0 at position 2, ..."},
            "task_position": {"type": "integer", "description": "task position reached (from 1), 0 between"},
            "distance_to_target": _by_fingertip(fingertips, "distance of each fingertip to its nearest task target"),
            "max_distance_to_target": _NUMBER_OR_NULL,
        },
        "required": ["time", "frame", "phase", "task_position", "distance_to_target"],
    }


def task_residual_schema(fingertips: Sequence[str]) -> dict:
    """JSON schema of ``/cand_<id>/task_residuals``: the errors at each task position."""
    return {
        "title": "binary_hands.TaskResidual",
        "description": "Fingertip pose errors at a task position (metres, radians)",
        "type": "object",
        "properties": {
            "task_position": {"type": "integer", "description": "from 1"},
            "frame": {"type": "integer"},
            "position_error": _by_fingertip(fingertips, "position error (metres)"),
            "orientation_error": _by_fingertip(fingertips, "orientation error (radians)"),
            "max_position_error": _NUMBER_OR_NULL,
            "max_orientation_error": _NUMBER_OR_NULL,
        },
        "required": ["task_position", "frame", "position_error", "orientation_error"],
    }


def contact_schema() -> dict:
    """JSON schema of ``/cand_<id>/contacts``: physics.json's contacts and closest approach."""
    return {
        "title": "binary_hands.Contact",
        "description": "A contact of the collision sweep, or the embodiment's closest approach (physics.json; metres)",
        "type": "object",
        "properties": {
            "kind": {"enum": ["first_contact", "contact", "closest_approach"]},
            "frame": {"type": "integer", "description": "the replay's frame it is logged at"},
            "physics_frame": {"type": "integer", "description": "the frame as physics.json counts it"},
            "frames_per_segment": _NUMBER_OR_NULL, "phase": _NUMBER_OR_NULL,
            "parts": {"type": ["array", "null"], "items": {"type": "string"}},
            "depth": _NUMBER_OR_NULL, "clearance": _NUMBER_OR_NULL,
        },
        "required": ["kind", "frame", "physics_frame"],
    }


_DESCRIPTION_SCHEMA = {"title": "binary_hands.RobotDescription", "type": "object",
                       "description": "A candidate's URDF (std_msgs/String's data, with its candidate and file)",
                       "properties": {"candidate": {"type": "string"}, "file": {"type": "string"},
                                      "data": {"type": "string"}}, "required": ["candidate", "data"]}


def _num(x) -> float | None:
    """JSON has no NaN: a residual the replay could not measure is ``null``."""
    x = float(x)
    return x if math.isfinite(x) else None


def _max(values) -> float | None:
    vals = [v for v in values if v is not None]
    return max(vals) if vals else None


def _vec(p) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _quat(q) -> fm.Quaternion:
    # Foxglove's quaternion fields are named; ours is scalar first (w, x, y, z).
    return fm.Quaternion(w=float(q[0]), x=float(q[1]), y=float(q[2]), z=float(q[3]))


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def _color(rgb, a: float = 1.0) -> fm.Color:
    return fm.Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=a)


def _scene(c: PreparedCandidate, stamp) -> fm.SceneUpdate:
    """The MJCF geoms: Foxglove has no capsule, so a capsule is its cylinder and two end spheres."""
    per_body: dict[str, dict[str, list]] = {}
    for s in c.shapes:
        prims = per_body.setdefault(s.body, {"cylinders": [], "spheres": []})
        color = _color(s.color)
        d = 2.0 * s.radius
        if s.type == "sphere":
            prims["spheres"].append(fm.SpherePrimitive(pose=fm.Pose(position=_vec(s.position),
                                                                    orientation=_quat(s.quaternion)),
                                                       size=fm.Vector3(x=d, y=d, z=d), color=color))
            continue
        prims["cylinders"].append(fm.CylinderPrimitive(
            pose=fm.Pose(position=_vec(s.position), orientation=_quat(s.quaternion)),
            size=fm.Vector3(x=d, y=d, z=2.0 * s.half_length), bottom_scale=1.0, top_scale=1.0, color=color))
        if s.type == "capsule":
            tip = dq.matrix_from_quat(s.quaternion) @ np.array([0.0, 0.0, s.half_length])
            for end in (s.position + tip, s.position - tip):
                prims["spheres"].append(fm.SpherePrimitive(pose=fm.Pose(position=_vec(end),
                                                                        orientation=fm.Quaternion(w=1.0)),
                                                           size=fm.Vector3(x=d, y=d, z=d), color=color))
    meta = [fm.KeyValuePair(key="candidate", value=c.name)]
    entities = [fm.SceneEntity(timestamp=stamp, frame_id=body_frame(c.name, body), id=f"{c.name}/{body}",
                               frame_locked=True, cylinders=p["cylinders"], spheres=p["spheres"], metadata=meta)
                for body, p in per_body.items()]
    L = c.length_scale
    for _i, tip in enumerate(c.fingertip_names):
        entities.append(fm.SceneEntity(
            timestamp=stamp, frame_id=fingertip_frame(c.name, tip), id=f"{c.name}/fingertip/{tip}", frame_locked=True,
            texts=[fm.TextPrimitive(pose=fm.Pose(position=fm.Vector3(z=0.05 * L), orientation=fm.Quaternion(w=1.0)),
                                    billboard=True, font_size=14.0, scale_invariant=True,
                                    color=_color((0.1, 0.1, 0.1)), text=tip)],
            metadata=meta))
    size = c.base_size
    entities.append(fm.SceneEntity(
        timestamp=stamp, frame_id=WORLD_FRAME, id=f"{c.name}/base", metadata=meta,
        cubes=[fm.CubePrimitive(pose=fm.Pose(position=_vec(c.base_position), orientation=fm.Quaternion(w=1.0)),
                                size=fm.Vector3(x=size, y=size, z=0.2 * size), color=_color((0.15, 0.15, 0.15)))],
        texts=[fm.TextPrimitive(pose=fm.Pose(position=_vec(c.base_position), orientation=fm.Quaternion(w=1.0)),
                                billboard=True, font_size=14.0, scale_invariant=True,
                                color=_color((0.1, 0.1, 0.1)), text=f"{c.name} base")]))
    return fm.SceneUpdate(entities=entities)


def _candidate_events(ctx: foxglove.Context, c: PreparedCandidate, rank: int, meta: dict,
                      description: foxglove.Channel | None):
    """``(log_time, rank, seq, log)`` for every message of ``c``, in its own time order."""
    tr = c.trace
    t0 = int(c.times_ns[0])
    stamp0 = _stamp(t0)
    b, M = c.target_position.shape[:2]
    tf_static = fc.FrameTransformsChannel(f"/{c.name}/tf_static", context=ctx)
    targets = fc.PosesInFrameChannel(f"/{c.name}/targets", context=ctx)
    scene = fc.SceneUpdateChannel(f"/{c.name}/scene", context=ctx)
    tf = fc.FrameTransformsChannel(f"/{c.name}/tf", context=ctx)
    joints = fc.JointStatesChannel(f"/{c.name}/joint_states", context=ctx)
    residuals = foxglove.Channel(f"/{c.name}/residuals", schema=residual_schema(c.fingertip_names), context=ctx)
    task_res = foxglove.Channel(f"/{c.name}/task_residuals", schema=task_residual_schema(c.fingertip_names),
                                context=ctx)
    seq = 0

    def event(ns, fn):
        nonlocal seq
        seq += 1
        return (int(ns), rank, seq, fn)

    yield event(t0, lambda: tf_static.log(fm.FrameTransforms(transforms=[
        fm.FrameTransform(timestamp=stamp0, parent_frame_id=WORLD_FRAME,
                          child_frame_id=f"{c.name}/target/{c.fingertip_names[i]}/{m + 1}",
                          translation=_vec(c.target_position[i, m]), rotation=_quat(c.target_quaternion[i, m]))
        for i in range(b) for m in range(M)]), log_time=t0))
    yield event(t0, lambda: targets.log(fm.PosesInFrame(
        timestamp=stamp0, frame_id=WORLD_FRAME,
        poses=[fm.Pose(position=_vec(c.target_position[i, m]), orientation=_quat(c.target_quaternion[i, m]))
               for i in range(b) for m in range(M)]), log_time=t0))
    yield event(t0, lambda: scene.log(_scene(c, stamp0), log_time=t0))
    if description is not None and c.robot_description is not None:
        rel, text = c.robot_description
        yield event(t0, lambda: description.log({"candidate": c.name, "file": rel, "data": text}, log_time=t0))
    extras = _extras(ctx, c, meta)

    frames = [body_frame(c.name, n) for n in c.body_names]
    parents = [body_frame(c.name, p) for p in c.body_parents]
    tips = [fingertip_frame(c.name, n) for n in c.fingertip_names]
    tip_parent = [WORLD_FRAME if bd is None else body_frame(c.name, bd) for bd in c.fingertip_bodies]
    bpos, bquat = c.body_local_position.tolist(), c.body_local_quaternion.tolist()
    lpos, lquat = c.fingertip_local_position.tolist(), c.fingertip_local_quaternion.tolist()
    qpos, dist = tr.qpos.tolist(), c.distance_to_target.tolist()
    phase, task_frame = tr.phase.tolist(), tr.task_frame.tolist()
    at_frame: dict[int, list[int]] = {}
    for m, f in enumerate(c.task_position_frames.tolist()):
        at_frame.setdefault(int(f), []).append(m)

    def log_frame(f: int, ns: int) -> None:
        stamp = _stamp(ns)
        transforms = [fm.FrameTransform(timestamp=stamp, parent_frame_id=parents[i], child_frame_id=frames[i],
                                        translation=_vec(bpos[f][i]), rotation=_quat(bquat[f][i]))
                      for i in range(len(frames))]
        transforms += [fm.FrameTransform(timestamp=stamp, parent_frame_id=tip_parent[i], child_frame_id=tips[i],
                                         translation=_vec(lpos[f][i]), rotation=_quat(lquat[f][i]))
                       for i in range(len(tips))]
        tf.log(fm.FrameTransforms(transforms=transforms), log_time=ns)
        joints.log(fm.JointStates(timestamp=stamp, joints=[
            fm.JointState(name=n, position=float(qpos[f][k])) for k, n in enumerate(tr.joint_names)]), log_time=ns)
        d = {n: _num(dist[f][i]) for i, n in enumerate(c.fingertip_names)}
        k = int(task_frame[f])
        residuals.log({"time": float(c.times[f]), "frame": f, "phase": float(phase[f]),
                       "task_position": k + 1 if k >= 0 else 0, "distance_to_target": d,
                       "max_distance_to_target": _max(d.values())}, log_time=ns)
        for m in at_frame.get(f, []):
            pe = {n: _num(c.position_error[m, i]) for i, n in enumerate(c.fingertip_names)}
            oe = {n: _num(tr.orientation_error[m, i]) for i, n in enumerate(c.fingertip_names)}
            task_res.log({"task_position": m + 1, "frame": f, "position_error": pe, "orientation_error": oe,
                          "max_position_error": _max(pe.values()), "max_orientation_error": _max(oe.values())},
                         log_time=ns)
        extras(f, ns)

    for f, ns in enumerate(c.times_ns.tolist()):
        yield event(ns, lambda f=f, ns=ns: log_frame(f, ns))


def _extras(ctx: foxglove.Context, c: PreparedCandidate, meta: dict):
    """``log(f, ns)``: the contacts and the failures (``foxglove.Log``) of replay frame ``f``."""
    from validate.recording.events import contact_events, failure_events

    contacts: dict[int, list[dict]] = {}
    for f, msg in contact_events(c, meta):
        contacts.setdefault(f, []).append(msg)
    failures: dict[int, list] = {}
    for e in failure_events(c, meta):
        failures.setdefault(e.frame, []).append(e)
    ch = foxglove.Channel(f"/{c.name}/contacts", schema=contact_schema(), context=ctx) if contacts else None
    logs = fc.LogChannel(f"/{c.name}/log", context=ctx) if failures else None

    def log(f: int, ns: int) -> None:
        for msg in contacts.get(f, []):
            assert ch is not None
            ch.log({"frame": f, **msg}, log_time=ns)
        for e in failures.get(f, []):
            assert logs is not None
            logs.log(fm.Log(timestamp=_stamp(ns), level=fm.LogLevel.Error, message=e.message,
                            name=f"binary_hands.{e.check}", file="", line=0), log_time=ns)
    return log


def _candidate_metadata(c: PreparedCandidate) -> dict[str, str]:
    tr = c.trace
    phys = None if c.physics is None or "passed" not in c.physics else bool(c.physics["passed"])
    meta = {"candidate_id": int(tr.candidate_id), "passed": bool(tr.passed) and phys is not False,
            "validation_passed": bool(tr.passed), "physics_passed": phys, "frames": int(c.times.size),
            "max_position_error": _num(np.nanmax(c.position_error)) if c.position_error.size else None,
            "max_orientation_error": _num(np.nanmax(tr.orientation_error)) if tr.orientation_error.size else None,
            "fingertips": c.fingertip_names, "joints": list(tr.joint_names),
            "bodies": c.body_names, "body_parents": c.body_parents}
    out = flat_metadata(meta)
    if c.physics is not None:
        # One JSON value (not flattened): inspect reads it back as physics.json's entry.
        out["physics"] = json.dumps(c.physics, allow_nan=True)
    if c.validation is not None:
        out["validation"] = json.dumps(c.validation, allow_nan=True)
    return out


def write_mcap(path: str | Path, prepared: list[PreparedCandidate], task: Task, metadata: dict,
               attachments: dict[str, bytes]) -> None:
    """Write the MCAP file at ``path`` (a fresh temporary file; the caller renames it)."""
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(Path(path), allow_overwrite=True, context=ctx)
    try:
        # Channels are made as each candidate's generator starts; the merge keeps log time
        # non-decreasing across candidates, ties in candidate order.
        described = any(c.robot_description is not None for c in prepared)
        description = foxglove.Channel(ROBOT_DESCRIPTION, schema=_DESCRIPTION_SCHEMA, context=ctx) \
            if described else None
        streams = [_candidate_events(ctx, c, rank, metadata, description) for rank, c in enumerate(prepared)]
        for _, _, _, log in heapq.merge(*streams, key=lambda e: e[:3]):
            log()
        writer.write_metadata("binary_hands", flat_metadata(metadata))
        for c in prepared:
            writer.write_metadata(c.name, _candidate_metadata(c))
        t0 = int(min(int(c.times_ns[0]) for c in prepared))
        for name, data in attachments.items():
            media = mimetypes.guess_type(name)[0] or "application/octet-stream"
            # Stamped at the recording's start, not the wall clock: the same run, the same bytes.
            writer.attach(log_time=t0, create_time=t0, name=name, media_type=media, data=data)
    finally:
        # Closing finishes the summary section; on an error the caller deletes the file.
        writer.close()
