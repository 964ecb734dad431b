"""The streaming top-K (issue 17): stage-by-stage metrics, lazy verification, exactness.

Oracles: :func:`synth.ranking.compute_metrics` on the fully materialised candidates (a batch
implementation over every link, sharing nothing with the states of :mod:`synth.bounds` but the
common normal), and the materialised solve itself: where both run, the streamed best K must be
the materialised best K (the same ids in the same order; floats within the solver's own error
estimate, :func:`conftest.assert_same_candidates`, since two algorithms may round differently on
another CPU). What depends only on how one computation is split (a subset of a batch, strided
views or copies) is compared bit for bit: that is the reproducibility contract at any worker count.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import assert_close, assert_same_candidates

from synth import bounds
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.hand import HandSynthesis
from synth.pairs import PairBatch
from synth.ranking import METRICS, compute_metrics
from synth.rr import solve_rr
from synth.solve import solve_task
from synth.task import task_from_dict

ARRAYS = ("ids", "axes", "angles", "status", "residual_position", "residual_orientation", "rank")


def _task(s: int, seed: int):
    return task_from_dict(ground_truth_task(binary_hand(s), seed)[0], f"<s={s}>")


def _identical(a, b, task) -> None:
    """Two algorithms (streamed and materialised): the same designs, to the solver's estimate."""
    assert_same_candidates(a, b, task.length_scale)


def _bitwise(a, b) -> None:
    """One computation split two ways (parts, workers): the same bits."""
    for k in ARRAYS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    for m in METRICS:
        assert np.array_equal(a.metrics[m], b.metrics[m], equal_nan=True), m


def _every_pair(task):
    """The synthesis of ``task`` and the batch of every first-split design pair (every candidate)."""
    hs = HandSynthesis(task)
    A, B = hs.top_tables()
    ia, ib = np.divmod(np.arange(A.count * B.count), B.count)
    return hs, PairBatch(hs, A, B, ia, ib)


@pytest.mark.parametrize("s", [2, 3])
def test_stage_states_give_compute_metrics(s):
    task = _task(s, 4)
    hs, batch = _every_pair(task)
    c = batch.assemble()
    assert np.array_equal(c["ids"], np.arange(hs.count))
    kids = hs.topology.children[0]
    for m in bounds.INCREMENTAL:
        st = bounds.candidate_state(batch, *(bounds.table_state(hs, k, m) for k in kids))
        got = bounds.value(st, task)
        want = compute_metrics(hs.topology, c["axes"], c["angles"], task, [m])[m]
        # Two implementations of one metric: equal to the rounding of the sums of lengths.
        assert_close(got, want, rtol=1e-12, atol=1e-12 * task.length_scale, what=m)
        # A few candidates alone: the same bits (the state does not depend on the batch).
        k = np.array([7, 0, hs.count - 1])
        part = bounds.value(bounds.candidate_state(batch, *(bounds.table_state(hs, x, m) for x in kids), k), task)
        assert np.array_equal(part, got[k]), m


@pytest.mark.parametrize("s", [2, 3])
def test_links_shared_by_side_rows_give_every_metric(s):
    # Oracle: the link geometry and metrics of the assembled candidates, every link computed per
    # candidate; the side rows' shared geometry must give the same numbers, for any subset.
    from synth import lines
    from synth.links import joint_pairs, link_geometry

    task = _task(s, 5)
    hs, batch = _every_pair(task)
    names = [m for m in METRICS if not METRICS[m].on_request]
    for k in (np.arange(batch.count), np.array([batch.count - 1, 3, 0, 3])):
        c = batch.assemble(k)
        ca, cb, d = batch.links(k, c["axes"])
        p, q = joint_pairs(hs.topology)
        comp = np.ascontiguousarray(c["axes"].transpose(2, 1, 0))
        fa, fb, fd = lines.common_normal_feet(comp[:, p], comp[:, q])  # every link of every candidate
        for got, ref in zip((ca, cb, d), (fa, fb, fd.T)):
            assert got.shape == ref.shape and np.array_equal(np.isnan(got), np.isnan(ref))
            assert_close(np.nan_to_num(got), np.nan_to_num(ref), atol=1e-12 * task.length_scale, rtol=1e-12)
        shared = compute_metrics(hs.topology, c["axes"], c["angles"], task, names, (ca, cb, d))
        alone = compute_metrics(hs.topology, c["axes"], c["angles"], task, names)
        for m in names:
            assert np.array_equal(np.isnan(shared[m]), np.isnan(alone[m])), m
            assert_close(np.nan_to_num(shared[m]), np.nan_to_num(alone[m]), rtol=1e-12,
                         atol=1e-12 * task.length_scale, what=m)
    # No side given: every link per candidate.
    c = batch.assemble()
    comp = np.ascontiguousarray(c["axes"].transpose(2, 1, 0))
    fa, fb, fd = lines.common_normal_feet(comp[:, p], comp[:, q])
    alone = link_geometry(hs.topology, c["axes"])
    for x, y in zip(alone, (fa, fb, fd.T)):
        assert np.array_equal(np.isnan(x), np.isnan(y))
        assert_close(np.nan_to_num(x), np.nan_to_num(y), atol=1e-12 * task.length_scale, rtol=1e-12)


def test_assembling_a_few_candidates_gives_the_rows_of_all():
    hs = HandSynthesis(_task(3, 2))
    A, B = hs.top_tables()
    ia, ib = np.divmod(np.arange(A.count * B.count), B.count)
    batch = PairBatch(hs, A, B, ia, ib)
    every = batch.assemble()
    k = np.array([255, 3, 128, 3])
    few = batch.assemble(k)
    for key in ("ids", "axes", "angles", "status", "estimate"):
        assert np.array_equal(few[key], every[key][k]), key


def test_rr_solutions_do_not_depend_on_the_batch_layout():
    hs = HandSynthesis(_task(4, 3))
    A, B = hs.top_tables()
    from synth import dq

    ia, ib = np.divmod(np.arange(A.count * B.count), B.count)
    D = dq.mul(dq.conj(dq.mul(hs.rel[A.tip], dq.conj(A.T[ia]))), dq.mul(hs.rel[B.tip], dq.conj(B.T[ib])))
    sub = np.array([5, 700, 9000, 16000])
    whole = solve_rr(D[:, 1], D[:, 2], length_scale=1.0)  # strided views of one big batch
    few = solve_rr(D[sub, 1], D[sub, 2], length_scale=1.0)  # contiguous copies of four problems
    assert np.array_equal(whole.axes[sub], few.axes) and np.array_equal(whole.angles[sub], few.angles)


@pytest.mark.parametrize("metric", [m for m in METRICS if METRICS[m].monotone])
def test_streamed_best_k_is_the_materialised_best_k_s3(metric):
    task = _task(3, 9)
    full = solve_task(task, rank_by=metric, top=12)
    streamed = solve_task(task, rank_by=metric, top=12, materialise_limit=16)
    assert streamed.summary["streamed"] and not full.summary["streamed"]
    _identical(full.candidates, streamed.candidates, task)


def test_streamed_best_k_is_the_materialised_best_k_s4():
    task = _task(4, 3)
    full = solve_task(task, top=30)
    streamed = solve_task(task, top=30, materialise_limit=16)
    assert streamed.summary["streamed"] and streamed.summary["evaluated"] < full.summary["evaluated"]
    _identical(full.candidates, streamed.candidates, task)


def _searches(monkeypatch):
    """Record every search of the streamed top-K: its threshold and its passes (block pairs)."""
    from synth import search

    seen = []
    real = search._search_at

    def spy(backend, th, *a, **k):
        out = real(backend, th, *a, **k)
        seen.append((th, out[3]))
        return out

    monkeypatch.setattr(search, "_search_at", spy)
    return seen


def _small_limits(monkeypatch, **kw):
    """A search with these limits whatever the budget (a few thousand designs held: many passes)."""
    from synth import budget

    lim = budget.Limits(**{"side_designs": 3000, "scan_pairs": 2000, "batch_pairs": 128, "side_pairs": 256, **kw})
    monkeypatch.setattr(budget, "limits", lambda *a, **k: lim)
    return lim


def _filtered(monkeypatch, limit: int):
    """Sides of more than ``limit`` designs are filtered by a threshold (as from s = 6 on)."""
    from synth import hand, sides

    monkeypatch.setattr(sides, "MAX_TABLE", limit)
    monkeypatch.setattr(hand, "MAX_TABLE", limit)


def _clustered(s: int, seed: int):
    """Fingertips ten times farther apart than the axes: nearly every sub-design's size is the
    fingertips' bounding box (ties by the thousand; the ranking breaks them by id)."""
    return task_from_dict(ground_truth_task(binary_hand(s), seed, tip_range=100.0)[0], f"<clustered s={s}>")


@functools.cache
def _materialised_top25(clustered: bool):
    return solve_task(_clustered(4, 1) if clustered else _task(4, 5), top=25)


@pytest.mark.parametrize("first_pairs, passes", [(1 << 14, False), (4, False), (4, True)])
@pytest.mark.parametrize("clustered", [False, True])
def test_filtered_sides_give_the_materialised_best_k(monkeypatch, first_pairs, passes, clustered):
    """The s >= 6 search (sides filtered by a threshold, synth.sides), forced onto s = 4 by a
    tiny table limit: the materialised best K (to the solver's estimate), also when the first threshold is too
    small to prove anything and the search takes more, when the budget holds a few sides'
    designs at a time (many passes), and on a task where nearly every design has one size
    (the thresholds then cut the ties by enumeration order)."""
    from synth import search

    task = _clustered(4, 1) if clustered else _task(4, 5)
    full = _materialised_top25(clustered)
    if clustered:  # the oracle's premise: ties decide the best 25
        assert np.all(full.candidates.metrics["size"] == full.candidates.metrics["size"][0])
    _filtered(monkeypatch, 64)  # a side of s = 4 has 128 designs: filtered now
    monkeypatch.setattr(search, "FIRST_PAIRS", first_pairs)
    if passes:
        _small_limits(monkeypatch, side_designs=6, scan_pairs=300, batch_pairs=16, side_pairs=8)
    seen = _searches(monkeypatch)
    streamed = solve_task(task, top=25, materialise_limit=16)
    _identical(full.candidates, streamed.candidates, task)
    thresholds = [th for th, _ in seen]
    if not clustered:  # a clustered task's first cut of its ties may prove the best K at once
        assert (len(thresholds) > 1) == (first_pairs == 4)
    assert all(a.value <= b.value for a, b in zip(thresholds, thresholds[1:]))
    assert streamed.candidates.metrics["size"][-1] <= thresholds[-1].value
    assert (sum(n for _, n in seen) > len(seen)) == passes
    assert streamed.summary["search"]["passes"] == sum(n for _, n in seen)
    if clustered and first_pairs == 4:  # the ties at the threshold's value were cut, not all admitted
        assert any(th.a_last is not None or th.b_last is not None for th in thresholds)


def test_clustered_best_k_are_the_first_designs_of_the_smallest_size_s5(monkeypatch):
    """s = 5, most sub-designs of one size (2^32 candidates, ties by the million). Oracle: a
    design's size is at least the diagonal of the fingertips' bounding box (its box holds the
    fingertip points); when the best K all reach it, they are the first K verified candidates of
    that size in enumeration order (ties are broken by id), read off the enumeration itself
    (``--limit``, metrics by compute_metrics on assembled candidates). Then the same search
    with filtered sides, tie cuts and small blocks gives them bit for bit."""
    from synth import dq, search

    task = _clustered(5, 0)
    best = solve_task(task, top=30)
    size = best.candidates.metrics["size"]
    t, _ = dq.to_position_quaternion(task.reference_poses)
    assert np.all(size == size[0]) and abs(size[0] - np.linalg.norm(t.max(0) - t.min(0))) <= 1e-12 * size[0]
    first = solve_task(task, limit=int(best.candidates.ids.max()) + 1, materialise_limit=16).candidates
    ok = (first.status == 0) & (first.metrics["size"] == size[0])
    assert best.candidates.ids.tolist() == np.sort(first.ids[ok])[:30].tolist()
    _filtered(monkeypatch, 1 << 14)
    monkeypatch.setattr(search, "FIRST_PAIRS", 64)
    _small_limits(monkeypatch, side_designs=40)
    seen = _searches(monkeypatch)
    cut = solve_task(task, top=30)
    _identical(best.candidates, cut.candidates, task)
    assert cut.summary["search"]["passes"] > 1
    assert any(th.a_last is not None or th.b_last is not None for th, _ in seen)


def test_a_budget_in_bytes_too_small_for_the_sides_makes_passes_s5():
    """--memory-budget in bytes: one that leaves the search a few tens of MB (the sides of s = 5
    take ~70 MB held) splits them into blocks (9 block pairs), with small steps, batches and
    chunks: more passes, the default budget's result bit for bit."""
    from synth import budget

    task = _task(5, 2)
    one = solve_task(task, top=20)
    small = budget.current_rss() + budget.RESERVE + (48 << 20)
    many = solve_task(task, top=20, memory_budget=small)
    assert many.summary["search"]["memory_budget"] == small
    assert many.summary["search"]["side_designs_held"] < 32768 < one.summary["search"]["side_designs_held"]
    assert many.summary["search"]["passes"] > 1 == one.summary["search"]["passes"]
    _bitwise(one.candidates, many.candidates)


@pytest.mark.parametrize("a_last, b_last, pair_last, a0", [
    (None, None, None, 2), (3, None, None, 2), (None, 4, None, 2), (None, None, 2 * 7 + 5, 2), (5, 1, None, 3),
    (2, None, 2 * 7 + 3, 2), (None, -1, None, 1), (4, None, 3 * 7 - 1, 3),
])
def test_threshold_proves_up_to_the_last_id_whose_sides_it_admits(a_last, b_last, pair_last, a0):
    # Oracle: every id of one value, decoded into its two side designs (A-major, c candidates a
    # pair), admitted or not by the threshold's cuts; A designs before a0 do not exist.
    from synth.search import Threshold

    n_b, c = 7, 4
    th = Threshold(1.0, a_last, b_last, pair_last)
    b_cut = th.cut_b(a0, n_b).last
    first_out = None
    for i in range(a0 * n_b * c, 12 * n_b * c):
        a, b = divmod(i // c, n_b)
        if not ((a_last is None or a <= a_last) and (b_cut is None or b <= b_cut)):
            first_out = i
            break
    assert th.last_id(a0, n_b, c) == (None if first_out is None else first_out - 1)


def test_pairs_of_a_step_are_the_row_major_pairs_between_the_counts():
    # Oracle: the enumeration written out with Python loops.
    from synth.stream import _pairs_of

    rng = np.random.default_rng(4)
    rows = np.sort(rng.choice(50, 12, replace=False))
    c_from = rng.integers(0, 5, 12)
    c_to = c_from + rng.integers(0, 4, 12)
    every = [(r, c) for r, a, b in zip(rows, c_from, c_to) for c in range(a, b)]
    for o0, o1 in [(0, len(every)), (0, 1), (3, 9), (len(every) - 2, len(every)), (5, 5)]:
        got = list(zip(*_pairs_of(rows, c_from, c_to, o0, o1)))
        assert [(int(r), int(c)) for r, c in got] == every[o0:o1]


def test_tie_cut_is_the_mth_tied_pair_in_enumeration_order():
    # Oracle: every sub-design pair of larger value t, listed in enumeration order.
    from synth.search import _tied_last

    vA = np.array([3.0, 1.0, 2.0, 2.0, 5.0, 2.0])
    vB = np.array([2.0, 1.0, 2.0, 4.0])
    tied = [i * vB.size + j for i in range(vA.size) for j in range(vB.size) if max(vA[i], vB[j]) == 2.0]
    for m in range(1, len(tied)):
        assert _tied_last(vA, vB, 2.0, m, 2) == (tied[m - 1] + 1) * 2 - 1
    assert _tied_last(vA, vB, 2.0, len(tied), 2) is None


def test_s6_best_k_is_exact_designs_and_its_run_reads_back(tmp_path):
    """s = 6 (2^64 candidates, sides of 2^31 designs: filtered by a threshold). Oracle: the
    ground-truth task is exact, so every design kept must reach every task pose by forward
    kinematics; the run directory reads back the same designs and the count 2^64."""
    import json

    from binary_hands.cli import main
    from hands_kernel.candidates import load_candidates
    from synth.kinematics import fingertip_errors

    raw = ground_truth_task(binary_hand(6), 0)[0]
    path = tmp_path / "s6.json"
    path.write_text(json.dumps(raw))
    assert main(["solve", str(path), "-o", str(tmp_path / "run"), "--top", "5", "--quiet", "--no-progress"]) == 0
    c = load_candidates(tmp_path / "run")
    task = task_from_dict(raw, str(path))
    assert c.count == 5 and c.candidate_count == 2 ** 64 and np.all(c.status == 0)
    pe, re = fingertip_errors(task.topology, c.axes, c.angles, task.poses, task.reference_poses)
    assert pe.max() <= 1e-9 * task.length_scale and re.max() <= 1e-9
    size = c.metrics["size"]
    assert np.all(np.diff(size) >= 0)
    summary = json.loads((tmp_path / "run" / "candidates.json").read_text())
    assert summary["streamed"] and summary["evaluated"] < 10 ** 6
    # Ids beyond int64 (a 2^64 enumeration has them) are written and read back as uint64.
    from hands_kernel.candidates import Candidates, save_flat

    big = c.ids.astype(np.uint64) + np.uint64(2 ** 63)
    save_flat(tmp_path / "big.npz", Candidates(
        c.axes, c.angles, big, c.status, c.residual_position, c.residual_orientation, c.rank, c.metrics,
        c.topology, c.task_hash, c.candidate_count))
    back = load_candidates(tmp_path / "big.npz")
    assert back.ids.dtype == np.uint64 and back.ids.tolist() == [int(i) + 2 ** 63 for i in c.ids.tolist()]
    assert back.candidate_count == 2 ** 64


def test_materialised_solve_in_parts_is_the_solve_in_one_piece(monkeypatch):
    # Oracle: the same solve in one process (no fork). Forked parts solve their own first-split
    # pairs; their candidates, metrics and the stages' counts (added up) must be the same.
    import hands_kernel.forked as forked

    task = _task(4, 3)
    parts = solve_task(task)
    monkeypatch.setattr(forked, "can_fork", lambda: False)
    whole = solve_task(task)
    _bitwise(parts.candidates, whole.candidates)
    assert parts.summary["stages"] == whole.summary["stages"]
    assert parts.summary["status_counts"] == whole.summary["status_counts"]
    wrist = next(st for st in whole.summary["stages"] if st["depth"] == 0)
    assert wrist["problems"] == _every_pair(task)[1].V.count  # every pair's two first-split solutions
