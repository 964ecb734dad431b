"""URDF export (issue 13) read back by a real URDF parser (yourdfpy, a test dependency).

Tolerance: yourdfpy composes one 4x4 transform per joint from the written origins (repr floats,
exact) and axes, ~1e-15 relative per joint; 1e-9 relative to the hand's size (the issue's
figure) leaves six orders of magnitude for a 32-joint chain.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import yourdfpy  # test dependency (pyproject [test] extra)
from test_simgen import design, make_run  # noqa: E402

from simgen.__main__ import main as simgen_main  # noqa: E402
from simgen.options import SimOptions  # noqa: E402
from simgen.sim import compile_sim, sim_model  # noqa: E402
from simgen.urdf import matrix_to_rpy, urdf_from_model  # noqa: E402

#: Metres per unit by the SI prefixes: the expectation, independent of the code's own unit table.
SI_METRES = {"m": 1.0, "mm": 1e-3}
from synth import dq  # noqa: E402
from synth.families import binary_hand  # noqa: E402


def _load(tmp_path, text):
    path = tmp_path / "hand.urdf"
    path.write_text(text)
    return yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True)


@pytest.mark.parametrize("topology", ["2-(1-(1,1),1-(1,1))", "2-(1-(1,1),1)", "1-(0-(1,1),2)", binary_hand(3).notation])
@pytest.mark.parametrize("unit", ["m", "mm"])
def test_urdf_forward_kinematics_matches_the_task(tmp_path, topology, unit):
    task, axes, angles = design(topology, 2)
    opt = SimOptions.make(payload=0.1)
    sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles, options=opt, unit=unit,
                    scale=task.length_scale)
    model = compile_sim(sim.xml)
    robot = _load(tmp_path, urdf_from_model(model, "hand"))
    f = SI_METRES[unit]  # the SI definition, not the code's own table
    L = task.length_scale * f
    J = task.topology.joint_count
    assert sorted(robot.actuated_joint_names) == sorted(f"j{k}" for k in range(J))
    for m in range(task.position_count):
        robot.update_cfg({f"j{k}": angles[m, k] for k in range(J)})
        for i in range(task.fingertip_count):
            T = robot.get_transform(f"tip{i + 1}")
            t, q = dq.to_position_quaternion(task.poses[i, m])
            assert np.abs(T[:3, 3] - t * f).max() <= 1e-9 * L
            assert np.abs(T[:3, :3] - dq.matrix_from_quat(q)).max() <= 1e-9
    # Same limits and masses as the MJCF (payloads folded into their links).
    total = 0.0
    for k in range(J):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
        lim = robot.joint_map[f"j{k}"].limit
        assert (lim.lower, lim.upper) == tuple(model.jnt_range[j])
        assert lim.effort == 0.0 and model.nu == 0  # a passive model: no actuator, no effort
        total += robot.link_map[f"b{k}"].inertial.mass
    payload_total = opt.payload * sum(1 for k in task.topology.branches if k)
    assert total == pytest.approx(model.body_mass.sum() - payload_total, rel=1e-12)


def test_rpy_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = dq.matrix_from_quat(q)
        r, p, y = matrix_to_rpy(R)
        cz, sz, cy, sy, cx, sx = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
        Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        assert np.abs(Rz @ Ry @ Rx - R).max() <= 1e-12


def test_simgen_cli_writes_urdf_files(tmp_path, capsys):
    run = make_run(tmp_path / "run")
    assert simgen_main([str(run), "--urdf"]) == 0
    out = capsys.readouterr().out
    urdf = run / "models" / "cand_0.urdf"
    assert urdf.exists() and f"wrote {urdf}" in out
    robot = yourdfpy.URDF.load(str(urdf), load_meshes=False)
    assert sorted(robot.actuated_joint_names) == [f"j{k}" for k in range(6)]  # 2-(1-(1,1),1)


@pytest.mark.parametrize("topology", ["2-(1-(1,1),1-(1,1))", binary_hand(3).notation])
def test_urdf_has_every_shape_of_the_mjcf_where_mujoco_puts_it(tmp_path, topology):
    """Every collision and visual geom of the simulation model is in the URDF (a capsule as its
    cylinder and two end spheres), and at every task position yourdfpy's forward kinematics puts
    each shape where MuJoCo puts the geom, to 1e-9 of the hand's size."""
    task, axes, angles = design(topology, 2)
    sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles,
                    options=SimOptions.make(payload=0.1), unit="cm", scale=task.length_scale)
    model = compile_sim(sim.xml)
    robot = _load(tmp_path, urdf_from_model(model, "hand"))
    L = task.length_scale * 1e-2  # centimetres, by the SI prefix
    capsule = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    for kind, group in (("collisions", 3), ("visuals", 2)):
        # the MJCF's checked stretches (no contype, no conaffinity) only name what a contact pair checks
        geoms = [g for g in range(model.ngeom) if int(model.geom_group[g]) == group
                 and (model.geom_contype[g] or model.geom_conaffinity[g] or group != 3)]
        shapes = {s.name: (link, s) for link in robot.link_map.values() for s in getattr(link, kind)}
        want = {model.geom(g).name for g in geoms}
        assert {n.rsplit("_", 1)[0] if n.rsplit("_", 1)[-1] in ("cylinder", "end1", "end2") else n
                for n in shapes} == want, kind
        assert len(shapes) == sum(3 if int(model.geom_type[g]) == capsule else 1 for g in geoms), kind
    d = mujoco.MjData(model)
    for k in range(model.nkey):
        mujoco.mj_resetDataKeyframe(model, d, k)
        mujoco.mj_kinematics(model, d)
        robot.update_cfg({model.joint(j).name: float(d.qpos[model.jnt_qposadr[j]]) for j in range(model.njnt)})
        for g in range(model.ngeom):
            name = model.geom(g).name
            if "_cut" in name:
                continue
            kind = "collisions" if int(model.geom_group[g]) == 3 else "visuals"
            byname = {s.name: (lk, s) for lk in robot.link_map.values() for s in getattr(lk, kind)}
            R, c = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
            half = model.geom_size[g, 1]
            expect = {name: c} if name in byname else {
                f"{name}_cylinder": c, f"{name}_end1": c - half * R[:, 2], f"{name}_end2": c + half * R[:, 2]}
            for part, centre in expect.items():
                link, shape = byname[part]
                T = robot.get_transform(link.name) @ shape.origin
                assert np.abs(T[:3, 3] - centre).max() <= 1e-9 * L, (k, part)
                if part.endswith("_cylinder") or shape.geometry.cylinder is not None:
                    assert np.abs(T[:3, 2] - R[:, 2]).max() <= 1e-9, (k, part)
                radius = (shape.geometry.sphere or shape.geometry.cylinder).radius
                assert radius == pytest.approx(model.geom_size[g, 0], rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_built_driven_hand_keeps_every_fingertip_in_mjcf_and_urdf(tmp_path, seed):
    """Any embodiment (attachments moved along their lines, links bent) with actuators on board: the
    fingertips at every task position are the task's in the MJCF and in the URDF read by yourdfpy,
    to 1e-12 of the hand's size; the URDF's effort and velocity are the actuators' datasheet figures
    and each actuator's box is there at its catalogue size."""
    from drive.catalogue import load_catalogue
    from embody.model import Radii, default_embodiment, design_of

    task, axes, angles = design("2-(1-(1,1),1-(1,1))", seed)
    rng = np.random.default_rng(seed)
    d = design_of(task.topology, axes, angles, task.reference_poses, task.poses, task.length_scale)
    emb = default_embodiment(d, Radii.relative(task.length_scale))
    L = task.length_scale
    emb = emb.with_vector(np.concatenate([emb.vector(), rng.normal(scale=0.3 * L, size=emb.vector().size)])
                          [:emb.vector().size] + rng.normal(scale=0.3 * L, size=emb.vector().size), name="moved")
    cat = load_catalogue()
    acts = [cat.get(n) for n in ("ROBOTIS DYNAMIXEL XL330-M288-T", "ROBOTIS DYNAMIXEL XL330-M288-T")
            + ("TowerPro SG90",) * 6]
    sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles, unit="mm", scale=L,
                    embodiment=emb, actuators=acts)
    model = compile_sim(sim.xml)
    robot = _load(tmp_path, urdf_from_model(model, "hand", [a.no_load_speed for a in acts]))
    f = SI_METRES["mm"]
    data = mujoco.MjData(model)
    tips = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"tip{i + 1}") for i in range(task.fingertip_count)]
    for m in range(task.position_count):
        mujoco.mj_resetDataKeyframe(model, data, m)
        mujoco.mj_kinematics(model, data)
        robot.update_cfg({f"j{k}": angles[m, k] for k in range(len(acts))})
        for i in range(task.fingertip_count):
            t, q = dq.to_position_quaternion(task.poses[i, m])
            assert np.abs(data.site_xpos[tips[i]] - t * f).max() <= 1e-12 * L * f
            assert np.abs(data.site_xmat[tips[i]].reshape(3, 3) - dq.matrix_from_quat(q)).max() <= 1e-12
            T = robot.get_transform(f"tip{i + 1}")
            assert np.abs(T[:3, 3] - t * f).max() <= 1e-12 * L * f
            assert np.abs(T[:3, :3] - dq.matrix_from_quat(q)).max() <= 1e-12
    boxes = {s.name: s.geometry.box.size for link in robot.link_map.values() for s in link.visuals
             if s.geometry.box is not None}
    for k, a in enumerate(acts):
        lim = robot.joint_map[f"j{k}"].limit
        assert lim.effort == a.stall_torque and lim.velocity == a.no_load_speed
        assert sorted(boxes[f"motor{k}"]) == pytest.approx(sorted(a.size), rel=1e-12)
    assert not any("_cut" in s.name for link in robot.link_map.values() for s in link.collisions)
