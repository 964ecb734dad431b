"""simgen: MuJoCo models of candidate designs (issue 5). MuJoCo is the oracle.

Tolerances: joint lines and position-1 fingertip poses are copied into the model, so MuJoCo
must reproduce them to rounding (1e-12, absolute on task scales of ~10-20); poses at the
other task positions go through two independent forward kinematics (MuJoCo's and
:mod:`synth.kinematics`), each with ~1e-15 relative rounding per joint, hence 1e-9 relative
to the task's length scale, as the issue states.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import conftest
import mujoco
import numpy as np
import pytest

import simgen
from hands_kernel.errors import InputError
from synth import dq, kinematics, lines
from synth.families import binary_hand
from synth.groundtruth import ground_truth_task
from synth.task import task_from_dict
from synth.topology import parse

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

GOLDEN = Path(__file__).parent / "golden" / "simgen_s1.xml"
TOPOLOGIES = [binary_hand(s).notation for s in range(5)] + [
    "2-(1-(1,1),1)", "2-(1,1-(1,1-(1,1)))",  # pruned binary hands
    "1-(0-(1,1),2)", "0-(0,1)", "2-(2,3)",  # joint-less edges, an empty branch, longer edges
]


# -- helpers shared with test_simgen_cli.py ------------------------------------------------
def design(topology, seed=0):
    """``(task, axes (J, 6), angles (M, J))`` of a random exact ground-truth task."""
    tj, axes, angles = ground_truth_task(topology, seed=seed)
    return task_from_dict(tj, f"<ground truth {topology} seed {seed}>"), axes, angles


def make_run(root: Path, topology="2-(1-(1,1),1)", seed=0, ids=(0,), **fields) -> Path:
    """:func:`conftest.make_run` with this module's pruned hand: rank 0 exact, the rest random lines."""
    return conftest.make_run(root, topology, seed, ids=ids, **fields)


def strict_model(source) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Compile an XML string or MjSpec and run ``mj_forward``; any MuJoCo warning fails."""
    messages = []
    old = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            model = mujoco.MjModel.from_xml_string(source) if isinstance(source, str) else source.compile()
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
    finally:
        mujoco.set_mju_user_warning(old)
    assert not messages, messages
    assert all(w.number == 0 for w in data.warning), [(i, w.number) for i, w in enumerate(data.warning) if w.number]
    return model, data


def line_errors(point, direction, axes):
    """Distance of ``point`` ``(J, 3)`` from each line and angle from ``direction`` to ``s`` (same sense)."""
    s, s0 = axes[:, :3], axes[:, 3:]
    dist = np.linalg.norm(np.cross(point, s) - s0, axis=-1)
    ang = np.arctan2(np.linalg.norm(np.cross(direction, s), axis=-1), np.sum(direction * s, -1))
    return dist, ang


def site_poses(data, ids):
    return data.site_xpos[ids].copy(), data.site_xmat[ids].reshape(-1, 3, 3).copy()


def expected_poses(poses):
    t, q = dq.to_position_quaternion(poses)
    return t, dq.matrix_from_quat(q)


# -- the model reproduces the design ---------------------------------------------------------
@pytest.mark.parametrize("topology", TOPOLOGIES)
def test_model_compiles_cleanly_and_reproduces_the_design(topology):
    seeds = (1,) if parse(topology).joint_count > 16 else (1, 2, 3)
    for seed in seeds:
        task, axes, angles = design(topology, seed)
        L = task.length_scale
        model, data = strict_model(simgen.build_spec(task.topology, axes, task.reference_poses, task.poses))
        mp = simgen.DesignMapping(model, task.topology)
        assert model.njnt == task.topology.joint_count and model.nu == 0
        assert np.all(model.body_pos == 0) and np.all(model.body_quat == (1, 0, 0, 0))
        assert np.all(model.qpos0 == 0) and np.all(model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
        # qpos = 0: each joint on exactly the candidate's line, each tip at its position-1 pose.
        mujoco.mj_kinematics(model, data)
        dist, ang = line_errors(data.xanchor[mp.joint_ids], data.xaxis[mp.joint_ids], axes)
        assert dist.max(initial=0) <= 1e-12 and ang.max(initial=0) <= 1e-12, (dist.max(initial=0), ang.max(initial=0))
        t, R = expected_poses(task.reference_poses)
        x, X = site_poses(data, mp.site_ids)
        assert np.abs(x - t).max() <= 1e-12 * L and np.abs(X - R).max() <= 1e-12
        # The other task positions: MuJoCo's forward kinematics against Eq. (1).
        for m in range(1, angles.shape[0]):
            data.qpos[mp.qpos_addresses] = angles[m]
            mujoco.mj_kinematics(model, data)
            t, R = expected_poses(kinematics.fingertip_poses(task.topology, axes, angles[m], task.reference_poses))
            x, X = site_poses(data, mp.site_ids)
            assert np.abs(x - t).max() <= 1e-9 * L and np.abs(X - R).max() <= 1e-9
            # ... which are also the task's poses (exact task): the target sites sit there.
            tx, tX = site_poses(data, mp.target_site_ids[:, m])
            assert np.abs(x - tx).max() <= 1e-9 * L and np.abs(X - tX).max() <= 1e-9


@pytest.mark.parametrize("topology,collision", [
    ("2-(1-(1,1),1)", False), (binary_hand(3).notation, True), ("1-(0-(1,1),2)", False), ("0-(0,1)", True),
])
def test_xml_reloads_to_the_identical_model(topology, collision):
    task, axes, _ = design(topology, 5)
    spec = simgen.build_spec(task.topology, axes, task.reference_poses, task.poses, collision=collision)
    xml = simgen.model_xml(spec)
    assert xml == simgen.model_xml(task.topology, axes, task.reference_poses, task.poses, collision=collision)
    built = spec.compile()
    reloaded, data = strict_model(xml)
    mp = simgen.DesignMapping(reloaded, task.topology)
    compared = 0
    for name in dir(built):
        a = getattr(built, name)
        if name.startswith("_") or not isinstance(a, np.ndarray) or a.dtype.kind not in "fiu":
            continue
        np.testing.assert_array_equal(a, getattr(reloaded, name), err_msg=name)
        compared += 1
    assert compared > 50
    # The requirement stated directly: axes and site poses to 1e-12.
    dist, ang = line_errors(reloaded.jnt_pos[mp.joint_ids], reloaded.jnt_axis[mp.joint_ids], axes)
    assert dist.max() <= 1e-12 and ang.max() <= 1e-12
    t, q = dq.to_position_quaternion(task.reference_poses)
    sq = reloaded.site_quat[mp.site_ids]
    assert np.abs(reloaded.site_pos[mp.site_ids] - t).max() <= 1e-12
    assert np.abs(np.abs(np.sum(sq * q, -1)) - 1).max() <= 1e-12


def test_compile_spec_turns_mujoco_warnings_into_errors():
    # A spec MuJoCo compiles with a warning (a non-rigid flex) must not pass for a clean model.
    spec = mujoco.MjSpec.from_string("""<mujoco><worldbody><flexcomp name="f" type="grid" count="3 3 1"
        spacing=".05 .05 .05" radius=".01" dim="2"/></worldbody></mujoco>""")
    with pytest.raises(simgen.ModelError, match="warned"):
        simgen.compile_spec(spec)
    with pytest.raises(simgen.ModelError, match="rejected"):
        bad = mujoco.MjSpec()
        bad.worldbody.add_geom()  # zero size
        simgen.compile_spec(bad)


def test_model_xml_refuses_what_it_cannot_write():
    task, axes, _ = design("2-(1,1)", 0)
    spec = simgen.build_spec(task.topology, axes, task.reference_poses)
    spec.add_actuator(target="j0", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    with pytest.raises(ValueError, match="actuators"):
        simgen.model_xml(spec)
    with pytest.raises(TypeError):
        simgen.model_xml(task.topology, axes)


def test_geometry_scales_with_the_task_and_collision_is_optional():
    task, axes, _ = design("2-(1-(1,1),1)", 3)
    small = 1e-3  # the same design in kilometres instead of metres
    scaled_axes = np.concatenate([axes[:, :3], axes[:, 3:] * small], -1)
    t, q = dq.to_position_quaternion(task.reference_poses)
    scaled_ref = dq.from_position_quaternion(t * small, q)
    m1 = simgen.build_model(task.topology, axes, task.reference_poses)
    m2, _ = strict_model(simgen.build_spec(task.topology, scaled_axes, scaled_ref))
    np.testing.assert_allclose(m2.geom_size, m1.geom_size * small, rtol=1e-12)
    np.testing.assert_allclose(m2.geom_pos, m1.geom_pos * small, rtol=1e-9, atol=1e-12 * small * task.length_scale)
    assert not m1.geom_contype.any() and not m1.geom_conaffinity.any()
    mc, dc = strict_model(simgen.build_spec(task.topology, axes, task.reference_poses, collision=True))
    names = [mujoco.mj_id2name(mc, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(mc.ngeom)]
    frame = np.array([n.startswith("tip") for n in names])
    assert (mc.geom_contype[~frame] == 1).all() and (mc.geom_contype[frame] == 0).all()
    assert 'contype="1"' in simgen.model_xml(task.topology, axes, task.reference_poses, collision=True)


def test_degenerate_axis_pairs_give_clean_models():
    """Parallel, nearly parallel, intersecting and coincident consecutive axes: the common
    normal is undefined or its feet are far away; the model must still compile cleanly, keep
    its geometry near the hand (clamped feet) and move exactly as Eq. (1)."""
    topo = parse("2-(1,1)")
    rng = np.random.default_rng(4)
    s0 = np.array([0.0, 0.0, 1.0])
    tilt = np.array([1e-10, 0.0, 1.0])
    axes = np.stack([
        lines.from_point_direction([1.0, 2.0, 0.0], s0),
        lines.from_point_direction([4.0, -1.0, 0.0], tilt),  # nearly parallel to joint 0
        lines.from_point_direction([4.0, -1.0, 3.0], [1.0, 0.0, 0.0]),  # meets joint 1
        lines.from_point_direction([4.0, -1.0, 7.0], tilt),  # the same line as joint 1
    ])
    ref = dq.random(rng, (2,), translation_scale=5.0)
    angles = rng.uniform(-2, 2, size=(3, 4))
    angles[0] = 0
    model, data = strict_model(simgen.build_spec(topo, axes, ref))
    L = simgen.geometry.length_scale(axes, ref)
    assert np.abs(model.geom_pos).max() < 10 * L
    mp = simgen.DesignMapping(model, topo)
    for q in angles:
        data.qpos[mp.qpos_addresses] = q
        mujoco.mj_kinematics(model, data)
        t, R = expected_poses(kinematics.fingertip_poses(topo, axes, q, ref))
        x, X = site_poses(data, mp.site_ids)
        assert np.abs(x - t).max() <= 1e-9 * L and np.abs(X - R).max() <= 1e-9


# -- golden file -------------------------------------------------------------------------
def golden_xml() -> str:
    # No targets: they come from sin/cos, whose last bit may differ between numpy builds; the
    # axes and position-1 poses here use only correctly rounded arithmetic.
    tj, axes, _ = ground_truth_task(binary_hand(1), seed=7)
    task = task_from_dict(tj)
    return simgen.model_xml(task.topology, axes, task.reference_poses, name="golden_s1")


def test_golden_xml():
    text = golden_xml()
    if os.environ.get("SIMGEN_REGEN_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(text)
    assert GOLDEN.exists(), "no golden file: run with SIMGEN_REGEN_GOLDEN=1 once"
    assert text == GOLDEN.read_text(), ("simgen XML changed: check it, then "
                                        "SIMGEN_REGEN_GOLDEN=1 pytest tests/test_simgen.py")
    model, _ = strict_model(GOLDEN.read_text())
    assert model.njnt == 4 and model.nsite == 2


# -- in-place design mapping ---------------------------------------------------------------
@pytest.mark.parametrize("topology", ["2-(1-(1,1),1)", binary_hand(2).notation, "1-(0-(1,1),2)"])
def test_in_place_apply_equals_a_fresh_model(topology):
    task_a, axes_a, _ = design(topology, 11)
    task_b, axes_b, angles_b = design(topology, 12)
    model = simgen.build_model(task_a.topology, axes_a, task_a.reference_poses, task_a.poses)
    fresh = simgen.build_model(task_b.topology, axes_b, task_b.reference_poses, task_b.poses)
    mp = simgen.DesignMapping(model, task_a.topology)
    before = model.jnt_pos.copy()
    mp.apply(model, axes_b, task_b.reference_poses, task_b.poses, constants=True)
    assert not np.array_equal(before, model.jnt_pos)
    for name in dir(fresh):
        a = getattr(fresh, name)
        if not name.startswith("_") and isinstance(a, np.ndarray) and a.dtype.kind == "f":
            np.testing.assert_array_equal(getattr(model, name), a, err_msg=name)
    d1, d2 = mujoco.MjData(model), mujoco.MjData(fresh)
    fm = simgen.DesignMapping(fresh, task_b.topology)
    for m in range(angles_b.shape[0]):
        d1.qpos[mp.qpos_addresses] = angles_b[m]
        d2.qpos[fm.qpos_addresses] = angles_b[m]
        mujoco.mj_kinematics(model, d1)
        mujoco.mj_kinematics(fresh, d2)
        for f in ("site_xpos", "site_xmat", "xanchor", "xaxis", "geom_xpos", "geom_xmat", "xpos", "xquat"):
            np.testing.assert_array_equal(getattr(d1, f), getattr(d2, f), err_msg=f)


def test_kinematic_apply_and_mapping_checks():
    topo = "2-(1-(1,1),1)"
    task_a, axes_a, _ = design(topo, 1)
    task_b, axes_b, angles_b = design(topo, 2)
    model = simgen.build_model(task_a.topology, axes_a, task_a.reference_poses)
    fresh = simgen.build_model(task_b.topology, axes_b, task_b.reference_poses)
    mp = simgen.DesignMapping(model, topo)
    geom_before = model.geom_pos.copy()
    mp.apply(model, axes_b, task_b.reference_poses, geometry=False)
    np.testing.assert_array_equal(model.geom_pos, geom_before)
    for f in ("jnt_pos", "jnt_axis", "site_pos", "site_quat"):
        np.testing.assert_array_equal(getattr(model, f), getattr(fresh, f), err_msg=f)
    assert mp.target_count == 0 and mp.joint_ids.shape == (6,) and mp.site_ids.shape == (3,)
    with pytest.raises(InputError, match="target positions"):
        mp.apply(model, axes_b, task_b.reference_poses, task_b.poses)
    with pytest.raises(InputError, match="joints"):
        simgen.DesignMapping(model, "2-(1,1)")
    with pytest.raises(InputError, match="no joint named"):
        simgen.DesignMapping(mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody>" + "".join(
                f'<body><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/><joint name="x{k}"/>' for k in range(6))
            + "</body>" * 6 + "</worldbody></mujoco>"), topo)


# -- bad input -----------------------------------------------------------------------------
def test_bad_designs_raise_input_errors():
    task, axes, _ = design("2-(1,1)", 0)
    ref = task.reference_poses
    bad = axes.copy()
    bad[2, 4] = np.nan
    with pytest.raises(InputError, match="joint 2 holds NaN"):
        simgen.build_model(task.topology, bad, ref)
    bad = axes.copy()
    bad[1, :3] = 0.0
    with pytest.raises(InputError, match="joint 1 has a zero-length direction"):
        simgen.build_model(task.topology, bad, ref)
    bad = axes.copy()
    bad[3, 3:] += 0.1 * bad[3, :3]  # s . s0 != 0: not a line
    with pytest.raises(InputError, match="joint 3 is not a unit Plücker line"):
        simgen.build_spec(task.topology, bad, ref)
    with pytest.raises(InputError, match=r"needs shape \(4, 6\)"):
        simgen.build_model(task.topology, axes[:3], ref)
    with pytest.raises(InputError, match=r"needs shape \(2, 8\)"):
        simgen.model_xml(task.topology, axes, ref[:1])
    bad = ref.copy()
    bad[1, 0] += 0.5
    with pytest.raises(InputError, match="fingertip 2 is not a unit dual quaternion"):
        simgen.build_model(task.topology, axes, bad)
