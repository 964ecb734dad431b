"""The paper's Section 9 design example: its printed data, and a consistent version of it.

The example is a ``2-(1-(1,1),1-(1,1))`` hand (the text's ``1-(...)`` is a misprint: Table 3
lists eight axes and a 2-dof wrist) whose terminal joints S4..S7 are pre-designed (Table 3) and
whose first split and wrist are synthesised from the fingertip task of Table 2.

The tables are printed with two or three significant digits, so they are treated as real user
data: :func:`paper_task` is the task exactly as printed (each pose projected onto the nearest
rigid displacement by the task loader, which records how far off it was), and
:func:`consistent_task` is the same design problem made exact: the Table 3 axes (normalised to
unit Plücker lines), the Table 2 position-1 fingertip poses (projected), and for positions 2
and 3 the joint angles that bring the Table 3 hand closest to the Table 2 poses (least
squares), with the task poses then computed by forward kinematics. :func:`section9_report`
solves both and says what it finds.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np

from synth import dq, lines
from synth.kinematics import fingertip_poses
from synth.task import task_dict, task_from_dict
from synth.topology import parse

__all__ = ["paper_data", "paper_task", "consistent_task", "fit_orientations", "section9_report"]


@lru_cache(maxsize=1)
def paper_data() -> dict:
    return json.loads(resources.files("synth").joinpath("data/paper_section9.json").read_text())


def table3_axes() -> np.ndarray:
    """Table 3 lines ``(8, 6)``, normalised (unit direction, ``s . s0 = 0``)."""
    d = paper_data()["table3_axes"]
    return lines.normalize(np.array([d[str(k)] for k in range(8)], float))


def printed_poses() -> np.ndarray:
    """Table 2 as printed, ``(4, 3, 8)``."""
    return np.array(paper_data()["table2_poses"], float)


def projected_poses() -> np.ndarray:
    """Table 2 projected onto the nearest rigid displacements (:func:`synth.dq.project`)."""
    return dq.project(printed_poses())


def invalid_poses(poses: np.ndarray | None = None) -> list[dict]:
    """Poses of Table 2 whose Study condition ``|p . p0|`` exceeds the task-file tolerance.

    The tolerance is :data:`synth.task.POSE_TOLERANCE` times the task's length scale (about 34
    here): two-digit rounding explains ``|p . p0|`` up to ~0.1, not beyond.
    """
    from synth.task import POSE_TOLERANCE

    poses = printed_poses() if poses is None else poses
    scale = float(np.max(np.linalg.norm(dq.to_position_quaternion(poses)[0], axis=-1)))
    out = []
    for f in range(poses.shape[0]):
        for k in range(poses.shape[1]):
            p = poses[f, k]
            study = float(p[:4] @ p[4:])
            if abs(study) > POSE_TOLERANCE * scale:
                out.append({"fingertip": f + 1, "pose": k + 1, "study": study})
    return out


def table1_check() -> dict:
    """Table 2's relative motions between paired fingertips against Table 1, and Table 3 against Table 1.

    Returns the largest rotation and translation differences of ``P_f^-1 P_g`` (Table 2,
    projected) from Table 1, and how well the pre-designed S4..S7 reach Table 1's motion (the
    stage displacement ``P^f_1 R_k R_1^-1 (P^f_1)^-1`` built from Table 1 rows ``R_k``).
    """
    from synth.rr import rr_inverse_kinematics

    d = paper_data()["table1_relative"]
    P = projected_poses()
    ax = table3_axes()
    L = float(np.max(np.linalg.norm(dq.to_position_quaternion(P)[0], axis=-1)))
    rot = pos = ik_pos = ik_rot = 0.0
    for key, (f, g, ja, jb) in (("1-2", (0, 1, 4, 5)), ("3-4", (2, 3, 6, 7))):
        R = dq.project(np.array(d[key], float))
        for k in range(3):
            pe, re = dq.pose_error(dq.mul(dq.conj(P[f, k]), P[g, k]), R[k])
            pos, rot = max(pos, float(pe)), max(rot, float(re))
            if k:
                D = dq.mul(dq.mul(P[f, 0], dq.mul(R[k], dq.conj(R[0]))), dq.conj(P[f, 0]))
                _, pe, re = rr_inverse_kinematics(ax[[ja, jb]], D, length_scale=L)
                ik_pos, ik_rot = max(ik_pos, float(pe)), max(ik_rot, float(re))
    return {"table2_vs_table1_rotation": rot, "table2_vs_table1_translation": pos,
            "table3_reaches_table1_position": ik_pos, "table3_reaches_table1_orientation": ik_rot}


def paper_task(projected: bool = False) -> dict:
    """The Section 9 task: Table 2 poses (as printed, or projected onto rigid displacements), S4..S7 fixed."""
    d = paper_data()
    poses = projected_poses() if projected else printed_poses()
    out = task_dict(d["topology"], poses, names=["finger1", "finger2", "finger3", "finger4"],
                    fixed_axes={k: np.array(d["table3_axes"][str(k)], float) for k in d["pre_designed"]})
    out["description"] = ("Section 9 design example, Tables 2 and 3 " +
                          ("projected onto rigid displacements" if projected else "as printed"))
    return out


#: Gauss-Newton iterations of :func:`fit_orientations` after the trust region: it reaches its fixed
#: point in two or three (a linear rate set by the residual left at the optimum, the tables'
#: rounding); the budget is only a guard.
_ITERATIONS = 50


def _orientation_residual(topo, axes, theta, ref_q, target_q):
    """Rotation-vector residuals ``(b * 3,)`` of the fingertips at angles ``theta (J,)`` against the
    target rotations ``target_q (b, 4)``, and their Jacobian ``(b * 3, J)``, analytically.

    Fingertip ``i``'s rotation is ``q_i = e_j1 ... e_jn q_ref``, ``e_j = (cos th_j/2, sin th_j/2 s_j)``
    (Eq. 1, rotation part). Its derivative in ``th_j`` is ``1/2 s'_j q_i`` with ``s'_j`` the
    direction of joint ``j`` carried by the joints before it, ``A s_j A*`` (``A = e_j1 ... e_j(j-1)``),
    so the residual ``2 vec(sgn t* q_i)`` has the column ``sgn vec(t* s'_j q_i)``.
    """
    half = 0.5 * theta
    e = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axes[:, :3]], axis=-1)  # (J, 4)
    res, jac = [], []
    for i, branch in enumerate(topo.branches):
        prefix = np.array([1.0, 0.0, 0.0, 0.0])
        carried = {}
        for j in branch:
            carried[j] = dq.qmul(dq.qmul(prefix, np.concatenate([[0.0], axes[j, :3]])), dq.qconj(prefix))
            prefix = dq.qmul(prefix, e[j])
        q = dq.qmul(prefix, ref_q[i])
        tq = dq.qconj(target_q[i])
        rel = dq.qmul(tq, q)
        sgn = -1.0 if rel[0] < 0 else 1.0
        res.append(2.0 * sgn * rel[1:])
        col = np.zeros((3, len(theta)))
        for j in branch:
            col[:, j] = sgn * dq.qmul(tq, dq.qmul(carried[j], q))[1:]
        jac.append(col)
    return np.concatenate(res), np.concatenate(jac, axis=0)


def fit_orientations(topo, axes, ref_poses, target_poses) -> np.ndarray:
    """The joint angles ``(J,)`` that bring the fingertip rotations closest (least squares of the
    rotation vectors) to those of ``target_poses (b, 8)``, the fingertips at ``ref_poses (b, 8)``
    at zero angles.

    scipy's trust-region least squares with the analytic Jacobian of :func:`_orientation_residual`
    from zero, then Gauss-Newton to its fixed point, iterated while the gradient falls, then
    checked for stationarity
    (the gradient ``J^T r`` is rounding of ``|J| |r|``). The answer is then the least-squares
    optimum to the rounding of its conditioning, the same on every machine to ~1e-15 (a
    finite-difference Jacobian leaves it undetermined at ~1e-9). :class:`RuntimeError` if it is not
    stationary (a defect, never an input error: the data are fixed).
    """
    from scipy.optimize import least_squares

    ref_q, target_q = ref_poses[:, :4], target_poses[:, :4]

    def fun(th):
        return _orientation_residual(topo, axes, th, ref_q, target_q)[0]

    def jac(th):
        return _orientation_residual(topo, axes, th, ref_q, target_q)[1]

    # Phase 1, scipy's trust region from zero angles: it chooses the optimum (the problem has
    # several of equal cost; this is the one the example has always used, angles within a turn).
    th = least_squares(fun, np.zeros(topo.joint_count), jac=jac, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    r, Jm = _orientation_residual(topo, axes, th, ref_q, target_q)
    # Phase 2, Gauss-Newton judged by the gradient: near the optimum the cost changes by ~|J d|^2,
    # below the rounding of the cost itself once the step is ~1e-9 (the limit of a cost-driven
    # stop), while the gradient J^T r still resolves it; stop when it no longer falls.
    grad = float(np.linalg.norm(Jm.T @ r))
    for _ in range(_ITERATIONS):
        step = np.linalg.lstsq(Jm, -r, rcond=None)[0]
        r1, J1 = _orientation_residual(topo, axes, th + step, ref_q, target_q)
        g1 = float(np.linalg.norm(J1.T @ r1))
        if not g1 < grad:
            break
        th, r, Jm, grad = th + step, r1, J1, g1
    scale = float(np.linalg.norm(Jm)) * float(np.linalg.norm(r))
    if grad > 1e-12 * max(scale, np.finfo(float).tiny):
        raise RuntimeError(f"fit_orientations did not reach a stationary point (|J^T r| = {grad:.3g}, "
                           f"|J| |r| = {scale:.3g})")
    return th


def consistent_task() -> tuple[dict, np.ndarray, np.ndarray]:
    """An exact version of the Section 9 task: ``(task_json, axes (8, 6), angles (3, 8))``.

    The Table 3 axes, the projected Table 2 position-1 poses, and at positions 2 and 3 the angles
    of :func:`fit_orientations` (orientations only: Table 2's rotations agree with Table 1, its
    translations at positions 2 and 3 do not, see :func:`table1_check`); every pose is then the
    forward kinematics of those angles, so the task is exactly reachable by construction.
    """
    d = paper_data()
    topo = parse(d["topology"])
    axes = table3_axes()
    printed = projected_poses()  # (4, 3, 8)
    ref = printed[:, 0]
    angles = np.zeros((3, topo.joint_count))
    for k in (1, 2):
        angles[k] = fit_orientations(topo, axes, ref, printed[:, k])
    poses = np.swapaxes(fingertip_poses(topo, axes[None], angles, ref[None]), 0, 1)  # (4, 3, 8)
    out = task_dict(topo, poses, names=["finger1", "finger2", "finger3", "finger4"],
                    fixed_axes={k: axes[k] for k in d["pre_designed"]})
    out["description"] = ("Section 9 design example made exact: Table 3 axes, Table 2 position-1 poses, "
                          "joint angles fitted to Table 2 positions 2 and 3, poses by forward kinematics")
    return out, axes, angles


def _nearest(cands_axes, target_axes, joints, L):
    d, a = lines.same_line_error(cands_axes[:, joints], target_axes[None, joints])
    err = np.max(np.maximum(d / L, a), axis=1)
    i = int(np.argmin(err))
    return i, float(err[i]), float(np.max(d[i])), float(np.max(a[i]))


def section9_report() -> dict:
    """Solve the Section 9 task as printed (projected) and made consistent; return the findings."""
    from hands_kernel.errors import InputError
    from synth.solve import solve_task

    out: dict = {}
    raw = printed_poses()
    norms = np.linalg.norm(raw[..., :4], axis=-1)
    ax_raw = np.array([paper_data()["table3_axes"][str(k)] for k in range(8)], float)
    out["printed_poses"] = {
        "quaternion_norm_range": [float(norms.min()), float(norms.max())],
        "invalid": invalid_poses(raw),
    }
    out["printed_axes"] = {
        "direction_norm_range": [float(np.linalg.norm(ax_raw[:, :3], axis=1).min()),
                                 float(np.linalg.norm(ax_raw[:, :3], axis=1).max())],
        "max_plucker_condition": float(np.max(np.abs(np.sum(ax_raw[:, :3] * ax_raw[:, 3:], axis=1)))),
    }
    try:
        task_from_dict(paper_task(), "<paper Section 9, as printed>")
        out["printed_load_error"] = None
    except InputError as exc:
        out["printed_load_error"] = str(exc)
    out["table1"] = table1_check()
    projected = task_from_dict(paper_task(projected=True), "<paper Section 9, projected>")
    scale = projected.length_scale
    r = solve_task(projected)
    c = r.candidates
    i, e, dmax, amax = _nearest(c.axes, table3_axes(), [0, 1, 2, 3], scale)
    out["projected_solve"] = {
        "candidates": int(c.count),
        "status_counts": r.summary["status_counts"],
        "pre_designed": [s for s in r.summary["stages"] if s["pre_designed"]],
        "best_max_position_error": float(c.max_position_error.min()),
        "best_max_orientation_error": float(c.max_orientation_error.min()),
        "nearest_to_table3": {"id": int(c.ids[i]), "line_distance": dmax, "line_angle": amax},
    }
    ctask_json, axes, angles = consistent_task()
    ctask = task_from_dict(ctask_json, "<paper Section 9, consistent>")
    diff_p, diff_r = dq.pose_error(ctask.poses, projected.poses)
    rc = solve_task(ctask)
    cc = rc.candidates
    i, e, dmax, amax = _nearest(cc.axes, axes, list(range(8)), ctask.length_scale)
    out["consistent_solve"] = {
        "candidates": int(cc.count),
        "status_counts": rc.summary["status_counts"],
        "max_position_error": float(cc.max_position_error.max()),
        "max_orientation_error": float(cc.max_orientation_error.max()),
        "fitted_angles": angles[1:].tolist(),
        "difference_from_table2": {"position": float(diff_p.max()), "orientation": float(diff_r.max())},
        "table3_candidate": {"id": int(cc.ids[i]), "line_distance": dmax, "line_angle": amax},
    }
    return out
