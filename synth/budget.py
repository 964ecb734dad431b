"""The memory budget of a streamed top-K search (``binary-hands solve --top K --memory-budget SIZE``).

The budget is the peak resident memory one process may reach: the whole process (interpreter,
libraries, the sub-design tables every process of the search builds) plus what the search holds
and its transients. What grows with the task is sized from what is left after the tables
(:func:`limits`), never from counts alone:

- the designs of the two sides held at once (a block of each side, :meth:`synth.sides.SidePlan.blocks`):
  when a side's designs within the threshold do not fit, the search pairs blocks of them, one
  block pair at a time (more passes, each over fewer designs);
- the first-split pairs one step scans at once (:func:`synth.stream.step`).

- the first-split pairs solved in one batch, and the sub-design pairs solved in one chunk of a side.

The bytes per item are measured figures of this code, rounded up; ``bench scale`` checks the
peak RSS against the budget on random and clustered tasks.
"""

from __future__ import annotations

import os
import re
import resource
import sys
from dataclasses import dataclass

from hands_kernel.errors import InputError
from hands_kernel.limits import MEMORY_BUDGET

__all__ = ["DEFAULT_BUDGET", "Limits", "limits", "parse_size", "format_size", "current_rss", "tables_bytes",
           "check_room"]

#: Default budget per process: the tool's one memory budget (hands_kernel.limits, 2 GiB: what a
#: laptop or a CI runner spares per worker).
DEFAULT_BUDGET = MEMORY_BUDGET

# Bytes per item, measured on s = 6 tasks with tracemalloc (numpy's allocations; synth.stream,
# synth.sides), rounded up by about a quarter.
#: A side design held by the search: own lines, angles, chain, state, numbers (430 B), its share
#: of the schedule (30 B, 64 B while sorting), and the second copy a join of parts makes while
#: concatenating them (850 B at the peak).
BYTES_PER_HELD_DESIGN = 1100
#: A first-split pair scanned by a step: its rows and columns, the joined states and bound of the
#: pair, their sort (300 B at the peak).
BYTES_PER_SCANNED_PAIR = 400
#: A first-split pair solved in a batch: its 4 candidates' lines, chains, states and verification
#: (18 KB at the peak).
BYTES_PER_SOLVED_PAIR = 22 << 10
#: A sub-design pair solved while filtering a side: the RR stage, chains and states (5.5 KB).
BYTES_PER_SIDE_PAIR = 7 << 10
#: Left aside for the interpreter's own growth and what the numbers above do not count.
RESERVE = 32 << 20
#: Smallest room left for the search itself, below which a budget cannot work.
MIN_ROOM = 32 << 20
#: Shares of the room: the held side designs; a batch (or, while a side is being solved, its
#: chunk); a step's scan (held while its batches are solved). The sides are built before the
#: pairs are scanned, so a chunk and a batch are never held at once.
SIDES_SHARE, WORK_SHARE, SCAN_SHARE = 0.5, 0.35, 0.15
#: Bounds of the derived sizes: below, steps and chunks would be all overhead; above, nothing
#: is gained (a batch or a chunk of this size takes about a second).
BATCH_PAIRS = (64, 1 << 14)
SIDE_PAIRS = (256, 1 << 15)
SCAN_PAIRS = (1 << 12, 1 << 22)

_UNITS = {"": 1, "B": 1, "K": 1 << 10, "KB": 1 << 10, "KIB": 1 << 10, "M": 1 << 20, "MB": 1 << 20,
          "MIB": 1 << 20, "G": 1 << 30, "GB": 1 << 30, "GIB": 1 << 30, "T": 1 << 40, "TB": 1 << 40, "TIB": 1 << 40}


def parse_size(text: str, what: str = "--memory-budget") -> int:
    """``"2G"``, ``"512MB"``, ``"1.5GiB"``, ``"3000000000"`` -> bytes (binary units: 1 G = 2^30 B)."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*([A-Za-z]*)\s*", str(text))
    unit = m.group(2).upper() if m else None
    if m is None or unit not in _UNITS:
        raise InputError(f"{what} {text!r}: not a size (write e.g. 2G, 512M or a number of bytes)")
    value = float(m.group(1)) * _UNITS[unit]
    if not value >= 1 or value > 1 << 60:
        raise InputError(f"{what} {text!r}: must be at least one byte and at most 2^60")
    return int(value)


def format_size(n: float) -> str:
    for unit, f in (("GB", 1 << 30), ("MB", 1 << 20), ("KB", 1 << 10)):
        if abs(n) >= f:
            return f"{n / f:.3g} {unit}"
    return f"{int(n)} B"


def current_rss() -> int:
    """This process's resident memory now, in bytes (Linux: /proc; elsewhere its peak so far)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak if sys.platform == "darwin" else peak * 1024


@dataclass(frozen=True)
class Limits:
    """What a search may hold at once: side designs (both sides' blocks together), the pairs one
    step scans, the first-split pairs solved in one batch and the sub-design pairs solved in one
    chunk of a side."""

    side_designs: int
    scan_pairs: int
    batch_pairs: int = BATCH_PAIRS[1]
    side_pairs: int = SIDE_PAIRS[1]

    def __post_init__(self):
        if min(self.side_designs, self.scan_pairs, self.batch_pairs, self.side_pairs) < 1:
            raise ValueError("limits must be positive")

    def as_dict(self) -> dict:
        return {"side_designs": self.side_designs, "scan_pairs": self.scan_pairs, "batch_pairs": self.batch_pairs,
                "side_pairs": self.side_pairs}


def tables_bytes(hs) -> int:
    """The sub-design tables a streamed search builds in every process (all the stage tables
    below the two sides), counted before any is solved: lines, angles, chains, status and error
    per row, and one state per row (the largest: ``size``'s box)."""
    from synth.tables import design_count

    total = 0
    kids = hs.topology.children[0]
    stack = [e for k in kids for e in hs.topology.children[k - 1]]
    while stack:
        e = stack.pop()
        n = design_count(hs.topology, hs.fixed, e)
        js = 0
        inner = list(hs.topology.children[e - 1])
        while inner:
            f = inner.pop()
            js += len(hs.topology.edge_joint_indices(f))
            inner.extend(hs.topology.children[f - 1])
        total += n * 8 * (js * 6 + 3 * js + 24 + 2 + 6)
        stack.extend(hs.topology.children[e - 1])
    return total


def check_room(budget: int, needed: int, what: str) -> None:
    """Refuse a budget below what the search needs before it starts (the user's option cannot work)."""
    if needed + MIN_ROOM > budget:
        raise InputError(f"--memory-budget {format_size(budget)}: too small for this hand: {what} take "
                         f"{format_size(needed)} per process, and the search needs {format_size(MIN_ROOM)} more; "
                         f"give at least {format_size(needed + MIN_ROOM)}")


def limits(budget: int, rss: int | None = None, copies: int = 1) -> Limits:
    """The limits of a search in a process now at ``rss`` bytes (default: measured), whose sub-design
    tables are built, under ``budget`` bytes. ``copies``: the sides' copies a process holds while
    they are joined beyond this process's own (a Dask worker receives the other workers' parts)."""
    rss = current_rss() if rss is None else rss
    check_room(budget, rss + RESERVE, "the process with its sub-design tables")
    room = budget - rss - RESERVE

    def sized(share: float, per: int, lo_hi: tuple[int, int]) -> int:
        return min(lo_hi[1], max(lo_hi[0], int(room * share) // per))

    return Limits(side_designs=max(1, int(room * SIDES_SHARE) // (BYTES_PER_HELD_DESIGN * copies)),
                  scan_pairs=sized(SCAN_SHARE, BYTES_PER_SCANNED_PAIR, SCAN_PAIRS),
                  batch_pairs=sized(WORK_SHARE, BYTES_PER_SOLVED_PAIR, BATCH_PAIRS),
                  side_pairs=sized(WORK_SHARE, BYTES_PER_SIDE_PAIR, SIDE_PAIRS))
