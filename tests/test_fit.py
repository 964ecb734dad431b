"""Issue 15: tasks with more than three positions, fitted from exact seeds (synth.fit).

Oracles: the ground-truth hand whose forward kinematics made the task (exact tasks), the
physics of Gaussian noise and the first-order sensitivity of the exact synthesis (noisy tasks),
the pre-change solver's output stored in tests/golden/solve_m3.npz (three positions), and
MuJoCo (validate replay of a fitted run).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from binary_hands.cli import main
from hands_kernel.candidates import load_candidates
from synth import dq, lines
from synth.groundtruth import ground_truth_task
from synth.kinematics import fingertip_errors
from synth.rr import Status
from synth.solve import FIT_ARRAYS, solve_task, solve_to_directory
from synth.task import task_dict, task_from_dict

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

S1 = "2-(1,1)"
S2 = "2-(1-(1,1),1-(1,1))"
GOLDEN = Path(__file__).parent / "golden" / "solve_m3.npz"


def _design_error(axes, gt_axes, L):
    """Largest joint-line distance (relative to L) and angle of each candidate from the ground
    truth."""
    d, a = lines.same_line_error(axes, gt_axes[None])
    return np.maximum(d / L, a).max(axis=1)


def _gt_row(c, gt_axes, L):
    err = _design_error(c.axes, gt_axes, L)
    return int(np.argmin(err)), float(err.min())


@pytest.mark.parametrize("topology,seed,M", [(S1, 1, 4), (S1, 2, 5), (S1, 7, 5), (S2, 0, 5)])
def test_exact_task_recovers_ground_truth(topology, seed, M):
    data, gt_axes, gt_angles = ground_truth_task(topology, seed=seed, positions=M)
    task = task_from_dict(data)
    res = solve_task(task)
    c, L = res.candidates, task.length_scale
    assert np.all(c.status == Status.FITTED)
    r, err = _gt_row(c, gt_axes, L)
    assert err <= 1e-6
    # Angles too: the same configuration at every position (modulo 2 pi, and the sign of a line
    # flipped in sense).
    sense = np.sign(np.sum(c.axes[r, :, :3] * gt_axes[:, :3], axis=-1))
    dth = np.angle(np.exp(1j * (c.angles[r] * sense - gt_angles)))
    assert np.abs(dth).max() <= 1e-6
    # Residuals 1e-9 relative: the stored FK residuals and the fit's own.
    assert c.residual_position[r].max() <= 1e-9 * L and c.residual_orientation[r].max() <= 1e-9
    assert res.fit_arrays["fit_max_residual"][r] <= 1e-9
    # An exact design ties at the residual floor, so it is ranked first.
    assert r == 0
    assert res.summary["verified"] >= 1 and res.summary["positions"] == M


def test_fixed_axes_are_honoured():
    data, gt_axes, _ = ground_truth_task(S1, seed=3, positions=5, fixed_joints=(0, 1))
    task = task_from_dict(data)
    c = solve_task(task).candidates
    # Pre-designed lines are kept bit for bit in every candidate (the task's normalised lines).
    for j in (0, 1):
        assert np.array_equal(c.axes[:, j], np.broadcast_to(task.fixed_axes[j], c.axes[:, j].shape))
    r, err = _gt_row(c, gt_axes, task.length_scale)
    assert err <= 1e-6 and r == 0


def test_all_triples_merge_duplicates_and_random():
    data, gt_axes, _ = ground_truth_task(S1, seed=4, positions=4)
    task = task_from_dict(data)
    res = solve_task(task, triples="all")
    c = res.candidates
    assert res.summary["fit"]["seed_triples"] == [[1, 2, 3], [1, 2, 4], [1, 3, 4], [2, 3, 4]]
    # Every triple of an exact task holds the ground truth: four seeds fit to it, one is kept.
    assert res.summary["fit"]["merged_duplicates"] >= 3
    err = _design_error(c.axes, gt_axes, task.length_scale)
    assert np.sum(err <= 1e-6) == 1
    # A triple without position 1 is re-referenced: its seed still finds the ground truth.
    r = solve_task(task, triples="random:1")
    assert len(r.summary["fit"]["seed_triples"]) == 1
    assert _gt_row(r.candidates, gt_axes, task.length_scale)[1] <= 1e-6


def test_triple_not_holding_position_one_recovers_ground_truth():
    from synth import fit

    data, gt_axes, gt_angles = ground_truth_task(S1, seed=5, positions=5)
    task = task_from_dict(data)
    orig = fit.choose_triples
    try:
        fit.choose_triples = lambda M, spec, **kw: [(1, 2, 4)]
        fr = fit.fit_task(task)
    finally:
        fit.choose_triples = orig
    err = _design_error(fr.axes, gt_axes, task.length_scale)
    assert err.min() <= 1e-6
    r = int(np.argmin(err))
    assert fr.angles[r, 0].tolist() == [0.0] * 4  # re-referenced to position 1
    # The seed is exact before any fitting: the exact triple design, its IK at positions 1 and 4,
    # and the change of reference configuration reproduce the task to round-off. (Checked on the
    # seeds themselves: the fitted row kept for the ground truth may be another seed that
    # converged to it, the merge keeping the lower residual.)
    from synth.hand import HandSynthesis

    sub = task_from_dict(task_dict(task.topology, task.poses[:, [1, 2, 4]]))
    c = HandSynthesis(sub).all_candidates()
    ang = np.full((c["axes"].shape[0], 5, 4), np.nan)
    ang[:, [1, 2, 4]] = c["angles"]
    ax, ang = fit._ik_seeds(task, c["axes"], ang, 1)
    k = int(np.argmin(_design_error(ax, gt_axes, task.length_scale)))
    prob = fit._Problem(task)
    prob.set_seed(ax[k])
    r0 = prob.fun(np.concatenate([np.zeros(prob.n_line), ang[k, 1:].reshape(-1)]))
    assert np.sqrt(np.mean(r0 ** 2)) <= 1e-9


def test_noisy_task_residual_of_order_sigma_and_within_sensitivity_bound():
    from synth.sensitivity import axis_sensitivity, predict_movement

    sigma = 1e-5
    data, gt_axes, _ = ground_truth_task(S1, seed=2, positions=5)
    clean = task_from_dict(data)
    L = clean.length_scale
    rng = np.random.default_rng(11)
    noisy_poses = dq.perturb_poses(clean.poses, rng, sigma * L, sigma)
    noisy = task_from_dict(task_dict(clean.topology, noisy_poses))
    res = solve_task(noisy)
    c = res.candidates
    r, err = _gt_row(c, gt_axes, L)
    rms = res.fit_arrays["fit_rms"][r]
    # Residual vector: 6 components per fingertip and position 2..5 (48), each with noise of
    # standard deviation ~sigma (relative); the fit absorbs its 4 x 4 + 4 x 4 = 32 parameters,
    # leaving RMS ~ sigma sqrt(16 / 48) ~ 0.6 sigma (position 1's noise moves the reference too).
    assert 0.1 * sigma <= rms <= 3 * sigma
    assert r == 0  # the best fit is the ground truth's
    # First-order bound: the exact three-position synthesis of the spread triple moves the
    # ground truth by `pred` (expected largest axis movement) under this noise; five positions
    # average the noise, so the fit moves it no more than a few times that (one draw, not a mean).
    sub = task_from_dict(task_dict(clean.topology, clean.poses[:, [0, 2, 4]]))
    sens = axis_sensitivity(sub)
    k = int(np.argmin(_design_error(sens.axes, gt_axes, L)))
    d, a = predict_movement(sens, sigma * L, sigma)
    bound = max(d[k] / L, a[k])
    assert err <= 4.0 * bound
    assert err > 0.0


#: Safety factor over the RR solver's own error estimate (``stage_error_estimate``, relative to the
#: stage's unit spread) when comparing with results stored on another machine: the estimate bounds
#: the rounding of the closed form to first order, so ten times it cannot be reached by a correct
#: solver on any CPU, while a changed solution moves by whole percents of the hand.
ESTIMATE_FACTOR = 10.0


def test_three_positions_match_the_stored_solver_and_are_never_fitted(monkeypatch):
    """The M = 3 path never enters the fit, and gives the stored solver's designs (written by an
    earlier solver on another machine) within the error the solver itself estimates."""
    import synth.fit

    def boom(*a, **k):
        raise AssertionError("the M = 3 path entered synth.fit")

    monkeypatch.setattr(synth.fit, "fit_task", boom)
    g = np.load(GOLDEN)
    for name in ("s1", "s2"):
        task = task_from_dict(json.loads(str(g[f"{name}_task"])), name)
        res = solve_task(task)
        assert res.fit_arrays is None
        c, L = res.candidates, task.length_scale
        for k in ("ids", "status"):
            assert np.array_equal(getattr(c, k), g[f"{name}_{k}"]), k
        est = np.maximum(g[f"{name}_stage_error_estimate"], np.finfo(float).eps)  # (N,) relative
        tol = ESTIMATE_FACTOR * est
        # Directions are unitless; moments and residuals are lengths: the error in the stage's
        # unit frame times the spread, plus the direction error carried out to the task's centroid.
        reach = L + float(np.linalg.norm(dq.to_position_quaternion(task.poses)[0].reshape(-1, 3).mean(axis=0)))
        assert np.all(np.abs(c.axes[..., :3] - g[f"{name}_axes"][..., :3]) <= tol[:, None, None])
        assert np.all(np.abs(c.axes[..., 3:] - g[f"{name}_axes"][..., 3:]) <= tol[:, None, None] * reach)
        assert np.all(np.abs(c.angles - g[f"{name}_angles"]) <= tol[:, None, None])
        assert np.all(np.abs(c.residual_position - g[f"{name}_residual_position"]) <= tol[:, None, None] * reach)
        assert np.all(np.abs(c.residual_orientation - g[f"{name}_residual_orientation"]) <= tol[:, None, None])
        assert np.all(c.max_position_error <= 1e-9 * L) and np.all(c.max_orientation_error <= 1e-9)
        for k, v in c.metrics.items():
            want = g[f"{name}_metric_{k}"]
            both = np.isfinite(want)
            assert np.array_equal(np.isfinite(v), both), k
            assert np.all(np.abs(v[both] - want[both]) <= tol[both] * np.maximum(np.abs(want[both]), 1.0)), k
        # The rank is an integer decided by the metric: exact here because the stored metric
        # values are far apart compared with the tolerance above (checked), so no CPU can swap two.
        m = np.sort(g[f"{name}_metric_size"])
        assert np.min(np.diff(m)) > 1e3 * ESTIMATE_FACTOR * est.max() * m.max()
        assert np.array_equal(c.rank, g[f"{name}_rank"])
    with pytest.raises(Exception, match="--triples"):
        solve_task(task_from_dict(json.loads(str(g["s1_task"]))), triples="all")


def test_candidates_file_has_fit_arrays(tmp_path):
    data, gt_axes, _ = ground_truth_task(S1, seed=1, positions=5)
    out = tmp_path / "run"
    s = solve_to_directory(data, out)
    c = load_candidates(out)
    assert c.angles.shape[1] == 5 and np.all(c.status == Status.FITTED)
    with np.load(out / "candidates.npz") as z:
        for k in FIT_ARRAYS:
            assert k in z.files and z[k].shape[0] == c.count
        assert z["fit_seed_triple"].tolist()[0] == [1, 3, 5]
        assert np.all(np.diff(z["fit_rms"][:1]) >= 0)
    summary = json.loads((out / "candidates.json").read_text())
    assert summary["candidates"][0]["status"] == "FITTED" and summary["fit"]["triples"] == "spread"
    assert s["stored"] == c.count


def _write(tmp_path, data, name="t.json"):
    p = tmp_path / name
    p.write_text(json.dumps(data))
    return str(p)


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d["fingertips"][1]["poses"].pop(), "has 4 poses, fingertip 1 has 5"),
    (lambda d: d.update(topology="2-(2,1)"), "5 positions per fingertip are fitted"),
    (lambda d: [f["poses"].__delitem__(slice(2, None)) for f in d["fingertips"]], "at least 3"),
    (None, "--triples 'bogus'"),
])
def test_refusals_one_line_exit_2(tmp_path, capsys, mutate, needle):
    data, _, _ = ground_truth_task(S1, seed=1, positions=5)
    args = []
    if mutate is not None:
        mutate(data)
    else:
        args = ["--triples", "bogus"]
    code = main(["solve", _write(tmp_path, data), "-o", str(tmp_path / "out"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("error: ") and "\n" not in err and needle in err
    assert not (tmp_path / "out").exists()


def test_cli_solve_and_mujoco_replay_of_fitted_run(tmp_path, capsys):
    data, gt_axes, _ = ground_truth_task(S1, seed=2, positions=5)
    run = tmp_path / "run"
    assert main(["solve", _write(tmp_path, data), "-o", str(run), "--triples", "spread"]) == 0
    out = capsys.readouterr().out
    assert "fitted 5 positions from 4 seed(s) of triple(s) 1,3,5" in out
    c = load_candidates(run)
    # MuJoCo replays the ground-truth candidate (rank 0) within the fit tolerance; the others are
    # local minima that do not reach the task and fail (exit 1 for the run).
    code = main(["replay", str(run), "--no-record"])
    rep = json.loads((run / "validation.json").read_text())
    assert rep["tolerance"]["fit"]["fitted"] == c.count
    assert rep["tolerance"]["position_relative"] == 1e-9  # exact task: the floor is round-off
    verdict = {e["id"]: e["passed"] for e in rep["candidates"]}
    assert verdict[int(c.ids[0])] is True
    assert code == (0 if all(verdict.values()) else 1)
    # An explicit fit tolerance is used and stated.
    main(["replay", str(run), "--no-record", "--tol-fit", "10"])
    rep = json.loads((run / "validation.json").read_text())
    assert rep["tolerance"]["fit"]["basis"] == "--tol-fit"
    assert rep["tolerance"]["orientation"] == 10.0
    assert all(e["passed"] for e in rep["candidates"])


def test_exact_synthesis_itself_still_takes_three_positions():
    # The stage below the fit keeps its contract: HandSynthesis refuses anything but 3 (solve
    # dispatches M > 3 to synth.fit, which hands it three-position sub-tasks only).
    from hands_kernel.errors import SynthesisError
    from synth.hand import HandSynthesis

    tj, _, _ = ground_truth_task(S1, 1, positions=4)
    with pytest.raises(SynthesisError, match="exactly 3"):
        HandSynthesis(task_from_dict(tj))


@pytest.mark.parametrize("topology,seed", [(S1, 1), (S2, 0)])
def test_stage_ik_reproduces_ground_truth_angles(topology, seed):
    # The seeds' closed-form IK, given the ground-truth lines, must return the angles whose
    # forward kinematics made the task (positions 2..M, relative to position 1).
    from synth import fit

    data, gt_axes, gt_angles = ground_truth_task(topology, seed=seed, positions=6)
    task = task_from_dict(data)
    rel = dq.mul(task.poses[:, 1:], dq.conj(task.poses[:, :1]))
    got = fit._stage_ik(task.topology, gt_axes[None], rel, task.length_scale)[0]
    assert np.abs(np.angle(np.exp(1j * (got - gt_angles[1:])))).max() <= 1e-9


def _one_ulp(task, rng):
    """``task`` with every pose entry moved by one ulp in a random direction: another CPU's last bits."""
    import dataclasses

    return dataclasses.replace(task, poses=np.nextafter(task.poses, rng.choice([-np.inf, np.inf], task.poses.shape)))


def _fitted_seed(task, index):
    """``_fit_one`` (staged) of seed ``index`` of the spread triple: ``(axes, angles, rms, rms0, nfev)``.

    Per seed, without the merge of duplicates: which of two seeds reaching one design is kept
    depends on residuals at round-off, which another CPU changes."""
    from synth import fit

    ax, an, _, _ = fit.seed_designs(task, fit.choose_triples(task.position_count, "spread"))
    return fit._fit_one(fit._Problem(task), ax[index], an[index], staged=True)


def _tasks_one_ulp_apart(task, copies=3, seed=0):
    rng = np.random.default_rng(seed)
    return [task] + [_one_ulp(task, rng) for _ in range(copies)]


def test_exact_seed_accepted_after_one_gauss_newton_check():
    from synth import fit

    data, gt_axes, _ = ground_truth_task(S1, seed=1, positions=5)
    base = task_from_dict(data)
    ax, _, _, _ = fit.seed_designs(base, fit.choose_triples(5, "spread"))
    exact = int(np.argmin(_design_error(ax, gt_axes, base.length_scale)))
    # The outcome is the same for the task and for copies one ulp away (another CPU's rounding).
    for task in _tasks_one_ulp_apart(base):
        a, g, rms, rms0, nfev = _fitted_seed(task, exact)
        # The closed-form IK leaves the exact seed at round-off; it is accepted with its first
        # evaluation and the Gauss-Newton check, and stays exact (1e-9 relative, FK of the result).
        assert rms0 <= fit._ACCEPT_RMS
        assert nfev == 2
        assert _design_error(a[None], gt_axes, task.length_scale)[0] <= 1e-6
        pe, re = fingertip_errors(task.topology, a[None], g[None], task.poses, task.reference_poses)
        assert max(pe.max() / task.length_scale, re.max()) <= 1e-9


def test_start_above_round_off_gets_the_full_least_squares():
    from synth import fit

    data, gt_axes, gt_angles = ground_truth_task(S1, seed=1, positions=5)
    task = task_from_dict(data)
    prob = fit._Problem(task)
    ang = gt_angles.copy()
    ang[1:] += 1e-7  # 1e-7 rad off: far above round-off, well inside the ground truth's basin
    ax, g, rms, rms0, nfev = fit._fit_one(prob, gt_axes, ang, staged=True)
    assert rms0 > fit._ACCEPT_RMS and nfev > 2
    assert rms <= 1e-13
    assert _design_error(ax[None], gt_axes, task.length_scale)[0] <= 1e-9


def test_budget_rule_stops_stalled_seeds_and_reports_every_seed():
    from synth import fit

    data, gt_axes, _ = ground_truth_task(S2, seed=0, positions=5)
    # Task 0 of s = 2: 14 of the 16 seeds stall in poor local minima (11-16 evaluations each), the
    # same seeds on a copy of the task one ulp away (checked), so the counts below are no accident
    # of one CPU's rounding.
    for task in _tasks_one_ulp_apart(task_from_dict(data), copies=1):
        fr = fit.fit_task(task)
        # Completeness: every seed is fitted and reported (kept, or merged into an equal design).
        assert fr.seeds == 16 and fr.ids.size + fr.merged == fr.seeds
        assert np.array_equal(np.unique(fr.ids), fr.ids)
        wrong = _design_error(fr.axes, gt_axes, task.length_scale) > 1e-3
        assert wrong.sum() >= 8
        # Seeds in a poor local minimum stop at a chunk boundary whose chunk did not divide their
        # residual by _FALL, long before the whole budget, with their residual reported.
        stalled = wrong & (fr.rms > fit._SMALL)
        assert stalled.sum() >= 8
        assert np.all(fr.iterations[stalled] < fit._MAX_NFEV)
        assert np.all(np.isfinite(fr.rms[wrong]) & (fr.max_residual[wrong] > 1e-9))


@pytest.mark.parametrize("seed,index", [(14, 2), (15, 0)])
def test_budget_rule_continues_a_falling_seed_to_an_exact_solution(seed, index):
    # s = 1, M = 5: seed `index` of the spread triple is not the ground truth's design (RMS 0.3-0.4
    # after its IK) and converges to it in 13-23 evaluations; the chunked least squares must carry
    # it past its first chunks while its residual falls. Chosen (tasks 0..29 searched) because the
    # outcome is the same for copies of the task one ulp away, which the loop checks.
    from synth import fit

    data, gt_axes, _ = ground_truth_task(S1, seed=seed, positions=5)
    for task in _tasks_one_ulp_apart(task_from_dict(data)):
        a, g, rms, rms0, nfev = _fitted_seed(task, index)
        assert rms0 > 1e-2 and nfev > 2 * fit._CHUNK
        assert _design_error(a[None], gt_axes, task.length_scale)[0] <= 1e-6
        pe, re = fingertip_errors(task.topology, a[None], g[None], task.poses, task.reference_poses)
        assert max(pe.max() / task.length_scale, re.max()) <= 1e-9


def test_bench_fit_states_and_uses_the_per_solution_definition(capsys):
    # Seconds per solution = total seconds / ground-truth-equivalent solutions found (one per task
    # at most): the seeded fit reaches the ground truth of this exact task (oracle: the hand that
    # made it), so its figure is its whole time.
    from binary_hands.bench.fit import PER_SOLUTION

    assert main(["bench", "fit", "--tasks", "1", "--stages", "1"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == PER_SOLUTION
    res = json.loads(out.splitlines()[-1])
    sd = res["sizes"]["s1"]["seeded"]
    assert sd["recovered"] == 1 and sd["share"] == 1.0
    assert sd["seconds_per_solution"] == sd["seconds"]
    assert res["definition"] == PER_SOLUTION
