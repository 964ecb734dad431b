"""The materialised solve of a hand small enough to hold (``s <= 4``): every candidate solved,
verified by forward kinematics and measured, on every CPU of this machine.
"""

from __future__ import annotations

import numpy as np

from hands_kernel.forked import in_parts, shared_empty
from synth.hand import HandSynthesis
from synth.kinematics import BLOCK
from synth.pairs import PairBatch
from synth.ranking import compute_metrics
from synth.stream import fold_verdict, verified
from synth.tables import stage_solutions

__all__ = ["solve_materialised"]


def solve_materialised(hs: HandSynthesis, limit: int | None, names: list[str], tol_pos: float, tol_rot: float):
    """Every candidate (the first ``limit``) solved, assembled block by block, verified by forward
    kinematics (:func:`synth.stream.verified`) and measured (``names``): ``(src, c, metrics)``,
    ``src`` the solved candidates (:meth:`HandSynthesis.all_pairs`), ``c`` the dict of their ids,
    status (the verdict folded in), estimate and residuals.

    The first split's pairs are shared among this machine's CPUs
    (:func:`hands_kernel.forked.in_parts`): each part solves its pairs' first split and wrist
    (the RR solutions do not depend on the batch), then verifies and measures its candidates at
    block boundaries (the same numbers as in one piece); the parts' stage counts are added up. No
    process holds every candidate's flat lines.
    """
    hs.check_materialisable()
    tabs = hs.top_tables()
    count = hs.count if limit is None else min(limit, hs.count)

    # Every part writes its rows in place: memory shared with the forked parts.
    shape = (count, hs.task.fingertip_count, hs.task.position_count)
    pe, re = shared_empty(shape), shared_empty(shape)
    ok = shared_empty((count,), bool)
    metrics = {m: shared_empty((count,)) for m in names}

    def measure(src, lo: int, hi: int, at: int) -> None:
        """Candidates ``lo:hi`` (rows of ``src``; rows ``at + lo:at + hi`` of the results), in blocks of BLOCK."""
        for s in range(lo, hi, BLOCK):
            k = np.arange(s, min(s + BLOCK, hi))
            sub = src.assemble(k)
            out = slice(at + k[0], at + k[-1] + 1)
            pe[out], re[out], ok[out] = verified(hs, sub, tol_pos, tol_rot)
            links = src.links(k, sub["axes"]) if names else None
            for m, v in compute_metrics(hs.topology, sub["axes"], sub["angles"], hs.task, names, links).items():
                metrics[m][out] = v

    if tabs is None:  # the bare wrist: two candidates
        src = hs.all_pairs()
        measure(src, 0, count, 0)
    else:
        A, B = tabs
        ja, jb = (hs.topology.edge_joint_indices(k)[0] for k in hs.topology.children[0])
        per_pair = stage_solutions(hs.fixed, ja, jb) * stage_solutions(hs.fixed, 0, 1)
        pairs = -(-count // per_pair)
        ia, ib = np.divmod(np.arange(pairs), B.count)

        def part(a: int, b: int):
            batch = PairBatch(hs, A, B, ia[a:b], ib[a:b])
            measure(batch, 0, min(b * per_pair, count) - a * per_pair, a * per_pair)
            return batch.solved, [st for st in hs.stages if st.edge == 1]

        # Below ~8,000 candidates a fork costs more than it saves.
        done = in_parts(part, pairs, align=BLOCK // per_pair, min_rows=2 * BLOCK // per_pair)
        for _, stages in done[1:]:  # the first part ran here: its counts are in hs.stages already
            hs.add_stages(stages)
        src = PairBatch.joined(hs, A, B, [d[0] for d in done])
    c = {"ids": src.ids[:count], "status": src.status[:count], "estimate": src.estimate[:count]}
    return src, fold_verdict(c, pe, re, ok), metrics
