"""Task files: three or more poses per fingertip (the same number for each), as JSON per ``CONVENTIONS.md``.

```json
{"topology": "2-(1,1)",
 "fingertips": [{"name": "f1", "poses": [POSE, POSE, POSE]}, ...],
 "fixed_axes": {"4": [sx, sy, sz, s0x, s0y, s0z]}}
```
``POSE`` is ``{"dq": [8 floats]}`` or ``{"position": [x, y, z], "quaternion": [w, x, y, z]}``.

Every problem is reported as one :class:`TaskError` line naming the file, the fingertip, the
pose and the field; keys that are not documented are refused, not ignored. Poses that are
rigid displacements up to :data:`POSE_TOLERANCE` (relative to the task's spread, see
:func:`synth.dq.rigidity_error`) are projected onto the nearest exact one; the largest such
correction is kept in :attr:`Task.projection_error` so that reports can say how far the input
was off.

The task's length scale is its spread (:func:`synth.dq.pose_spread`): the largest distance of
a fingertip position from the centroid of all task positions. Every tolerance is relative to
it, so translating or scaling a task changes no verdict.

Three positions are synthesised exactly (:mod:`synth.hand`); more are fitted (:mod:`synth.fit`),
which covers the same topologies: a task with more than three positions whose topology the
method does not cover is refused here, as one line naming the topology and the position count.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hands_kernel.errors import TaskError, TopologyError, short_repr
from hands_kernel.fileio import loads_json, read_bounded
from hands_kernel.limits import MAX_TASK_BYTES
from hands_kernel.numbers import UNITS as _UNIT_FACTORS
from synth import dq, lines
from synth.topology import Topology, parse

__all__ = ["Task", "load_task", "read_task", "task_from_dict", "POSE_TOLERANCE", "AXIS_TOLERANCE", "MAX_MAGNITUDE",
           "MIN_RELATIVE_SPREAD", "UNITS", "MIN_POSITIONS"]

#: Largest accepted deviation of a pose from a unit dual quaternion (``dq.rigidity_error``
#: relative to the task's spread). Tables printed with two significant digits deviate by up to ~1e-2;
#: anything beyond 5e-2 is not a rigid displacement written with care, but a different number.
POSE_TOLERANCE = 1e-2
#: Same for pre-designed axes (``lines.validity_error``, relative to the task's spread).
AXIS_TOLERANCE = 5e-2
#: Largest accepted absolute value of a number in a pose or axis. The synthesis multiplies
#: lengths together (squared norms, moments, cross products of moments); with entries up to
#: 1e50 a product of six of them stays below 1e300, under float64's 1.8e308, so nothing
#: overflows on the way; the smallest accepted spread is the mirror bound 1e-50 (no
#: underflow). Both exceed any hand in any unit by dozens of orders of magnitude.
MAX_MAGNITUDE = 1e50
MIN_SPREAD = 1.0 / MAX_MAGNITUDE
#: Smallest accepted spread relative to the largest distance of a position from the origin:
#: float64 holds a coordinate to ~1e-16 of its size, so a spread below 1e-12 of it is at
#: most ~1e4 ulps of the coordinates - round-off, not a task (positions that coincide).
MIN_RELATIVE_SPREAD = 1e-12
#: The accepted values of the top-level ``unit`` key (the default is the first).
UNITS = tuple(_UNIT_FACTORS)

#: The fewest positions per fingertip: a binary hand's exact synthesis takes three (Eq. 2), and
#: fewer leave a continuum of designs that no fit can single out.
MIN_POSITIONS = 3

#: A ``fixed_axes`` key: a joint index in its one canonical spelling.
_JOINT_INDEX = re.compile(r"0|[1-9][0-9]*")

_TOP_KEYS = ("topology", "fingertips", "fixed_axes", "name", "description", "unit")
_TIP_KEYS = ("name", "poses", "description")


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
    unit: str = UNITS[0]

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
        """The task's spread (:func:`synth.dq.pose_spread`): the largest distance of a fingertip
        position (all fingertips, all task positions) from the centroid of all of them.

        Tolerances "relative to the task's scale" multiply this number; it has no floor
        (:func:`task_from_dict` refuses tasks whose positions coincide).
        """
        return dq.pose_spread(self.poses)

    @property
    def content_hash(self) -> str:
        """SHA-256 of the canonical JSON of the task as given (key order and spacing ignored)."""
        return hashlib.sha256(canonical_json(self.raw).encode()).hexdigest()

    def to_dict(self) -> dict:
        return self.raw


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def load_task(path: str | Path) -> Task:
    """Read and validate a task file (a regular file of at most :data:`hands_kernel.limits.MAX_TASK_BYTES`)."""
    return read_task(path)[0]


def read_task(path: str | Path) -> tuple[Task, bytes]:
    """:func:`load_task` and the bytes it parsed (read once: what is kept is what was checked)."""
    data = read_bounded(path, "task file", MAX_TASK_BYTES, TaskError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TaskError(f"{path}: cannot read task file (UnicodeDecodeError: {exc})") from None
    return task_from_dict(loads_json(text, str(path), TaskError, "task file"), str(path)), data


def _numbers(value, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise TaskError(f"{where}: expected a list of {n} numbers, got {short_repr(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TaskError(f"{where}: expected numbers, got {short_repr(v)}")
        # Compared before any float conversion: a 400-digit integer does not fit a float.
        if isinstance(v, float) and not math.isfinite(v):
            raise TaskError(f"{where}: non-finite number {v}")
        if abs(v) > MAX_MAGNITUDE:
            raise TaskError(f"{where}: number {short_repr(v)} exceeds the accepted magnitude {MAX_MAGNITUDE:g}")
    return np.asarray(value, dtype=np.float64)




def _no_unknown(obj: dict, allowed, where: str) -> None:
    unknown = sorted(str(k) for k in set(obj) - set(allowed))
    if unknown:
        raise TaskError(f"{where}: unknown field {unknown[0][:40]!r}"
                        f"{f' (and {len(unknown) - 1} more)' if len(unknown) > 1 else ''}; "
                        f"accepted: {', '.join(allowed)}")


def _text(obj: dict, key: str, where: str) -> None:
    if key in obj and not isinstance(obj[key], str):
        raise TaskError(f"{where}: field '{key}' must be a string, got {short_repr(obj[key])}")


def _pose(value, where: str) -> np.ndarray:
    if not isinstance(value, dict):
        raise TaskError(f"{where}: a pose must be an object with 'dq' or 'position'+'quaternion'")
    if "dq" in value:
        _no_unknown(value, ("dq",), where)
        return _numbers(value["dq"], 8, f"{where}.dq")
    if "position" in value or "quaternion" in value:
        _no_unknown(value, ("position", "quaternion"), where)
        for key in ("position", "quaternion"):
            if key not in value:
                raise TaskError(f"{where}: missing field '{key}'")
        pos = _numbers(value["position"], 3, f"{where}.position")
        quat = _numbers(value["quaternion"], 4, f"{where}.quaternion")
        n = np.linalg.norm(quat)
        if abs(n - 1.0) > POSE_TOLERANCE:
            raise TaskError(f"{where}.quaternion: norm {n:.6g} is not 1 (tolerance {POSE_TOLERANCE})")
        return dq.from_position_quaternion(pos, quat / n)
    _no_unknown(value, ("dq", "position", "quaternion"), where)
    raise TaskError(f"{where}: a pose needs 'dq' or 'position' and 'quaternion'")


def task_from_dict(data: Any, source: str = "<task>") -> Task:
    """Validate a task given as parsed JSON; ``source`` names it in error messages."""
    if not isinstance(data, dict):
        raise TaskError(f"{source}: the task must be a JSON object")
    _no_unknown(data, _TOP_KEYS, f"{source}: top level")
    _text(data, "name", f"{source}: top level")
    _text(data, "description", f"{source}: top level")
    unit = data.get("unit", UNITS[0])
    if not isinstance(unit, str) or unit not in UNITS:
        raise TaskError(f"{source}: field 'unit': {short_repr(unit)} is not one of {', '.join(UNITS)}")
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
    poses: list[list[np.ndarray]] = []
    names: list[str] = []
    count: int | None = None
    for i, tip in enumerate(tips):
        where = f"{source}: fingertip {i + 1}"
        if not isinstance(tip, dict):
            raise TaskError(f"{where}: must be an object with 'poses'")
        _no_unknown(tip, _TIP_KEYS, where)
        _text(tip, "name", where)
        _text(tip, "description", where)
        name = tip.get("name", f"f{i + 1}")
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
        if len(plist) < MIN_POSITIONS:
            raise TaskError(f"{where}: field 'poses' has {len(plist)} pose(s); a task needs at least "
                            f"{MIN_POSITIONS} per fingertip")
        poses.append([_pose(p, f"{where} pose {k + 1}") for k, p in enumerate(plist)])
        names.append(name)
    raw_poses = np.asarray(poses, dtype=np.float64)
    assert count is not None  # tips is non-empty: every topology has a fingertip
    if count > MIN_POSITIONS:
        _check_fit_covered(topo, count, source)

    def refuse_pose(err, what):
        i, k = (int(x) for x in np.unravel_index(np.argmax(err), err.shape))
        p = raw_poses[i, k]
        raise TaskError(
            f"{source}: fingertip {i + 1} ({names[i]}) pose {k + 1}: not a rigid displacement "
            f"(|p| = {np.linalg.norm(p[:4]):.6g}, p.p0 = {np.dot(p[:4], p[4:]):.3g}; {what})"
        )

    norm_err = np.abs(np.linalg.norm(raw_poses[..., :4], axis=-1) - 1.0)
    if norm_err.max() > POSE_TOLERANCE:
        refuse_pose(norm_err, f"tolerance {POSE_TOLERANCE} on |p|")
    projected = dq.project(raw_poses)
    scale = dq.pose_spread(projected)
    far = float(np.max(np.linalg.norm(dq.to_position_quaternion(projected)[0], axis=-1)))
    if not scale > MIN_RELATIVE_SPREAD * far or not scale >= MIN_SPREAD:
        raise TaskError(
            f"{source}: field 'fingertips': all task positions coincide (spread {scale:.3g} about their "
            f"centroid, {far:.3g} from the origin; a task needs a spread above {MIN_RELATIVE_SPREAD:g} "
            f"of that distance and above {MIN_SPREAD:g})"
        )
    err = dq.rigidity_error(raw_poses, scale)
    if err.max() > POSE_TOLERANCE:
        refuse_pose(err, f"tolerance {POSE_TOLERANCE} relative to the task spread {scale:.3g}")
    if count > MIN_POSITIONS:  # three are synthesised exactly, whose stages name a coincidence themselves
        _distinct_positions(projected, scale, source)
    fixed: dict[int, np.ndarray] = {}
    axis_err = 0.0
    fa = data.get("fixed_axes", {})
    if not isinstance(fa, dict):
        raise TaskError(f"{source}: field 'fixed_axes' must be an object keyed by joint index")
    for key, val in fa.items():
        # Only the canonical decimal form: int() would also take " 4", "+4", "4_0" and the digits
        # of any script ("\u0664"), so two spellings could name one joint.
        if not isinstance(key, str) or not _JOINT_INDEX.fullmatch(key):
            raise TaskError(f"{source}: fixed_axes key {key!r} is not a joint index (write it in "
                            f"ASCII digits without sign, spaces or leading zeros, such as \"4\")")
        k = int(key)
        if not 0 <= k < topo.joint_count:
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
        poses=projected,
        names=tuple(names),
        fixed_axes=fixed,
        source=source,
        raw=data,
        projection_error=float(np.max(err)),
        axis_projection_error=axis_err,
        unit=unit,
    )


#: Two task positions closer than this for every fingertip (dual-quaternion entries, the dual
#: part over the spread) are one position written twice: float64 round-off of equal poses.
SAME_POSITION = 1e-12


def _distinct_positions(poses: np.ndarray, scale: float, source: str) -> None:
    """Refuse a task of more than three positions two of which are the same pose of every
    fingertip: the same pose twice gives no motion to fit (its seed triples would hold it twice;
    a three-position task's exact stages name the coincidence, ``COINCIDENT``)."""
    M = poses.shape[1]
    for j in range(M):
        for k in range(j + 1, M):
            w = np.r_[np.ones(4), np.full(4, 1.0 / scale)]  # the dual part relative to the spread
            # P and -P are one displacement: per fingertip the nearer sign.
            gap = float(np.minimum(np.abs((poses[:, j] - poses[:, k]) * w).max(axis=1),
                                   np.abs((poses[:, j] + poses[:, k]) * w).max(axis=1)).max())
            if gap <= SAME_POSITION:
                raise TaskError(f"{source}: field 'fingertips': no design: positions {j + 1} and {k + 1} coincide "
                                f"for every fingertip (the same pose twice gives no motion to synthesise)")


def _check_fit_covered(topo: Topology, count: int, source: str) -> None:
    """More than three positions are fitted from exact seeds: only covered topologies have them."""
    from hands_kernel.errors import SynthesisError
    from synth.families import check_covered

    try:
        check_covered(topo)
    except SynthesisError as exc:
        raise TaskError(f"{source}: field 'fingertips': {count} positions per fingertip are fitted from exact "
                        f"three-position designs, which this topology does not have ({exc})") from None


def pose_to_json(p: npt.ArrayLike) -> dict:
    """``{"dq": [...]}`` with full float64 precision (``repr`` floats round-trip exactly)."""
    return {"dq": [float(x) for x in np.asarray(p, float)]}


def task_dict(topology: Topology | str, poses: npt.ArrayLike, names: Sequence[str] | None = None,
              fixed_axes: Mapping[int, Sequence[float] | np.ndarray] | None = None) -> dict:
    """Build the JSON object of a task from ``(b, M, 8)`` poses."""
    topo = topology if isinstance(topology, Topology) else parse(topology)
    poses = np.asarray(poses, float)
    names = names or [f"f{i + 1}" for i in range(poses.shape[0])]
    out: dict[str, Any] = {
        "topology": topo.notation,
        "fingertips": [
            {"name": n, "poses": [pose_to_json(p) for p in poses[i]]} for i, n in enumerate(names)
        ],
    }
    if fixed_axes:
        out["fixed_axes"] = {str(k): [float(x) for x in v] for k, v in sorted(fixed_axes.items())}
    return out
