"""One exception hierarchy for the whole pipeline (synth, simgen, validate).

Every error a user can cause by bad input is an :class:`InputError`; the command-line
entry points print its message as one line and exit with status 2. A :class:`DesignFailure`
(a design from a run that fails a check) is one line and status 1.
"""

from __future__ import annotations

import json


class HandError(Exception):
    """Root of every error this project raises on purpose."""


class InputError(HandError, ValueError):
    """Bad input: a malformed notation, task file, option or run directory.

    The message names the problem (file, field, value) and is printed as one line.
    """


class DesignFailure(HandError):
    """A design read from a run fails a check another command relies on (it does not reach its
    task in MuJoCo, its model file is another design): the command stops before using it, with
    one line naming the candidate, and exit status 1 (a wrong design, not bad input)."""


class TopologyError(InputError):
    """A topology notation that does not parse, or a tree this method does not cover."""


class TaskError(InputError):
    """A task file that is not valid JSON, misses fields, or holds invalid poses."""


class SynthesisError(InputError):
    """A task whose synthesis cannot proceed (degenerate stage problem, unsolvable topology)."""


class ComputeError(HandError):
    """A computation that could not finish for a reason outside its input: Dask workers lost
    again and again, or none answering within the stated time. The command-line entry points
    print its message as one line and exit with status 3."""


def short_repr(value: object, limit: int = 60) -> str:
    """``value`` as it appears in a one-line message: JSON (floats exactly, by ``repr``), cut to ``limit``."""
    try:
        text = repr(value) if isinstance(value, float) else json.dumps(value)
    except (TypeError, ValueError, RecursionError):  # not JSON, or nested past the recursion limit
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."
