"""``binary-hands task``: templates, random exact tasks and their ground truth, CSV poses, units, check.

Oracles: the ground truth a random task was made from (the synthesis must find it among its
candidates), rotation matrices from scipy (not this project's conversions), poses compared with
tolerances of the problem's size, the parser's verdict on what was written.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from binary_hands import examples
from binary_hands.cli import main
from hands_kernel.candidates import load_candidates
from synth import dq, families, lines
from synth.solve import solve_task
from synth.task import load_task, task_from_dict
from synth.topology import parse


def truth_match(c, truth_axes, L) -> tuple[float, float]:
    """The nearest stored candidate to the ground truth: its line error (distance over the length
    scale, or angle, the larger, over the joints) and its solver error estimate."""
    d, a = lines.same_line_error(c.axes, truth_axes[None])
    err = np.max(np.maximum(d / L, a), axis=1)
    i = int(np.argmin(err))
    return float(err[i]), float(c.stage_error_estimate[i])


def truth_tolerance(topology, estimate: float) -> float:
    """Ten times the solver's error estimate per stage, added over the stages of the deepest
    chain (each stage's rounding enters the next stage's right-hand side)."""
    return 10 * max(len(topology.edge_path(e)) for e in topology.fingertips) * estimate


def run(*argv) -> int:
    return main([str(a) for a in argv])


def _solve(tmp_path: Path, task_file: Path, name: str):
    out = tmp_path / f"run-{name}"
    assert run("solve", task_file, "-o", out, "--quiet") == 0
    return load_candidates(out / "candidates.npz")


def _poses_close(a, b, L) -> float:
    """Largest difference of two pose arrays (sign-invariant): rotation entries, dual parts over ``L``."""
    a, b = dq.canonical_sign(np.asarray(a)), dq.canonical_sign(np.asarray(b))
    return float(max(np.abs(a[..., :4] - b[..., :4]).max(), np.abs(a[..., 4:] - b[..., 4:]).max() / L))


# ----------------------------------------------------------------------------- random tasks
@pytest.mark.numerics
@pytest.mark.parametrize("name", examples.names())
def test_random_task_of_every_example_topology_solves_to_its_ground_truth(tmp_path, name):
    topo = parse(examples.get(name).topology)
    task_file = tmp_path / "t.json"
    assert run("task", "random", topo.notation, "--seed", 11, "-o", task_file) == 0
    truth = json.loads((tmp_path / "t.truth.json").read_text())
    task = load_task(task_file)
    assert truth["task_hash"] == task.content_hash and truth["task"] == "t.json"
    c = _solve(tmp_path, task_file, name)
    assert np.all(c.status == 0) and c.count == families.candidate_count(topo)
    err, est = truth_match(c, np.asarray(truth["axes"]), task.length_scale)
    assert err <= truth_tolerance(topo, est), (err, est)


@pytest.mark.numerics
@pytest.mark.parametrize("pairs", [1, 2, 3])
def test_pre_designed_axes_are_recovered(tmp_path, pairs):
    topo = parse("2-(1-(1,1),1-(1,1))")
    task_file = tmp_path / "t.json"
    assert run("task", "random", topo.notation, "--seed", 7, "--pre-designed", pairs, "-o", task_file) == 0
    truth = json.loads((tmp_path / "t.truth.json").read_text())
    fixed = truth["generator"]["fixed_joints"]
    # the deepest splits first: edge 3's pair (6, 7), then edge 2's (4, 5), then edge 1's (2, 3)
    assert fixed == {1: [6, 7], 2: [4, 5, 6, 7], 3: [2, 3, 4, 5, 6, 7]}[pairs]
    task = load_task(task_file)
    assert sorted(task.fixed_axes) == fixed
    c = _solve(tmp_path, task_file, "fixed")
    assert c.count == 2 ** 4 // 2 ** pairs  # each pre-designed pair has one design instead of two
    axes = np.asarray(truth["axes"])
    err, est = truth_match(c, axes, task.length_scale)
    assert err <= truth_tolerance(topo, est)
    # the pre-designed lines are the ground truth's in every candidate
    for k in fixed:
        np.testing.assert_allclose(c.axes[:, k, :3], np.broadcast_to(axes[k, :3], (c.count, 3)), atol=1e-15)


def test_pre_designed_pairs_are_bounded(capsys):
    assert run("task", "random", "2-(1,1)", "--seed", 1, "--pre-designed", 3, "-o", "/nonexistent/t.json") == 2
    assert "has 2 joint pair(s)" in capsys.readouterr().err
    assert run("task", "random", "1-(1,2)", "--seed", 1, "--pre-designed", 1, "-o", "/nonexistent/t.json") == 2
    assert "does not cover 1-(1,2)" in capsys.readouterr().err


@pytest.mark.numerics
def test_more_positions_are_exactly_reachable(tmp_path):
    task_file = tmp_path / "m5.json"
    assert run("task", "random", "2-(1,1)", "--seed", 1, "--positions", 5, "-o", task_file) == 0
    truth = json.loads((tmp_path / "m5.truth.json").read_text())
    assert np.asarray(truth["angles"]).shape == (5, 4)
    out = tmp_path / "run"
    assert run("solve", task_file, "-o", out, "--quiet") == 0
    c = load_candidates(out / "candidates.npz")
    L = load_task(task_file).length_scale
    assert c.residual_position[0].max() <= 1e-9 * L  # the fit reaches the exact design


# ----------------------------------------------------------------------------- template, check
@pytest.mark.parametrize("unit,size", [("m", 0.1), ("cm", 10.0), ("mm", 100.0)])
def test_template_is_a_valid_documented_task_of_hand_size(tmp_path, unit, size, capsys):
    out = tmp_path / "t.json"
    assert run("task", "new", "2-(1-(1,1),1)", "--unit", unit, "-o", out) == 0
    raw = json.loads(out.read_text())
    task = task_from_dict(raw, str(out))
    assert task.unit == unit and task.fingertip_count == 3 and task.position_count == 3
    assert "PLACEHOLDERS" in raw["description"] and all("description" in t for t in raw["fingertips"])
    assert all(set(p) == {"position", "quaternion"} for t in raw["fingertips"] for p in t["poses"])
    assert 0.2 * size < task.length_scale < 3 * size
    capsys.readouterr()
    assert run("task", "check", out) == 0
    assert "OK:" in capsys.readouterr().out


def test_check_statuses(tmp_path, capsys):
    covered, other = tmp_path / "a.json", tmp_path / "b.json"
    assert run("task", "new", "2-(1,1)", "-o", covered) == 0
    assert run("task", "new", "1-(1,2)", "-o", other) == 0  # solvable by Eq. 2, not a binary hand
    capsys.readouterr()
    assert run("task", "check", covered, "--json") == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["rigid"]["exact"] and rep["candidates"] == 4 and rep["method"] == "exact synthesis"
    assert rep["length_scale"] == pytest.approx(load_task(covered).length_scale, rel=1e-15)
    assert run("task", "check", other) == 1
    text = capsys.readouterr().out
    assert "SOLVABLE" in text and "NOT SOLVED BY THIS TOOL" in text
    raw = json.loads(covered.read_text())
    raw["fingertips"][0]["poses"][1]["quaternion"][0] += 0.004  # printed precision: projected
    covered.write_text(json.dumps(raw))
    assert run("task", "check", covered) == 0
    assert "within" in capsys.readouterr().out
    raw["fingertips"][0]["poses"][1]["quaternion"][0] += 0.5
    covered.write_text(json.dumps(raw))
    assert run("task", "check", covered) == 2


# ----------------------------------------------------------------------------- CSV
def _csv(rows, header="fingertip,position,x,y,z,qw,qx,qy,qz") -> str:
    return header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"


def test_csv_round_trip_keeps_the_task_exactly(tmp_path):
    src = tmp_path / "t.json"
    assert run("task", "new", "2-(1-(1,1),1-(1,1))", "--unit", "mm", "-o", src) == 0
    # a task of position + quaternion poses, names and a unit: all of it travels in a CSV
    raw = json.loads(src.read_text())
    plain = {"unit": raw["unit"], "topology": raw["topology"],
             "fingertips": [{"name": t["name"], "poses": t["poses"]} for t in raw["fingertips"]]}
    plain_file = tmp_path / "plain.json"
    plain_file.write_text(json.dumps(plain))
    assert run("task", "to-csv", plain_file, "-o", tmp_path / "t.csv") == 0
    assert run("task", "from-csv", tmp_path / "t.csv", "--topology", raw["topology"], "-o", tmp_path / "back.json") == 0
    a, b = load_task(plain_file), load_task(tmp_path / "back.json")
    assert a.content_hash == b.content_hash
    assert np.array_equal(a.poses, b.poses)


@pytest.mark.numerics
def test_csv_round_trip_of_dq_poses_within_round_off(tmp_path):
    src = tmp_path / "t.json"
    assert run("task", "random", "2-(1-(1,1),1)", "--seed", 2, "-o", src) == 0
    assert run("task", "to-csv", src, "-o", tmp_path / "t.csv") == 0
    assert run("task", "from-csv", tmp_path / "t.csv", "--topology", "2-(1-(1,1),1)", "-o", tmp_path / "b.json") == 0
    a, b = load_task(src), load_task(tmp_path / "b.json")
    assert b.unit == a.unit and b.names == a.names
    # dq -> (t = 2 p0 p*, p) -> dq: a few roundings of numbers of the task's size
    assert _poses_close(a.poses, b.poses, a.length_scale) <= 1e-14


@pytest.mark.numerics
def test_csv_rotation_matrices_read_by_an_outside_convention(tmp_path):
    src = tmp_path / "t.json"
    assert run("task", "random", "2-(1,1)", "--seed", 4, "--unit", "mm", "-o", src) == 0
    a = load_task(src)
    t, q = dq.to_position_quaternion(a.poses)
    R = Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], -1).reshape(-1, 4)).as_matrix()  # scalar last
    rows = []
    n = 0
    for i in range(a.fingertip_count):
        for k in range(a.position_count):
            rows.append([i + 1, k + 1, *(repr(float(x)) for x in t[i, k]), *(repr(float(x)) for x in R[n].reshape(-1)),
                         "mm"])
            n += 1
    header = "fingertip,position,x,y,z," + ",".join(f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)) + ",unit"
    (tmp_path / "m.csv").write_text(_csv(rows[::-1], header))  # any row order
    assert run("task", "from-csv", tmp_path / "m.csv", "--topology", "2-(1,1)", "-o", tmp_path / "b.json") == 0
    b = load_task(tmp_path / "b.json")
    assert b.unit == "mm" and _poses_close(a.poses, b.poses, a.length_scale) <= 1e-13


def _pose_rows(B=2, M=3, unit=None):
    rng = np.random.default_rng(0)
    rows = []
    for i in range(B):
        for k in range(M):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            rows.append([i + 1, k + 1, *(repr(float(x)) for x in rng.uniform(-5, 5, 3)), *(repr(float(x)) for x in q)]
                        + ([unit] if unit else []))
    return rows


@pytest.mark.parametrize("edit,message", [
    (lambda r: r[:-1], "no row for fingertip 2 position 3"),
    (lambda r: r + [r[2]], "line 8: fingertip 1 position 3 given twice (first on line 4)"),
    (lambda r: [r[0][:5] + ["2", "0", "0", "0"] + r[0][9:]] + r[1:], "line 2: quaternion (qw, qx, qy, qz) has norm 2"),
    (lambda r: r[:3] + [r[3][:9] + ["mm"]] + r[4:], "line 5: unit 'mm' differs from 'cm' on line 2"),
    (lambda r: [r[0][:2] + ["nan"] + r[0][3:]] + r[1:], "line 2: x: non-finite"),
    (lambda r: [["3"] + r[0][1:]] + r[1:], "line 2: fingertip: '3' is not an integer 1..2"),
    (lambda r: [r[0][:4]] + r[1:], "line 2: 4 field(s), the header has 10"),
])
def test_bad_csv_rows_are_named(tmp_path, capsys, edit, message):
    path = tmp_path / "p.csv"
    path.write_text(_csv(edit(_pose_rows(unit="cm")), "fingertip,position,x,y,z,qw,qx,qy,qz,unit"))
    assert run("task", "from-csv", path, "--topology", "2-(1,1)", "-o", tmp_path / "o.json") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "o.json").exists()


def test_csv_without_a_unit_is_refused(tmp_path, capsys):
    path = tmp_path / "p.csv"
    path.write_text(_csv(_pose_rows()))
    assert run("task", "from-csv", path, "--topology", "2-(1,1)", "-o", tmp_path / "o.json") == 2
    assert "does not say its unit" in capsys.readouterr().err
    assert run("task", "from-csv", path, "--topology", "2-(1,1)", "--unit", "cm", "-o", tmp_path / "o.json") == 0


# ----------------------------------------------------------------------------- units
@pytest.mark.numerics
def test_convert_scales_every_length_and_no_verdict(tmp_path):
    src = tmp_path / "t.json"
    assert run("task", "random", "2-(1-(1,1),1-(1,1))", "--seed", 3, "--pre-designed", 1, "-o", src) == 0
    assert run("task", "convert", src, "--unit", "mm", "-o", tmp_path / "mm.json") == 0
    a, b = load_task(src), load_task(tmp_path / "mm.json")
    assert b.unit == "mm"
    ta, qa = dq.to_position_quaternion(a.poses)
    tb, qb = dq.to_position_quaternion(b.poses)
    np.testing.assert_allclose(tb, 10 * ta, rtol=0, atol=1e-13 * b.length_scale)
    np.testing.assert_array_equal(qa, qb)
    for k in a.fixed_axes:
        np.testing.assert_allclose(b.fixed_axes[k][3:], 10 * a.fixed_axes[k][3:], atol=1e-13 * b.length_scale)
    ra, rb = solve_task(a), solve_task(b)
    assert np.array_equal(ra.candidates.ids, rb.candidates.ids)
    assert np.array_equal(ra.candidates.status, rb.candidates.status)
    assert run("task", "convert", tmp_path / "mm.json", "--unit", "cm", "-o", tmp_path / "cm.json") == 0
    assert _poses_close(load_task(tmp_path / "cm.json").poses, a.poses, a.length_scale) <= 1e-15


# ----------------------------------------------------------------------------- outputs
def test_outputs_replace_only_the_tools_own_files(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert run("task", "random", "2-(1,1)", "--seed", 1, "-o", out) == 0
    assert run("task", "random", "2-(1,1)", "--seed", 2, "-o", out) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert run("task", "random", "2-(1,1)", "--seed", 2, "-o", out, "--force") == 0
    assert json.loads((tmp_path / "t.truth.json").read_text())["generator"]["seed"] == 2
    mine = tmp_path / "mine.json"
    mine.write_text("{}")
    assert run("task", "new", "2-(1,1)", "-o", mine, "--force") == 2
    assert "not written by binary-hands" in capsys.readouterr().err and mine.read_text() == "{}"
    # a user's file where the ground truth would go stops the task file too: both or neither
    user_truth = tmp_path / "u.truth.json"
    user_truth.write_text("keep")
    assert run("task", "random", "2-(1,1)", "--seed", 1, "-o", tmp_path / "u.json") == 2
    assert not (tmp_path / "u.json").exists() and user_truth.read_text() == "keep"
    assert run("task", "convert", out, "--unit", "mm", "-o", out, "--force") == 2
    assert "is an input" in capsys.readouterr().err

