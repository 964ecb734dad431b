"""Command-line plumbing shared by every command of ``binary-hands`` (and its ``python -m`` aliases).

Exit statuses, the same for every command:

====  ==============================================================================
0     success: every selected candidate and check passed
1     a candidate or check failed (the verdict is the result, not an error)
2     bad input or an output that cannot be written: one line ``error: ...`` on stderr
3     an internal error, or a computation the environment failed (lost or stalled Dask
      workers): one line naming it; the traceback only with ``--debug``
130   interrupted (Ctrl-C)
====  ==============================================================================

On Ctrl-C a command says what it kept: a subcommand function may carry an
``interrupt_message`` attribute, set with :func:`says_on_interrupt` (commands whose output is
one atomic run directory say that nothing was kept); otherwise the generic :data:`INTERRUPTED`
applies, which is true for every command since each output file is written atomically.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NoReturn, TypeVar

from hands_kernel.errors import ComputeError, DesignFailure, InputError
from hands_kernel.limits import WHOLE_LINE, arg

__all__ = [
    "EXIT_OK", "EXIT_FAILED", "EXIT_INPUT", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "INTERRUPTED",
    "make_parser", "run", "parse_ids", "add_selection", "progress_enabled", "says_on_interrupt", "interrupts",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130

#: Ctrl-C message of a command that does not say more: files it finished stay, none is partial.
INTERRUPTED = "interrupted: outputs completed before the interruption were kept; no partial file was written"


#: What a negative number looks like on the command line, exponents and inf/nan included: the
#: value of an option (``--tol-rot -1e-9``), refused by the option's own check with its reason.
#: argparse's own pattern (Python 3.11) takes ``-1e-9`` for an unknown option instead.
_NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^-(?:inf|infinity|nan)$", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER  # subparsers are made of this class too

    def error(self, message: str) -> NoReturn:  # argparse's own usage errors: one line, status 2
        if WHOLE_LINE in message:  # a limit's own line ("--top 0: must be ..."), as the library says it
            message = message.split(WHOLE_LINE, 1)[1]
        self.exit(EXIT_INPUT, f"error: {message} (see {self.prog} --help)\n")


_Command = TypeVar("_Command", bound=Callable[..., int])


def says_on_interrupt(message: str) -> Callable[[_Command], _Command]:
    """Decorator: :func:`run` prints ``message`` when the command is interrupted (Ctrl-C)."""

    def mark(func: _Command) -> _Command:
        # A function attribute, read back by run(); vars() keeps it visible to the type checker
        # as the plain dict entry it is.
        vars(func)["interrupt_message"] = message
        return func

    return mark


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An argument parser whose usage errors are one ``error:`` line and status 2."""
    return _Parser(prog=prog, description=description)


#: The interrupts noted by :func:`interrupts` while a command runs (``None`` outside it).
_noted: list[int] | None = None


@contextlib.contextmanager
def interrupts(noted: list[int] | None = None) -> Iterator[list[int]]:
    """Ctrl-C raises ``KeyboardInterrupt`` in the block, as Python's own handler does, and is
    noted (in ``noted``, yielded): an error it causes on its way (an extension module whose
    initialisation it cut short raises ``ImportError: initialization failed``) is then reported
    by :func:`run` as the interrupt it is, not as an internal error. The main thread only."""
    global _noted
    seen = noted if noted is not None else []

    def handler(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, handler) if main else None
    outer, _noted = _noted, seen
    try:
        yield seen
    finally:
        _noted = outer
        if main:
            signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)


def _interrupted() -> bool:
    return bool(_noted)


def run(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, call the chosen subcommand's ``func(args) -> int``, map errors to statuses.

    ``--debug`` (an option of the parser, when it defines one) or ``BINARY_HANDS_DEBUG=1`` shows
    the traceback of an internal error.
    """
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (one line, status 2) and --help (0): a status, not an exception
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return EXIT_INPUT
    # A command's report options (binary_hands.commands.reports) wrap it: checked before, written after.
    wrap: Callable[[Callable[[argparse.Namespace], int], argparse.Namespace], int] | None = getattr(args, "wrap", None)
    try:
        return int((wrap(func, args) if wrap is not None else func(args)) or 0)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except ComputeError as exc:  # the environment failed the computation: the message says what and where
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except DesignFailure as exc:
        print(f"FAIL: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(getattr(func, "interrupt_message", INTERRUPTED), file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:
        if _interrupted():  # an error the interrupt caused on its way (a module's initialisation cut short)
            print(getattr(func, "interrupt_message", INTERRUPTED), file=sys.stderr)
            return EXIT_INTERRUPTED
        return _failure(exc, args)


def _failure(exc: Exception, args: argparse.Namespace) -> int:
    """The status and the one line of an error that is not bad input (``run``'s last resort)."""
    if isinstance(exc, OSError):  # a read-only or full disk, a path through a regular file: one line naming the path
        where = exc.filename if exc.filename is not None else "output"
        extra = f" -> {exc.filename2}" if exc.filename2 is not None else ""
        print(f"error: {where}{extra}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    # A defect of the tool, not of the input: say so, and how to see more.
    if getattr(args, "debug", False) or os.environ.get("BINARY_HANDS_DEBUG") == "1":
        traceback.print_exception(exc)
    print(f"internal error: {exc.__class__.__name__}: {exc} (rerun with --debug for the traceback; "
          f"please report it)", file=sys.stderr)
    return EXIT_INTERNAL


def parse_ids(text: str) -> list[int]:
    """``"0,5,9"`` -> ``[0, 5, 9]``; a clear error on anything else."""
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--ids {text!r}: expected comma-separated candidate ids such as 0,5,9") from None
    if not ids:
        raise InputError(f"--ids {text!r}: no candidate id given")
    if any(i < 0 for i in ids):
        raise InputError(f"--ids {text!r}: candidate ids are non-negative")
    return ids


def add_selection(p: argparse.ArgumentParser, default: str) -> None:
    """``--ids I,J | --top K | --all``: which stored candidates a command works on (``default`` for its help)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--ids", metavar="I,J,...", default=None,
                   help="candidate ids (index in the enumeration), e.g. 0,5,9")
    g.add_argument("--top", type=arg("--top"), metavar="K", default=None, help="the K best-ranked stored candidates")
    g.add_argument("--all", action="store_true", help=f"every stored candidate (default: {default})")


def progress_enabled(args: Any) -> bool:
    """Progress bars: off under ``--no-progress`` (or ``--quiet``); otherwise on, shown on a terminal only."""
    return not (getattr(args, "no_progress", False) or getattr(args, "quiet", False))
