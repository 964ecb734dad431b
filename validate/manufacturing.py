"""Manufacturing tolerances: how far the fingertips miss when a design is built imperfectly.

Perturbation model
------------------
Each joint axis of a candidate is perturbed independently, per Monte Carlo sample:

- its direction is tilted by a rotation vector ``a1 u + a2 v`` (``u, v`` perpendicular to the
  axis, :func:`synth.lines.perpendicular_basis`; ``a1, a2 ~ N(0, axis_angle^2)``) about the
  point of the axis nearest the centroid of the task's fingertip positions (a point fixed by
  the hand's own geometry, so translating the task changes nothing);
- the line is then shifted perpendicular to itself by ``o1 u + o2 v``, ``o1, o2 ~ N(0, axis_offset^2)``
  (task units);
- every joint angle at every task position (position 1 included) gets an independent error
  ``N(0, joint_angle^2)`` (radians).

What stays fixed
----------------
The base frame (the world frame of the model: the wrist's parent) and each fingertip frame's
placement relative to the body of its branch's last joint. The hand is described, as
everywhere in this project, by its joint axes at the reference configuration (task position
1, every joint angle 0) in the product of exponentials (``CONVENTIONS.md``); each body is
attached to its parent as built, so a misplaced axis moves everything distal to it about the
misplaced line, and the fingertip sites ride on the bodies unchanged. Holding these fixed is
what makes the errors those of the axes alone: the zero angles are the calibration of the
built hand at the reference configuration, so with exact joint angles the fingertips reach
position 1 exactly and the axis errors show at the other positions, amplified by the joint
motion. Joint-angle errors act at every position, position 1 included.

Replay
------
All samples of a candidate are written into one compiled batch model of the hand in place
(:meth:`validate.replayer.Replayer.fingertip_errors`, the path that validates whole runs): only
``jnt_pos``/``jnt_axis`` and ``qpos`` change between samples; the fingertip sites are compiled
once at the task's position-1 poses, which is exactly the fixed placement above. Errors are
measured by MuJoCo against the task poses (position in task units, orientation in radians).

First-order prediction
----------------------
The fingertip error at each position is, to first order, linear in the standardised
perturbations (``4 J`` axis parameters and ``M J`` joint-angle errors): ``e = K z``,
``z ~ N(0, I)``, with ``K`` the Jacobian of the fingertip poses (translation and fixed-frame
rotation vector) computed by central differences through synth's forward kinematics
(:func:`synth.kinematics.fingertip_poses`, independent of MuJoCo). The position error is
then the norm of a Gaussian with covariance ``K_t K_t^T``; its p50/p95 are read from the
eigenvalues with :data:`PREDICTION_DRAWS` fixed standard-normal draws. Step: ``FD_STEP`` rad
(``FD_STEP * L`` for offsets); the fingertip poses are smooth (trigonometric) in the
parameters, so the central-difference error is ``O(h^2)`` relative and the round-off
``1e-16 / h``: ``h = 1e-6`` leaves both near 1e-10.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from hands_kernel.checks import number
from hands_kernel.errors import InputError
from hands_kernel.limits import check, check_memory
from hands_kernel.outputs import Outputs
from synth import dq, lines
from synth.kinematics import fingertip_poses
from synth.task import Task

if TYPE_CHECKING:  # for annotations only
    from validate.replayer import Replayer

__all__ = ["Sigmas", "parse_sigmas", "parse_budget", "sample_designs", "sample_bytes", "first_order",
           "gaussian_norm_quantiles", "ToleranceResult",
           "analyze", "tolerance_run", "PREDICTION_DRAWS", "FD_STEP"]

#: Central-difference step of the first-order prediction (module docstring).
FD_STEP = 1e-6
#: Standard-normal draws for the quantiles of a Gaussian vector's norm: the p95 of 20,000
#: draws has a relative standard error near 1 %, well inside the 10 % comparison (and keeps the
#: prediction of an 8-fingertip hand near 0.1 s per candidate).
PREDICTION_DRAWS = 20_000
QUANTILES = (50.0, 95.0)


@dataclass(frozen=True)
class Sigmas:
    """Standard deviations: ``axis_angle`` (rad), ``axis_offset`` (task units), ``joint_angle`` (rad)."""

    axis_angle: float
    axis_offset: float
    joint_angle: float

    def scaled(self, k: float) -> Sigmas:
        return Sigmas(self.axis_angle * k, self.axis_offset * k, self.joint_angle * k)

    def to_dict(self) -> dict:
        return {"axis_angle": self.axis_angle, "axis_offset": self.axis_offset, "joint_angle": self.joint_angle}


def parse_sigmas(axis_angle: str | float, axis_offset: str | float,
                 joint_angle: str | float) -> Sigmas:
    # Standard deviations: 0 turns an error source off.
    return Sigmas(number("--axis-angle", axis_angle, allow_zero=True),
                  number("--axis-offset", axis_offset, allow_zero=True),
                  number("--joint-angle", joint_angle, allow_zero=True))


def parse_budget(value: str | float | None, flag: str) -> float | None:
    """A ``--budget-pos`` / ``--budget-rot`` value: ``None`` (no budget) or a positive finite number."""
    return None if value is None else number(flag, value)


def sample_bytes(joints: int, positions: int, fingertips: int) -> int:
    """Estimated peak bytes per Monte Carlo sample of :func:`analyze`: the standard normals, the
    displaced lines and their temporaries, the perturbed angles, and the errors with the copy the
    percentiles sort (tracemalloc measured 2300-2600 bytes for the 8-joint paper hand, this gives 2656)."""
    J, M, b = joints, positions, fingertips
    return 8 * (28 * J + 3 * M * J + 3 * b * M)


def _centroid(task: Task) -> np.ndarray:
    t, _ = dq.to_position_quaternion(task.poses)
    return t.reshape(-1, 3).mean(axis=0)


def _standard_normals(seed: int, cid: int, samples: int, J: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    """``(samples, J, 4)`` axis and ``(samples, M, J)`` angle draws of candidate ``cid``: one stream
    per candidate, so a candidate's samples do not depend on which others are selected."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(cid)]))
    return rng.normal(size=(samples, J, 4)), rng.normal(size=(samples, M, J))


def _apply(task: Task, axes, angles, sig: Sigmas, z_axis, z_angle):
    pivot = _centroid(task)
    ax = lines.displace_lines(axes[None], sig.axis_angle * z_axis[..., :2], sig.axis_offset * z_axis[..., 2:], pivot)
    return ax, angles[None] + sig.joint_angle * z_angle


def sample_designs(task: Task, axes: npt.ArrayLike, angles: npt.ArrayLike, sig: Sigmas,
                   samples: int, seed: int, cid: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Perturbed designs ``(samples, J, 6)`` and angles ``(samples, M, J)`` of one candidate."""
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    za, zq = _standard_normals(seed, cid, samples, axes.shape[0], angles.shape[0])
    return _apply(task, axes, angles, sig, za, zq)


def _pose_delta(a, b) -> np.ndarray:
    """Translation and fixed-frame rotation vector taking pose ``b`` to pose ``a``, ``(..., 6)``."""
    ta, qa = dq.to_position_quaternion(a)
    tb, qb = dq.to_position_quaternion(b)
    return np.concatenate([ta - tb, dq.rotvec_from_quat(dq.qmul(qa, dq.qconj(qb)))], axis=-1)


def _fk(task: Task, axes, angles) -> np.ndarray:
    """Fingertip poses ``(..., M, b, 8)`` of designs ``(..., J, 6)`` at angles ``(..., M, J)``."""
    return fingertip_poses(task.topology, axes[..., None, :, :], angles, task.reference_poses)


def first_order(task: Task, axes: npt.ArrayLike, angles: npt.ArrayLike, sig: Sigmas) -> dict:
    """First-order p50/p95 of one candidate: ``{"position": (b, M, 2), "orientation": (b, M, 2)}``."""
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    J, M = axes.shape[0], angles.shape[0]
    L = task.length_scale
    Q = 4 * J + M * J
    steps = np.concatenate([np.tile([FD_STEP, FD_STEP, FD_STEP * L, FD_STEP * L], J), np.full(M * J, FD_STEP)])
    sig_of = np.concatenate([np.tile([sig.axis_angle] * 2 + [sig.axis_offset] * 2, J),
                             np.full(M * J, sig.joint_angle)])
    eye = np.eye(Q) * steps
    pivot = _centroid(task)
    out = []
    for sign in (1.0, -1.0):
        d = sign * eye
        za, zq = d[:, :4 * J].reshape(Q, J, 4), d[:, 4 * J:].reshape(Q, M, J)
        ax = lines.displace_lines(axes[None], za[..., :2], za[..., 2:], pivot)
        out.append(_fk(task, ax, angles[None] + zq))  # (Q, M, b, 8)
    K = _pose_delta(out[0], out[1]) / (2.0 * steps[:, None, None, None])  # per unit parameter
    K = K * sig_of[:, None, None, None]  # per standard normal
    K = np.moveaxis(K, 0, -1)  # (M, b, 6, Q)
    res = {}
    for name, sl in (("position", slice(0, 3)), ("orientation", slice(3, 6))):
        C = K[..., sl, :] @ np.swapaxes(K[..., sl, :], -1, -2)
        lam = np.clip(np.linalg.eigvalsh(C), 0.0, None)  # (M, b, 3)
        res[name] = gaussian_norm_quantiles(lam).swapaxes(0, 1)  # (b, M, 2)
    return res


def gaussian_norm_quantiles(variances: npt.ArrayLike) -> np.ndarray:
    """p50 and p95 ``(..., 2)`` of ``|x|`` for a Gaussian vector ``x`` with independent components of
    the given ``variances (..., 3)`` (a covariance's eigenvalues), from :data:`PREDICTION_DRAWS`
    fixed standard-normal draws (the same for every call, so the prediction is deterministic)."""
    lam = np.asarray(variances, float)
    z = np.random.default_rng(0).normal(size=(PREDICTION_DRAWS, 3)) ** 2
    norm = np.sqrt(np.einsum("...i,di->...d", lam, z))
    return np.moveaxis(np.percentile(norm, QUANTILES, axis=-1), 0, -1)


@dataclass
class ToleranceResult:
    """Per selected candidate (rows of ``ids``): Monte Carlo ``(n, b, M, 3)`` p50/p95/max and the
    first-order ``(n, b, M, 2)`` p50/p95 of the position and orientation errors; ``report`` is
    what ``tolerance.json`` holds."""

    ids: np.ndarray
    mc_position: np.ndarray
    mc_orientation: np.ndarray
    predicted_position: np.ndarray
    predicted_orientation: np.ndarray
    report: dict = field(default_factory=dict)
    #: wall-clock seconds of the analysis (not in the report: the same inputs give the same file).
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return bool(self.report.get("passed", True))


def _stats(err) -> np.ndarray:
    """``(samples, b, M)`` -> ``(b, M, 3)``: p50, p95, max."""
    q = np.percentile(err, QUANTILES, axis=0)
    return np.stack([q[0], q[1], err.max(axis=0)], axis=-1)


def analyze(task: Task, axes: np.ndarray, angles: np.ndarray, ids: np.ndarray, sig: Sigmas,
            samples: int, seed: int, *, replayer: Replayer | None = None,
            predict: bool = True) -> ToleranceResult:
    """Monte Carlo tolerance analysis of candidates ``axes (n, J, 6)``, ``angles (n, M, J)``."""
    from validate.replayer import Replayer

    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise InputError(f"--samples {samples!r}: must be a positive integer")
    axes, angles = np.asarray(axes, float), np.asarray(angles, float)
    n = axes.shape[0]
    if n == 0:
        raise InputError("no candidates selected for the tolerance analysis")
    b, M = task.fingertip_count, task.position_count
    rep = replayer or Replayer(task, axes[0])
    mc_p, mc_r = np.empty((n, b, M, 3)), np.empty((n, b, M, 3))
    pr_p, pr_r = np.full((n, b, M, 2), np.nan), np.full((n, b, M, 2), np.nan)
    for r in range(n):
        ax, an = sample_designs(task, axes[r], angles[r], sig, samples, seed, int(ids[r]))
        pos, rot = rep.fingertip_errors(ax, an, progress=False)  # (samples, b, M)
        mc_p[r], mc_r[r] = _stats(pos), _stats(rot)
        if predict:
            fo = first_order(task, axes[r], angles[r], sig)
            pr_p[r], pr_r[r] = fo["position"], fo["orientation"]
    return ToleranceResult(np.asarray(ids, np.int64), mc_p, mc_r, pr_p, pr_r)


def _report(task: Task, res: ToleranceResult, sig: Sigmas, samples: int, seed: int, budget_pos, budget_rot,
            cands, rows) -> dict:
    L = task.length_scale
    entries: list[dict[str, Any]] = []
    any_fail = False
    for n, cid in enumerate(res.ids.tolist()):
        p95p = float(res.mc_position[n, ..., 1].max())
        p95r = float(res.mc_orientation[n, ..., 1].max())
        ok = (budget_pos is None or p95p <= budget_pos) and (budget_rot is None or p95r <= budget_rot)
        any_fail |= not ok
        e: dict[str, Any] = {"id": int(cid), "rank": int(cands.rank[rows[n]]),
             "p95_position": p95p, "p95_position_relative": p95p / L, "p95_orientation": p95r,
             "predicted_p95_position": float(np.nanmax(res.predicted_position[n, ..., 1])),
             "predicted_p95_orientation": float(np.nanmax(res.predicted_orientation[n, ..., 1])),
             "max_position": float(res.mc_position[n, ..., 2].max()),
             "max_orientation": float(res.mc_orientation[n, ..., 2].max()),
             "within_budget": bool(ok)}
        fingertips: list[dict[str, Any]] = []
        e["fingertips"] = fingertips
        for i in range(task.fingertip_count):
            fingertips.append({
                "fingertip": i + 1, "name": task.names[i],
                "positions": [{
                    "position": k + 1,
                    "position_error": dict(zip(("p50", "p95", "max"), map(float, res.mc_position[n, i, k]))),
                    "position_error_predicted": dict(zip(("p50", "p95"), map(float, res.predicted_position[n, i, k]))),
                    "orientation_error": dict(zip(("p50", "p95", "max"), map(float, res.mc_orientation[n, i, k]))),
                    "orientation_error_predicted": dict(zip(("p50", "p95"),
                                                            map(float, res.predicted_orientation[n, i, k]))),
                } for k in range(task.position_count)],
            })
        entries.append(e)
    order = sorted(range(len(entries)), key=lambda n: float(entries[n]["p95_position_relative"]))
    return {
        "passed": not any_fail,
        "task": {"topology": task.topology.notation, "hash": task.content_hash, "length_scale": L,
                 "fingertips": task.fingertip_count, "positions": task.position_count},
        "sigmas": sig.to_dict(), "samples": int(samples), "seed": int(seed),
        "budget": {"position": budget_pos, "orientation": budget_rot,
                   "rule": "a candidate is within budget when its largest p95 over fingertips and positions "
                           "is at most the budget"},
        "model": "axes tilted about their point nearest the task centroid and shifted perpendicular to "
                 "themselves; joint-angle errors at every position; base frame and fingertip frames relative "
                 "to their last joint fixed (validate/manufacturing.py)",
        "units": "position errors in task units, orientation errors in radians",
        "ranking_tolerance_p95": [entries[n]["id"] for n in order],
        "candidates": entries,
    }


def tolerance_run(run_dir: str | Path, *, ids: Iterable[int] | None = None, top: int | None = None,
                  axis_angle: str | float = 0.0, axis_offset: str | float = 0.0,
                  joint_angle: str | float = 0.0, samples: int = 1000, seed: int = 0,
                  budget_pos: str | float | None = None, budget_rot: str | float | None = None,
                  predict: bool = True) -> ToleranceResult:
    """Analyse a run directory's candidates and write ``RUN/tolerance.json``."""
    from hands_kernel.rundir import TOLERANCE, RunDir
    from synth.task import load_task

    sig = parse_sigmas(axis_angle, axis_offset, joint_angle)
    bp, br = parse_budget(budget_pos, "--budget-pos"), parse_budget(budget_rot, "--budget-rot")
    samples, seed = int(check("--samples", samples)), int(check("--seed", seed))
    run = RunDir.open(run_dir).load(load_task)
    task, cands = run.task, run.candidates
    check_memory(f"--samples {samples}", samples * sample_bytes(task.topology.joint_count, task.position_count,
                                                                task.fingertip_count))
    rows = run.select(ids, top, default_top=1).rows
    # What replay checks, first: the analysis perturbs designs that reach their task.
    from validate.replay import verify_designs

    verify_designs(run, rows, "tolerance")
    t0 = time.perf_counter()
    res = analyze(task, cands.axes[rows], cands.angles[rows], cands.ids[rows], sig, samples, seed, predict=predict)
    res.report = _report(task, res, sig, samples, seed, bp, br, cands, rows)
    res.seconds = time.perf_counter() - t0
    res.report["run"] = str(run.dir)
    with Outputs(run.dir.path, shown=run_dir) as out:
        out.write_json(out / TOLERANCE, res.report)
    return res
