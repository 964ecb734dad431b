"""``binary-hands bench embody``: the embodiment search against the combinatorial search of rational-linkages.

On the designs of the built-in examples (every candidate of ``paper``, the first of each other
example by synth rank, or ``--examples``), both searches run from the default (common-normal)
embodiment in the same process, on the same parts, checked pairs and batched distance code
(:mod:`embody.baseline`), the baseline for ``--baseline-seconds`` (at least the search's own time).
Each records the best embodiment it holds over time; afterwards (untimed, for both alike) each
held embodiment is certified over the whole motion (:func:`embody.sweep.certify`). Reported per
design: the seconds to the first embodiment with a certified positive clearance (``None``: none
within the budget), the certified clearance each holds when the faster one stops (equal time),
and the ratio of the times to the first collision-free embodiment (a baseline that found none is
counted at its whole budget: the ratio is then a lower bound). The last line is one JSON object.
"""

from __future__ import annotations

import json
import time

import numpy as np

__all__ = ["bench_embody", "main"]


def _designs(names):
    from binary_hands import examples
    from embody.model import design_of
    from synth.solve import solve_task
    from synth.task import task_from_dict

    for name in names:
        ex = examples.get(name)
        task = task_from_dict(ex.task(), f"example {name}")
        c = solve_task(task).candidates
        rows = range(c.count) if name == "paper" else range(min(1, c.count))
        for r in rows:
            d = design_of(task.topology, c.axes[r], c.angles[r], task.reference_poses, task.poses, task.length_scale)
            yield name, int(c.ids[r]), ex.unit, d


def _certified_times(design, start, trace) -> list[tuple[float, float]]:
    """``(seconds, certified clearance)`` of every embodiment a search held, in time order."""
    from embody.parts import embodiment_parts
    from embody.sweep import certify

    out = []
    for t, x, _ in trace:
        e = start.with_vector(x, False)
        _, parts, pairs = embodiment_parts(design, e)
        out.append((t, certify(design, parts, pairs, e.t_in).clearance))
    return out


def _first(held) -> float | None:
    return next((t for t, c in held if c > 0), None)


def _at(held, when: float) -> float | None:
    got = [c for t, c in held if t <= when]
    return got[-1] if got else None


def bench_embody(names=None, baseline_seconds: float = 30.0) -> dict:
    from embody.baseline import combinatorial
    from embody.model import Radii, default_embodiment
    from embody.search import SearchOptions, search
    from hands_kernel.numbers import unit_factor

    names = names or ["paper", "hand4", "pruned", "rr", "hand8"]
    rows = []
    for name, cid, unit, d in _designs(names):
        start = default_embodiment(d, Radii.relative(d.scale))
        opt = SearchOptions()
        ours: list = []
        theirs: list = []
        t0, c0 = time.perf_counter(), time.process_time()
        res = search(d, start, opt, trace=ours)
        t_ours, cpu_ours = time.perf_counter() - t0, time.process_time() - c0
        base = combinatorial(d, start, opt, max(baseline_seconds, t_ours), trace=theirs)
        held_ours, held_theirs = _certified_times(d, start, ours), _certified_times(d, start, theirs)
        f_ours, f_theirs = _first(held_ours), _first(held_theirs)
        equal = min(t_ours, base.seconds)
        mm = 1e3 * unit_factor(unit)
        c_ours, c_theirs = _at(held_ours, equal), _at(held_theirs, equal)
        ratio = None
        if f_ours is not None:
            ratio = (f_theirs if f_theirs is not None else base.seconds) / max(f_ours, 1e-9)
        rows.append({
            "example": name, "id": cid, "search_seconds": t_ours, "search_cpu_seconds": cpu_ours,
            "baseline_seconds": base.seconds,
            "search_first_clear_s": f_ours, "baseline_first_clear_s": f_theirs,
            "ratio_first_clear": ratio, "ratio_is_lower_bound": f_ours is not None and f_theirs is None,
            "equal_time_s": equal,
            "search_clearance_mm": None if c_ours is None else c_ours * mm,
            "baseline_clearance_mm": None if c_theirs is None else c_theirs * mm,
            "search_final_certified_mm": res.certificate.clearance * mm,
            "default_certified_mm": res.default_certificate.clearance * mm,
            "search_evaluations": res.evaluations, "baseline_evaluations": base.evaluations,
        })
    found = [r for r in rows if r["search_first_clear_s"] is not None]
    ratios = [r["ratio_first_clear"] for r in found]
    return {"designs": rows, "baseline_budget_s": baseline_seconds,
            "median_ratio_first_clear": float(np.median(ratios)) if ratios else None,
            "search_found": len(found), "baseline_found": sum(r["baseline_first_clear_s"] is not None for r in rows),
            "median_search_seconds": float(np.median([r["search_seconds"] for r in rows])) if rows else None,
            "median_search_cpu_seconds": float(np.median([r["search_cpu_seconds"] for r in rows])) if rows else None}


def _fmt(v, spec=".3g") -> str:
    return "-" if v is None else format(v, spec)


def main(names=None, baseline_seconds: float = 30.0) -> int:
    res = bench_embody(names, baseline_seconds)
    print(f"embodiment search vs combinatorial baseline (baseline budget {baseline_seconds:g} s per design)")
    print(f"{'design':>10} {'default mm':>10} {'ours s':>7} {'cpu s':>6} {'first s':>8} {'base 1st s':>10} "
          f"{'ratio':>7} {'ours mm':>8} {'base mm':>8}  (clearances at equal time)")
    for r in res["designs"]:
        ratio = _fmt(r["ratio_first_clear"], ".1f") + (">" if r["ratio_is_lower_bound"] else "")
        print(f"{r['example'] + '/' + str(r['id']):>10} {_fmt(r['default_certified_mm'], '.2f'):>10} "
              f"{r['search_seconds']:7.2f} {r['search_cpu_seconds']:6.2f} {_fmt(r['search_first_clear_s'], '.2f'):>8} "
              f"{_fmt(r['baseline_first_clear_s'], '.2f'):>10} {ratio:>7} {_fmt(r['search_clearance_mm'], '.2f'):>8} "
              f"{_fmt(r['baseline_clearance_mm'], '.2f'):>8}")
    print(f"found collision-free: search {res['search_found']} of {len(res['designs'])}, baseline "
          f"{res['baseline_found']}; median ratio to the first {_fmt(res['median_ratio_first_clear'], '.1f')}; "
          f"median search time {_fmt(res['median_search_seconds'], '.2f')} s per design "
          f"({_fmt(res['median_search_cpu_seconds'], '.2f')} s of CPU time: one core, whatever the load)")
    print(json.dumps(res))
    return 0
