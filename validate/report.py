"""The validation report: typed, with its JSON (``validation.json``) made and read in one place.

:func:`validate.replay.validate_candidates` returns a :class:`ValidationReport`;
:meth:`ValidationReport.to_json` is the only code that turns it into ``validation.json``'s
content and :meth:`ValidationReport.from_json` the only code that reads that content back
(the pipeline's regression job, sweeps, plots, inspect). The key names and their order are
those of the files written before the report was typed, so files written then still read.

Indices are 1-based for fingertips and task positions (as in ``CONVENTIONS.md``); candidate
ids are synth's (0-based enumeration index). Errors are in task units (positions) and radians
(orientations).

The files a validated run ships (model files and ``validation.npz``) are described by
:mod:`validate.report_files`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from hands_kernel.errors import InputError
from validate.report_files import ArrayFiles, ModelFailure, ModelFiles, optional_float

__all__ = [
    "MOTION_SPLINE",
    "TOLERANCE_RULE",
    "CandidateEntries",
    "CandidateEntry",
    "CandidateMotion",
    "Counts",
    "Failure",
    "FingertipDetail",
    "Motion",
    "MotionFailure",
    "ResidualFailure",
    "Selection",
    "TaskInfo",
    "ToleranceInfo",
    "ValidationReport",
    "failing_after",
    "passed_flags",
    "Worst",
    "WorstResidual",
]

TOLERANCE_RULE = "a candidate passes when every fingertip at every task position is within both tolerances"
MOTION_SPLINE = "C2 cubic, clamped, one per joint through the task positions' angles (unwrapped)"


@dataclass(frozen=True)
class ToleranceInfo:
    """The tolerances the verdict used: ``position`` in task units, ``orientation`` in radians."""

    position: float
    orientation: float
    position_relative: float
    length_scale: float
    rule: str = TOLERANCE_RULE
    #: Fitted candidates (more than three positions): how the fit tolerance was set
    #: (``relative``, ``basis``, ``fitted``); ``None`` for exact candidates.
    fit: dict | None = None

    def to_json(self) -> dict:
        out = {"position": self.position, "orientation": self.orientation,
               "position_relative": self.position_relative, "length_scale": self.length_scale,
               "rule": self.rule}
        if self.fit is not None:
            out["fit"] = self.fit
        return out

    @classmethod
    def from_json(cls, d: dict) -> ToleranceInfo:
        return cls(float(d["position"]), float(d["orientation"]), float(d["position_relative"]),
                   float(d["length_scale"]), str(d.get("rule", TOLERANCE_RULE)), d.get("fit"))


@dataclass(frozen=True)
class TaskInfo:
    topology: str
    hash: str
    fingertips: int
    positions: int
    joints: int
    length_scale: float
    fingertip_names: list[str]
    #: Largest relative change made projecting the task's poses onto rigid displacements
    #: (0.0 in reports written before it was recorded).
    pose_projection_error: float = 0.0

    def to_json(self) -> dict:
        return {"topology": self.topology, "hash": self.hash, "fingertips": self.fingertips,
                "positions": self.positions, "joints": self.joints, "length_scale": self.length_scale,
                "fingertip_names": list(self.fingertip_names), "pose_projection_error": self.pose_projection_error}

    @classmethod
    def from_json(cls, d: dict) -> TaskInfo:
        return cls(str(d["topology"]), str(d["hash"]), int(d["fingertips"]), int(d["positions"]),
                   int(d["joints"]), float(d["length_scale"]), [str(n) for n in d["fingertip_names"]],
                   float(d.get("pose_projection_error", 0.0)))


@dataclass(frozen=True)
class Selection:
    """Which candidates were validated: ``mode`` (all, top, ids), how many, of how many stored/enumerated."""

    mode: str
    count: int
    stored: int
    enumerated: int

    def to_json(self) -> dict:
        return {"mode": self.mode, "count": self.count, "stored": self.stored, "enumerated": self.enumerated}

    @classmethod
    def from_json(cls, d: dict) -> Selection:
        return cls(str(d["mode"]), int(d["count"]), int(d["stored"]), int(d["enumerated"]))


@dataclass(frozen=True)
class Counts:
    passed: int
    failed: int

    def to_json(self) -> dict:
        return {"passed": self.passed, "failed": self.failed}

    @classmethod
    def from_json(cls, d: dict) -> Counts:
        return cls(int(d["passed"]), int(d["failed"]))


@dataclass(frozen=True)
class WorstResidual:
    """The largest residual: its ``value``, the candidate ``id``, 1-based ``fingertip`` and ``position``.

    ``relative``: the value over the task's length scale (recorded for positions only).
    """

    value: float
    id: int
    fingertip: int
    position: int
    relative: float | None = None

    def to_json(self) -> dict:
        out: dict[str, Any] = {"value": self.value}
        if self.relative is not None:
            out["relative"] = self.relative
        out.update(id=self.id, fingertip=self.fingertip, position=self.position)
        return out

    @classmethod
    def from_json(cls, d: dict) -> WorstResidual:
        return cls(float(d["value"]), int(d["id"]), int(d["fingertip"]), int(d["position"]),
                   optional_float(d.get("relative")))


@dataclass(frozen=True)
class Worst:
    position: WorstResidual
    orientation: WorstResidual

    def to_json(self) -> dict:
        return {"position": self.position.to_json(), "orientation": self.orientation.to_json()}

    @classmethod
    def from_json(cls, d: dict) -> Worst:
        return cls(WorstResidual.from_json(d["position"]), WorstResidual.from_json(d["orientation"]))


@dataclass(frozen=True)
class Motion:
    """The smooth-motion check as run: frames per segment, the joint-step bound, candidates checked."""

    frames_per_segment: int
    max_joint_step_bound: float
    candidates_checked: int
    spline: str = MOTION_SPLINE

    def to_json(self) -> dict:
        return {"spline": self.spline, "frames_per_segment": self.frames_per_segment,
                "max_joint_step_bound": self.max_joint_step_bound, "candidates_checked": self.candidates_checked}

    @classmethod
    def from_json(cls, d: dict) -> Motion:
        return cls(int(d["frames_per_segment"]), float(d["max_joint_step_bound"]), int(d["candidates_checked"]),
                   str(d.get("spline", MOTION_SPLINE)))


@dataclass(frozen=True)
class CandidateMotion:
    """One candidate's smooth motion: largest joint step (rad), fingertip path lengths, task-frame errors."""

    max_joint_step: float
    continuous: bool
    path_length: list[float]
    task_frame_position_error: float
    task_frame_orientation_error: float
    passed: bool

    def to_json(self) -> dict:
        return {"max_joint_step": self.max_joint_step, "continuous": self.continuous,
                "path_length": list(self.path_length), "task_frame_position_error": self.task_frame_position_error,
                "task_frame_orientation_error": self.task_frame_orientation_error, "passed": self.passed}

    @classmethod
    def from_json(cls, d: dict) -> CandidateMotion:
        return cls(float(d["max_joint_step"]), bool(d["continuous"]), [float(x) for x in d["path_length"]],
                   float(d["task_frame_position_error"]), float(d["task_frame_orientation_error"]),
                   bool(d["passed"]))


@dataclass(frozen=True)
class FingertipDetail:
    """One fingertip's residuals at every task position (lists of ``M`` floats)."""

    fingertip: int
    name: str
    position_error: list[float]
    orientation_error: list[float]

    def to_json(self) -> dict:
        return {"fingertip": self.fingertip, "name": self.name, "position_error": list(self.position_error),
                "orientation_error": list(self.orientation_error)}

    @classmethod
    def from_json(cls, d: dict) -> FingertipDetail:
        return cls(int(d["fingertip"]), str(d["name"]), [float(x) for x in d["position_error"]],
                   [float(x) for x in d["orientation_error"]])


@dataclass(frozen=True)
class CandidateEntry:
    """One validated candidate. ``motion``: ``None`` where its smooth motion was not replayed;
    ``fingertips``: ``None`` where the report carries no per-fingertip detail (validation.npz has it)."""

    id: int
    rank: int
    status: int
    max_position_error: float
    max_orientation_error: float
    passed: bool
    motion: CandidateMotion | None = None
    fingertips: list[FingertipDetail] | None = None

    def to_json(self) -> dict:
        out: dict[str, Any] = {"id": self.id, "rank": self.rank, "status": self.status,
                               "max_position_error": self.max_position_error,
                               "max_orientation_error": self.max_orientation_error, "passed": self.passed}
        if self.motion is not None:
            out["motion"] = self.motion.to_json()
        if self.fingertips is not None:
            out["fingertips"] = [f.to_json() for f in self.fingertips]
        return out

    @classmethod
    def from_json(cls, d: dict) -> CandidateEntry:
        motion = d.get("motion")
        tips = d.get("fingertips")
        return cls(int(d["id"]), int(d["rank"]), int(d["status"]), float(d["max_position_error"]),
                   float(d["max_orientation_error"]), bool(d["passed"]),
                   None if motion is None else CandidateMotion.from_json(motion),
                   None if tips is None else [FingertipDetail.from_json(f) for f in tips])


class CandidateEntries(Sequence):
    """Every validated candidate's :class:`CandidateEntry`, made when asked for from arrays ``(n,)``
    (ids, ranks, statuses, largest errors, verdicts): a report of 65,536 candidates holds no
    65,536 objects. ``motion``: position -> the candidate's motion; ``detailed``: the positions
    whose entries carry their fingertips' residuals, from ``pos``, ``rot`` ``(n, b, M)`` and the
    fingertip ``names``. A sequence like a list of the entries (and equal to one)."""

    def __init__(self, ids, rank, status, max_position, max_orientation, passed, motion: dict,
                 detailed, pos, rot, names):
        import numpy as np

        self.ids, self.rank, self.status = np.asarray(ids), np.asarray(rank), np.asarray(status)
        self.max_position, self.max_orientation = np.asarray(max_position), np.asarray(max_orientation)
        self.passed = np.asarray(passed, dtype=bool)
        self.motion, self.detailed = motion, frozenset(int(n) for n in detailed)
        self.pos, self.rot, self.names = pos, rot, list(names)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def _entry(self, n: int) -> CandidateEntry:
        tips = None
        if n in self.detailed:
            tips = [FingertipDetail(i + 1, self.names[i], self.pos[n, i].tolist(), self.rot[n, i].tolist())
                    for i in range(len(self.names))]
        return CandidateEntry(int(self.ids[n]), int(self.rank[n]), int(self.status[n]), float(self.max_position[n]),
                              float(self.max_orientation[n]), bool(self.passed[n]), self.motion.get(n), tips)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self._entry(n) for n in range(*i.indices(len(self)))]
        n = int(i) + (len(self) if int(i) < 0 else 0)
        if not 0 <= n < len(self):
            raise IndexError(i)
        return self._entry(n)

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and len(other) == len(self) and list(self) == list(other)

    __hash__ = None  # type: ignore[assignment]

    def failing_after(self, start: int, limit: int) -> list[CandidateEntry]:
        import numpy as np

        return [self._entry(int(n)) for n in start + np.flatnonzero(~self.passed[start:])[:limit]]

    def by_id(self, candidate_id: int) -> CandidateEntry | None:
        import numpy as np

        at = np.flatnonzero(self.ids == int(candidate_id))
        return self._entry(int(at[0])) if at.size else None


def failing_after(entries: Sequence[CandidateEntry], start: int, limit: int) -> list[CandidateEntry]:
    """The first ``limit`` failing entries from position ``start`` on."""
    if isinstance(entries, CandidateEntries):
        return entries.failing_after(start, limit)
    return [e for e in entries[start:] if not e.passed][:limit]


def passed_flags(entries: Sequence[CandidateEntry]):
    """The entries' verdicts, ``(n,)`` bool."""
    import numpy as np

    if isinstance(entries, CandidateEntries):
        return entries.passed.copy()
    return np.array([e.passed for e in entries], dtype=bool)


@dataclass(frozen=True)
class ResidualFailure:
    """A fingertip outside the tolerance at a task position (1-based ``fingertip``, ``position``)."""

    id: int
    fingertip: int
    name: str
    position: int
    position_error: float
    orientation_error: float

    def to_json(self) -> dict:
        return {"id": self.id, "fingertip": self.fingertip, "name": self.name, "position": self.position,
                "position_error": self.position_error, "orientation_error": self.orientation_error}


@dataclass(frozen=True)
class MotionFailure:
    """A candidate whose residuals pass but whose smooth motion does not (``motion``: why, one line)."""

    id: int
    motion: str

    def to_json(self) -> dict:
        return {"id": self.id, "motion": self.motion}


Failure = ResidualFailure | MotionFailure


def _failure_from_json(d: dict) -> Failure:
    if "motion" in d:
        return MotionFailure(int(d["id"]), str(d["motion"]))
    return ResidualFailure(int(d["id"]), int(d["fingertip"]), str(d["name"]), int(d["position"]),
                           float(d["position_error"]), float(d["orientation_error"]))


@dataclass
class ValidationReport:
    """``validation.json``, typed.

    An empty selection gives a report with ``message`` set and no ``worst``, ``motion``,
    ``detail``, ``model_files`` or ``model_failures`` (``None``); ``run`` and ``files`` are
    set by :func:`validate.replay.replay_run` when it writes the report (``None`` before).
    ``failures`` lists at most the first :data:`validate.replay.FAILURE_LIST_LIMIT`;
    ``failures_total`` counts them all.
    """

    passed: bool
    tolerance: ToleranceInfo
    task: TaskInfo
    mujoco: str
    selection: Selection
    counts: Counts
    candidates: Sequence[CandidateEntry] = field(default_factory=list)
    failures: list[Failure] = field(default_factory=list)
    failures_total: int = 0
    worst: Worst | None = None
    motion: Motion | None = None
    detail: str | None = None
    model_files: ModelFiles | None = None
    model_failures: list[ModelFailure] | None = None
    message: str | None = None
    run: str | None = None
    files: ArrayFiles | None = None
    #: Set when ``candidates`` lists only some of the validated candidates (the best ones, then
    #: the first failing ones: what people read); every candidate's figures are in validation.npz.
    candidates_listed: str | None = None

    def listed(self, limit: int) -> ValidationReport:
        """The report as ``validation.json`` holds it: at most ``limit`` best candidates, then at
        most ``limit`` failing ones after them (itself when it has no more than ``limit``)."""
        if len(self.candidates) <= limit:
            return self
        failing = failing_after(self.candidates, limit, limit)
        note = (f"the first {limit} of {len(self.candidates)} candidates and the first {len(failing)} failing "
                f"ones after them; validation.npz has every candidate")
        return replace(self, candidates=list(self.candidates[:limit]) + failing, candidates_listed=note)

    def entry(self, candidate_id: int) -> CandidateEntry | None:
        """The entry of candidate ``candidate_id``, ``None`` if it was not validated."""
        if isinstance(self.candidates, CandidateEntries):
            return self.candidates.by_id(candidate_id)
        return next((e for e in self.candidates if e.id == int(candidate_id)), None)

    def to_json(self) -> dict:
        """``validation.json``'s content (key order as written since the report's first version)."""
        out: dict[str, Any] = {"passed": self.passed, "tolerance": self.tolerance.to_json(),
                               "task": self.task.to_json(), "mujoco": self.mujoco,
                               "selection": self.selection.to_json(), "counts": self.counts.to_json()}
        if self.message is not None:  # nothing validated: the short form
            out.update(candidates=[e.to_json() for e in self.candidates],
                       failures=[f.to_json() for f in self.failures], failures_total=self.failures_total,
                       message=self.message)
        else:
            if self.worst is not None:
                out["worst"] = self.worst.to_json()
            if self.motion is not None:
                out["motion"] = self.motion.to_json()
            if self.detail is not None:
                out["detail"] = self.detail
            out.update(failures_total=self.failures_total, failures=[f.to_json() for f in self.failures])
            if self.model_files is not None:
                out["model_files"] = self.model_files.to_json()
            if self.model_failures is not None:
                out["model_failures"] = [f.to_json() for f in self.model_failures]
            out["candidates"] = [e.to_json() for e in self.candidates]
            if self.candidates_listed is not None:
                out["candidates_listed"] = self.candidates_listed
        if self.run is not None:
            out["run"] = self.run
        if self.files is not None:
            out["files"] = self.files.to_json()
        return out

    @classmethod
    def from_json(cls, d: dict, source: str = "validation.json") -> ValidationReport:
        """The report from ``validation.json``'s content; a malformed one is an :class:`InputError`
        naming ``source`` and the field."""
        if not isinstance(d, dict):
            raise InputError(f"{source}: expected a JSON object, got {type(d).__name__}")
        key = None
        try:
            def get(k, parse, optional=False):
                nonlocal key
                key = k
                if optional and d.get(k) is None:
                    return None
                return parse(d[k])

            return cls(
                passed=get("passed", bool), tolerance=get("tolerance", ToleranceInfo.from_json),
                task=get("task", TaskInfo.from_json), mujoco=get("mujoco", str),
                selection=get("selection", Selection.from_json), counts=get("counts", Counts.from_json),
                candidates=get("candidates", lambda v: [CandidateEntry.from_json(e) for e in v]),
                failures=get("failures", lambda v: [_failure_from_json(f) for f in v]),
                failures_total=get("failures_total", int),
                worst=get("worst", Worst.from_json, True), motion=get("motion", Motion.from_json, True),
                detail=get("detail", str, True), model_files=get("model_files", ModelFiles.from_json, True),
                model_failures=get("model_failures", lambda v: [ModelFailure.from_json(f) for f in v], True),
                message=get("message", str, True), run=get("run", str, True),
                files=get("files", ArrayFiles.from_json, True),
                candidates_listed=get("candidates_listed", str, True))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            what = f"missing {exc}" if isinstance(exc, KeyError) else " ".join(str(exc).split())
            raise InputError(f"{source}: field {key!r}: not a validation report ({what})") from None
