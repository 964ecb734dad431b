"""The report options every command shares: ``--junit FILE`` and ``--json``, in one place.

A command registers them with :func:`add_junit` / :func:`add_json`; :func:`hands_kernel.cli.run`
then runs it through :func:`_wrapped`, which

- checks ``--junit FILE`` before the command works (a folder, a link, a file the tool did not
  write, a missing folder: one line, status 2, nothing written),
- under ``--json`` sends everything the command prints to stderr and prints exactly one JSON
  object on stdout (what the command gave :func:`give_json`),
- after the command (status 0 or 1, unchanged; a design refused before any check, status 1,
  is one ``error`` case) writes the JUnit file through
  :class:`hands_kernel.outputs.Outputs`, built by :mod:`validate.junit` from the run's result
  files (or from the suites the command gave :func:`give_suites`: regress, sweep).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from hands_kernel.errors import DesignFailure, InputError
from hands_kernel.limits import nonempty_path

__all__ = ["add_junit", "add_json", "give_json", "give_suites", "give_run", "check_junit", "write_junit"]


def add_junit(p: argparse.ArgumentParser, checks: Iterable[str] | None = None) -> None:
    """``--junit FILE``: one test case per candidate and check of ``checks`` (``None``: every check
    whose result file the run directory holds; see :data:`validate.junit.CHECKS`)."""
    from validate.junit import CHECKS

    named = "every check the run holds (" + ", ".join(CHECKS) + ")" if checks is None else ", ".join(checks)
    p.add_argument("--junit", metavar="FILE", default=None, type=lambda t: Path(nonempty_path(t)),
                   help=f"also write a JUnit XML report: one test case per candidate and check ({named}); "
                        "the folder must exist; the exit status is unchanged")
    p.set_defaults(junit_checks=None if checks is None else tuple(checks), wrap=_wrapped)


def add_json(p: argparse.ArgumentParser) -> None:
    """``--json``: exactly one JSON object on stdout, everything else on stderr."""
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout (the tables and progress go to stderr)")
    p.set_defaults(wrap=_wrapped)


def give_json(args: argparse.Namespace, obj: dict) -> None:
    """The command's result for ``--json``."""
    args.json_result = obj


def give_suites(args: argparse.Namespace, suites: Sequence[Any]) -> None:
    """The command's own JUnit suites (:class:`validate.junit.Suite`), where it has no one run directory."""
    args.junit_suites = list(suites)


def give_run(args: argparse.Namespace, run_dir: str | Path) -> None:
    """The run directory the command wrote (``run``: its final name), read for the JUnit file."""
    args.junit_run = str(run_dir)


def check_junit(path: Path) -> None:
    """Refuse ``--junit path`` before any work, creating nothing (see the module docstring)."""
    from hands_kernel.outputs import Outputs

    folder = path.parent
    if os.path.isdir(path) and not os.path.islink(path):
        raise InputError(f"--junit {path}: is a folder; name the XML file to write (nothing was written)")
    if not os.path.lexists(folder):
        raise InputError(f"--junit {path}: folder {folder} does not exist; create it first (nothing was written)")
    if not os.path.isdir(folder):
        raise InputError(f"--junit {path}: {folder} is not a folder (nothing was written)")
    Outputs.into(folder).check(path)


def write_junit(path: Path, suites: Sequence[Any]) -> Path:
    """Write the JUnit file of ``suites``, as every output is written (atomically, in the manifest)."""
    from hands_kernel.outputs import Outputs
    from validate.junit import junit_xml

    with Outputs.into(path.parent) as out:
        return out.write_text(path, junit_xml(suites))


def _suites(args: argparse.Namespace) -> list:
    from validate.junit import run_suite

    given = getattr(args, "junit_suites", None)
    if given is not None:
        return given
    run = getattr(args, "junit_run", None) or getattr(args, "run_dir", None)
    if run is None:  # a command registered --junit without saying what it judged: the tool's defect
        raise RuntimeError("--junit: the command gave no run directory and no suites")
    return [run_suite(run, checks=getattr(args, "junit_checks", None))]


def _refused(args: argparse.Namespace, exc: Exception) -> Any:
    """The suite of a command that failed its designs before checking them (status 1): one error case."""
    from validate.junit import Suite, single_case

    run = getattr(args, "junit_run", None) or getattr(args, "run_dir", None)
    return Suite(Path(run).name if run else "binary-hands", [single_case("design", "design", error=str(exc))])


def _wrapped(func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    junit: Path | None = getattr(args, "junit", None)
    as_json = bool(getattr(args, "json", False))
    if junit is not None:
        check_junit(junit)
    refused: DesignFailure | None = None
    with contextlib.redirect_stdout(sys.stderr) if as_json else contextlib.nullcontext():
        try:
            status = int(func(args) or 0)
        except DesignFailure as exc:  # status 1 before any check ran: the reports say why
            refused, status = exc, 1
        if junit is not None and status in (0, 1):
            write_junit(junit, [_refused(args, refused)] if refused is not None else _suites(args))
            print(f"junit: {junit}")
    if as_json:
        obj = {"passed": False, "refused": str(refused)} if refused is not None else getattr(args, "json_result", None)
        if obj is None:
            raise RuntimeError("--json: the command gave no result")
        print(json.dumps(_plain(obj), allow_nan=False))
    if refused is not None:
        raise refused  # its one line and status 1, as without the options
    return status


def _plain(x: Any) -> Any:
    """``x`` as strict JSON has it: numpy scalars and arrays as numbers and lists, paths as
    strings, a number that is not finite (a figure not measured) as null."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "tolist"):
        return _plain(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x
