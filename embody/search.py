"""The search for the embodiment that keeps every checked pair of parts farthest apart along the motion.

The objective is the smallest clearance over every checked pair (:meth:`embody.parts.Builder.pairs`)
at every time of the motion: a max-min problem in the embodiment's parameters
(:class:`embody.model.Embodiment`), with plateaus wherever one part sweeps through another (the
smallest distance is then zero for every small change). Three moves, while the time budget lasts:

1. **Screening.** Seeded random embodiments within the search space are evaluated in batches on a
   coarse sweep (a few frames per segment); the best ones become starts.
2. **Coordinate scans.** For the pair that is worst now, each parameter it depends on is scanned
   over its whole range (a batch of embodiments that differ in that parameter only), and the
   value that raises the smallest clearance over every pair most is kept: a global move along one
   axis, which steps over a plateau that no small change leaves.
3. **Sequential linear programming** (the classical method for minimax): the pairs and times
   within reach of the minimum are linearised, each close pair at its time of closest approach
   between frames (:func:`embody.sweep.closest_approach`; a sampled minimum of a sweep that passes
   through a part has no gradient towards avoiding it), and a linear program finds the step inside
   a trust region that raises the smallest linearised clearance most; it is kept if the true
   smallest clearance rose.

The best embodiment is then certified over the whole motion (:func:`embody.sweep.certify`). A
contact the certificate finds between the sweep's frames adds that time to the sweep and the
search goes on, so the clearance reported is a proved lower bound, never a sample.

Search space: every attachment within ``reach`` (length scales) of its default position along its
line; bend points (``bends``) within the same distance of their straight link's midpoint; the
limits on link length (``max_link_length``) and total volume (``max_volume``).

Budget and determinism. The search stops after ``work`` pair distances (every checked pair at
every frame of every embodiment it sweeps counts one): a count, not seconds, so the same design,
options and seed give the same embodiment on any machine and at any load. A ``time_budget``
(seconds) may stop it earlier; the result then depends on the machine's speed, and says so
(:attr:`SearchResult.stopped_by`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from embody.capsules import segment_distance
from embody.model import Design, Embodiment
from embody.parts import Builder, Pairs, Parts, embodiment_parts
from embody.sweep import APPROACH_EVALUATIONS, DEFAULT_FRAMES, Certificate, Sweep, certify, closest_approach

__all__ = ["SearchOptions", "SearchResult", "search", "DEFAULT_REACH", "DEFAULT_WORK"]

#: How far an attachment may move from its default along its line, in length scales (about the
#: hand's half span): far enough to move a link from a common normal's foot to the far end of a
#: neighbouring finger's stretch of the axis.
DEFAULT_REACH = 1.0
#: Pair distances per design: about two seconds of one core for a 4-fingertip hand (3 million at
#: ~0.7 us each with the sweep's bookkeeping, measured by ``binary-hands bench embody``): the same
#: count for any hand.
DEFAULT_WORK = 3_000_000
#: One forward kinematics of the hand at a batch of times (:meth:`embody.sweep.Sweep.at`), in pair
#: distances of the same cost: about 1.8 ms against 1.7 us a pair distance in the batched sweep,
#: measured on the paper example (the budget stays a count, the same on every machine).
_KINEMATICS_WORK = 1000
#: Frames per segment of the screening sweep and of the coordinate scans.
_SCREEN_FRAMES, _SCAN_FRAMES = 8, 20
#: Random embodiments screened per batch, and the best kept as starts.
_SCREEN_BATCH, _STARTS = 256, 4
#: Values of a parameter tried by one coordinate scan (across its whole range).
_SCAN_VALUES = 25
#: Pairs and times within this much (length scales) of the smallest clearance enter each linear
#: program: the ones a step of the trust region's size can make the smallest.
_ACTIVE = 0.02
_MAX_ACTIVE = 400
#: Close pairs followed to their time of closest approach in each linearisation.
_MAX_CLOSE = 24
#: Trust region: start, largest and smallest step (length scales, max norm); linear programs per
#: polish.
_RHO0, _RHO_MAX, _RHO_MIN = 0.05, 0.25, 1e-4
_SLP_STEPS = 25


@dataclass(frozen=True)
class SearchOptions:
    """``reach`` (length scales), ``bends``, ``max_link_length`` and ``max_volume`` (task units,
    ``None``: no limit), ``work`` (pair distances), ``time_budget`` (seconds, ``None``: none),
    ``seed``, ``frames`` per segment of the sweep."""

    reach: float = DEFAULT_REACH
    bends: bool = False
    max_link_length: float | None = None
    max_volume: float | None = None
    work: int = DEFAULT_WORK
    time_budget: float | None = None
    seed: int = 0
    frames: int = DEFAULT_FRAMES


@dataclass(frozen=True, eq=False)
class SearchResult:
    """The best embodiment found, its parts and certificate, the default's certificate, and the
    work done: ``evaluations`` (embodiments swept), ``work`` (pair distances), ``seconds``,
    ``first_clear`` (seconds to the first embodiment whose sampled clearance was positive;
    ``None``: none was), ``stopped_by`` (``"work"`` or ``"time"``)."""

    embodiment: Embodiment
    parts: Parts
    pairs: Pairs
    certificate: Certificate
    default_certificate: Certificate
    evaluations: int
    work: int
    seconds: float
    first_clear: float | None
    stopped_by: str


@dataclass(frozen=True, eq=False)
class _Value:
    """One embodiment measured exactly: its smallest clearance ``value``, parts and pairs, the
    ``grid (F, K)`` of the full sweep, and the close pairs ``close (S,)`` at their times of closest
    approach ``phase (S,)`` with their clearances ``close_value (S,)``."""

    value: float
    parts: Parts
    pairs: Pairs
    grid: np.ndarray
    close: np.ndarray
    phase: np.ndarray
    close_value: np.ndarray


class _Problem:
    def __init__(self, design: Design, start: Embodiment, opt: SearchOptions, t0: float):
        self.design, self.start, self.opt, self.t0 = design, start, opt, t0
        self.L = design.scale
        st = start
        if opt.bends and not np.all(np.isfinite(st.bend)):
            # Straight links as bent ones: the bend at each link's midpoint.
            d = design
            from embody.model import structure

            s = structure(d.topology)
            mid = 0.5 * (d.point(s.link_parent, st.t_out) + d.point(s.link_child, st.t_in))
            st = Embodiment(st.t_out, st.t_in, st.t_tip, mid, st.radii, st.min_housing, st.name, st.housing)
        self.start = st
        self.builder = Builder(design, st.radii, st.min_housing, opt.bends, st.housing)
        self.x0 = st.vector(opt.bends)
        R = opt.reach * self.L
        self.lo, self.hi = self.x0 - R, self.x0 + R
        self.sweep = Sweep.of(design, opt.frames)
        self.scan_sweep = Sweep.of(design, _SCAN_FRAMES)
        self.screen_sweep = Sweep.of(design, _SCREEN_FRAMES)
        self.evaluations = 0
        self.work = 0
        self.first_clear: float | None = None
        self.best_seen = -np.inf
        self.trace: list | None = None
        self.deadline = np.inf if opt.time_budget is None else t0 + opt.time_budget
        self.stopped_by = "work"

    def exhausted(self) -> bool:
        if self.work >= self.opt.work:
            return True
        if time.perf_counter() >= self.deadline:
            self.stopped_by = "time"
            return True
        return False

    def embodiment(self, x) -> Embodiment:
        return self.start.with_vector(x, self.opt.bends, name="searched")

    # -- batched evaluation -------------------------------------------------------------------
    def batch(self, X: np.ndarray, sweep: Sweep, which: np.ndarray | None = None) -> np.ndarray:
        """``(V, F, K')`` clearances of embodiments ``X (V, n)`` at the sweep's frames, for the
        checked pairs ``which`` (default all; ``inf`` for a pair inactive there, ``-inf`` for an
        embodiment that breaks a limit)."""
        b = self.builder
        A, B = b.ends(X)  # (V, N, 3)
        pr = b.pairs(A, B)
        k = np.arange(pr.count) if which is None else np.asarray(which, int)
        i, j = pr.index[k, 0], pr.index[k, 1]
        used = np.unique(np.concatenate([i, j]))
        at = np.full(b.count, -1)
        at[used] = np.arange(used.size)
        R, t = sweep.R[:, b.body[used]], sweep.t[:, b.body[used]]  # (F, U, 3, 3), (F, U, 3)
        Aw = np.einsum("fuij,vuj->vfui", R, A[:, used]) + t[None]
        Bw = np.einsum("fuij,vuj->vfui", R, B[:, used]) + t[None]
        sp = pr.span[:, k][:, None]  # (V, 1, K', 2, 2)
        Ai, Bi, Aj, Bj = Aw[:, :, at[i]], Bw[:, :, at[i]], Aw[:, :, at[j]], Bw[:, :, at[j]]
        di, dj = Bi - Ai, Bj - Aj
        d = segment_distance(Ai + sp[..., 0, 0, None] * di, Ai + sp[..., 0, 1, None] * di,
                             Aj + sp[..., 1, 0, None] * dj, Aj + sp[..., 1, 1, None] * dj).distance
        C = d - (b.radius[i] + b.radius[j])
        C = np.where(pr.active[:, None, k], C, np.inf)
        self.evaluations += X.shape[0]
        self.work += C.size
        bad = ~self._within_limits(A, B)
        if bad.any():
            C[bad] = -np.inf
        return C

    def batch_min(self, X: np.ndarray, sweep: Sweep, which: np.ndarray | None = None) -> np.ndarray:
        """``(V,)`` smallest clearance of each embodiment of ``X`` on the sweep (pairs ``which``), in
        chunks of about two million pair distances (memory stays bounded for any hand)."""
        K = self.builder.pair_index.shape[0] if which is None else len(which)
        chunk = max(1, int(2_000_000 // max(sweep.frames * K, 1)))
        out = np.empty(X.shape[0])
        for a in range(0, X.shape[0], chunk):
            C = self.batch(X[a:a + chunk], sweep, which)
            out[a:a + chunk] = C.reshape(C.shape[0], -1).min(axis=1, initial=np.inf)
        return out

    def _within_limits(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        o, b = self.opt, self.builder
        ok = np.ones(A.shape[0], dtype=bool)
        if o.max_link_length is not None:
            link = np.array([k == "link" for k in b.kind])
            if link.any():
                ok &= np.linalg.norm(B - A, axis=-1)[:, link].max(axis=1) <= o.max_link_length
        if o.max_volume is not None:
            ok &= b.volume(A, B).sum(axis=1) <= o.max_volume
        return ok

    def note(self, x: np.ndarray, value: float) -> None:
        if value > 0 and self.first_clear is None:
            self.first_clear = time.perf_counter() - self.t0
        if value > self.best_seen:
            self.best_seen = value
            if self.trace is not None:
                self.trace.append((time.perf_counter() - self.t0, x.copy(), value))

    # -- one embodiment, exactly ------------------------------------------------------------
    def value(self, x: np.ndarray) -> _Value:
        """The smallest clearance of ``x`` on the full sweep, with each close pair followed to its
        closest approach (:class:`_Value`)."""
        parts = self.builder.parts(x)
        pr = self.builder.pairs(parts.a[None], parts.b[None])
        keep = pr.active[0]
        pairs = Pairs(pr.index[keep], pr.span[0][keep], np.ones(int(keep.sum()), bool))
        C = self.sweep.clearance(parts, pairs)
        self.evaluations += 1
        # the closest approaches below are forward kinematics at a few times each: charged as
        # pair distances of the same cost, so a hand with few pairs cannot make the budget endless
        self.work += C.size + APPROACH_EVALUATIONS * _KINEMATICS_WORK
        if not self._within_limits(parts.a[None], parts.b[None])[0]:
            return _Value(-np.inf, parts, pairs, C, np.zeros(0, int), np.zeros(0), np.zeros(0))
        low = C.min(axis=0)
        close = np.argsort(low)[:_MAX_CLOSE]
        xs, vals = closest_approach(self.design, parts, pairs, close, self.sweep.phase, np.argmin(C[:, close], axis=0))
        v = float(min(C.min(initial=np.inf), vals.min(initial=np.inf)))
        self.note(x, v)
        return _Value(v, parts, pairs, C, close, xs, vals)

    # -- moves ----------------------------------------------------------------------------
    def scan(self, x: np.ndarray, ev: _Value):
        """The best coordinate move for the worst pair's parameters (module docstring), or ``None``.

        A scan of one parameter measures only the pairs with a part that moves with it (its
        links, fingers and palm, and the housings of the lines it attaches on); the others keep
        their clearance, measured once for all scans."""
        b = self.builder
        k = ev.close[int(np.argmin(ev.close_value))] if ev.close.size else 0
        jac = b.jacobian(x)
        cols = np.flatnonzero(np.any(jac[ev.pairs.index[k]] != 0.0, axis=(0, 1, 2)))
        base = self.batch(x[None], self.scan_sweep)[0]  # (F, K) at the scan frames
        _, coef = b._linear
        best, move = ev.value, None
        for col in cols:
            moves = np.any(coef[..., col] != 0.0, axis=(1, 2))
            moves |= np.array([r[0][0] == "low" and col in b.attach[r[0][1]] for r in b.rules])
            hit = moves[b.pair_index[:, 0]] | moves[b.pair_index[:, 1]]
            rest = float(base[:, ~hit].min(initial=np.inf))
            if rest <= best:
                continue  # no value of this parameter lifts the pairs it does not move
            X = np.repeat(x[None], _SCAN_VALUES, axis=0)
            X[:, col] = np.linspace(self.lo[col], self.hi[col], _SCAN_VALUES)
            v = np.minimum(self.batch_min(X, self.scan_sweep, np.flatnonzero(hit)), rest)
            m = int(np.argmax(v))
            if v[m] > best:
                best, move = float(v[m]), X[m]
        return move

    def polish(self, x: np.ndarray, ev: _Value) -> tuple[np.ndarray, _Value]:
        """Sequential linear programming from ``x`` (module docstring)."""
        from scipy.optimize import linprog

        rho = _RHO0 * self.L
        for _ in range(_SLP_STEPS):
            if rho < _RHO_MIN * self.L or self.exhausted() or not np.isfinite(ev.value):
                break
            rows, vals = self._linearised(x, ev)
            n = x.size
            bounds = [(max(self.lo[m] - x[m], -rho), min(self.hi[m] - x[m], rho)) for m in range(n)] + [(None, None)]
            A_ub = np.concatenate([-rows, np.ones((len(rows), 1))], 1)
            res = linprog(np.concatenate([np.zeros(n), [-1.0]]), A_ub=A_ub, b_ub=vals, bounds=bounds, method="highs")
            if res.status != 0:
                rho *= 0.5
                continue
            x1 = np.clip(x + res.x[:n], self.lo, self.hi)
            ev1 = self.value(x1)
            if ev1.value > ev.value:
                x, ev = x1, ev1
                rho = min(rho * 1.5, _RHO_MAX * self.L)
            else:
                rho *= 0.5
        return x, ev

    def _linearised(self, x, ev: _Value):
        jac = self.builder.jacobian(x)
        flat = ev.grid.reshape(-1)
        cand = np.flatnonzero(flat <= ev.value + _ACTIVE * self.L)
        if cand.size > _MAX_ACTIVE:
            cand = cand[np.argsort(flat[cand])[:_MAX_ACTIVE]]
        f, k = np.unravel_index(cand, ev.grid.shape)
        A, B = self.sweep.ends(ev.parts)
        G = [_gradients(ev.parts, ev.pairs, jac, self.sweep.R[f], A[f], B[f], k)]
        vals = [flat[cand]]
        if ev.close.size:
            near = Sweep.at(self.design, ev.phase)
            nA, nB = near.ends(ev.parts)
            s = np.arange(ev.close.size)
            G.append(_gradients(ev.parts, ev.pairs, jac, near.R[s], nA[s], nB[s], ev.close))
            vals.append(ev.close_value)
        return np.concatenate(G), np.concatenate(vals)


def _gradients(parts: Parts, pairs: Pairs, jac: np.ndarray, R, A, B, k) -> np.ndarray:
    """``(S, n)``: gradients of the clearances of pairs ``k (S,)`` with the bodies' rotations
    ``R (S, J, 3, 3)`` and the parts' end centres ``A, B (S, N, 3)`` of each constraint; ``jac`` the
    parts' end derivatives at task position 1 (:meth:`Builder.jacobian`)."""
    i, j = pairs.index[k, 0], pairs.index[k, 1]
    sp = pairs.span[k]
    s = np.arange(k.size)
    ends = []
    for side, part in ((0, i), (1, j)):
        a, b = A[s, part], B[s, part]
        lam0, lam1 = sp[:, side, 0, None], sp[:, side, 1, None]
        ends.append((a + lam0 * (b - a), a + lam1 * (b - a)))
    g = segment_distance(ends[0][0], ends[0][1], ends[1][0], ends[1][1]).gradient()
    out = np.zeros((k.size, jac.shape[-1]))
    for side, part in ((0, i), (1, j)):
        Rb = R[s, parts.body[part]]  # (S, 3, 3)
        Ja = np.einsum("sij,sjn->sin", Rb, jac[part, 0])
        Jb = np.einsum("sij,sjn->sin", Rb, jac[part, 1])
        lam0, lam1 = sp[:, side, 0, None, None], sp[:, side, 1, None, None]
        out += np.einsum("si,sin->sn", g[2 * side], (1.0 - lam0) * Ja + lam0 * Jb)
        out += np.einsum("si,sin->sn", g[2 * side + 1], (1.0 - lam1) * Ja + lam1 * Jb)
    return out


def _local(prob: _Problem, x: np.ndarray) -> tuple[np.ndarray, float]:
    """Coordinate scans until none helps, then the polish: ``(x, value)``."""
    ev = prob.value(x)
    while not prob.exhausted():
        move = prob.scan(x, ev)
        if move is None:
            break
        ev1 = prob.value(move)
        if not ev1.value > ev.value:
            break
        x, ev = move, ev1
    x, ev = prob.polish(x, ev)
    return x, ev.value


def search(design: Design, start: Embodiment, options: SearchOptions | None = None,
           trace: list | None = None) -> SearchResult:
    """The best embodiment of ``design`` found from ``start`` (the default embodiment) within the
    options' search space and budget (module docstring). ``trace``: a list that receives
    ``(seconds, parameter vector, smallest clearance)`` each time the best measured so far improves."""
    opt = SearchOptions() if options is None else options
    t0 = time.perf_counter()
    prob = _Problem(design, start, opt, t0)
    prob.trace = trace
    _, start_parts, start_pairs = embodiment_parts(design, start)
    default_cert = certify(design, start_parts, start_pairs, start.t_in, opt.frames)
    prob.note(prob.x0, default_cert.clearance)  # the start, certified: collision-free or not
    rng = np.random.default_rng(opt.seed)
    best_x, best = _local(prob, prob.x0.copy())
    while not prob.exhausted():
        X = prob.x0 + rng.uniform(-1.0, 1.0, (_SCREEN_BATCH, prob.x0.size)) * (prob.hi - prob.x0)
        score = prob.batch_min(X, prob.screen_sweep)
        for m in np.argsort(-score)[:_STARTS]:
            if prob.exhausted():
                break
            x, v = _local(prob, X[m])
            if v > best:
                best_x, best = x, v
    emb = prob.embodiment(best_x)
    _, parts, pairs = embodiment_parts(design, emb, opt.bends)
    cert = certify(design, parts, pairs, emb.t_in, opt.frames, sweep=prob.sweep)
    if default_cert.clearance >= cert.clearance:  # the default is the better one: keep it
        emb, parts, pairs, cert = start, start_parts, start_pairs, default_cert
    return SearchResult(emb, parts, pairs, cert, default_cert, prob.evaluations, prob.work, time.perf_counter() - t0,
                        prob.first_clear, prob.stopped_by)
