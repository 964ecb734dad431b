"""The typed validation report: validation.json is exactly ``to_json()``, and reads back typed.

Oracles: the bytes of the written file (JSON of the report must be the file, key order
included), the design errors planted in the run (a joint line moved by 1e-3, a stray model
file, a joint angle off by whole turns, which is the same configuration), and the file read
back by plain ``json``; never the report's own numbers alone.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from test_validate import make_run, shift_axis

import simgen
from binary_hands import examples, pipeline
from binary_hands.commands.validate import format_validation
from hands_kernel.candidates import load_candidates
from hands_kernel.errors import InputError
from hands_kernel.fileio import dumps_json
from synth.groundtruth import ground_truth_task
from synth.task import canonical_json, load_task, task_from_dict
from validate.replay import replay_run, validate_candidates
from validate.report import (
    CandidateEntry,
    MotionFailure,
    ResidualFailure,
    ValidationReport,
)
from validate.report_files import ModelFailure
from validate.tolerance import default_tolerance

HAND4 = "2-(1-(1,1),1-(1,1))"


@pytest.fixture(scope="module")
def planted(tmp_path_factory) -> Path:
    """Four copies of an exact design: row 1 with a joint line moved 1e-3, row 2 with a joint
    angle off by three whole turns (the same configuration), models of the top 3 and a stray file."""
    run = tmp_path_factory.mktemp("report") / "run"
    _, ax, an = ground_truth_task(HAND4, 0)
    A = shift_axis(np.repeat(ax[None], 4, 0), 1, 5, [0.0, 1e-3, 0.0])
    Q = np.repeat(an[None], 4, 0)
    Q[2, 1, 0] += 6.0 * np.pi
    make_run(run, axes=A, angles=Q)
    simgen.write_models(run, top=3)
    (run / "models" / "cand_999.xml").write_text("<mujoco/>")
    return run


def test_written_file_is_to_json_and_reads_back_typed(planted):
    res = replay_run(planted, record=False, progress=False)
    text = (planted / "validation.json").read_text()
    # The one JSON form: the file is to_json() byte for byte (key order, indentation).
    assert text == dumps_json(res.report.to_json()) + "\n"
    raw = json.loads(text)
    back = ValidationReport.from_json(raw)
    assert back == res.report
    assert back.to_json() == raw and list(back.to_json()) == list(raw)

    # What was planted, read typed.
    assert back.passed is False
    assert (back.counts.passed, back.counts.failed) == (3, 1)
    assert [e.passed for e in back.candidates] == [True, False, True, True]
    assert isinstance(back.entry(2), CandidateEntry) and back.entry(2).motion.continuous  # whole turns unwrap
    assert {f.id for f in back.failures} == {1} and all(isinstance(f, ResidualFailure) for f in back.failures)
    assert back.failures_total == sum(isinstance(f, ResidualFailure) for f in back.failures) + 2  # + 2 model files
    assert all(isinstance(f, ModelFailure) for f in back.model_failures)
    assert [f.id for f in back.model_failures] == [1, 999]  # 999: the id its name gives, not stored
    assert back.model_failures[1].path == "models/cand_999.xml"
    assert back.model_files.checked == 3 and back.model_files.failed == 2
    # Every checked file's digest is of its bytes on disk.
    for f in back.model_files.files:
        assert f.sha256 == hashlib.sha256((planted / f.path).read_bytes()).hexdigest()
    # The npz named by the report is the one beside it.
    assert back.files.arrays_sha256 == hashlib.sha256((planted / "validation.npz").read_bytes()).hexdigest()
    # Sweeps digest the entries as the file holds them: the typed form gives the same digest.
    assert canonical_json([e.to_json() for e in back.candidates]) == canonical_json(raw["candidates"])
    # Tolerances are the documented defaults, relative to the task's spread.
    L = load_task(planted / "task.json").length_scale
    assert back.tolerance.position == 1e-9 * L and back.tolerance.orientation == 1e-9


def test_motion_failure_round_trips(planted, monkeypatch):
    from validate import replay

    # A bound no motion meets: every replayed motion fails its continuity check.
    monkeypatch.setattr(replay, "motion_step_bound", lambda frames: 0.0)
    task = load_task(planted / "task.json")
    cands = load_candidates(planted)
    res = validate_candidates(task, cands, np.array([0, 2]), default_tolerance(task), motion_top=2, frames=5)
    rep = res.report
    assert [f.id for f in rep.failures] == [0, 2] and all(isinstance(f, MotionFailure) for f in rep.failures)
    assert not any(e.passed for e in rep.candidates)
    assert ValidationReport.from_json(json.loads(json.dumps(rep.to_json()))) == rep
    assert "FAIL candidate 0: motion: joint step" in format_validation(rep)


def test_empty_selection_has_the_short_form(planted):
    task = load_task(planted / "task.json")
    res = validate_candidates(task, load_candidates(planted), np.array([], int), default_tolerance(task))
    j = res.report.to_json()
    assert list(j) == ["passed", "tolerance", "task", "mujoco", "selection", "counts", "candidates", "failures",
                       "failures_total", "message"]
    assert ValidationReport.from_json(j) == res.report and not res.passed
    assert format_validation(res.report).endswith("FAIL: no candidates to validate")


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("counts"), "counts"),
    (lambda d: d["candidates"][0].pop("rank"), "candidates"),
    (lambda d: d.__setitem__("worst", {"position": 3}), "worst"),
])
def test_malformed_report_is_one_line_naming_the_field(planted, edit, field):
    replay_run(planted, record=False, progress=False)
    d = json.loads((planted / "validation.json").read_text())
    edit(d)
    with pytest.raises(InputError, match=f"^x/validation.json: field '{field}': not a validation report") as e:
        ValidationReport.from_json(d, "x/validation.json")
    assert "\n" not in str(e.value)


def test_run_task_returns_a_typed_summary_and_prints_nothing(tmp_path, capsys):
    task = task_from_dict(examples.get("rr").task(), "example rr")
    summary = pipeline.run_task(task, tmp_path / "rr", record=False, models_top=1, progress=False, physics=False)
    assert capsys.readouterr().out == ""
    assert isinstance(summary, pipeline.RunSummary)
    written = json.loads((tmp_path / "rr" / "validation.json").read_text())
    assert summary.report == ValidationReport.from_json(written)
    assert summary.passed is written["passed"] is True
    assert summary.report.run == str(tmp_path / "rr")  # the final name, not the staging directory's
    assert summary.models == [str(tmp_path / "rr" / "models" / p.name)
                              for p in sorted((tmp_path / "rr" / "models").glob("cand_*.xml"))]
    lines = []
    again = pipeline.run_task(task, tmp_path / "rr", force=True, record=False, models_top=1, progress=False,
                              on_stage=lines.append)
    assert [ln.split(":")[0] for ln in lines] == ["synth", "simgen", "embody", "validate", "physics"]
    assert capsys.readouterr().out == ""
    # The physics gate is part of the verdict: physics.json's own verdict, read from the file.
    phys = json.loads((tmp_path / "rr" / "physics.json").read_text())
    assert again.passed is (written["passed"] and phys["passed"])
    assert again.to_json()["physics"]["passed"] is phys["passed"]


def test_candidate_entries_are_the_list_of_their_entries():
    # Oracle: the entries built one by one, as a list; the lazy sequence must read the same.
    from validate.report import CandidateEntries, CandidateEntry, CandidateMotion, failing_after, passed_flags

    rng = np.random.default_rng(2)
    n, b, M = 9, 2, 3
    pos, rot = rng.random((n, b, M)), rng.random((n, b, M))
    passed = np.array([1, 1, 0, 1, 0, 0, 1, 0, 1], bool)
    mot = {1: CandidateMotion(0.1, True, [1.0, 2.0], 0.0, 0.0, True)}
    ids = np.arange(100, 100 + n)
    lazy = CandidateEntries(ids, np.arange(n), np.zeros(n, int), pos.max(axis=(1, 2)), rot.max(axis=(1, 2)), passed,
                            mot, [0, 4], pos, rot, ["f1", "f2"])
    eager = [CandidateEntry(int(ids[k]), k, 0, float(pos[k].max()), float(rot[k].max()), bool(passed[k]), mot.get(k),
                            None) for k in range(n)]
    eager[0] = lazy[0]  # the detailed ones, checked below
    eager[4] = lazy[4]
    assert lazy == eager and len(lazy) == n and lazy[-1] == eager[-1] and lazy[2:5] == eager[2:5]
    assert lazy[0].fingertips[1].position_error == pos[0, 1].tolist() and lazy[1].fingertips is None
    assert [e.id for e in failing_after(lazy, 3, 2)] == [104, 105]
    assert failing_after(lazy, 3, 2) == failing_after(eager, 3, 2)
    assert np.array_equal(passed_flags(lazy), passed) and np.array_equal(passed_flags(eager), passed)
    assert lazy.by_id(106) == eager[6] and lazy.by_id(7) is None
    with pytest.raises(IndexError):
        lazy[n]
