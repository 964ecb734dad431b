"""The run directory ``runs/NAME/``: its files, their names, and reading a run back.

Every stage reads and writes a run directory through :class:`RunDir` (file names, model paths
and their id width, candidate selection, the manifest of what the tool wrote) and reads the
task and candidates of a run with :meth:`RunDir.load`, which checks that the two belong
together. The task parser is passed in (``synth.task.load_task``): the kernel sits below every
stage and knows the task only through :class:`TaskLike`.

==========================  ==========  =========================================================
file                        written by  content
==========================  ==========  =========================================================
``task.json``               solve       the task as given (its bytes)
``candidates.npz/.json``    solve       every stored candidate; summary and ranking
``models/cand_<id>.xml``    models      one MJCF model per selected candidate (with fingerprint)
``models/sim_<id>.xml``     physics     the simulation-ready model; ``scene_<id>.xml`` includes it
``validation.json/.npz``    replay      per-candidate residuals and verdicts
``embodiment.json``         embody      the solids chosen per candidate, their certified clearance
``physics.json``            physics     self-collision, actuators, torques, tracking
``tolerance.json``          tolerance   manufacturing-tolerance Monte Carlo
``recording.mcap/.rrd``     replay      recordings for Foxglove and rerun
``.binary-hands-run.json``  every one   the manifest: what the tool wrote (``--force`` relies on it)
==========================  ==========  =========================================================

``<id>`` is the candidate id zero-padded to the width of the largest id of the enumeration
(:func:`id_width`), so the files of one run sort in id order.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from hands_kernel.candidates import Candidates, load_candidates
from hands_kernel.errors import InputError
from hands_kernel.fileio import MANIFEST, file_digest, read_json, read_manifest, record_outputs

__all__ = ["RunDir", "Run", "Selection", "TaskLike", "id_width", "TASK", "CANDIDATES", "SUMMARY", "MODELS",
           "VALIDATION", "VALIDATION_ARRAYS", "EMBODIMENT", "PHYSICS", "TOLERANCE", "MCAP", "RRD"]

TASK = "task.json"
CANDIDATES = "candidates.npz"
SUMMARY = "candidates.json"
MODELS = "models"
VALIDATION = "validation.json"
VALIDATION_ARRAYS = "validation.npz"
EMBODIMENT = "embodiment.json"
PHYSICS = "physics.json"
TOLERANCE = "tolerance.json"
MCAP = "recording.mcap"
RRD = "recording.rrd"


class _TopologyLike(Protocol):
    @property
    def notation(self) -> str: ...
    @property
    def joint_count(self) -> int: ...


class TaskLike(Protocol):
    """What the run directory needs to know of a task (``synth.task.Task`` is one)."""

    @property
    def topology(self) -> _TopologyLike: ...
    @property
    def position_count(self) -> int: ...
    @property
    def fingertip_count(self) -> int: ...
    @property
    def content_hash(self) -> str: ...
    @property
    def source(self) -> str: ...


T = TypeVar("T", bound=TaskLike)


def id_width(candidate_count: int) -> int:
    """Digits of the largest possible id, ``candidate_count - 1`` (at least 1)."""
    return max(1, len(str(max(int(candidate_count) - 1, 0))))


@dataclass(frozen=True)
class Selection:
    """Rows of a run's candidates (rank order) and how they were chosen: ``ids``, ``top`` or ``all``."""

    rows: np.ndarray
    mode: str


@dataclass(frozen=True)
class RunDir:
    """A run directory: the names of its files and the operations every stage shares."""

    path: Path

    @classmethod
    def open(cls, path: str | Path) -> RunDir:
        """An existing run directory; :class:`InputError` naming it when it is missing or not a directory."""
        p = Path(path)
        if not p.exists():
            raise InputError(f"{p}: run directory not found")
        if not p.is_dir():
            raise InputError(f"{p}: not a directory (expected a run directory holding {TASK} and {CANDIDATES})")
        return cls(p)

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def __str__(self) -> str:
        return str(self.path)

    def model_path(self, cid: int, candidate_count: int, kind: str = "cand", suffix: str = ".xml") -> Path:
        """``models/<kind>_<id><suffix>`` with the id zero-padded to :func:`id_width`."""
        return self.path / MODELS / f"{kind}_{int(cid):0{id_width(candidate_count)}d}{suffix}"

    def record(self, paths: Iterable[str | Path]) -> bool:
        """Add ``paths`` to the manifest (:func:`hands_kernel.fileio.record_outputs`)."""
        return record_outputs(self.path, list(paths))

    def check_file(self, rel: str, what: str = "file") -> Path:
        """``rel``, a file of this run, checked against the run before it is read; its path.

        The input rule (docs/CONVENTIONS.md, Section 10): a file of a run is a regular file (a
        symbolic link or a folder in its place is refused); where the run has a manifest, the
        manifest must list it and, where it holds its digest, the file's bytes must be the ones
        the tool wrote. Otherwise one :class:`InputError` line (a broken run, exit 2) naming the
        file. A directory without a manifest (assembled by hand) has nothing to check against,
        and in one the tool did not make (``made_by_tool`` false) an unlisted file is the user's.
        """
        path = self.path / rel
        if os.path.islink(path):
            raise InputError(f"{path}: is a symbolic link; a run's {what} is a file the tool wrote into it")
        if not path.exists():
            raise InputError(f"{path}: {what} not found")
        if not path.is_file():
            raise InputError(f"{path}: is not a regular file (a run's {what} is one)")
        m = read_manifest(self.path)
        if m is None:
            return path
        if rel not in m["files"]:
            if not m["made_by_tool"]:  # a folder of the user's: its own files are theirs to give
                return path
            raise InputError(f"{path}: was not written by binary-hands into {self.path} (not listed in its "
                             f"{MANIFEST}): not this run's {what}")
        want = m["digests"].get(rel)
        if want is not None and file_digest(path) != want:
            raise InputError(f"{path}: changed since binary-hands wrote it (its SHA-256 differs from the one in "
                             f"{MANIFEST}): not this run's {what}; rerun the command that writes it")
        return path

    def read_json(self, rel: str, what: str) -> Any:
        """The JSON file ``rel`` of this run, checked (:meth:`check_file`) and read strictly."""
        return read_json(self.check_file(rel, what), what)

    def load(self, parse_task: Callable[[Path], T]) -> Run[T]:
        """The task and candidates of the run, checked against each other.

        :class:`InputError` for a missing file, or a task and candidates that disagree on
        topology, joint count, position count, fingertip count or task hash.
        """
        task_path = self / TASK
        if not task_path.exists():
            raise InputError(f"{task_path}: task file not found (a run directory holds {TASK} and {CANDIDATES})")
        task = parse_task(task_path)
        cands = load_candidates(self / CANDIDATES)
        # Parsed first (a malformed file gets its own message), then checked against the run.
        self.check_file(TASK, "task file")
        self.check_file(CANDIDATES, "candidates file")
        src, topo = cands.source, task.topology
        if cands.topology and cands.topology != topo.notation:
            raise InputError(f"{src}: topology {cands.topology!r} does not match {task_path}'s {topo.notation!r}")
        J = cands.joint_count
        if J != topo.joint_count:
            raise InputError(f"{src}: candidates have {J} joints, topology {topo.notation} has {topo.joint_count}")
        M = cands.position_count
        if M != task.position_count:
            raise InputError(f"{src}: candidates have angles for {M} positions, {task_path} has {task.position_count}")
        b = cands.residual_position.shape[1]
        if b and b != task.fingertip_count:
            raise InputError(f"{src}: candidates have residuals for {b} fingertips, {task_path} has "
                             f"{task.fingertip_count}")
        if cands.task_hash and cands.task_hash != task.content_hash:
            raise InputError(
                f"{src}: task_hash {cands.task_hash[:12]}... does not match {task_path} "
                f"({task.content_hash[:12]}...): the candidates were synthesized for another task")
        return Run(self, task, cands)


@dataclass(frozen=True)
class Run(Generic[T]):
    """A loaded run: its directory, task and candidates (from :meth:`RunDir.load`)."""

    dir: RunDir
    task: T
    candidates: Candidates

    def select(self, ids: Iterable[int] | None = None, top: int | None = None, all: bool = False,
               default_top: int | None = None) -> Selection:
        """Candidates to work on: ``ids``, the first ``top`` in rank order, or ``all``.

        At most one may be given; with none, the first ``default_top`` (``None``: all). Unknown
        ids and an empty run are :class:`InputError` lines.
        """
        cands = self.candidates
        if sum(x is not None and x is not False for x in (ids, top, all or None)) > 1:
            raise InputError("give at most one of --ids, --top, --all")
        if cands.count == 0:
            raise InputError(f"{cands.source}: holds no candidates")
        if ids is not None:
            id_list = [int(i) for i in ids]
            if not id_list:
                raise InputError("--ids: no candidate id given")
            rows = [cands.index_of(i) for i in id_list]
            return Selection(np.array(list(dict.fromkeys(rows)), dtype=int), "ids")
        if all or (top is None and default_top is None):
            return Selection(np.arange(cands.count), "all")
        chosen = default_top if top is None else top
        assert chosen is not None  # the branch above returned when both are None
        k = int(chosen)
        if k < 1:
            raise InputError(f"--top {k}: must be at least 1")
        return Selection(np.arange(min(k, cands.count)), "top")

    def model_path(self, cid: int, kind: str = "cand", suffix: str = ".xml") -> Path:
        """The model file of candidate ``cid`` of this run (:meth:`RunDir.model_path`)."""
        return self.dir.model_path(cid, self.candidates.candidate_count, kind, suffix)
