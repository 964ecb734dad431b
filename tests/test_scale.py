"""Scale (issue 17): compact candidate storage, export, the partitioned streaming top-K on Dask.

Oracles: forward kinematics of the stored designs against the task poses (ground-truth tasks
are exact), the flat arrays the synthesis materialises in memory (the compact file must give
them back bit for bit), the single-process streaming result (the Dask result must equal it),
and the run directory's contents after an interruption.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from binary_hands.cli import main
from hands_kernel.candidates import COMPACT_FORMAT, load_candidates, save_flat
from hands_kernel.errors import InputError
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.hand import HandSynthesis
from synth.kinematics import fingertip_errors
from synth.ranking import METRICS
from synth.solve import solve_task, solve_to_directory
from synth.task import task_from_dict


def _task_file(tmp_path: Path, s: int, seed: int = 0) -> Path:
    p = tmp_path / f"s{s}.json"
    p.write_text(json.dumps(ground_truth_task(binary_hand(s), seed)[0]))
    return p


@pytest.fixture(scope="module")
def s3_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("s3")
    task = _task_file(d, 3)
    assert main(["solve", str(task), "-o", str(d / "run"), "--quiet", "--no-progress"]) == 0
    return task, d / "run"


def test_compact_file_gives_back_the_materialised_candidates_exactly(s3_run):
    task_path, run = s3_run
    task = task_from_dict(json.loads(task_path.read_text()), str(task_path))
    with np.load(run / "candidates.npz") as z:
        assert str(z["format"]) == COMPACT_FORMAT and "axes" not in z.files
        assert z["residual_position"].dtype == np.float32
        # C order throughout (what the stages' load cache hands back; numpy writes it as it is).
        assert all(z[k].flags.c_contiguous for k in z.files)
    c = load_candidates(run)
    # Oracle 1: the flat arrays of the synthesis itself, in the stored (rank) order by id.
    hs = HandSynthesis(task)
    flat = hs.all_candidates()
    assert np.array_equal(flat["ids"], np.arange(hs.count))
    assert np.array_equal(c.axes, flat["axes"][c.ids]) and np.array_equal(c.angles, flat["angles"][c.ids])
    # Oracle 2: forward kinematics of what the file gives back reaches every task pose.
    pe, re = fingertip_errors(task.topology, c.axes, c.angles, task.poses, task.reference_poses)
    assert c.count == 256 and pe.max() <= 1e-9 * task.length_scale and re.max() <= 1e-9
    # Residuals are kept to float32 precision (relative 2^-24).
    assert np.allclose(c.residual_position, pe, rtol=2 ** -23, atol=0)
    # A few rows without materialising the rest are the same rows.
    rows = [5, 0, 255]
    ax, an = load_candidates(run).axes_of(rows)
    assert np.array_equal(ax, c.axes[rows]) and np.array_equal(an, c.angles[rows])


def test_a_reread_file_is_its_own_bytes_and_shares_nothing(s3_run, tmp_path):
    # The stages' repeated loads of one file skip inflating it; they must still read the file
    # as it is now (rewritten in place, same size) and hand out arrays nobody else holds.
    import shutil

    from hands_kernel import candidates as cmod

    _, run = s3_run
    path = tmp_path / "candidates.npz"
    shutil.copy(run / "candidates.npz", path)
    cmod._LAST.clear()
    cold = load_candidates(path)
    warm = load_candidates(path)
    for k in ("ids", "status", "residual_position", "residual_orientation"):
        assert np.array_equal(getattr(cold, k), getattr(warm, k)) and getattr(cold, k) is not getattr(warm, k)
    assert np.array_equal(cold.axes, warm.axes) and not np.shares_memory(cold.tables.axes[0], warm.tables.axes[0])
    cold.metrics["size"][:] = -1.0  # a caller's edit of its own arrays
    assert (load_candidates(path).metrics["size"] >= 0).all()
    # Rewritten in place (the same inode): another ranking's metric, read as written.
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["metric_size"] = arrays["metric_size"][::-1].copy()
    with open(path, "r+b") as f:
        f.truncate(0)
        np.savez(f, **arrays)
    assert np.array_equal(load_candidates(path).metrics["size"], warm.metrics["size"][::-1])
    # save_candidates remembers what it wrote: the next load gives what a cold load gives.
    cmod.save_candidates(tmp_path / "again.npz", warm)
    primed = load_candidates(tmp_path / "again.npz")
    cmod._LAST.clear()
    fresh = load_candidates(tmp_path / "again.npz")
    assert np.array_equal(primed.axes, fresh.axes) and np.array_equal(primed.residual_position,
                                                                      fresh.residual_position)
    assert all(np.array_equal(primed.metrics[k], fresh.metrics[k], equal_nan=True) for k in fresh.metrics)


def test_export_writes_the_flat_layout_and_both_layouts_read_alike(s3_run, tmp_path, capsys):
    _, run = s3_run
    out = tmp_path / "full.npz"
    assert main(["export", str(run), "--npz", str(out)]) == 0
    with np.load(out) as z:
        assert "format" not in z.files and z["axes"].shape == (256, 16, 6) and z["axes"].dtype == np.float64
    a, b = load_candidates(run), load_candidates(out)
    assert b.tables is None and a.tables is not None
    for k in ("axes", "angles", "ids", "status", "rank", "residual_position", "residual_orientation"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert all(np.array_equal(a.metrics[m], b.metrics[m], equal_nan=True) for m in METRICS)
    capsys.readouterr()
    assert main(["export", str(run), "--npz", str(out)]) == 2  # exists
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "exists" in err and str(out) in err


def test_compact_file_errors_are_one_line(s3_run, tmp_path):
    _, run = s3_run
    with np.load(run / "candidates.npz") as z:
        data = {k: z[k] for k in z.files}
    bad = dict(data, index=data["index"].copy())
    bad["index"][3, 2] = data["table_axes_2"].shape[0]
    np.savez(tmp_path / "a.npz", **bad)
    with pytest.raises(InputError, match=r"field 'index': row \d+ of table 2 does not exist"):
        load_candidates(tmp_path / "a.npz")
    bad = dict(data, table_joints_3=np.array([0, 0]))
    np.savez(tmp_path / "b.npz", **bad)
    with pytest.raises(InputError, match="not every joint 0..J-1 once"):
        load_candidates(tmp_path / "b.npz")
    bad = dict(data, format=np.array("binary-hands-candidates/9"))
    np.savez(tmp_path / "c.npz", **bad)
    with pytest.raises(InputError, match="not a known candidates format"):
        load_candidates(tmp_path / "c.npz")


def test_flat_files_of_earlier_versions_still_load(s3_run, tmp_path):
    _, run = s3_run
    c = load_candidates(run)
    save_flat(tmp_path / "candidates.npz", c)
    d = load_candidates(tmp_path)
    assert np.array_equal(d.axes, c.axes) and d.source.endswith("candidates.npz")


def test_ties_are_broken_by_id_whatever_the_gathering_order():
    from synth import stream

    m = METRICS["size"]
    vals = np.array([2.0, 1.0, 1.0, 1.0, np.nan])
    ids = np.array([9, 7, 3, 5, 1])
    st = np.array([0, 0, 0, 0, 0])
    assert ids[stream.order(st, vals, ids, m)].tolist() == [3, 5, 7, 9, 1]
    st = np.array([0, 0, 4, 0, 0])  # a failed candidate (status class 2) goes after every verified one
    assert ids[stream.order(st, vals, ids, m)].tolist() == [5, 7, 9, 1, 3]


def test_validation_json_lists_the_top_and_the_failing_candidates_only():
    from validate.replay import JSON_CANDIDATES
    from validate.report import CandidateEntry, Counts, Selection, TaskInfo, ToleranceInfo, ValidationReport

    def report(n):
        entries = [CandidateEntry(i, i, 0, 0.0, 0.0, i % 100 != 99) for i in range(n)]
        return ValidationReport(passed=False, tolerance=ToleranceInfo(1e-6, 1e-6, 1e-6, 1.0),
                                task=TaskInfo("2-(1,1)", "h", 2, 3, 4, 1.0, ["a", "b"]), mujoco="x",
                                selection=Selection("all", n, n, n), counts=Counts(n - n // 100, n // 100),
                                candidates=entries)

    out = report(1000).listed(JSON_CANDIDATES).to_json()
    ids = [e["id"] for e in out["candidates"]]
    failing_after = [i for i in range(JSON_CANDIDATES, 1000) if i % 100 == 99]
    assert ids == list(range(JSON_CANDIDATES)) + failing_after
    assert "validation.npz has every candidate" in out["candidates_listed"]
    small = report(10)
    assert small.listed(JSON_CANDIDATES) is small


# --------------------------------------------------------------------------------- Dask




def test_s5_on_two_dask_workers_equals_the_single_process_result(client, tmp_path):
    from binary_hands.distributed import DaskStream

    raw = ground_truth_task(binary_hand(5), 0)[0]
    task = task_from_dict(raw, "<s5>")
    one = solve_task(task, top=20)
    two = solve_task(task, top=20, stream=DaskStream(client, raw))
    a, b = one.candidates, two.candidates
    assert a.count == b.count == 20 and two.summary["streamed"]
    for k in ("ids", "axes", "angles", "status", "rank", "residual_position", "residual_orientation"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert all(np.array_equal(a.metrics[m], b.metrics[m], equal_nan=True) for m in METRICS)
    # Oracle: every kept design reaches the task (ground truth is exact).
    pe, _ = fingertip_errors(task.topology, b.axes, b.angles, task.poses, task.reference_poses)
    assert pe.max() <= 1e-9 * task.length_scale
    # The first split's problems are counted on both workers.
    depth1 = [st for st in two.summary["stages"] if st["depth"] == 1]
    assert len(depth1) == 1 and depth1[0]["problems"] * 4 >= two.summary["evaluated"]


def test_interrupted_distributed_solve_leaves_nothing(client, tmp_path, monkeypatch):
    from binary_hands.distributed import DaskStream
    from synth import stream

    raw = ground_truth_task(binary_hand(5), 1)[0]
    real = stream.drive
    rounds = []

    def interrupt_after_one_round(run_round, *a, **k):
        def once(jobs):
            rounds.append(run_round(jobs))  # a real round on the workers
            raise KeyboardInterrupt
        return real(once, *a, **k)

    monkeypatch.setattr(stream, "drive", interrupt_after_one_round)
    out = tmp_path / "runs" / "big"
    out.parent.mkdir()
    with pytest.raises(KeyboardInterrupt):
        solve_to_directory(raw, out, top=10, stream=DaskStream(client, raw))
    assert rounds and not out.exists() and list(out.parent.iterdir()) == []


def test_unreachable_scheduler_fails_fast_with_one_line(tmp_path, capsys):
    task = _task_file(tmp_path, 5)
    t = time.perf_counter()
    code = main(["solve", str(task), "-o", str(tmp_path / "run"), "--top", "5", "--scheduler", "tcp://127.0.0.1:9"])
    elapsed = time.perf_counter() - t
    err = capsys.readouterr().err.strip()
    # The connection is the sweep's (binary_hands.sweep.connect): a refused TCP connection is
    # reported at once, a silent address after CONNECT_TIMEOUT_S; the bound is 5 s.
    assert code == 2 and elapsed <= 5.0, elapsed
    assert err.count("\n") == 0 and err.startswith("error: --scheduler tcp://127.0.0.1:9")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv, message", [
    (["--workers", "2"], "give --top K"),
    (["--workers", "0", "--top", "3"], "--workers 0: must be an integer, at least 1"),
    (["--workers", "2", "--top", "3", "--rank-by", "total_link_length"], "ranks by size, max_link_length"),
])
def test_distributed_flags_are_checked_before_connecting(tmp_path, capsys, argv, message):
    task = _task_file(tmp_path, 5)
    assert main(["solve", str(task), "-o", str(tmp_path / "run"), *argv]) == 2
    assert message in capsys.readouterr().err


def test_distributed_solve_is_refused_for_a_materialised_hand(s3_run, tmp_path, capsys):
    task, _ = s3_run
    assert main(["solve", str(task), "-o", str(tmp_path / "run"), "--top", "3", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "256 candidates, materialised in one process" in err and "drop --workers" in err
