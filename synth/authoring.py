"""Writing tasks: a template, a random exactly reachable task with its ground truth, poses from a
CSV file and back, a change of unit, and the report of ``binary-hands task check``.

Every task built here is a JSON object of ``docs/CONVENTIONS.md`` Section 7, validated by the one
parser (:func:`synth.task.task_from_dict`) before it is returned; nothing here reads a task file
another way. Functions return values; the command (:mod:`binary_hands.commands.task`) writes files
and prints.

CSV format (CONVENTIONS Section 7, "Poses as CSV"): a header row naming the columns, then one row
per (fingertip, task position). Columns, in any order:

- ``fingertip``: 1-based, in the topology's fingertip order (Section 5);
- ``position``: 1-based task position;
- ``x``, ``y``, ``z``: the fingertip's position in the fixed frame;
- the orientation, either ``qw``, ``qx``, ``qy``, ``qz`` (a unit quaternion, scalar first) or
  ``r11`` ... ``r33`` (the rotation matrix, ``rij`` row ``i`` column ``j``, taking fingertip
  coordinates to fixed-frame coordinates);
- optional ``name`` (the fingertip's name, the same on each of its rows) and ``unit`` (``m``,
  ``cm`` or ``mm``, the same on every row).

Blank lines and lines starting with ``#`` are skipped. Every problem is one line naming the file
and the line.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from hands_kernel.errors import SynthesisError, TaskError
from hands_kernel.limits import check
from hands_kernel.numbers import UNITS
from synth import dq, families
from synth.groundtruth import ground_truth_task
from synth.solvability import solvability
from synth.task import MAX_MAGNITUDE, POSE_TOLERANCE, Task, task_from_dict
from synth.topology import Topology

__all__ = ["TRUTH_FORMAT", "HAND_SIZE_M", "QUATERNION_COLUMNS", "MATRIX_COLUMNS", "OPTIONAL_COLUMNS",
           "template_task", "random_task", "pre_designed_joints", "truth_path", "task_to_csv", "task_from_csv",
           "convert_task", "check_task", "point_range"]

TRUTH_FORMAT = "binary-hands-truth/1"
#: The size of the hands that ``task new`` and ``task random`` make: points of the joint axes
#: and the fingertips drawn within +-10 cm, a human hand's size (the built-in examples' scale).
HAND_SIZE_M = 0.1
#: Angles of the random joint motions, radians (:func:`synth.groundtruth.ground_truth_task`'s default).
ANGLE_RANGE = 2.0
QUATERNION_COLUMNS = ("qw", "qx", "qy", "qz")
MATRIX_COLUMNS = tuple(f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))
OPTIONAL_COLUMNS = ("name", "unit")
_KEY_COLUMNS = ("fingertip", "position", "x", "y", "z")
#: Integers in a CSV field keep their JSON type (a task's ``0`` stays ``0``), up to this many digits.
_INT = re.compile(r"[+-]?\d{1,18}")


def _check_unit(unit: str, where: str) -> str:
    if unit not in UNITS:
        raise TaskError(f"{where}: unknown unit {unit!r} (known: {', '.join(UNITS)})")
    return unit


def point_range(unit: str) -> float:
    """Half the size of a generated hand, in ``unit``: :data:`HAND_SIZE_M` metres (10 cm, 100 mm).

    The ratio of two units (powers of ten) is rounded to 12 digits, so that 10 cm is exactly 10.
    """
    return float(f"{HAND_SIZE_M / UNITS[_check_unit(unit, '--unit')]:.12g}")


# -- template and random tasks -------------------------------------------------------------------
def template_task(topology: Topology, unit: str = "cm", positions: int = 3, source: str = "<template>") -> dict:
    """A documented task skeleton for ``topology``: every key, a ``description`` saying what each
    holds, and placeholder poses (an exactly reachable task of a random hand whose axes and
    fingertips start within 10 cm of the origin, as ``position`` + ``quaternion``) that the parser
    accepts, to be replaced by the user's."""
    positions = int(check("task --positions", positions))
    task, _axes, _angles = ground_truth_task(topology, seed=0, positions=positions, point_range=point_range(unit),
                                             angle_range=ANGLE_RANGE)
    poses = np.array([[p["dq"] for p in tip["poses"]] for tip in task["fingertips"]])
    pos, quat = dq.to_position_quaternion(poses)
    b = topology.fingertip_count
    out: dict[str, Any] = {
        "name": "template",
        "description": (
            f"Task template for the hand {topology.notation} ({b} fingertip(s), {positions} positions each), written "
            f"by `binary-hands task new`. THE POSES ARE PLACEHOLDERS (an exactly reachable task of a random hand "
            f"whose axes and fingertips start within 10 cm of the origin): replace them with yours. Keys "
            f"(docs/CONVENTIONS.md, Section 7): 'topology' the "
            f"hand in the paper's notation; 'unit' m, cm or mm, the unit of every length in this file; "
            f"'fingertips' one entry per fingertip in the notation's order, each with 'poses', task position 1 "
            f"first, each pose {{'position': [x, y, z], 'quaternion': [w, x, y, z]}} (the fingertip frame in the "
            f"fixed frame) or {{'dq': [8 numbers]}}; optional 'fixed_axes' {{joint index: [sx, sy, sz, s0x, s0y, "
            f"s0z]}} for pre-designed joint pairs; 'name' and 'description' are free text. Check the file with "
            f"`binary-hands task check FILE`."),
        "unit": unit,
        "topology": topology.notation,
        "fingertips": [],
    }
    for i in range(b):
        joints = ",".join(str(k) for k in topology.branches[i])
        out["fingertips"].append({
            "name": f"f{i + 1}",
            "description": (f"fingertip {i + 1}: the end of edge {topology.fingertips[i]}, moved by joints {joints}; "
                            f"positions in {unit}"),
            "poses": [{"position": [float(x) for x in pos[i, k]], "quaternion": [float(x) for x in quat[i, k]]}
                      for k in range(positions)],
        })
    task_from_dict(out, source)
    return out


def pre_designed_joints(topology: Topology, pairs: int) -> list[int]:
    """The joints of ``pairs`` pre-designed pairs: the splits' pairs deepest first (the last splits
    in edge order, the fingertips' grippers of the paper's Section 9 first), the wrist last."""
    from synth.hand import _joint_pairs

    problem = families.binary_family_problem(topology)
    if problem is not None:
        raise TaskError(f"--pre-designed: pre-designed joints come in the pairs of the binary-hand synthesis, "
                        f"which does not cover {topology.notation} ({problem})")
    order = list(reversed(_joint_pairs(topology)[1:])) + [(0, 1)]
    if not 0 <= pairs <= len(order):
        raise TaskError(f"--pre-designed {pairs}: {topology.notation} has {len(order)} joint pair(s) "
                        f"({len(order) - 1} split(s) and the wrist); give 0..{len(order)}")
    return sorted(j for pair in order[:pairs] for j in pair)


def random_task(topology: Topology, seed: int, positions: int = 3, pre_designed: int = 0,
                unit: str = "cm", source: str = "<random task>") -> tuple[dict, dict]:
    """An exactly reachable task of a random ground-truth hand and the ground truth itself.

    The hand is :func:`synth.groundtruth.ground_truth_task`'s (seeded axes through points within
    :func:`point_range`, angles within +-2 rad, positions 2.. by forward kinematics); the
    ``pre_designed`` deepest joint pairs (:func:`pre_designed_joints`) are written into
    ``fixed_axes``. Returns ``(task, truth)``; ``truth`` is the ground-truth file's content without
    ``task``/``task_hash`` (the command adds them once the task file is named). ``source`` names
    the task in the parser's messages.
    """
    seed = int(check("--seed", seed))
    positions = int(check("task --positions", positions))
    pre_designed = int(check("--pre-designed", pre_designed))
    fixed = pre_designed_joints(topology, pre_designed) if pre_designed else []
    r = point_range(unit)
    task, axes, angles = ground_truth_task(topology, seed=seed, positions=positions, point_range=r,
                                           angle_range=ANGLE_RANGE, fixed_joints=fixed)
    task = {"name": f"random-{seed}",
            "description": (f"exactly reachable task of a random ground-truth hand {topology.notation} (seed {seed}, "
                            f"{positions} positions" + (f", joints {fixed} pre-designed" if fixed else "")
                            + "); the hand is in the .truth.json file beside it"),
            "unit": unit, **task}
    task_from_dict(task, source)  # the parser's verdict before anything is written
    truth = {
        "format": TRUTH_FORMAT,
        "generator": {"function": "synth.groundtruth.ground_truth_task", "topology": topology.notation,
                      "seed": seed, "positions": positions, "point_range": r, "angle_range": ANGLE_RANGE,
                      "fixed_joints": fixed},
        "unit": unit,
        "topology": topology.notation,
        "axes": [[float(x) for x in line] for line in axes],
        "angles": [[float(x) for x in row] for row in angles],
    }
    return task, truth


def truth_path(task_path: str | Path) -> Path:
    """Where ``task random`` keeps the ground truth of ``task_path``: ``NAME.truth.json`` beside it."""
    p = Path(task_path)
    return p.with_suffix(".truth.json") if p.suffix == ".json" else p.with_name(p.name + ".truth.json")


# -- CSV -------------------------------------------------------------------------------------------
def _number_text(x: int | float) -> str:
    # repr is the shortest text that reads back to the same float64; integers stay integers
    return str(x) if isinstance(x, int) else repr(float(x))


def task_to_csv(task: Task) -> str:
    """The task's poses as CSV (module docstring), one row per fingertip and position, with the
    ``name`` and ``unit`` columns. A pose written as ``position`` + ``quaternion`` is copied
    number for number; a ``dq`` pose is written as its quaternion and translation ``t = 2 p0 p*``.
    Only poses and names travel: ``fixed_axes`` and descriptions are not in a CSV."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["fingertip", "name", "position", "x", "y", "z", *QUATERNION_COLUMNS, "unit"])
    for i, tip in enumerate(task.raw["fingertips"]):
        for k, pose in enumerate(tip["poses"]):
            if "dq" in pose:
                t, q = dq.to_position_quaternion(np.asarray(pose["dq"], float))
                pos: list = [float(x) for x in t]
                quat: list = list(pose["dq"][:4])
            else:
                pos, quat = list(pose["position"]), list(pose["quaternion"])
            w.writerow([i + 1, task.names[i], k + 1, *(_number_text(x) for x in pos),
                        *(_number_text(x) for x in quat), task.unit])
    return buf.getvalue()


def _field_number(text: str, where: str) -> int | float:
    t = text.strip()
    if _INT.fullmatch(t):
        return int(t)
    try:
        v = float(t)
    except ValueError:
        raise TaskError(f"{where}: {t[:40]!r} is not a number") from None
    if not math.isfinite(v):
        raise TaskError(f"{where}: non-finite number {t[:40]!r}")
    if abs(v) > MAX_MAGNITUDE:
        raise TaskError(f"{where}: {t[:40]!r} exceeds the accepted magnitude {MAX_MAGNITUDE:g}")
    return v


def _field_index(text: str, where: str, upper: int | None = None) -> int:
    t = text.strip()
    if not re.fullmatch(r"\d{1,9}", t) or int(t) < 1 or (upper is not None and int(t) > upper):
        bound = f"1..{upper}" if upper is not None else "1 or more"
        raise TaskError(f"{where}: {t[:40]!r} is not an integer {bound}")
    return int(t)


def _rotation(R: np.ndarray, where: str) -> list[float]:
    """The unit quaternion of a rotation matrix given to printed precision (orthonormal and proper
    within :data:`synth.task.POSE_TOLERANCE`), from its nearest rotation."""
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if err > POSE_TOLERANCE or det <= 0:
        why = "a reflection (determinant < 0)" if det <= 0 else f"|R^T R - I| = {err:.3g}"
        raise TaskError(f"{where}: r11..r33 is not a rotation matrix ({why}; tolerance {POSE_TOLERANCE})")
    u, _s, vt = np.linalg.svd(R)
    return [float(x) for x in dq.quat_from_matrix(u @ vt)]


def task_from_csv(text: str, source: str, topology: Topology, unit: str | None = None) -> dict:
    """The task of a CSV of poses (module docstring) for ``topology``, validated by the parser.

    ``unit``: the unit of the lengths where the CSV has no ``unit`` column (with one, it must
    agree). A CSV that says neither is refused: a unit is never guessed. Every problem is one
    :class:`TaskError` line naming ``source`` and the line.
    """
    if unit is not None:
        _check_unit(unit, "--unit")
    lines = [(n, line) for n, line in enumerate(text.splitlines(), 1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise TaskError(f"{source}: no header row (the CSV is empty)")
    rows = list(csv.reader([line for _, line in lines]))
    head_line = lines[0][0]
    header = [h.strip().lower() for h in rows[0]]
    known = set(_KEY_COLUMNS) | set(QUATERNION_COLUMNS) | set(MATRIX_COLUMNS) | set(OPTIONAL_COLUMNS)
    for h in header:
        if h not in known:
            raise TaskError(f"{source}: line {head_line}: unknown column {h[:40]!r} (columns: "
                            f"{', '.join(_KEY_COLUMNS)}, {' '.join(QUATERNION_COLUMNS)} or r11..r33, optional "
                            f"{', '.join(OPTIONAL_COLUMNS)})")
    dup = next((h for h in header if header.count(h) > 1), None)
    if dup is not None:
        raise TaskError(f"{source}: line {head_line}: column {dup!r} appears twice")
    missing = [h for h in _KEY_COLUMNS if h not in header]
    if missing:
        raise TaskError(f"{source}: line {head_line}: missing column(s) {', '.join(missing)} (a header row naming "
                        f"the columns is required)")
    has_q = [h in header for h in QUATERNION_COLUMNS]
    has_r = [h in header for h in MATRIX_COLUMNS]
    if all(has_q) == all(has_r) or (any(has_q) and not all(has_q)) or (any(has_r) and not all(has_r)):
        raise TaskError(f"{source}: line {head_line}: give the orientation as qw, qx, qy, qz or as r11..r33 "
                        f"(all of one, none of the other)")
    col = {h: i for i, h in enumerate(header)}
    B = topology.fingertip_count
    poses: dict[tuple[int, int], dict] = {}
    first_line: dict[tuple[int, int], int] = {}
    names: dict[int, tuple[str, int]] = {}
    seen_unit: tuple[str, int] | None = None
    for (n, _), row in zip(lines[1:], rows[1:], strict=True):
        where = f"{source}: line {n}"
        if len(row) != len(header):
            raise TaskError(f"{where}: {len(row)} field(s), the header has {len(header)}")
        f = _field_index(row[col["fingertip"]], f"{where}: fingertip", B)
        k = _field_index(row[col["position"]], f"{where}: position")
        if (f, k) in poses:
            raise TaskError(f"{where}: fingertip {f} position {k} given twice (first on line {first_line[(f, k)]})")
        if "unit" in col:
            u = _check_unit(row[col["unit"]].strip(), f"{where}: unit")
            if seen_unit is None:
                seen_unit = (u, n)
            elif u != seen_unit[0]:
                raise TaskError(f"{where}: unit {u!r} differs from {seen_unit[0]!r} on line {seen_unit[1]} "
                                f"(one unit per file)")
        if "name" in col:
            name = row[col["name"]].strip()
            if f in names and names[f][0] != name:
                raise TaskError(f"{where}: fingertip {f} is named {name!r}, {names[f][0]!r} on line {names[f][1]}")
            names.setdefault(f, (name, n))
        position = [_field_number(row[col[c]], f"{where}: {c}") for c in ("x", "y", "z")]
        if all(has_q):
            quat: list = [_field_number(row[col[c]], f"{where}: {c}") for c in QUATERNION_COLUMNS]
            norm = math.sqrt(sum(float(x) ** 2 for x in quat))
            if abs(norm - 1.0) > POSE_TOLERANCE:
                raise TaskError(f"{where}: quaternion (qw, qx, qy, qz) has norm {norm:.6g}, not 1 "
                                f"(tolerance {POSE_TOLERANCE})")
        else:
            R = np.array([float(_field_number(row[col[c]], f"{where}: {c}")) for c in MATRIX_COLUMNS]).reshape(3, 3)
            quat = _rotation(R, where)
        poses[(f, k)] = {"position": position, "quaternion": quat}
        first_line[(f, k)] = n
    if not poses:
        raise TaskError(f"{source}: no pose rows after the header")
    M = max(k for _, k in poses)
    for f in range(1, B + 1):
        for k in range(1, M + 1):
            if (f, k) not in poses:
                raise TaskError(f"{source}: no row for fingertip {f} position {k} (topology {topology.notation} has "
                                f"{B} fingertip(s); every fingertip needs positions 1..{M})")
    if seen_unit is not None and unit is not None and seen_unit[0] != unit:
        raise TaskError(f"{source}: line {seen_unit[1]}: unit {seen_unit[0]!r}, but --unit {unit} was given")
    chosen = seen_unit[0] if seen_unit is not None else unit
    if chosen is None:
        raise TaskError(f"{source}: the CSV does not say its unit: give --unit (one of {', '.join(UNITS)}) or a "
                        f"'unit' column")
    task: dict[str, Any] = {"unit": chosen, "topology": topology.notation, "fingertips": []}
    for f in range(1, B + 1):
        tip: dict[str, Any] = {}
        if f in names:
            tip["name"] = names[f][0]
        tip["poses"] = [poses[(f, k)] for k in range(1, M + 1)]
        task["fingertips"].append(tip)
    task_from_dict(task, source)
    return task


# -- units -----------------------------------------------------------------------------------------
def _scaled(values, factor: float) -> list:
    return [float(x) * factor for x in values]


def convert_task(task: Task, unit: str) -> dict:
    """The task with every length in ``unit``: positions, the dual parts of ``dq`` poses
    (``p0 = 1/2 t p`` is linear in ``t``) and the moments of ``fixed_axes``; rotations, names and
    descriptions as they were. The ratio of two units is rounded to 12 digits (a power of ten)."""
    _check_unit(unit, "--unit")
    factor = float(f"{UNITS[task.unit] / UNITS[unit]:.12g}")
    raw = task.raw
    out: dict[str, Any] = {k: v for k, v in raw.items() if k not in ("unit", "fingertips", "fixed_axes")}
    out["unit"] = unit
    out["topology"] = raw["topology"]
    tips = []
    for tip in raw["fingertips"]:
        poses = []
        for p in tip["poses"]:
            if "dq" in p:
                poses.append({"dq": [float(x) for x in p["dq"][:4]] + _scaled(p["dq"][4:], factor)})
            else:
                poses.append({"position": _scaled(p["position"], factor), "quaternion": list(p["quaternion"])})
        tips.append({**tip, "poses": poses})
    out["fingertips"] = tips
    if "fixed_axes" in raw:
        out["fixed_axes"] = {k: [float(x) for x in v[:3]] + _scaled(v[3:], factor)
                             for k, v in raw["fixed_axes"].items()}
    task_from_dict(out, task.source)
    return out


# -- check -----------------------------------------------------------------------------------------
#: Pose corrections below this (relative) are round-off of exactly written poses: "rigid".
RIGID_ROUNDOFF = 1e-12


def check_task(task: Task) -> dict:
    """What ``task check`` reports: the task's counts, length scale, rigidity, Eq. (2) verdict and
    whether this tool solves it (``ok``), and how (exact synthesis or fit)."""
    from synth.hand import prepare

    topo = task.topology
    sv = solvability(topo)
    M = task.position_count
    # The parser measures a dq pose's distance from a rigid displacement; a position + quaternion
    # pose is rigid once its quaternion is normalised, so the norm's deviation is its distance.
    quat = [abs(math.sqrt(sum(float(x) ** 2 for x in p["quaternion"])) - 1.0)
            for tip in task.raw["fingertips"] for p in tip["poses"] if "quaternion" in p]
    correction = max([task.projection_error, *quat])
    out: dict[str, Any] = {
        "file": task.source, "topology": topo.notation, "fingertips": task.fingertip_count, "positions": M,
        "joints": topo.joint_count, "unit": task.unit, "length_scale": task.length_scale,
        "rigid": {"exact": correction <= RIGID_ROUNDOFF, "correction": correction, "tolerance": POSE_TOLERANCE},
        "fixed_axes": sorted(task.fixed_axes),
        "axis_correction": task.axis_projection_error,
        "solvability": {"m": None if sv.m is None else str(sv.m), "solvable": sv.solvable, "reason": sv.reason},
        "hash": task.content_hash,
    }
    try:
        prepare(dataclasses.replace(task, poses=task.poses[:, :3]))  # coverage and pre-designed pairs
    except SynthesisError as exc:
        out.update(ok=False, method=None, problem=str(exc), candidates=None)
        return out
    out.update(ok=True, problem=None, candidates=families.candidate_count(topo, task.fixed_axes),
               method="exact synthesis" if M == 3 else f"fit of {M} positions, seeded by the exact designs of "
                                                       f"position triples (overdetermined: m = 3)")
    return out
