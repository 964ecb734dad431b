"""Solvability of tree topologies for exact synthesis (Section 3.2, Eq. 2).

For a subgraph with ``J`` joints (one degree of freedom and 4 structural parameters each),
``b`` end-effectors (6 degrees of freedom each) and ``C`` additionally imposed constraints,
Eq. (2) gives the number of task positions for exact synthesis::

    m_i = (4 J - C) / (6 b - J) + 1

A tree is solvable when ``m`` of the whole tree is a positive rational and ``m <= m_i`` for
every subgraph whose ``m_i`` is a positive rational. The subgraphs are

* root subgraphs: the union of the root-to-fingertip paths of a non-empty fingertip set
  ``F``, with ``b = |F|`` (the whole tree is the one with every fingertip, so the minimum
  ``m_i`` is never above ``m``, and solvable means ``min m_i == m``);
* re-rooted subgraphs: the tree re-rooted at fingertip ``f``, end-effectors a non-empty set of
  the other fingertips and the old root. If the old root is among them the edges are those of
  the root subgraph of ``F = {f} + T``, with the same ``b``; otherwise they are the union of
  the paths between the fingertips of ``S = {f} + T`` (``|S| >= 2``), which stops at their
  lowest common vertex, with ``b = |S| - 1`` ("relative" subgraphs: the terminal RR pairs of
  a binary hand are those with ``|S| = 2``).

Only ``D_c`` (the constraints) distinguishes which member of ``S`` is the new root: it is
indexed by fingertip, the new root is no longer an end-effector so its constraints drop out,
and the old root, as an end-effector, carries none.

Up to isomorphism. ``m_i`` depends only on ``(J, b, C)``, so isomorphic subgraphs have equal
``m_i``, and the minimum over all subgraphs equals the minimum over the paper's set ``S`` of
subgraphs up to isomorphism; the verdict is the same either way. This module therefore takes
the minimum over every concrete subgraph and, when it lists subgraphs, lists concrete ones
(fingertip sets), identifying only what is literally the same edge set with the same
end-effector count: a relative subgraph is listed once per set ``S`` (as rooted at its first
fingertip), and a re-rooted subgraph that keeps the old root is the root subgraph with the
same edges. With constraints these can differ in ``C``, so then each choice of new root is a
separate entry (kinds ``"relative"`` and ``"root-end"``).

The minimum is found without listing subsets: a dynamic program over the tree computes, for
every edge and every (fingertip count, constraint sum), the set of joint counts reachable by
subgraphs below it, as an integer bit set; sets of two children combine by a sum-set (shifts).
``m_i`` is then evaluated exactly (integers / :class:`fractions.Fraction`) for every reachable
``(b, J, C)``, without assuming monotonicity. The binary hand with ``s = 6`` (64 fingertips)
takes well under a second. Listing the subgraphs that reach a value back-tracks through the
same sets, up to a cap.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations

from hands_kernel.errors import TopologyError
from synth.topology import Topology

__all__ = [
    "STRUCTURAL_PER_JOINT",
    "DOF_PER_JOINT",
    "DOF_PER_END_EFFECTOR",
    "MAX_FINGERTIPS",
    "MAX_JOINTS",
    "LIST_LIMIT",
    "Subgraph",
    "Solvability",
    "positions",
    "solvability",
    "is_solvable",
    "solvability_brute_force",
]

STRUCTURAL_PER_JOINT = 4  # a revolute axis: a Plücker line, 6 coordinates less 2 conditions
DOF_PER_JOINT = 1
DOF_PER_END_EFFECTOR = 6  # a spatial rigid-body task

#: Largest tree :func:`solvability` reports on. The dynamic program costs about ``b^2 J``
#: bit shifts at the top split: binary hands with 6, 8 and 9 stages took 0.03 s, 0.5 s and
#: 2.2 s here, so trees beyond the 8-stage hand (256 fingertips) are refused.
MAX_FINGERTIPS = 256
MAX_JOINTS = 1024
#: With constraints the states also carry the constraint sum, which multiplies the cost by up
#: to that sum (32 fingertips with sum ~400 took ~3 s): constrained trees are limited to these.
MAX_CONSTRAINED_FINGERTIPS = 32
MAX_CONSTRAINT_SUM = 256
#: Subgraphs listed per category; counts go on up to :data:`COUNT_LIMIT`.
LIST_LIMIT = 64
COUNT_LIMIT = 10_000
#: Brute force enumerates ``b 2^b`` subsets: tests only.
BRUTE_FORCE_MAX_FINGERTIPS = 12


def positions(joints: int, end_effectors: int, constraints: int = 0) -> Fraction | None:
    """Eq. (2) for one (sub)graph: ``(4 J - C) / (6 b - J) + 1``, or ``None`` if ``6 b - J <= 0``.

    A non-positive denominator means at least as many joint freedoms as the end-effectors'
    degrees of freedom: no finite number of positions (the formula's value is then infinite
    or, with the usual constraint counts, negative), so it is not a positive rational.
    """
    den = DOF_PER_END_EFFECTOR * end_effectors - DOF_PER_JOINT * joints
    if den <= 0:
        return None
    return Fraction(STRUCTURAL_PER_JOINT * joints - constraints, den) + 1


@dataclass(frozen=True)
class Subgraph:
    """One subgraph of Eq. (2).

    ``kind``: ``"root"`` (rooted at the hand's root, end-effectors ``fingertips``),
    ``"relative"`` (rooted at fingertip ``root``, end-effectors the other ``fingertips``) or
    ``"root-end"`` (rooted at fingertip ``root``, end-effectors the other ``fingertips`` and the
    old root; listed only when constraints tell it apart from the ``"root"`` one).
    ``fingertips``: 1-based fingertip numbers whose edges it contains, sorted; ``edges``:
    1-based edge numbers; ``root``: 1-based fingertip, or ``None`` for the hand's root.
    """

    kind: str
    fingertips: tuple[int, ...]
    root: int | None
    end_effectors: int
    edges: tuple[int, ...]
    joints: int
    constraints: int
    m: Fraction

    def describe(self) -> str:
        tips = "{" + ",".join(str(f) for f in self.fingertips) + "}"
        if self.kind == "root":
            where = f"root to fingertips {tips}"
        elif self.kind == "relative":
            others = ",".join(str(f) for f in self.fingertips if f != self.root)
            where = f"fingertip {self.root} to fingertips {{{others}}}"
        else:
            others = ",".join(str(f) for f in self.fingertips if f != self.root)
            where = f"fingertip {self.root} to the root" + (f" and fingertips {{{others}}}" if others else "")
        extra = f", C={self.constraints}" if self.constraints else ""
        return f"{where}: b={self.end_effectors}, J={self.joints}{extra}, m_i={_fmt(self.m)}"

    def to_json(self) -> dict:
        return {
            "kind": self.kind,
            "fingertips": list(self.fingertips),
            "root": self.root,
            "end_effectors": self.end_effectors,
            "edges": list(self.edges),
            "joints": self.joints,
            "constraints": self.constraints,
            "m_exact": _fmt(self.m),
            "m": float(self.m),
        }


def _fmt(x: Fraction | None) -> str:
    if x is None:
        return "none"
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


@dataclass(frozen=True)
class Solvability:
    """Result of :func:`solvability`.

    ``m``: Eq. (2) for the whole tree (``None`` when not finite and positive); ``min_m``: the
    smallest positive ``m_i`` over every subgraph; ``limiting``: subgraphs with ``m_i ==
    min_m`` (the whole tree among them when solvable); ``separable``: subgraphs other than the
    whole tree (re-rooted or not) with ``m_i == m``, which can be solved separately when the
    tree is solvable (Section 3.2: every subgraph of such a part is a subgraph of the tree, so
    none needs fewer than ``m`` positions); in an unsolvable tree they are only listed, with
    no such guarantee. Lists hold at
    most :data:`LIST_LIMIT` entries, smallest first; ``*_count`` counts up to
    :data:`COUNT_LIMIT` (``*_capped`` when the count stopped there).
    """

    topology: Topology
    constraints: tuple[int, ...]
    m: Fraction | None
    solvable: bool
    reason: str
    min_m: Fraction | None
    limiting: tuple[Subgraph, ...]
    limiting_count: int
    limiting_capped: bool
    separable: tuple[Subgraph, ...]
    separable_count: int
    separable_capped: bool

    def to_json(self) -> dict:
        return {
            "m_exact": _fmt(self.m) if self.m is not None else None,
            "m": float(self.m) if self.m is not None else None,
            "solvable": self.solvable,
            "reason": self.reason,
            "min_m_exact": _fmt(self.min_m) if self.min_m is not None else None,
            "constraints": list(self.constraints),
            "limiting": [s.to_json() for s in self.limiting],
            "limiting_count": self.limiting_count,
            "limiting_count_capped": self.limiting_capped,
            "separable": [s.to_json() for s in self.separable],
            "separable_count": self.separable_count,
            "separable_count_capped": self.separable_capped,
        }


# -- bit-set dynamic program ----------------------------------------------------------------
# A state key is (n, C, r): n fingertips chosen, C the constraint sum of those that stay
# end-effectors, r = 1 when one of them was designated the new root (its constraints left
# out). The value is an int whose bit J is set when some subgraph with that key has J joints.


def _sumset(a: int, b: int) -> int:
    if a.bit_count() > b.bit_count():
        a, b = b, a
    out = 0
    while a:
        low = a & -a
        out |= b << (low.bit_length() - 1)
        a ^= low
    return out


def _bits(x: int):
    while x:
        low = x & -x
        yield low.bit_length() - 1
        x ^= low


class _Program:
    def __init__(self, topo: Topology, constraints: tuple[int, ...]):
        self.topo = topo
        self.c = constraints
        self.rooted = any(constraints)  # without constraints every root choice is the same
        self.tip_index = {e: i for i, e in enumerate(topo.fingertips)}
        self._suffix_memo: dict = {}
        self.down: dict[int, dict] = {}  # edge -> states of subgraphs containing that edge
        self.steiner: dict[int, dict] = {}  # edge -> states of relative subgraphs meeting below it
        for e in range(topo.edge_count, 0, -1):
            kids = topo.children[e - 1]
            j = topo.joints[e - 1]
            if not kids:
                f = self.tip_index[e]
                st = {(1, self.c[f], 0): 1 << j}
                if self.rooted:
                    st[(1, 0, 1)] = 1 << j
                self.down[e] = st
                continue
            merged = self._merge([self.down[c] for c in kids])
            below: dict = {}
            meet: dict = {}
            for (key, used), bits in merged.items():
                if key[0] == 0:
                    continue
                below[key] = below.get(key, 0) | bits
                if used >= 2:
                    meet[key] = meet.get(key, 0) | bits
            self.down[e] = {k: v << j for k, v in below.items()}
            self.steiner[e] = meet

    @staticmethod
    def _merge(children: list[dict]) -> dict:
        acc = {((0, 0, 0), 0): 1}
        for d in children:
            nxt = dict(acc)  # this child unused
            for (key, used), bits in acc.items():
                for ck, cb in d.items():
                    r = key[2] + ck[2]
                    if r > 1:
                        continue
                    nk = ((key[0] + ck[0], key[1] + ck[1], r), min(used + 1, 2))
                    nxt[nk] = nxt.get(nk, 0) | _sumset(bits, cb)
            acc = nxt
        return acc

    # Each family: (kind, edge, states, end-effector count from n). Relative subgraphs use
    # designated-root states when constraints tell the roots apart.
    def families(self):
        yield "root", 1, {k: v for k, v in self.down[1].items() if k[2] == 0}
        if self.rooted:
            yield "root-end", 1, {k: v for k, v in self.down[1].items() if k[2] == 1}
        want = 1 if self.rooted else 0
        for e, st in self.steiner.items():
            yield "relative", e, {k: v for k, v in st.items() if k[2] == want}

    @staticmethod
    def end_effectors(kind: str, n: int) -> int:
        return n - 1 if kind == "relative" else n

    def values(self):
        """Yield ``(m_i, kind, edge, key, J)`` for every reachable positive finite ``m_i``."""
        for kind, e, st in self.families():
            for key, bits in st.items():
                b = self.end_effectors(kind, key[0])
                limit = DOF_PER_END_EFFECTOR * b  # J must stay below 6 b / DOF_PER_JOINT
                for J in _bits(bits):
                    if DOF_PER_JOINT * J >= limit:
                        break
                    m = positions(J, b, key[1])
                    if m is not None and m > 0:
                        yield m, kind, e, key, J

    # -- listing ------------------------------------------------------------------------------
    def _suffix(self, kids: tuple[int, ...], i: int) -> dict:
        """Merged states (without the used count) of children ``kids[i:]``, empty included."""
        memo = self._suffix_memo
        if (kids, i) not in memo:
            merged = self._merge([self.down[c] for c in kids[i:]])
            out: dict = {}
            for (key, _), bits in merged.items():
                out[key] = out.get(key, 0) | bits
            memo[(kids, i)] = out
        return memo[(kids, i)]

    def _enum_edge(self, e: int, key, J: int):
        j = self.topo.joints[e - 1]
        kids = self.topo.children[e - 1]
        if not kids:
            f = self.tip_index[e]
            if J != j or key[0] != 1:
                return
            if key == (1, self.c[f], 0):
                yield [f], None
            if self.rooted and key == (1, 0, 1):
                yield [f], f
            return
        if J < j:
            return
        yield from self._enum_children(kids, 0, key, J - j, 0, 1)

    def _enum_children(self, kids, i, key, J, used, need):
        if i == len(kids):
            if key == (0, 0, 0) and J == 0 and used >= need:
                yield [], None
            return
        rest = self._suffix(kids, i + 1)
        # child i unused
        if (rest.get(key, 0) >> J) & 1:
            yield from self._enum_children(kids, i + 1, key, J, used, need)
        for ck, cb in self.down[kids[i]].items():
            rk = (key[0] - ck[0], key[1] - ck[1], key[2] - ck[2])
            if rk[0] < 0 or rk[2] < 0 or rk not in rest:
                continue
            rb = rest[rk]
            for Jc in _bits(cb):
                if Jc > J:
                    break
                if not (rb >> (J - Jc)) & 1:
                    continue
                for tips, root in self._enum_edge(kids[i], ck, Jc):
                    for tips2, root2 in self._enum_children(kids, i + 1, rk, J - Jc, used + 1, need):
                        yield tips + tips2, root if root is not None else root2

    def subgraphs(self, kind: str, e: int, key, J: int):
        if kind == "relative":
            gen = self._enum_children(self.topo.children[e - 1], 0, key, J, 0, 2)
        else:
            gen = self._enum_edge(e, key, J)
        for tips, root in gen:
            yield self.make(kind, e, tips, root)

    def make(self, kind: str, e: int, tips, root) -> Subgraph:
        topo = self.topo
        tips = sorted(tips)
        edges: set[int] = set()
        for f in tips:
            path = topo.edge_path(topo.fingertips[f])
            if kind == "relative":
                path = path[path.index(e) + 1:]
            edges.update(path)
        if kind == "relative" and root is None:
            root = tips[0]
        b = self.end_effectors(kind, len(tips))
        C = sum(self.c[f] for f in tips if f != root)
        J = sum(topo.joints[x - 1] for x in edges)
        m = positions(J, b, C)
        # Subgraphs are listed from values(), which yields only finite m_i.
        assert m is not None, "a listed subgraph has a finite m_i"
        return Subgraph(
            kind=kind,
            fingertips=tuple(f + 1 for f in tips),
            root=None if root is None else root + 1,
            end_effectors=b,
            edges=tuple(sorted(edges)),
            joints=J,
            constraints=C,
            m=m,
        )


def _collect(program: _Program, targets, exclude_whole: bool):
    """Concrete subgraphs for target ``(kind, edge, key, J)`` tuples, smallest first."""
    found: list[Subgraph] = []
    capped = False
    whole = tuple(range(1, program.topo.fingertip_count + 1))
    targets = sorted(targets, key=lambda t: (t[2][0], t[3], t[0] != "relative"))
    for kind, e, key, J in targets:
        for sg in program.subgraphs(kind, e, key, J):
            # the whole tree, re-rooted or not, is not a part to solve first
            if exclude_whole and sg.kind != "relative" and sg.fingertips == whole:
                continue
            found.append(sg)
            if len(found) >= COUNT_LIMIT:
                capped = True
                break
        if capped:
            break
    found.sort(key=lambda s: (s.end_effectors, s.joints, s.kind != "relative", s.fingertips, s.root or 0))
    return found, capped


def _check(topology: Topology, constraints) -> tuple[int, ...]:
    b = topology.fingertip_count
    if b > MAX_FINGERTIPS or topology.joint_count > MAX_JOINTS:
        raise TopologyError(
            f"topology too large to report: {b} fingertips and {topology.joint_count} joints "
            f"(limits {MAX_FINGERTIPS} fingertips, {MAX_JOINTS} joints)"
        )
    if constraints is None:
        return (0,) * b
    try:
        c = tuple(constraints)
    except TypeError:
        raise TopologyError(f"constraints must be a list of {b} integers, one per fingertip") from None
    if len(c) != b:
        name = topology.notation if len(topology.notation) <= 40 else topology.notation[:37] + "..."
        raise TopologyError(f"constraints: {len(c)} value(s) given, topology {name} has {b} fingertip(s)")
    for x in c:
        if isinstance(x, bool) or not isinstance(x, int) or x < 0:
            raise TopologyError(f"constraints: {x!r} is not a non-negative integer")
    if any(c) and (b > MAX_CONSTRAINED_FINGERTIPS or sum(c) > MAX_CONSTRAINT_SUM):
        raise TopologyError(
            f"constraints: too large to report ({b} fingertips, sum {sum(c)}; limits "
            f"{MAX_CONSTRAINED_FINGERTIPS} fingertips and sum {MAX_CONSTRAINT_SUM} with constraints)"
        )
    return c


def solvability(topology: Topology, constraints: Sequence[int] | None = None) -> Solvability:
    """Eq. (2) and the solvability conditions of Section 3.2 for any tree.

    ``constraints``: optional ``D_c``, one non-negative integer per fingertip (in fingertip
    order), the number of additionally imposed constraints on that branch; none by default.
    Raises :class:`TopologyError` for trees beyond :data:`MAX_FINGERTIPS` / :data:`MAX_JOINTS`.
    """
    c = _check(topology, constraints)
    b, J = topology.fingertip_count, topology.joint_count
    m = positions(J, b, sum(c))
    if m is not None and m <= 0:
        m = None
    program = _Program(topology, c)
    min_m = None
    at_min: list = []
    at_m: list = []
    for val, kind, e, key, jj in program.values():
        if min_m is None or val < min_m:
            min_m, at_min = val, []
        if val == min_m:
            at_min.append((kind, e, key, jj))
        if m is not None and val == m:
            at_m.append((kind, e, key, jj))
    if m is None:
        den = DOF_PER_END_EFFECTOR * b - DOF_PER_JOINT * J
        reason = (
            f"m is not a positive rational: 6b - J = {den} (J = {J} joints, b = {b} end-effectors)"
            if den <= 0 else f"m = {_fmt(positions(J, b, sum(c)))} is not positive"
        )
        solvable = False
    elif not _solvable(m, min_m):
        solvable = False
        reason = f"a subgraph needs fewer positions: m_i = {_fmt(min_m)} < m = {_fmt(m)}"
    else:
        solvable = True
        reason = f"m = {_fmt(m)} and every subgraph has m_i >= m"
    limiting, lcap = _collect(program, at_min, exclude_whole=False)
    separable, scap = _collect(program, at_m, exclude_whole=True) if m is not None else ([], False)
    return Solvability(
        topology=topology,
        constraints=c,
        m=m,
        solvable=solvable,
        reason=reason,
        min_m=min_m,
        limiting=tuple(limiting[:LIST_LIMIT]),
        limiting_count=len(limiting),
        limiting_capped=lcap,
        separable=tuple(separable[:LIST_LIMIT]),
        separable_count=len(separable),
        separable_capped=scap,
    )


def _solvable(m: Fraction | None, min_m: Fraction | None) -> bool:
    """The verdict of Section 3.2: ``m`` a positive rational and no subgraph's ``m_i`` below it."""
    return m is not None and (min_m is None or min_m >= m)


def is_solvable(topology: Topology, constraints: Sequence[int] | None = None) -> tuple[bool, Fraction | None]:
    """``(solvable, m)`` of :func:`solvability` without listing subgraphs (the same dynamic program
    and verdict; for callers that test many trees, such as the type enumeration)."""
    c = _check(topology, constraints)
    m = positions(topology.joint_count, topology.fingertip_count, sum(c))
    if m is not None and m <= 0:
        m = None
    if m is None:
        return False, None
    min_m = min((v[0] for v in _Program(topology, c).values()), default=None)
    return _solvable(m, min_m), m


def solvability_brute_force(topology: Topology, constraints: Sequence[int] | None = None) -> dict:
    """Reference implementation for tests: enumerate every subgraph (at most 12 fingertips).

    Returns ``{"m", "min_m", "solvable", "limiting", "separable"}`` where the last two are sets
    of ``(kind, fingertips, root)`` identifying subgraphs as :class:`Subgraph` does (1-based).
    """
    b = topology.fingertip_count
    if b > BRUTE_FORCE_MAX_FINGERTIPS:
        raise TopologyError(f"brute force is limited to {BRUTE_FORCE_MAX_FINGERTIPS} fingertips")
    c = _check(topology, constraints)
    rooted = any(c)
    paths = [set(topology.edge_path(e)) for e in topology.fingertips]
    jn = topology.joints

    def joints(edges):
        return sum(jn[x - 1] for x in edges)

    # (m_i, (kind, fingertips, root))
    entries: list[tuple[Fraction | None, tuple[str, tuple[int, ...], int | None]]] = []
    for n in range(1, b + 1):
        for F in combinations(range(b), n):
            edges = set().union(*(paths[f] for f in F))
            J = joints(edges)
            tips = tuple(f + 1 for f in F)
            entries.append((positions(J, n, sum(c[f] for f in F)), ("root", tips, None)))
            if rooted:
                for f in F:
                    C = sum(c[g] for g in F if g != f)
                    entries.append((positions(J, n, C), ("root-end", tips, f + 1)))
            if n >= 2:
                for f in (F if rooted else F[:1]):
                    # paths between fingertips: symmetric differences of root paths
                    rel = set().union(*(paths[f] ^ paths[g] for g in F if g != f))
                    C = sum(c[g] for g in F if g != f)
                    entries.append((positions(joints(rel), n - 1, C), ("relative", tips, f + 1)))
    m = positions(topology.joint_count, b, sum(c))
    if m is not None and m <= 0:
        m = None
    pos = [(v, i) for v, i in entries if v is not None and v > 0]
    min_m = min((v for v, _ in pos), default=None)
    whole = tuple(range(1, b + 1))
    return {
        "m": m,
        "min_m": min_m,
        "solvable": m is not None and min_m is not None and m <= min_m,
        "limiting": {i for v, i in pos if v == min_m},
        "separable": {i for v, i in pos if m is not None and v == m and not (i[0] != "relative" and i[1] == whole)},
    }
