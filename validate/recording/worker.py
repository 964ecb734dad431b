"""A function run in a forked child process, its value or error handed back through a pipe.

The pipeline runs its physics beside the plots in one (:func:`binary_hands.pipeline.run_task`),
and :func:`validate.recording.deferred` writes the recordings in one: on two cores the work of
the child is hidden behind the parent's. MuJoCo's bindings and matplotlib hold the GIL, so
threads would not run them side by side.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Forked", "can_fork"]


def can_fork() -> bool:
    """Whether forking is safe here: ``fork`` exists, this is the main thread of a process that is
    not daemonic (which may not have children), and no other Python thread runs (one could hold a
    lock the child inherits), except tqdm's monitor: after a progress bar it stays, idle, holding
    only tqdm's own lock and only while it looks for open bars, and the workers use neither tqdm
    nor the terminal."""
    import multiprocessing
    import os
    import threading

    others = [t for t in threading.enumerate() if t is not threading.current_thread()
              and not (t.daemon and t.name == "tqdm_monitor")]
    return (hasattr(os, "fork") and not multiprocessing.current_process().daemon
            and threading.current_thread() is threading.main_thread() and not others)


def _call(send: Any, fn: Callable[..., Any], args: tuple) -> None:
    try:
        outcome = (True, fn(*args))
    except BaseException as exc:  # an interrupt too: the parent decides what it means
        outcome = (False, exc)
    try:
        send.send(outcome)
    except Exception as exc:  # a result or error that does not pickle
        name = getattr(fn, "__name__", "a call")
        send.send((False, RuntimeError(f"{name} in a worker process: {outcome[1]!r} ({exc})")))


class Forked:
    """``fn(*args)`` in a forked child process; :meth:`result` waits for its value or raises its error."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        self._recv, send = ctx.Pipe(duplex=False)
        self._name = getattr(fn, "__name__", "a call")
        self._proc = ctx.Process(target=_call, args=(send, fn, args), daemon=True)
        self._proc.start()
        send.close()
        self._outcome: tuple[bool, Any] | None = None

    def _wait(self) -> tuple[bool, Any]:
        if self._outcome is None:
            try:
                self._outcome = self._recv.recv()
            except EOFError:  # the child died without an answer (killed, out of memory)
                self._proc.join()
                self._outcome = (False, RuntimeError(
                    f"{self._name} in a worker process: exited with status {self._proc.exitcode} and no result"))
        return self._outcome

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
        if stop and self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._recv.close()
