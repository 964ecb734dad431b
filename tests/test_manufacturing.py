"""Manufacturing-tolerance analysis (validate/manufacturing.py) and its CLI.

Oracles: MuJoCo measures every Monte Carlo error; the first-order prediction comes from synth's
forward kinematics (no MuJoCo), so their agreement checks both; the perturbation model is
checked against its defining statistics (Rayleigh tilt and offset magnitudes).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hands_kernel.candidates import load_candidates, save_flat
from synth import lines
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.solve import solve_to_directory
from synth.task import load_task, task_from_dict
from validate.__main__ import main as validate_main
from validate.manufacturing import Sigmas, analyze, gaussian_norm_quantiles, sample_designs, tolerance_run

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("tol") / "run"
    tj, _, _ = ground_truth_task(binary_hand(2), seed=4)
    solve_to_directory(task_from_dict(tj, "hand4"), d)
    return d


@pytest.fixture(scope="module")
def loaded(run):
    return load_task(run / "task.json"), load_candidates(run)


def _small(task):
    # Small enough that the fingertip errors are linear in the perturbations to ~1e-4 relative.
    return Sigmas(1e-6, 1e-6 * task.length_scale, 1e-6)


def test_zero_sigmas_reproduce_the_design(loaded):
    task, c = loaded
    res = analyze(task, c.axes[:4], c.angles[:4], c.ids[:4], Sigmas(0, 0, 0), 20, 1)
    assert res.mc_position[..., 2].max() <= 1e-12 * task.length_scale
    assert res.mc_orientation[..., 2].max() <= 1e-12
    assert np.all(res.predicted_position == 0) and np.all(res.predicted_orientation == 0)


def test_doubling_sigmas_doubles_p95(loaded):
    task, c = loaded
    s = _small(task)
    a = analyze(task, c.axes[:3], c.angles[:3], c.ids[:3], s, 400, 7, predict=False)
    b = analyze(task, c.axes[:3], c.angles[:3], c.ids[:3], s.scaled(2.0), 400, 7, predict=False)
    mask = a.mc_position[..., 1] > 1e-9 * task.length_scale  # position 1 without angle noise is exact
    ratio = b.mc_position[..., 1][mask] / a.mc_position[..., 1][mask]
    assert np.all(np.abs(ratio - 2.0) < 0.2)
    ratio = b.mc_orientation[..., 1] / a.mc_orientation[..., 1]
    assert np.all(np.abs(ratio - 2.0) < 0.2)


@pytest.mark.parametrize("which", ["all", "axes", "angles"])
def test_monte_carlo_agrees_with_first_order(loaded, which):
    task, c = loaded
    s = _small(task)
    s = {"all": s, "axes": Sigmas(s.axis_angle, s.axis_offset, 0.0), "angles": Sigmas(0.0, 0.0, s.joint_angle)}[which]
    res = analyze(task, c.axes[:2], c.angles[:2], c.ids[:2], s, 4000, 3)
    for mc, pr in ((res.mc_position, res.predicted_position), (res.mc_orientation, res.predicted_orientation)):
        mask = pr[..., 1] > 1e-9 * mc[..., 1].max()
        assert mask.sum() >= 8
        rel = mc[..., 1][mask] / pr[..., 1][mask]
        # 4000 samples give the p95 of a norm to ~3 %; the model is linear at these sigmas.
        assert np.all(np.abs(rel - 1.0) < 0.1), rel
    if which == "axes":  # axis errors only: the reference position is reached exactly
        assert res.mc_position[:, :, 0, 2].max() <= 1e-12 * task.length_scale


def test_monte_carlo_quantiles_are_the_sample_percentiles(loaded):
    """Oracle: the p50/p95/max of the errors of the very samples, by forward kinematics here and
    numpy.percentile at the documented 50 and 95 (not the code's own constant)."""
    from synth import dq
    from synth.kinematics import fingertip_poses

    task, c = loaded
    s = Sigmas(1e-3, 1e-3 * task.length_scale, 1e-3)
    res = analyze(task, c.axes[:1], c.angles[:1], c.ids[:1], s, 300, 9, predict=False)
    ax, an = sample_designs(task, c.axes[0], c.angles[0], s, 300, 9, cid=int(c.ids[0]))
    P = fingertip_poses(task.topology, ax[:, None], an, task.reference_poses)  # (300, M, b, 8)
    pe, re = dq.pose_error(P, np.swapaxes(task.poses, 0, 1)[None])  # (300, M, b)
    for got, err in ((res.mc_position[0], pe), (res.mc_orientation[0], re)):
        want = np.stack([np.percentile(err, 50, axis=0), np.percentile(err, 95, axis=0), err.max(axis=0)], -1)
        np.testing.assert_allclose(got, np.swapaxes(want, 0, 1), rtol=1e-7, atol=1e-12 * task.length_scale)


@pytest.mark.parametrize("variances, p50, p95", [
    # |x| of an isotropic 3-D Gaussian is chi with 3 degrees of freedom: sqrt(chi2.ppf(q, 3)).
    ((1.0, 1.0, 1.0), 1.5381722, 2.7954834),
    # One component: a half-normal, p = 2 Phi(x) - 1, so x = Phi^-1((1 + p) / 2).
    ((0.0, 0.0, 4.0), 2 * 0.6744898, 2 * 1.9599640),
])
def test_first_order_quantiles_are_those_of_the_gaussian_norm(variances, p50, p95):
    q = gaussian_norm_quantiles(np.array(variances))
    # 20,000 draws: the quantiles to ~1 % (their standard error).
    np.testing.assert_allclose(q, [p50, p95], rtol=0.03)
    from scipy.stats import chi2, norm

    assert p95 == pytest.approx(np.sqrt(chi2.ppf(0.95, 3)) if variances[0] else 2 * norm.ppf(0.975), rel=1e-6)


def test_perturbation_statistics(loaded):
    task, c = loaded
    s = Sigmas(1e-3, 2e-2, 0.0)
    ax, an = sample_designs(task, c.axes[0], c.angles[0], s, 20000, 5)
    _, ang = lines.same_line_error(c.axes[0][None], ax)
    # A tilt with two N(0, s^2) perpendicular components has mean square 2 s^2.
    np.testing.assert_allclose(np.sqrt(np.mean(ang**2)), np.sqrt(2) * s.axis_angle, rtol=0.02)
    tilt_only = sample_designs(task, c.axes[0], c.angles[0], Sigmas(0, s.axis_offset, 0), 20000, 5)[0]
    d, a = lines.distance_angle(c.axes[0][None], tilt_only)
    np.testing.assert_allclose(np.sqrt(np.mean(d**2)), np.sqrt(2) * s.axis_offset, rtol=0.02)
    assert a.max() < 1e-12
    np.testing.assert_array_equal(an, np.broadcast_to(c.angles[0], an.shape))


def test_deterministic_for_a_seed(run):
    kw = dict(top=2, axis_angle=1e-4, axis_offset=1e-3, joint_angle=1e-4, samples=50)
    a = tolerance_run(run, seed=11, **kw).report
    b = tolerance_run(run, seed=11, **kw).report
    c = tolerance_run(run, seed=12, **kw).report
    assert a["candidates"] == b["candidates"]
    assert a["candidates"] != c["candidates"]
    on_disk = json.loads((run / "tolerance.json").read_text())
    assert on_disk["seed"] == 12 and len(on_disk["candidates"]) == 2


def test_cli_budget_gate(run, capsys):
    base = [str(run), "--top", "2", "--axis-angle", "1e-4", "--axis-offset", "1e-3", "--joint-angle", "1e-4",
            "--samples", "200", "--seed", "1"]
    assert validate_main(["tolerance", *base]) == 0
    rep = json.loads((run / "tolerance.json").read_text())
    p95 = max(e["p95_position"] for e in rep["candidates"])
    assert validate_main(["tolerance", *base, "--budget-pos", str(p95 * 1.01)]) == 0
    capsys.readouterr()
    budget = p95 * 0.99
    assert validate_main(["tolerance", *base, "--budget-pos", str(budget)]) == 1
    out = capsys.readouterr().out
    within = sum(e["p95_position"] <= budget for e in rep["candidates"])
    assert "EXCEEDED" in out and f"FAIL: {within} of 2 candidate(s) within budget" in out
    rot = max(e["p95_orientation"] for e in json.loads((run / "tolerance.json").read_text())["candidates"])
    assert validate_main(["tolerance", *base, "--budget-rot", str(rot * 0.5)]) == 1


@pytest.mark.parametrize("extra, needle", [
    (["--axis-angle=-1e-3"], "--axis-angle -1e-3: must be a number, at least 0"),
    (["--axis-offset=-2"], "--axis-offset -2: must be a number, at least 0"),
    (["--joint-angle", "abc"], "--joint-angle abc: expected a number"),
    (["--samples", "0"], "--samples 0: must be an integer, at least 1"),
    (["--budget-pos", "tight"], "--budget-pos tight: expected a number"),
    (["--budget-rot", "nan"], "--budget-rot nan: must be a finite number"),
    (["--samples", "1000000000000"], "--samples 1000000000000 needs"),
])
def test_cli_bad_input(run, capsys, extra, needle):
    assert validate_main(["tolerance", str(run), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and needle in err


def test_cli_run_without_candidates(run, tmp_path, capsys):
    import shutil

    empty = tmp_path / "empty"
    shutil.copytree(run, empty)
    # Emptied in the flat layout: the compact one's tables would keep rows no index points at.
    save_flat(empty / "candidates.npz", load_candidates(run))
    with np.load(empty / "candidates.npz") as z:
        n = z["ids"].shape[0]
        arrays = {k: (z[k][:0] if z[k].ndim and z[k].shape[0] == n else z[k]) for k in z.files}
    np.savez(empty / "candidates.npz", **arrays)
    # In the run the tool made, the edited file is refused as such ...
    assert validate_main(["tolerance", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "candidates.npz: changed since binary-hands wrote it" in err
    # ... and in a run assembled by hand (no manifest) for what it holds.
    (empty / ".binary-hands-run.json").unlink()
    assert validate_main(["tolerance", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds no candidates" in err
    assert validate_main(["tolerance", str(tmp_path / "missing")]) == 2
    assert "run directory not found" in capsys.readouterr().err


def test_bench_small():
    from binary_hands.bench.tolerance import bench_tolerance

    r = bench_tolerance(stages=1, candidates=2, samples=20, slow=4)
    assert r["designs"] == 40 and r["max_residual_difference"] < 1e-12 and r["ratio"] > 1
