"""Tree topologies of multi-fingered hands: the paper's ``SC-(B1,...,Bb)`` notation.

Each integer is the number of revolute joints of an edge; a dash opens a split whose branches
are listed in parentheses (Section 2). Edges are numbered 1.. breadth-first from the root
(parent-pointer array ``pt`` and joint array ``j`` of Fig. 2), joints 0.. in edge order, root to
tip within an edge, and fingertips 1..b in the order their edges appear in the notation.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from hands_kernel.errors import TopologyError

__all__ = ["Topology", "parse", "MAX_JOINTS_PER_EDGE", "MAX_EDGES", "MAX_DEPTH"]

#: Largest joint count accepted for one edge: far beyond any hand, small enough to catch typos.
MAX_JOINTS_PER_EDGE = 64
#: Largest tree accepted (edges); a binary hand with s = 12 stages has 8191 edges.
MAX_EDGES = 1 << 13
#: Deepest nesting accepted (edges on a root-to-fingertip path). A binary hand with 12 stages
#: has depth 13; the limit keeps the recursive parser and every tree walk far from Python's
#: recursion limit, so that an absurd notation gets a one-line error instead of a crash.
MAX_DEPTH = 100


@dataclass(frozen=True)
class _Node:
    joints: int
    children: tuple[_Node, ...] = ()


@dataclass(frozen=True, eq=False)
class Topology:
    """A rooted tree of edges, each with a number of revolute joints.

    ``parent[e-1]`` is the parent edge of edge ``e`` (0 for the root edge), ``joints[e-1]``
    its joint count, ``children[e-1]`` its child edges in notation order, ``fingertips`` the
    leaf edges in notation order. Build one with :func:`parse` or the generators in
    :mod:`synth.families`.
    """

    parent: tuple[int, ...]
    joints: tuple[int, ...]
    children: tuple[tuple[int, ...], ...]
    fingertips: tuple[int, ...]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def _from_node(cls, root: _Node) -> Topology:
        order: list[_Node] = [root]
        parent = [0]
        depth = [1]
        head = 0
        while head < len(order):
            node = order[head]
            for ch in node.children:
                order.append(ch)
                parent.append(head + 1)
                depth.append(depth[head] + 1)
                if depth[-1] > MAX_DEPTH:
                    raise TopologyError(f"topology too deep: more than {MAX_DEPTH} edges from the root to a fingertip")
            head += 1
            if len(order) > MAX_EDGES:
                raise TopologyError(f"topology too large: more than {MAX_EDGES} edges")
        index = {id(n): i + 1 for i, n in enumerate(order)}
        children = tuple(tuple(index[id(c)] for c in n.children) for n in order)
        tips: list[int] = []
        stack = [root]
        while stack:
            n = stack.pop()
            if not n.children:
                tips.append(index[id(n)])
            stack.extend(reversed(n.children))
        return cls(tuple(parent), tuple(n.joints for n in order), children, tuple(tips))

    @classmethod
    def from_parent_pointer(cls, parent: Sequence[int], joints: Sequence[int]) -> Topology:
        """Tree from ``pt`` and ``j`` arrays (1-based edges, ``pt[0] == 0``, breadth-first order)."""
        parent, joints = [int(p) for p in parent], [int(j) for j in joints]
        if len(parent) != len(joints) or not parent or parent[0] != 0:
            raise TopologyError("parent-pointer array must start with 0 and match the joint array")
        kids: list[list[int]] = [[] for _ in parent]
        for e, p in enumerate(parent[1:], start=2):
            if not 1 <= p < e:
                raise TopologyError(f"parent of edge {e} is {p}: edges must be breadth-first")
            kids[p - 1].append(e)
        # Edges are breadth-first (checked above), so building from the last edge back creates
        # every child before its parent.
        nodes: dict[int, _Node] = {}
        for e in range(len(parent), 0, -1):
            nodes[e] = _Node(joints[e - 1], tuple(nodes[c] for c in kids[e - 1]))
        topo = cls._from_node(nodes[1])
        if topo.parent != tuple(parent):
            raise TopologyError("parent-pointer array is not in breadth-first order")
        return topo

    # -- notation -------------------------------------------------------------------------
    @property
    def notation(self) -> str:
        """Canonical notation: no spaces, ``SC-(B1,...,Bb)``; round-trips through :func:`parse`."""
        if "notation" not in self._cache:
            # iterative, so that no tree depth can exhaust the recursion limit
            parts: list[str] = []
            stack: list = [1]
            while stack:
                item = stack.pop()
                if isinstance(item, str):
                    parts.append(item)
                    continue
                kids = self.children[item - 1]
                parts.append(str(self.joints[item - 1]))
                if kids:
                    parts.append("-(")
                    stack.append(")")
                    for i, c in enumerate(reversed(kids)):
                        stack.append(c)
                        if i < len(kids) - 1:
                            stack.append(",")
            self._cache["notation"] = "".join(parts)
        return self._cache["notation"]

    def __str__(self) -> str:
        return self.notation

    def __repr__(self) -> str:
        return f"Topology({self.notation!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Topology) and self.notation == other.notation

    def __hash__(self) -> int:
        return hash(self.notation)

    # -- counts ---------------------------------------------------------------------------
    @property
    def edge_count(self) -> int:
        return len(self.parent)

    @property
    def joint_count(self) -> int:
        return int(sum(self.joints))

    @property
    def fingertip_count(self) -> int:
        return len(self.fingertips)

    @property
    def split_count(self) -> int:
        """Vertices where the tree branches (two or more child edges)."""
        return sum(1 for c in self.children if len(c) >= 2)

    # -- joints ---------------------------------------------------------------------------
    @cached_property
    def edge_joint_start(self) -> np.ndarray:
        """First joint index of each edge (``(E,)``); edge ``e`` holds joints ``start[e-1]..``."""
        return np.concatenate([[0], np.cumsum(self.joints)[:-1]]).astype(int)

    def edge_joint_indices(self, e: int) -> list[int]:
        start = int(self.edge_joint_start[e - 1])
        return list(range(start, start + self.joints[e - 1]))

    @cached_property
    def joint_edge(self) -> np.ndarray:
        """Edge (1-based) of each joint, ``(J,)``."""
        return np.repeat(np.arange(1, self.edge_count + 1), self.joints).astype(int)

    @cached_property
    def joint_parent(self) -> np.ndarray:
        """Previous joint toward the root for each joint (``-1`` for the first joint), ``(J,)``."""
        out = np.full(self.joint_count, -1, dtype=int)
        for e in range(1, self.edge_count + 1):
            idx = self.edge_joint_indices(e)
            prev = self._last_joint_above(e)
            for k in idx:
                out[k] = prev
                prev = k
        return out

    def _last_joint_above(self, e: int) -> int:
        p = self.parent[e - 1]
        while p:
            idx = self.edge_joint_indices(p)
            if idx:
                return idx[-1]
            p = self.parent[p - 1]
        return -1

    def edge_path(self, e: int) -> list[int]:
        """Edges from the root to edge ``e`` inclusive."""
        path = []
        while e:
            path.append(e)
            e = self.parent[e - 1]
        return path[::-1]

    @cached_property
    def branches(self) -> tuple[tuple[int, ...], ...]:
        """Joint indices of each fingertip's branch (Eq. 1's ``{B_i}``), root first."""
        out = []
        for tip in self.fingertips:
            out.append(tuple(k for e in self.edge_path(tip) for k in self.edge_joint_indices(e)))
        return tuple(out)

    @cached_property
    def branch_mask(self) -> np.ndarray:
        """``(b, J)`` boolean: joint ``k`` moves fingertip ``i``."""
        m = np.zeros((self.fingertip_count, self.joint_count), dtype=bool)
        for i, br in enumerate(self.branches):
            m[i, list(br)] = True
        return m

    def fingertips_under(self, e: int) -> list[int]:
        """Fingertip indices (0-based) whose branch passes through edge ``e``, in order."""
        return [i for i, tip in enumerate(self.fingertips) if e in self.edge_path(tip)]


def parse(notation: str) -> Topology:
    """Parse ``SC-(B1,...,Bb)``; raise :class:`TopologyError` naming the position of a problem."""
    if not isinstance(notation, str):
        raise TopologyError(f"topology must be a string, got {type(notation).__name__}")
    shown = notation.strip()
    if len(shown) > 60:  # a runaway notation must not flood the one-line message
        shown = shown[:57] + "..."
    glued = re.search(r"\d\s+\d", notation)
    if glued:
        raise TopologyError(
            f"bad topology {shown!r}: space inside a joint count at {glued.group(0)!r}; separate branches with ','"
        )
    text = "".join(notation.split())
    if not text:
        raise TopologyError("empty topology notation")
    pos = 0

    def fail(msg: str):
        raise TopologyError(f"bad topology {shown!r}: {msg} at character {pos + 1}")

    def number() -> int:
        nonlocal pos
        start = pos
        if pos < len(text) and text[pos] in "+-":
            fail("joint counts must be non-negative integers")
        # ASCII digits only: str.isdigit() (and int()) also take other scripts' digits and
        # superscripts, which would give one topology several spellings.
        while pos < len(text) and text[pos] in "0123456789":
            pos += 1
        if start == pos:
            what = repr(text[pos]) if pos < len(text) else "end of text"
            fail(f"expected a joint count, found {what}")
        digits = text[start:pos]
        if len(digits) > 4 or int(digits) > MAX_JOINTS_PER_EDGE:
            pos = start
            shown_digits = digits if len(digits) <= 12 else digits[:9] + "..."
            fail(f"joint count {shown_digits} is larger than the limit {MAX_JOINTS_PER_EDGE}")
        return int(digits)

    edges = 0

    def edge(depth: int = 1) -> _Node:
        nonlocal pos, edges
        edges += 1
        if edges > MAX_EDGES:
            raise TopologyError(f"topology too large: more than {MAX_EDGES} edges")
        if depth > MAX_DEPTH:
            fail(f"nested deeper than {MAX_DEPTH} edges from the root")
        n = number()
        if pos < len(text) and text[pos] == "-":
            pos += 1
            if pos >= len(text) or text[pos] != "(":
                fail("a dash must be followed by '('")
            pos += 1
            kids = [edge(depth + 1)]
            while pos < len(text) and text[pos] == ",":
                pos += 1
                kids.append(edge(depth + 1))
            if pos >= len(text) or text[pos] != ")":
                fail("expected ',' or ')'")
            pos += 1
            return _Node(n, tuple(kids))
        return _Node(n)

    root = edge()
    if pos != len(text):
        if text[pos] == "(":
            fail("unexpected '(': a split is written '-(' after the joint count")
        fail(f"unexpected {text[pos]!r}")
    return Topology._from_node(root)
