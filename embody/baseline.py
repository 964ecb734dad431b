"""The combinatorial embodiment search of the rational-linkages package, on a tree: the benchmark's baseline.

rational-linkages (for single closed loops) designs collision-free links after Li, Nawratil, Rist
and Hensel (2020): it starts from the shortest polyline through one point per joint axis, then
shifts every point along its axis by one of ``{-k, 0, +k}`` (all ``3^n`` combinations), keeps the
best and halves ``k``; then it splits each point in two along its axis (the incoming and the
outgoing link apart by ``+-k``, all ``2^(2n)`` patterns). Here on a tree, with the same parts,
the same checked pairs and the same batched distance code as :mod:`embody.search` (so the two are
compared on the search method alone): one point per line carries every attachment on it (the
incoming link, the outgoing links and the finger); split, the incoming link's end and the outgoing
attachments move apart.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from embody.model import Design, Embodiment, structure
from embody.search import SearchOptions, _Problem

__all__ = ["BaselineResult", "combinatorial", "shortest_polyline"]

#: The first round's shift, in length scales; halved each round.
_K0 = 0.25
#: Combinations evaluated per batch.
_BATCH = 243


@dataclass(frozen=True, eq=False)
class BaselineResult:
    """The best embodiment found, its smallest clearance on the sweep, the seconds to the first
    collision-free one (``None``: none), the embodiments evaluated and the seconds spent."""

    embodiment: Embodiment
    clearance: float
    first_clear: float | None
    evaluations: int
    seconds: float


def shortest_polyline(design: Design) -> np.ndarray:
    """``(J,)``: one point per line (its parameter) minimising the total length of the links between
    consecutive lines and of the fingers to their fingertips (convex: a sum of norms of affine maps)."""
    from scipy.optimize import minimize

    st = structure(design.topology)
    J = st.joint_count

    def length(t):
        P = design.point(np.arange(J), t)
        links = np.linalg.norm(P[st.link_parent] - P[st.link_child], axis=-1).sum()
        fingers = np.linalg.norm(P[st.finger_joint] - design.tips[st.finger_tip], axis=-1).sum()
        return float(links + fingers)

    return np.asarray(minimize(length, np.zeros(J), method="Nelder-Mead" if J < 3 else "L-BFGS-B").x, float)


def _vectors(st, t_in_pt: np.ndarray, t_out_pt: np.ndarray, bends_n: int) -> np.ndarray:
    """Parameter vectors ``(V, n)`` for the points of the incoming ``t_in_pt (V, J)`` and outgoing
    ``t_out_pt (V, J)`` attachments of every line."""
    parts = [t_out_pt[:, st.link_parent], t_in_pt[:, st.link_child], t_out_pt[:, st.finger_joint]]
    if bends_n:
        parts.append(np.zeros((t_in_pt.shape[0], bends_n)))
    return np.concatenate(parts, axis=1)


def combinatorial(design: Design, start: Embodiment, options: SearchOptions, time_limit: float,
                  rounds: int = 4, trace: list | None = None) -> BaselineResult:
    """The baseline search (module docstring) for at most ``time_limit`` seconds; ``trace`` as
    :func:`embody.search.search`'s."""
    t0 = time.perf_counter()
    opt = SearchOptions(reach=options.reach, frames=options.frames, work=10**18)
    prob = _Problem(design, start, opt, t0)
    st = structure(design.topology)
    J = st.joint_count
    centre = shortest_polyline(design)
    best_t, best_v, first = centre.copy(), -np.inf, None
    evaluations = 0

    def evaluate(t_in_pt, t_out_pt):
        nonlocal best_v, best_t, first, evaluations
        X = _vectors(st, t_in_pt, t_out_pt, 0)
        v = prob.batch_min(X, prob.scan_sweep)
        evaluations += len(X)
        m = int(np.argmax(v))
        if v[m] > best_v:
            best_v = float(v[m])
            best_t = (t_in_pt[m].copy(), t_out_pt[m].copy())
            if trace is not None:
                trace.append((time.perf_counter() - t0, X[m].copy(), best_v))
        if first is None and v[m] > 0:
            first = time.perf_counter() - t0
        return time.perf_counter() - t0 < time_limit

    k = _K0 * design.scale
    centre_in = centre_out = centre
    for _ in range(rounds):  # one point per axis, every point shifted by -k, 0 or +k
        go = True
        for batch in _batches(itertools.product((-1.0, 0.0, 1.0), repeat=J)):
            T = centre + k * np.array(batch)
            if not (go := evaluate(T, T)):
                break
        if not go:
            break
        centre_in, centre_out = best_t if isinstance(best_t, tuple) else (best_t, best_t)
        centre = centre_in
        k *= 0.5
    if time.perf_counter() - t0 < time_limit:  # each point split in two: incoming and outgoing apart
        for batch in _batches(itertools.product((-1.0, 1.0), repeat=2 * J)):
            s = np.array(batch)
            if not evaluate(centre_in + k * s[:, :J], centre_out + k * s[:, J:]):
                break
    t_in_pt, t_out_pt = best_t if isinstance(best_t, tuple) else (best_t, best_t)
    x = _vectors(st, t_in_pt[None], t_out_pt[None], 0)[0]
    emb = start.with_vector(x, False, name="combinatorial")
    return BaselineResult(emb, best_v, first, evaluations, time.perf_counter() - t0)


def _batches(it, size: int = _BATCH):
    chunk = []
    for item in it:
        chunk.append(item)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk
