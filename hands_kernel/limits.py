"""The one table of limits on every size and value a user gives (docs/CONVENTIONS.md, Section 14).

Every option and input size is checked here before any work starts, by the command-line
parsers (:func:`arg`, an argparse ``type``) and by the library functions behind them
(:func:`check`), with one :class:`~hands_kernel.errors.InputError` line naming the option,
the value and the accepted range. Values whose cost depends on the task (candidates kept,
Monte Carlo samples, stage tables, simulation steps) are estimated by the stage that pays it
and refused with the estimate when it exceeds :data:`MEMORY_BUDGET` (:func:`check_memory`)
or a step count (:func:`check_cost`): ``--samples 1e12 needs 9.3 PiB``.

Why each bound is where it is stands in its row (:data:`LIMITS`); the table in
CONVENTIONS.md is :func:`markdown_table` (a test keeps them equal).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from dataclasses import dataclass

from hands_kernel.errors import InputError

__all__ = ["Limit", "LIMITS", "MEMORY_BUDGET", "WORKER_MEMORY", "MAX_TASK_BYTES", "MAX_JSON_BYTES",
           "MAX_PHYSICS_STEPS", "check", "arg", "check_memory", "check_cost", "format_bytes",
           "machine_memory", "markdown_table", "nonempty_path"]

#: Memory one process of the tool may plan to use (bytes): values whose estimated cost exceeds it
#: are refused before the work starts. 2 GiB fits a laptop running several commands and CI's
#: runners; every built-in example and the s = 6 streamed solve stay well inside it.
MEMORY_BUDGET = 2 << 30
#: Resident memory of one local Dask worker process with the tool's modules imported (numpy,
#: MuJoCo, distributed; measured at 150-220 MB on the s = 5 solve), rounded up.
WORKER_MEMORY = 256 << 20
#: Largest task file read (bytes): a task of 8192 fingertips with 100 positions each, every
#: number written with 17 digits, is about 60 MB.
MAX_TASK_BYTES = 64 << 20
#: Largest other JSON file read (reports, manifests, specs): validation.json lists at most 512
#: candidates and a manifest one line per file; 256 MiB is far above both.
MAX_JSON_BYTES = 256 << 20
#: Most MuJoCo steps of one candidate's actuated replay: about a minute of simulation at the
#: step rate of a 64-joint hand.
MAX_PHYSICS_STEPS = 20_000_000

#: The largest magnitude of a number in a task (synth.task.MAX_MAGNITUDE): lengths and
#: tolerances in task units are bounded by it too.
_MAGNITUDE = 1e50


@dataclass(frozen=True)
class Limit:
    """Accepted values of one option or input size.

    ``lo``/``hi``: bounds (``None``: none); ``lo_open``/``hi_open``: that bound itself refused;
    ``integer``: whole numbers only; ``cost``: also checked against an estimate (memory or steps),
    stated in ``why``.
    """

    name: str
    lo: float | None
    hi: float | None
    unit: str
    why: str
    integer: bool = False
    lo_open: bool = False
    cost: str = ""
    hi_open: bool = False

    def accepted(self) -> str:
        """The accepted range as the table writes it: ``0 < v <= 1e+05``, ``integer v >= 1``."""
        lo = "" if self.lo is None else f"{_num(self.lo)} {'<' if self.lo_open else '<='} "
        hi = "" if self.hi is None else f" {'<' if self.hi_open else '<='} {_num(self.hi)}"
        return f"{'integer ' if self.integer else ''}{lo}v{hi}" if lo or hi else \
            ("any integer" if self.integer else "any finite number")

    def check(self, value: object, name: str | None = None) -> float | int:
        """``value`` (a string from the command line or a number) as a checked int or float."""
        shown = name or self.name
        v = _parse(value, self.integer, shown)
        if (self.lo is None or (v > self.lo if self.lo_open else v >= self.lo)) and \
                (self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)):
            return v
        words = []
        if self.lo is not None and not (self.lo == 0 and self.lo_open):
            words.append(f"{'above' if self.lo_open else 'at least'} {_num(self.lo)}")
        if self.hi is not None:
            words.append(f"{'below' if self.hi_open else 'at most'} {_num(self.hi)}")
        kind = ("a positive " if self.lo == 0 and self.lo_open else "an " if self.integer else "a ") + \
            ("integer" if self.integer else "number")
        unit = f" {self.unit}" if self.unit and not self.unit.startswith("(") and not self.integer else ""
        raise InputError(f"{shown} {_show(value)}: must be {kind}"
                         + (f", {' and '.join(words)}{unit}" if words else ""))


def _num(x: float) -> str:
    if isinstance(x, int):
        return str(x)
    if x == math.pi:
        return "pi"
    if float(x).is_integer() and abs(x) < 1e7:
        return str(int(x))
    return f"{x:g}"


def _show(value: object) -> str:
    text = value if isinstance(value, str) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _parse(value: object, integer: bool, name: str) -> float | int:
    if isinstance(value, bool):
        raise InputError(f"{name} {value!r}: expected a number")
    if isinstance(value, str):
        text = value.strip()
        # int() and float() read any Unicode digit ("\u0664" is 4); a number on the command line
        # or in a file is written in ASCII.
        if not text or not text.isascii():
            raise InputError(f"{name} {_show(value)}: expected a number written with ASCII digits")
        try:
            v: float | int = int(text) if integer else float(text)
        except ValueError:
            try:
                f = float(text)
            except ValueError:
                raise InputError(f"{name} {_show(value)}: expected {'an integer' if integer else 'a number'}") \
                    from None
            if not integer:
                raise InputError(f"{name} {_show(value)}: expected a number") from None
            if not (math.isfinite(f) and f.is_integer()):
                raise InputError(f"{name} {_show(value)}: expected an integer") from None
            v = int(f)
    elif isinstance(value, int) or (hasattr(value, "dtype") and value.dtype.kind in "iu"):
        v = int(value)  # type: ignore[call-overload]
        if not integer:
            v = float(v)
    else:
        try:
            f = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise InputError(f"{name} {_show(value)}: expected a number") from None
        if integer:
            if not (math.isfinite(f) and f.is_integer()):
                raise InputError(f"{name} {_show(value)}: expected an integer")
            v = int(f)
        else:
            v = f
    if not integer and not math.isfinite(v):
        raise InputError(f"{name} {_show(value)}: must be a finite number")
    return v


_L = "x L"  # a fraction of the task's length scale

LIMITS: dict[str, Limit] = {lim.name: lim for lim in (
    Limit("s", 0, None, "stages", integer=True, cost="memory",
          why="splitting stages of a hand: the stage tables below the first split (all their designs) must fit "
              "the memory budget; binary hands fit up to s = 6 (s = 7 needs terabytes)"),
    Limit("--top", 1, None, "candidates", integer=True, cost="memory",
          why="candidates kept (solve, run, replay, tolerance): their arrays must fit the memory budget"),
    Limit("--limit", 1, None, "candidates", integer=True, cost="memory",
          why="candidates enumerated and kept: their arrays must fit the memory budget"),
    Limit("--workers", 1, 256, "processes", integer=True, cost="memory",
          why="local Dask worker processes: each takes about 256 MiB, and all of them must fit the machine's "
              "memory; more workers than CPUs buys nothing"),
    Limit("--samples", 1, None, "samples", integer=True, cost="memory",
          why="Monte Carlo samples per candidate: every sample's design and errors are held at once and must "
              "fit the memory budget"),
    Limit("--seed", 0, 2 ** 63 - 1, "", integer=True, why="random seed (numpy's SeedSequence entropy)"),
    Limit("--fingertips", 1, 256, "fingertips", integer=True,
          why="fingertips of the trees types lists: the largest tree the solvability report takes (within "
              "--max-joints far fewer are reached)"),
    Limit("types --positions", 2, None, "positions", integer=True,
          why="positions the trees types lists are solvable for: with B fingertips Eq. (2) reaches at most "
              "24 B - 3 (checked there)"),
    Limit("--max-joints", 1, 16, "joints", integer=True,
          why="largest tree types enumerates: 16 joints are 51,901 trees of 8 fingertips (about 20 s); 18 "
              "would be 349,703 of 9"),
    Limit("task --positions", 3, 1000, "positions", integer=True,
          why="positions per fingertip of a generated task: three are synthesised exactly, more are fitted; "
              "1000 over-determine a fit hundreds of times"),
    Limit("--pre-designed", 0, 4096, "joint pairs", integer=True,
          why="pre-designed joint pairs of a random task: at most the topology's splits and its wrist "
              "(checked there)"),
    Limit("design --top", 1, 65_536, "designs", integer=True,
          why="designs of each hand type given models and physics checks by design (as --models-top)"),
    Limit("--search-seed", 0, 2 ** 63 - 1, "", integer=True, why="the embodiment search's random seed, as --seed"),
    Limit("--frames", 1, 10_000, "frames per segment", integer=True,
          why="frames of the smooth motion between two task positions: 10,000 already move a joint by at "
              "most 0.03 degrees per frame"),
    Limit("--motion-top", 0, None, "candidates", integer=True,
          why="candidates whose smooth motion is replayed (at most the run's candidates)"),
    Limit("--record-top", 0, None, "candidates", integer=True, cost="memory",
          why="candidates recorded: their traces (every frame's poses) must fit the memory budget"),
    Limit("--models-top", 0, 65_536, "models", integer=True,
          why="model files written by run: the largest materialised run (s = 4) has 65,536 candidates"),
    Limit("--duration", 0, 3600, "s", lo_open=True, cost="steps",
          why="seconds of the actuated motion through the task positions (absent: the fastest the actuators "
              "allow); with --settle at most 2e7 MuJoCo steps per candidate (about a minute)"),
    Limit("--stall-timeout", 0, 86_400, "s", lo_open=True,
          why="a distributed solve ends with one line when its workers answer nothing this long; a day "
              "outlasts any s = 6 solve"),
    Limit("--settle", 0, 600, "s", lo_open=True, cost="steps",
          why="hold at each task position (physics); counted in the same step limit"),
    Limit("--density", 0, 1e5, "kg/m^3", lo_open=True,
          why="part density: the densest element (osmium) is 22,590 kg/m^3"),
    Limit("--payload", 0, 1e4, "kg", why="point mass at each fingertip: 10 tonnes is far beyond any hand"),
    Limit("--link-radius", 0, 1, _L, lo_open=True, why="link radius: a link as thick as the hand is large"),
    Limit("--housing-radius", 0, 1, _L, lo_open=True, why="joint housing radius, as --link-radius"),
    Limit("--palm-radius", 0, 1, _L, lo_open=True, why="palm node radius, as --link-radius"),
    Limit("--min-housing", 0, 100, "housing radii", lo_open=True,
          why="shortest housing between its end centres: 100 radii is a rod, not a bearing"),
    Limit("--reach", 0, 10, _L, lo_open=True,
          why="how far the embodiment search moves an attachment along its axis: 10 L is five hands away"),
    Limit("--max-link-length", 0, 100, _L, lo_open=True, why="longest link the embodiment search may build"),
    Limit("--max-mass", 0, 1e4, "kg", lo_open=True, why="heaviest hand the embodiment search may build"),
    Limit("--work", 1, 10 ** 11, "pair distances", integer=True,
          why="the embodiment search's budget per design: 1e11 is about a day of one core"),
    Limit("--time-budget", 0, 86_400, "s", lo_open=True, why="seconds per design of the embodiment search (a day)"),
    Limit("--baseline-seconds", 0, 86_400, "s", lo_open=True,
          why="seconds per design of bench embody's combinatorial baseline (a day)"),
    Limit("--safety-factor", 1, 100, "", why="actuator stall torque over the torque needed (at least 1)"),
    Limit("--speed-fraction", 0, 1, "", lo_open=True, hi_open=True,
          why="share of an actuator's no-load speed the fastest motion may use (below 1: no torque is left there)"),
    Limit("--horizon", 0, 10, _L, lo_open=True,
          why="clearance horizon: pairs farther apart than 10 L cannot be on one hand"),
    Limit("--gravity", -_MAGNITUDE, _MAGNITUDE, "(direction)",
          why="each component of the gravity direction (not all 0); normalised"),
    Limit("--tol-pos", 0, _MAGNITUDE, "task units", lo_open=True,
          why="position tolerance (replay, run, physics), in the task's unit"),
    Limit("--tol-rot", 0, math.pi, "rad", lo_open=True, why="orientation tolerance: no rotation exceeds pi"),
    Limit("--tol-fit", 0, _MAGNITUDE, "(relative)", lo_open=True, why="fit tolerance relative to L"),
    Limit("--axis-angle", 0, math.pi, "rad", why="std of the axis tilts (tolerance)"),
    Limit("--joint-angle", 0, math.pi, "rad", why="std of the joint-angle errors (tolerance)"),
    Limit("--axis-offset", 0, _MAGNITUDE, "task units", why="std of the axis shifts (tolerance)"),
    Limit("--budget-pos", 0, _MAGNITUDE, "task units", lo_open=True, why="position budget of the p95 (tolerance)"),
    Limit("--budget-rot", 0, math.pi, "rad", lo_open=True, why="orientation budget of the p95 (tolerance)"),
    Limit("--bore", 0, 1, "housing radii", lo_open=True, hi_open=True,
          why="cad's shaft bore as a fraction of each housing's radius (a bore as wide as the housing leaves "
              "nothing); with the print tolerance it must stay below every housing's radius"),
    Limit("--bore mm", 0, 1000, "mm", lo_open=True,
          why="cad's shaft bore given as a diameter (--bore 3mm); below every housing's diameter, checked per design"),
    Limit("--joint-clearance", 0, 10, "mm", lo_open=True,
          why="cad's gap between a parent's part and its child's housing: 10 mm is no longer a joint"),
    Limit("--print-tolerance", 0, 5, "mm", lo_open=True,
          why="cad's growth of bores and pockets for the printer: 5 mm is beyond any printer's error"),
    Limit("--factor", 1, 1e12, "", why="growth of a residual accepted by inspect A B"),
    Limit("--model", 0, None, "", integer=True, why="candidate id whose model screenshot renders"),
    Limit("screenshot --time", 0, 1e9, "s", why="replay time shown (past the end shows the last frame)"),
    Limit("screenshot --settle", 0, 600, "s", lo_open=True, why="seconds given to the viewer to draw"),
    Limit("task file", 0, MAX_TASK_BYTES, "bytes",
          why="size of a task file; it must be a regular file (a FIFO or a device is refused unread)"),
    Limit("JSON file", 0, MAX_JSON_BYTES, "bytes",
          why="size of any other JSON file read (reports, manifests, sweep specs); regular files only"),
    Limit("memory", 0, MEMORY_BUDGET, "bytes",
          why="the memory budget of one process: every cost estimate above is checked against it"),
)}


def check(name: str, value: object, shown: str | None = None) -> float | int:
    """``value`` of option ``name`` (a row of :data:`LIMITS`; ``"screenshot --time"`` is shown as
    ``--time``) checked against its row."""
    return LIMITS[name].check(value, shown or name.split(" ")[-1])


def arg(name: str) -> Callable[[str], float | int]:
    """An argparse ``type`` for option ``name``: usage errors are one line and status 2."""
    flag = name.split(" ")[-1]

    def parse(text: str) -> float | int:
        try:
            return check(name, text)
        except InputError as exc:
            # The whole line, marked: argparse would prefix "argument --name:", and
            # hands_kernel.cli's parser prints the line as the library writes it instead.
            raise argparse.ArgumentTypeError(f"{WHOLE_LINE}{exc}") from None

    parse.__name__ = flag.lstrip("-").replace("-", "_")  # argparse names the type in some messages
    return parse


#: Marks an argparse type error whose message is the whole line (hands_kernel.cli strips
#: argparse's "argument --name:" before it).
WHOLE_LINE = "\x00"


def nonempty_path(text: str) -> str:
    """An argparse ``type`` for a path: the empty string names no file (it would mean the current directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path: name a file or directory")
    return text


def format_bytes(n: float) -> str:
    """``n`` bytes as ``9.3 PiB``, ``512 MiB``, ``40 KiB``."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if n < 1024 or unit == "EiB":
            return f"{n:.0f} {unit}" if unit == "B" or n >= 100 else f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_memory(what: str, nbytes: float, budget: float = MEMORY_BUDGET, within: str = "the memory budget",
                 purpose: str = "") -> None:
    """Refuse ``what`` (``"--samples 1000000000000"``) when its estimated ``nbytes`` exceed ``budget``;
    ``purpose``: what the memory is for (``"for its stage tables"``)."""
    if not nbytes <= budget:
        raise InputError(f"{what} needs {format_bytes(nbytes)}{' ' + purpose if purpose else ''} ({within} is "
                         f"{format_bytes(budget)}; docs/CONVENTIONS.md, limits)")


class CostError(InputError):
    """An input whose estimated cost (steps, files, bytes) is over its limit: bad input, exit 2."""


def check_cost(what: str, amount: float, limit: float, unit: str) -> None:
    """Refuse ``what`` when its estimated ``amount`` of ``unit`` (steps, files) exceeds ``limit``."""
    if not amount <= limit:
        raise CostError(f"{what} needs {amount:.3g} {unit} (limit {limit:.3g}; docs/CONVENTIONS.md, limits)")


def machine_memory() -> int:
    """Physical memory of this machine in bytes (the budget itself where it cannot be read)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return MEMORY_BUDGET


def markdown_table() -> str:
    """The limits as the Markdown table of docs/CONVENTIONS.md (Section 14)."""
    rows = ["| value | accepted | unit | why |", "| --- | --- | --- | --- |"]
    for lim in LIMITS.values():
        cost = {"memory": "; estimate within the memory budget", "steps": "; estimate within the step limit"}
        rows.append(f"| `{lim.name}` | {lim.accepted()}{cost.get(lim.cost, '')} | {lim.unit} | {lim.why} |")
    return "\n".join(rows)
