"""The reproducibility contract (docs/CONVENTIONS.md, section 1): the same answer on every machine.

Oracles: the tool's own results for the unperturbed inputs, held against inputs one ulp away (what
another CPU's or library's rounding does to a generated task), and against the same run split over
another number of CPUs (which must not change one byte).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from binary_hands import examples
from binary_hands.pipeline import run_task
from synth import dq, paper
from synth.task import task_from_dict
from synth.topology import parse

pytestmark = pytest.mark.numerics


def _one_ulp(task, seed: int):
    """``task`` with every pose entry moved by one ulp up or down (random per entry)."""
    rng = np.random.default_rng(seed)
    moved = np.nextafter(task.poses, rng.choice([-np.inf, np.inf], task.poses.shape))
    return dataclasses.replace(task, poses=dq.project(moved))


@pytest.mark.parametrize("name", examples.names())
def test_every_example_one_ulp_away_has_the_same_verdicts_and_ids(tmp_path, name):
    task = task_from_dict(examples.get(name).task(), f"example {name}")
    runs = []
    for k, t in enumerate((task, _one_ulp(task, 1))):
        s = run_task(t, tmp_path / f"run{k}", quiet=True, record=False, plots=False, physics=False, models_top=1,
                     progress=False)
        runs.append(s)
    a, b = (s.report for s in runs)
    assert a.passed == b.passed and a.passed
    ea, eb = list(a.candidates), list(b.candidates)
    assert [e.id for e in ea] == [e.id for e in eb]
    assert [e.passed for e in ea] == [e.passed for e in eb]
    assert [e.rank for e in ea] == [e.rank for e in eb]
    # Residuals: round-off of the design's forward kinematics, within the acceptance tolerance
    # (1e-9 x the spread, 1e-9 rad; docs/CONVENTIONS.md) in both, and never far apart.
    L = task.length_scale
    for x, y in zip(ea, eb):
        assert max(x.max_position_error, y.max_position_error) <= 1e-9 * L
        assert max(x.max_orientation_error, y.max_orientation_error) <= 1e-9


def test_paper_example_is_determined_to_machine_precision():
    """The paper's consistent task comes from a least-squares fit of the printed tables: moving the
    tables' every number by one ulp moves the fitted angles by rounding only (~1e-14), so the
    example is the same task on every machine (regress compares its poses at 1e-12)."""
    d = paper.paper_data()
    topo = parse(d["topology"])
    axes = paper.table3_axes()
    P = paper.projected_poses()
    _, _, angles = paper.consistent_task()
    rng = np.random.default_rng(0)
    for _ in range(4):
        moved = np.nextafter(P, rng.choice([-np.inf, np.inf], P.shape))
        for k in (1, 2):
            th = paper.fit_orientations(topo, axes, moved[:, 0], moved[:, k])
            assert np.abs(th - angles[k]).max() <= 1e-12


def _run_cli_on_cpus(tmp_path: Path, cpus: set[int], out: Path, env_extra: dict) -> None:
    env = dict(os.environ, **env_extra)
    code = (f"import os, sys; os.sched_setaffinity(0, {sorted(cpus)!r}); from binary_hands.cli import main; "
            "sys.exit(main(sys.argv[1:]))")
    task = tmp_path / "task.json"
    r = subprocess.run([sys.executable, "-c", code, "run", str(task), "-o", str(out), "--no-progress"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode in (0, 1), r.stderr


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs two CPUs to split the work")
def test_same_inputs_same_bytes_at_any_cpu_and_thread_count(tmp_path):
    """An s = 4 run (65,536 candidates: the synthesis, verification and replay split in forked
    parts) on one CPU with one BLAS thread, and on two: byte-identical run directories, the rerun
    recording aside (its chunk ids are the rerun SDK's time-based unique ids), which reads back
    the same."""
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task

    task, _, _ = ground_truth_task(binary_hand(4), seed=3)
    task["unit"] = "cm"
    (tmp_path / "task.json").write_text(__import__("json").dumps(task))
    out = tmp_path / "run"
    one = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    _run_cli_on_cpus(tmp_path, {0}, out, one)
    first = _digests(out)
    (tmp_path / "first").mkdir()
    os.rename(out, tmp_path / "first" / "run")
    _run_cli_on_cpus(tmp_path, set(os.sched_getaffinity(0)), out, {})
    second = _digests(out)
    assert first.keys() == second.keys()
    differ = sorted(k for k in first if first[k] != second[k])
    # The manifest holds each file's SHA-256, the recording's too.
    assert differ in ([], [".binary-hands-run.json", "recording.rrd"]), differ
    from validate.inspect import inspect_recording

    a = inspect_recording(tmp_path / "first" / "run" / "recording.rrd")
    b = inspect_recording(out / "recording.rrd")
    assert (a.task_hash, a.topology, a.length_scale, a.fingertips) == (b.task_hash, b.topology, b.length_scale,
                                                                       b.fingertips)
    assert [c.id for c in a.candidates] == [c.id for c in b.candidates]
    for x, y in zip(a.candidates, b.candidates):
        assert x.passed == y.passed and x.physics == y.physics
        assert np.array_equal(x.position_error, y.position_error, equal_nan=True)
        assert np.array_equal(x.orientation_error, y.orientation_error, equal_nan=True)
