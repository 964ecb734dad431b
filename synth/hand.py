r"""Exact synthesis of wristed binary hands and partial binary hands pruned by pairs.

Sections 5-8 of the paper. A covered tree has a 2R wrist edge and one revolute joint on every
other edge, and every vertex below the wrist has either no or exactly two child edges
(binary hands ``s = 0, 1, 2, ...`` and hands pruned by pairs). Three positions per fingertip.

Reduction to RR problems (Eqs. 12-19)
-------------------------------------
Write ``E_j = exp(th_j/2 S_j)`` and ``P^f`` for fingertip ``f``'s relative displacement
``P^f_k (P^f_1)^-1``. For a vertex ``v`` with child edges ``a, b`` (joints ``j_a, j_b``), every
fingertip ``f`` under ``a`` satisfies ``P^f = A_v E_{j_a} T_{a,f}``, where ``A_v`` is the product
of the exponentials above ``v`` and ``T_{a,f}`` the product below ``a`` down to ``f``. Eliminating
the common ``A_v`` between a fingertip ``f`` under ``a`` and ``g`` under ``b``:

    E_{j_a}^-1 E_{j_b} = (P^f T_{a,f}^-1)^-1 (P^g T_{b,g}^-1),   positions 2, 3,

a spatial RR problem in the lines ``S_{j_a}, S_{j_b}`` (the first joint's angle enters with a
minus sign). Terminal pairs have ``T = 1`` (Eq. 17); higher stages use the chains below,
already dimensioned (Eq. 18); finally ``E_0 E_1 = P^f T_{1,f}^-1`` dimensions the wrist (Eq. 19).
The stages are solved bottom-up, each as one batch for :func:`synth.rr.solve_rr`.

Sub-solutions are shared: a vertex stores the table of all designs of the subtree below it
(``count(leaf) = 1``, ``count(v) = 2 count(a) count(b)``), and its RR batch has one problem per
pair of child designs, never one per candidate. The hand has ``2 count(end of wrist)``
candidates: ``2^(2^s)`` for ``s`` splitting stages.

The choice in Eq. (18)
----------------------
Any fingertip under ``a`` (and under ``b``) gives the same RR problem for exact data. We use the
fingertip whose chain ``T_{a,f}`` has the fewest joints (ties: the first in fingertip order):
every factor of ``T`` carries the rounding and the solver error of its own stage, so the
shortest chain is the best-conditioned right-hand side. ``chain="last"`` picks the last
fingertip instead; the tests show both give the same designs.

The synthesis frame
-------------------
Every stage is solved in the task's own frame: origin at the centroid of all fingertip
positions, unit the spread (largest distance of a position from that centroid). Directions and
angles are unchanged by it; a line's moment becomes ``(s0 - c x s) / unit``; pre-designed lines
are mapped in, and every stored line is mapped back. The thresholds of :mod:`synth.rr` are then
relative to the task's size, so translating or scaling a task changes no status, ranking or
relative residual (beyond the rounding ``eps |x|`` of the coordinates themselves, which also sets
the floor of the degeneracy tolerance).

Pre-designed joints (``fixed_axes``)
------------------------------------
A fixed pair (both joints of a split, or both wrist joints) keeps its lines; its angles come
from the inverse kinematics of the same relative displacement (:func:`synth.rr.rr_inverse_kinematics`,
least squares when the displacement is reachable only approximately), and that stage
contributes a factor 1 instead of 2 to the count. A single fixed joint of a pair would make the
RR problem over-determined and is refused; so is a pair that is one line twice (it would move as
one joint, only the sum of its angles determined).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hands_kernel.candidates import CandidateTables
from hands_kernel.errors import SynthesisError
from hands_kernel.numbers import ACCEPT_RELATIVE
from synth import dq, lines, tables
from synth.families import candidate_count, check_covered
from synth.kinematics import fingertip_errors
from synth.pairs import Assembled, PairBatch, Split
from synth.rr import EPS, Status, combine_status, rr_inverse_kinematics, solve_rr
from synth.stages import Stage, merge_counts
from synth.task import Task
from synth.topology import Topology

__all__ = ["HandSynthesis", "prepare", "task_frame",
           "MAX_MATERIALISED", "MAX_TABLE", "COINCIDENT_AXES_TOLERANCE"]

#: Largest number of candidates materialised at once without ``--top``/``--limit``
#: (``s = 4`` has 65,536; ``s = 5`` has 2^32 and must be streamed).
MAX_MATERIALISED = 1 << 17
#: Largest sub-design table below the first split when streaming (``s = 5``: 2^15 per side).
MAX_TABLE = 1 << 17
#: A pre-designed pair whose lines differ by less than this (angle in rad, distance relative to the
#: task's spread) is one line twice: the pair then moves as one joint and only the sum of its
#: angles is determined. The acceptance tolerance of a design: such a pair cannot be told from a
#: coincident one within it.
COINCIDENT_AXES_TOLERANCE = ACCEPT_RELATIVE


@dataclass
class _Table:
    """All designs of the subtree below a vertex (joints strictly below it)."""

    joints: np.ndarray  # (Js,) joint indices (the order of the columns below)
    axes: np.ndarray  # (n, Js, 6)
    angles: np.ndarray  # (n, 3, Js)
    status: np.ndarray  # (n,)
    estimate: np.ndarray  # (n,)
    T: np.ndarray  # (n, 3, 8) chain below the vertex to the chosen fingertip
    tip: int  # chosen fingertip (0-based)
    chain: int  # joints in T

    @property
    def count(self) -> int:
        return self.axes.shape[0]

    def rows(self, r):
        """Lines ``(m, Js, 6)`` and angles ``(m, 3, Js)`` of rows ``r`` (the columns: :attr:`joints`)."""
        return self.axes[r], self.angles[r]

    def own_lines(self, r):
        """Lines ``(m, 2, 6)`` of the table's own pair (its last two columns) in rows ``r``."""
        return self.axes[r, -2:]


def prepare(task: Task) -> Topology:
    """Check that ``task`` is one this synthesis solves; return its topology."""
    topo = task.topology
    try:
        check_covered(topo)
    except SynthesisError as exc:
        raise SynthesisError(f"{task.source}: {exc}") from None
    if task.position_count != 3:
        raise SynthesisError(
            f"{task.source}: the task has {task.position_count} position(s) per fingertip; exact synthesis "
            f"of binary hands takes exactly 3 (m = 3 for every binary hand, Section 5.1)"
        )
    fixed = set(task.fixed_axes)
    pairs = _joint_pairs(topo)
    for ja, jb in pairs:
        if (ja in fixed) != (jb in fixed):
            one, other = (ja, jb) if ja in fixed else (jb, ja)
            raise SynthesisError(
                f"{task.source}: fixed_axes holds joint {one} but not joint {other}: pre-designed joints must "
                f"come in the pairs the synthesis solves together (joints {ja}, {jb}); one fixed line makes "
                f"their RR problem over-determined"
            )
    origin, unit = task_frame(task)
    for ja, jb in pairs:
        if ja in fixed and jb in fixed:
            a, b = (_line_into(task.fixed_axes[j], origin, unit) for j in (ja, jb))
            dist, ang = lines.distance_angle(a, b)
            if dist <= COINCIDENT_AXES_TOLERANCE and ang <= COINCIDENT_AXES_TOLERANCE:
                raise SynthesisError(
                    f"{task.source}: fixed_axes[{ja}] and fixed_axes[{jb}] are the same line "
                    f"({_fmt_line(task.fixed_axes[ja])}; angle {float(ang):.3g} rad, distance "
                    f"{float(dist) * unit:.3g}): the pre-designed pair would move as one joint"
                )
    return topo


def _fmt_line(line) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in line) + "]"


def _joint_pairs(topo: Topology) -> list[tuple[int, int]]:
    """The joint pairs solved together: the wrist (0, 1), then the two child joints of each split."""
    pairs = [(0, 1)]
    for e in range(1, topo.edge_count + 1):
        kids = topo.children[e - 1]
        if kids:
            pairs.append((topo.edge_joint_indices(kids[0])[0], topo.edge_joint_indices(kids[1])[0]))
    return pairs


def task_frame(task: Task) -> tuple[np.ndarray, float]:
    """The synthesis frame of ``task``: ``(origin, unit)``, the centroid of all fingertip positions
    and their spread (largest distance from it; 1 if every position is the same point, where
    lengths play no part). The synthesis runs in coordinates ``(x - origin) / unit``."""
    t, _ = dq.to_position_quaternion(task.poses)
    t = t.reshape(-1, 3)
    origin = t.mean(axis=0)
    unit = float(np.max(np.linalg.norm(t - origin, axis=-1)))
    return origin, (unit if unit > 0 else 1.0)


def _poses_into(P, origin, unit):
    """Poses ``(..., 8)`` into the frame: ``p0' = (p0 - 1/2 c p) / unit`` (translation ``(t - c) / unit``)."""
    c = np.concatenate([[0.0], origin])
    out = np.array(P, dtype=np.float64, copy=True)
    out[..., 4:] = (out[..., 4:] - 0.5 * dq.qmul(np.broadcast_to(c, out.shape[:-1] + (4,)), out[..., :4])) / unit
    return out


def _line_into(line, origin, unit):
    """A line into the frame: same direction, moment about the new origin, in the new unit."""
    line = np.asarray(line, np.float64)
    out = line.copy()
    out[..., 3:] = (line[..., 3:] - np.cross(origin, line[..., :3])) / unit
    return out


def _line_out_of(line, origin, unit):
    out = np.array(line, dtype=np.float64, copy=True)
    out[..., 3:] = unit * line[..., 3:] + np.cross(origin, line[..., :3])
    return out


class HandSynthesis:
    """Bottom-up synthesis of a covered hand for one task.

    Build with ``HandSynthesis(task)``; :meth:`tables` solves every stage below the first split,
    :meth:`candidates` materialises candidates (all, or given ids/pair ranges) with their angles.
    """

    def __init__(self, task: Task, chain: str = "shortest"):
        self.task = task
        self.topology = prepare(task)
        if chain not in ("shortest", "last"):
            raise ValueError("chain must be 'shortest' or 'last'")
        self.chain = chain
        # Solve in the task's own frame (centroid origin, spread unit): every threshold of the
        # stages is then relative to the task's size, and translating or scaling a task changes
        # no verdict. Axes go back to the task's frame as they are stored (tables, candidates);
        # the chains T and the stage displacements stay in the synthesis frame.
        self.origin, self.unit = task_frame(task)
        P = _poses_into(task.poses, self.origin, self.unit)
        self.rel = dq.mul(P, dq.conj(P[:, :1, :]))  # (b, 3, 8)
        self.length_scale = 1.0  # in the synthesis frame
        # The coordinates carry a rounding error of eps |x|, i.e. eps (1 + |origin| / unit) relative
        # to the spread: an exact degeneracy (coincident positions, zero pitch, ...) can only be
        # recognised to that level. 1e3 covers the few products that make the stage displacements;
        # at the origin the bound stays below solve_rr's default 1e-12, which then applies.
        self.degenerate_tol = max(1e-12, 1e3 * EPS * (1.0 + float(np.linalg.norm(self.origin)) / self.unit))
        self.fixed = {k: _line_into(v, self.origin, self.unit) for k, v in task.fixed_axes.items()}
        self.stages: list[Stage] = []
        self.J = self.topology.joint_count
        count = candidate_count(self.topology, self.fixed)
        if count is None:  # prepare() refuses every topology without a count: a defect if reached
            raise SynthesisError(f"{task.source}: topology {self.topology.notation} has no candidate count")
        self.count: int = count
        self._child_tables: dict[int, _Table] = {}

    # -- stage tables ---------------------------------------------------------------------
    def _leaf_table(self, e: int) -> _Table:
        tip = self.topology.fingertips.index(e)
        T = np.broadcast_to(dq.IDENTITY, (1, 3, 8)).copy()
        return _Table(np.zeros(0, int), np.zeros((1, 0, 6)), np.zeros((1, 3, 0)),
                      np.zeros(1, np.int32), np.zeros(1), T, tip, 0)

    def _depth(self, e: int) -> int:
        return len(self.topology.edge_path(e))

    def table(self, e: int) -> _Table:
        """Designs of the subtree below edge ``e``'s end vertex (memoised)."""
        if e in self._child_tables:
            return self._child_tables[e]
        kids = self.topology.children[e - 1]
        if not kids:
            t = self._leaf_table(e)
        else:
            A, B = self.table(kids[0]), self.table(kids[1])
            ia, ib = np.divmod(np.arange(A.count * B.count), B.count)
            t = self._solve_split(e, A, B, ia, ib)
        self._child_tables[e] = t
        return t

    def _split_stage(self, e: int, A: _Table, B: _Table) -> Stage:
        a, b = self.topology.children[e - 1]
        ja, jb = self.topology.edge_joint_indices(a)[0], self.topology.edge_joint_indices(b)[0]
        for st in self.stages:
            if st.edge == e:
                return st
        st = Stage(self._depth(e), e, (ja, jb), (A.tip, B.tip), fixed=ja in self.fixed and jb in self.fixed)
        self.stages.append(st)
        return st

    def split(self, e: int, A, B, ia, ib) -> Split:
        """The RR stage at the end of edge ``e`` for child-design pairs ``(ia, ib)``: its own lines
        and angles, without copying the child designs' columns (:class:`Split`).

        ``A``, ``B``: the child tables (anything with ``T``, ``tip``, ``chain``, ``status`` and
        ``estimate`` per row).
        """
        st = self._split_stage(e, A, B)
        ia, ib = np.asarray(ia, np.int64), np.asarray(ib, np.int64)
        Pf = self.rel[A.tip]  # (3, 8)
        Pg = self.rel[B.tip]
        Xa = dq.mul(Pf, dq.conj(A.T[ia]))  # (n, 3, 8) = A_v E_ja
        Xb = dq.mul(Pg, dq.conj(B.T[ib]))
        D = dq.mul(dq.conj(Xa), Xb)  # E_ja^-1 E_jb
        axes2, phi, status, est = self._rr(st, D)
        n, s_v = axes2.shape[:2]
        own_ang = (phi * np.array([-1.0, 1.0])).reshape(n * s_v, 3, 2)  # th_ja = -phi_1
        rows_ia = np.repeat(ia, s_v)
        rows_ib = np.repeat(ib, s_v)
        own_axes = axes2.reshape(n * s_v, 2, 6)  # synthesis frame: the chain below is built in it
        status = combine_status(combine_status(A.status[rows_ia], B.status[rows_ib]), status.reshape(-1))
        est = np.maximum(np.maximum(A.estimate[rows_ia], B.estimate[rows_ib]), est.reshape(-1))
        if self._prefer_a(A.chain, B.chain):
            E = dq.exp_line(own_ang[:, :, 0], own_axes[:, None, 0, :])
            T = dq.mul(E, A.T[rows_ia])
            tip, chain = A.tip, A.chain + 1
        else:
            E = dq.exp_line(own_ang[:, :, 1], own_axes[:, None, 1, :])
            T = dq.mul(E, B.T[rows_ib])
            tip, chain = B.tip, B.chain + 1
        lines = self._task_frame(st, axes2).reshape(n * s_v, 2, 6)
        return Split(st.joints, lines, own_ang, status.astype(np.int32), est, T, tip, chain, rows_ia, rows_ib, s_v)

    def _solve_split(self, e: int, A: _Table, B: _Table, ia, ib) -> _Table:
        """The table of the designs of the RR stage at the end of edge ``e`` for pairs ``(ia, ib)``."""
        sp = self.split(e, A, B, ia, ib)
        n, s_v = sp.axes.shape[0] // sp.s, sp.s
        nA, nB = A.joints.size, B.joints.size
        Js = nA + nB + 2
        ia, ib = np.asarray(ia, np.int64), np.asarray(ib, np.int64)
        # Tables keep their joints in the order (A's, B's, own pair): filling by broadcast over
        # the s_v solutions avoids gathering and reordering n * s_v rows.
        axes = np.empty((n, s_v, Js, 6))
        axes[:, :, :nA] = A.axes[ia][:, None]
        axes[:, :, nA:nA + nB] = B.axes[ib][:, None]
        axes[:, :, nA + nB:] = sp.axes.reshape(n, s_v, 2, 6)
        angles = np.empty((n, s_v, 3, Js))
        angles[:, :, :, :nA] = A.angles[ia][:, None]
        angles[:, :, :, nA:nA + nB] = B.angles[ib][:, None]
        angles[:, :, :, nA + nB:] = sp.angles.reshape(n, s_v, 3, 2)
        joints = np.concatenate([A.joints, B.joints, list(sp.joints)])
        return _Table(joints, axes.reshape(n * s_v, Js, 6), angles.reshape(n * s_v, 3, Js), sp.status,
                      sp.estimate, sp.T, sp.tip, sp.chain)

    def _task_frame(self, st: Stage, axes2):
        """A stage's own lines ``(n, s, 2, 6)`` back in the task's frame (pre-designed ones exactly as given)."""
        if st.fixed:
            given = np.stack([self.task.fixed_axes[st.joints[0]], self.task.fixed_axes[st.joints[1]]])
            return np.broadcast_to(given, axes2.shape)
        return _line_out_of(axes2, self.origin, self.unit)

    def _prefer_a(self, chain_a: int, chain_b: int) -> bool:
        """Whether a split's chain continues into its first child (chains of these lengths below)."""
        return self.chain != "last" and chain_a <= chain_b

    def _rr(self, st: Stage, D):
        """RR (or IK for a fixed pair) on ``D (n, 3, 8)``: axes ``(n, s, 2, 6)``, angles ``(n, s, 3, 2)``."""
        n = D.shape[0]
        st.problems += n
        # numpy takes other paths for a batch of one problem, whose last bits can differ from the
        # same problem's in any larger batch: a problem solved with a twin is solved as it is
        # among others, whatever batch, block or worker it falls in.
        out = self._rr_batch(st, np.concatenate([D, D]) if n == 1 else D)
        axes, phi, status, est = (x[:n] for x in out)
        st.status_counts = merge_counts(st.status_counts, status[:, 0])
        return axes, phi, status, est

    def _rr_batch(self, st: Stage, D):
        n = D.shape[0]
        if st.fixed:
            axes = np.stack([self.fixed[st.joints[0]], self.fixed[st.joints[1]]])
            # The stage equation has E_ja^-1 on the left: for a split, solve with the first line
            # reversed in angle, i.e. IK of the chain (S_a, S_b) then negate the first angle back.
            phi = np.zeros((n, 1, 3, 2))
            pos_err = np.zeros(n)
            rot_err = np.zeros(n)
            for k in (1, 2):
                ang, pe, re = rr_inverse_kinematics(axes, D[:, k], length_scale=self.length_scale)
                phi[:, 0, k] = ang
                pos_err = np.maximum(pos_err, pe)
                rot_err = np.maximum(rot_err, re)
            # Reported in the task's unit; judged relative to its spread (the synthesis unit).
            st.ik_position_error = max(st.ik_position_error, float(pos_err.max(initial=0)) * self.unit)
            st.ik_orientation_error = max(st.ik_orientation_error, float(rot_err.max(initial=0)))
            # An exactly reachable motion is reached to ~1e-15, so anything beyond the acceptance
            # tolerance is a genuinely approximate one.
            tol = ACCEPT_RELATIVE
            status = np.where((pos_err > tol * self.length_scale) | (rot_err > tol), Status.IK_APPROXIMATE, 0)
            return (np.broadcast_to(axes, (n, 1, 2, 6)).copy(), phi, status[:, None].astype(np.int32),
                    np.zeros((n, 1)))
        sol = solve_rr(D[:, 1], D[:, 2], length_scale=1.0, degenerate_tol=self.degenerate_tol)
        status = np.broadcast_to(sol.status[:, None], (n, 2)).astype(np.int32)
        est = np.broadcast_to(sol.error_estimate[:, None], (n, 2))
        return sol.axes, sol.angles, status, est

    # -- the wrist and whole candidates ---------------------------------------------------
    def wrist_stage(self) -> Stage:
        for st in self.stages:
            if st.depth == 0:
                return st
        V = self.table(1) if not self.topology.children[0] else None
        tip = V.tip if V is not None else self._top_tip()
        st = Stage(0, 1, (0, 1), (tip, tip), fixed=0 in self.fixed and 1 in self.fixed)
        self.stages.append(st)
        return st

    def _top_tip(self) -> int:
        return self._tip_chain(1)[0]

    def _tip_chain(self, e: int) -> tuple[int, int]:
        """The chosen fingertip and chain length of the table below edge ``e``, from the topology
        alone (what :meth:`split` picks), so that no table is built to learn it."""
        kids = self.topology.children[e - 1]
        if not kids:
            return self.topology.fingertips.index(e), 0
        (ta, ca), (tb, cb) = self._tip_chain(kids[0]), self._tip_chain(kids[1])
        return (ta, ca + 1) if self._prefer_a(ca, cb) else (tb, cb + 1)

    def top_tables(self) -> tuple[_Table, _Table] | None:
        """Tables of the two subtrees below the first split (``None`` for the bare wrist)."""
        kids = self.topology.children[0]
        if not kids:
            return None
        n = max(tables.design_count(self.topology, self.fixed, k) for k in kids)
        if n > MAX_TABLE:  # counted before anything is solved: such a table would not fit in memory
            raise SynthesisError(
                f"topology {self.topology.notation}: {n} designs below one side of the first split "
                f"exceed the table limit {MAX_TABLE}"
            )
        return self.table(kids[0]), self.table(kids[1])

    def wrist(self, V):
        """The wrist stage for rows of ``V`` (the first split's :class:`Split`, or the table below
        the bare wrist): lines ``(m, s_w, 2, 6)`` in the task frame, angles ``(m, s_w, 3, 2)``,
        status and estimate ``(m, s_w)``."""
        st = self.wrist_stage()
        D = dq.mul(self.rel[V.tip], dq.conj(V.T))  # E_0 E_1
        axes2, phi, status, est = self._rr(st, D)
        return self._task_frame(st, axes2), phi, status, est

    def candidates_for_pairs(self, ia, ib) -> dict:
        """Whole candidates for first-split design pairs ``(ia, ib)`` (all wrist solutions).

        Returns a dict with ``ids (n,)``, ``axes (n, J, 6)``, ``angles (n, 3, J)``, ``status``,
        ``estimate``. For the bare wrist pass empty arrays: its two candidates come back.
        """
        return self.pair_batch(ia, ib).assemble()

    def pair_batch(self, ia, ib) -> PairBatch | Assembled:
        """The candidates of first-split design pairs ``(ia, ib)``, solved but not assembled
        (:class:`synth.pairs.PairBatch`); the bare wrist's two candidates, assembled."""
        tabs = self.top_tables()
        if tabs is not None:
            return PairBatch(self, tabs[0], tabs[1], ia, ib)
        axes2, phi, status, est = self.wrist(self.table(1))
        s_w = axes2.shape[1]
        return Assembled(dict(ids=np.arange(s_w, dtype=np.int64), axes=axes2.reshape(s_w, 2, 6),
                              angles=phi.reshape(s_w, 3, 2), status=status.reshape(-1).astype(np.int32),
                              estimate=est.reshape(-1)))

    def check_materialisable(self, limit: int = MAX_MATERIALISED) -> None:
        """Refuse a hand of more than ``limit`` candidates (default :data:`MAX_MATERIALISED`)."""
        if self.count > limit:
            raise SynthesisError(
                f"topology {self.topology.notation} has {self.count} candidates, more than the "
                f"{limit} that are materialised at once: use --top K (best K by the ranking "
                f"metric) or --limit K (the first K)"
            )

    def all_pairs(self, limit: int = MAX_MATERIALISED) -> PairBatch | Assembled:
        """Every candidate, solved (refuses beyond ``limit``, default :data:`MAX_MATERIALISED`);
        :meth:`all_candidates` assembles them."""
        self.check_materialisable(limit)
        tabs = self.top_tables()
        if tabs is None:
            return self.pair_batch(np.zeros(0, int), np.zeros(0, int))
        A, B = tabs
        ia, ib = np.divmod(np.arange(A.count * B.count), B.count)
        return self.pair_batch(ia, ib)

    def add_stages(self, stages) -> None:
        """Count in ``stages`` (a forked part's copy of some of these stages, solved for other rows)."""
        mine = {(st.edge, st.depth): st for st in self.stages}
        for st in stages:
            if (st.edge, st.depth) in mine:
                mine[st.edge, st.depth].add(st)
            else:
                self.stages.append(st)
                mine[st.edge, st.depth] = st

    def all_candidates(self, limit: int = MAX_MATERIALISED) -> dict:
        """Every candidate, assembled (refuses beyond ``limit``, default :data:`MAX_MATERIALISED`)."""
        return self.all_pairs(limit).assemble()

    def table_groups(self, ids) -> list[tuple[np.ndarray, np.ndarray]]:
        """The stage tables candidates ``ids`` take their joints from (:func:`synth.tables.table_groups`)."""
        return tables.table_groups(self.topology, self.fixed, ids)

    def candidate_tables(self, ids, columns) -> CandidateTables:
        """The compact form of candidates ``ids`` (:func:`synth.tables.candidate_tables`)."""
        return tables.candidate_tables(self.topology, self.fixed, ids, columns)

    def verify(self, axes, angles):
        """Forward kinematics against the task: ``(residual_position, residual_orientation)``, ``(n, b, 3)``.

        Every candidate is checked on every fingertip at every task position (Eq. 1).
        """
        return fingertip_errors(self.topology, axes, angles, self.task.poses, self.task.reference_poses)
