"""Headless MuJoCo replay of a run's candidates: fingertip residuals, the verdict, its files.

:func:`validate_candidates` replays the selected candidates at their task positions on the
batch model of :class:`validate.replayer.Replayer` (MuJoCo is the oracle: it shares no code
with synth's forward kinematics), replays the smooth motion (:mod:`synth.motion`) of the
best ones, checks the shipped model files (:mod:`validate.shipped`) and returns the typed
report (:class:`validate.report.ValidationReport`). :func:`replay_run` does that for a run
directory and writes ``validation.npz``, ``validation.json`` and the recordings. Tolerances:
:mod:`validate.tolerance`.

Indices in reports and messages are 1-based for fingertips and task positions (as in
``CONVENTIONS.md``); candidate ids are synth's (0-based enumeration index).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from hands_kernel.candidates import Candidates
from hands_kernel.errors import DesignFailure
from hands_kernel.forked import in_parts, shared_empty
from hands_kernel.limits import check
from hands_kernel.outputs import Outputs, outputs_of
from hands_kernel.rundir import Run, RunDir, id_width
from hands_kernel.zipwrite import write_npz_deflated
from synth import dq
from synth.motion import (
    DEFAULT_FRAMES,
    check_frames,
    check_trace_budget,
    motion_step_bound,
)
from synth.task import Task, load_task
from validate.replayer import Replayer
from validate.report import (
    CandidateEntries,
    CandidateMotion,
    Counts,
    Failure,
    Motion,
    MotionFailure,
    ResidualFailure,
    Selection,
    TaskInfo,
    ValidationReport,
    Worst,
    WorstResidual,
    passed_flags,
)
from validate.report_files import ArrayFiles, ModelFiles
from validate.shipped import check_shipped, model_xml
from validate.tolerance import Tolerance, default_tolerance, fit_tolerance, positive_option

__all__ = ["DETAIL_LIMIT", "FAILURE_LIST_LIMIT", "ValidationResult", "replay_run", "validate_candidates"]

#: Candidates with per-fingertip, per-position detail in validation.json (failures always have it).
DETAIL_LIMIT = 256
#: Failures listed one by one in validation.json and on the terminal.
FAILURE_LIST_LIMIT = 100
ARRAYS_LAYOUT = ("ids (N,), position_error and orientation_error (N, b, M) float32, passed (N,); rows in the "
                 "selection's rank order")
#: Candidate entries validation.json lists (the best ones; then the first failing ones): what
#: people read. validation.npz holds every candidate's figures.
JSON_CANDIDATES = DETAIL_LIMIT


@dataclass
class ValidationResult:
    """A validation: the typed ``report`` (validation.json), the kept traces, the residual arrays
    ``(N, b, M)`` (``None`` when nothing was validated) and the recordings written (paths)."""

    report: ValidationReport
    traces: list = field(default_factory=list)
    position_error: np.ndarray | None = None
    orientation_error: np.ndarray | None = None
    recordings: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return bool(self.report.passed)


def validate_candidates(task: Task, cands: Candidates, rows: np.ndarray, tol: Tolerance, *,
                        frames: int = DEFAULT_FRAMES, motion_top: int = 16,
                        trace_rows: Sequence[int] | np.ndarray = (),
                        run_dir: str | Path | None = None, progress: bool | None = None,
                        selection: str = "all") -> ValidationResult:
    """Residuals of candidates ``rows`` (rows of ``cands``), the motion check, and the report.

    ``run_dir``: where simgen's models are looked up (checked, and the traces' MJCF).
    ``trace_rows``: rows whose full :class:`Trace` is kept (recordings). The motion is replayed
    for the first ``motion_top`` selected rows and every traced row.
    """
    import mujoco

    rows = np.asarray(rows, dtype=int)
    topo = task.topology
    b, M = task.fingertip_count, task.position_count
    head = {
        "tolerance": tol.info(),
        "task": TaskInfo(topo.notation, task.content_hash, b, M, topo.joint_count, task.length_scale,
                         list(task.names), task.projection_error),
        "mujoco": mujoco.__version__,
        "selection": Selection(selection, int(rows.size), int(cands.count), int(cands.candidate_count)),
    }
    if rows.size == 0:
        return ValidationResult(ValidationReport(passed=False, counts=Counts(0, 0), message="no candidates to validate",
                                                 **head))
    # Block by block: a compact candidates file materialises only the block being replayed.
    block = 4096
    first = max(motion_top, 1)
    head_axes, head_angles = cands.axes_of(rows[:first])
    rep = Replayer(task, head_axes[0])

    # Written by every part in place: memory shared with the forked parts.
    pos, rot = (shared_empty((rows.size, task.fingertip_count, task.position_count)) for _ in range(2))

    def part(a: int, b: int) -> None:
        pos[a:b], rot[a:b] = rep.block_errors(
            (cands.axes_of(rows[s:min(s + block, b)]) for s in range(a, b, block)), b - a,
            progress=progress if a == 0 else False)

    # The rows are shared among this machine's CPUs (forked processes, at block boundaries: the
    # same residuals as in one piece); the bar, if any, follows this process's share.
    in_parts(part, int(rows.size), align=block, min_rows=2 * block)
    # asarray: numpy's stubs type an array comparison as array-or-scalar
    ok = np.asarray((pos <= tol.position) & (rot <= tol.orientation), dtype=bool)
    cand_ok = np.asarray(ok.reshape(rows.size, -1).all(axis=1))

    # What ships: every selected candidate's models/cand_<id>.xml, if simgen wrote one, must be
    # this design (fingerprint) and must itself reach the task poses (its own replay). Kept in
    # the report's model_files list, not in the candidate entries: those are the design's
    # residuals (sweeps compare their digest across runs that wrote different numbers of model
    # files); a failing file still fails its candidate.
    shipped = check_shipped(run_dir, task, cands, rows, tol) if run_dir is not None else None
    if shipped is not None:
        for n, r in enumerate(rows.tolist()):
            if r in shipped.files:
                cand_ok[n] &= shipped.files[r].passed

    motion_rows = list(dict.fromkeys([*rows[:max(motion_top, 0)].tolist(), *[int(r) for r in trace_rows]]))
    at = {r: n for n, r in reversed(list(enumerate(rows[:first].tolist())))}

    def design(r: int) -> tuple[np.ndarray, np.ndarray]:
        if r in at:
            return head_axes[at[r]], head_angles[at[r]]
        a, g = cands.axes_of([r])
        return a[0], g[0]

    bound = motion_step_bound(frames)
    motion, traces = {}, []
    for r in motion_rows:
        cid = int(cands.ids[r])
        ax_r, ang_r = design(r)
        xml = ""
        if r in trace_rows:
            # The recording attaches the very file that was checked (its bytes as read above).
            xml = (shipped.texts.get(r) if shipped is not None else None) or \
                model_xml(None, cid, cands.candidate_count, topo, ax_r, task)
        tr = rep.trace(cid, ax_r, ang_r, frames, tol, xml)
        step = float(np.abs(np.diff(tr.qpos, axis=0)).max(initial=0.0))
        tip_pos, _ = dq.to_position_quaternion(tr.fingertip_poses)
        path = np.linalg.norm(np.diff(tip_pos, axis=0), axis=-1).sum(axis=0)
        continuous = step <= bound
        motion[r] = CandidateMotion(
            max_joint_step=step, continuous=continuous, path_length=[float(x) for x in path],
            task_frame_position_error=float(tr.position_error.max(initial=0.0)),
            task_frame_orientation_error=float(tr.orientation_error.max(initial=0.0)),
            passed=bool(continuous and tr.passed))
        if r in trace_rows:
            tr.passed = bool(cand_ok[np.flatnonzero(rows == r)[0]] and motion[r].passed)
            traces.append(tr)

    # The entries are made from these arrays when read (no object per candidate); the loop below
    # visits only the candidates that fail, in rank order.
    motion_at = {n: motion[r] for n, r in enumerate(rows.tolist()) if r in motion}
    motion_ok = np.ones(rows.size, bool)
    for n, mot in motion_at.items():
        motion_ok[n] = mot.passed
    passed = cand_ok & motion_ok
    failing = np.flatnonzero(~passed)
    # Detail for the best candidates and the first failing ones after them; validation.npz has it all.
    detailed = [*range(min(DETAIL_LIMIT, rows.size)), *failing[failing >= DETAIL_LIMIT][:DETAIL_LIMIT].tolist()]
    entries = CandidateEntries(cands.ids[rows], cands.rank[rows], cands.status[rows],
                               pos.reshape(rows.size, -1).max(axis=1), rot.reshape(rows.size, -1).max(axis=1),
                               passed, motion_at, detailed, pos, rot, task.names[:b])
    failures: list[Failure] = []
    n_failures = int((~ok).sum())
    for n in failing.tolist():
        cid = int(entries.ids[n])
        if not cand_ok[n]:
            if len(failures) < FAILURE_LIST_LIMIT:
                for i, k in np.argwhere(~ok[n]):
                    failures.append(ResidualFailure(cid, int(i) + 1, task.names[i], int(k) + 1, float(pos[n, i, k]),
                                                    float(rot[n, i, k])))
        else:  # its motion failed
            mot = motion_at[n]
            n_failures += 1
            failures.append(MotionFailure(cid, f"joint step {mot.max_joint_step:.3g} rad exceeds {bound:.3g} rad "
                                               "or task frames off"))
    files = list(shipped.files.values()) if shipped is not None else []
    model_failures = shipped.failures() if shipped is not None else []
    stray = shipped.stray if shipped is not None else []
    n_pass = int(passed.sum())
    wp = np.unravel_index(np.argmax(pos), pos.shape)
    wr = np.unravel_index(np.argmax(rot), rot.shape)
    n_failures += len(model_failures)
    report = ValidationReport(
        passed=bool(n_pass == rows.size and not stray),
        counts=Counts(int(n_pass), int(rows.size - n_pass)),
        worst=Worst(
            WorstResidual(float(pos[wp]), int(cands.ids[rows[wp[0]]]), int(wp[1]) + 1, int(wp[2]) + 1,
                          relative=float(pos[wp]) / tol.length_scale),
            WorstResidual(float(rot[wr]), int(cands.ids[rows[wr[0]]]), int(wr[1]) + 1, int(wr[2]) + 1)),
        motion=Motion(int(frames), bound, len(motion)),
        detail=("all" if rows.size <= DETAIL_LIMIT else
                f"the first {DETAIL_LIMIT} candidates and the first {DETAIL_LIMIT} failing ones")
        + " (every candidate's arrays in validation.npz)",
        failures_total=n_failures,
        failures=failures[:FAILURE_LIST_LIMIT],
        # 'failed' counts the stray files too, as it always has: every model failure listed below.
        model_files=ModelFiles(len(files), len(model_failures), files),
        model_failures=model_failures,
        candidates=entries,
        **head,
    )
    return ValidationResult(report, traces, pos, rot)


def verify_designs(run: Run, rows: npt.ArrayLike, command: str) -> Tolerance:
    """What replay checks, for a command that uses a run's candidates without replaying them
    (``physics``, ``tolerance``): each selected candidate must reach every task pose in MuJoCo
    within the replay's tolerance, and its shipped model file (where one exists) must be its
    design. Otherwise :class:`~hands_kernel.errors.DesignFailure` (exit 1) naming the candidate:
    such a design is not simulated. Returns the tolerance used."""
    task, cands = run.task, run.candidates
    tol = fit_tolerance(task, cands) or default_tolerance(task)
    rows = np.asarray(rows, dtype=int)
    if rows.size == 0:
        return tol
    axes, angles = cands.axes_of(rows)
    pos, rot = Replayer(task, axes[0]).fingertip_errors(axes, angles, progress=False)  # (n, b, M)
    bad = np.argwhere((pos > tol.position) | (rot > tol.orientation))
    if bad.size:
        n, i, k = (int(x) for x in bad[0])
        raise DesignFailure(
            f"{cands.source}: candidate {int(cands.ids[rows[n]])} misses the task in MuJoCo (fingertip {i + 1} at "
            f"position {k + 1}: position error {pos[n, i, k]:.3e}, tol {tol.position:.3g}; orientation error "
            f"{rot[n, i, k]:.3e} rad, tol {tol.orientation:.3g}); replay fails it, and {command} uses only designs "
            f"that pass")
    shipped = check_shipped(run.dir.path, task, cands, rows, tol)
    failures = [f for f in shipped.failures() if f.id is not None and f.id in set(cands.ids[rows].tolist())]
    if failures:
        raise DesignFailure(f"{run.dir}/{failures[0].problems[0]}; replay fails candidate {failures[0].id}, and "
                            f"{command} uses only designs that pass")
    return tol


#: The files of one validation, replaced as a group: recordings of an earlier validation never
#: stay beside a new validation.json.
REPLAY_FILES = ("validation.json", "validation.npz", "recording.mcap", "recording.rrd")


def replay_run(run_dir: str | Path, *, ids: Iterable[int] | None = None, top: int | None = None,
               tol_pos: str | float | None = None, tol_rot: str | float | None = None,
               frames: int = DEFAULT_FRAMES, record_top: int = 4, record: bool = True,
               motion_top: int = 16, progress: bool | None = None, report_run: str | None = None,
               tol_fit: str | float | None = None, out: Outputs | None = None,
               record_later: bool = False) -> ValidationResult:
    """Validate the run directory: write ``validation.npz``, ``validation.json`` and the recordings.

    ``tol_fit``: the relative tolerance of fitted candidates (tasks with more than three
    positions; default :func:`validate.tolerance.fit_tolerance`'s rule).

    ``report_run``: the directory name the report gives as its ``run`` (default ``run_dir``);
    the pipeline validates a staging directory that is renamed to its final name afterwards.

    ``validation.json`` is the verdict of record (``result.report.to_json()``, exactly); it
    names the SHA-256 of the ``validation.npz`` written with it (every candidate's residual
    arrays). The files are committed together (:class:`hands_kernel.outputs.Outputs`; ``out``:
    the caller's, which commits), replacing every file of an earlier validation
    (:data:`REPLAY_FILES`). ``record_later``: keep the recorded traces in the result and write
    no recording (the pipeline records once the physics verdict is known,
    :func:`write_run_recordings`). ``result.recordings``: the recordings written.
    """
    check_frames(frames)
    check("--record-top", record_top)
    check("--motion-top", motion_top)
    tol_pos = None if tol_pos is None else positive_option(tol_pos, "--tol-pos")
    tol_rot = None if tol_rot is None else positive_option(tol_rot, "--tol-rot")
    run = RunDir.open(run_dir).load(load_task)
    task, cands = run.task, run.candidates
    tol = default_tolerance(task, tol_pos, tol_rot)
    # Fitted candidates get the fit tolerance unless a tolerance was given explicitly.
    ft = fit_tolerance(task, cands, tol_fit) if tol_pos is None and tol_rot is None else None
    tol = ft if ft is not None else tol
    sel = run.select(ids, top)
    rows, mode = sel.rows, sel.mode
    trace_rows = [int(r) for r in rows[:record_top]] if record else []
    check_trace_budget(task, frames, len(trace_rows) + int(motion_top > 0 and rows.size > 0))
    with outputs_of(out, run.dir.path, owns=REPLAY_FILES, shown=run_dir) as o:
        # Every output is refused before the replay if it cannot be written (a link, a user's file).
        for name in REPLAY_FILES[:2]:
            o.path(o / name)
        res = validate_candidates(task, cands, rows, tol, frames=frames, motion_top=motion_top,
                                  trace_rows=trace_rows, run_dir=run.dir.path, progress=progress, selection=mode)
        report = res.report
        report.run = str(run.dir.path if report_run is None else report_run)
        if res.position_error is not None and res.orientation_error is not None:
            # Residuals are round-off figures: float32 keeps every digit read of them; deflated.
            with o.writing(o / "validation.npz") as tmp:
                write_npz_deflated(tmp, dict(
                    ids=cands.ids[rows], position_error=res.position_error.astype(np.float32),
                    orientation_error=res.orientation_error.astype(np.float32),
                    passed=passed_flags(report.candidates)))
                digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
            report.files = ArrayFiles("validation.npz", digest, ARRAYS_LAYOUT)
        o.write_json(o / "validation.json", report.listed(JSON_CANDIDATES).to_json())
        if trace_rows and not record_later:
            res.recordings = write_run_recordings(o, run.dir.path, res, task, cands.candidate_count)
    return res


def write_run_recordings(out: Outputs, run_dir: Path, res: ValidationResult, task: Task, candidate_count: int,
                         physics: dict | None = None, passed: bool | None = None) -> list[str]:
    """Write the recordings of ``res``'s traces through ``out`` (the final paths, as text).

    ``physics``: the physics report (``physics.json``'s content) of the same run, whose
    candidates' entries are recorded with them; ``passed``: the run's verdict (validation and
    physics; default the validation's), recorded as the recording's ``passed``: a recording
    never says pass for a run that failed.
    """
    from validate import (
        recording,  # imported here: foxglove-sdk and rerun-sdk only when recording
    )

    report = res.report
    verdict = bool(report.passed) if passed is None else bool(passed)
    attachments = {"task.json": (run_dir / "task.json").read_bytes()}  # validation.json stays beside
    meta = {"topology": task.topology.notation, "task_hash": task.content_hash,
            "passed": str(verdict).lower(), "validation_passed": str(bool(report.passed)).lower(),
            "candidates": ",".join(str(t.candidate_id) for t in res.traces),
            "tolerance_position": repr(report.tolerance.position),
            "tolerance_orientation": repr(report.tolerance.orientation)}
    recorded = {int(t.candidate_id) for t in res.traces}
    by_id = {}
    if physics is not None:
        meta["physics_passed"] = str(bool(physics.get("passed"))).lower()
        by_id = {int(c["id"]): c for c in physics.get("candidates", []) if int(c["id"]) in recorded}
        meta.update(_physics_frames(physics))
    # The recorded candidates' validation.json entries travel along.
    validation = {e.id: e.to_json() for e in (report.entry(t.candidate_id) for t in res.traces) if e is not None}
    width = id_width(candidate_count)
    paths = recording.write_recordings(run_dir, res.traces, task, metadata=meta, attachments=attachments,
                                       id_width=width, validation=validation, physics=by_id, out=out,
                                       descriptions=_urdf_files(run_dir, recorded, width))
    return [str(p) for p in paths]


def _physics_frames(physics: dict) -> dict:
    """What the recordings need of physics.json's settings to place its frames and judge its
    tracking: frames per segment of the collision sweep and of the certificate, the tolerance (SI)."""
    settings, tol = physics.get("settings") or {}, physics.get("tolerance") or {}
    out = {"physics_frames_per_segment": settings.get("frames"),
           "embodiment_frames_per_segment": (settings.get("embodiment") or {}).get("frames", settings.get("frames")),
           "physics_tolerance_position": tol.get("position"), "physics_tolerance_orientation": tol.get("orientation")}
    return {k: repr(float(v)) for k, v in out.items() if v is not None}


def _urdf_files(run_dir: Path, ids: set[int], width: int) -> dict[int, tuple[str, str]]:
    """``models/sim_<id>.urdf`` (SI, physics') else ``models/cand_<id>.urdf`` (models --urdf) of
    each recorded candidate, where the run has one: candidate id -> (file, text)."""
    out = {}
    for cid in sorted(ids):
        for kind in ("sim", "cand"):
            rel = f"models/{kind}_{cid:0{width}d}.urdf"
            p = run_dir / rel
            if p.is_file() and not p.is_symlink() and not (run_dir / "models").is_symlink():
                out[cid] = (rel, p.read_text(encoding="utf-8", errors="replace"))
                break
    return out
