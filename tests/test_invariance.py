"""Translating or scaling a task changes no verdict of the synthesis (CONVENTIONS: tolerances are
relative to the task's spread about its centroid, never to the distance from the origin).

Oracle: the same task expressed in a moved / rescaled frame (poses and pre-designed lines
transformed exactly as rigid geometry), solved independently; the designs must be the same
geometry (lines mapped back) with the same statuses, ranking and residual verdicts.
"""

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from binary_hands import examples
from hands_kernel.errors import SynthesisError
from synth import dq, lines
from synth.groundtruth import ground_truth_task
from synth.hand import HandSynthesis
from synth.kinematics import fingertip_poses
from synth.rr import Status
from synth.solve import solve_task
from synth.task import task_dict, task_from_dict
from synth.topology import parse

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

SHIFT = np.array([1e6, -1e6, 0.5e6])

#: The acceptance tolerance as documented (docs/CONVENTIONS.md, section 1), not the code's constant.
ACCEPT = 1e-9


def _moved(d: dict, shift, k: float) -> dict:
    """The task in coordinates ``k x + shift``: positions move, orientations stay."""
    d = copy.deepcopy(d)
    for f in d["fingertips"]:
        for p in f["poses"]:
            P = np.array(p["dq"], float)
            t, q = dq.to_position_quaternion(P)
            p["dq"] = [float(x) for x in dq.from_position_quaternion(k * t + shift, q)]
    for key, v in d.get("fixed_axes", {}).items():
        v = lines.normalize(np.array(v, float))
        d["fixed_axes"][key] = [float(x) for x in lines.from_point_direction(k * lines.point_on_line(v) + shift, v[:3])]
    return d


def _lines_back(axes, shift, k):
    return lines.from_point_direction((lines.point_on_line(axes) - shift) / k, axes[..., :3])


def _spread(poses):
    t = dq.to_position_quaternion(poses)[0].reshape(-1, 3)
    return float(np.max(np.linalg.norm(t - t.mean(0), axis=-1)))


def _rel_residual(r):
    return r.candidates.max_position_error / _spread(r.task.poses)


CASES = [("gt-hand4", None)] + [(name, None) for name in examples.SMALL_EXAMPLES] + [("paper", None)]


def _base(name):
    if name == "gt-hand4":
        return ground_truth_task("2-(1-(1,1),1-(1,1))", seed=21)[0]
    return examples.EXAMPLES[name].task()


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_translated_and_scaled_tasks_give_the_same_designs(name):
    base = _base(name)
    ref = solve_task(task_from_dict(base))
    # At the origin the designs are exact to ~1e-12 of the spread.
    ok = ref.candidates.status == Status.OK
    assert ok.any()
    assert np.max(_rel_residual(ref)[ok]) <= 1e-11
    for shift, k in ((SHIFT, 1.0), (np.zeros(3), 1e-6), (np.zeros(3), 1e6), (SHIFT * 1e-6, 1e-6)):
        r = solve_task(task_from_dict(_moved(base, shift, k)))
        assert r.summary["status_counts"] == ref.summary["status_counts"], (shift, k)
        np.testing.assert_array_equal(r.candidates.ids, ref.candidates.ids)
        np.testing.assert_array_equal(r.candidates.status, ref.candidates.status)
        # The same verdicts: every candidate well inside the tolerance in both frames. The
        # coordinates themselves carry eps |x| (|x| ~ 1e6 x spread 1e-5: 2e-11 relative).
        rel = _rel_residual(r)
        assert np.all((rel <= ACCEPT) == (_rel_residual(ref) <= ACCEPT))
        offset = np.linalg.norm(shift) / (k * _spread(task_from_dict(base).poses))
        assert np.max(rel[ok]) <= 1e-11 + 1e3 * np.finfo(float).eps * offset
        # The axes map back onto the original designs (directions unchanged, points moved back).
        back = _lines_back(r.candidates.axes, shift, k)
        dist, ang = lines.same_line_error(back, ref.candidates.axes)
        spread = _spread(ref.task.poses)
        assert np.max(np.maximum(dist / spread, ang)[ok]) <= 1e-8 + 1e4 * np.finfo(float).eps * offset


def test_ground_truth_is_found_far_from_the_origin():
    base, axes, _ = ground_truth_task("2-(1-(1,1),1-(1,1))", seed=21)
    r = solve_task(task_from_dict(_moved(base, SHIFT, 1.0)))
    back = _lines_back(r.candidates.axes, SHIFT, 1.0)
    dist, ang = lines.same_line_error(back, axes[None])
    assert np.min(np.max(np.maximum(dist / _spread(task_from_dict(base).poses), ang), axis=-1)) <= 1e-7


def _equal_wrist_task():
    d = ground_truth_task("2-(1,1)", seed=1, fixed_joints=(0, 1))[0]
    d["fixed_axes"]["1"] = list(d["fixed_axes"]["0"])
    return d


def test_equal_wrist_axes_are_one_input_error():
    with pytest.raises(SynthesisError) as exc:
        solve_task(task_from_dict(_equal_wrist_task(), "equal.json"))
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("equal.json: fixed_axes[0] and fixed_axes[1] are the same line")


def test_equal_wrist_axes_cli_exit_2(tmp_path):
    path = tmp_path / "equal.json"
    path.write_text(json.dumps(_equal_wrist_task()))
    p = subprocess.run([sys.executable, "-m", "synth", "solve", str(path), "-o", str(tmp_path / "run"), "--quiet"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "same line" in err[0]
    assert "Traceback" not in p.stderr and not (tmp_path / "run").exists()


@pytest.mark.parametrize("shift,k", [(0.0, 1.0), (1e6, 1.0), (0.0, 1e-6), (0.0, 1e6)])
@pytest.mark.parametrize("delta", [0.0, 1e-14, 1e-12, 1e-10, 1e-8])
@pytest.mark.parametrize("pair", [(1, 2), (2, 3)])
def test_nearly_equal_positions_get_a_coincidence_name(shift, k, delta, pair):
    # Two positions differ by joint motions of delta rad (relative displacements
    # of ~delta x spread): the positions coincide, or one joint is still between them (the
    # pitch of a tiny motion is of second order), whatever the task's place and size. Not
    # planar, pure translation, a double root or a failed verification.
    topo = parse("2")
    rng = np.random.default_rng(3)
    from synth.groundtruth import random_design

    axes, th = random_design(topo, rng)
    ref = dq.random(rng, (1,), translation_scale=10.0)
    # Positions 2 and 3 within 1e-12 were named PLANAR (D3 ~ D2 have parallel axes trivially).
    th[pair[1] - 1] = th[pair[0] - 1] + delta * np.array([1.0, -0.7])
    poses = np.swapaxes(fingertip_poses(topo, axes[None], th, ref[None]), 0, 1)
    d = _moved(task_dict(topo, poses), np.full(3, shift), k)
    hs = HandSynthesis(task_from_dict(d))
    hs.all_candidates()
    (name,) = hs.stages[0].status_counts
    expected = {"COINCIDENT"} if delta <= 1e-14 else {"COINCIDENT", "JOINT_STILL"}
    assert name in expected
    with pytest.raises(SynthesisError, match=Status[name].description):
        solve_task(task_from_dict(d))
