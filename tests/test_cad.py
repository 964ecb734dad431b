"""``binary-hands cad``: printable parts checked against oracles outside the CAD code.

Oracles: the analytic volume of a capsule and of overlapping capsules; MuJoCo's compiled masses
(of the simulation model of the same embodiment, and of the assembly model reading the STL files);
the task file's fingertip poses (converted to metres here, from the raw JSON); brute-force mesh
distances for the collision sweep's branch and bound.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from binary_hands.cli import main
from cad import checks
from cad import geometry as geo
from embody.parts import capsule_volume
from synth.groundtruth import ground_truth_task

# The share of the round solid's volume a faceted one keeps: the polygon inscribed in a circle of
# SEGMENTS facets keeps sin(2 pi / n) n / (2 pi) (0.998 at 64), the geodesic sphere 0.994 at 64.
INSCRIBED = 0.99


@pytest.fixture(scope="module")
def cad_run_dir(tmp_path_factory) -> tuple[Path, Path]:
    """A run with embodiment and physics (a 2-fingertip, 4-joint ground-truth hand), and its CAD."""
    root = tmp_path_factory.mktemp("cad")
    task, _axes, _angles = ground_truth_task("2-(1,1)", seed=3)
    (root / "task.json").write_text(json.dumps(task))
    assert main(["run", str(root / "task.json"), "-o", str(root / "run"), "--models-top", "1", "--no-record",
                 "--no-progress", "--no-plots"]) in (0, 1)
    assert (root / "run" / "physics.json").exists() and (root / "run" / "embodiment.json").exists()
    assert main(["cad", str(root / "run"), "--top", "1", "-o", str(root / "cad")]) == 0
    return root / "run", root / "cad"


def _report(cad_dir: Path) -> dict:
    return json.loads((cad_dir / "cad.json").read_text())["candidates"][0]


# ----------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("length", [0.0, 3.0, 40.0])
def test_a_capsule_mesh_is_watertight_and_its_volume_the_analytic_one(length):
    a, b = np.array([1.0, -2.0, 0.5]), np.array([1.0, -2.0, 0.5]) + length * np.array([0.6, 0.0, 0.8])
    mesh = geo.to_trimesh(geo.capsule(a, b, 2.5))
    exact = float(capsule_volume(2.5, length))
    assert mesh.is_watertight
    assert INSCRIBED * exact <= mesh.volume <= exact


def test_the_overlap_factor_of_known_unions():
    a = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    b = np.array([[0.0, 0, 5], [10.0, 0, 5]])
    r = np.array([1.0, 1.0])
    assert checks.overlap_factor(a, b, r) == pytest.approx(1.0)  # disjoint
    assert checks.overlap_factor(a[[0, 0]], b[[0, 0]], r) == pytest.approx(0.5)  # one capsule twice
    # A ball inside a capsule: the union is the capsule.
    cap, ball = float(capsule_volume(2.0, 6.0)), float(capsule_volume(1.0, 0.0))
    f = checks.overlap_factor(np.array([[0.0, 0, 0], [0, 0, 3]]), np.array([[0.0, 0, 6], [0, 0, 3]]),
                              np.array([2.0, 1.0]))
    assert f == pytest.approx(cap / (cap + ball), rel=3e-3)


# ----------------------------------------------------------------------------- the command's files
def test_every_part_is_a_watertight_stl_in_millimetres(cad_run_dir):
    _, cad = cad_run_dir
    rep = _report(cad)
    stls = sorted(cad.glob(f"{rep['id']}_b*.stl"))
    assert [p.name for p in stls] == sorted(p["file"] for p in rep["parts"])
    assert len(stls) == 4  # one part per joint's body of 2-(1,1); millimetres: test_the_pads_sit_on_...
    for p in stls:
        mesh = trimesh.load(p, force="mesh")
        assert mesh.is_watertight and mesh.volume > 0, p.name


def test_mujoco_reads_the_stl_files_and_weighs_them_as_trimesh(cad_run_dir):
    import mujoco

    _, cad = cad_run_dir
    rep = _report(cad)
    model = mujoco.MjModel.from_xml_path(str(cad / rep["assembly"]))
    rho = rep["checks"]["mass"]["density_kg_m3"]
    for part in rep["parts"]:
        mesh = trimesh.load(cad / part["file"], force="mesh")
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, part["body"])
        assert model.body_mass[body] == pytest.approx(mesh.volume * 1e-9 * rho, rel=1e-5)


def test_the_meshes_weigh_what_mujoco_weighs_the_simulation_model(cad_run_dir):
    """MuJoCo's compiled masses of the simulation model sum each body's capsules; the meshes are their
    union. Taken out the overlaps (measured by sampling, apart from the meshes), they agree to 1 %; the
    raw ratio is below 1 and within 10 %."""
    _, cad = cad_run_dir
    m = _report(cad)["checks"]["mass"]
    mesh, mj, factor = (np.array(m[k]) for k in ("certified_mesh_kg", "mujoco_kg", "overlap_factor"))
    assert abs(mesh.sum() / (mj * factor).sum() - 1.0) <= 0.01
    assert 0.9 < mesh.sum() / mj.sum() <= 1.0


def _task_tips_m(task: dict) -> np.ndarray:
    """Fingertip positions at task position 1, metres, from the task file's dual quaternions."""
    unit = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}[task.get("unit", "m")]
    out = []
    for tip in task["fingertips"]:
        q = np.array(tip["poses"][0]["dq"], float)
        p, d = q[:4], q[4:]
        conj = p * np.array([1, -1, -1, -1])
        w1, x1, y1, z1 = d
        w2, x2, y2, z2 = conj
        t = 2 * np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                          w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
        out.append(t * unit)
    return np.array(out)


def test_the_pads_sit_on_the_task_fingertips(cad_run_dir):
    """Each pad's centre, fitted to the STL's vertices on the pad's sphere (those at the pad's radius
    from the task's fingertip to 1e-5 of it: float32 STL coordinates; a pad moved by more than that
    has none), is the fingertip of task.json to 1e-6 m. The vertices where the finger meets the pad
    lie on the pad's facets, inside its sphere, and are left out."""
    from cad.parts import PAD_RADII

    run, cad = cad_run_dir
    rep = _report(cad)
    tips = _task_tips_m(json.loads((run / "task.json").read_text()))
    emb = json.loads((run / "embodiment.json").read_text())["candidates"]
    link = next(c for c in emb if c["id"] == rep["id"])["parameters"]["radii"]["link"]
    radius = PAD_RADII * link * 1e3
    found = 0
    for part in rep["parts"]:
        mesh = trimesh.load(cad / part["file"], force="mesh")  # float32 STL vertices
        for name in part["pads_mm"]:
            tip = tips[int(name[6:]) - 1] * 1e3
            d = np.linalg.norm(mesh.vertices - tip, axis=1)
            pad = mesh.vertices[np.abs(d - radius) < 1e-5 * radius]
            assert len(pad) > 100
            A = np.column_stack([2.0 * (pad - tip), np.ones(len(pad))])
            sol, *_ = np.linalg.lstsq(A, ((pad - tip) ** 2).sum(axis=1), rcond=None)
            assert np.linalg.norm(sol[:3]) * 1e-3 <= 1e-6, (name, sol[:3])
            assert np.sqrt(sol[3] + sol[:3] @ sol[:3]) == pytest.approx(radius, rel=1e-3)
            found += 1
    assert found == 2


# ----------------------------------------------------------------------------- collisions
@pytest.fixture(scope="module")
def design(cad_run_dir):
    """The CAD of the run's best candidate, in memory, and its body poses along the motion."""
    from cad.files import cad_run
    from synth.motion import motion_angles

    run, _ = cad_run_dir
    res = cad_run(run, top=1)
    d = res.designs[0]
    from hands_kernel.rundir import RunDir
    from synth.task import load_task

    task = RunDir.open(run).load(load_task).task
    _, model = checks.sim_reference(task, d.hand, d.hand.density)
    _, qpos, _ = motion_angles(d.hand.angles, 6)
    poses = checks.body_poses(model, list(range(len(d.parts))), qpos)
    return d, poses


def test_the_sweep_finds_the_brute_force_minimum(design):
    d, poses = design
    parent = d.hand.design.topology.joint_parent
    horizon = 0.1 * d.hand.design.scale * d.hand.unit * 1e3
    col = checks.collision_sweep(d.parts, parent, poses, horizon)
    assert not col.collides and 0 < col.clearance < horizon
    brute = horizon
    checked = [(i, j) for i in range(len(d.parts)) for j in range(i + 1, len(d.parts))
               if parent[i] != j and parent[j] != i]
    for f in range(poses.shape[0]):
        for i, j in checked:
            mi = geo.transformed(d.parts[i].solid, poses[f, i])
            mj = geo.transformed(d.parts[j].solid, poses[f, j])
            brute = min(brute, mi.min_gap(mj, horizon))
    assert col.clearance == pytest.approx(brute, abs=1e-9)
    assert col.evaluated < poses.shape[0] * len(col.pairs)  # the bound spared work


def test_a_part_reaching_into_a_neighbour_is_caught(design):
    """A sphere added to part 0 where a non-adjacent part's housing is at task position 1 (both in
    its mesh and in its bound): the sweep reports the overlap at the first frame."""
    from dataclasses import replace as dc_replace

    d, poses = design
    parent = d.hand.design.topology.joint_parent
    parts = list(d.parts)
    other = next(j for j in range(len(parts)) if j != 0 and parent[j] != 0 and parent[0] != j)
    centre = parts[other].primitives[1][0]  # an end centre of the neighbour's housing, on its axis
    r = 0.8 * parts[other].primitives[2][0]  # past its bore, into its wall
    a, b, rr = parts[0].primitives
    parts[0] = dc_replace(parts[0], solid=geo.union([parts[0].solid, geo.sphere(centre, r)]),
                          primitives=(np.vstack([a, centre]), np.vstack([b, centre]), np.append(rr, r)))
    col = checks.collision_sweep(parts, parent, poses, 10.0)
    assert col.collides and col.clearance == 0.0
    assert (0, parts[0].name, parts[other].name) in col.overlaps


def test_a_part_wholly_inside_a_neighbour_is_caught(design):
    """A small ball added to part 0 inside a non-adjacent part's housing wall, touching none of its
    surfaces (manifold3d's min_gap counts a solid held by another as 0): the overlap is found."""
    from dataclasses import replace as dc_replace

    d, poses = design
    parent = d.hand.design.topology.joint_parent
    parts = list(d.parts)
    other = next(j for j in range(len(parts)) if j != 0 and parent[j] != 0 and parent[0] != j)
    a, b, rr = parts[other].primitives
    axis = (b[0] - a[0]) / np.linalg.norm(b[0] - a[0])
    side = geo.frame_to(axis)[:, 0]
    centre = 0.5 * (a[0] + b[0]) + 0.7 * rr[0] * side  # in the wall, between bore and surface
    r = 0.05 * rr[0]
    pa, pb, pr = parts[0].primitives
    parts[0] = dc_replace(parts[0], solid=geo.union([parts[0].solid, geo.sphere(centre, r)]),
                          primitives=(np.vstack([pa, centre]), np.vstack([pb, centre]), np.append(pr, r)))
    col = checks.collision_sweep(parts, parent, poses[:1], 10.0)
    assert col.collides and (0, parts[0].name, parts[other].name) in col.overlaps


# ----------------------------------------------------------------------------- the hand read back
def test_the_embodiment_read_back_from_the_physics_model_is_the_one_built(cad_run_dir, design):
    """models/sim_<id>.xml (written by physics) holds the capsules of the hand physics built: read
    back, they give the parts of the CAD's hand; a capsule moved by 1e-3 L is refused."""
    import re

    from cad.hand import recover_embodiment
    from embody.parts import embodiment_parts
    from hands_kernel.errors import InputError

    run, _ = cad_run_dir
    d, _ = design
    h = d.hand
    xml = next((run / "models").glob(f"sim_*{h.id}.xml")).read_text()
    emb = recover_embodiment(h.design, h.embodiment, xml, h.unit, h.bends, "sim.xml")
    _, parts, _ = embodiment_parts(h.design, emb, h.bends)
    L = h.design.scale
    assert np.abs(parts.a - h.parts.a).max() <= 1e-9 * L and np.abs(parts.b - h.parts.b).max() <= 1e-9 * L
    # The first collision capsule's first coordinate, moved.
    m = next(m for m in re.finditer(r'<geom type="capsule" fromto="([^" ]+)[^>]*>', xml)
             if 'class="collision"' in m.group(0))
    moved = xml[:m.start(1)] + repr(float(m.group(1)) + 1e-3 * L * h.unit) + xml[m.end(1):]
    with pytest.raises(InputError, match="not the model physics built"):
        recover_embodiment(h.design, h.embodiment, moved, h.unit, h.bends, "sim.xml")


def test_the_bill_lists_every_part_and_each_joints_hardware(cad_run_dir):
    import csv

    from cad.bom import BEARINGS, SHAFTS, shaft_for

    _, cad = cad_run_dir
    rep = _report(cad)
    rows = list(csv.DictReader((cad / "bom.csv").open()))
    printed = {r["item"]: r for r in rows if r["kind"] == "printed part"}
    assert set(printed) == {p["file"] for p in rep["parts"]}
    for name, r in printed.items():
        vol = trimesh.load(cad / name, force="mesh").volume  # mm^3
        assert float(r["print_volume_cm3"]) == pytest.approx(vol * 1e-3, rel=1e-6)  # float32 STL
    J = len(rep["parts"])
    actuated = sum(a is not None for a in rep["actuators"] or [])
    bearings = sum(int(r["count"]) for r in rows if r["kind"] == "bearing")
    assert bearings == 2 * (J - actuated) + actuated
    assert sum(int(r["count"]) for r in rows if r["kind"] == "actuator") == actuated
    assert sum(int(r["count"]) for r in rows if r["kind"] == "shaft") == J
    assert shaft_for(5.35) == 5.0 and shaft_for(13.1) == 12.0 and shaft_for(0.5) is None
    assert all(shaft_for(d) == d and d in BEARINGS for d in SHAFTS)


def test_without_physics_the_hand_is_passive_and_the_bore_can_be_given_in_mm(cad_run_dir, tmp_path):
    """A run without physics.json: embodiment.json's embodiment as it is (no actuators, no pockets),
    two bearings per joint; --bore 3mm is a 3 mm bore (a 3 mm pin) in every housing."""
    import shutil

    from cad.files import cad_run
    from cad.options import CadOptions

    run, _ = cad_run_dir
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / "physics.json").unlink()
    res = cad_run(copy, top=1, options=CadOptions(bore=(3.0, "mm")))
    d = res.designs[0]
    assert d.hand.actuators is None and d.report["source"] == "embodiment.json" and not d.failures
    assert all(p.bore == 1.5 and p.actuator is None for p in d.parts)
    kinds = [(r["kind"], r["count"], r["item"]) for r in d.bom]
    assert sum(c for k, c, _ in kinds if k == "bearing") == 2 * len(d.parts)
    assert all("d3 x" in item for k, _, item in kinds if k == "shaft")
