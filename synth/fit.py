"""Approximate synthesis for tasks with more than three positions, seeded by every exact design.

The exact method (:mod:`synth.hand`) dimensions a binary hand from exactly three positions per
fingertip. A task with ``M > 3`` positions is fitted instead:

Seeds
    The exact candidates of chosen position triples (``triples``: ``"spread"`` = first, middle
    and last; ``"all"``; ``"random:K"``). A triple's design is referenced at its first position;
    its angles at every other position come from the closed-form inverse kinematics of that
    design, stage by stage (every chain of a binary hand is an RR pair: :func:`_stage_ik`), all
    seeds of a triple in one batch. A triple not starting at position 1 is re-referenced to it:
    the axes move with the design's position-1 angles and every angle loses them (the product of
    exponentials is unchanged by this change of reference configuration).

Fit
    :func:`scipy.optimize.least_squares` (Levenberg-Marquardt, MINPACK) per seed over every free
    joint axis and every joint angle at positions 2..M. Every seed is fitted and reported, on a
    budget (:func:`_fit_one`, ``staged``): a seed already at round-off after its IK is accepted
    after one Gauss-Newton check, and the others run in chunks of :data:`_CHUNK` evaluations,
    continued while the residual falls or is small, up to :data:`_MAX_NFEV`. The baseline's random
    starts (:func:`fit_from_start`) get the plain least squares with the whole budget.
    Lines are parametrised about the seed's line so that every iterate is a unit Plücker line:
    ``s = normalize(s* + a u + b v)`` and the point ``c = c* + L (x u + y v)`` (``u, v``
    perpendicular to ``s*``, ``c*`` the seed line's point nearest the task centroid, ``L`` the
    task's length scale), ``s0 = c x s``: four parameters per line, minimal at the seed.
    Pre-designed axes (``fixed_axes``) are not parameters. Residual per fingertip and position:
    the position error divided by ``L`` and the orientation error as a rotation vector
    (``2 sign(w) vec(q_fk q_task*)``, radians).

Jacobian
    Complex step (exact to rounding, no step-size trade-off), vectorised: all columns that share
    no residual row are perturbed in one evaluation. The angle of joint ``j`` at position ``k``
    moves only position ``k``'s rows (the block-sparsity of the tree in time), so one
    evaluation gives joint ``j``'s angle columns at every position; each line parameter gets its
    own. ``4 J_free + J`` batched evaluations per Jacobian instead of ``4 J_free + (M-1) J``;
    fingertips not under a joint get exact zeros.

Results
    Duplicates (every joint the same line within :data:`MERGE_TOLERANCE`) are merged, the lower
    residual kept. Ranking: by RMS residual in bands of a factor :data:`RESIDUAL_BAND` (residuals
    below :data:`RESIDUAL_FLOOR` tie: they are exact designs), then by the chosen metric.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from hands_kernel.errors import InputError
from hands_kernel.numbers import wrap_angle
from synth import dq, lines
from synth.families import check_covered
from synth.hand import HandSynthesis
from synth.kinematics import fingertip_errors, moved_axes
from synth.rr import rr_inverse_kinematics
from synth.task import Task

__all__ = ["FitResult", "fit_task", "fit_from_start", "residual_key", "choose_triples",
           "MERGE_TOLERANCE", "RESIDUAL_FLOOR", "RESIDUAL_BAND", "DEFAULT_TRIPLES"]

DEFAULT_TRIPLES = "spread"
#: Two fitted designs whose every joint line agrees to this (distance relative to ``L``, angle in
#: rad) are one design. Fits of one exact design from different seeds agree to ~1e-12; designs
#: that differ do so by whole percent of ``L`` (a different RR branch), so 1e-6 separates them by
#: orders of magnitude either way.
MERGE_TOLERANCE = 1e-6
#: Relative RMS residuals below this tie in the ranking: an exactly reachable task is fitted to
#: ~1e-15..1e-13, and anything under 1e-10 is an exact design within the acceptance 1e-9.
RESIDUAL_FLOOR = 1e-10
#: Residual bands of the ranking (a factor 2: residuals that close are the same quality of fit,
#: and the metric decides).
RESIDUAL_BAND = 2.0
#: The complex step: the derivative is ``Im f(x + i h) / h`` with no subtractive cancellation,
#: so any ``h`` far below the parameters' size gives it to rounding.
_H = 1e-30
#: least_squares tolerances: stop only when a step changes nothing at float64 resolution, so
#: exact tasks end at rounding level (~1e-15).
_TOL = 1e-15
#: Residual evaluations per fit: a seed near a solution converges quadratically in under ten;
#: one that has not settled after 60 is in a poor local minimum, whose exact bottom adds nothing.
_MAX_NFEV = 60
#: Damped steps of each RR pair's IK after its closed form: an exact seed's closed form is exact
#: to rounding and needs one or two; a wrong seed's pair is not reachable, and its least-squares
#: optimum is only a start for the fit, which moves the angles anyway.
_IK_ITERATIONS = 8
#: A seed whose RMS residual (relative) is at most this after its IK is an exact design: exact
#: seeds come out of the closed-form IK at 1e-15..1e-13, three orders of magnitude below the
#: acceptance 1e-9, and wrong ones at 1e-2..1e-1; the Gauss-Newton check must also stay below it.
_ACCEPT_RMS = 1e-12
#: Evaluations per chunk of the staged least squares. A seed in the basin of an exact solution
#: converges quadratically once close (4..40 evaluations to round-off, measured on s = 1 and 2,
#: M = 5); one in a poor local minimum stalls within 10..15 and would spend the rest of
#: :data:`_MAX_NFEV` crawling along it.
_CHUNK = 5
#: A chunk that does not divide the RMS residual by this has stalled. Measured (30 s = 1, 6 s = 2
#: tasks): chunks of seeds that went on to converge fell by 1.5x..1e14x, stalled ones by under
#: 1.2x. The rule does stop a few slow seeds that would have converged (with chunks of 10 and a
#: factor 2, 9 seeds of 5 s = 2 tasks reached an exact design, with these 7): each reached a
#: duplicate of a design another seed holds exactly, so no distinct solution was lost.
_FALL = 1.5
#: Below this RMS residual (relative) a fit continues even when falling slowly: it is in reach of
#: the quadratic convergence of an exact design, or is the best fit of a measured (noisy) task,
#: whose polish is worth the budget.
_SMALL = 1e-3


@dataclass
class FitResult:
    """Fitted candidates (unranked, duplicates merged); arrays over the ``n`` kept fits."""

    axes: np.ndarray  # (n, J, 6)
    angles: np.ndarray  # (n, M, J)
    rms: np.ndarray  # (n,) RMS of the least-squares residual (relative)
    max_residual: np.ndarray  # (n,) max over fingertips and positions of max(pos / L, rot)
    seed_triple: np.ndarray  # (n, 3) 1-based task positions of the seed's triple
    seed_id: np.ndarray  # (n,) the seed's candidate id in its triple's exact synthesis
    seed_rms: np.ndarray  # (n,) RMS residual of the seed (after its IK) before the fit
    ids: np.ndarray  # (n,) index among all seeds (unique)
    residual_position: np.ndarray  # (n, b, M)
    residual_orientation: np.ndarray  # (n, b, M)
    seeds: int  # seeds fitted
    triples: list  # the triples used (1-based)
    iterations: np.ndarray  # (n,) residual evaluations of the fit
    merged: int  # fits dropped as duplicates


def choose_triples(M: int, spec: str, *, first_only: bool = False,
                   seed: int = 0) -> list[tuple[int, int, int]]:
    """Position triples (0-based, increasing) for ``spec`` ``spread | all | random:K``.

    ``first_only``: only triples holding position 1 (needed with pre-designed axes, which are
    given at position 1).
    """
    pool = [t for t in itertools.combinations(range(M), 3) if not first_only or t[0] == 0]
    if spec == "spread":
        return [(0, (M - 1) // 2 if (M - 1) // 2 not in (0, M - 1) else 1, M - 1)]
    if spec == "all":
        return pool
    if isinstance(spec, str) and spec.startswith("random:"):
        try:
            k = int(spec[len("random:"):])
        except ValueError:
            k = 0
        if k < 1:
            raise InputError(f"--triples {spec!r}: random:K needs a positive integer K")
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(pool), size=min(k, len(pool)), replace=False)
        return [pool[i] for i in sorted(pick)]
    raise InputError(f"--triples {spec!r}: expected spread, all or random:K")


# -- complex-capable dual quaternion algebra (the complex step needs analytic operations) ---------

def _qmul(a, b):
    # dq.qmul casts to float64; the component formula keeps the complex step's imaginary parts.
    return np.stack(dq.qmul_components(*np.moveaxis(a, -1, 0), *np.moveaxis(b, -1, 0)), axis=-1)


def _dmul(a, b):
    return np.concatenate([_qmul(a[..., :4], b[..., :4]),
                           _qmul(a[..., :4], b[..., 4:]) + _qmul(a[..., 4:], b[..., :4])], axis=-1)


def _qconj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


class _Problem:
    """The fit of one task: parameter layout, residual and Jacobian for a given seed."""

    def __init__(self, task: Task):
        self.task = task
        self.topo = task.topology
        self.J = self.topo.joint_count
        self.M = task.position_count
        self.b = task.fingertip_count
        self.L = task.length_scale
        t, _ = dq.to_position_quaternion(task.poses)
        self.centroid = t.reshape(-1, 3).mean(axis=0)
        self.free = np.array([j for j in range(self.J) if j not in task.fixed_axes], int)
        self.ref = task.reference_poses
        tgt = task.poses[:, 1:]  # (b, M-1, 8)
        self.t_target, _ = dq.to_position_quaternion(tgt)
        self.q_target_conj = _qconj(tgt[..., :4])
        self.parent = self.topo.joint_parent
        self.ends = [br[-1] for br in self.topo.branches]
        self.mask = self.topo.branch_mask  # (b, J)

    # parameters: [4 per free line] + [(M-1) x J angles]
    @property
    def n_line(self) -> int:
        return 4 * self.free.size

    def set_seed(self, axes):
        axes = np.asarray(axes, float)
        s = axes[self.free, :3]
        self.s_ref = s
        self.u, self.v = lines.perpendicular_basis(s)
        self.c_ref = lines.nearest_point(axes[self.free], self.centroid)
        self.base_axes = axes.copy()

    def axes_of(self, x):
        """Lines ``(..., J, 6)`` of parameter vectors ``x (..., n)`` (complex allowed)."""
        p = x[..., :self.n_line].reshape(x.shape[:-1] + (self.free.size, 4))
        d = self.s_ref + p[..., 0:1] * self.u + p[..., 1:2] * self.v
        s = d / np.sqrt(np.sum(d * d, axis=-1, keepdims=True))
        c = self.c_ref + self.L * (p[..., 2:3] * self.u + p[..., 3:4] * self.v)
        out = np.empty(x.shape[:-1] + (self.J, 6), dtype=x.dtype)
        out[...] = self.base_axes
        out[..., self.free, :3] = s
        out[..., self.free, 3:] = np.cross(c, s)
        return out

    def angles_of(self, x):
        return x[..., self.n_line:].reshape(x.shape[:-1] + (self.M - 1, self.J))

    def residual_batch(self, axes, ang):
        """Residuals ``(..., M-1, b, 6)`` for lines ``(..., J, 6)`` and angles ``(..., M-1, J)``."""
        half = 0.5 * ang
        cs, sn = np.cos(half), np.sin(half)
        ax = axes[..., None, :, :]  # broadcast over positions
        chain = [None] * self.J
        for j in range(self.J):
            c1, s1 = cs[..., j:j + 1], sn[..., j:j + 1]
            e = np.concatenate([c1, s1 * ax[..., j, :3], np.zeros_like(c1), s1 * ax[..., j, 3:]],
                               axis=-1)
            p = self.parent[j]
            chain[j] = e if p < 0 else _dmul(chain[p], e)
        res = []
        for i, end in enumerate(self.ends):
            g = _dmul(chain[end], self.ref[i])  # (..., M-1, 8)
            t = 2.0 * _qmul(g[..., 4:], _qconj(g[..., :4]))[..., 1:]
            dt = (t - self.t_target[i]) / self.L
            e = _qmul(g[..., :4], self.q_target_conj[i])
            sgn = np.where(e[..., 0].real < 0, -1.0, 1.0)[..., None]
            res.append(np.concatenate([dt, 2.0 * sgn * e[..., 1:]], axis=-1))
        return np.stack(res, axis=-2)

    def fun(self, x):
        return self.residual_batch(self.axes_of(x), self.angles_of(x)).reshape(-1)

    def jac(self, x):
        """Complex-step Jacobian, one batched evaluation per column group (module docstring)."""
        nl, J, M1 = self.n_line, self.J, self.M - 1
        G = nl + J
        X = np.broadcast_to(x.astype(complex), (G, x.size)).copy()
        X[np.arange(nl), np.arange(nl)] += 1j * _H
        ang_cols = nl + np.arange(M1)[:, None] * J + np.arange(J)[None, :]  # (M1, J)
        for j in range(J):
            X[nl + j, ang_cols[:, j]] += 1j * _H
        R = self.residual_batch(self.axes_of(X), self.angles_of(X)).imag / _H  # (G, M1, b, 6)
        out = np.zeros((M1 * self.b * 6, x.size))
        if nl:
            out[:, :nl] = R[:nl].reshape(nl, -1).T
        rows = np.arange(M1 * self.b * 6).reshape(M1, self.b * 6)
        for j in range(J):
            Rj = R[nl + j].reshape(M1, self.b * 6)
            out[rows, ang_cols[:, j][:, None]] = Rj
        return out


def _rereference(topo, axes, angles):
    """Axes and angles of a design re-referenced at the configuration ``angles[0]``."""
    a0 = angles[..., :1, :]
    return moved_axes(topo, axes, angles[..., 0, :]), angles - a0


def seed_designs(task: Task, chosen) -> tuple[np.ndarray, np.ndarray, list, list]:
    """The seeds of the fit: every exact design of each position triple in ``chosen`` (0-based),
    with its angles at every task position (closed-form IK, re-referenced to position 1).

    Returns ``(axes (n, J, 6), angles (n, M, J), triples (n lists of 3 1-based positions),
    ids (n,): the seed's id in its triple's exact synthesis)``.
    """
    M, J = task.position_count, task.topology.joint_count
    seeds_axes: list = []
    seeds_ang: list = []
    seed_triple: list = []
    seed_id: list[int] = []
    for t in chosen:
        sub = dataclasses.replace(task, poses=task.poses[:, list(t)],
                                  fixed_axes=task.fixed_axes if t[0] == 0 else {},
                                  source=f"{task.source} positions {t[0] + 1},{t[1] + 1},"
                                         f"{t[2] + 1}")
        hs = HandSynthesis(sub)
        c = hs.all_candidates()
        finite = np.isfinite(c["axes"]).all(axis=(1, 2)) & np.isfinite(c["angles"]).all(axis=(1, 2))
        ok = np.flatnonzero(finite)
        ang = np.full((ok.size, M, J), np.nan)
        ang[:, list(t)] = c["angles"][ok]
        # Every seed of the triple in one batched IK (they share the reference and the targets).
        axes_t, ang_t = _ik_seeds(task, c["axes"][ok], ang, t[0])
        seeds_axes.extend(axes_t)
        seeds_ang.extend(ang_t)
        seed_triple.extend([[k + 1 for k in t]] * ok.size)
        seed_id.extend(int(i) for i in c["ids"][ok])
    return (np.asarray(seeds_axes, float).reshape(-1, J, 6), np.asarray(seeds_ang, float).reshape(-1, M, J),
            seed_triple, seed_id)


def fit_task(task: Task, triples: str = DEFAULT_TRIPLES, *, random_seed: int = 0) -> FitResult:
    """Fit every seed of ``task`` (``M >= 4``) and merge duplicates; see the module docstring."""
    check_covered(task.topology)
    M = task.position_count
    chosen = choose_triples(M, triples, first_only=bool(task.fixed_axes), seed=random_seed)
    prob = _Problem(task)
    J, L = prob.J, prob.L
    seeds_axes, seeds_ang, seed_triple, seed_id = seed_designs(task, chosen)
    n = len(seeds_axes)
    out_axes = np.empty((n, J, 6))
    out_ang = np.empty((n, M, J))
    rms = np.empty(n)
    seed_rms = np.empty(n)
    nfev = np.zeros(n, int)
    for s in range(n):
        out_axes[s], out_ang[s], rms[s], seed_rms[s], nfev[s] = _fit_one(
            prob, seeds_axes[s], seeds_ang[s], staged=True)
    pe, re = fingertip_errors(task.topology, out_axes, out_ang, task.poses, task.reference_poses)
    mx = np.maximum(pe / L, re).reshape(n, -1).max(axis=1, initial=0.0)
    keep = _merge(out_axes, rms, L)
    seeds = n
    return FitResult(
        axes=out_axes[keep], angles=out_ang[keep], rms=rms[keep], max_residual=mx[keep],
        seed_triple=np.asarray(seed_triple, np.int64).reshape(-1, 3)[keep],
        seed_id=np.asarray(seed_id, np.int64)[keep], seed_rms=seed_rms[keep],
        ids=np.arange(n)[keep],
        residual_position=pe[keep], residual_orientation=re[keep], seeds=seeds,
        triples=[[k + 1 for k in t] for t in chosen], iterations=nfev[keep], merged=n - keep.size,
    )


def _fit_one(prob: _Problem, axes, ang, *, staged: bool = False):
    """The least squares from one start: ``(axes, angles, rms, start rms, evaluations)``.

    ``staged`` (the seeded fit; the baseline's random starts get the plain least squares): a start
    already at round-off is accepted after one Gauss-Newton check (:data:`_ACCEPT_RMS`), and the
    least squares runs in chunks of :data:`_CHUNK` evaluations, continued only while the residual
    is falling (:data:`_FALL`) or small (:data:`_SMALL`), up to the same :data:`_MAX_NFEV`.
    """
    prob.set_seed(axes)
    x = np.concatenate([np.zeros(prob.n_line), np.asarray(ang, float)[1:].reshape(-1)])
    r = prob.fun(x)
    rms0 = _rms(r)
    nfev = 1
    done = False
    if staged and rms0 <= _ACCEPT_RMS:
        # One Gauss-Newton step from the start: at an exact design it moves nothing beyond
        # rounding and the residual stays at round-off, which confirms the start is a solution.
        dx = np.linalg.lstsq(prob.jac(x), -r, rcond=None)[0]
        r1 = prob.fun(x + dx)
        nfev += 1
        if _rms(r1) <= _ACCEPT_RMS:
            if _rms(r1) < rms0:
                x, r = x + dx, r1
            done = True
    if not staged:
        sol = least_squares(prob.fun, x, jac=prob.jac, method="lm", x_scale="jac",
                            ftol=_TOL, xtol=_TOL, gtol=_TOL, max_nfev=_MAX_NFEV)
        x, r, nfev = sol.x, sol.fun, int(sol.nfev)
    while not done and nfev < _MAX_NFEV:
        before = _rms(r)
        sol = least_squares(prob.fun, x, jac=prob.jac, method="lm", x_scale="jac",
                            ftol=_TOL, xtol=_TOL, gtol=_TOL, max_nfev=min(_CHUNK, _MAX_NFEV - nfev))
        nfev += int(sol.nfev)
        if _rms(sol.fun) <= before:
            x, r = sol.x, sol.fun
        after = _rms(r)
        # status 0: the chunk's budget ran out; anything else is convergence by the tolerances.
        done = sol.status != 0 or not (after <= _SMALL or after * _FALL <= before)
    out_ang = np.zeros_like(np.asarray(ang, float))
    out_ang[1:] = wrap_angle(prob.angles_of(x))
    return prob.axes_of(x), out_ang, _rms(r), rms0, nfev


def _rms(r) -> float:
    return float(np.sqrt(np.mean(np.square(r))))


def fit_from_start(task: Task, axes, angles):
    """The same least squares from a given start (``axes (J, 6)``, ``angles (M, J)``, row 0 zero):
    ``(axes, angles, rms)``. The numerical baseline's (random starts) entry point."""
    a, g, rms, _, _ = _fit_one(_Problem(task), axes, angles)
    return a, g, rms


def _ik_seeds(task: Task, axes, ang, ref: int):
    """Angles of seed designs ``axes (n, J, 6)`` at every position, re-referenced to position 1.

    ``ang (n, M, J)``: the triple's angles, NaN at the other positions.
    """
    missing = np.flatnonzero(np.isnan(ang[0, :, 0])) if ang.shape[0] else np.zeros(0, int)
    if missing.size:
        # Relative to the seeds' own reference (their triple's first position).
        P = task.poses
        rel = dq.mul(P[:, missing], dq.conj(P[:, ref:ref + 1]))  # (b, K, 8)
        ang = ang.copy()
        ang[:, missing] = _stage_ik(task.topology, np.asarray(axes, float), rel, task.length_scale)
    if ref != 0:
        axes, ang = _rereference(task.topology, axes, ang)
    return np.asarray(axes, float), ang


def _stage_ik(topo, axes, rel, L):
    """Closed-form IK of binary hands ``axes (n, J, 6)``, stage by stage: angles ``(n, K, J)``
    reaching ``rel (b, K, 8)``.

    A seed is an exact design whose chains are RR pairs (the stages of :mod:`synth.hand`): below a
    split with children ``a, b`` the two sides' displacements ``V_a = V E_a``, ``V_b = V E_b`` give
    ``V_a^-1 V_b = E_a^-1 E_b``, the RR chain ``(S_a, S_b)`` at angles ``(-theta_a, theta_b)``; then
    ``V = V_a E_a^-1`` goes up; the wrist is the RR chain ``(S_0, S_1)`` reaching edge 1's ``V``.
    :func:`synth.rr.rr_inverse_kinematics` solves each pair in closed form, polished by a few
    damped steps: an exact seed is reached at every position to round-off, and a wrong one gets
    each pair's approximate least-squares angles, a start the fit then improves jointly with the
    lines (so its pair polish is capped at :data:`_IK_ITERATIONS`).
    """
    n, K = axes.shape[0], rel.shape[1]
    out = np.zeros((n, K, topo.joint_count))

    def pair(ja, jb, D):
        return rr_inverse_kinematics(axes[:, None, [ja, jb]], D, length_scale=L,
                                     max_iterations=_IK_ITERATIONS)[0]

    def up(e):
        kids = topo.children[e - 1]
        if not kids:
            return np.broadcast_to(rel[topo.fingertips.index(e)], (n, K, 8))
        a, b = kids
        Va, Vb = up(a), up(b)
        ja, jb = topo.edge_joint_indices(a)[0], topo.edge_joint_indices(b)[0]
        th = pair(ja, jb, dq.mul(dq.conj(Va), Vb))
        out[..., ja], out[..., jb] = -th[..., 0], th[..., 1]
        # E_a^-1 = exp(-theta_a / 2 S_a) = exp(th_0 / 2 S_a).
        return dq.mul(Va, dq.exp_line(th[..., 0], axes[:, None, ja]))

    th = pair(0, 1, up(1))
    out[..., 0], out[..., 1] = th[..., 0], th[..., 1]
    return out


def _merge(axes, rms, L) -> np.ndarray:
    """Rows kept after merging duplicate designs (lowest residual first), in seed order."""
    order = np.argsort(rms, kind="stable")
    kept: list[int] = []
    for r in order:
        if kept:
            d, a = lines.same_line_error(axes[kept], axes[r][None])
            same = np.all((d / L <= MERGE_TOLERANCE) & (a <= MERGE_TOLERANCE), axis=1)
            if same.any():
                continue
        kept.append(int(r))
    return np.sort(np.asarray(kept, int))


def residual_key(rms) -> np.ndarray:
    """Ranking key of fit residuals: bands of :data:`RESIDUAL_BAND`, all below the floor tied."""
    r = np.maximum(np.asarray(rms, float), RESIDUAL_FLOOR)
    return np.floor(np.log(r / RESIDUAL_FLOOR) / np.log(RESIDUAL_BAND))
