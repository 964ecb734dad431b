"""Task files: three (or more) poses per fingertip, as JSON per ``CONVENTIONS.md``.

```json
{"topology": "2-(1,1)",
 "fingertips": [{"name": "f1", "poses": [POSE, POSE, POSE]}, ...],
 "fixed_axes": {"4": [sx, sy, sz, s0x, s0y, s0z]}}
```
``POSE`` is ``{"dq": [8 floats]}`` or ``{"position": [x, y, z], "quaternion": [w, x, y, z]}``.

Every problem is reported as one :class:`TaskError` line naming the file, the fingertip, the
pose and the field. Poses that are rigid displacements up to :data:`POSE_TOLERANCE` are
projected onto the nearest exact one; the largest such correction is kept in
:attr:`Task.projection_error` so that reports can say how far the input was off.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field


import numpy as np

from . import dq, lines
from .errors import TaskError, TopologyError
from .fileio import read_json
from .topology import Topology, parse

__all__ = ["Task", "load_task", "task_from_dict", "POSE_TOLERANCE", "AXIS_TOLERANCE"]

#: Largest accepted deviation of a pose from a unit dual quaternion (``dq.validity_error`` with
#: the task's length scale). Tables printed with two significant digits deviate by up to ~1e-2;
#: anything beyond 5e-2 is not a rigid displacement written with care, but a different number.
POSE_TOLERANCE = 1e-2
#: Same for pre-designed axes (``lines.validity_error``).
AXIS_TOLERANCE = 5e-2


@dataclass(frozen=True, eq=False)
class Task:
    """A validated task.

    ``poses``: ``(b, M, 8)`` absolute fingertip poses in the fixed frame (projected onto exact
    rigid displacements), fingertip order as in the topology; ``fixed_axes``: joint index ->
    normalised Plücker line ``(6,)``.
    """

    topology: Topology
    poses: np.ndarray
    names: tuple[str, ...]
    fixed_axes: dict[int, np.ndarray]
    source: str
    raw: dict = field(repr=False)
    projection_error: float = 0.0
    axis_projection_error: float = 0.0

    @property
    def fingertip_count(self) -> int:
        return self.poses.shape[0]

    @property
    def position_count(self) -> int:
        return self.poses.shape[1]

    @property
    def relative(self) -> np.ndarray:
        """``P^i_{1k} = P^i_k (P^i_1)^-1``, ``(b, M, 8)``; entry ``k = 0`` is the identity."""
        return dq.mul(self.poses, dq.conj(self.poses[:, :1, :]))

    @property
    def reference_poses(self) -> np.ndarray:
        """Position-1 fingertip poses ``(b, 8)`` (the reference configuration)."""
        return self.poses[:, 0, :]

    @property
    def length_scale(self) -> float:
        """The task's length scale: the largest fingertip distance from the origin (at least 1e-300).

        Tolerances "relative to the task's scale" multiply this number.
        """
        t, _ = dq.to_position_quaternion(self.poses)
        return float(max(np.max(np.linalg.norm(t, axis=-1)), 1e-300))

    @property
    def content_hash(self) -> str:
        """SHA-256 of the canonical JSON of the task as given (key order and spacing ignored)."""
        return hashlib.sha256(canonical_json(self.raw).encode()).hexdigest()

    def to_dict(self) -> dict:
        return self.raw


def canonical_json(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def load_task(path) -> Task:
    """Read and validate a task file."""
    return task_from_dict(read_json(path, "task file", TaskError), str(path))


def _numbers(value, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise TaskError(f"{where}: expected a list of {n} numbers, got {_short(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TaskError(f"{where}: expected numbers, got {_short(v)}")
        if not math.isfinite(v):
            raise TaskError(f"{where}: non-finite number {v}")
    return np.asarray(value, dtype=np.float64)


def _short(v) -> str:
    s = json.dumps(v) if not isinstance(v, float) else repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _pose(value, where: str) -> np.ndarray:
    if not isinstance(value, dict):
        raise TaskError(f"{where}: a pose must be an object with 'dq' or 'position'+'quaternion'")
    if "dq" in value:
        extra = set(value) - {"dq"}
        if extra:
            raise TaskError(f"{where}: unexpected field(s) {sorted(extra)} beside 'dq'")
        return _numbers(value["dq"], 8, f"{where}.dq")
    if "position" in value or "quaternion" in value:
        for key in ("position", "quaternion"):
            if key not in value:
                raise TaskError(f"{where}: missing field '{key}'")
        extra = set(value) - {"position", "quaternion"}
        if extra:
            raise TaskError(f"{where}: unexpected field(s) {sorted(extra)}")
        pos = _numbers(value["position"], 3, f"{where}.position")
        quat = _numbers(value["quaternion"], 4, f"{where}.quaternion")
        n = np.linalg.norm(quat)
        if abs(n - 1.0) > POSE_TOLERANCE:
            raise TaskError(f"{where}.quaternion: norm {n:.6g} is not 1 (tolerance {POSE_TOLERANCE})")
        return dq.from_position_quaternion(pos, quat / n)
    raise TaskError(f"{where}: a pose needs 'dq' or 'position' and 'quaternion'")


def task_from_dict(data, source: str = "<task>") -> Task:
    """Validate a task given as parsed JSON; ``source`` names it in error messages."""
    if not isinstance(data, dict):
        raise TaskError(f"{source}: the task must be a JSON object")
    unknown = set(data) - {"topology", "fingertips", "fixed_axes", "name", "description", "units"}
    if unknown:
        raise TaskError(f"{source}: unknown field(s) {sorted(unknown)}")
    if "topology" not in data:
        raise TaskError(f"{source}: missing field 'topology'")
    try:
        topo = parse(data["topology"])
    except TopologyError as exc:
        raise TaskError(f"{source}: field 'topology': {exc}") from None
    tips = data.get("fingertips")
    if tips is None:
        raise TaskError(f"{source}: missing field 'fingertips'")
    if not isinstance(tips, list):
        raise TaskError(f"{source}: field 'fingertips' must be a list")
    if len(tips) != topo.fingertip_count:
        raise TaskError(
            f"{source}: topology {topo.notation} has {topo.fingertip_count} fingertip(s), "
            f"the task lists {len(tips)}"
        )
    poses, names = [], []
    count = None
    for i, tip in enumerate(tips):
        where = f"{source}: fingertip {i + 1}"
        if not isinstance(tip, dict):
            raise TaskError(f"{where}: must be an object with 'poses'")
        name = tip.get("name", f"f{i + 1}")
        if not isinstance(name, str):
            raise TaskError(f"{where}: field 'name' must be a string")
        where = f"{source}: fingertip {i + 1} ({name})"
        if "poses" not in tip:
            raise TaskError(f"{where}: missing field 'poses'")
        plist = tip["poses"]
        if not isinstance(plist, list) or not plist:
            raise TaskError(f"{where}: field 'poses' must be a non-empty list")
        if count is None:
            count = len(plist)
        elif len(plist) != count:
            raise TaskError(f"{where}: has {len(plist)} poses, fingertip 1 has {count}")
        poses.append([_pose(p, f"{where} pose {k + 1}") for k, p in enumerate(plist)])
        names.append(name)
    raw_poses = np.asarray(poses, dtype=np.float64)
    t, _ = dq.to_position_quaternion(raw_poses)
    scale = max(float(np.max(np.linalg.norm(t, axis=-1))), 1.0)
    err = dq.validity_error(raw_poses, scale)
    worst = np.unravel_index(np.argmax(err), err.shape)
    if err[worst] > POSE_TOLERANCE:
        i, k = int(worst[0]), int(worst[1])
        p = raw_poses[i, k]
        raise TaskError(
            f"{source}: fingertip {i + 1} ({names[i]}) pose {k + 1}: not a rigid displacement "
            f"(|p| = {np.linalg.norm(p[:4]):.6g}, p.p0 = {np.dot(p[:4], p[4:]):.3g}; "
            f"tolerance {POSE_TOLERANCE} relative to the task scale {scale:.3g})"
        )
    fixed: dict[int, np.ndarray] = {}
    axis_err = 0.0
    fa = data.get("fixed_axes", {})
    if not isinstance(fa, dict):
        raise TaskError(f"{source}: field 'fixed_axes' must be an object keyed by joint index")
    for key, val in fa.items():
        try:
            k = int(key)
        except (TypeError, ValueError):
            raise TaskError(f"{source}: fixed_axes key {key!r} is not a joint index") from None
        if not 0 <= k < topo.joint_count or str(k) != str(key).strip():
            raise TaskError(
                f"{source}: fixed_axes key {key!r}: joint index must be 0..{topo.joint_count - 1}"
            )
        line = _numbers(val, 6, f"{source}: fixed_axes[{key}]")
        if np.linalg.norm(line[:3]) < 1e-9:
            raise TaskError(f"{source}: fixed_axes[{key}]: zero direction")
        e = float(lines.validity_error(line, scale))
        if e > AXIS_TOLERANCE:
            raise TaskError(
                f"{source}: fixed_axes[{key}]: not a Plücker line (|s| = {np.linalg.norm(line[:3]):.6g}, "
                f"s.s0 = {np.dot(line[:3], line[3:]):.3g}; tolerance {AXIS_TOLERANCE})"
            )
        axis_err = max(axis_err, e)
        fixed[k] = lines.normalize(line)
    return Task(
        topology=topo,
        poses=dq.project(raw_poses),
        names=tuple(names),
        fixed_axes=fixed,
        source=source,
        raw=data,
        projection_error=float(np.max(err)),
        axis_projection_error=axis_err,
    )


def pose_to_json(p) -> dict:
    """``{"dq": [...]}`` with full float64 precision (``repr`` floats round-trip exactly)."""
    return {"dq": [float(x) for x in np.asarray(p, float)]}


def task_dict(topology: Topology | str, poses, names=None, fixed_axes=None) -> dict:
    """Build the JSON object of a task from ``(b, M, 8)`` poses."""
    topo = topology if isinstance(topology, Topology) else parse(topology)
    poses = np.asarray(poses, float)
    names = names or [f"f{i + 1}" for i in range(poses.shape[0])]
    out = {
        "topology": topo.notation,
        "fingertips": [
            {"name": n, "poses": [pose_to_json(p) for p in poses[i]]} for i, n in enumerate(names)
        ],
    }
    if fixed_axes:
        out["fixed_axes"] = {str(k): [float(x) for x in v] for k, v in sorted(fixed_axes.items())}
    return out
