"""What runs on a Dask worker: one task through synth -> simgen -> validate (:func:`run_job`).

Every line a worker returns is read back from the run directory's documented files
(``candidates.npz``, ``validation.json``), so the table holds what the pipeline wrote, and a
task's own failure is its error line, never the sweep's. Perturbed copies compare their
candidates with the unperturbed best design here (:func:`match_design`), so no candidate set
travels between workers.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from binary_hands.sweep.spec import Job, one_line, task_slug
from binary_hands.sweep.table import error_record
from hands_kernel.errors import InputError
from hands_kernel.fileio import read_json
from hands_kernel.staging import STAGING_MARKER, marker_is_dead, process_marker
from synth import lines
from synth.task import canonical_json, task_from_dict

__all__ = ["run_job", "run_job_error", "run_pipeline", "match_design"]


def run_pipeline(task_path: Path, run_dir: Path, options: dict) -> None:
    """Adapter to helper 3's pipeline: synth -> simgen -> validate for one task into ``run_dir``.

    Everything the sweep reports is then read back from the run directory's documented files
    (``candidates.npz``, ``validation.json``; CONVENTIONS.md), not from the pipeline's return value.
    """
    from binary_hands import pipeline  # imported on the worker

    kwargs = {k: options[k] for k in ("tol_pos", "tol_rot", "top", "rank_by", "limit") if options.get(k) is not None}
    # force: a task re-run after its worker died replaces the half-written run directory.
    # Per-task plots would be thousands of PNGs nobody opens: the sweep plots its table instead.
    pipeline.run_task(task_path, run_dir, force=True, quiet=True, progress=False, plots=False,
                      models_top=int(options.get("models_top", 1)), record=bool(options.get("record", False)),
                      **kwargs)



def _read_run(run_dir: Path):
    from hands_kernel.candidates import load_candidates

    cands = load_candidates(run_dir)
    from validate.report import ValidationReport

    vpath = run_dir / "validation.json"
    try:
        val = ValidationReport.from_json(read_json(vpath, "validation report"), str(vpath))
    except FileNotFoundError:
        raise InputError(f"{vpath}: the pipeline wrote no validation.json") from None
    return cands, val


def match_design(cands, base_axes: np.ndarray, length_scale: float) -> dict:
    """Stored candidate nearest to the unperturbed best design ``base_axes`` ``(J, 6)``.

    Axes are compared joint by joint with :func:`synth.lines.same_line_error` (distance in task
    units, angle in radians, orientation-insensitive). The design distance of candidate ``n`` is
    ``max_j max(d_nj / L, a_nj)`` with ``L`` the task's length scale (a dimensionless mix: one
    length scale of offset counts as one radian); the nearest design minimizes it. When the
    noise leaves the ordering alone, the nearest design is rank 0 (``rank_changed`` false).
    """
    d, a = lines.same_line_error(cands.axes, base_axes[None])  # (N, J)
    score = np.maximum(d / length_scale, a).max(axis=1)
    row = int(np.argmin(score))
    rank0 = int(np.argmin(cands.rank))
    return {
        "matched_id": int(cands.ids[row]),
        "matched_rank": int(cands.rank[row]),
        "rank_changed": bool(row != rank0),
        "axis_distance": float(d[row].max()),
        "axis_angle": float(a[row].max()),
        "joint_distance": [float(x) for x in d[row]],
        "joint_angle": [float(x) for x in a[row]],
        "rank0_axis_distance": float(d[rank0].max()),
        "rank0_axis_angle": float(a[rank0].max()),
    }


def run_job(job: Job, options: dict, out_dir: str | None, base: dict | None = None, runner=None) -> dict:
    """Run one task on a worker and return its table line (never raises for a task's own error).

    Line fields: ``name``, ``hash`` (task content hash), ``topology``, ``kind``, ``source``,
    ``base_hash``/``index``/``noise`` (perturbed copies), ``status`` ("ok" or "error"),
    ``verdict`` ("passed"/"failed"), ``candidates`` (stored), ``candidates_total`` (the
    enumeration), ``validated`` (candidates replayed), ``worst`` ``{"position", "orientation"}``
    (largest residuals over the validated candidates), ``validation_digest`` (SHA-256 of the
    canonical JSON of ``validation.json``'s candidate list: equal digests mean identical
    residuals), ``best`` (rank-0 candidate: ``id``, ``rank``, ``metrics``, ``max_position_error``,
    ``max_orientation_error``, ``passed``, ``axes`` ``(J, 6)``), ``match`` (perturbed copies, see
    :func:`match_design`), ``seconds``, ``error`` (one line or null), ``run_dir``, ``worker``.
    """
    if job.error is not None:
        return error_record(job, job.error)
    runner = runner or run_pipeline
    t0 = time.perf_counter()
    rec = {"name": job.name, "hash": job.hash, "topology": job.topology, "kind": job.kind,
           "source": job.source, "base_hash": job.base_hash, "index": job.index, "noise": job.noise,
           "status": "error", "verdict": None, "candidates": None, "candidates_total": None,
           "validated": None, "worst": None, "validation_digest": None, "best": None, "match": None,
           "seconds": None, "error": None, "run_dir": None, "worker": _worker_name()}
    tmp = _task_temp_dir()
    try:
        task_path = Path(tmp) / "task.json"
        task_path.write_text(json.dumps(job.task))
        if options.get("keep_runs", True) and out_dir is not None:
            rel = Path("tasks") / f"{task_slug(job.name)}-{job.hash[:12]}"
            run_dir = Path(out_dir) / rel
            rec["run_dir"] = str(rel)
        else:
            run_dir = Path(tmp) / "run"
        for _ in range(int(options.get("repeat", 1))):
            runner(task_path, run_dir, options)
        cands, val = _read_run(run_dir)
        vc = val.candidates
        rec["verdict"] = "passed" if val.passed else "failed"
        rec["candidates"] = int(cands.count)
        rec["candidates_total"] = int(cands.candidate_count)
        rec["validated"] = len(vc)
        # The digest of the entries as validation.json holds them (to_json: its one JSON form).
        rec["validation_digest"] = hashlib.sha256(canonical_json([c.to_json() for c in vc]).encode()).hexdigest()
        if vc:
            rec["worst"] = {"position": max(c.max_position_error for c in vc),
                            "orientation": max(c.max_orientation_error for c in vc)}
        if cands.count:
            row = int(np.argmin(cands.rank))
            cid = int(cands.ids[row])
            vbest = val.entry(cid)
            rec["best"] = {
                "id": cid, "rank": int(cands.rank[row]),
                "metrics": {k: (float(v[row]) if np.isfinite(v[row]) else None)  # NaN: not computed
                            for k, v in sorted(cands.metrics.items())},
                "max_position_error": None if vbest is None else vbest.max_position_error,
                "max_orientation_error": None if vbest is None else vbest.max_orientation_error,
                "passed": None if vbest is None else vbest.passed,
                "axes": cands.axes[row].tolist(),
            }
        if job.kind == "perturbed":
            if base is None or not base.get("best"):
                rec["match"] = {"error": "the unperturbed task has no best design to compare with"}
            elif cands.count:
                L = task_from_dict(job.task, job.source).length_scale
                rec["match"] = match_design(cands, np.asarray(base["best"]["axes"], float), L)
        rec["status"] = "ok"
    except Exception as exc:  # a task's own failure is its result, never the sweep's
        rec["error"] = one_line(exc)
        if not isinstance(exc, InputError):
            tb = traceback.extract_tb(exc.__traceback__)
            if tb:
                rec["error"] += f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})"
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _task_temp_dir() -> str:
    """A private temporary folder ``sweep-task-PID-*`` (removed by run_job's ``finally``, Ctrl-C included).

    A worker killed outright cannot remove its own: folders of processes that are gone (the
    marker names pid and start time) are removed here by the next task on the same machine.
    """
    base = Path(tempfile.gettempdir())
    with contextlib.suppress(OSError):
        for d in base.glob("sweep-task-*"):
            parts = d.name.split("-")
            if len(parts) >= 4 and parts[2].isdigit() and d.is_dir() and not d.is_symlink() \
                    and marker_is_dead(d / STAGING_MARKER):
                shutil.rmtree(d, ignore_errors=True)
    tmp = tempfile.mkdtemp(prefix=f"sweep-task-{os.getpid()}-")
    (Path(tmp) / STAGING_MARKER).write_text(json.dumps(process_marker()))
    return tmp


def _worker_name():
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return None



def run_job_error(job: Job, exc: BaseException) -> dict:
    """The table line of a job that never returned (its worker died too often, or it was cancelled)."""
    return error_record(job, one_line(exc))

