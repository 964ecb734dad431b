"""MuJoCo as the tool runs it: no log file, nothing printed, its warnings collected.

MuJoCo reports a warning (an unstable simulation, a contact buffer overflow) by printing it and
appending it to ``MUJOCO_LOG.TXT`` in the current directory, the user's folder, megabytes of
them for a model that blows up. Importing this module turns both off and collects every
warning instead (:func:`watched`), so a command turns them into one line of its own. It is
imported with :mod:`simgen.model`, before any model exists.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import mujoco

__all__ = ["watched", "one_line"]

_warnings: list[str] = []


def one_line(text: object) -> str:
    """MuJoCo's message on one line (its errors span several: the message, then the element)."""
    return " ".join(str(text).split())


def _collect(message: str) -> None:
    _warnings.append(one_line(message))


def _configure() -> None:
    log = getattr(mujoco, "MjLogConfig", None)
    if log is not None:  # MuJoCo 3.4+: the log file and the console are switched off at the source
        cfg = log.get()
        cfg.logto_file = False
        cfg.logto_console = False
        cfg.set()
    # A user warning handler replaces MuJoCo's own (which prints and writes the log file).
    mujoco.set_mju_user_warning(_collect)


_configure()


@contextlib.contextmanager
def watched() -> Iterator[list[str]]:
    """The warnings MuJoCo raises inside the block, in the list yielded (filled when the block ends)."""
    start = len(_warnings)
    got: list[str] = []
    try:
        yield got
    finally:
        got.extend(_warnings[start:])
        del _warnings[start:]
