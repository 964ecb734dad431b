"""Simulation-ready models (issue 13): clean compile, Menagerie conventions, mass from geometry,
keyframes, units, and the kinematics of the kinematic model unchanged.

Tolerances: joint lines are copied into the model (1e-12 absolute on tasks of size ~10-50, as in
test_simgen); fingertips at a keyframe go through MuJoCo's forward kinematics (a few dozen
float64 rotations, ~1e-15 relative each), hence 1e-9 relative to the length scale (the issue's
figure); masses are one product density * volume per geom (1e-12 relative).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from test_simgen import design, strict_model

import simgen
from hands_kernel.errors import InputError
from simgen.options import SimOptions
from simgen.sim import compile_sim, motion_range, scene_xml, sim_model
from synth import dq
from synth.families import binary_hand
from synth.motion import motion_angles

#: Metres per unit by the SI prefixes (centi = 1e-2, milli = 1e-3): the expectation, independent of
#: the code's own unit table.
SI_METRES = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
TOPOLOGIES = ["2-(1-(1,1),1-(1,1))", "2-(1-(1,1),1)", "1-(0-(1,1),2)", "2", binary_hand(3).notation]


def _sim(topology, seed=1, unit="m", actuated=False, **opt):
    task, axes, angles = design(topology, seed)
    actuators = None
    if actuated:  # the built-in catalogue's first servo at every joint
        from drive.catalogue import load_catalogue

        actuators = [next(iter(load_catalogue()))] * task.topology.joint_count
    sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles, unit=unit,
                    options=SimOptions.make(**opt), scale=task.length_scale, actuators=actuators)
    return task, axes, angles, sim


@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_sim_model_compiles_cleanly_with_menagerie_conventions(topology):
    task, axes, angles, sim = _sim(topology)
    model, data = strict_model(sim.xml)
    J = task.topology.joint_count
    # Without actuators the model is passive: limited joints, no servo.
    assert model.nu == 0 and model.nkey == task.position_count and model.njnt == J
    assert all(model.jnt_limited[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")] for k in range(J))
    assert set(model.geom_group) == {2, 3}
    colliding = (model.geom_contype | model.geom_conaffinity) > 0
    # a checked stretch of a part (pairs at a shared joint): collision group, no contact of its own
    stretch = np.array(["_cut" in model.geom(g).name for g in range(model.ngeom)])
    assert not (colliding & stretch).any()
    assert (model.geom_group[colliding | stretch] == 3).all() and (model.geom_group[~(colliding | stretch)] == 2).all()
    np.testing.assert_array_equal(model.opt.gravity, [0.0, 0.0, -9.81])
    assert (model.body_mass[1:] > 0).all()
    # Mass from the geometry: density times the volume of each collision capsule / sphere.
    r, h = model.geom_size[:, 0], model.geom_size[:, 1]
    vol = np.where(model.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE, 4 / 3 * np.pi * r ** 3,
                   np.pi * r * r * 2 * h + 4 / 3 * np.pi * r ** 3)
    expected = np.zeros(model.nbody)
    np.add.at(expected, model.geom_bodyid[colliding], 2700.0 * vol[colliding])
    np.testing.assert_allclose(model.body_mass, expected, rtol=1e-12)


@pytest.mark.parametrize("topology", TOPOLOGIES[:3])
def test_an_actuated_model_has_one_servo_per_joint_limited_by_its_stall_torque(topology):
    from drive.catalogue import load_catalogue

    servo = next(iter(load_catalogue()))
    task, axes, angles, sim = _sim(topology, actuated=True)
    model, data = strict_model(sim.xml)
    J = task.topology.joint_count
    assert model.nu == J and sim.actuators == (servo.name,) * J
    for k in range(J):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
        a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"j{k}")
        assert model.actuator_trnid[a, 0] == j and not model.actuator_ctrllimited[a]
        assert model.actuator_forcelimited[a]
        np.testing.assert_allclose(model.actuator_forcerange[a], [-servo.stall_torque, servo.stall_torque],
                                   rtol=1e-12)
    # the servos' cases are in the hand's mass: each joint's actuator's catalogue mass; the root
    # joint's servo sits on the fixed base (the world body), so MuJoCo's moving bodies lack it
    np.testing.assert_allclose(sim.motor_mass, servo.mass, rtol=1e-12)
    assert model.geom_bodyid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "motor0")] == 0
    np.testing.assert_allclose(model.body_mass[1:].sum() + servo.mass, sim.hand_mass, rtol=1e-12)


@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_joint_ranges_cover_the_motion_with_the_margin(topology):
    task, axes, angles, sim = _sim(topology)
    model = compile_sim(sim.xml)
    _, q, _ = motion_angles(angles, 200)
    for k in range(task.topology.joint_count):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
        lo, hi = model.jnt_range[j]
        # The exact extremes plus the margin: below every sample (to rounding), and above the samples
        # by at most the sampling error of a cubic at 200 frames per segment (~1e-4 rad).
        assert lo <= q[:, k].min() - 0.1 + 1e-12 and hi >= q[:, k].max() + 0.1 - 1e-12
        assert lo >= q[:, k].min() - 0.1 - 1e-3 and hi <= q[:, k].max() + 0.1 + 1e-3


@pytest.mark.parametrize("topology", TOPOLOGIES)
@pytest.mark.parametrize("unit", ["m", "cm", "mm"])
def test_keyframes_put_every_fingertip_on_its_task_pose(topology, unit):
    task, axes, angles, sim = _sim(topology, unit=unit, actuated=True)
    f = SI_METRES[unit]  # the SI definition, not the code's own table
    model = compile_sim(sim.xml)
    data = mujoco.MjData(model)
    L = task.length_scale * f
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"tip{i + 1}") for i in range(task.fingertip_count)]
    for m in range(task.position_count):
        mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, f"pos{m + 1}"))
        np.testing.assert_array_equal(data.ctrl, data.qpos)  # the servos hold the keyframe
        mujoco.mj_kinematics(model, data)
        t, q = dq.to_position_quaternion(task.poses[:, m])
        assert np.abs(data.site_xpos[sites] - t * f).max() <= 1e-9 * L
        assert np.abs(data.site_xmat[sites].reshape(-1, 3, 3) - dq.matrix_from_quat(q)).max() <= 1e-9


def test_keyframe_qpos_is_in_mujocos_depth_first_order():
    task, axes, angles, sim = _sim("2-(1-(1,1),1-(1,1))")
    model = compile_sim(sim.xml)
    order = [model.joint(int(np.flatnonzero(model.jnt_qposadr == a)[0])).name for a in range(model.nq)]
    assert order == ["j0", "j1", "j2", "j4", "j5", "j3", "j6", "j7"] == [f"j{k}" for k in sim.joint_order]
    # The trap the keyframes remove: joint-index angles written straight into qpos miss the task.
    data = mujoco.MjData(model)
    data.qpos[:] = angles[1]
    mujoco.mj_kinematics(model, data)
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tip1")
    t, _ = dq.to_position_quaternion(task.poses[0, 1])
    assert np.linalg.norm(data.site_xpos[tip] - t) > 1e-3 * task.length_scale


@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_kinematics_unchanged_from_the_kinematic_model(topology):
    task, axes, angles, sim = _sim(topology, unit="cm")
    kin = simgen.build_model(task.topology, axes, task.reference_poses, task.poses, scale=task.length_scale)
    model = compile_sim(sim.xml)
    for k in range(task.topology.joint_count):
        a = mujoco.mj_name2id(kin, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}")
        assert np.abs(model.jnt_pos[b] - 0.01 * kin.jnt_pos[a]).max() <= 1e-12 * task.length_scale
        assert np.abs(model.jnt_axis[b] - kin.jnt_axis[a]).max() <= 1e-12


def test_scene_has_a_floor_below_the_hand_and_gravity_option(tmp_path):
    task, axes, angles, sim = _sim("2-(1-(1,1),1)", gravity=(0.0, -1.0, 0.0))
    model = compile_sim(sim.xml)
    np.testing.assert_allclose(model.opt.gravity, [0.0, -9.81, 0.0], atol=1e-15)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    lowest = float((data.geom_xpos[:, 1] - model.geom_rbound).min())
    (tmp_path / "sim_0.xml").write_text(sim.xml)
    (tmp_path / "scene_0.xml").write_text(scene_xml("sim_0.xml", sim, lowest))
    scene = mujoco.MjModel.from_xml_path(str(tmp_path / "scene_0.xml"))
    floor = mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert scene.nlight == 1 and scene.geom_type[floor] == mujoco.mjtGeom.mjGEOM_PLANE
    d = mujoco.MjData(scene)
    mujoco.mj_kinematics(scene, d)
    np.testing.assert_allclose(d.geom_xmat[floor].reshape(3, 3)[:, 2], [0.0, 1.0, 0.0], atol=1e-12)
    assert d.geom_xpos[floor][1] < lowest


@pytest.mark.parametrize("kw", [dict(density=-1.0), dict(timestep=0.0), dict(payload=-0.5),
                                dict(gravity=(0, 0, 0))])
def test_bad_options_are_input_errors(kw):
    with pytest.raises(InputError) as exc:
        SimOptions.make(**kw)
    assert "\n" not in str(exc.value) and next(iter(kw)).split("_")[0] in str(exc.value)


@pytest.mark.parametrize("kw", [dict(link_radius=0.0), dict(palm_radius=-0.1), dict(housing_radius=float("nan"))])
def test_bad_radii_are_input_errors(kw):
    from embody.report import EmbodyOptions

    with pytest.raises(InputError) as exc:
        EmbodyOptions(**kw)
    assert "\n" not in str(exc.value) and f"--{next(iter(kw)).replace('_', '-')}" in str(exc.value)


def test_unknown_unit_is_an_input_error():
    with pytest.raises(InputError, match="unknown unit 'inch'"):
        _sim("2", unit="inch")


def test_motion_range_brackets_the_knots():
    a = np.array([[0.0, 3.0], [1.0, -3.0], [0.5, 3.0]])
    lo, hi = motion_range(a)
    # Unwrapped: joint 1 goes 3 -> 3 - 6 + 2 pi -> ... within pi of each step.
    assert lo[0] <= 0.0 and hi[0] >= 1.0 and hi[1] - lo[1] < 2 * np.pi


def _line(d, p):
    return [*d, *np.cross(p, d)]


def _rest_sim(topology, axes, tips, **opt):
    ref = np.array([dq.from_position_quaternion(np.asarray(p, float), np.array([1.0, 0.0, 0.0, 0.0])) for p in tips])
    targets = np.repeat(ref[:, None], 3, axis=1)
    return sim_model(topology, np.asarray(axes, float), ref, targets, np.zeros((3, len(axes))),
                     options=SimOptions.make(**opt), scale=1.0)


def _capsule(model, name):
    """World end points (qpos = 0) and radius of capsule geom ``name``, from MuJoCo's compiled fields."""
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
    z = np.zeros(9)
    mujoco.mju_quat2Mat(z, model.geom_quat[g])
    d = z.reshape(3, 3)[:, 2] * model.geom_size[g, 1]
    return sorted([tuple(model.geom_pos[g] - d), tuple(model.geom_pos[g] + d)]), model.geom_size[g, 0]


def test_housings_span_the_attachment_feet_and_links_run_along_the_common_normals():
    # Hand-derived design (L = 1 m): j0 the z axis, j1 along x through (0, 1, 2), j2 along z through
    # (3, 2, 0), fingertip at (3.5, 2, 0.5). Common normals: j0-j1 from (0, 0, 2) to (0, 1, 2),
    # j1-j2 from (3, 1, 2) to (3, 2, 2); the fingertip's foot on j2 is (3, 2, 0.5).
    axes = [_line([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]), _line([1.0, 0.0, 0.0], [0.0, 1.0, 2.0]),
            _line([0.0, 0.0, 1.0], [3.0, 2.0, 0.0])]
    sim = _rest_sim("3", axes, [[3.5, 2.0, 0.5]])
    model, _ = strict_model(sim.xml)
    rs, rl = 0.035, 0.02  # default shaft and link radii times L = 1 m
    want = {
        # j0 has one foot: the housing gets the minimum length, 2 radii centred on it.
        "housing0": ([(0.0, 0.0, 2.0 - rs), (0.0, 0.0, 2.0 + rs)], rs),
        "housing1": ([(0.0, 1.0, 2.0), (3.0, 1.0, 2.0)], rs),  # incoming foot -> outgoing foot
        "housing2": ([(3.0, 2.0, 0.5), (3.0, 2.0, 2.0)], rs),  # finger foot -> incoming foot
        "link1": ([(0.0, 0.0, 2.0), (0.0, 1.0, 2.0)], rl),
        "link2": ([(3.0, 1.0, 2.0), (3.0, 2.0, 2.0)], rl),
        "finger1": ([(3.0, 2.0, 0.5), (3.5, 2.0, 0.5)], rl),
    }
    colliding = {model.geom(g).name for g in range(model.ngeom) if model.geom_contype[g]}
    assert colliding == set(want)  # no display-sized joint cylinder left in the collision set
    for name, (ends, r) in want.items():
        got, radius = _capsule(model, name)
        np.testing.assert_allclose(got, ends, atol=1e-12, err_msg=name)
        assert radius == pytest.approx(r, rel=1e-15)
    # Mass follows the new geometry: density x the capsule volumes measured by hand.
    def cap(r, length):
        return np.pi * r * r * length + 4.0 / 3.0 * np.pi * r ** 3
    expected = 2700.0 * np.array([cap(rs, 2 * rs) + cap(rl, 1.0), cap(rs, 3.0) + cap(rl, 1.0),
                                  cap(rs, 1.5) + cap(rl, 0.5)])
    bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"b{k}") for k in range(3)]
    np.testing.assert_allclose(model.body_mass[bodies], expected, rtol=1e-12)
    np.testing.assert_allclose(sim.body_mass, expected, rtol=1e-12)
