"""Ranking metrics of candidate designs (Section 8.1): they depend on the axes and angles only.

Every metric takes candidates ``axes (n, J, 6)`` and ``angles (n, M, J)`` (and the task) and
returns ``(n,)``. "Consecutive axes" are a joint and the previous joint on its path to the root
(:attr:`Topology.joint_parent`); their common normal is the link between them.

==========================  =========  ==============================================================
metric                      better     meaning
==========================  =========  ==============================================================
``size``                    lower      diagonal of the bounding box of the link feet (common-normal
                                       feet of consecutive axes) and the position-1 fingertip points
``max_link_length``         lower      largest common-normal distance between consecutive axes
``total_link_length``       lower      sum of those distances
``max_offset``              lower      largest spread, along one axis, of the feet on it (the
                                       Denavit-Hartenberg offsets; the fingertip point's projection
                                       counts as a foot on the last joint of its branch)
``max_angle_range``         lower      largest range of one joint's angle over the task positions
``min_singular_value``      higher     smallest singular value of any fingertip's Jacobian at any
                                       task position, columns ``(s, s0 / L)`` of the moved axes
                                       (``L`` = task length scale): distance to singularity
``sensitivity``             lower      expected largest axis movement ``max(d / L, angle)`` per unit
                                       of task-pose noise (:mod:`synth.sensitivity`); computed only
                                       when asked for on its own (``--rank-by sensitivity``), NaN in
                                       a call computing several metrics: it re-solves the hand
                                       ``12 b M`` times
``tolerance_p95``           lower      largest fingertip-position p95 (relative to ``L``) of a
                                       manufacturing-tolerance run (``validate tolerance``, its
                                       ``tolerance.json``); not a ``--rank-by`` metric, as it needs
                                       MuJoCo and a run: :func:`tolerance_p95`
==========================  =========  ==============================================================

``size``, the link metrics, ``max_offset`` and ``max_angle_range`` are monotone: a design's value
is at least the value of any of its sub-designs (a max, a sum of non-negative terms, or a
bounding box of a superset). That is what lets ``--top K`` stream a hand too large to
materialise and stop early (:mod:`synth.solve`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from synth import dq, lines
from synth.kinematics import moved_axes
from synth.links import joint_pairs, link_geometry
from synth.topology import Topology

if TYPE_CHECKING:  # for annotations only
    from synth.task import Task

__all__ = ["Metric", "METRICS", "compute_metrics", "DEFAULT_METRIC", "tolerance_p95", "TOLERANCE_METRIC"]


@dataclass(frozen=True)
class Metric:
    name: str
    higher_is_better: bool
    #: How a design's value bounds from below by its two sub-designs' values: ``"max"`` (the
    #: larger of the two), ``"sum"`` (their sum), or ``None`` (no bound: cannot be streamed).
    bound: str | None
    description: str
    func: Callable
    #: Computed only when requested alone (see the table): too slow to come along with the others.
    on_request: bool = False

    @property
    def monotone(self) -> bool:
        return self.bound is not None

    def sort_key(self, values: np.ndarray) -> np.ndarray:
        """Ascending key: the best candidate first; NaN last."""
        v = -values if self.higher_is_better else values
        return np.where(np.isnan(v), np.inf, v)


def _link_geometry(topology: Topology, axes, cache=None):
    if cache is not None and "links" in cache:
        return cache["links"]
    out = (*link_geometry(topology, axes), *joint_pairs(topology))
    if cache is not None:
        cache["links"] = out
    return out


def _tip_points(task):
    t, _ = dq.to_position_quaternion(task.reference_poses)
    return t  # (b, 3)


def _size(topology, axes, angles, task, cache=None):
    ca, cb, _, _, _ = _link_geometry(topology, axes, cache)
    tip = _tip_points(task)
    n = axes.shape[0]
    span = np.empty((n, 3))
    for c in range(3):
        pts = np.concatenate([ca[c], cb[c], np.broadcast_to(tip[:, c, None], (tip.shape[0], n))], axis=0)
        span[:, c] = np.nanmax(pts, axis=0) - np.nanmin(pts, axis=0)
    return np.linalg.norm(span, axis=-1)


def _max_link(topology, axes, angles, task, cache=None):
    _, _, d, _, _ = _link_geometry(topology, axes, cache)
    return np.nanmax(d, axis=1, initial=0.0) if d.shape[1] else np.zeros(axes.shape[0])


def _total_link(topology, axes, angles, task, cache=None):
    _, _, d, _, _ = _link_geometry(topology, axes, cache)
    return np.nansum(d, axis=1)


def _max_offset(topology, axes, angles, task, cache=None):
    ca, cb, _, p, k = _link_geometry(topology, axes, cache)
    n, J = axes.shape[:2]
    feet: list[list[np.ndarray]] = [[] for _ in range(J)]  # each foot (3, n)
    for i in range(k.size):
        feet[p[i]].append(ca[:, i])
        feet[k[i]].append(cb[:, i])
    tips = _tip_points(task)
    for i, br in enumerate(topology.branches):
        if br:
            feet[br[-1]].append(np.broadcast_to(tips[i][:, None], (3, n)))
    out = np.zeros(n)
    for j in range(J):
        if len(feet[j]) < 2:
            continue
        s = axes[:, j, :3]
        s0, s1, s2 = s[:, 0], s[:, 1], s[:, 2]
        u = np.stack([f[0] * s0 + f[1] * s1 + f[2] * s2 for f in feet[j]], axis=1)
        out = np.fmax(out, np.nanmax(u, axis=1) - np.nanmin(u, axis=1))
    return out


def _max_angle_range(topology, axes, angles, task, cache=None):
    r = np.nanmax(angles, axis=1) - np.nanmin(angles, axis=1)
    return np.nanmax(r, axis=1, initial=0.0) if r.shape[1] else np.zeros(axes.shape[0])


def _min_singular_value(topology, axes, angles, task, cache=None, chunk: int = 4096):
    n = axes.shape[0]
    out = np.empty(n)
    L = task.length_scale
    for s in range(0, n, chunk):
        ax = axes[s:s + chunk]
        m = moved_axes(topology, ax[:, None], angles[s:s + chunk])  # (c, M, J, 6)
        m = np.concatenate([m[..., :3], m[..., 3:] / L], axis=-1)
        worst = np.full(ax.shape[0], np.inf)
        finite = np.all(np.isfinite(m), axis=(1, 2, 3))  # failed candidates carry NaN lines
        for br in topology.branches:
            if not br:
                continue
            Jac = np.swapaxes(m[finite][:, :, list(br), :], -1, -2)  # (c, M, 6, nb)
            sv = np.linalg.svd(Jac, compute_uv=False)
            worst[finite] = np.minimum(worst[finite], sv[..., -1].min(axis=1))
        worst[~finite] = np.nan
        out[s:s + chunk] = worst
    return out


def _sensitivity(topology, axes, angles, task, cache=None):
    from synth.sensitivity import axis_sensitivity, sensitivity_metric

    sens = axis_sensitivity(task)
    values = sensitivity_metric(sens)
    # The candidates given are rows of the same deterministic solve: find each by its exact axes.
    row_of = {sens.axes[r].tobytes(): r for r in range(sens.axes.shape[0])}
    out = np.full(axes.shape[0], np.nan)
    for n in range(axes.shape[0]):
        r = row_of.get(np.ascontiguousarray(axes[n], dtype=np.float64).tobytes())
        if r is None and np.all(np.isfinite(axes[n])):
            d, a = lines.same_line_error(sens.axes, axes[n][None])
            r = int(np.nanargmin(np.fmax(d / task.length_scale, a).max(axis=1)))
        if r is not None:
            out[n] = values[r]
    return out


METRICS: dict[str, Metric] = {
    m.name: m
    for m in (
        Metric("size", False, "max", "bounding-box diagonal of link feet and fingertips", _size),
        Metric("max_link_length", False, "max", "largest common normal between consecutive axes", _max_link),
        Metric("total_link_length", False, "sum", "sum of common normals between consecutive axes", _total_link),
        Metric("max_offset", False, "max", "largest spread of feet along one axis", _max_offset),
        Metric("max_angle_range", False, "max", "largest joint angle range over the task", _max_angle_range),
        Metric("min_singular_value", True, None, "smallest fingertip-Jacobian singular value (distance to singularity)",
               _min_singular_value),
        Metric("sensitivity", False, None, "largest axis movement per unit of task-pose noise", _sensitivity,
               on_request=True),
    )
}

#: Name of the ranking by a tolerance run (:func:`tolerance_p95`).
TOLERANCE_METRIC = "tolerance_p95"


def tolerance_p95(report: dict, ids: Iterable[int]) -> np.ndarray:
    """``tolerance_p95`` ``(n,)`` of candidates ``ids`` from a ``tolerance.json`` report (NaN: not analysed)."""
    by_id = {int(e["id"]): float(e["p95_position_relative"]) for e in report.get("candidates", [])}
    return np.array([by_id.get(int(i), np.nan) for i in ids], dtype=float)

DEFAULT_METRIC = "size"


#: Candidates per block: the common normals of one block (~4,000 x 31 pairs) stay in cache
#: and are shared by all the metrics that need them.
BLOCK = 4096


def compute_metrics(topology: Topology, axes: np.ndarray, angles: np.ndarray, task: Task,
                    names: Sequence[str] | None = None, links=None) -> dict[str, np.ndarray]:
    """Metrics ``name -> (n,)`` for candidates ``axes (n, J, 6)``, ``angles (n, M, J)``.

    An ``on_request`` metric is computed only when it is the one name asked for; otherwise NaN.
    ``links``: the candidates' link geometry ``(ca, cb, d)`` where already known
    (:func:`synth.links.link_geometry`; at most :data:`BLOCK` candidates, one block).
    """
    import warnings

    names = list(METRICS) if names is None else list(names)
    n = axes.shape[0]
    alone = len(names) == 1
    out = {nm: np.empty(n) for nm in names}
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: failed candidates, NaN metric
        if links is not None and n > BLOCK:
            raise ValueError(f"compute_metrics: given links for {n} candidates, more than one block ({BLOCK})")
        for s in range(0, n, BLOCK):
            cache: dict = {}
            if links is not None:
                cache["links"] = (*links, *joint_pairs(topology))
            a, g = axes[s:s + BLOCK], angles[s:s + BLOCK]
            for nm in names:
                if METRICS[nm].on_request and not alone:
                    out[nm][s:s + BLOCK] = np.nan
                    continue
                out[nm][s:s + BLOCK] = METRICS[nm].func(topology, a, g, task, cache)
    return out
