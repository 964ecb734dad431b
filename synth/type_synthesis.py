"""Type synthesis: which tree topologies a task with ``B`` fingertips and ``M`` positions can use.

The trees enumerated (``docs/CONVENTIONS.md``, Section 5, "Type synthesis"):

- **wristed**: the root edge (the wrist) carries at least one joint, so that one chain moves
  every fingertip (the paper's hands ``2-(...)`` and ``3-(4,4,5,5,5)``; the Barrett hand
  ``0-(2,3,3)`` has no wrist);
- every other edge carries at least one joint (an edge without joints is no joint at all: below
  a split it would merge two vertices, at a fingertip it would weld a finger to a palm);
- every vertex other than a fingertip splits into two or more edges (serial edges are one edge
  in the notation, whose joint counts add);
- **solvable for M positions** by Eq. (2): ``m = M`` for the whole tree and ``m_i >= M`` for
  every subgraph with a positive rational ``m_i`` (:func:`synth.solvability.solvability`, the
  one home of the criterion).

``m`` of the whole tree depends only on its joint count ``J`` and fingertip count ``B``:
``m = 4 J / (6 B - J) + 1 = M`` fixes ``J = 6 B (M - 1) / (M + 3)``, so the enumeration is
finite for every ``(B, M)``; :data:`DEFAULT_MAX_JOINTS` bounds it further so that it stays fast.

**Isomorphism.** Trees that differ only by the order of the children of a vertex are the same
hand; each is listed once, in the canonical notation of :func:`canonical`: the children of a
vertex in decreasing fingertip count, then increasing joint count, then increasing notation.

**Fingertip assignments.** A task names its fingertips: hanging them on the leaves of a tree in
different orders gives different hands (``2-(1-(1,1),1-(1,1))`` pairs fingertips 1-2 and 3-4, or
1-3 and 2-4, or 1-4 and 2-3). :func:`fingertip_orders` lists the distinct assignments (orders up
to the tree's automorphisms), :func:`labelled_key` identifies one, and :func:`map_fixed_axes`
carries pre-designed joints from one labelled tree to another where they still apply.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from functools import cache
from itertools import combinations_with_replacement, permutations

from hands_kernel.errors import TopologyError
from hands_kernel.limits import LIMITS, check
from synth import families
from synth.solvability import is_solvable
from synth.topology import Topology, parse

__all__ = ["DEFAULT_MAX_JOINTS", "MAX_JOINTS_LIMIT", "TypeEntry", "TypeListing", "canonical", "canonical_notation",
           "required_joints", "max_positions", "enumerate_trees", "list_types", "fingertip_orders",
           "labelled_key", "order_count", "map_fixed_axes", "binary_hands_with", "WRISTED"]

#: What "wristed" means here (printed with every listing).
WRISTED = ("wristed trees: a wrist edge of at least 1 joint at the root, at least 1 joint on every other edge, "
           "every vertex but a fingertip splitting into 2 or more edges")

#: Default bound on the joints of the trees enumerated. Eq. (2) fixes ``J`` by ``(B, M)``; 15
#: joints cover 3 positions up to 7 fingertips and 5 positions up to 5, and the largest such
#: listing (``B = 5, M = 5``: 11,820 trees of 15 joints) takes a few seconds here.
DEFAULT_MAX_JOINTS = 15
#: The largest ``--max-joints`` accepted (the limits table's row: 16 joints are 51,901 trees
#: with 8 fingertips, about 20 s here; 18 joints would be 188,638 with 6 and 349,703 with 9).
MAX_JOINTS_LIMIT = int(LIMITS["--max-joints"].hi or 0)


# -- canonical form ----------------------------------------------------------------------------
# A planted tree (an edge and everything below it) is summarised as ``(fingertips, joints,
# notation)``; children are listed in the order of :func:`_key`.
_Planted = tuple[int, int, str]


def _key(t: _Planted) -> tuple[int, int, str]:
    return (-t[0], t[1], t[2])


def _join(joints: int, children) -> str:
    return str(joints) if not children else f"{joints}-(" + ",".join(c[2] for c in children) + ")"


def _planted(topology: Topology, e: int = 1) -> _Planted:
    kids = sorted((_planted(topology, c) for c in topology.children[e - 1]), key=_key)
    j = topology.joints[e - 1]
    if not kids:
        return (1, j, str(j))
    return (sum(c[0] for c in kids), j + sum(c[1] for c in kids), _join(j, kids))


def canonical(topology: Topology | str) -> Topology:
    """The canonical representative of ``topology``'s isomorphism class (children reordered)."""
    topo = topology if isinstance(topology, Topology) else parse(topology)
    return parse(_planted(topo)[2])


def canonical_notation(topology: Topology | str) -> str:
    return canonical(topology).notation


# -- Eq. (2) and the enumeration --------------------------------------------------------------
def required_joints(fingertips: int, m: int) -> Fraction:
    """The joint count ``J`` with ``4 J / (6 B - J) + 1 = M``: ``6 B (M - 1) / (M + 3)``."""
    return Fraction(6 * fingertips * (m - 1), m + 3)


def max_positions(fingertips: int) -> int:
    """The largest ``M`` a tree with ``B`` fingertips reaches: ``J = 6 B - 1`` gives ``24 B - 3``."""
    return 24 * fingertips - 3


def _min_joints(fingertips: int) -> int:
    """The fewest joints of a wristed tree with ``B`` fingertips: one per edge of a star."""
    return 1 if fingertips == 1 else fingertips + 1


@cache
def _planted_trees(leaves: int, joints: int) -> tuple[str, ...]:
    """The notations of every canonical planted tree with ``leaves`` fingertips and ``joints``
    joints (each edge at least 1), sorted."""
    if leaves == 1:
        return (str(joints),) if joints >= 1 else ()
    if joints < _min_joints(leaves):
        return ()
    out = []
    for j in range(1, joints - leaves + 1):  # the fingertips' edges need a joint each
        for forest in _forests(leaves, joints - j, leaves - 1):
            out.append(_join(j, forest))
    return tuple(sorted(out))


def _forests(leaves: int, joints: int, max_leaves: int) -> list[list[_Planted]]:
    """Multisets of planted trees (each listed in :func:`_key` order) with ``leaves`` fingertips
    and ``joints`` joints in all, each tree with at most ``max_leaves`` fingertips."""
    # Trees of one (fingertips, joints) are interchangeable in the order; buckets in key order.
    buckets = [(n, J, _planted_trees(n, J)) for n in range(max_leaves, 0, -1) for J in range(1, joints + 1)]
    buckets = [b for b in buckets if b[2]]
    out: list[list[_Planted]] = []

    def extend(start: int, chosen: list[_Planted], n: int, J: int) -> None:
        if n == 0:
            if J == 0:
                out.append(list(chosen))
            return
        for b in range(start, len(buckets)):
            tn, tJ, trees = buckets[b]
            for k in range(1, min(n // tn, J // tJ) + 1):
                rn, rJ = n - k * tn, J - k * tJ
                if (rn == 0) != (rJ == 0) or rJ < rn:  # the rest must be trees, a joint per fingertip at least
                    continue
                for combo in combinations_with_replacement(trees, k):
                    chosen.extend((tn, tJ, c) for c in combo)
                    extend(b + 1, chosen, rn, rJ)
                    del chosen[-k:]

    extend(0, [], leaves, joints)
    return out


def enumerate_trees(fingertips: int, joints: int) -> list[Topology]:
    """Every wristed tree (module docstring) with ``fingertips`` fingertips and ``joints`` joints,
    one per isomorphism class, canonical, sorted by notation."""
    return [parse(n) for n in _planted_trees(fingertips, joints)]


@dataclass(frozen=True)
class TypeEntry:
    """One topology of a listing: the tree, its Eq. (2) ``m`` and what this tool covers.

    Every listed tree is solvable, so no subgraph has ``m_i`` below ``m``. ``candidates``: the
    number of designs of the exact synthesis (``None`` where it does not cover the tree);
    ``covered``: the exact binary-hand synthesis covers the tree (:func:`synth.families.is_binary_family`,
    the one coverage rule), and so does the fit for tasks of more than three positions on it;
    ``reason``: why (not).
    """

    topology: Topology
    m: Fraction
    candidates: int | None
    covered: bool
    reason: str

    def to_json(self, positions: int) -> dict:
        c = families.counts(self.topology)
        return {
            "notation": self.topology.notation,
            "parent_pointer": list(self.topology.parent),
            "edge_joints": list(self.topology.joints),
            "joints": c["joints"],
            "splits": c["splits"],
            "edges": c["edges"],
            "fingertips": c["end_effectors"],
            "m": _fmt(self.m),
            "candidates": self.candidates,
            "covered": {"exact": self.covered and positions == 3, "fit": self.covered and positions > 3,
                        "reason": self.reason},
        }


def _fmt(x: Fraction) -> str:
    return str(x.numerator) if x.denominator == 1 else f"{x.numerator}/{x.denominator}"


@dataclass(frozen=True)
class TypeListing:
    """What :func:`list_types` found: the solvable trees for ``(fingertips, positions)``.

    ``joints``: Eq. (2)'s joint count (``None`` where it is not an integer: then no tree has
    exactly ``M`` positions); ``trees``: how many wristed trees of that joint count were tested;
    ``note``: why the listing is empty, when it is. ``fit``: for ``M > 3``, the covered trees
    with ``B`` fingertips (``m = 3``) whose synthesis the fit extends to ``M`` positions
    (overdetermined: exact only where the task is exactly reachable).
    """

    fingertips: int
    positions: int
    max_joints: int
    joints: int | None
    trees: int
    types: tuple[TypeEntry, ...]
    note: str | None
    fit: tuple[TypeEntry, ...] = ()

    def to_json(self) -> dict:
        return {
            "fingertips": self.fingertips, "positions": self.positions, "max_joints": self.max_joints,
            "joints": self.joints, "definition": WRISTED, "trees_enumerated": self.trees,
            "count": len(self.types), "note": self.note,
            "types": [t.to_json(self.positions) for t in self.types],
            "fit": [t.to_json(self.positions) for t in self.fit],
        }


def _entry(topo: Topology, m: Fraction) -> TypeEntry:
    ok, why = families.is_binary_family(topo)
    return TypeEntry(topo, m, families.candidate_count(topo) if ok else None, ok, why)


def _check_int(name: str, value: object, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TopologyError(f"{name} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        bound = f"at least {lo}" if hi is None else f"{lo}..{hi}"
        raise TopologyError(f"{name} {value}: must be {bound}")
    return value


def list_types(fingertips: int, positions: int, max_joints: int = DEFAULT_MAX_JOINTS) -> TypeListing:
    """Every wristed tree with ``fingertips`` fingertips solvable for exactly ``positions``
    positions (module docstring), with at most ``max_joints`` joints.

    One :class:`~hands_kernel.errors.InputError` line for values outside the limits table
    (``--fingertips``, ``--positions``, ``--max-joints``), and a :class:`TopologyError` for an
    ``M`` no tree with ``B`` fingertips reaches (above :func:`max_positions`) or a joint count
    that Eq. (2) requires above ``max_joints``.
    """
    B = int(check("--fingertips", fingertips))
    M = int(check("types --positions", positions))
    mj = int(check("--max-joints", max_joints))
    if M > max_positions(B):
        raise TopologyError(f"--positions {M}: no tree with {B} fingertip(s) reaches {M} positions by Eq. (2) "
                            f"(at most {max_positions(B)}, with {6 * B - 1} joints)")
    need = required_joints(B, M)
    fit = _fit_types(B, mj) if M > 3 else ()
    if need.denominator != 1:
        note = (f"Eq. (2) needs J = 6*{B}*({M}-1)/({M}+3) = {need} joints for exactly {M} positions: "
                f"not an integer, so no tree with {B} fingertip(s) has m = {M}")
        return TypeListing(B, M, mj, None, 0, (), note, fit)
    J = int(need)
    if J > mj:
        raise TopologyError(f"--positions {M} with {B} fingertip(s): Eq. (2) needs trees of {J} joints, more than "
                            f"--max-joints {mj}" + (f" (raise it, up to {MAX_JOINTS_LIMIT})" if J <= MAX_JOINTS_LIMIT
                                                     else f" (the enumeration is limited to {MAX_JOINTS_LIMIT})"))
    if J < _min_joints(B):
        note = (f"Eq. (2) needs J = {J} joints, fewer than the {_min_joints(B)} of the smallest wristed tree "
                f"with {B} fingertip(s)")
        return TypeListing(B, M, mj, J, 0, (), note, fit)
    trees = enumerate_trees(B, J)
    entries = []
    for t in trees:
        ok, m = is_solvable(t)
        if ok and m == M:  # m == M by the joint count; solvable: every subgraph's m_i >= m
            entries.append(_entry(t, Fraction(M)))
    empty = f"none of the {len(trees)} wristed tree(s) with {J} joints is solvable"
    entries.sort(key=lambda t: not t.covered)  # the trees this tool synthesises first (a stable sort)
    return TypeListing(B, M, mj, J, len(trees), tuple(entries), None if entries else empty, fit)


def _fit_types(fingertips: int, max_joints: int) -> tuple[TypeEntry, ...]:
    """The covered trees with ``B`` fingertips (three positions by Eq. 2): the ones the fit extends."""
    if 2 * fingertips > max_joints:  # a wrist of 2 joints and 2 (B - 1) one-joint edges
        return ()
    return tuple(_entry(t, Fraction(3)) for t in binary_hands_with(fingertips) if is_solvable(t)[0])


@cache
def _binary_planted(leaves: int) -> tuple[_Planted, ...]:
    """Canonical planted binary trees (one joint per edge, two edges per split) with ``leaves`` tips."""
    if leaves == 1:
        return ((1, 1, "1"),)
    out = []
    for a in range(leaves - 1, (leaves - 1) // 2, -1):  # the larger branch first, as the canonical order has it
        for x in _binary_planted(a):
            for y in _binary_planted(leaves - a):
                pair = sorted([x, y], key=_key)
                if a == leaves - a and _key(pair[0]) != _key(x):
                    continue  # an equal split: each unordered pair once
                out.append((leaves, 1 + x[1] + y[1], _join(1, pair)))
    return tuple(sorted(set(out), key=_key))


def binary_hands_with(fingertips: int) -> list[Topology]:
    """Every wristed binary hand, full or pruned by pairs, with ``fingertips`` fingertips: the trees
    the exact synthesis covers (:func:`synth.families.is_binary_family`), canonical, one per
    isomorphism class (1, 1, 1, 2, 3, 6, 11, ... for 1, 2, 3, ... fingertips)."""
    _check_int("fingertips", fingertips, 1)
    if fingertips == 1:
        return [parse("2")]
    out = []
    for a in range(fingertips - 1, (fingertips - 1) // 2, -1):
        for x in _binary_planted(a):
            for y in _binary_planted(fingertips - a):
                pair = sorted([x, y], key=_key)
                out.append(_join(2, pair))
    return [parse(n) for n in sorted(set(out))]


# -- fingertip assignments (labelled trees) ------------------------------------------------------
def _labelled(topology: Topology, order: Sequence[int], e: int = 1) -> tuple:
    """``(joints, labelled children)`` of edge ``e``: a leaf carries the task fingertip on it."""
    kids = topology.children[e - 1]
    if not kids:
        return (topology.joints[e - 1], order[topology.fingertips.index(e)])
    labelled = sorted((_labelled(topology, order, c) for c in kids), key=repr)
    return (topology.joints[e - 1], tuple(labelled))


def labelled_key(topology: Topology, order: Sequence[int]) -> str:
    """An identity of the hand that carries task fingertip ``order[i]`` on leaf ``i`` of ``topology``
    (leaves in fingertip order), the same for every isomorphic tree and matching order."""
    return repr(_labelled(topology, tuple(order)))


def _automorphisms(topology: Topology, e: int = 1) -> int:
    """How many child reorderings map the tree below edge ``e`` onto itself."""
    kids = topology.children[e - 1]
    out = 1
    shapes: dict[str, int] = {}
    for c in kids:
        out *= _automorphisms(topology, c)
        n = _planted(topology, c)[2]
        shapes[n] = shapes.get(n, 0) + 1
    for k in shapes.values():
        out *= math.factorial(k)
    return out


def order_count(topology: Topology) -> int:
    """The number of distinct fingertip assignments: ``B!`` over the number of automorphisms."""
    return math.factorial(topology.fingertip_count) // _automorphisms(topology)


def fingertip_orders(topology: Topology) -> list[tuple[int, ...]]:
    """The distinct assignments of fingertips ``0..B-1`` to the leaves of ``topology``: for each,
    the first order (lexicographically) among those giving the same hand. The identity first."""
    seen: set[str] = set()
    out = []
    for order in permutations(range(topology.fingertip_count)):
        key = labelled_key(topology, order)
        if key not in seen:
            seen.add(key)
            out.append(order)
    return out


def _clades(topology: Topology, order: Sequence[int]) -> dict[int, frozenset[int]]:
    """Edge -> the set of task fingertips below it."""
    return {e: frozenset(order[i] for i in topology.fingertips_under(e)) for e in range(1, topology.edge_count + 1)}


def map_fixed_axes(fixed: Mapping[int, object], source: Topology, target: Topology,
                   order: Sequence[int]) -> tuple[dict[int, object], list[int]]:
    """Carry pre-designed joints of a task on ``source`` (task fingertip ``i`` on leaf ``i``) to
    ``target`` carrying task fingertip ``order[i]`` on its leaf ``i``.

    A joint is the same joint in both trees when its edge has the same task fingertips below it,
    the same joint count, and the joint the same place on it. The synthesis fixes joints together,
    those of a split's edges or of the wrist (:func:`_group`), so a pre-designed joint applies
    only when its whole group is pre-designed and is a group in ``target`` too: the same pair of
    lines solved together. Returns ``(carried: target joint -> value, dropped source joints)``.
    """
    src = _clades(source, range(source.fingertip_count))
    dst = {c: e for e, c in _clades(target, order).items()}
    where: dict[int, int] = {}  # source joint -> target joint
    for k in fixed:
        e0 = int(source.joint_edge[k])
        e = dst.get(src[e0])
        if e is not None and target.joints[e - 1] == source.joints[e0 - 1]:
            where[k] = int(target.edge_joint_start[e - 1]) + (k - int(source.edge_joint_start[e0 - 1]))
    kept: dict[int, object] = {}
    for k, t in where.items():
        group = _group(source, int(source.joint_edge[k]))
        if all(j in where for j in group) and sorted(where[j] for j in group) == \
                _group(target, int(target.joint_edge[t])):
            kept[t] = fixed[k]
    dropped = sorted(k for k in fixed if k not in where or where[k] not in kept)
    return dict(sorted(kept.items())), dropped


def _group(topology: Topology, e: int) -> list[int]:
    """The joints fixed together with those of edge ``e``: the wrist edge's own, or those of ``e``
    and its sibling edges (a split's pair)."""
    p = topology.parent[e - 1]
    edges = [e] if p == 0 else list(topology.children[p - 1])
    return sorted(j for x in edges for j in topology.edge_joint_indices(x))
