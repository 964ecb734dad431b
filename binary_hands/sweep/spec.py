"""The sweep spec: what a sweep runs, checked and resolved into :class:`Job` s before anything runs.

Sweep spec (JSON; unknown keys and wrong types are one-line errors naming the file and field)::

    {
      "description": "optional text",
      "tasks": ["tasks/*.json", "more/one.json", {"path": "hand.json", "perturb": {...}}],
      "families": [{"topology": "2-(1,1)", "count": 4, "seed": 7, "positions": 3,
                    "perturb": {...}}],
      "perturb": {"count": 5, "sigma_position": 1e-3, "sigma_rotation": 1e-3, "seed": 0},
      "options": {"tol_pos": 1e-6, "tol_rot": 1e-6, "top": 20, "rank_by": "size",
                  "keep_runs": true}
    }

- ``tasks``: task files, directories (their ``*.json``) or glob patterns, relative to the spec
  file; a pattern that matches nothing is an error. An entry may be an object ``{"path": P,
  "perturb": {...} | null}`` to give it its own perturbation.
  A matched file that is not a valid task (not JSON, an invalid pose, an unknown key) does not
  stop the sweep: it becomes its own error line in ``sweep.jsonl`` (``source`` the file,
  ``error`` the one-line message), counted as an error, and the exit status is 1.
- At most :data:`MAX_TASKS` (100,000) tasks per sweep, perturbed copies included; a larger spec
  is a one-line error before any family is generated.
- ``families``: ``count`` generated ground-truth tasks per entry
  (:func:`synth.groundtruth.ground_truth_task`, the generator of the built-in examples); task
  ``i`` uses seed ``SeedSequence([seed, i]).generate_state(1)[0]`` (deterministic, distinct
  streams). ``positions`` (default 3) is the number of task positions.
- ``perturb`` (top level: for every task and family without its own): ``count`` noisy copies
  of each task. Every pose ``(t, q)`` of every fingertip and position becomes
  ``(t + dt, exp(w) q)`` with ``dt ~ N(0, sigma_position^2 I)`` (task units) and a rotation
  vector ``w ~ N(0, sigma_rotation^2 I)`` (radians, applied in the fixed frame about the
  fingertip point), so every copy is again an exact rigid displacement. Copy ``k`` of a task
  draws from ``SeedSequence([seed, k, int(base_key[:15], 16)])``, ``base_key`` the base task's
  identity (:func:`job_key`: canonical inputs, never computed floats).
- ``options``: ``tol_pos``/``tol_rot`` (validation tolerances; null: the validator's defaults),
  ``top`` (store and validate the top K candidates only; null: all), ``rank_by`` (ranking
  metric), ``limit`` (enumerate at most N candidates), ``models_top`` (MJCF models written per
  task, default 1), ``record`` (write recordings, default false), all passed to
  :func:`validate.pipeline.run_task` as ``validate run`` passes its options;
  ``keep_runs`` (default true) keeps every task's run directory under ``OUT/tasks/`` (which
  on a real cluster must be a filesystem the workers share; with false, workers use a
  private temporary directory and nothing but the table needs sharing); ``repeat`` (default
  1) runs each task's pipeline that many times (timing studies, the benchmark).
"""

from __future__ import annotations

import glob as globmod
import hashlib
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hands_kernel.errors import InputError, short_repr
from hands_kernel.fileio import read_json
from synth import dq
from synth.task import canonical_json, load_task, task_dict, task_from_dict

__all__ = ["SweepSpec", "Job", "load_spec", "spec_from_dict", "job_key", "family_seed", "task_slug", "one_line",
           "MAX_TASKS", "DEFAULT_OPTIONS"]

#: Most tasks one sweep may hold (files, family members and perturbed copies together). Every
#: task is a full synth -> simgen -> validate run (0.1 s to seconds each: 100,000 tasks are
#: already hours to days of worker time) and the client holds every task's JSON and table line
#: in memory while it resolves and runs the spec; a larger study is several sweeps.
MAX_TASKS = 100_000
#: Family members generated before the resolution shows a progress bar (on a terminal).
_RESOLVE_PROGRESS_MIN = 1000

DEFAULT_OPTIONS = {"tol_pos": None, "tol_rot": None, "top": None, "rank_by": None, "limit": None,
                   "models_top": 1, "record": False, "keep_runs": True, "repeat": 1}

_SPEC_KEYS = {"description", "tasks", "families", "perturb", "options"}
_FAMILY_KEYS = {"topology", "count", "seed", "positions", "perturb"}
_TASK_ENTRY_KEYS = {"path", "perturb"}
_PERTURB_KEYS = {"count", "sigma_position", "sigma_rotation", "seed"}


@dataclass(frozen=True)
class Job:
    """One task of a sweep. ``task``: the task JSON; ``kind``: "file", "family" or "perturbed".

    ``hash`` is the job's identity, made from canonical inputs only (:func:`job_key`): a task
    file's content, a family's topology, seed, index and positions, a perturbed copy's base,
    seed, index and sigmas; never from computed floats, so a sweep resumes on another machine and
    draws the same perturbations there. For a perturbed copy, ``base_hash`` is the unperturbed
    task's identity, ``index`` the copy number and ``noise`` ``{"sigma_position", "sigma_rotation"}``.
    """

    name: str
    hash: str
    topology: str
    task: dict = field(repr=False)
    kind: str
    source: str
    base_hash: str | None = None
    index: int | None = None
    noise: dict | None = None
    #: A task file matched by the spec that is not a valid task: its one-line message. The job
    #: is never run; it becomes its error line in the table.
    error: str | None = None


@dataclass(frozen=True)
class SweepSpec:
    path: str
    raw: dict = field(repr=False)
    jobs: tuple[Job, ...]
    options: dict
    duplicates: tuple[str, ...]
    spec_hash: str


def _where(path, field_name: str) -> str:
    return f"{path}: field '{field_name}'"


def _check_keys(obj, allowed, path, where):
    if not isinstance(obj, dict):
        raise InputError(f"{_where(path, where)}: expected an object, got {short_repr(obj)}")
    unknown = sorted(set(obj) - set(allowed))
    if unknown:
        raise InputError(f"{_where(path, where)}: unknown key(s) {unknown} (allowed: {sorted(allowed)})")




def _int(v, path, where, lo=None):
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{_where(path, where)}: expected an integer, got {short_repr(v)}")
    if lo is not None and v < lo:
        raise InputError(f"{_where(path, where)}: must be >= {lo}, got {v}")
    return v


def _num(v, path, where, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{_where(path, where)}: expected a finite number, got {short_repr(v)}")
    try:
        finite = math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        finite = False
    if not finite:
        raise InputError(f"{_where(path, where)}: expected a finite number, got {short_repr(v)}")
    if positive and v <= 0:
        raise InputError(f"{_where(path, where)}: must be > 0, got {v}")
    if nonneg and v < 0:
        raise InputError(f"{_where(path, where)}: must be >= 0, got {v}")
    return float(v)


def _perturb(v, path, where):
    if v is None:
        return None
    _check_keys(v, _PERTURB_KEYS, path, where)
    for k in ("count", "sigma_position", "sigma_rotation"):
        if k not in v:
            raise InputError(f"{_where(path, where)}: missing key '{k}'")
    p = {
        "count": _int(v["count"], path, f"{where}.count", lo=1),
        "sigma_position": _num(v["sigma_position"], path, f"{where}.sigma_position", nonneg=True),
        "sigma_rotation": _num(v["sigma_rotation"], path, f"{where}.sigma_rotation", nonneg=True),
        "seed": _int(v.get("seed", 0), path, f"{where}.seed", lo=0),
    }
    if p["sigma_position"] == 0 and p["sigma_rotation"] == 0:
        raise InputError(f"{_where(path, where)}: sigma_position and sigma_rotation are both 0 (no noise)")
    return p


def _options(v, path):
    if v is None:
        v = {}
    _check_keys(v, DEFAULT_OPTIONS, path, "options")
    out = dict(DEFAULT_OPTIONS)
    for k in ("tol_pos", "tol_rot"):
        if v.get(k) is not None:
            out[k] = _num(v[k], path, f"options.{k}", positive=True)
    if v.get("top") is not None:
        out["top"] = _int(v["top"], path, "options.top", lo=1)
    if v.get("limit") is not None:
        out["limit"] = _int(v["limit"], path, "options.limit", lo=1)
    if v.get("models_top") is not None:
        out["models_top"] = _int(v["models_top"], path, "options.models_top", lo=0)
    if "record" in v:
        if not isinstance(v["record"], bool):
            raise InputError(f"{_where(path, 'options.record')}: expected true or false, got {short_repr(v['record'])}")
        out["record"] = v["record"]
    if v.get("rank_by") is not None:
        if not isinstance(v["rank_by"], str) or not v["rank_by"]:
            raise InputError(f"{_where(path, 'options.rank_by')}: expected a metric name, "
                             f"got {short_repr(v['rank_by'])}")
        out["rank_by"] = v["rank_by"]
    if "keep_runs" in v:
        if not isinstance(v["keep_runs"], bool):
            raise InputError(f"{_where(path, 'options.keep_runs')}: expected true or false, "
                             f"got {short_repr(v['keep_runs'])}")
        out["keep_runs"] = v["keep_runs"]
    if "repeat" in v:
        out["repeat"] = _int(v["repeat"], path, "options.repeat", lo=1)
    return out


def job_key(kind: str, **inputs) -> str:
    """A job's identity: SHA-256 of the canonical JSON of its kind and canonical inputs (strings,
    integers, the user's own numbers as written; never a computed float)."""
    return hashlib.sha256(canonical_json({"kind": kind, **inputs}).encode()).hexdigest()


def family_seed(seed: int, index: int) -> int:
    """Seed of task ``index`` of a family with seed ``seed`` (independent streams per task)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _perturbed_jobs(base: Job, p: dict) -> list[Job]:
    task = task_from_dict(base.task, base.source)
    out = []
    for k in range(p["count"]):
        # The stream and the identity come from the base's identity and the spec's own numbers.
        rng = np.random.default_rng(np.random.SeedSequence([p["seed"], k, int(base.hash[:15], 16)]))
        poses = dq.perturb_poses(task.poses, rng, p["sigma_position"], p["sigma_rotation"])
        d = task_dict(task.topology, poses, list(task.names), task.fixed_axes)
        h = job_key("perturbed", base=base.hash, seed=p["seed"], index=k, sigma_position=p["sigma_position"],
                    sigma_rotation=p["sigma_rotation"])
        out.append(Job(
            name=f"{base.name}~{k}", hash=h, topology=base.topology, task=d, kind="perturbed",
            source=base.source, base_hash=base.hash, index=k,
            noise={"sigma_position": p["sigma_position"], "sigma_rotation": p["sigma_rotation"]},
        ))
    return out


def _resolve_entry(entry: str, base_dir: Path, path, where) -> list[Path]:
    p = Path(entry)
    full = p if p.is_absolute() else base_dir / p
    if full.is_dir():
        files = sorted(full.glob("*.json"))
        if not files:
            raise InputError(f"{_where(path, where)}: directory {entry!r} holds no *.json task file")
        return files
    if globmod.has_magic(entry):
        files = sorted(Path(f) for f in globmod.glob(str(full), recursive=True) if Path(f).is_file())
        if not files:
            raise InputError(f"{_where(path, where)}: pattern {entry!r} matches no file")
        return files
    if not full.exists():
        raise InputError(f"{_where(path, where)}: task file {entry!r} not found")
    return [full]


def task_slug(name: str) -> str:
    """``name`` as a safe file-name part (the run directory and the Dask key of a task)."""
    keep = "".join(c if (c.isalnum() or c in "-_.") else "_" for c in name)
    return keep.strip("._")[:60] or "task"


def one_line(exc: BaseException) -> str:
    """An exception as the one line a table row (or an ``InputError`` wrapping it) carries."""
    msg = " ".join(str(exc).split())
    return f"{exc.__class__.__name__}: {msg}" if msg else exc.__class__.__name__


def _broken_task_job(f: Path, exc: InputError) -> Job:
    """The job of a matched file that is not a valid task (keyed by its path and bytes)."""
    try:
        data = f.read_bytes()
    except OSError:
        data = b""
    h = hashlib.sha256(b"invalid task file\0" + str(f).encode() + b"\0" + data).hexdigest()
    return Job(name=f.stem, hash=h, topology="(invalid task)", task={}, kind="file", source=str(f),
               error=one_line(exc))


def _task_budget(path, where, planned: int, more: int) -> None:
    if planned + more > MAX_TASKS:
        raise InputError(f"{_where(path, where)}: the sweep would hold {planned + more} tasks, more than "
                         f"{MAX_TASKS} (split the study into several sweeps)")


def spec_from_dict(raw, path="<spec>", progress: bool | None = None) -> SweepSpec:
    """Validate a parsed spec and resolve it into jobs (task files read, families generated).

    A matched task file that is not a valid task becomes a job with :attr:`Job.error` set (its
    error line in the table), so one bad file does not stop the sweep. More than
    :data:`MAX_TASKS` tasks is an :class:`InputError`, raised before any family is generated.
    ``progress``: a bar over the generated family members (None: on a terminal only).
    """
    _check_keys(raw, _SPEC_KEYS, path, "(top level)")
    if "description" in raw and not isinstance(raw["description"], str):
        raise InputError(f"{_where(path, 'description')}: expected a string")
    base_dir = Path(path).parent if path != "<spec>" else Path.cwd()
    top_perturb = _perturb(raw.get("perturb"), path, "perturb")
    options = _options(raw.get("options"), path)
    tasks = raw.get("tasks", [])
    families = raw.get("families", [])
    if not isinstance(tasks, list):
        raise InputError(f"{_where(path, 'tasks')}: expected a list of paths or patterns, got {short_repr(tasks)}")
    if not isinstance(families, list):
        raise InputError(f"{_where(path, 'families')}: expected a list of objects, got {short_repr(families)}")
    if not tasks and not families:
        raise InputError(f"{path}: the spec names no task (give 'tasks' and/or 'families')")
    bases: list[tuple[Job, dict | None]] = []
    for i, entry in enumerate(tasks):
        where = f"tasks[{i}]"
        perturb = top_perturb
        if isinstance(entry, dict):
            _check_keys(entry, _TASK_ENTRY_KEYS, path, where)
            if "path" not in entry:
                raise InputError(f"{_where(path, where)}: missing key 'path'")
            if "perturb" in entry:
                perturb = _perturb(entry["perturb"], path, f"{where}.perturb")
            entry = entry["path"]
        if not isinstance(entry, str) or not entry:
            raise InputError(f"{_where(path, where)}: expected a path or pattern, got {short_repr(entry)}")
        for f in _resolve_entry(entry, base_dir, path, where):
            try:
                t = load_task(f)
            except InputError as exc:
                bases.append((_broken_task_job(f, exc), None))
                continue
            raw_name = t.raw.get("name")
            name = raw_name if isinstance(raw_name, str) else f.stem
            bases.append((Job(name=name, hash=t.content_hash, topology=t.topology.notation, task=t.raw,
                              kind="file", source=str(f)), perturb))
    from synth.groundtruth import ground_truth_task

    def copies(perturb) -> int:
        return 1 + (perturb["count"] if perturb else 0)

    planned = sum(copies(p) for j, p in bases if j.error is None) + sum(1 for j, _ in bases if j.error)
    _task_budget(path, "tasks", 0, planned)
    checked = []
    for i, fam in enumerate(families):
        where = f"families[{i}]"
        _check_keys(fam, _FAMILY_KEYS, path, where)
        for k in ("topology", "count", "seed"):
            if k not in fam:
                raise InputError(f"{_where(path, where)}: missing key '{k}'")
        if not isinstance(fam["topology"], str):
            raise InputError(f"{_where(path, where + '.topology')}: expected a notation string, "
                             f"got {short_repr(fam['topology'])}")
        count = _int(fam["count"], path, f"{where}.count", lo=1)
        seed = _int(fam["seed"], path, f"{where}.seed", lo=0)
        positions = _int(fam.get("positions", 3), path, f"{where}.positions", lo=2)
        perturb = _perturb(fam["perturb"], path, f"{where}.perturb") if "perturb" in fam else top_perturb
        _task_budget(path, f"{where}.count", planned, count * copies(perturb))
        planned += count * copies(perturb)
        checked.append((i, fam, count, seed, positions, perturb))
    from tqdm.auto import tqdm

    members = sum(c[2] for c in checked)
    bar = tqdm(total=members, desc="generating tasks", unit="task", file=sys.stderr, leave=False,
               disable=(not progress) if progress is not None else (None if members >= _RESOLVE_PROGRESS_MIN else True))
    for i, fam, count, seed, positions, perturb in checked:
        where = f"families[{i}]"
        for j in range(count):
            bar.update(1)
            try:
                d, _, _ = ground_truth_task(fam["topology"], seed=family_seed(seed, j), positions=positions)
            except InputError as exc:
                raise InputError(f"{_where(path, where + '.topology')}: {exc}") from None
            t = task_from_dict(d, f"{path} {where}")
            key = job_key("family", topology=t.topology.notation, seed=seed, index=j, positions=positions)
            bases.append((Job(name=f"{t.topology.notation}@{seed}.{j}", hash=key,
                              topology=t.topology.notation, task=d, kind="family",
                              source=f"{where} seed {seed} index {j}"), perturb))
    bar.close()
    jobs: list[Job] = []
    seen: dict[str, str] = {}
    duplicates: list[str] = []
    for base, perturb in bases:
        for job in [base] + (_perturbed_jobs(base, perturb) if perturb and base.error is None else []):
            if job.hash in seen:
                # The same inputs give the same results: computed once (two files of one content,
                # a family or a perturbation listed twice).
                duplicates.append(f"{job.name} = {seen[job.hash]}")
                continue
            seen[job.hash] = job.name
            jobs.append(job)
    h = hashlib.sha256()
    h.update(canonical_json(raw).encode())
    for job in jobs:
        h.update(job.hash.encode())
    return SweepSpec(path=str(path), raw=raw, jobs=tuple(jobs), options=options,
                     duplicates=tuple(duplicates), spec_hash=h.hexdigest())


def load_spec(path, progress: bool | None = None) -> SweepSpec:
    return spec_from_dict(read_json(path, "sweep spec"), str(path), progress=progress)

