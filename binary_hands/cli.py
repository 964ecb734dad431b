"""The one command line, ``binary-hands COMMAND ...`` (also ``python -m binary_hands``).

Every command is registered here from its module under :mod:`binary_hands.commands`;
:func:`main` parses, runs and maps every outcome to the exit statuses of :mod:`hands_kernel.cli`
(0 pass, 1 a candidate or check failed, 2 bad input, 3 internal error, 130 interrupted).
``python -m synth``, ``python -m simgen`` and ``python -m validate`` are aliases kept for scripts
written against the stage commands (:func:`alias_main`).
"""

from __future__ import annotations

# Only what Python has loaded before any code of ours runs: main() installs the Ctrl-C handling
# before the rest is imported, so an interrupt while the tool starts is one line and status 130.
import signal
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import argparse

__all__ = ["main", "build_parser", "alias_main", "COMMANDS"]

#: The subcommands, in the order ``--help`` lists them (a test keeps the README's list in sync).
COMMANDS = ("task", "topology", "types", "solve", "export", "paper", "models", "embody", "replay", "run",
            "regress", "physics", "cad", "tolerance", "sweep", "design", "inspect", "screenshot", "plot", "bench")


def build_parser(prog: str = "binary-hands") -> argparse.ArgumentParser:
    from binary_hands import __version__
    from binary_hands.commands import (
        bench,
        cad,
        design,
        embody,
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
    from hands_kernel import cli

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
    embody.add_parser(sub)
    validate_commands.add_parsers(sub)  # replay, run, regress
    physics.add_parser(sub)
    cad.add_parser(sub)
    tolerance.add_parser(sub)
    sweep.add_parser(sub)
    design.add_parser(sub)
    recording.add_parsers(sub)  # inspect, screenshot, plot
    bench.add_parser(sub)
    return parser


#: Printed when Ctrl-C comes while the tool starts (its modules load): nothing was written yet.
STARTING_INTERRUPTED = "interrupted while starting: nothing was written"


def main(argv: Sequence[str] | None = None, prog: str = "binary-hands") -> int:
    """Run ``argv`` (default ``sys.argv[1:]``) and return the exit status; never raises SystemExit.

    Ctrl-C at any moment, the loading of the modules included, ends the command with one line
    and status 130 (:func:`hands_kernel.cli.interrupts`, installed before anything is imported).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    noted: list[int] = []

    def starting(signum, frame):  # until the handler of hands_kernel.cli takes over
        noted.append(signum)
        raise KeyboardInterrupt

    main_thread = _in_main_thread()
    previous = signal.signal(signal.SIGINT, starting) if main_thread else None
    try:
        try:
            from binary_hands import check_validate_package
            from hands_kernel import cli

            check_validate_package()
            parser = build_parser(prog)
        except ImportError as exc:
            if noted:  # an extension module's initialisation cut short by the interrupt
                raise KeyboardInterrupt from None
            print(f"internal error: {exc}", file=sys.stderr)
            return 3
        with cli.interrupts(noted):
            return cli.run(parser, args)
    except KeyboardInterrupt:
        print(STARTING_INTERRUPTED, file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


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
