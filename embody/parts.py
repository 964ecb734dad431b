"""The parts of an embodiment (:mod:`embody.model`), built in batches, and the pairs that can collide.

Each body's capsules (housing, links, palm, finger: :mod:`embody.model`) are built at task position 1
for a batch of parameter vectors at once (:class:`Builder`, the search's inner loop).

Which pairs can collide (:meth:`Builder.pairs`). Two parts of one body are one rigid solid. A
housing and a palm are symmetric about their own body's line, so relative to the body that line
turns in (the parent's) they never move: such a pair is the joint itself (the parent's material
around its bearing), never a collision; so are two such parts of sibling bodies (both mounted in
one body). Every other pair of parts on different bodies moves relative to each other along the
motion and is checked. Parts joined at one joint (the parent's link arriving on line ``c`` and
body ``c``'s links and finger leaving it) overlap at that joint by construction, so there only
their stretches beyond the joint's envelope are checked: each is cut where its surface leaves
the housing's (at ``housing radius + its radius`` from the line). Two links attached at the
same place of one axis still collide beyond it when the joint turns one onto the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from embody.model import Design, Embodiment, Radii, structure

__all__ = ["Parts", "Pairs", "Builder", "capsule_volume", "embodiment_parts"]


@dataclass(frozen=True, eq=False)
class Parts:
    """The capsules of an embodiment at task position 1 (world frame), in body order.

    ``a, b (N, 3)``: the end centres (equal for a sphere); ``radius (N,)``; ``body (N,)``: the joint
    whose body holds the part; ``kind``, ``name``: ``N`` strings; ``on_line (N, 2)``: the joint whose
    line each end centre lies on (-1: none, a bend point or a fingertip); ``volume (J,)``: each
    body's volume (task units cubed).
    """

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    body: np.ndarray
    kind: tuple[str, ...]
    name: tuple[str, ...]
    on_line: np.ndarray
    volume: np.ndarray = field(repr=False)

    @property
    def count(self) -> int:
        return int(self.radius.size)


def capsule_volume(radius: npt.ArrayLike, length: npt.ArrayLike) -> np.ndarray:
    """Volume of capsules of ``radius`` whose end centres are ``length`` apart (a cylinder and a ball)."""
    r, h = np.asarray(radius, float), np.asarray(length, float)
    return np.pi * r * r * h + 4.0 / 3.0 * np.pi * r ** 3


@dataclass(frozen=True, eq=False)
class Pairs:
    """The part pairs that can collide (module docstring): ``index (K, 2)`` parts ``i < j``;
    ``span (..., K, 2, 2)``: the stretch of each part's segment that is checked, as fractions from
    its end ``a`` to its end ``b`` (``(0, 1)``: all of it; less for parts joined at one joint);
    ``active (..., K)``: false where the stretch left is empty (the part lies inside the joint)."""

    index: np.ndarray
    span: np.ndarray
    active: np.ndarray

    @property
    def count(self) -> int:
        return int(self.index.shape[0])


#: A part's stretch inside a joint's envelope shorter than this fraction of the part: nothing
#: is left to check (the part lies within the joint).
_EMPTY = 1e-9


class Builder:
    """The parts of every embodiment of one design with given radii and housing length, for a
    batch of parameter vectors at once (the search's inner loop).

    Parameter vector (:meth:`Embodiment.vector`): ``t_out (P)``, ``t_in (P)``, ``t_tip (F)``, and
    with ``bends`` the bend points ``(P, 3)``. The parts, their order and names, and the checked
    pairs depend only on the topology and on ``bends``; the numbers on the vector.
    """

    def __init__(self, design: Design, radii: Radii, min_housing: float, bends: bool = False,
                 housing: np.ndarray | None = None):
        self.design, self.radii, self.bends = design, radii, bends
        st = self.structure = structure(design.topology)
        J, P, F = st.joint_count, st.link_count, st.finger_count
        # Per joint: the housing's radius and shortest length (an actuator's envelope, or the class's).
        hous = np.tile([radii.housing, float(min_housing)], (J, 1)) if housing is None else np.asarray(housing, float)
        self.housing_radius, self.min_housing = hous[:, 0].copy(), hous[:, 1].copy()
        self.n = 2 * P + F + (3 * P if bends else 0)
        # Each end: (kind of rule, joint, parameter columns): "line" a point on a line at one
        # parameter; "mean" at the mean of several; "low"/"high" a housing's ends; "tip" a
        # fingertip; "bend" a bend point.
        rules: list[tuple[tuple, tuple]] = []
        body, kind, name, radius, on = [], [], [], [], []
        attach: list[list[int]] = [[] for _ in range(J)]
        for n in range(P):
            attach[st.link_parent[n]].append(n)
            attach[st.link_child[n]].append(P + n)
        for f in range(F):
            attach[st.finger_joint[f]].append(2 * P + f)
        self.attach = [np.array(a, dtype=int) for a in attach]

        def add(knd, nm, k, r, ra, rb, lines_of):
            rules.append((ra, rb))
            body.append(k)
            kind.append(knd)
            name.append(nm)
            radius.append(r)
            on.append(lines_of)

        for k in range(J):
            add("housing", f"housing{k}", k, float(self.housing_radius[k]), ("low", k), ("high", k), (k, k))
            outs = [n for n in range(P) if st.link_parent[n] == k]
            for n in outs:
                c = int(st.link_child[n])
                if bends:
                    add("link", f"link{c}a", k, radii.link, ("line", k, n), ("bend", n), (k, -1))
                    add("link", f"link{c}b", k, radii.link, ("bend", n), ("line", c, P + n), (-1, c))
                else:
                    add("link", f"link{c}", k, radii.link, ("line", k, n), ("line", c, P + n), (k, c))
            if k in st.palms:
                add("palm", f"palm{k}", k, radii.palm, ("mean", k, tuple(outs)), ("mean", k, tuple(outs)), (k, k))
            for f in range(F):
                if st.finger_joint[f] == k:
                    i = int(st.finger_tip[f])
                    add("finger", f"finger{i + 1}", k, radii.link, ("line", k, 2 * P + f), ("tip", i), (k, -1))
        self.rules = rules
        self.body = np.array(body, dtype=int)
        self.kind = tuple(kind)
        self.name = tuple(name)
        self.radius = np.array(radius, float)
        self.on_line = np.array(on, dtype=int).reshape(-1, 2)
        self._linear = self._linear_map()
        self._pairs_of()

    @property
    def count(self) -> int:
        return int(self.body.size)

    def _linear_map(self):
        """Ends that are affine in the parameters: ``base (N, 2, 3)``, ``coef (N, 2, 3, n)``."""
        d, P = self.design, self.structure.link_count
        F = self.structure.finger_count
        N = self.count
        base, coef = np.zeros((N, 2, 3)), np.zeros((N, 2, 3, self.n))
        for m, ends in enumerate(self.rules):
            for e, rule in enumerate(ends):
                if rule[0] == "line":
                    _, k, col = rule
                    base[m, e], coef[m, e, :, col] = d.origins[k], d.directions[k]
                elif rule[0] == "mean":
                    _, k, cols = rule
                    base[m, e] = d.origins[k]
                    for col in cols:
                        coef[m, e, :, col] += d.directions[k] / len(cols)
                elif rule[0] == "tip":
                    base[m, e] = d.tips[rule[1]]
                elif rule[0] == "bend":
                    c0 = 2 * P + F + 3 * rule[1]
                    coef[m, e, :, c0:c0 + 3] = np.eye(3)
        return base, coef

    def housing_ends(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(V, J)`` parameters of every housing's two ends for the vectors ``X (V, n)``."""
        J = self.structure.joint_count
        lo, hi = np.zeros((X.shape[0], J)), np.zeros((X.shape[0], J))
        for k in range(J):
            if self.attach[k].size:
                v = X[:, self.attach[k]]
                lo[:, k], hi[:, k] = v.min(axis=1), v.max(axis=1)
        short = np.maximum(self.min_housing[None, :] - (hi - lo), 0.0)
        return lo - 0.5 * short, hi + 0.5 * short

    def ends(self, X: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """End centres ``A, B (V, N, 3)`` of every part for the parameter vectors ``X (V, n)``."""
        X = np.atleast_2d(np.asarray(X, float))
        base, coef = self._linear
        E = base[None] + np.einsum("neim,vm->vnei", coef, X)
        lo, hi = self.housing_ends(X)
        d = self.design
        for m, (ra, _) in enumerate(self.rules):
            if ra[0] == "low":
                k = ra[1]
                E[:, m, 0] = d.origins[k] + lo[:, k, None] * d.directions[k]
                E[:, m, 1] = d.origins[k] + hi[:, k, None] * d.directions[k]
        return E[:, :, 0], E[:, :, 1]

    def jacobian(self, x: npt.ArrayLike) -> np.ndarray:
        """``(N, 2, 3, n)``: the end centres' derivatives at ``x`` (a housing's end follows the
        attachment that sets it, half each where the minimum length sets both)."""
        x = np.asarray(x, float)
        _, coef = self._linear
        jac = coef.copy()
        d = self.design
        for m, (ra, _) in enumerate(self.rules):
            if ra[0] != "low":
                continue
            k = ra[1]
            cols = self.attach[k]
            jac[m] = 0.0
            if cols.size == 0:
                continue
            v = x[cols]
            i_lo, i_hi = cols[int(np.argmin(v))], cols[int(np.argmax(v))]
            if self.min_housing[k] > v.max() - v.min():
                for e in (0, 1):
                    jac[m, e, :, i_lo] += 0.5 * d.directions[k]
                    jac[m, e, :, i_hi] += 0.5 * d.directions[k]
            else:
                jac[m, 0, :, i_lo] = d.directions[k]
                jac[m, 1, :, i_hi] = d.directions[k]
        return jac

    def volume(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``(V, J)`` body volumes of the parts with end centres ``A, B (V, N, 3)``."""
        vol = capsule_volume(self.radius, np.linalg.norm(B - A, axis=-1))  # (V, N)
        out = np.zeros((A.shape[0], self.structure.joint_count))
        for m in range(self.count):
            out[:, self.body[m]] += vol[:, m]
        return out

    def parts(self, x: npt.ArrayLike) -> Parts:
        A, B = self.ends(x)
        return Parts(A[0], B[0], self.radius, self.body, self.kind, self.name, self.on_line,
                     self.volume(A, B)[0])

    # -- checked pairs --------------------------------------------------------------------
    def _pairs_of(self) -> None:
        parent = self.design.topology.joint_parent
        kind = np.array(self.kind)
        axial = (kind == "housing") | (kind == "palm")
        i, j = np.triu_indices(self.count, k=1)
        bi, bj = self.body[i], self.body[j]
        keep = bi != bj
        # An axial part and the body its line turns in; axial parts of two bodies mounted in one.
        keep &= ~(axial[i] & (parent[bi] == bj))
        keep &= ~(axial[j] & (parent[bj] == bi))
        keep &= ~(axial[i] & axial[j] & (parent[bi] == parent[bj]))
        self.pair_index = np.stack([i[keep], j[keep]], axis=-1)
        # Joined at joint c: an end of each on line c (non-axial parts there: links and fingers).
        joined = []  # (pair, side, end on the line, joint)
        for m, (x, y) in enumerate(self.pair_index):
            lx, ly = self.on_line[x], self.on_line[y]
            for c in set(lx[lx >= 0]) & set(ly[ly >= 0]):
                joined.append((m, 0, int(np.flatnonzero(lx == c)[0]), int(c)))
                joined.append((m, 1, int(np.flatnonzero(ly == c)[0]), int(c)))
        self._joined = np.array(joined, dtype=int).reshape(-1, 4)

    def pairs(self, A: np.ndarray, B: np.ndarray) -> Pairs:
        """The checked pairs and their stretches for end centres ``A, B (V, N, 3)``: a part joined
        to another at joint ``c`` is cut where its surface leaves the housing's (module docstring)."""
        V, K = A.shape[0], self.pair_index.shape[0]
        span = np.zeros((V, K, 2, 2))
        span[..., 1] = 1.0
        active = np.ones((V, K), dtype=bool)
        if self._joined.size:
            m, side, end, c = self._joined.T
            part = self.pair_index[m, side]
            a, b = A[:, part], B[:, part]  # (V, Q, 3)
            e, o = np.where((end == 0)[None, :, None], a, b), np.where((end == 0)[None, :, None], b, a)
            v = o - e
            length = np.linalg.norm(v, axis=-1)
            u = v / np.where(length > 0.0, length, 1.0)[..., None]
            sin = np.linalg.norm(np.cross(u, self.design.directions[c][None]), axis=-1)
            rho = self.housing_radius[c] + self.radius[part]
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = np.where((sin > 0.0) & (length > 0.0), rho / (sin * length), np.inf)
            empty = lam >= 1.0 - _EMPTY
            lam = np.minimum(lam, 1.0)
            for q in range(m.size):
                if end[q] == 0:
                    span[:, m[q], side[q], 0] = np.maximum(span[:, m[q], side[q], 0], lam[:, q])
                else:
                    span[:, m[q], side[q], 1] = np.minimum(span[:, m[q], side[q], 1], 1.0 - lam[:, q])
                active[:, m[q]] &= ~empty[:, q]
        return Pairs(self.pair_index, span, active)


def embodiment_parts(design: Design, emb: Embodiment, bends: bool = False) -> tuple[Builder, Parts, Pairs]:
    """The builder, parts and checked pairs (the active ones, with their stretches) of one embodiment."""
    b = Builder(design, emb.radii, emb.min_housing, bends, emb.housing)
    parts = b.parts(emb.vector(bends))
    pr = b.pairs(parts.a[None], parts.b[None])
    keep = pr.active[0]
    return b, parts, Pairs(pr.index[keep], pr.span[0][keep], np.ones(int(keep.sum()), bool))
