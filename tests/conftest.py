"""Helpers shared by the test modules: one copy each (import them with ``from conftest import ...``).

- :func:`assert_close`: an elementwise bound that fails on NaN and on a shape mismatch
  (``np.testing.assert_allclose`` broadcasts and treats NaN == NaN as equal).
- :func:`assert_same_candidates`: two computations of the same candidates (two algorithms, or two
  machines) agree: integers exactly, floats within the solver's own error estimate.
- :func:`run_cli`: the one command line in-process, its exit status and captured output.
- :func:`make_run`: a run directory as ``synth`` writes it, built from a ground-truth design.
- the ``example`` fixture: the worked example's whole run (``binary-hands run --example hand4``),
  once per test module (modules write into it: plots, physics).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hands_kernel.candidates import Candidates, save_candidates
from hands_kernel.fileio import write_json
from synth.groundtruth import ground_truth_task, random_lines
from synth.task import task_from_dict

#: Default absolute bound of :func:`assert_close`: a few hundred float64 ulps of unit-sized values,
#: the accuracy every closed-form result in this project is held to.
TOL = 1e-12


def assert_close(actual, expected, atol=TOL, rtol=0.0, what=""):
    """``|actual - expected| <= atol + rtol |expected|`` elementwise; NaN anywhere fails."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    assert not np.isnan(actual).any(), f"{what}: NaN in result"
    assert not np.isnan(expected).any(), f"{what}: NaN in expected value"
    err = np.abs(actual - expected)
    bound = atol + rtol * np.abs(expected)
    assert np.all(err <= bound), f"{what}: max error {err.max():.3g} > {bound.max():.3g}"


#: Safety factor over the RR solver's own error estimate (``stage_error_estimate``, relative to the
#: stage's unit spread): the estimate bounds the rounding of the closed form to first order, so ten
#: times it is beyond what any correct computation of the same design reaches on any CPU, while a
#: different design differs by whole percents of the hand.
ESTIMATE_FACTOR = 10.0


def assert_same_candidates(a, b, length_scale: float, what: str = "") -> None:
    """``a`` and ``b`` (:class:`Candidates`) hold the same designs: ids, status and rank exactly;
    axes, angles, residuals and metrics within :data:`ESTIMATE_FACTOR` times the larger stage error
    estimate of each candidate (directions and angles as is, lengths times the length scale plus
    the largest distance of a line from the origin, which the moments carry)."""
    for k in ("ids", "status", "rank"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), f"{what}: {k}"
    est = np.maximum(np.maximum(a.stage_error_estimate, b.stage_error_estimate), np.finfo(float).eps)
    tol = ESTIMATE_FACTOR * np.where(np.isfinite(est), est, np.inf)
    reach = length_scale + float(np.nanmax(np.linalg.norm(a.axes[..., 3:], axis=-1), initial=0.0))
    for k, unit in (("axes", None), ("angles", 1.0), ("residual_position", reach), ("residual_orientation", 1.0)):
        x, y = getattr(a, k), getattr(b, k)
        assert x.shape == y.shape, f"{what}: {k} shape"
        assert np.array_equal(np.isnan(x), np.isnan(y)), f"{what}: {k} NaN pattern"
        scale = np.array([1.0, 1.0, 1.0, reach, reach, reach]) if unit is None else unit
        bound = tol.reshape((-1,) + (1,) * (x.ndim - 1)) * scale
        assert np.all(np.nan_to_num(np.abs(x - y)) <= bound), f"{what}: {k}"
    assert set(a.metrics) == set(b.metrics), what
    for m in a.metrics:
        x, y = a.metrics[m], b.metrics[m]
        assert np.array_equal(np.isnan(x), np.isnan(y)), f"{what}: metric {m} NaN pattern"
        assert np.all(np.nan_to_num(np.abs(x - y)) <= tol * np.maximum(np.nan_to_num(np.abs(y)), 1.0)), \
            f"{what}: metric {m}"


def run_cli(capsys, *argv, main=None):
    """Run ``binary-hands ARGV`` (or ``main(ARGV)``) in-process: ``(exit status, stdout, stderr)``.

    ``SystemExit`` (argparse's own usage errors and ``--help``) counts as the status it carries.
    """
    if main is None:
        from binary_hands.cli import main
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def make_run(root: Path, topology: str, seed: int = 0, *, ids=None, copies: int | None = None,
             candidate_count: int | None = None, axes=None, angles=None, topology_field=None,
             task_hash=None, residual_tips=None) -> Path:
    """A run directory ``root`` with ``task.json`` and ``candidates.npz`` as synth writes them.

    With ``copies``, every stored candidate is the ground-truth design (all exact). Otherwise
    the first (rank 0) is, and the others are random lines with zero angles: not solutions,
    but valid candidates for selection tests. ``ids`` default to ``0..N-1``; ``axes`` ``(N, J, 6)``
    and ``angles`` ``(N, M, J)`` replace the stored ones, and ``topology_field``, ``task_hash``
    and ``residual_tips`` (the fingertip count of the residual arrays) falsify the consistency
    fields (bad-input tests).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    tj, gt_axes, gt_angles = ground_truth_task(topology, seed=seed)
    task = task_from_dict(tj)
    write_json(root / "task.json", tj)
    (M, J) = gt_angles.shape
    if axes is not None:
        n = len(axes)
    elif copies is not None:
        n = copies
    else:
        n = 1 if ids is None else len(ids)
    if copies is not None:
        all_axes = np.repeat(gt_axes[None], n, 0)
        all_angles = np.repeat(gt_angles[None], n, 0)
    else:
        rng = np.random.default_rng(seed + 1000)
        all_axes = np.concatenate([gt_axes[None], random_lines(rng, (n - 1, J))])
        all_angles = np.concatenate([gt_angles[None], np.zeros((n - 1, M, J))])
    all_axes = all_axes if axes is None else np.asarray(axes)
    all_angles = all_angles if angles is None else np.asarray(angles)
    ids = np.arange(n) if ids is None else np.asarray(ids)
    b = task.fingertip_count if residual_tips is None else residual_tips
    m = all_angles.shape[1]
    save_candidates(root / "candidates.npz", Candidates(
        axes=all_axes, angles=all_angles, ids=ids, status=np.zeros(n, np.int32),
        residual_position=np.zeros((n, b, m)), residual_orientation=np.zeros((n, b, m)),
        rank=np.arange(n), metrics={},
        topology=task.topology.notation if topology_field is None else topology_field,
        task_hash=task.content_hash if task_hash is None else task_hash,
        candidate_count=candidate_count or int(ids.max()) + 1,
    ))
    return root


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    from binary_hands.cli import main

    out = tmp_path_factory.mktemp("runs") / "example-hand4"
    assert main(["run", "--example", "hand4", "-o", str(out), "--no-physics"]) == 0
    return out


@pytest.fixture(scope="module")
def client():
    """A local Dask cluster of two worker processes, one per test module (a test may kill a worker)."""
    import logging

    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    c = Client(cluster, set_as_default=False)
    yield c
    c.close()
    cluster.close()
