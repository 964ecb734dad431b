"""``binary-hands cad``: the printable parts of a run's candidates, their assembly, checks and bill.

:func:`cad_run` builds, for every selected candidate, its parts (:mod:`cad.parts`) from the hand its
checks built (:mod:`cad.hand`), checks them (:mod:`cad.checks`) and returns the files to write
(:class:`CadResult`); :func:`write_cad` puts them into the output folder through the one output rule.
Files (docs/CONVENTIONS.md, Section 20): ``<id>_b<k>.stl`` (binary STL, millimetres, world frame at
task position 1), ``assembly_<id>.xml`` (MJCF: the simulation model's bodies and joints with the
STL files as their meshes), ``bom.csv``, ``cad.json`` (every check's figures) and ``parts.png``.
"""

from __future__ import annotations

import io
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cad import checks
from cad.bom import joint_hardware
from cad.geometry import to_trimesh
from cad.options import CadOptions
from cad.parts import Part, bore_radius, hand_parts
from hands_kernel.errors import InputError

__all__ = ["CadDesign", "CadResult", "cad_run", "write_cad", "CAD_FILES", "HORIZON", "FORMAT", "cad_design"]

FORMAT = "binary-hands-cad/1"
#: The clearance horizon of the collision sweep, in length scales (as physics').
HORIZON = 0.1
#: The files of one cad command, replaced as a group.
CAD_FILES = ("*.stl", "assembly_*.xml", "bom.csv", "cad.json", "parts.png")


@dataclass(eq=False)
class CadDesign:
    """One candidate's CAD: ``hand``, ``parts``, ``meshes`` (trimesh, mm), ``stl`` ``{file: bytes}``,
    ``assembly`` (MJCF text), ``report`` (``cad.json``'s entry), ``bom`` rows, ``failures``."""

    hand: Any
    parts: list[Part]
    meshes: list
    stl: dict[str, bytes]
    assembly: str
    report: dict
    bom: list[dict]
    failures: tuple[str, ...]
    seconds: float


@dataclass(eq=False)
class CadResult:
    designs: list[CadDesign]
    options: CadOptions
    settings: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(not d.failures for d in self.designs)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "passed": self.passed, "settings": self.settings,
                "candidates": [d.report for d in self.designs]}


def _stl(mesh) -> bytes:
    return bytes(mesh.export(file_type="stl"))


def _assembly(sim_xml: str, cid: int, names: list[str], density: float) -> str:
    """The simulation model's bodies, joints, sites and keyframes with one mesh geom per body."""
    root = ET.fromstring(sim_xml)
    root.set("model", f"assembly_{cid}")
    for tag in ("contact", "actuator", "default"):
        for el in root.findall(tag):
            root.remove(el)
    for parent in list(root.iter()):
        for g in parent.findall("geom"):
            parent.remove(g)
        if parent.get("childclass"):
            del parent.attrib["childclass"]
    asset = ET.Element("asset")
    root.insert(2, asset)
    for body in root.iter("body"):
        name = body.get("name", "")
        if name in names:
            ET.SubElement(asset, "mesh", name=name, file=f"{cid}_{name}.stl", scale="0.001 0.001 0.001",
                          inertia="exact")
            joint = body.find("joint")
            at = 0 if joint is None else list(body).index(joint) + 1
            body.insert(at, ET.Element("geom", type="mesh", mesh=name, name=f"{name}_mesh",
                                       density=repr(float(density)), rgba="0.75 0.75 0.8 1"))
    for j in root.iter("joint"):
        j.set("type", "hinge")
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def _mujoco_masses(assembly: str, stl: dict[str, bytes], names: list[str]) -> np.ndarray:
    """Each body's mass as MuJoCo computes it from the assembly's mesh assets."""
    import mujoco

    try:
        model = mujoco.MjModel.from_xml_string(assembly, assets=stl)
    except ValueError as exc:
        raise InputError(f"MuJoCo rejected the assembly model: {str(exc).splitlines()[0]}") from None
    return np.array([model.body_mass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)] for n in names])


def _reloaded(stl: dict[str, bytes]) -> dict[str, tuple[bool, float]]:
    import trimesh

    out = {}
    for name, data in stl.items():
        m = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh")
        assert isinstance(m, trimesh.Trimesh)
        out[name] = (bool(m.is_watertight), float(m.volume))
    return out


def _checks(run, hand, parts, meshes, stl, assembly, density, options, model) -> tuple[dict, list[str]]:
    """Every check of :mod:`cad.checks` on one design: ``(figures, failed check names)``; ``model``:
    the compiled passive simulation model (:func:`cad.checks.sim_reference`)."""
    import mujoco

    from synth import dq
    from synth.motion import motion_angles

    task = run.task
    names = [p.name for p in parts]
    fails = []
    watertight = [bool(m.is_watertight) for m in meshes]
    reload = _reloaded(stl)
    if not all(watertight) or not all(w for w, _ in reload.values()):
        fails.append("watertight")
    mj = np.array([model.body_mass[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)] for n in names])
    mm, p = hand.unit * 1e3, hand.parts
    factor = np.array([checks.overlap_factor(p.a[p.body == k] * mm, p.b[p.body == k] * mm,
                                             p.radius[p.body == k] * mm) for k in range(len(parts))])
    certified = np.array([to_trimesh(x.certified).volume for x in parts]) * 1e-9 * density
    mass_err = float(certified.sum() / (mj * factor).sum() - 1.0)
    if not abs(mass_err) <= checks.MASS_TOLERANCE:
        fails.append("mass")
    printed = np.array([m.volume for m in meshes]) * 1e-9 * density
    actuator_kg = sum(a.mass for a in hand.actuators or () if a is not None)
    mesh_mj = _mujoco_masses(assembly, stl, names)
    mesh_err = float(np.max(np.abs(mesh_mj / printed - 1.0)))
    if not mesh_err <= 1e-6:
        fails.append("mujoco_mesh")
    tips, _ = dq.to_position_quaternion(task.reference_poses)
    pads = checks.pad_errors(hand, parts, meshes, tips * hand.unit)
    if not all(e <= checks.PAD_TOLERANCE for e in pads.values()):
        fails.append("pads")
    _, qpos, _ = motion_angles(hand.angles, options.frames)
    poses = checks.body_poses(model, list(range(len(parts))), qpos)
    col = checks.collision_sweep(parts, task.topology.joint_parent, poses, HORIZON * task.length_scale * mm)
    if col.collides:
        fails.append("collision")
    figures = {
        "watertight": dict(zip(names, watertight)),
        "stl_reloaded_watertight": {n: w for n, (w, _) in reload.items()},
        "mass": {"density_kg_m3": density, "certified_mesh_kg": certified.tolist(), "mujoco_kg": mj.tolist(),
                 "overlap_factor": factor.tolist(), "error_vs_mujoco_without_overlaps": mass_err,
                 "raw_ratio_to_mujoco": float(certified.sum() / mj.sum()), "tolerance": checks.MASS_TOLERANCE,
                 "printed_kg": printed.tolist(), "mujoco_mesh_kg": mesh_mj.tolist(),
                 "mujoco_mesh_error": mesh_err, "as_built_kg": float(printed.sum() + actuator_kg),
                 "physics_hand_kg": hand.physics_mass},
        "pads_m": {f"finger{i + 1}": e for i, e in sorted(pads.items())}, "pad_tolerance_m": checks.PAD_TOLERANCE,
        "collision": {"clearance_mm": col.clearance, "closest": list(col.pair), "frame": col.frame,
                      "overlaps": [list(o) for o in col.overlaps], "frames": col.frames, "horizon_mm": col.horizon,
                      "pairs": [list(q) for q in col.pairs], "mesh_distances": col.evaluated,
                      "method": "exact mesh distance (manifold3d min_gap) at every frame, in the order of the "
                                "capsule bound; overlap where the meshes' intersection has volume"},
    }
    return figures, fails


def _bom_rows(hand, parts, meshes, density, options) -> list[dict]:
    rows = []
    mm = hand.unit * 1e3
    for part, mesh in zip(parts, meshes):
        rows.append(dict(candidate=hand.id, item=f"{hand.id}_{part.name}.stl", kind="printed part", count=1,
                         material=f"printed, density {density:g} kg/m^3", mass_g=round(mesh.volume * 1e-6 * density, 3),
                         print_volume_cm3=round(mesh.volume * 1e-3, 3), spec=f"body {part.name}", joints=part.joint))
    merged: dict[tuple, dict] = {}
    for part in parts:
        k = part.joint
        n = [m for m in range(hand.parts.count) if hand.parts.kind[m] == "housing" and hand.parts.body[m] == k][0]
        r = hand.parts.radius[n] * mm
        extent = float(np.linalg.norm(hand.parts.b[n] - hand.parts.a[n])) * mm + 2 * r
        act = hand.actuators[k] if hand.actuators is not None else None
        for item, kind, count, mass, spec in joint_hardware(k, 2 * bore_radius(hand, k, options), 2 * r, extent, act):
            key = (item, kind, spec)
            row = merged.setdefault(key, dict(candidate=hand.id, item=item, kind=kind, count=0, material="",
                                              mass_g=None, print_volume_cm3=None, spec=spec, joints=""))
            row["count"] += count
            row["mass_g"] = None if mass is None else round((row["mass_g"] or 0.0) + mass * count, 3)
            row["joints"] = " ".join(filter(None, [str(row["joints"]), f"j{k}"]))
    return rows + list(merged.values())


def cad_design(run, row: int, entries: dict, physics: tuple, options: CadOptions) -> CadDesign:
    """The CAD of the run's candidate at ``row`` (module docstring)."""
    from cad.hand import built_hand

    t0 = time.perf_counter()
    hand = built_hand(run, row, entries, physics)
    density = hand.density if options.density is None else float(options.density)
    _check_bore(hand, options)
    parts = hand_parts(hand, options)
    meshes = [to_trimesh(p.solid) for p in parts]
    stl = {f"{hand.id}_{p.name}.stl": _stl(m) for p, m in zip(parts, meshes)}
    sim, model = checks.sim_reference(run.task, hand, density)
    assembly = _assembly(sim.xml, hand.id, [p.name for p in parts], density)
    figures, fails = _checks(run, hand, parts, meshes, stl, assembly, density, options, model)
    report = {"id": hand.id, "source": hand.source, "embodiment": hand.embodiment.name,
              "actuators": None if hand.actuators is None else [a.name if a else None for a in hand.actuators],
              "parts": [{"file": f"{hand.id}_{p.name}.stl", "body": p.name, "joint": p.joint,
                         "bore_radius_mm": p.bore, "actuator": p.actuator, "faces": int(len(m.faces)),
                         "pads_mm": {f"finger{i + 1}": c.tolist() for i, c in sorted(p.pads.items())}}
                        for p, m in zip(parts, meshes)],
              "assembly": f"assembly_{hand.id}.xml", "checks": figures, "failures": fails, "passed": not fails}
    bom = _bom_rows(hand, parts, meshes, density, options)
    return CadDesign(hand, parts, meshes, stl, assembly, report, bom, tuple(fails), time.perf_counter() - t0)


def _check_bore(hand, options: CadOptions) -> None:
    """A bore (with the print tolerance) as wide as a housing is refused: nothing would be left."""
    J = hand.design.topology.joint_count
    for k in range(J):
        housing = hand.embodiment.housing_radius(k) * hand.unit * 1e3
        bore = bore_radius(hand, k, options) + options.print_tolerance
        if not bore < housing:
            value, kind = options.bore
            shown = f"{value:g}" if kind == "fraction" else f"{value:g}mm"
            raise InputError(f"--bore {shown}: the bore (radius {bore:.3g} mm with the print tolerance) is not "
                             f"below joint {k}'s housing radius {housing:.3g} mm of candidate {hand.id}")


def cad_run(run_dir: str | Path, *, ids=None, top: int | None = None, all: bool = False,
            options: CadOptions | None = None) -> CadResult:
    """The CAD of a run's selected candidates (default: the best one), writing nothing."""
    from cad.hand import physics_entries
    from embody.files import load_embodiments
    from hands_kernel.rundir import EMBODIMENT, RunDir
    from synth.task import load_task

    opt = options if options is not None else CadOptions()
    run = RunDir.open(run_dir).load(load_task)
    if not (run.dir / EMBODIMENT).exists():
        raise InputError(f"{run.dir / EMBODIMENT}: not found; run binary-hands embody {run_dir} first")
    rows = run.select(ids, top, all, default_top=1).rows
    entries = load_embodiments(run, rows)
    physics = physics_entries(run)
    designs = [cad_design(run, int(r), entries, physics, opt) for r in rows]
    settings = {"bore": {"value": opt.bore[0], "kind": opt.bore[1]}, "joint_clearance_mm": opt.joint_clearance,
                "print_tolerance_mm": opt.print_tolerance, "frames": opt.frames, "unit": "mm",
                "frame": "world frame of the task at task position 1", "task_hash": run.task.content_hash}
    return CadResult(designs, opt, settings)


def write_cad(out_dir: str | Path, result: CadResult, picture: bytes | None) -> list[Path]:
    """Put every file of ``result`` (and ``parts.png``) into ``out_dir`` in one commit."""
    import os

    from cad.bom import bom_csv
    from hands_kernel.outputs import Outputs, governing_root

    root = governing_root(out_dir)
    prefix = os.path.relpath(os.path.abspath(out_dir), root)
    owns = [p if prefix == "." else f"{prefix}/{p}" for p in CAD_FILES]
    folder = Path(os.path.abspath(out_dir))
    with Outputs(root, owns=owns, shown=out_dir) as out:
        for d in result.designs:
            for name, data in d.stl.items():
                out.write_bytes(folder / name, data)
            out.write_text(folder / f"assembly_{d.hand.id}.xml", d.assembly)
        out.write_text(folder / "bom.csv", bom_csv([r for d in result.designs for r in d.bom]))
        out.write_json(folder / "cad.json", result.to_dict())
        if picture is not None:
            out.write_bytes(folder / "parts.png", picture)
    return out.written
