"""What a recording logs besides the motion: each failure at the frame where it happens, and the
contacts and clearance of ``physics.json``, on the replay's frames (both writers use them).

The replay's frames (the trace's) and the frames ``physics.json`` counts in differ: the collision
sweep has ``physics_frames_per_segment`` frames per segment between task positions, the
embodiment's certificate ``embodiment_frames_per_segment`` (both in the run's metadata, from
``physics.json``'s ``settings``). A frame ``f`` of either is the phase ``1 + f / n`` (task
position 1 at phase 1), and is logged at the replay frame of the nearest phase.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from validate.recording.prepare import PreparedCandidate
from validate.verdicts import Problem, actuation_problems, collision_problems

__all__ = ["Event", "failure_events", "contact_events", "replay_frame"]


@dataclass(frozen=True)
class Event:
    """A failure to log: at replay frame ``frame``, of ``check``, one line ``message``."""

    frame: int
    check: str
    message: str


def _meta_float(meta: dict, key: str) -> float | None:
    v = meta.get(key)
    try:
        x = float(json.loads(v)) if isinstance(v, str) else float(v) if v is not None else None
    except (TypeError, ValueError):
        return None
    return x if x is not None and math.isfinite(x) else None


def replay_frame(c: PreparedCandidate, phase: float) -> int:
    """The replay frame nearest to ``phase`` (1 at task position 1)."""
    gap = np.abs(np.asarray(c.trace.phase, np.float64) - phase)
    return int(np.nanargmin(gap)) if np.any(np.isfinite(gap)) else 0


def _frame_of(c: PreparedCandidate, p: Problem, meta: dict) -> int:
    if p.frame is None:
        return 0  # physics.json records no moment: the start of the motion
    if p.frames == "task_position":
        return int(c.task_position_frames[min(max(p.frame - 1, 0), len(c.task_position_frames) - 1)])
    n = _meta_float(meta, f"{p.frames}_frames_per_segment")
    return replay_frame(c, 1.0 + p.frame / n) if n else 0


def _kinematic(c: PreparedCandidate, meta: dict) -> list[Event]:
    tr = c.trace
    tp, tr_ = _meta_float(meta, "tolerance_position"), _meta_float(meta, "tolerance_orientation")
    out = []
    if tp is not None and tr_ is not None:
        pe, oe = np.asarray(tr.position_error, float), np.asarray(tr.orientation_error, float)
        for m in range(pe.shape[0]):
            for i, name in enumerate(c.fingertip_names):
                if not (pe[m, i] <= tp and oe[m, i] <= tr_):  # NaN (not reached) fails too
                    out.append(Event(int(c.task_position_frames[m]), "kinematic",
                                     f"{c.name}: fingertip {i + 1} ({name}) at task position {m + 1}: position error "
                                     f"{pe[m, i]:.3e} {c.unit} (tol {tp:.3g}), orientation error {oe[m, i]:.3e} rad "
                                     f"(tol {tr_:.3g})"))
    motion = (c.validation or {}).get("motion") or {}
    if motion and motion.get("passed") is False:
        out.append(Event(0, "kinematic", f"{c.name}: motion: continuous {motion.get('continuous')}, largest joint "
                                         f"step {motion.get('max_joint_step')} rad"))
    if not out and not tr.passed:
        out.append(Event(0, "kinematic", f"{c.name}: failed the replay (the recording holds no tolerance)"))
    return out


def failure_events(c: PreparedCandidate, meta: dict) -> list[Event]:
    """Every failure of ``c``: the task residuals beyond the run's tolerance (metadata
    ``tolerance_position`` in task units, ``tolerance_orientation``), the smooth motion, and its
    ``physics.json`` entry's collision and actuation problems (:mod:`validate.verdicts`), in frame order."""
    out = _kinematic(c, meta)
    ph = c.physics
    if ph is not None and "embodiment" in ph and "drive" in ph:
        tol = {"position": _meta_float(meta, "physics_tolerance_position") or math.inf,
               "orientation": _meta_float(meta, "physics_tolerance_orientation") or math.inf}
        for p in collision_problems(ph) + actuation_problems(ph, tol):
            out.append(Event(_frame_of(c, p, meta), p.check, f"{c.name}: {p.check}: {p.message}"))
    return sorted(out, key=lambda e: e.frame)


def contact_events(c: PreparedCandidate, meta: dict) -> list[tuple[int, dict[str, Any]]]:
    """``(replay frame, message)`` of every contact frame of ``physics.json`` (the first with its
    geoms and depth) and of the embodiment's closest approach (its parts and certified clearance;
    metres), in frame order. Nothing without a physics entry."""
    ph = c.physics
    if ph is None or "contact_frames" not in ph:
        return []
    n = _meta_float(meta, "physics_frames_per_segment")
    out: list[dict[str, Any]] = []
    fc = ph.get("first_contact") or {}
    for f in ph["contact_frames"]:
        first = fc.get("frame") == f
        out.append({"kind": "first_contact" if first else "contact", "physics_frame": int(f),
                    "frames_per_segment": n, "parts": list(fc["geoms"]) if first else None,
                    "depth": float(fc["depth"]) if first else None, "clearance": None})
    emb = ph.get("embodiment")
    ne = _meta_float(meta, "embodiment_frames_per_segment")
    if emb:
        out.append({"kind": "closest_approach", "physics_frame": int(emb["frame"]), "frames_per_segment": ne,
                    "parts": list(emb["closest_parts"]), "depth": None,
                    "clearance": float(emb["certified_clearance"])})
    events = []
    for msg in out:
        per = msg["frames_per_segment"]
        phase = 1.0 + int(msg["physics_frame"]) / float(per) if per else None
        msg["phase"] = phase
        events.append((replay_frame(c, phase) if phase is not None else 0, msg))
    return sorted(events, key=lambda e: e[0])
