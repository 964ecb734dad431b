"""``recording.mcap`` for Foxglove, written with Foxglove's own SDK (``foxglove-sdk``).

One writer (:func:`foxglove.open_mcap`) writes the whole file, messages, metadata and
attachments alike: the SDK's :class:`foxglove.mcap.MCAPWriter` has ``write_metadata`` and
``attach``, so the lower-level ``mcap`` package is not needed for writing (the tests read the
file back with ``mcap.reader``). A private :class:`foxglove.Context` keeps these channels apart
from any other Foxglove logging in the process.

Topics, per candidate ``/cand_<id>/`` (schemas are Foxglove's well-known ones where one exists):

=============================== ============================ ==================================
topic                           schema                       messages
=============================== ============================ ==================================
``/cand_<id>/tf``               ``foxglove.FrameTransforms`` one per frame: ``world`` -> each
                                                             body, body -> its fingertip
``/cand_<id>/tf_static``        ``foxglove.FrameTransforms`` one: ``world`` -> each target
``/cand_<id>/targets``          ``foxglove.PosesInFrame``    one: all ``b * M`` target poses
``/cand_<id>/scene``            ``foxglove.SceneUpdate``     one: joint axes (arrows), links
                                                             (lines), frame-locked to bodies
``/cand_<id>/joint_states``     ``foxglove.JointStates``     one per frame: joint angles
``/cand_<id>/residuals``        ``binary_hands.Residual``    one per frame (JSON)
``/cand_<id>/task_residuals``   ``binary_hands.TaskResidual`` one per task position (JSON)
=============================== ============================ ==================================

Frame ids: ``world`` (shared root), ``cand_<id>/body/<body>``, ``cand_<id>/fingertip/<name>``,
``cand_<id>/target/<name>/<k>`` (task position ``k`` from 1). Log times are the replay's times
in nanoseconds (the recording starts at 0). Metadata record ``binary_hands`` holds the run's
metadata (task hash, package versions, candidate ids, ...), one record ``cand_<id>`` per
candidate its verdict; attachments are the task file and the MJCF models.
"""

from __future__ import annotations

import math
import mimetypes
import time
from pathlib import Path

import foxglove
from foxglove import channels as fc
from foxglove import messages as fm

from .recording import PreparedCandidate, flat_metadata

__all__ = ["write_mcap", "residual_schema", "task_residual_schema", "WORLD_FRAME"]

WORLD_FRAME = "world"
_NUMBER_OR_NULL = {"type": ["number", "null"]}

def _by_fingertip(names, description: str) -> dict:
    # Named properties (not just additionalProperties) so that Foxglove offers them as plot paths.
    return {"type": "object", "description": description,
            "properties": {n: _NUMBER_OR_NULL for n in names}, "additionalProperties": False}


def residual_schema(fingertips) -> dict:
    """JSON schema of ``/cand_<id>/residuals``; its ``title`` is the schema name Foxglove shows."""
    return {
        "title": "binary_hands.Residual",
        "description": "Fingertip residuals along the replayed motion (task units)",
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


def task_residual_schema(fingertips) -> dict:
    """JSON schema of ``/cand_<id>/task_residuals``: the errors at each task position."""
    return {
        "title": "binary_hands.TaskResidual",
        "description": "Fingertip pose errors at a task position (task units, radians)",
        "type": "object",
        "properties": {
            "task_position": {"type": "integer", "description": "from 1"},
            "frame": {"type": "integer"},
            "position_error": _by_fingertip(fingertips, "position error (task units)"),
            "orientation_error": _by_fingertip(fingertips, "orientation error (radians)"),
            "max_position_error": _NUMBER_OR_NULL,
            "max_orientation_error": _NUMBER_OR_NULL,
        },
        "required": ["task_position", "frame", "position_error", "orientation_error"],
    }


_COLORS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5)]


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


def _x_to(direction) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) turning +x onto ``direction`` (Foxglove arrows point along +x)."""
    d = direction / max(float((direction @ direction) ** 0.5), 1e-300)
    w = 1.0 + d[0]
    if w < 1e-9:  # opposite to +x: a half turn about z
        return (0.0, 0.0, 0.0, 1.0)
    q = (w, 0.0, -d[2], d[1])
    n = sum(c * c for c in q) ** 0.5
    return tuple(c / n for c in q)


def _frames(c: PreparedCandidate):
    body = {n: f"{c.name}/body/{n}" for n in c.body_names}
    tip = [f"{c.name}/fingertip/{n}" for n in c.fingertip_names]
    parent = [WORLD_FRAME if b is None else body[b] for b in c.fingertip_bodies]
    return body, tip, parent


def _log_candidate(ctx: foxglove.Context, c: PreparedCandidate, color) -> None:
    tr = c.trace
    body_frame, tip_frame, tip_parent = _frames(c)
    t0 = int(c.times_ns[0])
    tf = fc.FrameTransformsChannel(f"/{c.name}/tf", context=ctx)
    joints = fc.JointStatesChannel(f"/{c.name}/joint_states", context=ctx)
    residuals = foxglove.Channel(f"/{c.name}/residuals", schema=residual_schema(c.fingertip_names), context=ctx)
    bpos, bquat = c.body_position.tolist(), c.body_quaternion.tolist()
    lpos, lquat = c.fingertip_local_position.tolist(), c.fingertip_local_quaternion.tolist()
    qpos, dist = tr.qpos.tolist(), tr.distance_to_target.tolist()
    phase, task_frame = tr.phase.tolist(), tr.task_frame.tolist()
    for f, ns in enumerate(c.times_ns.tolist()):
        stamp = _stamp(ns)
        transforms = [
            fm.FrameTransform(timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=body_frame[n],
                              translation=_vec(bpos[f][i]), rotation=_quat(bquat[f][i]))
            for i, n in enumerate(c.body_names)
        ]
        transforms += [
            fm.FrameTransform(timestamp=stamp, parent_frame_id=tip_parent[i], child_frame_id=tip_frame[i],
                              translation=_vec(lpos[f][i]), rotation=_quat(lquat[f][i]))
            for i in range(len(tip_frame))
        ]
        tf.log(fm.FrameTransforms(transforms=transforms), log_time=ns)
        joints.log(fm.JointStates(timestamp=stamp, joints=[
            fm.JointState(name=n, position=float(qpos[f][k])) for k, n in enumerate(tr.joint_names)]), log_time=ns)
        d = {n: _num(dist[f][i]) for i, n in enumerate(c.fingertip_names)}
        k = int(task_frame[f])
        residuals.log({"time": float(c.times[f]), "frame": f, "phase": float(phase[f]),
                       "task_position": k + 1 if k >= 0 else 0, "distance_to_target": d,
                       "max_distance_to_target": _max(d.values())}, log_time=ns)

    task_res = foxglove.Channel(f"/{c.name}/task_residuals", schema=task_residual_schema(c.fingertip_names), context=ctx)
    for m, f in enumerate(c.task_position_frames.tolist()):
        pe = {n: _num(tr.position_error[m, i]) for i, n in enumerate(c.fingertip_names)}
        oe = {n: _num(tr.orientation_error[m, i]) for i, n in enumerate(c.fingertip_names)}
        task_res.log({"task_position": m + 1, "frame": f, "position_error": pe, "orientation_error": oe,
                      "max_position_error": _max(pe.values()), "max_orientation_error": _max(oe.values())},
                     log_time=int(c.times_ns[f]))

    stamp = _stamp(t0)
    b, M = c.target_position.shape[:2]
    tf_static = fc.FrameTransformsChannel(f"/{c.name}/tf_static", context=ctx)
    tf_static.log(fm.FrameTransforms(transforms=[
        fm.FrameTransform(timestamp=stamp, parent_frame_id=WORLD_FRAME,
                          child_frame_id=f"{c.name}/target/{c.fingertip_names[i]}/{m + 1}",
                          translation=_vec(c.target_position[i, m]), rotation=_quat(c.target_quaternion[i, m]))
        for i in range(b) for m in range(M)]), log_time=t0)
    fc.PosesInFrameChannel(f"/{c.name}/targets", context=ctx).log(fm.PosesInFrame(
        timestamp=stamp, frame_id=WORLD_FRAME,
        poses=[fm.Pose(position=_vec(c.target_position[i, m]), orientation=_quat(c.target_quaternion[i, m]))
               for i in range(b) for m in range(M)]), log_time=t0)

    rgba = fm.Color(r=color[0], g=color[1], b=color[2], a=1.0)
    axis_rgba = fm.Color(r=0.9, g=0.75, b=0.1, a=1.0)
    L = c.arrow_length
    entities = []
    for body in c.body_names:
        arrows = []
        for _, origin, direction in c.joint_arrows.get(body, []):
            start = origin - 0.5 * L * direction
            arrows.append(fm.ArrowPrimitive(
                pose=fm.Pose(position=_vec(start), orientation=_quat(_x_to(direction))),
                shaft_length=0.75 * L, shaft_diameter=0.06 * L, head_length=0.25 * L, head_diameter=0.15 * L,
                color=axis_rgba))
        segs = c.link_segments.get(body)
        line_list = [] if segs is None else [fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineList,
            pose=fm.Pose(position=fm.Vector3(), orientation=fm.Quaternion(w=1.0)),
            thickness=0.04 * L, points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                                       for p in segs.reshape(-1, 3)], color=rgba)]
        if arrows or line_list:
            # frame_locked: the entity follows its body's frame as the transforms move it.
            entities.append(fm.SceneEntity(timestamp=stamp, frame_id=body_frame[body], id=f"{c.name}/{body}",
                                           frame_locked=True, arrows=arrows, lines=line_list,
                                           metadata=[fm.KeyValuePair(key="candidate", value=c.name)]))
    fc.SceneUpdateChannel(f"/{c.name}/scene", context=ctx).log(fm.SceneUpdate(entities=entities), log_time=t0)


def write_mcap(path, prepared: list[PreparedCandidate], task, metadata: dict, attachments: dict[str, bytes]) -> None:
    """Write the MCAP file at ``path`` (a fresh temporary file; the caller renames it)."""
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(Path(path), allow_overwrite=True, context=ctx)
    try:
        for i, c in enumerate(prepared):
            _log_candidate(ctx, c, _COLORS[i % len(_COLORS)])
        writer.write_metadata("binary_hands", flat_metadata(metadata))
        for c in prepared:
            tr = c.trace
            writer.write_metadata(c.name, flat_metadata({
                "candidate_id": int(tr.candidate_id), "passed": bool(tr.passed), "frames": int(c.times.size),
                "max_position_error": _num(tr.position_error.max()) if tr.position_error.size else None,
                "max_orientation_error": _num(tr.orientation_error.max()) if tr.orientation_error.size else None,
                "fingertips": c.fingertip_names, "joints": list(tr.joint_names)}))
        now = time.time_ns()
        for name, data in attachments.items():
            media = mimetypes.guess_type(name)[0] or "application/octet-stream"
            writer.attach(log_time=0, create_time=now, name=name, media_type=media, data=data)
    finally:
        # Closing finishes the summary section; on an error the caller deletes the file.
        writer.close()
