"""``sweep-summary.json``: the table aggregated over a spec's tasks (:func:`summarize`).

Besides counts per verdict and topology, the summary measures, for every task with noisy copies,
how far the best design's joint axes move per unit of noise, beside the first-order prediction
of :mod:`synth.sensitivity`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from binary_hands.sweep.spec import Job, SweepSpec, one_line
from binary_hands.sweep.table import finite
from hands_kernel.errors import InputError
from hands_kernel.numbers import ACCEPT_RELATIVE
from synth import lines
from synth.task import task_from_dict

__all__ = ["summarize", "predicted_movement", "SUMMARY"]

SUMMARY = "sweep-summary.json"


def _stats(values):
    v = [x for x in values if x is not None]
    if not v:
        return None
    return {"mean": float(np.mean(v)), "max": float(np.max(v)), "min": float(np.min(v))}


def predicted_movement(base: Job | None, rec: dict | None, noise: dict, dist, ang) -> dict:
    """First-order prediction (:mod:`synth.sensitivity`) of the best design's mean axis movement
    beside the measured one; ``{"error": ...}`` where it cannot be made."""
    from synth.sensitivity import axis_sensitivity, predict_movement

    if base is None or not rec or not rec.get("best"):
        return {"error": "the unperturbed task has no best design"}
    try:
        task = task_from_dict(base.task, base.source)
        sens = axis_sensitivity(task, ids=[int(rec["best"]["id"])])
    except InputError as exc:
        return {"error": one_line(exc)}
    d, a = lines.same_line_error(sens.axes[0], np.asarray(rec["best"]["axes"], float))
    # The table's design must be the one synth solves for that id (it is, unless the pipeline differs).
    if max(float(d.max()) / task.length_scale, float(a.max())) > ACCEPT_RELATIVE:
        return {"error": f"candidate {rec['best']['id']} of the table is not synth's design of that id"}
    pd, pa = predict_movement(sens, noise["sigma_position"], noise["sigma_rotation"])
    out = {"axis_distance_mean": float(pd[0]), "axis_angle_mean": float(pa[0]),
           "measured_over_predicted_distance": float(dist["mean"] / pd[0]) if dist and pd[0] > 0 else None,
           "measured_over_predicted_angle": float(ang["mean"] / pa[0]) if ang and pa[0] > 0 else None}
    return out


def summarize(spec: SweepSpec, records: dict[str, dict]) -> dict:
    """Aggregate the table over ``spec``'s jobs.

    For every unperturbed task with noisy copies, ``perturbation`` reports the best design's
    axis movement: for each copy the stored candidate nearest to the unperturbed rank-0 design
    (:func:`binary_hands.sweep.worker.match_design`), its largest joint-axis distance (task units) and angle (radians),
    mean/max over copies, how often the nearest design was not rank 0, and the movement per
    unit of noise (``distance_per_sigma_position`` = mean distance / ``sigma_position``,
    ``angle_per_sigma_rotation`` = mean angle / ``sigma_rotation``; both noise kinds move both,
    so these are sensitivities for the given mix, null where that sigma is 0), and ``predicted``:
    the first-order prediction of the mean movements from the unperturbed task
    (:func:`predicted_movement`) with the measured-over-predicted ratios (1 in the small-noise limit).
    """
    rows = [records[j.hash] for j in spec.jobs if j.hash in records]
    ok = [r for r in rows if r.get("status") == "ok"]
    passed = [r for r in ok if r.get("verdict") == "passed"]
    worst_pos = max(ok, key=lambda r: (r.get("worst") or {}).get("position") or -1.0, default=None)
    worst_ori = max(ok, key=lambda r: (r.get("worst") or {}).get("orientation") or -1.0, default=None)
    topo: dict[str, dict[str, Any]] = {}
    for r in rows:
        t = topo.setdefault(r["topology"], {"tasks": 0, "passed": 0, "failed": 0, "errors": 0, "candidates": []})
        t["tasks"] += 1
        if r.get("status") != "ok":
            t["errors"] += 1
        elif r.get("verdict") == "passed":
            t["passed"] += 1
        else:
            t["failed"] += 1
        if r.get("candidates") is not None:
            t["candidates"].append(r["candidates"])
    for t in topo.values():
        t["candidates"] = _stats(t["candidates"])
    pert = []
    jobs_by_hash = {j.hash: j for j in spec.jobs}
    children: dict[str, list[dict]] = {}
    for j in spec.jobs:
        if j.kind == "perturbed" and j.base_hash is not None and j.hash in records:
            children.setdefault(j.base_hash, []).append(records[j.hash])
    for bh, kids in children.items():
        base = jobs_by_hash.get(bh)
        matches = [k["match"] for k in kids if k.get("match") and "axis_distance" in k["match"]]
        noise = kids[0]["noise"]
        dist = _stats([m["axis_distance"] for m in matches])
        ang = _stats([m["axis_angle"] for m in matches])
        pert.append({
            "base": base.name if base else bh, "base_hash": bh, "sigma_position": noise["sigma_position"],
            "sigma_rotation": noise["sigma_rotation"], "copies": len(kids), "matched": len(matches),
            "rank_changed": sum(1 for m in matches if m["rank_changed"]),
            "axis_distance": dist, "axis_angle": ang,
            "distance_per_sigma_position": (dist["mean"] / noise["sigma_position"]
                                            if dist and noise["sigma_position"] > 0 else None),
            "angle_per_sigma_rotation": (ang["mean"] / noise["sigma_rotation"]
                                         if ang and noise["sigma_rotation"] > 0 else None),
            "predicted": predicted_movement(base, records.get(bh), noise, dist, ang),
        })
    return finite({
        "spec": spec.path, "spec_hash": spec.spec_hash, "tasks": len(spec.jobs), "done": len(rows),
        "missing": len(spec.jobs) - len(rows), "passed": len(passed), "failed": len(ok) - len(passed),
        "errors": len(rows) - len(ok), "duplicates_skipped": list(spec.duplicates),
        "seconds": _stats([r.get("seconds") for r in rows]),
        "worst_position": None if worst_pos is None or not worst_pos.get("worst") else
            {"task": worst_pos["name"], "value": worst_pos["worst"]["position"]},
        "worst_orientation": None if worst_ori is None or not worst_ori.get("worst") else
            {"task": worst_ori["name"], "value": worst_ori["worst"]["orientation"]},
        "by_topology": topo,
        "errors_list": [{"task": r["name"], "error": r.get("error")} for r in rows if r.get("status") != "ok"],
        "perturbation": pert,
    })

