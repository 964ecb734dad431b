"""Recordings of replayed candidates: ``recording.mcap`` for Foxglove and ``recording.rrd`` for rerun.

:func:`write_recordings` is the entry point that ``python -m validate replay/run`` calls with
the :class:`~validate.trace.Trace` of each recorded candidate. Modules:

- :mod:`.prepare`: checks a trace and computes what both files draw (kinematic tree, the MJCF
  geometry from :func:`simgen.geometry.layout`, frames, residuals); imports no writer;
- :mod:`.mcap`, :mod:`.rerun`: the format writers; each imports :mod:`.prepare` only;
- :mod:`.bench`: ``python -m validate.recording``, the recording benchmark;
- :mod:`.cli`: the ``inspect``, ``screenshot`` and ``plot`` subcommands of ``python -m validate``.

The writers are imported when a recording is written, so importing this package does not
load foxglove-sdk or rerun-sdk. The files are staged and committed with the command's other
outputs (:class:`hands_kernel.outputs.Outputs`).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hands_kernel.errors import InputError
from hands_kernel.forked import Forked, can_fork, in_worker
from hands_kernel.outputs import Outputs
from synth.task import Task
from validate.recording.prepare import (
    DEFAULT_ID_WIDTH,
    MCAP_NAME,
    RECORDED_PACKAGES,
    RRD_NAME,
    PreparedCandidate,
    Shape,
    candidate_name,
    complete_attachments,
    complete_metadata,
    flat_metadata,
    package_versions,
    prepare,
    synthetic_trace,
)
from validate.trace import Trace

__all__ = [
    "write_recordings", "deferred", "candidate_name", "prepare", "PreparedCandidate", "Shape", "package_versions",
    "flat_metadata", "synthetic_trace", "MCAP_NAME", "RRD_NAME", "DEFAULT_ID_WIDTH", "RECORDED_PACKAGES",
]


def write_recordings(run_dir: str | Path, traces: list[Trace], task: Task, *,
                     metadata: dict | None = None, attachments: dict[str, bytes] | None = None,
                     mcap: bool = True, rrd: bool = True, id_width: int | None = None,
                     physics: dict | None = None, validation: dict | None = None,
                     start_ns: int | None = None, out: Outputs | None = None,
                     descriptions: dict[int, tuple[str, str]] | None = None) -> list[Path]:
    """Write ``run_dir/recording.mcap`` and/or ``run_dir/recording.rrd``; return the paths written.

    ``traces``: the recorded candidates (distinct ids), best first: the rerun blueprint shows
    the first one. ``metadata``: recorded as is (MCAP metadata record ``binary_hands``, rerun
    property ``binary_hands``), completed with ``task_hash``, ``topology``, ``candidate_ids`` and
    ``package_versions`` (of :data:`RECORDED_PACKAGES`) where missing. ``attachments``:
    ``task.json`` and ``cand_<id>.xml`` only (others are an :class:`InputError`); the task and
    each candidate's MJCF (:attr:`Trace.mjcf_xml`) are added where missing.

    ``physics``: candidate id -> that candidate's entry of ``physics.json`` (clearance, holding
    torques, tracking error, verdict), recorded where given. ``validation``: candidate id -> its
    entry of ``validation.json`` (verdict, maxima, per-fingertip errors), recorded as is so that
    :mod:`validate.inspect` reproduces the file's numbers from the recording alone.
    ``start_ns``: where the replay starts on the recording's clock, in nanoseconds (default 0: log
    times are the replay's own time, so the same run gives the same file, and two runs line up on
    one timeline); every log time and header stamp is ``start_ns`` plus the replay's time.

    ``descriptions``: candidate id -> ``(file, URDF text)``, recorded on ``/robot_description``.

    ``id_width``: digits of the ids in the namespaces ``/cand_<id>/`` (default
    :data:`DEFAULT_ID_WIDTH`); pass simgen's (``simgen.files.id_width(candidate_count)``) to match
    the names of ``models/cand_<id>.xml``.

    Inside :func:`deferred` a worker process writes the files and the end of the block waits for it.

    ``out``: the command's :class:`~hands_kernel.outputs.Outputs`, which commits the files with
    its others (else they are committed on their own). A writer's failure (a full disk) is one
    line naming the file.
    """
    if not traces:
        raise InputError("recording: no candidate to record")
    ids = [int(t.candidate_id) for t in traces]
    if len(set(ids)) != len(ids):
        raise InputError(f"recording: duplicate candidate ids {ids}")
    physics = dict(physics or {})
    unknown = sorted({int(k) for k in physics} - set(ids))
    if unknown:
        raise InputError(f"recording: physics for candidates {unknown} that are not recorded (recorded: {ids})")
    validation = {int(k): v for k, v in (validation or {}).items()}
    unknown = sorted(set(validation) - set(ids))
    if unknown:
        raise InputError(f"recording: validation entries for candidates {unknown} that are not recorded "
                         f"(recorded: {ids})")
    start = 0 if start_ns is None else int(start_ns)
    if start < 0:
        raise InputError(f"recording: start_ns {start}: must not be negative")
    by_id = {int(k): v for k, v in physics.items()}
    urdf = {int(k): v for k, v in (descriptions or {}).items()}
    prepared = [prepare(t, task, id_width, physics=by_id.get(int(t.candidate_id)),
                        validation=validation.get(int(t.candidate_id)), start_ns=start,
                        robot_description=urdf.get(int(t.candidate_id))) for t in traces]
    meta = complete_metadata(metadata or {}, traces, task)
    meta.setdefault("start_ns", start)
    files = complete_attachments(attachments, traces, task, id_width)
    run_dir = Path(run_dir)
    own = out is None  # committed here (or at the end of deferred()) rather than by the caller
    o = Outputs(run_dir) if out is None else out
    try:
        # Registered here, in this process: a worker writes the staged files, this process commits them.
        targets = [(o.final(run_dir / name), o.display(run_dir / name), o.path(run_dir / name))
                   for name, wanted in ((MCAP_NAME, mcap), (RRD_NAME, rrd)) if wanted]
        args = (run_dir.name, prepared, task, meta, files, targets)
        if _pending is not None and can_fork():  # inside deferred(): a worker writes, the block's end waits
            _pending.append(_Job(Forked(_write, *args), o if own else None))
            return [final for final, _, _ in targets]
        _write(*args)
    except BaseException:
        if own:
            o.discard()
        raise
    if own:
        o.commit()
    return [final for final, _, _ in targets]


class _Job:
    """A recording written by a worker inside :func:`deferred`, and the outputs to commit when it
    is done (``None``: its caller's, committed by the caller)."""

    def __init__(self, worker: Forked, outputs: Outputs | None):
        self.worker, self.outputs = worker, outputs

    def finish(self) -> None:
        self.worker.result()
        if self.outputs is not None:
            self.outputs.commit()

    def drop(self, stop: bool) -> None:
        self.worker.close(stop=stop)
        if self.outputs is not None:
            self.outputs.discard()


#: The recordings being written by workers, inside :func:`deferred` (``None`` outside it).
_pending: list[_Job] | None = None


@contextmanager
def deferred() -> Iterator[None]:
    """Within the block, :func:`write_recordings` checks its arguments, forks a worker that writes
    the files and returns their paths at once; the end of the block waits for the workers.

    For the pipeline: its plots are drawn while the recordings are written (each file is still
    staged and committed when complete). The traces are checked and prepared before the fork, so
    bad input is still an immediate error. A writer's error is raised at the end of the block,
    before an error of the block itself (in sequence it came first), and the block's own error
    still lets finished recordings be committed; an interrupt ends the workers and keeps nothing.
    Where forking is not safe (:func:`~validate.recording.worker.can_fork`) the recordings are
    written in place, as outside the block.
    """
    global _pending
    if _pending is not None or not can_fork():
        yield
        return
    pending: list[_Job] = []
    _pending = pending
    try:
        yield
    except Exception:
        _pending = None
        for j in pending:  # the first recording error came before the block's own
            first = j.worker.error()
            if first is not None:
                _drop(pending)
                raise first from None
        _finish(pending)
        raise
    except BaseException:
        _pending = None
        _drop(pending, stop=True)
        raise
    _pending = None
    _finish(pending)


def _finish(jobs: list[_Job]) -> None:
    try:
        for j in jobs:
            j.finish()
    except BaseException:
        _drop(jobs, stop=True)
        raise
    _drop(jobs, stop=True)  # the workers' processes: reaped; committed outputs are not touched


def _drop(jobs: list[_Job], stop: bool = False) -> None:
    for j in jobs:
        j.drop(stop)


#: Seconds a writer may take at most; and once it has logged a failed write, how long it is given
#: to stop on its own. After a failed write (a full disk) rerun's file writer can leave the SDK
#: waiting for it for ever; the wait ends here with the error instead.
WRITER_TIMEOUT_S = 600.0
FAILED_WRITER_GRACE_S = 3.0


def _bounded(write, log) -> None:
    """``write()`` in a thread of its own, waited for within :data:`WRITER_TIMEOUT_S` (and
    :data:`FAILED_WRITER_GRACE_S` once ``log``, the captured stderr, reports a failed write);
    its error is raised here, a writer that does not end is an ``OSError``."""
    import errno
    import threading

    from hands_kernel.stdio import os_error_in

    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            write()
            outcome.append(None)
        except BaseException as exc:
            outcome.append(exc)

    t = threading.Thread(target=run, name="recording writer", daemon=True)
    t.start()
    deadline = time.monotonic() + WRITER_TIMEOUT_S
    failed_at = None
    while t.is_alive() and time.monotonic() < deadline:
        t.join(0.1)
        if failed_at is None and "Failed to write" in log.peek():
            failed_at = time.monotonic()
        if failed_at is not None and time.monotonic() - failed_at > FAILED_WRITER_GRACE_S:
            break
    if t.is_alive():  # stuck in the SDK: its daemon thread is left behind, the write is failed
        why = os_error_in(log.peek())
        raise OSError(errno.EIO, why or "the rerun writer stopped responding")
    if outcome and outcome[0] is not None:
        raise outcome[0]


def _full(path: Path) -> str | None:
    """Why a write to ``path`` may have failed where the writer does not say: its file system is
    full, or the file reached this process's size limit (``ulimit -f``)."""
    import errno
    import resource

    try:
        st = os.statvfs(path.parent)
        if st.f_bavail * st.f_frsize < (1 << 20):
            return os.strerror(errno.ENOSPC)
        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if soft != resource.RLIM_INFINITY and path.exists() and path.stat().st_size >= soft:
            return os.strerror(errno.EFBIG)
    except OSError:
        pass
    return None


def _raised_in(exc: BaseException, package: str) -> bool:
    """Whether the innermost Python frame of ``exc``'s traceback is in ``package``'s files."""
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    return bool(frames) and f"{os.sep}{package}{os.sep}" in frames[-1].filename


def _write(name: str, prepared: list[PreparedCandidate], task: Task, meta: dict, files: dict[str, bytes],
           targets: list[tuple[Path, str, Path]]) -> None:
    """Write each recording to its staged path (``targets``: ``(final, as shown, staged)``);
    ``name``: the recording's name in rerun (the run directory's)."""
    from hands_kernel.stdio import captured_stderr, os_error_in

    for final, shown, staged in targets:
        # The writers log a failed write themselves (Rust, on descriptor 2): kept for the one line.
        with captured_stderr() as log:
            try:
                if final.name == MCAP_NAME:
                    from validate.recording import (
                        mcap as mcap_writer,  # foxglove-sdk, only when recording
                    )

                    mcap_writer.write_mcap(staged, prepared, task, meta, files)
                else:
                    from validate.recording import (
                            rerun as rerun_writer,  # rerun-sdk, only when recording
                    )

                    _bounded(functools.partial(rerun_writer.write_rrd, staged, prepared, task, meta,
                                               recording_name=name), log)
                error = None
            except OSError as exc:
                error = exc.strerror or str(exc)
            except RuntimeError as exc:
                # foxglove-sdk and rerun-sdk report their file errors (a full disk, a size limit)
                # as RuntimeError: "FoxgloveError: ..." from foxglove's writer, any raised inside
                # rerun's package; another RuntimeError is a defect of ours and stays one.
                if not (str(exc).startswith("FoxgloveError") or _raised_in(exc, "rerun")):
                    raise
                error = " ".join(str(exc).split())[:200]
        if error is not None:
            if in_worker():
                # A writer left stuck by the failure may still log (its SDK thread outlives the
                # call); a worker ends now, and its last words are not the command's.
                os.dup2(os.open(os.devnull, os.O_WRONLY), 2)
            why = os_error_in(log.text) or _full(staged)
            raise InputError(f"{shown}: cannot write the recording ({why or error}); nothing was written")
