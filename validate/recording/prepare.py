"""What both recording writers draw, prepared once from a candidate's :class:`~validate.trace.Trace`.

:func:`prepare` checks a trace against its task and computes, per candidate:

- the kinematic tree of the MJCF bodies (each body's parent, its pose relative to the parent
  over the motion): the MCAP ``tf`` tree and rerun's entity tree follow it;
- the model's geometry, built with :func:`simgen.geometry.layout` from the candidate's own
  axes exactly as simgen builds the MJCF (cylinders on the joint axes, capsules along shafts,
  links and fingers, spheres for palms), each shape in its body's frame and coloured by the
  finger it belongs to (shared wrist and palm shapes in neutral colours);
- the fingertip and target frames, the task residuals and the optional physics figures;
- every length in metres (docs/CONVENTIONS.md, Section 10, recordings): the task's own unit
  (``task.unit``) times its SI factor (:func:`hands_kernel.numbers.unit_factor`, the one
  conversion simgen makes for the simulation models), converted here once for both writers;
- the failures to log, each at the frame where it happens, and the contacts and clearance of
  ``physics.json`` on the replay's frames: :mod:`validate.recording.events`.

This module imports neither writer (:mod:`validate.recording.mcap`, :mod:`validate.recording.rerun`
import it), so the package has no import circle.
"""

from __future__ import annotations

import importlib.metadata
import json
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import InputError
from hands_kernel.numbers import unit_factor
from synth import dq, lines
from synth.kinematics import fingertip_poses, joint_displacements
from synth.task import Task
from validate.trace import Trace

__all__ = [
    "candidate_name", "prepare", "PreparedCandidate", "Shape", "package_versions", "flat_metadata",
    "complete_metadata", "complete_attachments", "synthetic_trace", "finger_color", "residual_floor",
    "MCAP_NAME", "RRD_NAME", "DEFAULT_ID_WIDTH", "RECORDED_PACKAGES", "WORLD", "NEUTRAL_COLORS",
]

MCAP_NAME = "recording.mcap"
RRD_NAME = "recording.rrd"
WORLD = "world"
#: Packages whose versions every recording carries (metadata ``package_versions``).
RECORDED_PACKAGES = ("numpy", "mujoco", "foxglove-sdk", "rerun-sdk", "mcap")
#: Fingertip frame axes and labels as fractions of the task's length scale (as simgen's
#: ``frame_length``, so the recording's frames match the model's frame capsules).
FRAME_AXES_FRACTION = 0.12
#: Digits of a candidate id in names when the caller does not say (``cand_0003``).
DEFAULT_ID_WIDTH = 4

#: Per-finger colours (RGB 0..1; matplotlib's tab10 without its grey, so a finger never
#: looks like the neutral wrist). Shapes shared by several fingers take NEUTRAL_COLORS.
FINGER_COLORS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
                 (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.74, 0.74, 0.13),
                 (0.09, 0.75, 0.81)]
NEUTRAL_COLORS = {"wrist": (0.45, 0.45, 0.5), "palm": (0.3, 0.5, 0.8), "base": (0.15, 0.15, 0.15)}


def finger_color(i: int) -> tuple[float, float, float]:
    """Colour of fingertip ``i`` (0-based), the same in both recordings and the plots."""
    return FINGER_COLORS[i % len(FINGER_COLORS)]


def residual_floor(length_scale: float) -> float:
    """Smallest residual drawn on a log scale: below ``eps * L`` a position error is rounding
    noise of float64 coordinates of size ``L`` (and exact zeros have no logarithm)."""
    return float(np.finfo(np.float64).eps) * max(float(length_scale), 1e-300)


def candidate_name(candidate_id: int, width: int | None = None) -> str:
    """``cand_0003``: the namespace of a candidate, zero-padded to ``width`` digits.

    Pass the width simgen uses for ``models/cand_<id>.xml`` (``simgen.files.id_width``) so
    that the recording's namespaces and the model files carry the same names.
    """
    return f"cand_{int(candidate_id):0{int(width or DEFAULT_ID_WIDTH)}d}"


@dataclass(frozen=True)
class Shape:
    """One MJCF geom, in its body's frame: ``kind`` is simgen's (axis, shaft, link, palm,
    finger), ``type`` ``cylinder | capsule | sphere``; ``half_length`` along the shape's local z
    (0 for a sphere); ``color`` RGB 0..1."""

    name: str
    body: str
    kind: str
    type: str
    position: np.ndarray
    quaternion: np.ndarray
    radius: float
    half_length: float
    color: tuple[float, float, float]


@dataclass
class PreparedCandidate:
    """One candidate's trace, checked and reduced to what the recordings draw.

    Shapes: ``F`` frames, ``NB`` bodies (MuJoCo's ``world`` body left out: it is the root
    frame), ``b`` fingertips, ``M`` task positions. Positions ``(..., 3)``; quaternions
    ``(..., 4)`` scalar first ``(w, x, y, z)`` (each writer reorders to its format).
    """

    trace: Trace
    name: str
    #: ``(F,)`` seconds of the replay and ``(F,)`` int64 nanoseconds since the Unix epoch
    #: (``start_ns`` + replay time): the MCAP log times.
    times: np.ndarray
    times_ns: np.ndarray
    body_names: list[str]
    #: the parent body of each body (``"world"`` for the roots), as in the MJCF tree.
    body_parents: list[str]
    #: ``(F, NB, 3)``, ``(F, NB, 4)``: world pose of each body.
    body_position: np.ndarray
    body_quaternion: np.ndarray
    #: ``(F, NB, 3)``, ``(F, NB, 4)``: pose of each body in its parent's frame.
    body_local_position: np.ndarray
    body_local_quaternion: np.ndarray
    fingertip_names: list[str]
    #: parent body of each fingertip (``None``: the world, a fingertip no joint moves).
    fingertip_bodies: list[str | None]
    #: ``(F, b, 3)``, ``(F, b, 4)``: fingertip world poses.
    fingertip_position: np.ndarray
    fingertip_quaternion: np.ndarray
    #: ``(F, b, 3)``, ``(F, b, 4)``: fingertip poses in their parent body's frame.
    fingertip_local_position: np.ndarray
    fingertip_local_quaternion: np.ndarray
    #: ``(b, M, 3)``, ``(b, M, 4)``: target poses in the world.
    target_position: np.ndarray
    target_quaternion: np.ndarray
    #: the MJCF geoms, each in its body's frame.
    shapes: list[Shape]
    #: ``(3,)`` where the hand is fixed to the world: the anchor of the wrist's first joint.
    base_position: np.ndarray
    #: ``(M,)`` frame at which each task position is reached.
    task_position_frames: np.ndarray
    #: drawing sizes in metres (simgen's, from the task's length scale).
    length_scale: float
    axes_length: float
    base_size: float
    #: the task's unit and metres per task unit: every length above is in metres.
    unit: str
    unit_factor: float
    #: ``(F, b)`` and ``(M, b)``: the trace's distances to the targets and task position errors, metres.
    distance_to_target: np.ndarray
    position_error: np.ndarray
    #: the physics figures of this candidate (``physics.json``'s entry), or ``None``.
    physics: dict | None = None
    #: this candidate's ``validation.json`` entry, or ``None``.
    validation: dict | None = None
    #: ``(file, URDF text)`` of the candidate's ``models/sim_<id>.urdf`` (else ``cand_<id>.urdf``), or ``None``.
    robot_description: tuple[str, str] | None = None


def _fail(name: str, field: str, message: str):
    raise InputError(f"recording {name}: trace field '{field}': {message}")


def _check_shape(name: str, field: str, value, shape) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != tuple(shape):
        _fail(name, field, f"shape {arr.shape}, expected {tuple(shape)}")
    return arr


def _finite(name: str, field: str, arr: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        _fail(name, field, f"non-finite value at index {tuple(int(i) for i in bad)}")
    return arr


def _shapes(trace: Trace, task: Task, axes_ref: np.ndarray) -> list[Shape]:
    from simgen.geometry import layout

    topo = task.topology
    lay = layout(topo, axes_ref, task.reference_poses, task.poses, scale=task.length_scale)
    mask = np.asarray(topo.branch_mask, bool)  # (b, J): joint k moves fingertip i
    out = []
    for g, (gname, k, kind, gtype) in enumerate(lay.plan.geoms):
        if kind.startswith("frame_"):  # the fingertip frames are drawn as frames, not as shapes
            continue
        if k < 0:
            body = WORLD
            color = NEUTRAL_COLORS["base"]
        else:
            body = trace.joint_bodies[k]
            fingers = np.flatnonzero(mask[:, k])
            if kind == "palm":
                color = NEUTRAL_COLORS["palm"]
            elif len(fingers) == 1:
                color = finger_color(int(fingers[0]))
            else:
                color = NEUTRAL_COLORS["wrist"]
        size = lay.geom_size[g]
        out.append(Shape(name=gname, body=body, kind=kind, type=gtype, position=lay.geom_pos[g].copy(),
                         quaternion=lay.geom_quat[g].copy(), radius=float(size[0]),
                         half_length=0.0 if gtype == "sphere" else float(size[1]), color=color))
    return out


def _check_physics(name: str, what: str, entry) -> dict | None:
    """``physics`` / ``validation``: a candidate's entry of physics.json / validation.json."""
    if entry is None:
        return None
    if not isinstance(entry, dict):
        raise InputError(f"recording {name}: {what}: expected a dict ({what}.json's candidate entry), "
                         f"got {type(entry).__name__}")
    try:
        json.dumps(entry, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise InputError(f"recording {name}: {what}: not JSON data ({exc})") from None
    return entry


def prepare(trace: Trace, task: Task, id_width: int | None = None, *, physics: dict | None = None,
            validation: dict | None = None, start_ns: int = 0,
            robot_description: tuple[str, str] | None = None) -> PreparedCandidate:
    """Check ``trace`` against ``task`` and compute the frames and shapes both writers draw.

    ``start_ns``: the run's start (nanoseconds since the Unix epoch); frame ``f`` is logged at
    ``start_ns + times[f]``. ``physics``: the candidate's entry of ``physics.json`` or ``None``.
    Raises :class:`InputError` naming the candidate and the field of any inconsistency
    (wrong shape, non-finite pose, unknown body, times not increasing). Residuals may hold
    NaN (a replay that could not reach a position); they are recorded as gaps.
    """
    name = candidate_name(trace.candidate_id, id_width)
    topo = task.topology
    si = unit_factor(task.unit, f"{task.source}: field 'unit'")
    times = np.asarray(trace.times, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        _fail(name, "times", f"expected a non-empty (F,) array, got shape {times.shape}")
    F, J, b, M = times.size, topo.joint_count, task.fingertip_count, task.position_count
    _finite(name, "times", times)
    if np.any(np.diff(times) < 0):
        _fail(name, "times", f"decreases at frame {int(np.flatnonzero(np.diff(times) < 0)[0]) + 1}")
    NB = len(trace.body_names)
    body_poses = _finite(name, "body_poses", _check_shape(name, "body_poses", trace.body_poses, (F, NB, 8)))
    tip_poses = _finite(name, "fingertip_poses",
                        _check_shape(name, "fingertip_poses", trace.fingertip_poses, (F, b, 8)))
    axes = _finite(name, "joint_axes", _check_shape(name, "joint_axes", trace.joint_axes, (F, J, 6)))
    _finite(name, "joint_anchors", _check_shape(name, "joint_anchors", trace.joint_anchors, (F, J, 3)))
    targets = _finite(name, "targets", _check_shape(name, "targets", trace.targets, (b, M, 8)))
    _check_shape(name, "qpos", trace.qpos, (F, J))
    _check_shape(name, "distance_to_target", trace.distance_to_target, (F, b))
    _check_shape(name, "position_error", trace.position_error, (M, b))
    _check_shape(name, "orientation_error", trace.orientation_error, (M, b))
    for fld in ("phase", "task_frame"):
        _check_shape(name, fld, getattr(trace, fld), (F,))
    if len(trace.joint_names) != J or len(trace.joint_bodies) != J:
        _fail(name, "joint_names", f"{len(trace.joint_names)} joint names and {len(trace.joint_bodies)} "
              f"joint bodies for the {J} joints of {topo.notation}")
    if len(set(trace.body_names)) != NB:
        _fail(name, "body_names", "duplicate body names")
    index = {n: i for i, n in enumerate(trace.body_names)}
    for k, body in enumerate(trace.joint_bodies):
        if body not in index:
            _fail(name, "joint_bodies", f"joint {trace.joint_names[k]} moves unknown body {body!r}")
    if len(set(trace.joint_bodies)) != J:
        # simgen gives every joint its own body; the tree below relies on it.
        _fail(name, "joint_bodies", "two joints move the same body (simgen gives each joint its own body)")

    keep = [i for i, n in enumerate(trace.body_names) if n != WORLD]
    body_names = [trace.body_names[i] for i in keep]
    # The MJCF tree: joint k's body hangs from the body of its parent joint (simgen's plan).
    joint_of = {body: k for k, body in enumerate(trace.joint_bodies)}
    parents = []
    for n in body_names:
        jk = joint_of.get(n)
        p = -1 if jk is None else int(topo.joint_parent[jk])
        parents.append(WORLD if p < 0 else trace.joint_bodies[p])
    world_pose = np.broadcast_to(dq.IDENTITY, (F, 8))
    pose_of = lambda n: world_pose if n == WORLD else body_poses[:, index[n]]  # noqa: E731
    kept = body_poses[:, keep]
    local_b = np.stack([dq.mul(dq.conj(pose_of(p)), kept[:, i]) for i, p in enumerate(parents)], axis=1) \
        if keep else np.zeros((F, 0, 8))
    bpos, bquat = dq.to_position_quaternion(kept)
    lbpos, lbquat = dq.to_position_quaternion(local_b)
    tpos, tquat = dq.to_position_quaternion(tip_poses)
    gpos, gquat = dq.to_position_quaternion(targets)

    tip_bodies: list[str | None] = []
    local = np.empty_like(tip_poses)
    for i, branch in enumerate(topo.branches):
        tip_body = trace.joint_bodies[branch[-1]] if branch else None
        tip_body = None if tip_body == WORLD else tip_body
        tip_bodies.append(tip_body)
        local[:, i] = tip_poses[:, i] if tip_body is None \
            else dq.mul(dq.conj(body_poses[:, index[tip_body]]), tip_poses[:, i])
    lpos, lquat = dq.to_position_quaternion(local)

    # Each axis in its own body's frame: the reference-configuration line simgen built the
    # model from (body frames are the world frame at qpos = 0), whatever frame 0 shows.
    axes_ref = np.empty((J, 6))
    for k, body in enumerate(trace.joint_bodies):
        line = dq.transform_line(dq.conj(body_poses[0, index[body]]), axes[0, k])
        norm = float(np.linalg.norm(line[:3]))
        if norm < 1e-9:
            _fail(name, "joint_axes", f"joint {trace.joint_names[k]}: zero axis direction")
        axes_ref[k] = lines.normalize(line / norm)
    shapes = [_in_metres(s, si) for s in _shapes(trace, task, axes_ref)]
    L = float(task.length_scale) * si
    roots = [k for k in range(J) if topo.joint_parent[k] < 0]
    base = lines.point_on_line(axes_ref[roots[0]]) if roots else np.zeros(3)
    axis_shape = next((s for s in shapes if s.kind == "axis" and topo.joint_parent[int(s.name[4:])] < 0), None)
    if axis_shape is not None:
        base = axis_shape.position.copy()  # simgen's anchor of the first wrist joint (metres already)
    else:
        base = base * si

    task_frame = np.asarray(trace.task_frame)
    phase = np.asarray(trace.phase, dtype=np.float64)
    frames = np.empty(M, dtype=np.int64)
    for m in range(M):
        hit = np.flatnonzero(task_frame == m)
        if hit.size:
            frames[m] = hit[0]
        else:  # a position the replay never marked reached: the frame of the nearest phase
            gap = np.abs(phase - (m + 1))
            frames[m] = int(np.nanargmin(gap)) if np.any(np.isfinite(gap)) else 0
    return PreparedCandidate(
        trace=trace, name=name, times=times, times_ns=int(start_ns) + np.round(times * 1e9).astype(np.int64),
        body_names=body_names, body_parents=parents, body_position=bpos * si, body_quaternion=bquat,
        body_local_position=lbpos * si, body_local_quaternion=lbquat,
        fingertip_names=list(task.names), fingertip_bodies=tip_bodies,
        fingertip_position=tpos * si, fingertip_quaternion=tquat,
        fingertip_local_position=lpos * si, fingertip_local_quaternion=lquat,
        target_position=gpos * si, target_quaternion=gquat, shapes=shapes, base_position=np.asarray(base, float),
        task_position_frames=frames, length_scale=L, axes_length=FRAME_AXES_FRACTION * L,
        base_size=0.25 * L, unit=str(task.unit), unit_factor=si,
        distance_to_target=np.asarray(trace.distance_to_target, np.float64) * si,
        position_error=np.asarray(trace.position_error, np.float64) * si,
        physics=_check_physics(name, "physics", physics),
        validation=_check_physics(name, "validation", validation), robot_description=robot_description,
    )


def _in_metres(s: Shape, si: float) -> Shape:
    return Shape(name=s.name, body=s.body, kind=s.kind, type=s.type, position=s.position * si,
                 quaternion=s.quaternion, radius=s.radius * si, half_length=s.half_length * si, color=s.color)


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`RECORDED_PACKAGES` (``"not installed"`` where absent)."""
    out = {}
    for pkg in RECORDED_PACKAGES:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def complete_metadata(metadata: dict, traces: list[Trace], task: Task) -> dict:
    """``metadata`` with the task hash, topology, length scale, ids and package versions added."""
    meta = dict(metadata or {})
    meta.setdefault("task_hash", task.content_hash)
    meta.setdefault("topology", task.topology.notation)
    meta.setdefault("length_scale", float(task.length_scale))
    # What the recording's lengths are in: metres, and the task's unit they came from.
    meta["length_unit"] = "m"
    meta["task_unit"] = str(task.unit)
    meta["unit_factor"] = unit_factor(task.unit, f"{task.source}: field 'unit'")
    meta.setdefault("candidate_ids", [int(t.candidate_id) for t in traces])
    versions = dict(meta.get("package_versions") or {})
    for pkg, v in package_versions().items():
        versions.setdefault(pkg, v)
    meta["package_versions"] = versions
    return meta


def flat_metadata(meta: dict) -> dict[str, str]:
    """String key/values (MCAP metadata records): nested dicts flattened to ``a.b``, others JSON."""
    out: dict[str, str] = {}
    for key, value in meta.items():
        if isinstance(value, dict):
            for k, v in flat_metadata(value).items():
                out[f"{key}.{k}"] = v
        else:
            out[str(key)] = value if isinstance(value, str) else json.dumps(value, allow_nan=False, default=str)
    return out


def complete_attachments(attachments: dict | None, traces: list[Trace], task: Task,
                         id_width: int | None) -> dict[str, bytes]:
    """The MCAP attachments: ``task.json`` and the models ``cand_<id>.xml``, nothing else.

    ``validation.json`` is not attached: it stays beside the recording (at ``s = 4`` it was 14.5
    MB of a 15.5 MB file); :func:`validate.inspect.inspect_recording` rebuilds its numbers for
    the recorded candidates from the messages.
    """
    att = {str(k): bytes(v) for k, v in (attachments or {}).items()}
    models = {f"{candidate_name(t.candidate_id, id_width)}.xml" for t in traces}
    extra = sorted(set(att) - {"task.json"} - models)
    if extra:
        raise InputError(f"recording: attachments {extra}: only task.json and the recorded candidates' "
                         f"models ({', '.join(sorted(models))}) are attached")
    if "task.json" not in att:
        att["task.json"] = (json.dumps(task.raw, indent=2) + "\n").encode()
    for t in traces:
        key = f"{candidate_name(t.candidate_id, id_width)}.xml"
        if t.mjcf_xml and key not in att:
            att[key] = t.mjcf_xml.encode()
    return att


# -- synthetic traces (benchmarks and tests) ----------------------------------------------------


def synthetic_trace(task: Task, axes: npt.ArrayLike, angles: npt.ArrayLike, candidate_id: int = 0,
                    frames: int = 101, duration: float = 2.0, offset: float = 0.0) -> Trace:
    """A consistent :class:`Trace` computed by forward kinematics (Eq. 1), without MuJoCo.

    ``axes`` ``(J, 6)`` and ``angles`` ``(M, J)`` are a design that performs ``task`` (e.g. from
    :func:`synth.groundtruth.ground_truth_task`); the motion interpolates the joint angles
    linearly from one task position to the next over ``frames`` frames and ``duration``
    seconds. One body per joint, named ``b<k>`` as in simgen's models, with a world body first as MuJoCo has.
    ``offset`` (task units) displaces every fingertip along x, to give non-zero residuals.
    """
    topo = task.topology
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    M, J = angles.shape
    if frames < max(M, 2):
        raise InputError(f"--frames {frames}: a motion through {M} task positions needs at least {max(M, 2)} frames")
    # Task position m is reached exactly at frame at[m]; the phase is linear in between.
    at = np.round(np.linspace(0, frames - 1, M)).astype(int) if M > 1 else np.zeros(1, int)
    phase = np.interp(np.arange(frames), at, np.arange(1.0, M + 1.0)) if M > 1 else np.ones(frames)
    seg = np.clip(np.floor(phase).astype(int) - 1, 0, M - 2) if M > 1 else np.zeros(frames, int)
    frac = (phase - 1.0 - seg)[:, None]
    qpos = angles[seg] + frac * (angles[np.minimum(seg + 1, M - 1)] - angles[seg])
    task_frame = np.full(frames, -1)
    task_frame[at] = np.arange(M)
    chain = joint_displacements(topo, axes, qpos)  # (F, J, 8): body frames = world at reference
    shift = dq.from_position_quaternion([offset, 0.0, 0.0], [1.0, 0, 0, 0])
    tips = dq.mul(shift, fingertip_poses(topo, axes, qpos, task.reference_poses[None]))
    world = np.broadcast_to(dq.IDENTITY, (frames, 1, 8))
    body_names = ["world"] + [f"b{k}" for k in range(J)]  # simgen's body names
    anchors0 = lines.point_on_line(axes)
    tpos, _ = dq.to_position_quaternion(tips)
    gpos, _ = dq.to_position_quaternion(task.poses)
    dist = np.min(np.linalg.norm(tpos[:, :, None, :] - gpos[None], axis=-1), axis=-1)
    perr, oerr = dq.pose_error(tips[at], np.swapaxes(task.poses, 0, 1))
    links = []
    parent = topo.joint_parent
    for k in range(J):
        if parent[k] >= 0:
            ca, cb, _, _ = lines.common_normal(axes[parent[k]], axes[k])
            links.append((f"b{parent[k]}", np.stack([ca, cb])))
    ref_t, _ = dq.to_position_quaternion(task.reference_poses)
    for i, br in enumerate(topo.branches):
        if br:
            foot = lines.point_on_line(axes[br[-1]])
            foot = foot + np.dot(ref_t[i] - foot, axes[br[-1], :3]) * axes[br[-1], :3]
            links.append((f"b{br[-1]}", np.stack([foot, ref_t[i]])))
    return Trace(
        candidate_id=candidate_id, times=np.linspace(0.0, duration, frames), phase=phase,
        task_frame=task_frame, qpos=qpos, body_names=body_names,
        body_poses=np.concatenate([world, chain], axis=1),
        joint_names=[f"j{k}" for k in range(J)], joint_bodies=[f"b{k}" for k in range(J)],
        joint_axes=dq.transform_line(chain, axes), joint_anchors=dq.transform_point(chain, anchors0),
        fingertip_poses=tips, targets=task.poses.copy(), position_error=perr, orientation_error=oerr,
        distance_to_target=dist, links=links,
        mjcf_xml=f"<mujoco model=\"{candidate_name(candidate_id)}\"/>\n",
    )


