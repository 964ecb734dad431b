"""validate replay: MuJoCo residuals, verdicts, exit statuses, motion, atomic output.

Run directories are built from ground-truth designs (:mod:`synth.groundtruth`), so these tests
do not depend on the synthesis; ``tests/test_validate_pipeline.py`` covers the whole pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path

import conftest
import numpy as np
import pytest
from conftest import run_cli

from hands_kernel.candidates import load_candidates
from hands_kernel.fileio import write_json
from synth import dq, kinematics, lines, motion
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.task import task_from_dict
from validate import replayer, tolerance

HAND4 = binary_hand(2).notation


def make_run(path: Path, topology: str = HAND4, seed: int = 0, copies: int = 3, **fields) -> Path:
    """A run directory whose candidates are ``copies`` of the ground-truth design (all exact)."""
    return conftest.make_run(path, topology, seed, copies=copies, **fields)


def shift_axis(axes, row: int, joint: int, offset) -> np.ndarray:
    """Move candidate ``row``'s joint line by ``offset`` (3,), keeping its direction."""
    out = axes.copy()
    s = out[row, joint, :3]
    c = lines.point_on_line(out[row, joint]) + np.asarray(offset, float)
    out[row, joint] = lines.from_point_direction(c, s)
    return out


# ----------------------------------------------------------------------------- residual formula
@pytest.mark.parametrize("scale", [1e-7, 1e-3, 0.5, 2.5])
def test_site_errors_match_dq_pose_error(scale):
    rng = np.random.default_rng(1)
    a = dq.random(rng, (50,), translation_scale=3.0)
    w = rng.normal(size=(50, 3))
    w *= scale / np.linalg.norm(w, axis=-1, keepdims=True)
    ang = np.linalg.norm(w, axis=-1)
    small = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * w / ang[:, None]], axis=-1)
    t_off = rng.normal(size=(50, 3)) * scale
    b = dq.mul(dq.from_position_quaternion(t_off, small), a)
    Ra, ta = dq.to_rotation_translation(a)
    Rb, tb = dq.to_rotation_translation(b)
    raw = np.concatenate([ta, Ra.reshape(50, 9)], axis=-1)
    pos, rot = replayer.site_errors(raw, tb, Rb.reshape(50, 9))
    p_ref, r_ref = dq.pose_error(a, b)
    np.testing.assert_allclose(pos, p_ref, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(rot, r_ref, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(rot, ang, rtol=1e-6, atol=1e-15)


# ----------------------------------------------------------------------------- verdicts
def test_exact_candidates_pass_and_rerun_is_identical(tmp_path, capsys):
    run = make_run(tmp_path / "run")
    code, out, err = run_cli(capsys, "replay", str(run), "--no-record")
    assert code == 0, out + err
    assert "PASS: 3 of 3 candidate(s) passed" in out
    first = (run / "validation.json").read_bytes()
    v = json.loads(first)
    assert v["passed"] is True
    L = v["task"]["length_scale"]
    assert v["tolerance"]["position"] == pytest.approx(1e-9 * L)
    assert v["tolerance"]["orientation"] == 1e-9
    for c in v["candidates"]:
        assert c["passed"] and c["max_position_error"] < 1e-12 * L and c["max_orientation_error"] < 1e-12
        assert len(c["fingertips"]) == 4 and all(len(f["position_error"]) == 3 for f in c["fingertips"])
        assert c["motion"]["continuous"] and len(c["motion"]["path_length"]) == 4
        assert min(c["motion"]["path_length"]) > 0
    code, _, _ = run_cli(capsys, "replay", str(run), "--no-record")
    assert code == 0
    assert (run / "validation.json").read_bytes() == first
    npz = np.load(run / "validation.npz")
    assert npz["position_error"].shape == (3, 4, 3)


def test_corrupted_axis_fails_naming_fingertip_and_position(tmp_path, capsys):
    tj, axes, angles = ground_truth_task(HAND4, 0)
    topo = task_from_dict(tj).topology
    A = shift_axis(np.repeat(axes[None], 3, 0), row=1, joint=3, offset=[1e-3, 0, 0])
    run = make_run(tmp_path / "run", axes=A)
    load_candidates(run)  # still a valid candidates file
    code, out, err = run_cli(capsys, "replay", str(run), "--no-record")
    assert code == 1, out + err
    moved = [i + 1 for i in range(topo.fingertip_count) if topo.branch_mask[i, 3]]
    for tip in moved:
        for k in (2, 3):
            assert f"FAIL candidate 1 fingertip {tip} (f{tip}) position {k}:" in out
    assert "position 1:" not in out  # the reference configuration does not see the axes
    assert "FAIL: 2 of 3 candidate(s) passed" in out
    v = json.loads((run / "validation.json").read_text())
    assert v["passed"] is False
    bad = [c for c in v["candidates"] if not c["passed"]]
    assert [c["id"] for c in bad] == [1]
    assert {(f["fingertip"], f["position"]) for f in v["failures"]} == {(t, k) for t in moved for k in (2, 3)}
    assert bad[0]["max_position_error"] > 1e-5


def test_corrupted_angle_and_tolerance_options(tmp_path, capsys):
    tj, axes, angles = ground_truth_task("2", 5)
    Q = np.repeat(angles[None], 2, 0)
    Q[0, 2, 1] += 1e-6
    run = make_run(tmp_path / "run", "2", 5, axes=np.repeat(axes[None], 2, 0), angles=Q)
    code, out, _ = run_cli(capsys, "replay", str(run), "--no-record")
    assert code == 1 and "FAIL candidate 0 fingertip 1 (f1) position 3:" in out
    # A loose tolerance accepts the 1e-6 rad error; the verdict follows the options.
    code, out, _ = run_cli(capsys, "replay", str(run), "--no-record", "--tol-pos", "1", "--tol-rot", "1e-3")
    assert code == 0, out


def test_selection_ids_and_top(tmp_path, capsys):
    run = make_run(tmp_path / "run", copies=5)
    code, _, _ = run_cli(capsys, "replay", str(run), "--ids", "4,1,4", "--no-record")
    assert code == 0
    v = json.loads((run / "validation.json").read_text())
    assert [c["id"] for c in v["candidates"]] == [4, 1] and v["selection"]["mode"] == "ids"
    code, _, _ = run_cli(capsys, "replay", str(run), "--top", "2", "--no-record")
    v = json.loads((run / "validation.json").read_text())
    assert [c["id"] for c in v["candidates"]] == [0, 1]


# ----------------------------------------------------------------------------- bad input
def _bad_runs(tmp_path):
    yield "missing directory", tmp_path / "nope", []
    r = tmp_path / "no-cands"
    r.mkdir()
    write_json(r / "task.json", ground_truth_task(HAND4, 0)[0])
    yield "missing candidates", r, []
    r = make_run(tmp_path / "no-task")
    (r / "task.json").unlink()
    yield "missing task", r, []
    tj, axes, angles = ground_truth_task("2-(1,1)", 0)
    yield "topology", make_run(tmp_path / "topo", topology_field="2-(1,1)"), []
    yield "joints", make_run(tmp_path / "joints", axes=np.repeat(axes[None], 2, 0),
                             angles=np.repeat(angles[None], 2, 0), topology_field=""), []
    yield "fingertips", make_run(tmp_path / "tips", residual_tips=2), []
    yield "hash", make_run(tmp_path / "hash", task_hash="0" * 64), []
    ok = make_run(tmp_path / "ok")
    for flags in (["--tol-pos", "0"], ["--tol-pos=-1e-9"], ["--tol-rot", "nan"], ["--tol-rot", "inf"],
                  ["--tol-pos", "abc"], ["--frames", "0"], ["--ids", "99"], ["--ids", "x"], ["--top", "0"],
                  ["--top", "1", "--all"]):
        yield " ".join(flags), ok, flags


def test_bad_input_exit_2_one_line(tmp_path, capsys):
    for what, run, flags in _bad_runs(tmp_path):
        before = sorted(p.name for p in run.iterdir()) if run.exists() else None
        code, out, err = run_cli(capsys, "replay", str(run), "--no-record", *flags)
        assert code == 2, (what, out, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (what, err)
        after = sorted(p.name for p in run.iterdir()) if run.exists() else None
        assert after == before, (what, before, after)  # nothing written


def test_bad_input_messages_name_the_problem(tmp_path, capsys):
    _, _, err = run_cli(capsys, "replay", str(make_run(tmp_path / "h", task_hash="0" * 64)))
    assert "task_hash" in err and "another task" in err
    _, _, err = run_cli(capsys, "replay", str(make_run(tmp_path / "t", topology_field="2-(1,1)")))
    assert "topology '2-(1,1)' does not match" in err
    _, _, err = run_cli(capsys, "replay", str(make_run(tmp_path / "p")), "--tol-pos", "-1")
    assert "--tol-pos" in err and "positive" in err


# ----------------------------------------------------------------------------- interruption
def test_interrupt_leaves_no_partial_file(tmp_path, capsys, monkeypatch):
    run = make_run(tmp_path / "run")
    assert run_cli(capsys, "replay", str(run), "--no-record")[0] == 0
    old = (run / "validation.json").read_bytes()
    names = sorted(p.name for p in run.iterdir())
    real = Path.write_text

    def interrupted(self, text, *a, **k):  # half of the file, then Ctrl-C
        real(self, text[: len(text) // 2], *a, **k)
        raise KeyboardInterrupt

    monkeypatch.setattr(Path, "write_text", interrupted)
    code, _, err = run_cli(capsys, "replay", str(run), "--no-record", "--tol-rot", "1e-8")
    assert code == 130 and "interrupted" in err
    assert sorted(p.name for p in run.iterdir()) == names  # no temporary file left
    assert (run / "validation.json").read_bytes() == old  # the previous verdict is intact
    monkeypatch.undo()

    fresh = make_run(tmp_path / "fresh")

    def stop(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(replayer.Replayer, "block_errors", stop)  # the replay of every candidate
    code, _, _ = run_cli(capsys, "replay", str(fresh), "--no-record")
    assert code == 130
    assert not (fresh / "validation.json").exists() and not (fresh / "validation.npz").exists()
    assert sorted(p.name for p in fresh.iterdir()) == ["candidates.npz", "task.json"]


# ----------------------------------------------------------------------------- MuJoCo paths
def test_batch_path_matches_simgen_mapping_path():
    """The in-place batch model and simgen's full model (DesignMapping) give the same residuals."""
    topo = "2-(1-(1,1),1)"
    tj, axes, angles = ground_truth_task(topo, 7)
    task = task_from_dict(tj)
    rng = np.random.default_rng(3)
    J = axes.shape[0]
    A = np.stack([axes] + [shift_axis(axes[None], 0, j, rng.normal(size=3) * 0.1)[0] for j in range(4)])
    Q = np.repeat(angles[None], len(A), 0) + np.concatenate([np.zeros((1, 3, J)), rng.normal(size=(4, 3, J)) * 0.1])
    Q[:, 0] = 0
    rep = replayer.Replayer(task, A[0])
    pos, rot = rep.fingertip_errors(A, Q, progress=False)
    for n in range(len(A)):
        tips = rep.site_poses(A[n], Q[n])  # (M, b, 8) via DesignMapping.apply on the full model
        p, r = dq.pose_error(tips, np.swapaxes(task.poses, 0, 1))
        np.testing.assert_allclose(pos[n], p.T, rtol=1e-9, atol=1e-12 * task.length_scale)
        np.testing.assert_allclose(rot[n], r.T, rtol=1e-7, atol=1e-12)
    assert pos[0].max() < 1e-12 * task.length_scale and (pos[1:].max(axis=(1, 2)) > 1e-4).all()


def test_batch_calls_cover_uneven_counts():
    """Several candidates per kinematics call, with a short last call: every row is its own."""
    tj, axes, angles = ground_truth_task("2", 1)
    task = task_from_dict(tj)
    A = np.stack([shift_axis(axes[None], 0, 1, [0.01 * n, 0, 0])[0] for n in range(11)])
    Q = np.repeat(angles[None], 11, 0)
    rep = replayer.Replayer(task, A[0])
    pos, _ = rep.fingertip_errors(A, Q, chunk=5, progress=False)
    one = np.stack([rep.fingertip_errors(A[n:n + 1], Q[n:n + 1], progress=False)[0][0] for n in range(11)])
    np.testing.assert_allclose(pos, one, rtol=1e-12, atol=1e-13)
    assert np.all(np.diff(pos[:, 0, 2]) > 0)  # the error grows with the offset: rows not mixed up


# ----------------------------------------------------------------------------- motion
@pytest.mark.parametrize("unwrap", [motion.unwrap_angles, kinematics.unwrap_angles], ids=["replay", "synth"])
def test_unwrap_picks_nearest_equivalent_angle(unwrap):
    # The replay and the models (simgen, through synth.kinematics) must unwrap alike.
    a = np.array([[0.0, 0.0], [3.0, -3.1], [-3.0, 3.1]])
    u = unwrap(a)
    np.testing.assert_allclose(np.mod(u - a + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-12)  # equivalent angles
    assert np.abs(np.diff(u, axis=0)).max() <= np.pi
    np.testing.assert_allclose(u[2], [2 * np.pi - 3.0, 3.1 - 2 * np.pi])


def test_motion_continuity_check_catches_spins():
    a = np.array([[0.0], [3.0], [-3.0]])  # 3.0 -> -3.0 is a 0.28 rad move, not a 6 rad spin
    frames = 20
    bound = motion.motion_step_bound(frames)
    phase, q, tf = motion.motion_angles(a, frames)
    assert len(phase) == 2 * frames + 1 and phase[0] == 1.0 and phase[-1] == 3.0
    assert list(np.flatnonzero(tf >= 0)) == [0, frames, 2 * frames] and list(tf[tf >= 0]) == [0, 1, 2]
    assert np.abs(np.diff(q, axis=0)).max() <= bound
    _, raw, _ = motion.motion_angles(a, frames, unwrap=False)
    assert np.abs(np.diff(raw, axis=0)).max() > bound


def test_trace_fields(tmp_path):
    tj, axes, angles = ground_truth_task(HAND4, 2)
    task = task_from_dict(tj)
    tol = tolerance.default_tolerance(task)
    rep = replayer.Replayer(task, axes)
    frames = 5
    tr = rep.trace(7, axes, angles, frames, tol, mjcf_xml="<mujoco/>")
    F, J, b, M = 2 * frames + 1, 8, 4, 3
    assert tr.candidate_id == 7 and tr.passed
    assert tr.times.shape == tr.phase.shape == tr.task_frame.shape == (F,) and tr.times[0] == 0
    assert tr.qpos.shape == (F, J) and tr.joint_axes.shape == (F, J, 6) and tr.joint_anchors.shape == (F, J, 3)
    assert tr.body_poses.shape == (F, len(tr.body_names), 8) and len(tr.body_names) == J
    assert tr.fingertip_poses.shape == (F, b, 8) and tr.distance_to_target.shape == (F, b)
    assert tr.position_error.shape == tr.orientation_error.shape == (M, b)
    assert tr.targets.shape == (b, M, 8) and tr.joint_names == [f"j{k}" for k in range(J)]
    # Reference configuration: every body frame is the world frame, the axes are the design's.
    np.testing.assert_allclose(np.abs(dq.canonical_sign(tr.body_poses[0])), np.abs(dq.IDENTITY) + 0 * tr.body_poses[0],
                               atol=1e-15)
    d, ang = lines.same_line_error(tr.joint_axes[0], axes)
    assert d.max() < 1e-12 and ang.max() < 1e-12
    # Along the motion the axes stay unit lines and the anchors on them.
    assert np.abs(lines.validity_error(tr.joint_axes, task.length_scale)).max() < 1e-12
    # At the task frames the fingertips are on their targets, between them they are not.
    at = tr.task_frame >= 0
    assert tr.distance_to_target[at].max() < 1e-12 * task.length_scale
    assert tr.distance_to_target[~at].max() > 1e-3
    # Links (simgen's capsules): one per non-root joint, one per fingertip, each in the body of
    # the earlier joint, joining its line to the next line (or to the fingertip).
    assert len(tr.links) == (J - 1) + b
    tip_pos, _ = dq.to_position_quaternion(task.reference_poses)
    tol_d = 1e-9 * task.length_scale

    def on_line(x, k):
        return np.linalg.norm(np.cross(x, axes[k, :3]) - axes[k, 3:]) < tol_d

    ends = []
    for body, pts in tr.links:
        assert pts.shape == (2, 3) and body in tr.body_names
        k = int(body[1:])
        a, c = pts
        kids = [j for j in range(J) if task.topology.joint_parent[j] == k]
        tips = [i for i, br in enumerate(task.topology.branches) if br and br[-1] == k]
        ok_link = any((on_line(a, k) and on_line(c, j)) or (on_line(c, k) and on_line(a, j)) for j in kids)
        ok_tip = any((on_line(a, k) and np.allclose(c, tip_pos[i], atol=tol_d)) or
                     (on_line(c, k) and np.allclose(a, tip_pos[i], atol=tol_d)) for i in tips)
        assert ok_link or ok_tip, body
        ends.append(ok_tip)
    assert sum(ends) == b
    assert tr.mjcf_xml == "<mujoco/>"


def test_recordings_are_written_for_the_top_candidates(tmp_path, capsys):
    run = make_run(tmp_path / "run", copies=3)
    code, out, _ = run_cli(capsys, "replay", str(run), "--record-top", "2", "--frames", "4")
    assert code == 0
    assert (run / "recording.mcap").stat().st_size > 0 and (run / "recording.rrd").stat().st_size > 0
    assert "recording:" in out


# ----------------------------------------------------------------------------- the fit tolerance
def _fitted(residual_position, residual_orientation, status=10):
    from hands_kernel.candidates import Candidates

    rp, ro = np.asarray(residual_position, float), np.asarray(residual_orientation, float)
    n = rp.shape[0]
    return Candidates(axes=np.zeros((n, 2, 6)), angles=np.zeros((n, 4, 2)), ids=np.arange(n),
                      status=np.full(n, status, np.int32), residual_position=rp, residual_orientation=ro,
                      rank=np.arange(n), metrics={}, source="<test>")


def test_fit_tolerance_is_three_times_the_best_fits_largest_relative_residual():
    # Rule (docs): 3 x min over fitted candidates of max over fingertips and positions of
    # max(position error / L, orientation error), at least 1e-9. Worked by hand with L = 10:
    # candidate A: largest max(0.02 / 10, 0.001) = 0.002; candidate B: max(0.5 / 10, 1e-4) = 0.05.
    task = task_from_dict(ground_truth_task("2", seed=2, positions=4)[0])
    L = task.length_scale
    scale = L / 10.0  # residuals given for L = 10, scaled to this task
    A = ([[0.0, 0.01, 0.02, 0.005]], [[0.0, 0.001, 0.0002, 0.0]])
    B = ([[0.0, 0.5, 0.1, 0.2]], [[0.0, 1e-4, 0.0, 0.0]])
    c = _fitted(np.array([A[0], B[0]]) * scale, np.array([A[1], B[1]]))
    tol = tolerance.fit_tolerance(task, c)
    assert tol.position == pytest.approx(0.006 * L, rel=1e-12)
    assert tol.orientation == pytest.approx(0.006, rel=1e-12)
    assert tol.fit["fitted"] == 2
    # An exact fit: round-off residuals give the exact tolerance, 1e-9.
    tiny = tolerance.fit_tolerance(task, _fitted(np.full((1, 1, 4), 1e-16 * L), np.full((1, 1, 4), 1e-16)))
    assert tiny.orientation == 1e-9 and tiny.position == pytest.approx(1e-9 * L, rel=1e-12)
    # No fitted candidate: no fit tolerance (and --tol-fit is refused).
    assert tolerance.fit_tolerance(task, _fitted([[[0.0] * 4]], [[[0.0] * 4]], status=0)) is None
    with pytest.raises(Exception, match="no fitted candidates"):
        tolerance.fit_tolerance(task, _fitted([[[0.0] * 4]], [[[0.0] * 4]], status=0), "1e-6")


def test_selection_takes_at_most_one_of_ids_top_all(tmp_path):
    from hands_kernel.errors import InputError
    from hands_kernel.rundir import RunDir
    from synth.task import load_task

    run = RunDir(conftest.make_run(tmp_path / "r", "2-(1,1)", copies=3)).load(load_task)
    assert run.select(ids=[1]).rows.tolist() == [1]
    for kw in ({"ids": [0], "top": 2}, {"ids": [0], "all": True}, {"top": 1, "all": True}):
        with pytest.raises(InputError, match="at most one of --ids, --top, --all"):
            run.select(**kw)
