"""Model files of a run directory: ``runs/NAME/models/cand_<id>.xml`` (``CONVENTIONS.md``).

``<id>`` is the candidate id (``Candidates.ids``: the index in the full enumeration),
zero-padded to the width of ``candidate_count - 1`` (at least 1 digit), so that the files of
one run sort in id order: ``cand_07.xml`` when the enumeration has 10 to 100 candidates.

Every selected candidate is checked and its XML generated and compiled in memory before the
first file is written; each file is then written atomically (:mod:`synth.fileio`). A bad
candidate therefore leaves no model file at all, and an interrupted write leaves no partial one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from synth.candidates import Candidates, load_candidates
from synth.errors import InputError
from synth.fileio import write_text
from synth.task import Task, load_task
from synth.topology import parse

from .geometry import layout
from .model import _spec_from_layout, compile_spec, model_xml

__all__ = ["write_models", "select_rows", "model_path", "load_run", "id_width", "DEFAULT_TOP"]

#: Selection when neither ids, top nor all is given: the best-ranked candidate.
DEFAULT_TOP = 1


def load_run(run_dir) -> tuple[Task, Candidates]:
    """``(task, candidates)`` of a run directory, checked against each other.

    :class:`InputError` for a missing or unreadable directory or file, or a topology / task /
    joint-count mismatch between ``task.json`` and ``candidates.npz``.
    """
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"{run_dir}: run directory not found")
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: not a directory")
    task_path = run_dir / "task.json"
    if not task_path.exists():
        raise InputError(f"{task_path}: task file not found (a run directory holds task.json and candidates.npz)")
    task = load_task(task_path)
    cands = load_candidates(run_dir)
    topo = task.topology
    try:
        stored = parse(cands.topology).notation if cands.topology else topo.notation
    except InputError as exc:
        raise InputError(f"{cands.source}: field 'topology': {exc}") from None
    if stored != topo.notation:
        raise InputError(
            f"{cands.source}: topology {cands.topology!r} does not match {task_path}'s {topo.notation!r}"
        )
    if cands.axes.shape[1] != topo.joint_count:
        raise InputError(
            f"{cands.source}: 'axes' has {cands.axes.shape[1]} joints per candidate, "
            f"topology {topo.notation} has {topo.joint_count}"
        )
    if cands.angles.shape[1] != task.position_count:
        raise InputError(
            f"{cands.source}: 'angles' has {cands.angles.shape[1]} positions, {task_path} has {task.position_count}"
        )
    if cands.task_hash and cands.task_hash != task.content_hash:
        raise InputError(
            f"{cands.source}: task_hash {cands.task_hash[:12]}... does not match {task_path} "
            f"({task.content_hash[:12]}...): the candidates were solved for another task"
        )
    return task, cands


def select_rows(cands: Candidates, ids=None, top: int | None = None, all: bool = False) -> np.ndarray:
    """Rows of ``cands`` to write: candidate ``ids``, the first ``top`` rows (rank order), or all.

    At most one of the three may be given; none means ``top = DEFAULT_TOP``.
    """
    given = sum(x is not None and x is not False for x in (ids, top, all or None))
    if given > 1:
        raise InputError("give at most one of --ids, --top, --all")
    if cands.count == 0:
        raise InputError(f"{cands.source}: holds no candidates")
    if all:
        return np.arange(cands.count)
    if ids is not None:
        ids = [int(i) for i in ids]
        if not ids:
            raise InputError("--ids: no candidate id given")
        rows = [cands.index_of(i) for i in ids]
        return np.array(list(dict.fromkeys(rows)), dtype=int)
    top = DEFAULT_TOP if top is None else int(top)
    if top < 1:
        raise InputError(f"--top {top}: must be at least 1")
    return np.arange(min(top, cands.count))


def id_width(candidate_count: int) -> int:
    """Digits of the largest possible id, ``candidate_count - 1`` (at least 1)."""
    return max(1, len(str(max(int(candidate_count) - 1, 0))))


def model_path(run_dir, cid: int, candidate_count: int) -> Path:
    return Path(run_dir) / "models" / f"cand_{int(cid):0{id_width(candidate_count)}d}.xml"


def write_models(run_dir, ids=None, top: int | None = None, all: bool = False, collision: bool = False) -> list[Path]:
    """Write the selected candidates' models into ``run_dir/models``; returns the paths written.

    Selection as :func:`select_rows`. Each model carries the task's poses as target sites and
    the task's length scale for its geometry. Everything is generated and compiled first
    (a model MuJoCo rejects or warns about raises :class:`~simgen.model.ModelError`), then
    written atomically, so an error leaves no model file behind.
    """
    task, cands = load_run(run_dir)
    rows = select_rows(cands, ids, top, all)
    topo = task.topology
    if cands.candidate_count < int(cands.ids.max(initial=0)) + 1:
        raise InputError(f"{cands.source}: candidate_count {cands.candidate_count} is smaller than "
                         f"the largest id {int(cands.ids.max())}")
    texts = []
    for r in rows:
        cid = int(cands.ids[r])
        try:
            lay = layout(topo, cands.axes[r], task.reference_poses, task.poses, scale=task.length_scale)
        except InputError as exc:
            raise InputError(f"{cands.source}: candidate id {cid}: {exc}") from None
        path = model_path(run_dir, cid, cands.candidate_count)
        spec = _spec_from_layout(lay, collision, path.stem)
        compile_spec(spec)
        comment = (f"simgen model of candidate {cid} (rank {int(cands.rank[r])}) of {task.source}, "
                   f"topology {topo.notation}; qpos = 0 is task position 1, every body frame is the world frame there")
        texts.append((path, model_xml(spec, comment=comment)))
    for path, text in texts:
        try:
            write_text(path, text)
        except OSError as exc:  # read-only run directory, full disk: a message, not a traceback
            raise InputError(f"{path}: cannot write the model file ({exc.strerror or exc})") from None
    return [p for p, _ in texts]
