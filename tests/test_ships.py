"""What ships is what is validated; hostile inputs are one-line errors (issue 11).

Run directories come from ``validate run`` on ground-truth tasks (:mod:`synth.groundtruth`):
the task poses are the forward kinematics of a known design, so a model file that reaches them
in MuJoCo is right by an oracle independent of synth and of the checker's own numbers.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import run_cli

from binary_hands import sweep
from hands_kernel.candidates import load_candidates, save_flat
from simgen.files import design_fingerprint, read_fingerprint, tool_version
from synth import dq, motion
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.task import load_task
from validate.__main__ import main as validate_main

HAND4 = binary_hand(2).notation  # joint-index order j0..j7 differs from MuJoCo's depth-first qpos order
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def shipped(tmp_path_factory) -> Path:
    """A validated run of a ground-truth HAND4 task with models of its 3 best candidates."""
    base = tmp_path_factory.mktemp("ships")
    task, _, _ = ground_truth_task(HAND4, seed=3)
    (base / "task.json").write_text(json.dumps(task))
    run = base / "run"
    code = validate_main(["run", str(base / "task.json"), "-o", str(run), "--models-top", "3", "--no-record",
                          "--no-progress", "--no-physics"])
    assert code == 0
    return run


@pytest.fixture
def run(shipped, tmp_path) -> Path:
    """A fresh copy of the shipped run, without its validation outputs."""
    dst = tmp_path / "run"
    shutil.copytree(shipped, dst)
    for f in ("validation.json", "validation.npz"):
        (dst / f).unlink(missing_ok=True)
    return dst


def _models(run: Path) -> list[Path]:
    return sorted((run / "models").glob("cand_*.xml"))


def _report(run: Path) -> dict:
    return json.loads((run / "validation.json").read_text())


def test_untouched_run_passes_and_every_model_file_reaches_the_task(run, capsys):
    code, out, err = run_cli(capsys, "replay", run, "--no-record", "--no-progress")
    assert code == 0, out + err
    rep = _report(run)
    assert rep["passed"] is True
    assert rep["model_files"]["checked"] == 3 and rep["model_files"]["failed"] == 0
    assert rep["model_failures"] == []
    cands = load_candidates(run)
    task = load_task(run / "task.json")
    files = {f["id"]: f for f in rep["model_files"]["files"]}
    assert set(files) == {int(i) for i in cands.ids[:3]}
    for path in _models(run):
        cid = int(path.stem.split("_")[1])
        r = cands.index_of(cid)
        rec = files[cid]
        assert rec["path"] == f"models/{path.name}" and rec["passed"] is True and rec["fingerprint_matches"] is True
        # The fingerprint is the documented SHA-256 of this candidate's arrays, read from the file.
        text = path.read_text()
        assert read_fingerprint(text) == design_fingerprint(cands.axes[r], cands.angles[r], HAND4,
                                                            task.content_hash, tool_version())
        assert len(rec["fingerprint"]) == 64
        # Oracle: MuJoCo on the file itself, angles set by joint name, fingertips at the task poses.
        m = mujoco.MjModel.from_xml_string(text)
        d = mujoco.MjData(m)
        adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")] for k in range(8)]
        assert adr != list(range(8))  # depth-first qpos order: mapping by index would be wrong here
        for k in range(task.position_count):
            d.qpos[adr] = cands.angles[r, k]
            mujoco.mj_kinematics(m, d)
            for i in range(task.fingertip_count):
                sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"tip{i + 1}")
                want = task.poses[i, k]
                R, t = dq.to_rotation_translation(want)
                assert np.abs(d.site_xpos[sid] - t).max() < 1e-9 * task.length_scale
                assert np.abs(d.site_xmat[sid].reshape(3, 3) - R).max() < 1e-9


def test_swapped_model_file_fails_naming_it(run, capsys):
    a, b = _models(run)[:2]
    shutil.copyfile(b, a)  # another candidate's (valid, passing) model under a's name
    code, out, err = run_cli(capsys, "replay", run, "--no-record", "--no-progress")
    assert code == 1
    rep = _report(run)
    assert rep["passed"] is False
    assert [f["path"] for f in rep["model_failures"]] == [f"models/{a.name}"]
    problems = rep["model_failures"][0]["problems"]
    assert any(p.startswith(f"models/{a.name}: design fingerprint") for p in problems)
    cid = int(a.stem.split("_")[1])
    entry = next(e for e in rep["candidates"] if e["id"] == cid)
    assert entry["passed"] is False
    # The candidate's own residuals are fine: only the shipped file is wrong.
    assert entry["max_position_error"] <= rep["tolerance"]["position"]
    other = [e for e in rep["candidates"] if e["id"] != cid]
    assert all(e["passed"] for e in other)
    assert "FAIL" in out


def _edit_axis(path: Path, joint: str, axis) -> None:
    text = path.read_text()
    head, body = text.split("\n", 1)  # keep the provenance comment and the fingerprint untouched
    root = ET.fromstring(body)
    j = next(e for e in root.iter("joint") if e.get("name") == joint)
    assert j.get("axis") != " ".join(repr(float(x)) for x in axis)
    j.set("axis", " ".join(repr(float(x)) for x in axis))
    path.write_text(head + "\n" + ET.tostring(root, encoding="unicode") + "\n")


def test_hand_edited_model_fails_its_own_replay(run, capsys):
    path = _models(run)[0]
    fp = read_fingerprint(path.read_text())
    _edit_axis(path, "j4", [0.0, 0.6, 0.8])  # a finger joint, unit, not the design's
    assert read_fingerprint(path.read_text()) == fp
    code, out, err = run_cli(capsys, "replay", run, "--no-record", "--no-progress")
    assert code == 1
    rep = _report(run)
    [fail] = rep["model_failures"]
    assert fail["path"] == f"models/{path.name}"
    [problem] = fail["problems"]  # the fingerprint still matches: only the replay fails
    assert problem.startswith(f"models/{path.name}: its own replay misses fingertip")
    rec = next(f for f in rep["model_files"]["files"] if f["path"] == fail["path"])
    assert rec["fingerprint_matches"] is True and rec["max_position_error"] > rep["tolerance"]["position"]


def test_recording_attaches_the_checked_file(run, capsys, monkeypatch):
    captured = {}
    from validate import recording

    def fake(run_dir, traces, task, **kw):
        captured.update({t.candidate_id: t.mjcf_xml for t in traces})
        return []

    monkeypatch.setattr(recording, "write_recordings", fake)
    cands = load_candidates(run)
    from hands_kernel.rundir import RunDir

    path = RunDir(Path(run)).model_path(int(cands.ids[0]), cands.candidate_count)  # rank 0: the recorded one
    # A harmless trailing comment: the file still passes, and is no longer what simgen would write.
    path.write_text(path.read_text() + "<!-- shipped copy -->\n")
    text = path.read_text()
    code, _, _ = run_cli(capsys, "replay", run, "--record-top", "1", "--no-progress")
    assert code == 0
    assert captured == {int(cands.ids[0]): text}


def _npz_with(run: Path, **changes) -> None:
    z = dict(np.load(run / "candidates.npz"))
    z.update(changes)
    np.savez(run / "candidates.npz", **z)


@pytest.mark.parametrize("field, make, fragment", [
    ("ids", lambda z: np.array([f"c{i}" for i in range(len(z["ids"]))]), "field 'ids': expected integers"),
    ("ids", lambda z: z["ids"].astype(float), "field 'ids': expected integers, got dtype float64"),
    ("ids", lambda z: np.zeros_like(z["ids"]), "field 'ids': id 0 appears"),
    ("ids", lambda z: z["ids"] - 5, "field 'ids': negative id"),
    ("ids", lambda z: z["ids"][:-1], "field 'ids': expected shape"),
    ("axes", lambda z: z["axes"][..., :5], "'axes' must have shape (N, J, 6)"),
    ("axes", lambda z: z["axes"].astype(str), "field 'axes': expected numbers"),
    ("angles", lambda z: z["angles"][:, :, :-1], "'angles' must have shape"),
    ("residual_position", lambda z: z["residual_position"][:, :, :1], "field 'residual_position': expected shape"),
    ("candidate_count", lambda z: np.array("many"), "field 'candidate_count': expected integers"),
])
def test_bad_candidates_npz_is_one_line_exit_2_and_writes_nothing(run, capsys, field, make, fragment):
    z = dict(np.load(run / "candidates.npz"))
    if field not in z:
        # synth writes the compact layout (stage tables + indices), which has no per-candidate
        # axes/angles; the flat layout of the same candidates is a legitimate input too.
        save_flat(run / "candidates.npz", load_candidates(run))
        z = dict(np.load(run / "candidates.npz"))
    _npz_with(run, **{field: make(z)})
    before = sorted(p.name for p in run.rglob("*"))
    for argv in (["replay", run, "--no-progress"],):
        code, out, err = run_cli(capsys, *argv)
        assert code == 2
        assert err.count("\n") == 1 and err.startswith("error: ") and fragment in err, err
        assert "candidates.npz" in err
    assert sorted(p.name for p in run.rglob("*")) == before
    # simgen reads the same file the same way
    r = subprocess.run([sys.executable, "-m", "simgen", str(run), "--all"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and fragment in r.stderr, r.stderr
    assert sorted(p.name for p in run.rglob("*")) == before


def test_pickled_object_array_is_refused(run, capsys):
    z = dict(np.load(run / "candidates.npz"))
    z["ids"] = np.array([object()] * len(z["ids"]), dtype=object)
    np.savez(run / "candidates.npz", **z)  # stores a pickle
    code, _, err = run_cli(capsys, "replay", run, "--no-progress")
    assert code == 2 and err.count("\n") == 1 and "candidates.npz" in err


@pytest.mark.parametrize("frames", ["100000000", str(motion.MAX_FRAMES + 1), "0"])
def test_frames_bounded(run, capsys, frames):
    code, out, err = run_cli(capsys, "replay", run, "--frames", frames, "--no-progress")
    assert code == 2 and err.count("\n") == 1 and f"--frames {frames}" in err
    assert not (run / "validation.json").exists()


def test_frames_at_bound_accepted():
    assert motion.check_frames(motion.MAX_FRAMES) == motion.MAX_FRAMES
    phase, q, tf = motion.motion_angles(np.zeros((2, 1)), motion.MAX_FRAMES)
    assert q.shape == (motion.MAX_FRAMES + 1, 1)


def test_family_count_too_large_is_exit_2(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"families": [{"topology": "2-(1,1)", "count": 100_000_000, "seed": 1}]}))
    code, out, err = run_cli(capsys, "sweep", spec, "-o", tmp_path / "out", "--no-progress")
    assert code == 2 and err.count("\n") == 1
    assert "families[0].count" in err and str(sweep.MAX_TASKS) in err and str(spec) in err
    assert not (tmp_path / "out").exists()
    # perturbed copies count too: 50,001 tasks with one copy each is 100,002
    spec.write_text(json.dumps({"families": [{"topology": "2", "count": 50_001, "seed": 1}],
                                "perturb": {"count": 1, "sigma_position": 1e-3, "sigma_rotation": 0}}))
    code, out, err = run_cli(capsys, "sweep", spec, "-o", tmp_path / "out", "--no-progress")
    assert code == 2 and "100002 tasks" in err


def test_sweep_with_malformed_task_goes_on_and_records_it(tmp_path):
    tasks = tmp_path / "tasks"
    tasks.mkdir()
    for name, seed in (("a", 1), ("b", 2)):
        t, _, _ = ground_truth_task("2", seed=seed)
        (tasks / f"{name}.json").write_text(json.dumps(t))
    (tasks / "broken.json").write_text("{not json")
    t, _, _ = ground_truth_task("2", seed=4)
    t["fingertips"][0]["poses"][1] = {"position": [0, 0, 0], "quaternion": [0, 0, 0, 0]}
    (tasks / "badpose.json").write_text(json.dumps(t))
    t, _, _ = ground_truth_task("2", seed=5)
    t["colour"] = "red"
    (tasks / "unknown.json").write_text(json.dumps(t))
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"tasks": ["tasks/*.json"], "options": {"keep_runs": False}}))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "validate", "sweep", str(spec), "-o", str(out), "--workers", "1",
                        "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    lines = [json.loads(x) for x in (out / sweep.TABLE).read_text().splitlines()]
    by_name = {x["name"]: x for x in lines}
    assert set(by_name) == {"a", "b", "broken", "badpose", "unknown"}
    for good in ("a", "b"):
        assert by_name[good]["status"] == "ok" and by_name[good]["verdict"] == "passed"
    for bad in ("broken", "badpose", "unknown"):
        rec = by_name[bad]
        assert rec["status"] == "error" and rec["verdict"] is None
        assert rec["source"] == str(tasks / f"{bad}.json")
        assert "\n" not in rec["error"] and f"{bad}.json" in rec["error"]
    assert "colour" in by_name["unknown"]["error"]
    summary = json.loads((out / sweep.SUMMARY).read_text())
    assert (summary["tasks"], summary["passed"], summary["failed"], summary["errors"]) == (5, 2, 0, 3)
    assert "3 error(s)" in r.stdout


def test_sweep_all_good_exits_0(tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"families": [{"topology": "2", "count": 2, "seed": 3}],
                                "options": {"keep_runs": False}}))
    r = subprocess.run([sys.executable, "-m", "validate", "sweep", str(spec), "-o", str(tmp_path / "out"),
                        "--workers", "1", "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
