"""validate run / regress / bench: the whole pipeline on the built-in examples."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli

from binary_hands import examples, pipeline
from hands_kernel.candidates import load_candidates, save_flat
from hands_kernel.errors import InputError
from synth import lines
from synth.task import task_from_dict
from validate.__main__ import main as validate_main


# ----------------------------------------------------------------------------- examples
def test_registry_names_and_tasks():
    assert examples.names() == ["hand4", "rr", "pruned", "hand8", "paper"]
    assert examples.DEFAULT_EXAMPLE == "paper" and set(examples.SMALL_EXAMPLES) == {"rr", "hand4", "pruned"}
    for name in ("hand4", "rr", "pruned", "hand8"):
        ex = examples.get(name)
        task = task_from_dict(ex.task(), name)
        assert task.topology.notation == ex.topology
        assert task.position_count == 3
        assert ex.task() == ex.task()  # fixed seed: the same task every time
    assert task_from_dict(examples.get("hand4").task()).fingertip_count == 4
    assert task_from_dict(examples.get("hand8").task()).fingertip_count == 8
    assert task_from_dict(examples.get("pruned").task()).fingertip_count == 3
    with pytest.raises(InputError, match="unknown example.*hand4"):
        examples.get("nope")


# ----------------------------------------------------------------------------- regression rule
_DEFINITION = {"recipe": "synth.groundtruth.ground_truth_task('2', seed=2)", "topology": "2", "unit": "cm"}
_POSES = [[[1.0, 0, 0, 0, 0, 1.5, 0, 0]] * 3]


def _summary(**over):
    s = {"example": "x", "definition": dict(_DEFINITION), "topology": "2", "length_scale": 10.0,
         "candidates": {"enumerated": 2, "stored": 2, "passed": 2}, "passed": True,
         "max_position_error": 1e-14, "max_orientation_error": 1e-15,
         "tolerance": {"position": 1e-8, "orientation": 1e-9}, "task_poses": _POSES}
    s.update(over)
    return s


def test_compare_flags_each_kind_of_change():
    base = _summary()
    assert pipeline.compare(base, _summary()) == []
    # Round-off wobble below the floor (1e-13 relative) is not a regression.
    assert pipeline.compare(base, _summary(max_position_error=5e-13, max_orientation_error=9e-13)) == []
    assert any("max_position_error" in c for c in pipeline.compare(base, _summary(max_position_error=2e-11)))
    assert any("max_orientation_error" in c for c in pipeline.compare(base, _summary(max_orientation_error=2e-12)))
    ch = pipeline.compare(base, _summary(candidates={"enumerated": 2, "stored": 1, "passed": 1}, passed=False))
    assert "stored candidates 2 -> 1" in ch and "passed candidates 2 -> 1" in ch and "verdict pass -> fail" in ch
    # The identity is the definition (canonical inputs), never a hash of the computed task.
    other = dict(_DEFINITION, recipe="synth.groundtruth.ground_truth_task('2', seed=3)")
    assert any("definition changed" in c for c in pipeline.compare(base, _summary(definition=other)))
    metres = dict(_DEFINITION, unit="m")
    assert any("definition changed" in c for c in pipeline.compare(base, _summary(definition=metres)))
    # A task regenerated with last-digit differences (another CPU) is the same task; a real change is not.
    poses = np.array(_POSES)
    wobble = poses.copy()
    wobble[0, 1, 5] += 1e-14
    assert pipeline.compare(base, _summary(task_poses=wobble.tolist())) == []
    moved = poses.copy()
    moved[0, 1, 5] += 1e-6
    assert any("poses differ by up to" in c for c in pipeline.compare(base, _summary(task_poses=moved.tolist())))
    assert any("task changed" in c for c in pipeline.compare(base, _summary(task_poses=poses[:, :2].tolist())))


def test_every_example_has_a_canonical_definition():
    # Integers and names only: the recipe must not carry a computed float.
    for name in examples.names():
        d = examples.get(name).definition
        assert set(d) == {"recipe", "topology", "unit"} and all(isinstance(v, str) for v in d.values())
        assert "e-" not in d["recipe"] and "." not in d["recipe"].split("(")[1], d


# ----------------------------------------------------------------------------- whole pipeline
def test_run_example_writes_every_stage_and_is_deterministic(tmp_path, capsys):
    out = tmp_path / "rr"
    code, text, err = run_cli(capsys, "run", "--example", "rr", "-o", str(out), "--no-record")
    assert code == 0, text + err
    for f in ("task.json", "candidates.npz", "candidates.json", "validation.json"):
        assert (out / f).exists(), f
    models = sorted((out / "models").glob("cand_*.xml"))
    assert 1 <= len(models) <= 4
    v = json.loads((out / "validation.json").read_text())
    assert v["passed"] and v["counts"]["failed"] == 0 and v["selection"]["count"] >= 1
    assert v["worst"]["position"]["relative"] <= 1e-9
    assert "PASS" in text and "synth:" in text and "simgen:" in text
    first = (out / "validation.json").read_bytes()
    code, _, _ = run_cli(capsys, "run", "--example", "rr", "-o", str(out), "--no-record")
    assert code == 2  # exists, no --force
    code, _, _ = run_cli(capsys, "run", "--example", "rr", "-o", str(out), "--no-record", "--force")
    assert code == 0 and (out / "validation.json").read_bytes() == first


def test_corrupted_example_candidate_fails(tmp_path, capsys):
    out = tmp_path / "hand4"
    assert run_cli(capsys, "run", "--example", "hand4", "-o", str(out), "--no-record", "--models-top", "0")[0] == 0
    # The compact layout shares table rows between candidates; the flat layout of the same
    # candidates (a legitimate input) lets one candidate's axis be moved alone.
    save_flat(out / "candidates.npz", load_candidates(out))
    with np.load(out / "candidates.npz") as z:
        data = {k: z[k] for k in z.files}
    ax = data["axes"]
    row, joint = 0, 5
    c = lines.point_on_line(ax[row, joint]) + np.array([0.0, 1e-3, 0.0])
    ax[row, joint] = lines.from_point_direction(c, ax[row, joint, :3])
    np.savez(out / "candidates.npz", **data)
    # In the run the tool made, the file no longer is the one its manifest vouches for: a broken
    # run, refused before anything is replayed ...
    code, _, err = run_cli(capsys, "replay", str(out), "--no-record")
    assert code == 2 and "candidates.npz: changed since binary-hands wrote it" in err
    # ... and given as a run of one's own (no manifest, no earlier results), its candidate fails the replay.
    for name in (".binary-hands-run.json", "validation.json", "validation.npz"):
        (out / name).unlink()
    code, text, _ = run_cli(capsys, "replay", str(out), "--no-record")
    assert code == 1
    cid = int(data["ids"][row]) if "ids" in data else row
    topo = task_from_dict(json.loads((out / "task.json").read_text())).topology
    tips = [i + 1 for i in range(topo.fingertip_count) if topo.branch_mask[i, joint]]
    assert any(f"FAIL candidate {cid} fingertip {tips[0]} " in line and "position 2:" in line
               for line in text.splitlines()), text
    v = json.loads((out / "validation.json").read_text())
    assert [c["id"] for c in v["candidates"] if not c["passed"]] == [cid]


def test_run_task_file_and_bad_combinations(tmp_path, capsys):
    task_file = tmp_path / "pruned.json"
    task_file.write_text(json.dumps(examples.get("pruned").task()))
    out = tmp_path / "out"
    code, text, err = run_cli(capsys, "run", str(task_file), "-o", str(out), "--no-record", "--top", "2",
                              "--no-physics")
    assert code == 0, text + err
    v = json.loads((out / "validation.json").read_text())
    assert v["selection"]["count"] <= 2 and v["passed"]
    code, _, err = run_cli(capsys, "run", str(task_file), "--example", "rr", "-o", str(tmp_path / "x"))
    assert code == 2 and "not both" in err
    code, _, err = run_cli(capsys, "run", "--example", "nope", "-o", str(tmp_path / "y"))
    assert code == 2 and "unknown example" in err
    code, _, err = run_cli(capsys, "run", str(tmp_path / "missing.json"), "-o", str(tmp_path / "z"))
    assert code == 2 and "not found" in err and not (tmp_path / "z").exists()


def test_run_without_arguments_runs_the_default_example(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, text, _ = run_cli(capsys, "run", "--no-record", "--models-top", "1", "--no-physics")
    assert code == 0 and "built-in 'paper' example" in text
    assert (tmp_path / "runs" / "example-paper" / "validation.json").exists()
    assert run_cli(capsys, "run", "--no-record", "--models-top", "1", "--no-physics")[0] == 0  # reruns replace it


def test_regress_small_examples_match_baselines(capsys):
    code, text, err = run_cli(capsys, "regress", "--examples", ",".join(examples.SMALL_EXAMPLES))
    assert code == 0, text + err
    assert "PASS: 3 example(s)" in text


def test_larger_examples_pass_and_match_baselines(capsys):
    """hand8 (256 candidates) and the paper's example: every candidate passes at 1e-9 x scale."""
    code, text, err = run_cli(capsys, "regress", "--examples", "hand8,paper")
    assert code == 0, text + err
    for name in ("hand8", "paper"):
        b = json.loads(pipeline.baseline_path(name).read_text())
        assert b["passed"] and b["candidates"]["passed"] == b["candidates"]["stored"] > 0
        assert b["max_position_error"] <= 1e-9 * b["length_scale"] and b["max_orientation_error"] <= 1e-9


def test_regress_reports_a_changed_baseline(tmp_path, capsys, monkeypatch):
    stored = json.loads(pipeline.baseline_path("rr").read_text())
    stored["candidates"]["stored"] += 1
    stored["max_position_error"] = 1e-30
    (tmp_path / "rr.json").write_text(json.dumps(stored))
    monkeypatch.setattr(pipeline, "BASELINE_DIR", tmp_path)
    code, text, err = run_cli(capsys, "regress", "--examples", "rr")
    assert code == 1
    assert "REGRESSION rr" in err and "stored candidates" in err
    code, _, err = run_cli(capsys, "regress", "--examples", "rr,nope")
    assert code == 2 and "unknown example" in err


# ----------------------------------------------------------------------------- benchmark
def test_bench_replay_prints_figures_and_json(capsys):
    # `python -m validate bench` (no target) is the alias of `binary-hands bench replay`
    code, text, _ = run_cli(capsys, "bench", "--stages", "1", "--candidates", "40", "--slow", "2", "--source", "random",
                            main=validate_main)
    assert code == 0
    last = json.loads(text.strip().splitlines()[-1])
    assert last["candidates"] == 40 and last["joints"] == 4 and last["fingertips"] == 2
    for k in ("inplace_rate", "compile_rate", "ratio", "validate_all_seconds"):
        assert last[k] > 0
    assert last["max_residual_difference"] < 1e-9


def test_every_bench_target_is_registered_with_its_own_options():
    from binary_hands.cli import build_parser
    from binary_hands.commands import bench

    parser = build_parser()
    args = parser.parse_args(["bench", "sweep", "--tasks", "3"])
    assert args.target == "sweep" and args.tasks == 3 and callable(args.func)
    for target in bench.TARGETS:
        assert parser.parse_args(["bench", target]).target == target
