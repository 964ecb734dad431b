"""Whole candidates of first-split design pairs, solved in one batch and assembled on demand.

A candidate is a first-split design pair ``(ia, ib)`` (rows of the two tables below the first
split), one of the first split's solutions and one of the wrist's. :class:`PairBatch` solves the
first split and the wrist for a batch of pairs (their own lines only: two RR stages, a few
hundred bytes a candidate) and materialises the ``(n, J, 6)`` lines and ``(n, 3, J)`` angles of
the candidates asked for (:meth:`PairBatch.assemble`): the streaming top-K ranks every
candidate of a batch but assembles and verifies only the few that can enter the best ``K``.

The side tables are anything with the rows' chains (``T``, ``tip``, ``chain``, ``status``,
``estimate``), ``joints``, ``rows(r) -> (axes, angles)`` and, for the candidate ids, ``index``
(the rows' numbers in the full enumeration of that side; ``None``: the row number itself) and
``total`` (that enumeration's size). Candidate ids follow the enumeration order of the whole
hand: ``id = ((ia * n_b + ib) * s_v + sol_v) * s_w + sol_w`` with the rows' full numbers; a hand
of more than ``2^63`` candidates (``s = 6``) numbers them in ``uint64``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synth.links import link_geometry
from synth.rr import combine_status

__all__ = ["Assembled", "PairBatch", "Split", "id_dtype"]


@dataclass
class Split:
    """One RR stage solved for child-design pairs: ``m = n s`` rows, pair-major (``s`` solutions
    per pair). The rows' own lines and angles only; the child designs stay in their tables
    (``ia``, ``ib``: the child rows of every row)."""

    joints: tuple[int, int]
    axes: np.ndarray  # (m, 2, 6) own lines, task frame
    angles: np.ndarray  # (m, 3, 2)
    status: np.ndarray  # (m,) the first failure of the children or of this stage, else the first flag
    estimate: np.ndarray  # (m,)
    T: np.ndarray  # (m, 3, 8) chain below the vertex to the chosen fingertip (synthesis frame)
    tip: int
    chain: int
    ia: np.ndarray  # (m,)
    ib: np.ndarray  # (m,)
    s: int

    @property
    def count(self) -> int:
        return self.axes.shape[0]


def id_dtype(count: int):
    """The dtype of candidate ids of a hand with ``count`` candidates."""
    return np.int64 if count <= np.iinfo(np.int64).max + 1 else np.uint64


def _full(tab, rows: np.ndarray, dt) -> np.ndarray:
    index = getattr(tab, "index", None)
    return (rows if index is None else index[rows]).astype(dt)


def side_total(tab) -> int:
    total = getattr(tab, "total", None)
    return tab.count if total is None else int(total)


class PairBatch:
    """The candidates of pairs ``(ia, ib)`` of side tables ``A``, ``B`` of ``hs`` (see the module
    docstring). Row ``k`` of the batch is candidate ``(pair k // (s_v s_w), ...)`` in id order."""

    def __init__(self, hs, A, B, ia, ib, solved: tuple | None = None):
        self.hs, self.A, self.B = hs, A, B
        if solved is None:
            V = hs.split(1, A, B, np.asarray(ia, np.int64), np.asarray(ib, np.int64))
            solved = (V, *hs.wrist(V))
        self.V, self.wrist_axes, self.wrist_angles, ws, we = solved  # wrist (m, s_w, 2, 6), (m, s_w, 3, 2)
        self._solved = solved
        V = self.V
        self.s_w = s_w = self.wrist_axes.shape[1]
        rr = np.repeat(np.arange(V.count), s_w)
        self.status = combine_status(V.status[rr], ws.reshape(-1)).astype(np.int32)
        self.estimate = np.maximum(V.estimate[rr], we.reshape(-1))
        dt = id_dtype(hs.count)
        pair = _full(A, V.ia, dt) * dt(side_total(B)) + _full(B, V.ib, dt)  # per V row
        v_idx = pair * dt(V.s) + np.tile(np.arange(V.s, dtype=dt), V.count // V.s)
        self.ids = np.repeat(v_idx, s_w) * dt(s_w) + np.tile(np.arange(s_w, dtype=dt), V.count)
        J = hs.J
        self._inv = np.argsort(np.concatenate([A.joints, B.joints, list(V.joints)]), kind="stable")
        if not np.array_equal(np.concatenate([A.joints, B.joints, list(V.joints)])[self._inv], np.arange(2, J)):
            raise AssertionError("the tables below the wrist must hold joints 2..J-1 once each")

    @property
    def count(self) -> int:
        return self.ids.shape[0]

    @property
    def solved(self) -> tuple:
        """The first split and the wrist as solved (:class:`Split` and the wrist's arrays): what
        :meth:`joined` puts together (no tables, no synthesis: a forked part hands it back)."""
        return self._solved

    @classmethod
    def joined(cls, hs, A, B, pieces) -> PairBatch:
        """The batch of consecutive batches' pairs, from their :attr:`solved` ``pieces``."""
        if len(pieces) == 1:
            return cls(hs, A, B, None, None, pieces[0])
        splits = [p[0] for p in pieces]
        V0 = splits[0]
        cat = {f: np.concatenate([getattr(v, f) for v in splits])
               for f in ("axes", "angles", "status", "estimate", "T", "ia", "ib")}
        V = Split(V0.joints, tip=V0.tip, chain=V0.chain, s=V0.s, **cat)
        return cls(hs, A, B, None, None, (V, *(np.concatenate([p[k] for p in pieces]) for k in range(1, 5))))

    def _below_wrist(self, r: np.ndarray):
        """Lines and angles of joints 2..J-1 (joint order) of first-split rows ``r``."""
        V = self.V
        axA, anA = self.A.rows(V.ia[r])
        axB, anB = self.B.rows(V.ib[r])
        ax = np.concatenate([axA, axB, V.axes[r]], axis=1)
        an = np.concatenate([anA, anB, V.angles[r]], axis=2)
        return np.take(ax, self._inv, axis=1), np.take(an, self._inv, axis=2)

    def assemble(self, k=None) -> dict:
        """Candidates ``k`` (rows of the batch; ``None``: all) as the dict of
        :meth:`synth.hand.HandSynthesis.candidates_for_pairs`."""
        J, s_w = self.hs.J, self.s_w
        if k is None:
            m = self.V.count
            below_ax, below_an = self._below_wrist(np.arange(m))
            axes = np.empty((m, s_w, J, 6))
            angles = np.empty((m, s_w, 3, J))
            # Broadcast over the wrist's solutions: one gather per first-split row, not per candidate.
            axes[:, :, 2:] = below_ax[:, None]
            angles[:, :, :, 2:] = below_an[:, None]
            axes[:, :, :2] = self.wrist_axes
            angles[:, :, :, :2] = self.wrist_angles
            axes, angles = axes.reshape(m * s_w, J, 6), angles.reshape(m * s_w, 3, J)
            return dict(ids=self.ids, axes=axes, angles=angles, status=self.status, estimate=self.estimate)
        k = np.asarray(k, np.int64)
        r, w = np.divmod(k, s_w)
        below_ax, below_an = self._below_wrist(r)
        axes = np.empty((k.size, J, 6))
        angles = np.empty((k.size, 3, J))
        axes[:, 2:], angles[:, :, 2:] = below_ax, below_an
        axes[:, :2] = self.wrist_axes[r, w]
        angles[:, :, :2] = self.wrist_angles[r, w]
        return dict(ids=self.ids[k], axes=axes, angles=angles, status=self.status[k], estimate=self.estimate[k])

    def links(self, k, axes):
        """The link geometry of candidates ``k`` whose assembled lines are ``axes`` ``(n, J, 6)``
        (:func:`synth.links.link_geometry`): the links inside either side below the first split
        computed once per side row of the batch rows, the few others per candidate."""
        r = np.asarray(k, np.int64) // self.s_w
        sides = []
        for tab, rows in ((self.A, self.V.ia[r]), (self.B, self.V.ib[r])):
            distinct, row = np.unique(rows, return_inverse=True)
            sides.append((tab.joints, tab.rows(distinct)[0], row.reshape(-1)))
        return link_geometry(self.hs.topology, axes, sides)

    def columns(self, k, joints) -> tuple[np.ndarray, np.ndarray]:
        """Lines ``(n, len(joints), 6)`` and angles ``(n, 3, len(joints))`` of ``joints`` of
        candidates ``k``: the wrist's and the first split's from their own arrays (the stage
        tables of every candidate of an ``s = 4`` hand without assembling them), any other
        columns from the assembled candidates."""
        k, joints = np.asarray(k, np.int64), np.asarray(joints, np.int64)
        r, w = np.divmod(k, self.s_w)
        if np.array_equal(joints, [0, 1]):
            return self.wrist_axes[r, w], self.wrist_angles[r, w]
        own = list(self.V.joints)
        if sorted(joints.tolist()) == sorted(own):
            at = [own.index(int(j)) for j in joints]
            return np.ascontiguousarray(self.V.axes[r][:, at]), np.ascontiguousarray(self.V.angles[r][:, :, at])
        c = self.assemble(k)
        # C order, as the files hold them (numpy lays out an index on a later axis transposed).
        return np.ascontiguousarray(c["axes"][:, joints]), np.ascontiguousarray(c["angles"][:, :, joints])


class Assembled:
    """Candidates already assembled (the dict of :meth:`PairBatch.assemble`) behind the reading
    side of :class:`PairBatch`: ``ids``, ``status``, ``estimate``, ``count``, ``assemble(k)``
    and ``columns(k, joints)``."""

    def __init__(self, c: dict):
        self.c = c
        self.ids, self.status, self.estimate = c["ids"], c["status"], c["estimate"]

    @property
    def count(self) -> int:
        return self.ids.shape[0]

    def assemble(self, k=None) -> dict:
        if k is None:
            return dict(self.c)
        return {name: v[k] for name, v in self.c.items()}

    def links(self, k, axes) -> None:
        """``None``: assembled candidates share no side rows; the metrics compute their links."""
        return None

    def columns(self, k, joints) -> tuple[np.ndarray, np.ndarray]:
        k, joints = np.asarray(k, np.int64), np.asarray(joints, np.int64)
        # Only the group's columns of rows k (the wrist's group has a row per candidate:
        # gathering whole rows first would copy every candidate's lines).
        axes, angles = self.c["axes"], self.c["angles"]
        return (axes[np.ix_(k, joints)],
                angles[k[:, None, None], np.arange(angles.shape[1])[None, :, None], joints[None, None, :]])
