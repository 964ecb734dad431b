"""``python -m synth bench rr|hand``: throughput of the RR solver and of whole-hand synthesis.

Each benchmark measures its baseline in the same run and prints figures and ratios; the last
line is one JSON object with the figures.

- ``rr``: the closed-form batched solver (:func:`synth.rr.solve_rr`, verification included) on
  random ground-truth problems (median of three timed runs after one warm-up run), against a
  numerical baseline: multistart Levenberg-Marquardt (``scipy.optimize.least_squares``) on the
  raw product-of-exponentials equations, with random starts until both real solutions are found
  (or ``--max-starts``).
- ``hand``: whole synthesis plus forward-kinematics verification of every candidate for
  ``s = 1..4`` and ``s = 5 --top 100``, each in a fresh process so that its peak memory (max
  RSS) is its own; the baseline is the same synthesis without shared sub-solutions (one RR
  problem per candidate and stage), measured for ``s <= 4``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import resource
import time

import numpy as np

from synth import lines
from synth.groundtruth import random_lines
from synth.rr import rr_forward, solve_rr

__all__ = ["bench_rr", "bench_hand", "run"]


def _problems(n: int, seed: int):
    rng = np.random.default_rng(seed)
    S = random_lines(rng, (n, 2))
    ang = rng.uniform(-2.0, 2.0, size=(n, 2, 2))
    return S, ang, rr_forward(S, ang[:, 0]), rr_forward(S, ang[:, 1])


def _numerical_rr(D2, D3, rng, max_starts: int, scale: float):
    """Multistart least squares on the POE equations: distinct solutions found, starts used."""
    from scipy.optimize import least_squares

    def unpack(x):
        d1, c1, d2, c2 = x[0:3], x[3:6], x[6:9], x[9:12]
        return lines.from_point_direction(np.stack([c1, c2]), np.stack([d1, d2])), x[12:16].reshape(2, 2)

    def residual(x):
        L, th = unpack(x)
        out = []
        for k, D in enumerate((D2, D3)):
            fk = rr_forward(L, th[k])
            sgn = 1.0 if np.dot(fk, D) >= 0 else -1.0
            out.append(fk - sgn * D)
        d1, c1, d2, c2 = x[0:3], x[3:6], x[6:9], x[9:12]
        out.append([np.dot(d1, d1) - 1.0, np.dot(d2, d2) - 1.0, np.dot(c1, d1) / scale, np.dot(c2, d2) / scale])
        return np.concatenate([np.ravel(o) for o in out])

    found: list[np.ndarray] = []
    for start in range(1, max_starts + 1):
        x0 = np.concatenate([rng.normal(size=3), rng.uniform(-10, 10, 3), rng.normal(size=3),
                             rng.uniform(-10, 10, 3), rng.uniform(-np.pi, np.pi, 4)])
        r = least_squares(residual, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=400)
        if np.max(np.abs(r.fun)) > 1e-9:
            continue
        L, _ = unpack(r.x)
        if not any(np.max(lines.same_line_error(L, f)[0]) < 1e-6 for f in found):
            found.append(L)
        if len(found) >= 2:
            return found, start
    return found, max_starts


def bench_rr(n: int = 100_000, baseline: int = 20, max_starts: int = 200, seed: int = 0) -> dict:
    S, ang, D2, D3 = _problems(n, seed)
    solve_rr(D2, D3)  # warm-up: first-touch page faults of the large temporaries
    times = []
    for _ in range(3):
        t = time.perf_counter()
        sol = solve_rr(D2, D3)
        times.append(time.perf_counter() - t)
    closed_s = float(np.median(times))
    ok = sol.status == 0
    d = np.stack([np.maximum(np.max(lines.same_line_error(sol.axes[:, j], S)[0], -1) / 10.0,
                             np.max(lines.same_line_error(sol.axes[:, j], S)[1], -1)) for j in range(2)], -1)
    both = ok & (np.abs(sol.axes[:, 0] - sol.axes[:, 1]).max(axis=(-1, -2)) > 1e-6)
    gt_found = np.min(d, axis=-1) < 1e-6
    rng = np.random.default_rng(seed + 1)
    t = time.perf_counter()
    starts, found_both = [], 0
    for i in range(baseline):
        found, used = _numerical_rr(D2[i], D3[i], rng, max_starts, 10.0)
        starts.append(used)
        found_both += len(found) >= 2
    base_s = time.perf_counter() - t
    out = {
        "problems": n,
        "closed_form_seconds": closed_s,
        "closed_form_runs_seconds": times,
        "closed_form_problems_per_second": n / closed_s,
        "closed_form_both_solutions": float(np.mean(both)),
        "closed_form_ground_truth_found": float(np.mean(gt_found)),
        "closed_form_status_ok": float(np.mean(ok)),
        "baseline_problems": baseline,
        "baseline_seconds": base_s,
        "baseline_problems_per_second": baseline / base_s,
        "baseline_both_solutions": found_both / baseline,
        "baseline_mean_starts": float(np.mean(starts)),
        "ratio": (n / closed_s) / (baseline / base_s),
    }
    return out


def _hand_case(args):
    s, top, seed = args
    from hands_kernel.numbers import ACCEPT_RELATIVE
    from synth.families import binary_hand
    from synth.groundtruth import ground_truth_task
    from synth.hand import HandSynthesis
    from synth.solve import solve_task
    from synth.stream import finish as _finish
    from synth.task import task_from_dict

    task = task_from_dict(ground_truth_task(binary_hand(s), seed)[0], f"<s={s}>")
    t = time.perf_counter()
    if top is None:
        hs = HandSynthesis(task)
        c = _finish(hs, hs.all_candidates(), ACCEPT_RELATIVE * task.length_scale, ACCEPT_RELATIVE)
        n, ok = c["ids"].shape[0], int(np.sum(c["status"] == 0))
        worst = float(c["residual_position"].max() / task.length_scale)
    else:
        r = solve_task(task, top=top)
        n, ok = r.summary["evaluated"], int(np.sum(r.candidates.status == 0))
        worst = float(r.candidates.max_position_error.max() / task.length_scale)
    seconds = time.perf_counter() - t
    return {"stages": s, "top": top, "seconds": seconds, "candidates": n, "verified": ok,
            "worst_relative_residual": worst,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _naive_case(args):
    """The same RR work without sharing: one problem per candidate and stage."""
    s, seed = args
    count = 2 ** (2 ** s)
    stages = 2 ** s  # 2^s - 1 splits + the wrist
    S, ang, D2, D3 = _problems(min(count * stages, 2_000_000), seed)
    t = time.perf_counter()
    solve_rr(D2, D3)
    return {"stages": s, "rr_problems": count * stages, "seconds": time.perf_counter() - t}


def bench_hand(max_stages: int = 4, with_s5: bool = True, seed: int = 0) -> dict:
    ctx = mp.get_context("spawn")
    cases = [(s, None, seed) for s in range(1, max_stages + 1)] + ([(5, 100, seed)] if with_s5 else [])
    results = []
    for case in cases:
        with ctx.Pool(1) as pool:
            results.append(pool.map(_hand_case, [case])[0])
    naive = []
    for s in range(1, min(max_stages, 4) + 1):
        with ctx.Pool(1) as pool:
            naive.append(pool.map(_naive_case, [(s, seed)])[0])
    return {"cases": results, "baseline_no_sharing": naive}


def run(args) -> int:
    """Run the ``rr`` or ``hand`` benchmark (``args.target``) and print its figures."""
    from hands_kernel.errors import InputError

    if args.target == "rr":
        if args.n < 1 or args.baseline < 1:
            raise InputError("-n and --baseline must be positive")
        r = bench_rr(args.n, args.baseline, args.max_starts)
        print(f"closed form : {r['problems']} problems in {r['closed_form_seconds']:.3f} s = "
              f"{r['closed_form_problems_per_second']:,.0f} verified problems/s; both real solutions in "
              f"{100 * r['closed_form_both_solutions']:.2f}%, ground truth among them in "
              f"{100 * r['closed_form_ground_truth_found']:.2f}%")
        print(f"baseline    : multistart least squares, {r['baseline_problems']} problems in "
              f"{r['baseline_seconds']:.2f} s = {r['baseline_problems_per_second']:.3g} problems/s; both solutions in "
              f"{100 * r['baseline_both_solutions']:.0f}% (mean {r['baseline_mean_starts']:.1f} starts)")
        print(f"ratio       : {r['ratio']:.3g}x")
        print(json.dumps(r))
        return 0
    r = bench_hand(args.max_stages, not args.no_s5)
    for c in r["cases"]:
        what = f"s = {c['stages']}" + (f" --top {c['top']}" if c["top"] else "")
        print(f"{what:<14} {c['candidates']:>9} candidates evaluated, {c['verified']} verified kept, "
              f"{c['seconds']:7.3f} s, peak RSS {c['peak_rss_mb']:7.1f} MB, "
              f"worst residual {c['worst_relative_residual']:.1e}")
    shared = {c["stages"]: c["seconds"] for c in r["cases"] if c["top"] is None}
    for b in r["baseline_no_sharing"]:
        s = b["stages"]
        ratio = b["seconds"] / shared[s] if s in shared else float("nan")
        print(f"s = {s} without sharing: {b['rr_problems']} RR problems alone take {b['seconds']:.3f} s "
              f"({ratio:.1f}x the whole shared synthesis with verification)")
        b["ratio_to_shared"] = ratio
    print(json.dumps(r))
    return 0
