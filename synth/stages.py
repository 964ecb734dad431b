"""The RR stages of a hand's synthesis and what each solved: problems, statuses, IK errors.

A stage is solved once per batch of rows (a table, a batch of first-split pairs); its counts
add up across batches, forked parts and Dask workers (:meth:`Stage.add`), in one order of the
statuses whatever the split.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from synth.rr import Status

__all__ = ["Stage", "merge_counts"]


@dataclass
class Stage:
    """One RR stage: the vertex at the end of ``edge`` with child edges ``a``, ``b``.

    ``depth``: 1 for the first split (end of the wrist edge), 2 for the next, ...; the wrist
    itself is depth 0 with ``joints = (0, 1)``.
    """

    depth: int
    edge: int
    joints: tuple[int, int]
    fingertips: tuple[int, int]  # 0-based fingertip indices used for the two chains (wrist: one)
    fixed: bool = False
    problems: int = 0
    status_counts: dict = field(default_factory=dict)
    ik_position_error: float = 0.0
    ik_orientation_error: float = 0.0

    def add(self, other: Stage) -> None:
        """Count in ``other``: the same stage solved for other rows (a worker's or a forked part's)."""
        self.problems += other.problems
        self.status_counts = _sum_counts(self.status_counts, other.status_counts)
        self.ik_position_error = max(self.ik_position_error, other.ik_position_error)
        self.ik_orientation_error = max(self.ik_orientation_error, other.ik_orientation_error)

    def describe(self) -> str:
        tips = " and ".join(str(f + 1) for f in dict.fromkeys(self.fingertips))
        what = "wrist" if self.depth == 0 else f"splitting stage {self.depth}"
        return f"{what} (joints {self.joints[0]}, {self.joints[1]}; fingertip{'s' if ' and ' in tips else ''} {tips})"


def merge_counts(counts: dict, status) -> dict:
    """``counts`` (status name -> count) with the statuses ``status`` of more problems counted in."""
    vals, n = np.unique(np.asarray(status), return_counts=True)
    return _sum_counts(counts, {Status(int(v)).name: int(c) for v, c in zip(vals, n)})


def _sum_counts(a: dict, b: dict) -> dict:
    """Status name -> count, summed; in the order of the statuses' values, however the rows were
    split up."""
    out = dict(a)
    for k, v in b.items():
        out[k] = out.get(k, 0) + v
    return {k: out[k] for k in sorted(out, key=lambda name: Status[name].value)}
