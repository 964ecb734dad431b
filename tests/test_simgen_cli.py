"""``python -m simgen``: model files of a run directory, selection, bad input, the benchmark."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
from test_simgen import line_errors, make_run, strict_model

import simgen
from hands_kernel.candidates import load_candidates
from hands_kernel.fileio import write_json
from hands_kernel.rundir import RunDir, id_width
from simgen.__main__ import main

ROOT = Path(__file__).resolve().parents[1]


def models(run: Path) -> list[str]:
    d = run / "models"
    return sorted(p.name for p in d.iterdir()) if d.exists() else []


def test_default_writes_the_best_ranked_candidate(tmp_path, capsys):
    run = make_run(tmp_path / "r", ids=(3, 0, 9), candidate_count=16)
    assert main([str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert models(run) == ["cand_03.xml"]
    assert out[0] == f"wrote {run / 'models' / 'cand_03.xml'}" and out[-1].startswith("1 model(s)")
    # The file is the ground-truth design (row 0) at full precision, and compiles cleanly.
    model, _ = strict_model((run / "models" / "cand_03.xml").read_text())
    c = load_candidates(run)
    mp = simgen.DesignMapping(model, c.topology)
    dist, ang = line_errors(model.jnt_pos[mp.joint_ids], model.jnt_axis[mp.joint_ids], c.axes[0])
    assert dist.max() <= 1e-12 and ang.max() <= 1e-12
    assert mp.target_count == 3 and 'model="cand_03"' in (run / "models" / "cand_03.xml").read_text()


def test_ids_top_all_and_collision(tmp_path, capsys):
    run = make_run(tmp_path / "r", ids=(3, 0, 9), candidate_count=1000)
    assert main([str(run), "--ids", "9,0"]) == 0
    assert models(run) == ["cand_000.xml", "cand_009.xml"]
    assert main([str(run), "--top", "2", "--collision"]) == 0
    assert models(run) == ["cand_000.xml", "cand_003.xml", "cand_009.xml"]
    assert 'contype="1"' in (run / "models" / "cand_003.xml").read_text()
    assert 'contype="1"' not in (run / "models" / "cand_009.xml").read_text()
    assert main([str(run), "--all"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == (2 + 1) + (2 + 1) + (3 + 1)  # files + a summary line per call
    for name in models(run):
        strict_model((run / "models" / name).read_text())
    assert [id_width(n) for n in (1, 10, 11, 1000, 1001)] == [1, 1, 2, 3, 4]
    assert RunDir(Path(run)).model_path(7, 100).name == "cand_07.xml"


def test_library_write_models(tmp_path):
    run = make_run(tmp_path / "r", ids=(0, 1), candidate_count=2)
    paths = simgen.write_models(run, ids=[1], top=None)
    assert [p.name for p in paths] == ["cand_1.xml"] and paths[0].exists()
    assert not list((run / "models").glob(".*")), "temporary files left behind"


def _bad_runs(tmp_path):
    """(name, run dir, extra args, message fragment) for each kind of bad input."""
    yield "missing", tmp_path / "nope", [], "run directory not found"
    r = make_run(tmp_path / "garbage")
    (r / "candidates.npz").write_bytes(b"not a zip file")
    yield "unreadable", r, [], "not a readable candidates file"
    r = make_run(tmp_path / "notask")
    (r / "task.json").unlink()
    yield "no task", r, [], "task file not found"
    yield "id out of range", make_run(tmp_path / "ids", ids=(0, 1)), ["--ids", "0,7"], "candidate id 7 is not stored"
    gt = load_candidates(make_run(tmp_path / "gt", ids=(0, 1))).axes
    nan = gt.copy()
    nan[1, 2, 3] = np.nan
    yield "nan", make_run(tmp_path / "nan", ids=(0, 1), axes=nan), ["--all"], "NaN"
    zero = gt.copy()
    zero[0, 1, :3] = 0.0
    yield "zero axis", make_run(tmp_path / "zero", ids=(0, 1), axes=zero), [], "length 0"
    skew = gt.copy()
    skew[1, 0, 3:] += 0.5 * skew[1, 0, :3]  # unit direction, but s . s0 != 0: passes the loader
    yield "not a line", make_run(tmp_path / "skew", ids=(0, 1), axes=skew), ["--all"], "candidate id 1: axes: joint 0"
    r = make_run(tmp_path / "topo")
    make_run(tmp_path / "other", topology="2-(1,1-(1,1))")
    (r / "task.json").write_bytes((tmp_path / "other" / "task.json").read_bytes())
    yield "topology mismatch", r, [], "does not match"
    r = make_run(tmp_path / "hash")
    make_run(tmp_path / "seed9", seed=9)
    (r / "task.json").write_bytes((tmp_path / "seed9" / "task.json").read_bytes())
    yield "another task", r, [], "synthesized for another task"
    yield "top 0", make_run(tmp_path / "top0"), ["--top", "0"], "--top 0"


def test_bad_input_one_line_status_2_no_files(tmp_path, capsys):
    cases = list(_bad_runs(tmp_path))
    for name, run, extra, fragment in cases:
        rc = main([str(run), *extra])
        err = capsys.readouterr().err
        assert rc == 2, name
        assert err.startswith("error: ") and err.count("\n") == 1 and fragment in err, (name, err)
        assert "Traceback" not in err
        assert models(run) == [], name  # nothing written, not even the good candidate 0


def test_unwritable_models_directory(tmp_path, capsys):
    run = make_run(tmp_path / "r")
    (run / "models").write_text("a file where the models directory should be")
    assert main([str(run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "models: exists and is not a folder" in err and err.count("\n") == 1


def test_argument_errors(tmp_path, capsys):
    run = make_run(tmp_path / "r")
    assert main([str(run), "--ids", "0", "--top", "1"]) == 2
    assert "not allowed with" in capsys.readouterr().err
    assert main([str(run), "--ids", "a,b"]) == 2
    assert "comma-separated" in capsys.readouterr().err
    assert models(run) == []


def test_models_of_synthesized_candidates(tmp_path):
    """End to end with the real synthesis: every candidate's XML file, replayed by MuJoCo at
    the candidate's angles, puts each fingertip on its task pose (1e-9 of the task scale)."""
    from synth import dq
    from synth.groundtruth import ground_truth_task
    from synth.solve import solve_to_directory
    from synth.task import load_task

    tj, _, _ = ground_truth_task("2-(1-(1,1),1)", seed=6)
    write_json(tmp_path / "task.json", tj)
    run = tmp_path / "run"
    solve_to_directory(tmp_path / "task.json", run)
    paths = simgen.write_models(run, all=True)
    task, c = load_task(run / "task.json"), load_candidates(run)
    assert len(paths) == c.count > 1
    for r in range(c.count):
        model, data = strict_model(RunDir(Path(run)).model_path(c.ids[r], c.candidate_count).read_text())
        mp = simgen.DesignMapping(model, task.topology)
        for k in range(task.position_count):
            data.qpos[mp.qpos_addresses] = c.angles[r, k]
            mujoco.mj_kinematics(model, data)
            t, q = dq.to_position_quaternion(task.poses[:, k])
            assert np.abs(data.site_xpos[mp.site_ids] - t).max() <= 1e-9 * task.length_scale
            R = data.site_xmat[mp.site_ids].reshape(-1, 3, 3)
            assert np.abs(R - dq.matrix_from_quat(q)).max() <= 1e-9


def test_entry_point_and_benchmark(tmp_path):
    run = make_run(tmp_path / "r")
    p = subprocess.run([sys.executable, "-m", "simgen", str(run)], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0 and models(run) == ["cand_0.xml"], p.stderr
    p = subprocess.run([sys.executable, "-m", "simgen", str(tmp_path / "missing")], cwd=ROOT, capture_output=True,
                       text=True)
    assert p.returncode == 2 and p.stderr.startswith("error: ") and p.stderr.count("\n") == 1
    p = subprocess.run([sys.executable, "-m", "simgen", "bench", "--repeats", "2", "--stages", "2"], cwd=ROOT,
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    figures = json.loads(p.stdout.strip().splitlines()[-1])
    assert figures["joints"] == 8 and figures["fingertips"] == 4
    for key in ("build_compile_ms", "from_xml_ms", "apply_ms", "apply_kinematic_ms", "model_xml_ms"):
        assert np.isfinite(figures[key]) and figures[key] > 0
    # The file the entry point wrote is the candidate: its joints, and at qpos 0 (task position 1)
    # every fingertip site on the task's reference pose (MuJoCo's own forward kinematics).
    from synth import dq
    from synth.task import load_task

    task = load_task(run / "task.json")
    model = mujoco.MjModel.from_xml_path(str(run / "models" / "cand_0.xml"))
    assert model.njnt == task.topology.joint_count == 6
    assert np.all(model.jnt_type == int(mujoco.mjtJoint.mjJNT_HINGE))  # revolute joints only
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mp = simgen.DesignMapping(model, task.topology)
    assert len(mp.site_ids) == task.fingertip_count == 3
    t, q = dq.to_position_quaternion(task.poses[:, 0])
    assert np.abs(data.site_xpos[mp.site_ids] - t).max() <= 1e-9 * task.length_scale
    assert np.abs(data.site_xmat[mp.site_ids].reshape(-1, 3, 3) - dq.matrix_from_quat(q)).max() <= 1e-9
