"""RR inverse kinematics of pre-designed pairs (synth.rr.rr_inverse_kinematics).

Oracle: forward kinematics by the product of exponentials (``dq.exp_line``, not the solver's own
``rr_forward``) of random ground-truth angles; the IK must reach that motion to rounding level for
every configuration of the pair, degenerate or nearly so.
"""

import numpy as np
import pytest

from synth import dq, lines
from synth.rr import rr_inverse_kinematics

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

N = 2000


def _fk(S, th):
    return dq.mul(dq.exp_line(th[:, 0], S[:, 0]), dq.exp_line(th[:, 1], S[:, 1]))


def _rotate(v, axis, angle):
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, -1, keepdims=True) * (1 - c)


def _pairs(kind: str, rng, n=N):
    c1 = rng.uniform(-10, 10, (n, 3))
    d1 = rng.normal(size=(n, 3))
    d1 /= np.linalg.norm(d1, axis=-1, keepdims=True)
    c2 = rng.uniform(-10, 10, (n, 3))
    d2 = rng.normal(size=(n, 3))
    base, _, eps = kind.partition(":")
    eps = float(eps) if eps else 0.0
    if base == "parallel":
        d2 = d1.copy()
    elif base == "antiparallel":
        d2 = -d1
    elif base == "nearly_parallel":
        d2 = _rotate(d1, np.cross(d1, rng.normal(size=(n, 3))), np.full(n, eps))
    elif base in ("intersecting", "nearly_intersecting"):
        normal = np.cross(d1, d2)
        normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
        c2 = c1 + 10.0 * eps * normal  # the common normal has length 10 eps (relative: eps)
    return np.stack([lines.from_point_direction(c1, d1), lines.from_point_direction(c2, d2)], 1)


def _scale(S, D):
    t, _ = dq.to_position_quaternion(D)
    feet = np.linalg.norm(lines.point_on_line(S), axis=-1).max(axis=-1)
    return np.maximum(feet, np.linalg.norm(t, axis=-1))


KINDS = ["general", "parallel", "antiparallel", "intersecting", "nearly_parallel:1e-6", "nearly_parallel:1e-9",
         "nearly_intersecting:1e-6", "nearly_intersecting:1e-9"]


@pytest.mark.parametrize("kind", KINDS)
def test_exact_motions_reached_to_machine_precision(kind):
    rng = np.random.default_rng(abs(hash(kind)) % 2**32)
    S = _pairs(kind, rng)
    th = rng.uniform(-3 * np.pi, 3 * np.pi, (N, 2))
    D = _fk(S, th)
    ang, pe, re = rr_inverse_kinematics(S, D)
    assert ang.shape == (N, 2) and np.all(np.abs(ang) <= np.pi)
    pos, rot = dq.pose_error(_fk(S, ang), D)
    L = _scale(S, D)
    # Rounding level: a few ulps of the coordinates (|x| <= L); 1e-12 leaves three digits.
    assert np.max(pos / L) <= 1e-12, kind
    assert np.max(rot) <= 1e-12, kind
    # The reported errors are the true ones.
    np.testing.assert_allclose(pe / L, pos / L, atol=1e-15)
    if kind in ("general", "intersecting", "nearly_intersecting:1e-6"):
        # Non-parallel axes: the orientation fixes both angles (modulo 2 pi).
        diff = (ang - th + np.pi) % (2 * np.pi) - np.pi
        assert np.max(np.abs(diff)) <= 1e-9


def test_length_scale_one_does_not_change_the_answer():
    # The hostile case: parallel axes far from the unit, judged with length_scale 1.
    rng = np.random.default_rng(11)
    S = _pairs("parallel", rng, 500)
    S[..., 3:] *= 40.0  # lines ~400 away from the origin
    th = rng.uniform(-3 * np.pi, 3 * np.pi, (500, 2))
    D = _fk(S, th)
    ang, pe, re = rr_inverse_kinematics(S, D, length_scale=1.0)
    assert np.max(pe / _scale(S, D)) <= 1e-12 and np.max(re) <= 1e-12


def test_unreachable_motion_reports_its_least_squares_residual():
    # A planar pair cannot move along its axes: an added slide delta along s is the exact
    # least-squares residual (rotation and in-plane motion stay reachable).
    rng = np.random.default_rng(5)
    S = _pairs("parallel", rng, 200)
    th = rng.uniform(-3 * np.pi, 3 * np.pi, (200, 2))
    delta = rng.uniform(0.01, 1.0, 200)
    slide = dq.from_position_quaternion(delta[:, None] * S[:, 0, :3], np.tile([1.0, 0, 0, 0], (200, 1)))
    D = dq.mul(slide, _fk(S, th))
    ang, pe, re = rr_inverse_kinematics(S, D)
    np.testing.assert_allclose(pe, delta, rtol=1e-10)
    # The optimum has no rotation error; the central-difference Jacobian (good to ~1e-10) moves
    # the stationary point of a nonzero-residual fit by about that much times the residual.
    assert np.max(re) <= 1e-9


def test_coincident_pair_does_not_raise_and_reaches_the_sum():
    rng = np.random.default_rng(8)
    S = _pairs("parallel", rng, 100)
    S[:, 1] = S[:, 0]  # the same line twice
    th = rng.uniform(-3 * np.pi, 3 * np.pi, (100, 2))
    D = _fk(S, th)
    ang, pe, re = rr_inverse_kinematics(S, D)
    assert np.all(np.isfinite(ang))
    assert np.max(pe / _scale(S, D)) <= 1e-12 and np.max(re) <= 1e-12


def test_paper_section9_with_other_angles_solves_without_ik_approximate():
    from synth import paper
    from synth.kinematics import fingertip_poses
    from synth.solve import solve_task
    from synth.task import task_dict, task_from_dict
    from synth.topology import parse

    d = paper.paper_data()
    topo = parse(d["topology"])
    axes = paper.table3_axes()
    ref = paper.projected_poses()[:, 0]
    # Seeds 17 and 34 ended at IK_APPROXIMATE with the former eight undamped Gauss-Newton steps.
    for seed in (7, 17, 34):
        th = np.zeros((3, 8))
        th[1:] = np.random.default_rng(seed).uniform(-3, 3, (2, 8))
        poses = np.swapaxes(fingertip_poses(topo, axes[None], th, ref[None]), 0, 1)
        task = task_from_dict(task_dict(topo, poses, fixed_axes={k: axes[k] for k in d["pre_designed"]}))
        r = solve_task(task)
        assert r.summary["status_counts"] == {"OK": 4}, seed
        for st in r.summary["stages"]:
            if st["pre_designed"]:
                assert st["status_counts"] == {"OK": 1}
        # The ground truth is among the candidates.
        dist, ang = lines.same_line_error(r.candidates.axes, axes[None])
        spread = np.linalg.norm(dq.to_position_quaternion(poses)[0].reshape(-1, 3)
                                - dq.to_position_quaternion(poses)[0].reshape(-1, 3).mean(0), axis=-1).max()
        assert np.min(np.max(np.maximum(dist / spread, ang), axis=-1)) <= 1e-9
