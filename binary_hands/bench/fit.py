"""``binary-hands bench fit``: the seeded fit of M > 3 tasks against least squares from random
starts.

Tasks: exactly reachable ``M``-position tasks (forward kinematics of a random ground-truth hand,
:func:`synth.groundtruth.ground_truth_task`), ``--tasks`` of each of ``s = 1`` and ``s = 2``.

- Seeded (:func:`synth.fit.fit_task`, ``--triples``): every exact design of the chosen triples,
  its IK at the other positions, then the least squares.
- Baseline (the ArtTreeKS approach): the same least squares (:func:`synth.fit.fit_from_start`)
  from random starts: random lines through points in the task's box, random angles in
  ``(-pi, pi]``; ``--starts`` per task (default: as many as the seeded fit has seeds, ``2^(2^s)``).

Per method: the share of tasks whose ground truth is reached (a solution within 1e-6 of it,
every joint line, relative distance and angle), distinct exact solutions found (residual at
most 1e-9 relative, merged as in :mod:`synth.fit`), seconds, and seconds per solution found:
:data:`PER_SOLUTION` (the total seconds over the distinct ground-truth-equivalent solutions
found, i.e. over the tasks whose ground truth was reached; an exactly reachable ``M = 5`` task is
overdetermined, so its ground truth is generically its only exact solution).
Targets (issue 15): seeded share >= 99 %, seconds per solution at least 10x below the baseline's.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from hands_kernel.numbers import ACCEPT_RELATIVE
from synth import lines
from synth.fit import MERGE_TOLERANCE, fit_from_start, fit_task
from synth.groundtruth import ground_truth_task
from synth.kinematics import fingertip_errors
from synth.task import task_from_dict

__all__ = ["add_arguments", "bench_fit", "run"]

#: A solution reaches the task exactly at this relative residual (the acceptance tolerance).
EXACT = ACCEPT_RELATIVE
#: Ground truth recovered: every joint line within this (the acceptance of issue 15).
RECOVERED = 1e-6
PER_SOLUTION = ("seconds per solution = total seconds / distinct ground-truth-equivalent "
                "solutions found (at most one per task: the tasks whose ground truth was reached)")
HANDS = {1: "2-(1,1)", 2: "2-(1-(1,1),1-(1,1))"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tasks", type=int, default=100, help="tasks per hand size (default 100)")
    p.add_argument("--positions", type=int, default=5, help="positions per fingertip M (default 5)")
    p.add_argument("--stages", default="1,2", help="hand sizes s, comma-separated (default 1,2)")
    p.add_argument("--starts", type=int, default=None,
                   help="baseline random starts per task "
                        "(default: the seeded fit's seed count, 2^(2^s))")
    p.add_argument("--triples", default="spread",
                   help="seed triples of the seeded fit (default spread)")
    p.add_argument("--bench-seed", type=int, default=0, help="seed of the first task (default 0)")


def _distinct(axes_list, L) -> list:
    kept: list = []
    for a in axes_list:
        if not any(_same(a, k, L) for k in kept):
            kept.append(a)
    return kept


def _same(a, b, L) -> bool:
    d, ang = lines.same_line_error(a, b)
    return bool(np.all(np.maximum(d / L, ang) <= MERGE_TOLERANCE))


def _hits(axes, gt, L) -> bool:
    d, a = lines.same_line_error(axes, gt)
    return bool(np.max(np.maximum(d / L, a)) <= RECOVERED)


def bench_fit(stages=(1, 2), tasks: int = 100, positions: int = 5, starts: int | None = None,
              triples: str = "spread", seed: int = 0) -> dict:
    sizes: dict[str, dict[str, Any]] = {}
    out: dict[str, Any] = {"positions": positions, "tasks_per_size": tasks, "triples": triples,
                           "definition": PER_SOLUTION, "sizes": sizes}
    for s in stages:
        topo = HANDS[s]
        n_start = starts if starts is not None else 2 ** (2 ** s)
        rec: dict[str, Any] = {
            "seeded": {"recovered": 0, "solutions": 0, "seconds": 0.0},
            "baseline": {"recovered": 0, "solutions": 0, "seconds": 0.0,
                         "starts_per_task": n_start}}
        for t in range(tasks):
            data, gt_axes, _ = ground_truth_task(topo, seed=seed + t, positions=positions)
            task = task_from_dict(data)
            L = task.length_scale
            t0 = time.perf_counter()
            fr = fit_task(task, triples)
            rec["seeded"]["seconds"] += time.perf_counter() - t0
            exact = [fr.axes[i] for i in np.flatnonzero(fr.max_residual <= EXACT)]
            rec["seeded"]["solutions"] += len(_distinct(exact, L))
            rec["seeded"]["recovered"] += int(any(_hits(a, gt_axes, L) for a in exact))
            rng = np.random.default_rng(10_000 + seed + t)
            J = task.topology.joint_count
            centroid = dq_centroid(task)
            t0 = time.perf_counter()
            found = []
            for _ in range(n_start):
                d = rng.normal(size=(J, 3))
                c = centroid + rng.uniform(-L, L, size=(J, 3))
                ax0 = lines.from_point_direction(c, d)
                ang0 = np.zeros((positions, J))
                ang0[1:] = rng.uniform(-np.pi, np.pi, size=(positions - 1, J))
                ax, ang, _ = fit_from_start(task, ax0, ang0)
                pe, re = fingertip_errors(task.topology, ax[None], ang[None], task.poses,
                                          task.reference_poses)
                if max(float(pe.max()) / L, float(re.max())) <= EXACT:
                    found.append(ax)
            rec["baseline"]["seconds"] += time.perf_counter() - t0
            uniq = _distinct(found, L)
            rec["baseline"]["solutions"] += len(uniq)
            rec["baseline"]["recovered"] += int(any(_hits(a, gt_axes, L) for a in uniq))
        for k in ("seeded", "baseline"):
            r = rec[k]
            r["share"] = r["recovered"] / tasks
            r["seconds_per_solution"] = (r["seconds"] / r["recovered"] if r["recovered"]
                                         else float("inf"))
        sb, ss = rec["baseline"]["seconds_per_solution"], rec["seeded"]["seconds_per_solution"]
        rec["speedup_per_solution"] = sb / ss if ss > 0 else float("inf")
        rec["targets_met"] = bool(rec["seeded"]["share"] >= 0.99
                                  and rec["speedup_per_solution"] >= 10.0)
        sizes[f"s{s}"] = rec
    out["targets_met"] = all(r["targets_met"] for r in sizes.values())
    return out


def dq_centroid(task) -> np.ndarray:
    from synth import dq

    t, _ = dq.to_position_quaternion(task.poses)
    return t.reshape(-1, 3).mean(axis=0)


def run(args: argparse.Namespace) -> int:
    from hands_kernel.errors import InputError

    try:
        stages = tuple(int(x) for x in str(args.stages).split(","))
    except ValueError:
        raise InputError(f"--stages {args.stages!r}: expected sizes like 1,2") from None
    bad = [s for s in stages if s not in HANDS]
    if bad:
        raise InputError(f"--stages {args.stages!r}: sizes {', '.join(map(str, HANDS))} only")
    if args.tasks < 1:
        raise InputError(f"--tasks {args.tasks}: must be at least 1")
    if args.positions < 4:
        raise InputError(f"--positions {args.positions}: the fit is for tasks with more than "
                         f"3 positions")
    if args.starts is not None and args.starts < 1:
        raise InputError(f"--starts {args.starts}: must be at least 1")
    res = bench_fit(stages, args.tasks, args.positions, args.starts, args.triples, args.bench_seed)
    print(PER_SOLUTION)
    for name, r in res["sizes"].items():
        sd, bl = r["seeded"], r["baseline"]
        print(f"{name}, M = {res['positions']}, {res['tasks_per_size']} exact tasks:")
        print(f"  seeded fit ({res['triples']}): ground truth in {100 * sd['share']:.1f} %, "
              f"{sd['solutions']} distinct exact solutions, {sd['seconds']:.2f} s, "
              f"{sd['seconds_per_solution']:.3g} s per solution")
        print(f"  random starts ({bl['starts_per_task']} per task): ground truth in "
              f"{100 * bl['share']:.1f} %, "
              f"{bl['solutions']} distinct exact solutions, {bl['seconds']:.2f} s, "
              f"{bl['seconds_per_solution']:.3g} s per solution")
        print(f"  seconds per solution: {r['speedup_per_solution']:.3g}x fewer seeded; "
              f"targets (>= 99 %, >= 10x) {'met' if r['targets_met'] else 'NOT met'}")
    print(json.dumps(res))
    return 0
