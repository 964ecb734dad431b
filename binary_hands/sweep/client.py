"""The client side of a sweep: a cluster to run on (:func:`connect`), and :func:`run_sweep`.

The same client code runs on a local cluster (the default: ``--workers N`` worker processes
on this machine) and on a real one (``--scheduler tcp://host:8786``: a ``dask scheduler``
with ``dask worker`` processes, Dask on Kubernetes or on an HPC batch system). Every task
runs synth -> simgen -> validate on a worker (:func:`~binary_hands.sweep.worker.run_job`); only the
client process writes the results table.

Outputs in ``OUT`` besides the table (:mod:`binary_hands.sweep.table`):

- ``sweep.json``: the manifest (spec, spec hash, resolved task list) written once, atomically.
  The spec hash covers the canonical spec JSON and the content hash of every resolved task,
  so a spec whose glob now matches other files is another sweep.
- ``sweep-summary.json``: aggregates, including for perturbed tasks how far the best design's
  axes move per unit of noise (:func:`~binary_hands.sweep.summary.summarize`). Rewritten
  atomically at the end of every run and resume.

Fault tolerance: a worker that dies mid-task is noticed by the scheduler, which re-runs its
tasks on another worker (up to ``distributed.scheduler.allowed-failures`` = 3 deaths per
task, then the task is reported as an error line); exceptions that escape a job are retried
twice (``client.submit(..., retries=2, pure=False)``). Errors raised by the pipeline itself are
deterministic and are recorded as the task's error line without retrying. ``--resume`` skips
every task whose content hash has a line (an error line included) and computes the rest.

Scheduling: every task is one ``client.submit`` of :func:`~binary_hands.sweep.worker.run_job`; a
perturbed copy is submitted when its unperturbed task's line is in (then the copy's worker
compares its own candidates with the unperturbed best design,
:func:`~binary_hands.sweep.worker.match_design`, without shipping candidate sets around). Tasks
with identical content (same hash, e.g. a file listed twice) run once. Workers must import this
project: a local cluster spawns the client's own interpreter; on a real cluster install the
project (the same version) into the workers' environment. The CLI prints the dashboard link
(:func:`dashboard_link`) when the scheduler serves one (it needs ``bokeh``, which is not a
dependency). The progress bar counts ``failed`` as failed verdicts plus errors.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import sys
import time
from pathlib import Path

from binary_hands.sweep import worker
from binary_hands.sweep.spec import Job, SweepSpec, one_line, task_slug
from binary_hands.sweep.summary import SUMMARY, summarize
from binary_hands.sweep.table import TABLE, ResultTable, error_record
from hands_kernel.errors import InputError
from hands_kernel.fileio import read_json, write_json
from hands_kernel.limits import WORKER_MEMORY, check, check_memory, format_bytes, machine_memory

__all__ = ["connect", "dashboard_link", "quiet_dask", "check_output", "prepare_output", "run_sweep",
           "MANIFEST", "MANIFEST_FORMAT", "CONNECT_TIMEOUT_S"]

MANIFEST = "sweep.json"
MANIFEST_FORMAT = "binary-hands-sweep/1"

#: Seconds to wait for a ``--scheduler`` before giving up: long enough for a scheduler across
#: a data-centre network (a handshake takes milliseconds), short enough that with the imports
#: an unreachable address is reported within 5 s. A refused connection is reported at once.
CONNECT_TIMEOUT_S = 3.0


@contextlib.contextmanager
def quiet_dask():
    """Silence Dask's start/stop chatter; warnings and errors that matter still reach stderr."""
    names = ["distributed", "distributed.worker", "distributed.nanny", "distributed.scheduler",
             "distributed.core", "distributed.http.proxy", "distributed.comm"]
    saved = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.ERROR)
    try:
        yield
    finally:
        for n, lv in saved.items():
            logging.getLogger(n).setLevel(lv)


def check_workers(workers: int | None) -> int:
    """The local worker processes to start (``None``: one per CPU), within the limits table and
    this machine's memory (:data:`hands_kernel.limits.WORKER_MEMORY` each); :class:`InputError` otherwise."""
    n = int(check("--workers", workers)) if workers is not None else (os.cpu_count() or 1)
    check_memory(f"--workers {n}", n * WORKER_MEMORY, budget=machine_memory(), within="this machine's memory",
                 purpose=f"for its worker processes (about {format_bytes(WORKER_MEMORY)} each)")
    return n


def connect(scheduler: str | None, workers: int | None):
    """A ``(client, cluster)`` pair: a new LocalCluster, or a connection to ``scheduler``.

    ``cluster`` is None for a remote scheduler. An unreachable or malformed address raises
    :class:`InputError` within :data:`CONNECT_TIMEOUT_S` seconds.
    """
    from distributed import Client, LocalCluster

    if scheduler:
        from distributed.comm.addressing import parse_address, parse_host_port

        try:  # a malformed address is refused here: a Client given one lingers for its close timeout
            scheme, loc = parse_address(scheduler)
            if scheme in ("tcp", "tls"):
                parse_host_port(loc)
        except ValueError as exc:
            raise InputError(f"--scheduler {scheduler!r}: not a scheduler address ({one_line(exc)})") from None
        # Probe with one comm handshake first: a Client that fails to start lingers in its
        # finalizer for its close timeout, and a port held by something else than a scheduler
        # can answer with bytes that are no Dask message at all.
        try:
            if scheme == "tcp":
                # A plain TCP connection first: distributed retries a refused one until its
                # timeout, where a closed port can be reported at once.
                host, port = parse_host_port(loc)
                socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
            asyncio.run(_probe(scheduler, CONNECT_TIMEOUT_S))
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered "
                             f"within {CONNECT_TIMEOUT_S:g} s ({one_line(exc)})") from None
        except Exception:  # anything else: something answered, but not a Dask scheduler
            # (distributed then fails on the bytes as a MemoryError or a ValueError: not the point.)
            raise InputError(f"--scheduler {scheduler}: a program answers at this address, but not as a Dask "
                             f"scheduler (what it sent is no Dask message); check the host and port") from None
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered "
                             f"within {CONNECT_TIMEOUT_S:g} s ({one_line(exc)})") from None
        return client, None
    n = check_workers(workers)
    # Ctrl-C at the terminal reaches every process of the foreground group, the workers too,
    # which would each die printing a traceback: they are started ignoring it (an ignored
    # signal stays ignored in a child, and Python then installs no handler of its own), and
    # this process, which gets it as KeyboardInterrupt, shuts them down. Their logs are kept to
    # CRITICAL: a worker that outlives the scheduler by a heartbeat logs the lost connection (an
    # ERROR with its traceback), and a sweep reports every task's failure in its own table.
    with _sigint_ignored():
        # ":0": the scheduler's HTTP server (the dashboard when bokeh is installed) on a free port,
        # so that two sweeps on one machine do not fight over 8787.
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.CRITICAL)
    return Client(cluster, set_as_default=False), cluster


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while the block starts child processes (they keep ignoring it). A Ctrl-C
    during those moments (the cluster's start, about a second) is not acted on; the next one is."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)


async def _probe(address: str, timeout: float) -> None:
    from distributed.comm import connect as comm_connect

    async def handshake():
        comm = await comm_connect(address, timeout=timeout)
        await comm.close()

    # The overall bound matters: a server that accepts and then waits for us to speak (HTTP,
    # say) would otherwise keep the handshake waiting for ever.
    await asyncio.wait_for(handshake(), timeout)


def dashboard_link(client) -> str | None:
    """The scheduler's dashboard URL if it answers (a scheduler without bokeh serves only 404s)."""
    import urllib.request

    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        link = client.dashboard_link
        with urllib.request.urlopen(link, timeout=1.0) as resp:
            # Without bokeh the scheduler serves a placeholder page that says so.
            if resp.status != 200 or b"needs bokeh" in resp.read(4096):
                return None
            return link
    except Exception:  # the link is a convenience, never a reason to fail
        return None


def check_output(out: Path, spec: SweepSpec, resume: bool) -> bool:
    """Refuse a directory holding another sweep (or anything else); ``True`` if it holds this one."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    manifest = out / MANIFEST
    if manifest.exists():
        try:
            old = read_json(manifest, "sweep manifest")
            old_hash = str(old["spec_hash"])
        except (InputError, KeyError, TypeError):
            raise InputError(f"{manifest}: not a sweep manifest; choose another output directory") from None
        if old_hash != spec.spec_hash:
            raise InputError(f"{out}: holds another sweep (spec {old.get('spec_path', '?')}, hash "
                             f"{old_hash[:12]}; this spec {spec.spec_hash[:12]}): choose another -o")
        if not resume:
            raise InputError(f"{out}: already holds this sweep: use --resume to finish it, or another -o")
        return True
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out}: exists and is not a sweep directory; choose another -o")
    return False


def prepare_output(out: Path, spec: SweepSpec, resume: bool) -> None:
    if check_output(out, spec, resume):
        return
    write_json(out / MANIFEST, {
        "format": MANIFEST_FORMAT, "spec_hash": spec.spec_hash, "spec_path": spec.path, "spec": spec.raw,
        "options": spec.options,
        "tasks": [{"name": j.name, "hash": j.hash, "kind": j.kind, "base_hash": j.base_hash} for j in spec.jobs],
    })


def run_sweep(spec: SweepSpec, out_dir, client, *, resume: bool = False, runner=None,
              progress: bool | None = None, on_record=None) -> dict:
    """Run every job of ``spec`` not yet in ``out_dir``'s table on ``client``; return the summary.

    ``runner(task_path, run_dir, options)`` replaces the pipeline (tests, benchmarks); it must be
    importable on the workers. ``on_record(record, done, total)`` is called in the client after
    each appended line. ``progress``: None shows a tqdm bar only on a terminal.
    """
    from distributed import as_completed
    from tqdm.auto import tqdm

    # Resolved here, in the client, so that the function travels to the workers by reference.
    runner = runner or worker.run_pipeline
    out = Path(out_dir)
    prepare_output(out, spec, resume)
    table = ResultTable(out / TABLE)
    table.load()
    jobs = {j.hash: j for j in spec.jobs}
    total = len(jobs)
    pending = [j for j in spec.jobs if j.hash not in table.records]
    by_base: dict[str, list[Job]] = {}
    roots = []
    for j in pending:
        if j.kind == "perturbed" and j.base_hash in jobs and j.base_hash not in table.records:
            by_base.setdefault(j.base_hash, []).append(j)  # submitted once the base is done
        else:
            roots.append(j)
    t0 = time.perf_counter()
    done = total - len(pending)
    failed = sum(1 for h in jobs if h in table.records and _bad(table.records[h]))
    bar = tqdm(total=total, initial=done, desc="sweep", unit="task", file=sys.stderr,
               disable=(None if progress is None else not progress), dynamic_ncols=True)
    bar.set_postfix(done=done, failed=failed, left=total - done, refresh=False)

    def submit(j: Job):
        base = table.records.get(j.base_hash) \
            if j.kind == "perturbed" and j.base_hash is not None else None
        fut = client.submit(worker.run_job, j, spec.options, str(out.resolve()), base, runner,
                            retries=2, pure=False, key=f"sweep-{task_slug(j.name)}-{os.urandom(4).hex()}")
        owner[fut.key] = j
        return fut

    owner: dict = {}
    computed = 0
    futures = []
    try:
        for j in roots:
            if j.error is None:
                continue
            # Known before anything runs: the table line is written here, no worker involved.
            rec = error_record(j, j.error)
            if table.append(rec):
                computed += 1
                done += 1
                failed += 1
            bar.set_postfix(done=done, failed=failed, left=total - done, refresh=False)
            bar.update(1)
            if on_record is not None:
                on_record(rec, done, total)
        futures = [submit(j) for j in roots if j.error is None]
        ac = as_completed(futures, loop=client.loop)
        for fut in ac:
            j = owner.pop(fut.key)
            try:
                rec = fut.result()
            except Exception as exc:  # KilledWorker after repeated worker deaths, cancellation
                rec = worker.run_job_error(j, exc)
            fut.release()
            if table.append(rec):
                computed += 1
                done += 1
                failed += _bad(rec)
            bar.set_postfix(done=done, failed=failed, left=total - done, refresh=False)
            bar.update(1)
            if on_record is not None:
                on_record(rec, done, total)
            for child in by_base.pop(j.hash, []):
                nf = submit(child)
                futures.append(nf)
                ac.add(nf)
    finally:
        bar.close()
        table.close()
        for f in futures:
            if not f.done():
                f.cancel()
    elapsed = time.perf_counter() - t0
    summary = summarize(spec, table.records)
    summary["run"] = {"computed": computed, "skipped": total - len(pending), "elapsed_s": elapsed,
                      "dropped_partial_line": table.dropped_partial}
    write_json(out / SUMMARY, summary)
    return summary


def _bad(rec: dict) -> bool:
    return rec.get("status") != "ok" or rec.get("verdict") != "passed"

