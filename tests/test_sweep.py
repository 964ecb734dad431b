"""Sweeps on Dask (binary_hands/sweep/): spec checks, table atomicity, faults, resume, perturbations.

The Dask tests share one local cluster of 2 worker processes (module fixture). The machinery
is exercised with a stand-in pipeline (:func:`stand_in_pipeline`) that writes the documented run
directory files from the task by a real, deterministic and pose-continuous computation, so
that the tests do not depend on the synthesis' speed; ``test_sweep_matches_pipeline`` runs the
real pipeline when it is installed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from binary_hands import sweep
from binary_hands.commands import sweep as sweep_command
from binary_hands.sweep.spec import task_slug
from hands_kernel import cli
from hands_kernel.candidates import Candidates, save_candidates
from hands_kernel.errors import InputError
from hands_kernel.fileio import write_json
from synth import dq, lines
from synth.groundtruth import ground_truth_task
from synth.task import load_task, task_from_dict
from validate.report import (
    CandidateEntry,
    Counts,
    Selection,
    TaskInfo,
    ToleranceInfo,
    ValidationReport,
    Worst,
    WorstResidual,
)

ROOT = Path(__file__).resolve().parents[1]
PY = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv" / "bin" / "python").exists() else sys.executable


# ------------------------------------------------------------------------- stand-in pipeline


def stand_in_pipeline(task_path, run_dir, options):
    """Write ``candidates.npz`` and ``validation.json`` for a task (a stand-in for synth+validate).

    Candidate 0's joint ``j`` is the line through fingertip ``j % b`` at position
    ``1 + (j // b) % (M - 1)`` along that fingertip frame's z axis, candidate 1 the same along
    the x axis: continuous in the poses, so noise moves the axes by the order of the noise.
    Residuals are the poses' distance from exact displacements (0 up to rounding).
    """
    task = load_task(task_path)
    topo = task.topology
    b, M, J = task.fingertip_count, task.position_count, topo.joint_count
    R, t = dq.to_rotation_translation(task.poses)  # (b, M, 3, 3), (b, M, 3)
    axes = np.zeros((2, J, 6))
    for j in range(J):
        i, m = j % b, 1 + (j // b) % (M - 1)
        for n, col in enumerate((2, 0)):
            axes[n, j] = lines.from_point_direction(t[i, m], R[i, m, :, col])
    size = np.array([np.linalg.norm(lines.point_on_line(a), axis=-1).sum() for a in axes])
    order = np.argsort(size, kind="stable")
    res = np.broadcast_to(dq.validity_error(task.poses, task.length_scale), (2, b, M)).copy()
    c = Candidates(
        axes=axes[order], angles=np.zeros((2, M, J)), ids=order.astype(np.int64), status=np.zeros(2, np.int32),
        residual_position=res, residual_orientation=res, rank=np.arange(2), metrics={"size": size[order]},
        topology=topo.notation, task_hash=task.content_hash, candidate_count=2,
    )
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "task.json", task.raw)
    save_candidates(run_dir / "candidates.npz", c)
    tol, tol_rot = options.get("tol_pos") or 1e-9, options.get("tol_rot") or 1e-9
    vc = [CandidateEntry(int(c.ids[k]), int(c.rank[k]), int(c.status[k]), float(c.max_position_error[k]),
                         float(c.max_orientation_error[k]), bool(c.max_position_error[k] <= tol)) for k in range(2)]

    def worst(res, relative):
        n, i, m = np.unravel_index(int(np.argmax(res)), res.shape)
        v = float(res[n, i, m])
        return WorstResidual(v, int(c.ids[n]), int(i) + 1, int(m) + 1, v / task.length_scale if relative else None)

    n_pass = sum(v.passed for v in vc)
    report = ValidationReport(
        passed=n_pass == len(vc),
        tolerance=ToleranceInfo(tol, tol_rot, tol / task.length_scale, task.length_scale),
        task=TaskInfo(topo.notation, task.content_hash, b, M, J, task.length_scale, list(task.names)),
        mujoco="stand-in", selection=Selection("all", 2, 2, 2), counts=Counts(n_pass, len(vc) - n_pass),
        candidates=vc,
        worst=Worst(worst(c.residual_position, True), worst(c.residual_orientation, False)))
    write_json(run_dir / "validation.json", report.to_json())


def slow_stand_in(task_path, run_dir, options):
    time.sleep(0.4)  # long enough that a worker is busy when the test kills it
    stand_in_pipeline(task_path, run_dir, options)


def failing_on_rr(task_path, run_dir, options):
    if load_task(task_path).topology.notation == "2":
        raise RuntimeError("synthetic failure")
    stand_in_pipeline(task_path, run_dir, options)


# ------------------------------------------------------------------------------- fixtures




def _write_tasks(d: Path, specs):
    d.mkdir(parents=True, exist_ok=True)
    for name, topo, seed in specs:
        task, _, _ = ground_truth_task(topo, seed=seed)
        (d / f"{name}.json").write_text(json.dumps(task))


def _spec(tmp_path, obj, name="spec.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def _lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / sweep.TABLE).read_text().splitlines()]


def _strip(rec):
    return sweep.comparable_record(rec)


# ------------------------------------------------------------------------------ spec tests


def test_spec_resolves_files_globs_dirs_families(tmp_path):
    _write_tasks(tmp_path / "tasks", [("a", "2-(1,1)", 1), ("b", "2", 2)])
    p = _spec(tmp_path, {"tasks": ["tasks/*.json", "tasks"],
                         "families": [{"topology": "2-(1,1)", "count": 3, "seed": 5}]})
    s = sweep.load_spec(p)
    names = [j.name for j in s.jobs]
    assert names[:2] == ["a", "b"]  # the directory entry repeats them: run once
    assert len(s.jobs) == 5 and len(s.duplicates) == 2
    fam = [j for j in s.jobs if j.kind == "family"]
    assert len({j.hash for j in fam}) == 3
    # Family seeds are deterministic and match the generator called directly.
    d, _, _ = ground_truth_task("2-(1,1)", seed=sweep.family_seed(5, 1))
    assert fam[1].task == d
    assert sweep.load_spec(p).spec_hash == s.spec_hash


@pytest.mark.parametrize("obj, fragment", [
    ({"tasks": ["nothing/*.json"]}, "tasks[0]': pattern 'nothing/*.json' matches no file"),
    ({"tasks": ["missing.json"]}, "task file 'missing.json' not found"),
    ({"tasks": [], "families": []}, "names no task"),
    ({"task": []}, "unknown key(s) ['task']"),
    ({"families": [{"topology": "2", "count": "3", "seed": 0}]}, "families[0].count': expected an integer"),
    ({"families": [{"topology": "2", "count": 1}]}, "families[0]': missing key 'seed'"),
    ({"families": [{"topology": "2-(", "count": 1, "seed": 0}]}, "families[0].topology'"),
    ({"families": [{"topology": "2", "count": 1, "seed": 0}], "options": {"tol": 1}},
     "options': unknown key(s) ['tol']"),
    ({"families": [{"topology": "2", "count": 1, "seed": 0}], "options": {"top": 0}}, "options.top': must be >= 1"),
    ({"families": [{"topology": "2", "count": 1, "seed": 0}],
      "perturb": {"count": 2, "sigma_position": -1, "sigma_rotation": 0}}, "perturb.sigma_position': must be >= 0"),
    ({"families": [{"topology": "2", "count": 1, "seed": 0}],
      "perturb": {"count": 2, "sigma_position": 0.1}}, "perturb': missing key 'sigma_rotation'"),
    ({"tasks": [{"pth": "a.json"}]}, "tasks[0]': unknown key(s) ['pth']"),
])
def test_spec_errors_name_file_and_field(tmp_path, obj, fragment):
    p = _spec(tmp_path, obj)
    with pytest.raises(InputError) as e:
        sweep.load_spec(p)
    msg = str(e.value)
    assert str(p) in msg and fragment in msg and "\n" not in msg


def test_spec_not_json(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{tasks: ")
    with pytest.raises(InputError, match=r"bad.json: not valid JSON"):
        sweep.load_spec(p)


# ------------------------------------------------------------------------- perturbation


@pytest.mark.parametrize("shape", [(), (3,), (2, 3)])
def test_perturb_poses_exact_and_scaled(shape):
    rng = np.random.default_rng(0)
    P = dq.random(rng, shape + (400,), translation_scale=5.0)
    Q = dq.perturb_poses(P, np.random.default_rng(1), 1e-3, 2e-3)
    assert Q.shape == P.shape
    assert np.max(dq.validity_error(Q, 5.0)) < 1e-14
    pos, ang = dq.pose_error(P, Q)
    # E|N(0, s^2 I_3)| = s sqrt(8/pi); 400+ samples put the mean within ~5 %.
    assert np.mean(pos) == pytest.approx(1e-3 * np.sqrt(8 / np.pi), rel=0.1)
    assert np.mean(ang) == pytest.approx(2e-3 * np.sqrt(8 / np.pi), rel=0.1)
    # Pure position noise leaves the rotation alone, and vice versa.
    Q2 = dq.perturb_poses(P, np.random.default_rng(1), 0.0, 1e-3)
    assert np.max(dq.pose_error(P, Q2)[0]) < 1e-12


def test_perturbed_jobs_deterministic_and_distinct(tmp_path):
    obj = {"families": [{"topology": "2-(1,1)", "count": 2, "seed": 0}],
           "perturb": {"count": 3, "sigma_position": 1e-3, "sigma_rotation": 1e-3, "seed": 4}}
    a = sweep.spec_from_dict(obj, str(tmp_path / "s.json"))
    b = sweep.spec_from_dict(obj, str(tmp_path / "s.json"))
    assert [j.hash for j in a.jobs] == [j.hash for j in b.jobs]
    assert len({j.hash for j in a.jobs}) == 8
    kids = [j for j in a.jobs if j.kind == "perturbed"]
    assert all(k.base_hash in {j.hash for j in a.jobs if j.kind == "family"} for k in kids)


def test_job_identity_and_noise_survive_another_cpus_rounding(tmp_path, monkeypatch):
    """Identity and perturbation streams come from canonical inputs: generated tasks whose every
    float is one ulp off (another CPU) give the same job ids, spec hash and noise draws."""
    import synth.groundtruth

    obj = {"families": [{"topology": "2-(1,1)", "count": 2, "seed": 0}],
           "perturb": {"count": 2, "sigma_position": 1e-3, "sigma_rotation": 1e-3, "seed": 4}}
    a = sweep.spec_from_dict(obj, str(tmp_path / "s.json"))
    real = synth.groundtruth.ground_truth_task

    def one_ulp_off(*args, **kw):
        task, axes, angles = real(*args, **kw)
        for tip in task["fingertips"]:
            for pose in tip["poses"]:
                pose["dq"] = [float(np.nextafter(x, np.inf)) for x in pose["dq"]]
        return task, axes, angles

    monkeypatch.setattr(synth.groundtruth, "ground_truth_task", one_ulp_off)
    b = sweep.spec_from_dict(obj, str(tmp_path / "s.json"))
    assert [j.hash for j in a.jobs] == [j.hash for j in b.jobs] and a.spec_hash == b.spec_hash
    assert [j.task for j in a.jobs] != [j.task for j in b.jobs]  # the floats did move
    for ja, jb in zip(a.jobs, b.jobs):
        pa, pb = task_from_dict(ja.task).poses, task_from_dict(jb.task).poses
        assert np.abs(pa - pb).max() <= 1e-12 * max(1.0, np.abs(pa).max())  # the same noise drawn


# ------------------------------------------------------------------------------- table


def test_table_drops_partial_trailing_line_and_never_duplicates(tmp_path):
    t = sweep.ResultTable(tmp_path / "t.jsonl")
    t.load()
    assert t.append({"hash": "a", "x": 1.0}) and t.append({"hash": "b", "x": float("nan")})
    assert not t.append({"hash": "a", "x": 2.0})
    t.close()
    with open(tmp_path / "t.jsonl", "ab") as f:
        f.write(b'{"hash": "c", "x": 1')  # an append cut short
    t2 = sweep.ResultTable(tmp_path / "t.jsonl")
    recs = t2.load()
    assert list(recs) == ["a", "b"] and recs["b"]["x"] is None and t2.dropped_partial
    assert t2.append({"hash": "c", "x": 3})
    t2.close()
    assert [json.loads(x)["hash"] for x in (tmp_path / "t.jsonl").read_text().splitlines()] == ["a", "b", "c"]
    (tmp_path / "t.jsonl").write_text('{"hash": "a"}\nnot json\n{"hash": "b"}\n')
    with pytest.raises(InputError, match="line 2 is not a sweep result"):
        sweep.ResultTable(tmp_path / "t.jsonl").load()


# --------------------------------------------------------------------------- Dask sweeps


def _mixed_spec(tmp_path):
    _write_tasks(tmp_path / "tasks", [("hand_a", "2-(1,1)", 11), ("hand_b", "2-(1-(1,1),1)", 12), ("rr", "2", 13)])
    return _spec(tmp_path, {"tasks": ["tasks/*.json"],
                            "families": [{"topology": "2-(1,1)", "count": 3, "seed": 21}]})


def test_sweep_equals_direct_runs_and_reports_failures(tmp_path, client):
    spec = sweep.load_spec(_mixed_spec(tmp_path))
    out = tmp_path / "out"
    summary = sweep.run_sweep(spec, out, client, runner=failing_on_rr, progress=False)
    rows = _lines(out)
    assert len(rows) == len(spec.jobs) == 6
    assert len({r["hash"] for r in rows}) == 6
    by_hash = {r["hash"]: r for r in rows}
    for j in spec.jobs:
        direct = sweep.run_job(j, spec.options, str(tmp_path / "direct"), None, failing_on_rr)
        assert _strip(by_hash[j.hash]) == _strip(direct)
    err = [r for r in rows if r["status"] == "error"]
    assert [r["name"] for r in err] == ["rr"] and "RuntimeError: synthetic failure" in err[0]["error"]
    assert summary["errors"] == 1 and summary["done"] == 6 and summary["missing"] == 0
    assert summary["errors_list"][0]["task"] == "rr"
    ok = next(r for r in rows if r["status"] == "ok")
    assert (out / ok["run_dir"] / "candidates.npz").exists()
    from synth.topology import parse

    assert ok["best"]["id"] in (0, 1) and len(ok["best"]["axes"]) == parse(ok["topology"]).joint_count
    assert json.loads((out / sweep.SUMMARY).read_text())["spec_hash"] == spec.spec_hash


def test_killed_worker_task_reruns_elsewhere(tmp_path, client):
    spec = sweep.spec_from_dict({"families": [{"topology": "2-(1,1)", "count": 10, "seed": 3}]},
                                str(tmp_path / "s.json"))
    killed = {}
    pids = client.run(os.getpid)  # worker address -> pid, asked before the sweep so the kill is immediate

    def on_record(rec, done, total):
        if killed:
            return
        for addr, keys in client.processing().items():
            if keys and addr in pids:
                os.kill(pids[addr], signal.SIGKILL)
                killed.update(addr=addr, keys=list(keys))
                return

    out = tmp_path / "out"
    sweep.run_sweep(spec, out, client, runner=slow_stand_in, progress=False, on_record=on_record)
    assert killed, "no worker was busy when the first result came back"
    rows = _lines(out)
    assert sorted(r["hash"] for r in rows) == sorted(j.hash for j in spec.jobs)
    assert all(r["status"] == "ok" for r in rows)
    # A task the killed worker held was finished by another worker (one that finished in the
    # instant between the scheduler's answer and the kill may carry the dead worker's address).
    held = [r for r in rows if any(f"sweep-{task_slug(r['name'])}-" in str(k) for k in killed["keys"])]
    assert held and any(r["worker"] != killed["addr"] for r in held)
    ref = {j.hash: _strip(sweep.run_job(j, spec.options, str(tmp_path / "ref"), None, stand_in_pipeline))
           for j in spec.jobs}
    assert {r["hash"]: _strip(r) for r in rows} == ref
    client.wait_for_workers(2, timeout=30)  # the nanny restarts it for the next tests


def test_resume_computes_only_missing(tmp_path, client):
    spec = sweep.spec_from_dict({"families": [{"topology": "2-(1,1)", "count": 6, "seed": 8}]},
                                str(tmp_path / "s.json"))
    out = tmp_path / "out"
    sweep.run_sweep(spec, out, client, runner=stand_in_pipeline, progress=False)
    full = (out / sweep.TABLE).read_text().splitlines(keepends=True)
    # An interrupted sweep: two complete lines and half of a third.
    (out / sweep.TABLE).write_text("".join(full[:2]) + full[2][: len(full[2]) // 2])
    with pytest.raises(InputError, match="already holds this sweep: use --resume"):
        sweep.run_sweep(spec, out, client, runner=stand_in_pipeline, progress=False)
    seen = []
    s = sweep.run_sweep(spec, out, client, resume=True, runner=stand_in_pipeline, progress=False,
                        on_record=lambda r, d, t: seen.append(r["hash"]))
    assert s["run"] == {"computed": 4, "skipped": 2, "elapsed_s": s["run"]["elapsed_s"], "dropped_partial_line": True}
    first = {json.loads(x)["hash"] for x in full[:2]}
    assert len(seen) == 4 and not first & set(seen)
    rows = _lines(out)
    assert len(rows) == 6 and len({r["hash"] for r in rows}) == 6
    assert {r["hash"]: _strip(r) for r in rows} == {json.loads(x)["hash"]: _strip(json.loads(x)) for x in full}
    again = sweep.run_sweep(spec, out, client, resume=True, runner=stand_in_pipeline, progress=False)
    assert again["run"]["computed"] == 0 and len(_lines(out)) == 6


def test_perturbation_summary_scales_with_noise(tmp_path, client):
    def spec_for(sigma):
        return sweep.spec_from_dict({
            "families": [{"topology": "2-(1,1)", "count": 1, "seed": 1}],
            "perturb": {"count": 4, "sigma_position": sigma, "sigma_rotation": sigma, "seed": 2}},
            str(tmp_path / f"s{sigma}.json"))

    res = {}
    for sigma in (1e-7, 1e-5):
        s = sweep.run_sweep(spec_for(sigma), tmp_path / f"o{sigma}", client, runner=stand_in_pipeline, progress=False)
        (p,) = s["perturbation"]
        assert p["copies"] == 4 and p["matched"] == 4 and p["rank_changed"] == 0
        res[sigma] = p
    # Small noise moves the axes linearly: the per-unit figures agree across two decades.
    a, b = res[1e-7], res[1e-5]
    assert 0 < a["axis_distance"]["mean"] < b["axis_distance"]["mean"]
    assert a["distance_per_sigma_position"] == pytest.approx(b["distance_per_sigma_position"], rel=0.05)
    assert a["angle_per_sigma_rotation"] == pytest.approx(b["angle_per_sigma_rotation"], rel=0.05)


def test_match_design_handles_reordered_candidates():
    rng = np.random.default_rng(3)
    from synth.groundtruth import random_lines

    axes = random_lines(rng, (3, 4))
    base = axes[1] + 1e-6 * rng.normal(size=(4, 6))
    c = Candidates(axes=axes, angles=np.zeros((3, 3, 4)), ids=np.array([7, 8, 9]), status=np.zeros(3, np.int32),
                   residual_position=np.zeros((3, 1, 3)), residual_orientation=np.zeros((3, 1, 3)),
                   rank=np.arange(3), metrics={}, topology="3", task_hash="", candidate_count=3)
    m = sweep.match_design(c, lines.normalize(base), 10.0)
    assert m["matched_id"] == 8 and m["matched_rank"] == 1 and m["rank_changed"]
    assert m["axis_distance"] < 1e-4 and m["axis_angle"] < 1e-4
    assert m["rank0_axis_angle"] > 1e-3


# ---------------------------------------------------------------------------------- CLI


def _cli(argv):
    parser = cli.make_parser("python -m validate", "test")
    sub = parser.add_subparsers()
    sweep_command.add_parser(sub)
    return cli.run(parser, argv)


def test_cli_bad_inputs_exit_2_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("not json")
    assert _cli(["sweep", str(bad), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json: not valid JSON" in err[0]

    glob_spec = _spec(tmp_path, {"tasks": ["none/*.json"]}, "glob.json")
    assert _cli(["sweep", str(glob_spec), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "matches no file" in err[0]

    # An output directory that holds another sweep is refused before any cluster starts.
    s1 = _spec(tmp_path, {"families": [{"topology": "2", "count": 1, "seed": 0}]}, "s1.json")
    s2 = _spec(tmp_path, {"families": [{"topology": "2", "count": 2, "seed": 0}]}, "s2.json")
    out = tmp_path / "held"
    sweep.prepare_output(out, sweep.load_spec(s1), False)
    for extra in ([], ["--resume"]):
        assert _cli(["sweep", str(s2), "-o", str(out)] + extra) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "holds another sweep" in err[0]
    assert _cli(["sweep", str(s1), "-o", str(out)]) == 2
    assert "use --resume" in capsys.readouterr().err
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    assert _cli(["sweep", str(s1), "-o", str(tmp_path / "other")]) == 2
    assert "not a sweep directory" in capsys.readouterr().err


def test_cli_unreachable_scheduler_fails_fast(tmp_path):
    s = _spec(tmp_path, {"families": [{"topology": "2", "count": 1, "seed": 0}]})
    code = "import sys; from binary_hands.cli import main; sys.exit(main(sys.argv[1:]))"
    # The hang guard is the subprocess timeout; the connect timeout itself is 5 s.
    r = subprocess.run([PY, "-c", code, "sweep", str(s), "-o", str(tmp_path / "o"), "--scheduler",
                        "tcp://127.0.0.1:9"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    lines_ = r.stderr.strip().splitlines()
    assert len(lines_) == 1 and "no Dask scheduler answered within 3 s" in lines_[0] and "Traceback" not in r.stderr
    r = subprocess.run([PY, "-c", code, "sweep", str(s), "-o", str(tmp_path / "o2"), "--scheduler", "bad::addr::"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and "not a scheduler address" in r.stderr


# ------------------------------------------------------------------- the real pipeline


def test_sweep_matches_pipeline(tmp_path, client):
    """Every line equals the pipeline run on that task alone (candidates, verdict, residuals)."""
    _write_tasks(tmp_path / "tasks", [("rr_a", "2", 31), ("pair", "2-(1,1)", 32)])
    spec = sweep.load_spec(_spec(tmp_path, {"tasks": ["tasks"],
                                            "families": [{"topology": "2", "count": 2, "seed": 5}]}))
    out = tmp_path / "out"
    sweep.run_sweep(spec, out, client, progress=False)
    rows = {r["hash"]: r for r in _lines(out)}
    assert len(rows) == 4
    for j in spec.jobs:
        direct = sweep.run_job(j, spec.options, str(tmp_path / "direct"))
        assert direct["status"] == "ok", direct["error"]
        assert _strip(rows[j.hash]) == _strip(direct)
        # and the sweep's own run directory holds what the pipeline wrote there
        val = json.loads((out / rows[j.hash]["run_dir"] / "validation.json").read_text())
        assert rows[j.hash]["verdict"] == ("passed" if val["passed"] else "failed")
        assert rows[j.hash]["validation_digest"] == _digest(val)
    # and `validate run` on a task alone (a file task and a generated one) gives the same numbers
    for j in (spec.jobs[0], spec.jobs[-1]):
        f = tmp_path / f"alone-{j.hash[:8]}.json"
        f.write_text(json.dumps(j.task))
        r = subprocess.run([PY, "-m", "validate", "run", str(f), "-o", str(tmp_path / f"alone-{j.hash[:8]}"),
                            "--no-record", "--no-progress"], capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert r.returncode in (0, 1), r.stderr
        run = tmp_path / f"alone-{j.hash[:8]}"
        val = json.loads((run / "validation.json").read_text())
        from hands_kernel.candidates import load_candidates

        c = load_candidates(run)
        row = rows[j.hash]
        assert (row["candidates"], row["candidates_total"]) == (c.count, c.candidate_count)
        assert row["verdict"] == ("passed" if val["passed"] else "failed")
        assert row["validation_digest"] == _digest(val)
        assert row["worst"]["position"] == max(x["max_position_error"] for x in val["candidates"])


def _digest(val) -> str:
    return hashlib.sha256(json.dumps(val["candidates"], sort_keys=True, separators=(",", ":")).encode()).hexdigest()


_INTERRUPTED_CLI = """
import sys
sys.path.insert(0, {tests!r})
import test_sweep
from hands_kernel import cli
from binary_hands.commands import sweep as sweep_command
from binary_hands.sweep import worker

if __name__ == "__main__":
    worker.run_pipeline = test_sweep.slow_stand_in  # the CLI's pipeline, slowed down
    p = cli.make_parser("python -m validate", "t")
    sweep_command.add_parser(p.add_subparsers())
    sys.exit(cli.run(p, sys.argv[1:]))
"""


def test_cli_interrupted_then_resumed(tmp_path, client):
    """Ctrl-C during a CLI sweep keeps a valid table; --resume computes only the rest. The
    interrupt goes to the whole process group, as a terminal's Ctrl-C does: the Dask workers get
    it too, and print nothing."""
    script = tmp_path / "cli.py"
    script.write_text(_INTERRUPTED_CLI.format(tests=str(Path(__file__).parent)))
    s = _spec(tmp_path, {"families": [{"topology": "2-(1,1)", "count": 12, "seed": 9}]})
    out = tmp_path / "out"
    proc = subprocess.Popen([PY, str(script), "sweep", str(s), "-o", str(out), "--workers", "2", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            start_new_session=True)
    table = out / sweep.TABLE
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (table.exists() and len(table.read_bytes().splitlines()) >= 3):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[1:] == [lines[-1]] and "rerun with --resume" in lines[-1] and "Traceback" not in err, err
    kept = _lines(out)
    assert 3 <= len(kept) < 12 and len({r["hash"] for r in kept}) == len(kept)
    spec = sweep.load_spec(s)
    seen = []
    summary = sweep.run_sweep(spec, out, client, resume=True, runner=stand_in_pipeline, progress=False,
                              on_record=lambda r, d, t: seen.append(r["hash"]))
    assert summary["run"]["computed"] == 12 - len(kept) == len(seen)
    assert not {r["hash"] for r in kept} & set(seen)
    rows = _lines(out)
    assert sorted(r["hash"] for r in rows) == sorted(j.hash for j in spec.jobs)
    assert rows[: len(kept)] == kept


def test_cli_on_a_running_scheduler(tmp_path, client, capsys):
    """The CLI against an existing scheduler (a real cluster's entry point), real pipeline."""
    s = _spec(tmp_path, {"families": [{"topology": "2", "count": 3, "seed": 1}], "options": {"keep_runs": False}})
    out = tmp_path / "out"
    assert _cli(["sweep", str(s), "-o", str(out), "--scheduler", client.scheduler.address, "--no-progress"]) == 0
    text = capsys.readouterr()
    assert "3 task(s): 3 passed, 0 failed, 0 error(s); computed 3" in text.out
    assert f"on {client.scheduler.address}" in text.err
    rows = _lines(out)
    assert len(rows) == 3 and all(r["run_dir"] is None and r["verdict"] == "passed" for r in rows)
    assert not (out / "tasks").exists()
    # the same spec again without --resume: refused, the table untouched
    assert _cli(["sweep", str(s), "-o", str(out), "--scheduler", client.scheduler.address]) == 2
    assert _lines(out) == rows


def test_cli_address_held_by_something_else(tmp_path, capsys):
    """A port that answers with bytes that are no Dask message: a clear error, no hang."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def serve():
        with contextlib.suppress(OSError):
            while True:
                conn, _ = srv.accept()
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n" * 4)
                conn.close()

    threading.Thread(target=serve, daemon=True).start()
    s = _spec(tmp_path, {"families": [{"topology": "2", "count": 1, "seed": 0}]})
    try:
        code = _cli(["sweep", str(s), "-o", str(tmp_path / "o"), "--scheduler",
                     f"tcp://127.0.0.1:{srv.getsockname()[1]}"])
    finally:
        srv.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--scheduler tcp://127.0.0.1:" in err[0]
    # What it is, not the exception the bytes happened to cause (a MemoryError, a ValueError).
    assert "not as a Dask scheduler" in err[0] and "Error" not in err[0]
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------- package structure


_LAYERS = ("spec", "table", "worker", "summary", "client")


def _sweep_modules():
    import ast

    pkg = ROOT / "binary_hands" / "sweep"
    return {p.stem: ast.parse(p.read_text(), str(p)) for p in sorted(pkg.glob("*.py"))}


def test_sweep_package_imports_only_lower_modules_and_prints_nothing():
    """spec <- table <- worker <- client (summary on spec/table): no circle, no print in the library."""
    import ast

    mods = _sweep_modules()
    assert set(_LAYERS) | {"__init__"} == set(mods)
    allowed = {"spec": set(), "table": {"spec"}, "worker": {"spec", "table"}, "summary": {"spec", "table"},
               "client": {"spec", "table", "worker", "summary"}}
    for name, tree in mods.items():
        used = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                if node.module.startswith("binary_hands.sweep."):
                    used.add(node.module.rsplit(".", 1)[1])
                elif node.module == "binary_hands.sweep":
                    used |= {a.name for a in node.names}
                # Nothing above the sweep: commands and bench import it, never the reverse.
                assert not node.module.startswith(("binary_hands.commands", "binary_hands.bench")), (name, node.module)
            if isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute)):
                called = node.func.id if isinstance(node.func, ast.Name) else node.func.attr
                assert called not in ("print", "write") or name == "table" and called == "write", \
                    f"{name}.py line {node.lineno} calls {called}()"
        if name != "__init__":
            assert used <= allowed[name], (name, used - allowed[name])


def test_sweep_has_no_copy_of_the_pose_perturbation():
    import ast

    for name, tree in _sweep_modules().items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.Assign)):
                names = [node.name] if isinstance(node, ast.FunctionDef) else \
                    [t.id for t in node.targets if isinstance(t, ast.Name)]
                assert not {"perturb_poses", "_rotvec_quaternion", "quat_from_rotvec"} & set(names), name
    assert not hasattr(sweep, "perturb_poses")


def test_sweep_files_stay_small():
    for p in [*(ROOT / "binary_hands" / "sweep").glob("*.py"), ROOT / "binary_hands" / "commands" / "sweep.py",
              ROOT / "binary_hands" / "bench" / "sweep.py"]:
        assert len(p.read_text().splitlines()) <= 500, p
