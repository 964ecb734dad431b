"""The hand a run's checks built, read back for the CAD: design, embodiment, actuators, simulation model.

:func:`built_hand` takes one candidate of a run and returns the :class:`Hand` that ``physics`` built
and certified, or, without a physics check, the one ``embody`` certified:

- the embodiment is ``embodiment.json``'s chosen one (:func:`embody.files.load_embodiments`); a run
  without that file is refused (run ``binary-hands embody RUN`` first);
- where ``physics.json`` holds the candidate, its actuators are ``drive.joints[].actuator`` (looked
  up in the catalogue the check used) and the housings are grown to hold them
  (:func:`drive.mounts.mounted_embodiment`), as physics builds them. Where physics searched the
  embodiment again for the actuators' housings (``embodiment.searched_again_for_the_actuators``),
  the embodiment it built is not in ``embodiment.json``: its parameters are read back from the
  capsules of ``models/sim_<id>.xml`` (:func:`recover_embodiment`), and the parts they give are
  checked against every capsule of that file (to ``1e-9 L``; a file that does not match is refused);
- without ``physics.json`` the hand is passive (no actuators, no pockets).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from embody.model import Design, Embodiment, design_of
from embody.parts import Parts, embodiment_parts
from hands_kernel.errors import InputError
from hands_kernel.numbers import unit_factor

__all__ = ["Hand", "built_hand", "recover_embodiment", "physics_entries"]


@dataclass(frozen=True, eq=False)
class Hand:
    """One candidate as built: ``design`` (task units), ``embodiment`` (housings grown to the
    actuators), its ``parts`` (task units, world frame at task position 1), ``actuators`` (one per
    joint, ``None`` entries without; ``None``: passive), ``unit`` (metres per task unit), ``density``
    (kg/m^3, the simulation's), ``source`` (where the embodiment was read from), ``bends``."""

    id: int
    design: Design
    embodiment: Embodiment
    parts: Parts
    actuators: tuple | None
    unit: float
    density: float
    source: str
    bends: bool
    axes: np.ndarray
    angles: np.ndarray
    #: physics.json's ``drive.hand_mass_kg`` (the simulated hand, actuators included), ``None`` without
    physics_mass: float | None = None


def physics_entries(run: Any) -> tuple[dict, dict]:
    """``({id: physics.json candidate entry}, settings)`` (``({}, {})`` without physics.json)."""
    import os

    if not os.path.lexists(run.dir / "physics.json"):
        return {}, {}
    data = run.dir.read_json("physics.json", "physics report")
    where = run.dir / "physics.json"
    if not isinstance(data, dict) or not isinstance(data.get("candidates"), list):
        raise InputError(f"{where}: not a physics report of this tool (no 'candidates' list)")
    settings: dict = data["settings"] if isinstance(data.get("settings"), dict) else {}
    if settings.get("task_hash") not in (None, run.task.content_hash):
        raise InputError(f"{where}: is the physics report of another task")
    out = {}
    for n, c in enumerate(data["candidates"]):
        if not isinstance(c, dict) or not isinstance(c.get("id"), int) or isinstance(c.get("id"), bool):
            raise InputError(f"{where}: candidates[{n}]: expected an object with an integer 'id'")
        out[c["id"]] = c
    return out, settings


def _actuators(entry: dict, settings: dict, joints: int, where: str) -> tuple:
    from drive.catalogue import load_catalogue

    drive: dict = settings["drive"] if isinstance(settings.get("drive"), dict) else {}
    cat_path = None if drive.get("catalogue", "built-in") == "built-in" else settings.get("catalogue")
    catalogue = load_catalogue(cat_path)
    rows = (entry.get("drive") or {}).get("joints") if isinstance(entry.get("drive"), dict) else None
    if not isinstance(rows, list) or len(rows) != joints:
        raise InputError(f"{where}: drive.joints: expected {joints} joints with their actuators")
    out: list = [None] * joints
    for n, row in enumerate(rows):
        if not isinstance(row, dict) or not isinstance(row.get("joint"), int) or not 0 <= row["joint"] < joints:
            raise InputError(f"{where}: drive.joints[{n}]: expected a joint index and an actuator name")
        name = row.get("actuator")
        if name is not None:
            out[row["joint"]] = catalogue.get(str(name), f"{where}: drive.joints[{n}].actuator")
    return tuple(out)


def _capsules_of(xml_text: str, path: str) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """``{part name: (a, b, radius)}`` (metres) of a simulation model's collision capsules."""
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise InputError(f"{path}: not a readable MJCF file ({exc})") from None
    out = {}
    for g in root.iter("geom"):
        if g.get("class") != "collision":
            continue
        size = float(g.get("size", "nan").split()[0])
        if g.get("type") == "sphere":
            p = np.array([float(x) for x in g.get("pos", "").split()])
            out[g.get("name", "")] = (p, p, size)
        else:
            v = np.array([float(x) for x in g.get("fromto", "").split()])
            out[g.get("name", "")] = (v[:3], v[3:], size)
    return out


def recover_embodiment(design: Design, emb: Embodiment, xml_text: str, unit: float, bends: bool,
                       path: str) -> Embodiment:
    """The embodiment whose parts are the collision capsules of the simulation model ``xml_text``
    (``emb``: one with the same radii and topology, whose numbers are replaced). :class:`InputError`
    where the model's capsules are not the parts of any embodiment of the design (to ``2e-4 L`` for
    a capsule MuJoCo holds as a sphere, ``1e-9 L`` otherwise)."""
    from embody.parts import Builder

    caps = _capsules_of(xml_text, path)
    b0 = Builder(design, emb.radii, emb.min_housing, bends, emb.housing)
    J = design.topology.joint_count
    housing = np.array([[emb.housing_radius(k), emb.housing_length(k)] for k in range(J)], float).reshape(J, 2)
    x = emb.vector(bends).copy()
    for m, name in enumerate(b0.name):
        if name not in caps:
            raise InputError(f"{path}: has no capsule {name!r}: not the model of this candidate's embodiment")
        a, b, r = (c / unit for c in caps[name])
        for end, rule in zip((a, b), b0.rules[m]):
            if rule[0] == "line":
                k, col = rule[1], rule[2]
                x[col] = float((end - design.origins[k]) @ design.directions[k])
            elif rule[0] == "bend":
                c0 = 2 * b0.structure.link_count + b0.structure.finger_count + 3 * rule[1]
                x[c0:c0 + 3] = end
        if b0.kind[m] == "housing":
            housing[int(b0.body[m])] = [r, float(np.linalg.norm(b - a))]
    out = replace(emb, housing=housing).with_vector(x, bends)
    _, parts, _ = embodiment_parts(design, out, bends)
    L = design.scale
    for m, name in enumerate(parts.name):
        a, b, r = caps[name]
        sphere = bool(np.array_equal(a, b))
        tol = (2e-4 if sphere else 1e-9) * L
        mid = 0.5 * (parts.a[m] + parts.b[m])
        ends = (mid, mid) if sphere else (parts.a[m], parts.b[m])
        err = max(float(np.linalg.norm(ends[0] - a / unit)), float(np.linalg.norm(ends[1] - b / unit)),
                  abs(parts.radius[m] - r / unit))
        if not err <= tol:
            raise InputError(f"{path}: capsule {name!r} is {err * unit:.3g} m from the embodiment's part: not the "
                             f"model physics built for this candidate")
    return out


def built_hand(run: Any, row: int, entries: dict, physics: tuple[dict, dict]) -> Hand:
    """The :class:`Hand` of the run's candidate at ``row`` (module docstring); ``entries``:
    :func:`embody.files.load_embodiments` of the selection, ``physics``: :func:`physics_entries`."""
    from drive.mounts import mounted_embodiment

    task, cands = run.task, run.candidates
    cid = int(cands.ids[row])
    f = unit_factor(task.unit)
    ax, an = cands.axes_of([row])
    design = design_of(task.topology, ax[0], an[0], task.reference_poses, task.poses, task.length_scale)
    if cid not in entries:
        raise InputError(f"{run.dir / 'embodiment.json'}: holds no embodiment of candidate {cid}; run binary-hands "
                         f"embody {run.dir} --ids {cid} first")
    emb = entries[cid][0]
    bends = bool(len(emb.bend)) and bool(np.all(np.isfinite(emb.bend)))
    phys, settings = physics
    opts: dict = settings["options"] if isinstance(settings.get("options"), dict) else {}
    density = float(opts.get("density", 2700.0))
    actuators, source, physics_mass = None, "embodiment.json", None
    if cid in phys:
        where = f"{run.dir / 'physics.json'}: candidate {cid}"
        actuators = _actuators(phys[cid], settings, design.topology.joint_count, where)
        mass = (phys[cid].get("drive") or {}).get("hand_mass_kg")
        physics_mass = float(mass) if isinstance(mass, (int, float)) and not isinstance(mass, bool) else None
        emb = mounted_embodiment(emb, actuators, f)
        if (phys[cid].get("embodiment") or {}).get("searched_again_for_the_actuators"):
            rel = run.model_path(cid, kind="sim").relative_to(run.dir.path).as_posix()
            path = run.dir.check_file(rel, "simulation model")
            emb = recover_embodiment(design, emb, path.read_text(), f, bends, str(path))
            source = rel
        else:
            source = "embodiment.json with physics.json's actuators"
    _, parts, _ = embodiment_parts(design, emb, bends)
    return Hand(cid, design, emb, parts, actuators, f, density, source, bends, ax[0], an[0], physics_mass)
