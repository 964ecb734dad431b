"""A function run in a forked child process, its value or error handed back through a pipe.

The pipeline runs its physics beside the plots in one (:func:`binary_hands.pipeline.run_task`),
and :func:`validate.recording.deferred` writes the recordings in one: on two cores the work of
the child is hidden behind the parent's. :func:`in_parts` shares rows of one computation (the
synthesis' verification and metrics, the MuJoCo replay) among the CPUs the same way. MuJoCo's
bindings, matplotlib and numpy's small-array work hold the GIL, so threads would not run them
side by side.

``os.fork`` itself, not :mod:`multiprocessing`: that refuses children to daemonic processes
(a pool worker, as ``bench scale`` runs ``run``), lest a terminated daemon leave them orphaned.
Here the parent always waits for its child (:meth:`Forked.close`), and a child whose parent dies
finishes its one job (about a second) and exits.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["Forked", "Waiting", "can_fork", "cpu_count", "in_parts", "shared_empty", "in_worker",
           "interrupts_held"]


def can_fork() -> bool:
    """Whether forking is safe here: ``fork`` exists, this is the main thread, and no other Python
    thread runs (one could hold a lock the child inherits), except tqdm's monitor: after a
    progress bar it stays, idle, holding only tqdm's own lock and only while it looks for open
    bars, and the workers use neither tqdm nor the terminal."""
    others = [t for t in threading.enumerate() if t is not threading.current_thread()
              and not (t.daemon and t.name == "tqdm_monitor")]
    return hasattr(os, "fork") and threading.current_thread() is threading.main_thread() and not others


def _outcome(fn: Callable[..., Any], args: tuple) -> bytes:
    try:
        outcome: tuple[bool, Any] = (True, fn(*args))
    except BaseException as exc:  # an interrupt too: the parent decides what it means
        outcome = (False, exc)
    try:
        return pickle.dumps(outcome)
    except Exception as exc:  # a result or error that does not pickle
        name = getattr(fn, "__name__", "a call")
        return pickle.dumps((False, RuntimeError(f"{name} in a worker process: {outcome[1]!r} ({exc})")))


#: Signals held back while forking: one arriving during ``os.fork`` would interrupt an at-fork
#: handler (logging registers some), whose exception Python reports and drops, so a Ctrl-C
#: would be lost and the run go on. Held, it is delivered as soon as the fork returns.
_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def interrupts_held(redeliver: Callable[[], bool] = lambda: True) -> Iterator[None]:
    """Ctrl-C and SIGTERM arriving inside the block take effect when it ends (where
    ``redeliver()`` says so): a block that must finish, or not start, as a whole.

    Blocking the signals (``pthread_sigmask``) holds them from this thread only; another thread
    (tqdm's monitor, say) still receives them and Python then runs the handler here, in the
    middle of the block. So the handlers themselves are replaced by one that notes the signal.
    Only the main thread can set handlers; elsewhere the block runs as is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum, frame):
        pending.append(signum)

    old = {s: signal.signal(s, hold) for s in _HELD}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        # The real handlers first, then unblocking: a signal still pending in the kernel (one sent
        # to a forked child in these moments, a stop) reaches the real handler, never the note.
        for s, h in old.items():
            signal.signal(s, h)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if pending and redeliver():
        for signum in dict.fromkeys(pending):
            handler = old[signal.Signals(signum)]
            if callable(handler):
                handler(signum, None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), signum)


#: True in a worker process of :class:`Forked` (it ends with its call).
_in_child = False


def in_worker() -> bool:
    """Whether this process is a :class:`Forked` worker (it exits when its call returns)."""
    return _in_child


def _fork() -> int:
    """``os.fork()`` with :data:`_HELD` held across it, then delivered in the parent only
    (:func:`interrupts_held`: blocked in this thread, a signal can still reach another thread, a
    BLAS or SDK one, and Python would run its handler here inside an at-fork handler)."""
    pid = -1
    with interrupts_held(lambda: pid != 0):
        pid = os.fork()
    return pid


class Forked:
    """``fn(*args)`` in a forked child process; :meth:`result` waits for its value or raises its error."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._name = getattr(fn, "__name__", "a call")
        read, write = os.pipe()
        pid = _fork()
        if pid == 0:  # the child: never returns into the caller's code
            global _in_child
            _in_child = True
            status = 0
            try:
                os.close(read)
                data = _outcome(fn, args)
                with os.fdopen(write, "wb") as out:
                    out.write(data)
            except BaseException:
                status = 1
            finally:
                os._exit(status)  # no atexit handlers, no flush of the parent's buffered output
        os.close(write)
        self._pid: int | None = pid
        self._read = os.fdopen(read, "rb")
        self._outcome: tuple[bool, Any] | None = None

    def _wait(self) -> tuple[bool, Any]:
        if self._outcome is None:
            data = self._read.read()  # until the child closes its end: it has finished
            status = self._reap()
            try:
                self._outcome = pickle.loads(data)
            except Exception:  # nothing (killed, out of memory) or cut short
                self._outcome = (False, RuntimeError(
                    f"{self._name} in a worker process: exited with status {status} and no result"))
        return self._outcome

    def _reap(self) -> int | None:
        if self._pid is None:
            return None
        _, status = os.waitpid(self._pid, 0)
        self._pid = None
        return os.waitstatus_to_exitcode(status)

    def result(self) -> Any:
        ok, value = self._wait()
        if not ok:
            raise value
        return value

    def error(self) -> BaseException | None:
        ok, value = self._wait()
        return None if ok else value

    def close(self, stop: bool = False) -> None:
        """Wait for the child to exit (``stop``: end it first: the stage is being discarded)."""
        if stop and self._pid is not None:
            try:
                os.kill(self._pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        self._reap()
        self._read.close()


class Waiting:
    """``fn(*args)`` in a child forked now, whose ``args`` come later (:meth:`start`): the child
    first runs ``prepare()`` (imports, say, while this process is busy on one CPU), then waits.

    The arguments travel pickled through a pipe, length first (other children forked meanwhile
    hold copies of its write end, so the end of the message cannot be the end of the pipe); a
    child whose parent has gone stops waiting. :meth:`result` and :meth:`close` are
    :class:`Forked`'s; closing a worker that was never started ends it.
    """

    def __init__(self, fn: Callable[..., Any], prepare: Callable[[], Any] | None = None) -> None:
        read, self._send = os.pipe()
        self._worker = Forked(_when_started, fn, prepare, read, self._send, os.getpid())
        os.close(read)
        self._started = False

    def start(self, *args: Any) -> None:
        data = pickle.dumps(args)
        with os.fdopen(self._send, "wb") as out:
            out.write(len(data).to_bytes(8, "little") + data)
        self._started = True

    def result(self) -> Any:
        return self._worker.result()

    def close(self, stop: bool = False) -> None:
        if not self._started:
            stop = True
            os.close(self._send)
            self._started = True
        self._worker.close(stop=stop)


def _when_started(fn, prepare, read: int, send: int, parent: int):
    import select

    os.close(send)
    if prepare is not None:
        prepare()
    data = b""
    with os.fdopen(read, "rb", buffering=0) as pipe:
        while len(data) < 8 or len(data) < 8 + int.from_bytes(data[:8], "little"):
            ready, _, _ = select.select([pipe], [], [], 1.0)
            if not ready:
                if os.getppid() != parent:
                    raise RuntimeError(f"{getattr(fn, '__name__', 'a call')}: the parent process has gone")
                continue
            chunk = pipe.read(1 << 20)
            if not chunk:
                raise RuntimeError(f"{getattr(fn, '__name__', 'a call')}: never started")
            data += chunk
    return fn(*pickle.loads(data[8:]))


def shared_empty(shape: tuple[int, ...], dtype=float):
    """An uninitialised array in memory shared with the children forked after it (an anonymous
    shared mapping): a part of :func:`in_parts` writes its rows straight into it, instead of
    returning them pickled through a pipe (25 MB of residuals took 0.12 s that way)."""
    import mmap

    import numpy as np

    dt = np.dtype(dtype)
    count = int(np.prod(shape, dtype=np.int64))
    if count == 0:
        return np.empty(shape, dt)
    buf = mmap.mmap(-1, count * dt.itemsize)  # MAP_SHARED | MAP_ANONYMOUS
    return np.frombuffer(buf, dtype=dt, count=count).reshape(shape)


def cpu_count() -> int:
    """The CPUs this process may use (its affinity where the platform says, else all)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def in_parts(fn: Callable[[int, int], Any], n: int, *, align: int = 1, min_rows: int = 0,
             parts: int | None = None) -> list[Any]:
    """``[fn(a, b), ...]`` over consecutive row ranges covering ``range(n)``: one range per CPU
    this process may use (at most ``parts``), boundaries at multiples of ``align`` (a
    computation in blocks then sees the same blocks as in one piece); the first in this process,
    the others in forked children at the same time. In one piece where forking is not safe
    (:func:`can_fork`), on one CPU, or below ``min_rows`` rows.

    An error of any part is raised (the first part's first); an interrupt ends the children.
    """
    cpus = cpu_count()
    k = min(cpus, parts or cpus)
    blocks = -(-n // align)
    if k <= 1 or n < max(min_rows, 2 * align) or blocks < 2 or not can_fork():
        return [fn(0, n)]
    k = min(k, blocks)
    cuts = [min(n, (blocks * i // k) * align) for i in range(k + 1)]
    children = [Forked(fn, cuts[i], cuts[i + 1]) for i in range(1, k)]
    done = False
    try:
        first = fn(cuts[0], cuts[1])
        out = [first, *(c.result() for c in children)]
        done = True
        return out
    finally:
        for c in children:
            c.close(stop=not done)
