"""What failed, in one line each, from a candidate's entry of ``physics.json``: the messages of
the JUnit reports (:mod:`validate.junit`) and the ``foxglove.Log`` messages of the recordings
(:mod:`validate.recording`), written in one place so that both say the same.

Each :class:`Problem` says where it happens when ``physics.json`` says so: ``frame`` on the
frames of the collision sweep (``frames="physics"``: ``settings.frames`` per segment), of the
embodiment's certificate (``frames="embodiment"``: ``settings.embodiment.frames`` per segment),
or a task position (``frames="task_position"``, from 1); ``None`` where the file records no moment
(a joint that saturates somewhere along the motion, a catalogue with no actuator strong enough).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Problem", "collision_problems", "actuation_problems", "mm", "frame_ranges"]


@dataclass(frozen=True)
class Problem:
    check: str  # "collision" | "actuation"
    message: str
    frame: int | None = None
    frames: str | None = None  # "physics" | "embodiment" | "task_position"


def mm(x: float) -> str:
    return f"{x * 1e3:.3g} mm"


def frame_ranges(frames, shown: int = 12) -> str:
    """``[0, 1, 2, 5, 6]`` -> ``0-2, 5-6``: the frames of contact, as runs."""
    runs: list[list[int]] = []
    for f in frames:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:shown])
    return text + (f", ... ({len(runs) - shown} more)" if len(runs) > shown else "")


def collision_problems(c: dict) -> list[Problem]:
    """The certified clearance of the embodiment (``embodiment``) and MuJoCo's contacts."""
    emb = c["embodiment"]
    out = []
    if emb["certified_clearance"] <= 0:
        out.append(Problem("collision", f"{emb['closest_parts'][0]} and {emb['closest_parts'][1]} intersect at frame "
                                        f"{emb['frame']} (certified clearance {mm(emb['certified_clearance'])})",
                           int(emb["frame"]), "embodiment"))
    fc = c.get("first_contact")
    if c["self_collision"] and fc:
        out.append(Problem("collision", f"MuJoCo contact at frame {fc['frame']} between {fc['geoms'][0]} and "
                                        f"{fc['geoms'][1]} (depth {mm(fc['depth'])}); contact frames "
                                        f"{frame_ranges(c['contact_frames'])}", int(fc["frame"]), "physics"))
    elif c["self_collision"]:
        first = c["contact_frames"][0] if c["contact_frames"] else None
        out.append(Problem("collision", f"MuJoCo contact at frames {frame_ranges(c['contact_frames'])}", first,
                           "physics" if first is not None else None))
    if "self_collision" in c["failures"] and not out:
        pair = " and ".join(c.get("closest") or []) or "unnamed parts"
        out.append(Problem("collision", f"self-collision: closest {pair} (clearance {mm(c['min_clearance'])})"))
    return out


def actuation_problems(c: dict, tol: dict) -> list[Problem]:
    """Drivable, saturated servos, force limits and the tracking error against ``tol``
    (``physics.json``'s ``tolerance``: metres and radians)."""
    d = c["drive"]
    out = []
    if not d["drivable"]:
        out.append(Problem("actuation", f"not drivable: {d['message']}"))
    if c["saturated"]:
        out.append(Problem("actuation", "servo(s) at their stall torque while tracking: "
                           + ", ".join(f"joint j{j}" for j in c["saturated"])))
    tp, tr = float(tol.get("position", np.inf)), float(tol.get("orientation", np.inf))
    for m, t in enumerate(c["tracking_error"]):
        p, r = max(t["position"], default=0.0), max(t["orientation"], default=0.0)
        if p > tp or r > tr:
            i = int(np.argmax(t["position"])) if p > tp else int(np.argmax(t["orientation"]))
            out.append(Problem("actuation", f"tracking error at task position {m + 1}, fingertip {i + 1}: {mm(p)} / "
                                            f"{r:.3g} rad (tolerance {mm(tp)} / {tr:.3g} rad)", m + 1, "task_position"))
    if "tracking" in c["failures"] and not any(p.message.startswith("tracking") for p in out):
        out.append(Problem("actuation", f"tracking error beyond the tolerance (path error {mm(c['path_error'])})"))
    over = [j for j, (f, lim) in enumerate(zip(c["peak_actuator_force"], c["force_limit"])) if f > lim]
    if "force_limit" in c["failures"] and over:
        out.append(Problem("actuation", "force limit exceeded: " + ", ".join(
            f"joint j{j} {c['peak_actuator_force'][j]:.3g} N m of {c['force_limit'][j]:.3g}" for j in over)))
    left = [f for f in c["failures"] if f in ("not_drivable", "force_limit", "tracking")]
    if left and not out:  # a failure physics.json names without the figures above
        out.append(Problem("actuation", "failed: " + ", ".join(left)))
    return out
