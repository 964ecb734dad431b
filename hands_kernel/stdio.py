"""What native libraries print: captured, so that a command's error is one line of its own.

The rerun and foxglove writers (Rust) and the rerun viewer (a child process) log to the
process's standard error file descriptor directly, below Python's ``sys.stderr``: a failed
write prints the writer's log lines, and a viewer without a graphics driver a panic with its
backtrace. :func:`captured_stderr` points descriptor 2 at a temporary file for a block (and so
at every child process started in it); :func:`os_error_in` reads the operating-system error
such a log names, for the one line the command prints instead.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator

__all__ = ["Captured", "captured_stderr", "os_error_in"]

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_OS_ERROR = re.compile(r"\(os error (\d+)\)")


class Captured:
    """Text written to descriptor 2 inside a :func:`captured_stderr` block (read after it;
    :meth:`peek` reads it while the block runs)."""

    def __init__(self) -> None:
        self.text = ""
        self._fd: int | None = None

    def peek(self, limit: int = 1 << 16) -> str:
        """What was written so far (inside the block)."""
        if self._fd is None:
            return self.text
        return os.pread(self._fd, limit, 0).decode("utf-8", "replace")

    def lines(self) -> list[str]:
        return [line for line in _ANSI.sub("", self.text).splitlines() if line.strip()]


@contextlib.contextmanager
def captured_stderr(limit: int = 1 << 20) -> Iterator[Captured]:
    """Descriptor 2 into a temporary file for the block; its first ``limit`` bytes in the result."""
    got = Captured()
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    saved = os.dup(2)
    with tempfile.TemporaryFile() as f:
        os.dup2(f.fileno(), 2)
        got._fd = f.fileno()
        try:
            yield got
        finally:
            try:
                sys.stderr.flush()
            except (OSError, ValueError):
                pass
            os.dup2(saved, 2)
            os.close(saved)
            f.seek(0)
            got.text = f.read(limit).decode("utf-8", "replace")
            got._fd = None


def os_error_in(text: str) -> str | None:
    """The operating-system error a native log names (``(os error 28)`` -> ``No space left on device``)."""
    m = _OS_ERROR.search(text)
    return os.strerror(int(m.group(1))) if m else None
