"""Whole-hand synthesis (synth.hand, synth.solve): ground-truth tasks, Eq. 18 choice, fixed axes, streaming."""

import numpy as np
import pytest

from hands_kernel.errors import SynthesisError
from synth import dq, lines
from synth.families import binary_hand, candidate_count
from synth.groundtruth import ground_truth_task
from synth.hand import HandSynthesis
from synth.paper import consistent_task, table3_axes
from synth.rr import Status
from synth.solve import solve_task
from synth.task import task_from_dict

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

REL_TOL = 1e-9  # worst FK residual relative to the task's scale (acceptance)
#: The ground truth is "among the candidates" when one candidate's lines match it to this
#: (relative distance, radians). Other candidates differ by O(1); the residual check above is
#: the accuracy requirement, and stage conditioning lets line errors reach ~1e-8 (seen over
#: 100 s = 3 tasks) while the residual stays at 1e-12.
MATCH_TOL = 1e-6


def _design_error(axes, gt_axes, scale):
    d, a = lines.same_line_error(axes, gt_axes[None])
    return np.max(np.maximum(d / scale, a), axis=1)


def _check_task(topology, seed, fixed=()):
    tj, gt_axes, gt_angles = ground_truth_task(topology, seed, fixed_joints=fixed)
    task = task_from_dict(tj, f"<{topology} seed {seed}>")
    hs = HandSynthesis(task)
    c = hs.all_candidates()
    pe, re = hs.verify(c["axes"], c["angles"])
    L = task.length_scale
    n = c["ids"].shape[0]
    assert n == hs.count == candidate_count(task.topology, task.fixed_axes)
    assert np.array_equal(np.sort(c["ids"]), np.arange(n))
    assert np.all(c["status"] == 0), np.unique(c["status"])
    assert pe.max() <= REL_TOL * L and re.max() <= REL_TOL
    assert np.all(c["angles"][:, 0, :] == 0)
    err = _design_error(c["axes"], gt_axes, L)
    assert err.min() < MATCH_TOL, err.min()
    return n


@pytest.mark.parametrize("s,count", [(0, 2), (1, 4), (2, 16)])
def test_binary_hands_small_many_tasks(s, count):
    for seed in range(100):
        assert _check_task(binary_hand(s), seed) == count


@pytest.mark.slow
def test_binary_hand_s3_hundred_tasks():
    for seed in range(100):
        assert _check_task(binary_hand(3), 1000 + seed) == 256


@pytest.mark.slow
def test_binary_hand_s4_five_tasks():
    for seed in range(5):
        assert _check_task(binary_hand(4), 2000 + seed) == 65536


@pytest.mark.parametrize("topology,tips", [("2-(1-(1,1),1)", 3), ("2-(1,1-(1-(1,1),1))", 4),
                                           ("2-(1-(1,1),1-(1-(1,1),1))", 5), ("2-(1-(1-(1,1),1),1-(1-(1,1),1))", 6)])
def test_pruned_by_pairs(topology, tips):
    tj, _, _ = ground_truth_task(topology, 0)
    assert len(tj["fingertips"]) == tips
    for seed in range(20):
        _check_task(topology, seed)


def test_other_fingertip_choice_gives_the_same_designs():
    """Eq. (18)'s freedom: chains through the last fingertip instead of the shortest chain."""
    for topology in (binary_hand(3), "2-(1-(1-(1,1),1),1-(1,1-(1,1)))"):
        task = task_from_dict(ground_truth_task(topology, 3)[0])
        a = HandSynthesis(task, chain="shortest").all_candidates()
        b = HandSynthesis(task, chain="last").all_candidates()
        assert a["ids"].shape == b["ids"].shape
        L = task.length_scale
        for i in range(a["ids"].shape[0]):
            err = _design_error(b["axes"], a["axes"][i], L)
            assert err.min() < 1e-9


def test_fixed_axes_pairs_are_kept_and_reported():
    topology = binary_hand(2)
    _check_task(topology, 5, fixed=(4, 5))  # count 8: one terminal pair pre-designed
    tj, gt_axes, _ = ground_truth_task(topology, 5, fixed_joints=(4, 5, 6, 7))
    r = solve_task(task_from_dict(tj))
    assert r.candidates.count == 4
    pre = [s for s in r.summary["stages"] if s["pre_designed"]]
    assert len(pre) == 2 and all(s["ik_position_error"] < 1e-9 for s in pre)
    for k in (4, 5, 6, 7):
        np.testing.assert_allclose(r.candidates.axes[:, k], np.broadcast_to(gt_axes[k], (4, 6)), atol=1e-12)


def test_single_fixed_joint_of_a_pair_is_refused():
    tj, _, _ = ground_truth_task(binary_hand(2), 5, fixed_joints=(4,))
    with pytest.raises(SynthesisError, match="joint 4 but not joint 5"):
        solve_task(task_from_dict(tj))


def test_pre_designed_axes_that_do_not_fit_are_reported_not_hidden():
    tj, gt_axes, _ = ground_truth_task(binary_hand(2), 6, fixed_joints=(4, 5))
    moved = lines.from_point_direction(lines.point_on_line(gt_axes[4]) + 1e-2, gt_axes[4, :3])
    tj["fixed_axes"]["4"] = [float(x) for x in moved]
    r = solve_task(task_from_dict(tj))
    st = next(s for s in r.summary["stages"] if s["pre_designed"])
    assert st["ik_position_error"] > 1e-4
    assert np.all(r.candidates.status == Status.IK_APPROXIMATE)
    assert r.candidates.max_position_error.min() > 1e-5


def test_section9_consistent_task_yields_table3():
    tj, axes, angles = consistent_task()
    r = solve_task(task_from_dict(tj))
    c = r.candidates
    assert c.count == 4 and np.all(c.status == 0)
    err = _design_error(c.axes, table3_axes(), task_from_dict(tj).length_scale)
    assert np.sum(err < 1e-9) == 1


def test_streamed_top_k_equals_materialised_top_k():
    task = task_from_dict(ground_truth_task(binary_hand(3), 9)[0])
    for metric in ("size", "total_link_length", "max_angle_range"):
        full = solve_task(task, rank_by=metric, top=10)
        streamed = solve_task(task, rank_by=metric, top=10, materialise_limit=16)
        assert streamed.summary["streamed"] and not full.summary["streamed"]
        assert streamed.summary["evaluated"] <= 256
        # Same best values (ties may be broken by different ids), and each streamed id is the
        # same design, with the same metric, as in the full enumeration.
        np.testing.assert_allclose(streamed.candidates.metrics[metric], full.candidates.metrics[metric], rtol=1e-12)
        every = solve_task(task, rank_by=metric)
        for i, cid in enumerate(streamed.candidates.ids):
            j = every.candidates.index_of(int(cid))
            np.testing.assert_allclose(streamed.candidates.axes[i], every.candidates.axes[j], atol=1e-12)


def test_streamed_top_k_can_reach_every_candidate():
    """Asking for all candidates by streaming returns all of them, for both kinds of bound."""
    task = task_from_dict(ground_truth_task(binary_hand(3), 9)[0])
    for metric in ("size", "total_link_length"):
        r = solve_task(task, rank_by=metric, top=256, materialise_limit=16)
        assert r.candidates.count == 256 and sorted(r.candidates.ids) == list(range(256))


def test_streamed_limit_gives_the_first_candidates():
    task = task_from_dict(ground_truth_task(binary_hand(3), 9)[0])
    r = solve_task(task, limit=40, materialise_limit=16)
    assert sorted(r.candidates.ids) == list(range(40))
    full = HandSynthesis(task).all_candidates()
    for i, cid in enumerate(r.candidates.ids):
        np.testing.assert_allclose(r.candidates.axes[i], full["axes"][cid], atol=1e-12)


def test_non_monotone_metric_cannot_stream():
    task = task_from_dict(ground_truth_task(binary_hand(3), 9)[0])
    with pytest.raises(Exception, match="monotone"):
        solve_task(task, rank_by="min_singular_value", top=5, materialise_limit=16)


def test_too_many_candidates_without_top_is_refused():
    task = task_from_dict(ground_truth_task(binary_hand(3), 9)[0])
    with pytest.raises(SynthesisError, match="--top K"):
        solve_task(task, materialise_limit=16)


def test_ranking_orders_by_metric_and_metrics_are_sane():
    task = task_from_dict(ground_truth_task(binary_hand(2), 4)[0])
    for metric, higher in (("size", False), ("min_singular_value", True), ("max_link_length", False)):
        r = solve_task(task, rank_by=metric)
        v = r.candidates.metrics[metric]
        assert np.all(np.diff(v) <= 1e-15) if higher else np.all(np.diff(v) >= -1e-15)
    m = r.candidates.metrics
    assert np.all(m["size"] > 0) and np.all(m["total_link_length"] >= m["max_link_length"])
    assert np.all(m["max_angle_range"] <= 2 * np.pi) and np.all(m["min_singular_value"] >= 0)


def test_degenerate_stage_is_named():
    tj, _, _ = ground_truth_task(binary_hand(2), 1)
    # Fingertip 2 moves exactly like fingertip 1, rigidly attached: the terminal RR problem of
    # joints 4 and 5 sees no relative motion.
    off = dq.from_position_quaternion([0.5, 0.2, 0.1], [1.0, 0, 0, 0])
    P1 = np.array([p["dq"] for p in tj["fingertips"][0]["poses"]])
    tj["fingertips"][1]["poses"] = [{"dq": list(map(float, dq.mul(P, off)))} for P in P1]
    with pytest.raises(SynthesisError) as exc:
        solve_task(task_from_dict(tj, "t.json"))
    msg = str(exc.value)
    assert "joints 4, 5" in msg and "fingertips 1 and 2" in msg and "coincide" in msg


def test_exact_synthesis_takes_exactly_three_positions():
    # Tasks with more positions are fitted (synth.fit, seeded by this synthesis); the exact
    # stage solver itself refuses them.
    tj, _, _ = ground_truth_task(binary_hand(1), 1, positions=4)
    with pytest.raises(SynthesisError, match="exactly 3"):
        HandSynthesis(task_from_dict(tj))


def test_topologies_outside_the_method_are_refused():
    for notation, word in (("3-(1,1)", "wrist"), ("2-(2,1)", "edge 2"), ("2-(1,1,1)", "3 branches")):
        # Distinct, exact poses (a ground-truth task of a covered hand with as many fingertips),
        # so that the task is valid and only the topology is refused.
        tips = 3 if notation.count(",") == 2 else 2
        tj, _, _ = ground_truth_task("2-(1-(1,1),1)" if tips == 3 else "2-(1,1)", seed=1)
        tj["topology"] = notation
        with pytest.raises(SynthesisError, match=word):
            solve_task(task_from_dict(tj))


def test_a_failed_stage_is_not_hidden_behind_an_approximate_pair():
    # The paper's hand with fingertips 2 and 3 swapped and each gripper line kept on its own
    # fingertip's edge: the pairs (S4, S6) and (S5, S7) reach their relative motions only
    # approximately, and the first split above them is planar (all its rotation axes parallel).
    # There is no design: the solve says so (it used to report the candidates as merely
    # approximate, with NaN residuals, and fail writing them: an internal error).
    raw = consistent_task()[0]
    raw["fingertips"] = [raw["fingertips"][i] for i in (0, 2, 1, 3)]
    fa = raw["fixed_axes"]
    raw["fixed_axes"] = {"4": fa["4"], "5": fa["6"], "6": fa["5"], "7": fa["7"]}
    with pytest.raises(SynthesisError, match="no design: splitting stage 1"):
        solve_task(task_from_dict(raw, "<swapped>"))
