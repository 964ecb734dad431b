"""The one command line, ``binary-hands COMMAND ...`` (also ``python -m binary_hands``).

Every command is registered here from its module under :mod:`binary_hands.commands`;
:func:`main` parses, runs and maps every outcome to the exit statuses of :mod:`hands_kernel.cli`
(0 pass, 1 a candidate or check failed, 2 bad input, 3 internal error, 130 interrupted).
``python -m synth``, ``python -m simgen`` and ``python -m validate`` are aliases kept for scripts
written against the stage commands (:func:`alias_main`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from binary_hands import __version__
from hands_kernel import cli

__all__ = ["main", "build_parser", "alias_main", "COMMANDS"]

#: The subcommands, in the order ``--help`` lists them (a test keeps the README's list in sync).
COMMANDS = ("task", "topology", "types", "solve", "export", "paper", "models", "replay", "run", "regress", "physics",
            "tolerance", "sweep", "design", "inspect", "screenshot", "plot", "bench")


def build_parser(prog: str = "binary-hands") -> argparse.ArgumentParser:
    from binary_hands.commands import (
        bench,
        design,
        export,
        models,
        paper,
        physics,
        recording,
        solve,
        sweep,
        task,
        tolerance,
        topology,
        types,
    )
    from binary_hands.commands import validate as validate_commands

    parser = cli.make_parser(prog, "Exact synthesis of wristed binary robot hands, validated in MuJoCo: "
                                   "task -> solve -> models -> replay/physics/tolerance -> recordings.")
    parser.add_argument("--version", action="version", version=f"binary-hands {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an internal error (status 3)")
    sub = parser.add_subparsers(metavar="COMMAND")
    task.add_parser(sub)
    topology.add_parser(sub)
    types.add_parser(sub)
    solve.add_parser(sub)
    export.add_parser(sub)
    paper.add_parser(sub)
    models.add_parser(sub)
    validate_commands.add_parsers(sub)  # replay, run, regress
    physics.add_parser(sub)
    tolerance.add_parser(sub)
    sweep.add_parser(sub)
    design.add_parser(sub)
    recording.add_parsers(sub)  # inspect, screenshot, plot
    bench.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "binary-hands") -> int:
    """Run ``argv`` (default ``sys.argv[1:]``) and return the exit status; never raises SystemExit."""
    return cli.run(build_parser(prog), list(sys.argv[1:] if argv is None else argv))


def alias_main(stage: str, argv: Sequence[str] | None = None) -> int:
    """``python -m synth|simgen|validate ...``: the same commands under the stage's name.

    ``python -m simgen RUN`` is ``models RUN`` and ``python -m simgen bench`` is ``bench models``;
    ``python -m validate bench`` without a target is ``bench replay``.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if stage == "simgen" and args[:1] not in (["bench"], ["--help"], ["-h"], ["--version"]):
        args = ["models", *args]
    elif stage == "simgen" and args[:1] == ["bench"]:
        args = ["bench", "models", *args[1:]]
    elif stage == "validate" and args[:1] == ["bench"] and (len(args) == 1 or args[1].startswith("-")):
        args = ["bench", "replay", *args[1:]]
    return main(args, prog=f"python -m {stage}")
