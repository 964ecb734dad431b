"""Physical validation against physics: statics, geometry, MuJoCo's own contacts and inverse dynamics.

Tolerances: holding torques of a single link are a sum of a handful of float64 products in
MuJoCo (~1e-15 relative), so 1e-6 relative is a wide margin that still catches a wrong mass,
lever or unit by far; capsule-capsule distances are closed-form in MuJoCo, hence 1e-9 of the
hand's size; payload linearity is exact up to rounding of sums of ~10 terms (1e-9 relative). A
servo's static sag ``tau / kp`` is the small-angle equilibrium: the fingertip moves by the lever
times the angle to ``O(angle^2)`` (``< 1e-4`` relative here), so 1e-3 relative.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from binary_hands.examples import get as get_example
from drive.catalogue import load_catalogue
from drive.trajectory import motion_of_duration
from hands_kernel.candidates import load_candidates
from hands_kernel.errors import InputError
from hands_kernel.rundir import RunDir
from simgen.options import SimOptions
from simgen.sim import compile_sim, sim_model
from synth import dq
from synth.motion import motion_angles
from synth.solve import solve_to_directory
from synth.task import task_from_dict
from validate import contacts, physics, servo
from validate.__main__ import main as validate_main

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

G = 9.81
RHO = 2700.0  # the default density (SimOptions)


def _pose(p):
    return dq.from_position_quaternion(np.asarray(p, float), np.array([1.0, 0.0, 0.0, 0.0]))


def _static(topology, axes, tips, scale=None, actuators=None, **opt):
    """A design at rest: every task position the same, all joint angles 0."""
    ref = np.array([_pose(p) for p in tips])
    targets = np.repeat(ref[:, None], 3, axis=1)
    angles = np.zeros((3, len(axes)))
    sim = sim_model(topology, np.asarray(axes, float), ref, targets, angles, options=SimOptions.make(**opt),
                    scale=scale, actuators=actuators)
    return sim, compile_sim(sim.xml), angles, targets


def _line(d, p):
    return [*d, *np.cross(p, d)]


# -- statics: m g r -----------------------------------------------------------------------------
def _single_link(length=1.0, payload=0.0, actuators=None, **opt):
    # Joint 0 on the x axis, fingertip ``length`` away along y: the finger is a capsule from the axis
    # to the tip; the housing sits on the axis and has no lever. The hand size is given (L = length)
    # so that the radii 0.02 L etc. are known numbers here.
    return _static("1", [[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]], [[0.0, length, 0.0]], scale=length, payload=payload,
                   actuators=actuators, **opt)


def test_single_link_holding_torque_is_m_g_r():
    sim, model, _, _ = _single_link()
    r = 0.02 * 1.0  # link radius 0.02 L with L = 1 m (the tip distance)
    m_finger = RHO * (np.pi * r * r * 1.0 + 4.0 / 3.0 * np.pi * r ** 3)  # a 1 m capsule
    expected = m_finger * G * 0.5  # its centre is 0.5 m from the axis, gravity -z, axis x
    tau = servo.holding_torques(model, sim)
    assert tau.shape == (3, 1)
    np.testing.assert_allclose(np.abs(tau[:, 0]), expected, rtol=1e-6)
    # The sign: gravity pulls the tip (+y) down, about +x that is a negative moment, so the
    # servo must push positive.
    assert (tau[:, 0] > 0).all()


def test_payload_raises_holding_torque_linearly():
    t = [servo.holding_torques(m, s)[0, 0] for s, m, _, _ in (_single_link(payload=p) for p in (0.0, 0.25, 0.5, 1.0))]
    # A point mass p at the tip, 1 m from the axis: p g 1 more, exactly linear.
    np.testing.assert_allclose(np.array(t[1:]) - t[0], G * np.array([0.25, 0.5, 1.0]), rtol=1e-9)


def test_holding_torques_on_a_hand_are_linear_in_the_payload():
    from synth.groundtruth import ground_truth_task

    tj, axes, angles = ground_truth_task("2-(1-(1,1),1-(1,1))", seed=4)
    task = task_from_dict(tj)
    tau = []
    for p in (0.0, 10.0, 20.0):
        sim = sim_model(task.topology, axes, task.reference_poses, task.poses, angles,
                        options=SimOptions.make(payload=p), scale=task.length_scale)
        tau.append(servo.holding_torques(compile_sim(sim.xml), sim))
    d1, d2 = tau[1] - tau[0], tau[2] - tau[0]
    np.testing.assert_allclose(d2, 2 * d1, rtol=1e-9, atol=1e-9 * np.abs(tau[0]).max())
    assert np.abs(d1).max() > 0


# -- self-collision: MuJoCo's sweep against geometry ----------------------------------------------
def _sibling_fingers(z2):
    # Root j0 along x at (y, z) = (0.5, -1); its children j1 (vertical through (1, 0)) and j2 (vertical
    # through (-1, -0.2)) are 2 m apart, so their housings are far from each other. Finger 1 runs from
    # line j1 to (-0.5, 0, 0.5) at height 0.5, finger 2 from line j2 to (0.5, 0.2, z2) at height z2:
    # seen from above they cross (finger 2 meets y = 0 at x = -0.25, inside finger 1's span).
    axes = [_line([1.0, 0.0, 0.0], [0.0, 0.5, -1.0]), _line([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
            _line([0.0, 0.0, 1.0], [-1.0, -0.2, 0.0])]
    return _static("1-(1,1)", axes, [[-0.5, 0.0, 0.5], [0.5, 0.2, z2]], scale=1.0)


def test_crossing_sibling_fingers_touch_by_twice_their_radius():
    sim, model, angles, _ = _sibling_fingers(0.5)
    assert ("finger1", "finger2") in sim.pairs or ("finger2", "finger1") in sim.pairs
    res = contacts.collision_sweep(model, sim, angles, frames=10)
    fc = res.first_contact
    assert res.self_collision and res.contact_frames == tuple(range(res.frames))
    assert sorted(fc["bodies"]) == ["b1", "b2"] and sorted(fc["geoms"]) == ["finger1", "finger2"]
    assert fc["depth"] == pytest.approx(2 * 0.02, rel=1e-9)  # centre lines cross: 2 r, L = 1 m


def test_fingers_apart_are_clear_at_their_geometric_distance_and_a_horizon_bounds_it():
    sim, model, angles, _ = _sibling_fingers(0.6)
    res = contacts.collision_sweep(model, sim, angles, frames=10, horizon=1.0)
    # Crossing 0.1 m apart vertically: the clearance is 0.1 - 2 r.
    assert not res.self_collision and res.first_contact is None and not res.clearance_is_bound
    assert res.min_clearance == pytest.approx(0.1 - 2 * 0.02, rel=1e-9)
    assert sorted(res.closest) == ["finger1", "finger2"]
    far = contacts.collision_sweep(model, sim, angles, frames=10, horizon=0.05)
    assert far.clearance_is_bound and far.min_clearance == pytest.approx(0.05, rel=1e-12)


def test_hand_geoms_meet_only_through_the_listed_pairs():
    # The automatic contacts between the hand's collision geoms are off (contype 2, conaffinity 1):
    # MuJoCo's own contact list of the sim model holds only explicit pairs.
    sim, model, angles, _ = _sibling_fingers(0.5)
    hand = [g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]]
    for g1 in hand:
        for g2 in hand:
            assert not (model.geom_contype[g1] & model.geom_conaffinity[g2])
    assert model.npair == len(sim.pairs)


# -- the actuated replay: servos against statics ---------------------------------------------------
def _servo_link(actuator, controller, payload=0.1, tolerance=1e-4):
    # A 0.1 m link (L = 0.1 m: link radius 2 mm, 3.4 g) holding a 100 g payload: about 0.1 N m.
    sim, model, angles, targets = _single_link(0.1, payload=payload, actuators=[actuator])
    traj = motion_of_duration(angles, 1.0).trajectory
    return sim, model, servo.actuated_replay(model, sim, traj, targets, tolerance, 0.5, controller)


def test_a_pd_servo_sags_by_its_torque_over_its_stiffness():
    a = load_catalogue().get("ROBOTIS DYNAMIXEL XL430-W250-T")
    sim, model, res = _servo_link(a, "pd")
    tau = servo.holding_torques(model, sim)[0, 0]
    kp = model.actuator_gainprm[0, 0]
    assert model.actuator_forcerange[0, 1] == a.stall_torque
    # static equilibrium kp (q* - q) = tau, over the 0.1 m lever
    np.testing.assert_allclose(res.tracking_position[1:, 0], tau / kp * 0.1, rtol=1e-3)
    # the sag (0.36 mm) never settles within 0.1 mm, and settles within 1 mm
    assert not res.saturated.any() and res.settling_time == np.inf
    assert np.isfinite(_servo_link(a, "pd", tolerance=1e-3)[2].settling_time)


def test_the_planned_torque_fed_forward_holds_without_sag():
    a = load_catalogue().get("ROBOTIS DYNAMIXEL XL430-W250-T")
    sim, model, res = _servo_link(a, "feedforward")
    tau = servo.holding_torques(model, sim)[0, 0]
    kp = model.actuator_gainprm[0, 0]
    assert res.tracking_position.max() < 1e-3 * tau / kp * 0.1  # far below the PD sag
    assert res.peak_actuator_force[0] == pytest.approx(tau, rel=1e-6)


def test_a_servo_below_the_holding_torque_saturates_and_drops():
    a = replace(load_catalogue().get("ROBOTIS DYNAMIXEL XL430-W250-T"), name="weak", stall_torque=0.05,
                continuous_torque=0.01)
    sim, model, res = _servo_link(a, "feedforward")
    assert servo.holding_torques(model, sim)[0, 0] > 0.05
    assert res.saturated.tolist() == [True]
    assert res.peak_actuator_force[0] == pytest.approx(0.05, rel=1e-12)
    assert res.tracking_position[-1, 0] > 1e-2 and res.settling_time == np.inf


def test_unknown_controller_is_an_input_error():
    a = load_catalogue().get("ROBOTIS DYNAMIXEL XL430-W250-T")
    with pytest.raises(InputError, match="--controller 'pid'"):
        _servo_link(a, "pid")


# -- runs: physics.json against MuJoCo on the shipped models --------------------------------------
@pytest.fixture(scope="module")
def hand4_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("phys") / "hand4"
    solve_to_directory(task_from_dict(get_example("hand4").task()), run, top=3)
    physics.physics_run(run, all=True, frames=20)
    return run


def _shipped(run, entry):
    cands = load_candidates(run)  # compact or flat, the angles every replay reads
    row = int(np.flatnonzero(cands.ids == entry["id"])[0])
    stem = RunDir(Path(run)).model_path(entry["id"], int(cands.candidate_count)).stem.split("_", 1)[1]
    assert (run / "models" / f"scene_{stem}.xml").exists()
    return mujoco.MjModel.from_xml_path(str(run / "models" / f"sim_{stem}.xml")), cands.angles[row]


def _joint_adr(model, J):
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{k}") for k in range(J)]
    return np.array([model.jnt_qposadr[i] for i in ids]), np.array([model.jnt_dofadr[i] for i in ids])


def test_contact_frames_are_mujocos_own_contacts_on_the_shipped_models(hand4_run):
    data = json.loads((hand4_run / "physics.json").read_text())
    assert len(data["candidates"]) == 3
    for entry in data["candidates"]:
        model, angles = _shipped(hand4_run, entry)
        d = mujoco.MjData(model)
        _, qpos, _ = motion_angles(angles, 20)
        qadr, _ = _joint_adr(model, qpos.shape[1])
        touching = []
        for q in qpos:
            d.qpos[qadr] = q
            mujoco.mj_forward(model, d)
            touching.append(bool((d.contact.dist[:d.ncon] < 0).any()))
        assert entry["contact_frames"] == [f for f, t in enumerate(touching) if t]
        assert entry["self_collision"] == any(touching)
        assert entry["passed"] == (not entry["failures"])
        assert np.shape(entry["holding_torque"]) == (3, qpos.shape[1])
        assert len(entry["tracking_error"]) == 3 and set(entry["tracking_error"][0]) == {"position", "orientation"}


def test_shipped_models_carry_the_hand_mass_with_its_actuators(hand4_run):
    cat = load_catalogue()
    data = json.loads((hand4_run / "physics.json").read_text())
    for entry in data["candidates"]:
        model, _ = _shipped(hand4_run, entry)
        drive = entry["drive"]
        names = [j["actuator"] for j in drive["joints"]]
        assert drive["actuator_mass_kg"] == pytest.approx(sum(cat.get(n).mass for n in names), rel=1e-12)
        assert float(model.body_mass.sum()) == pytest.approx(drive["hand_mass_kg"], rel=1e-12)
        motors = [g for g in range(model.ngeom) if model.geom(g).name.startswith("motor")]
        assert len(motors) == len(names)
        # each actuator's box, with its datasheet mass, is in the model; its gains are its own
        for k, name in enumerate(names):
            a = cat.get(name)
            act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"j{k}")
            assert model.actuator_forcerange[act].tolist() == [-a.stall_torque, a.stall_torque]
            assert -model.actuator_biasprm[act, 2] == pytest.approx(a.stall_torque / a.no_load_speed, rel=1e-12)


def test_required_torques_are_an_independent_inverse_dynamics_of_the_shipped_model(hand4_run):
    # The documented trajectory (docs/method.md, Section 14) rebuilt with scipy's clamped cubic
    # spline from physics.json's segment durations, and MuJoCo's mj_inverse on the shipped file.
    data = json.loads((hand4_run / "physics.json").read_text())
    for entry in data["candidates"]:
        model, angles = _shipped(hand4_run, entry)
        J = angles.shape[1]
        knots = np.concatenate([[0.0], np.cumsum(entry["drive"]["motion"]["segment_durations_s"])])
        spline = CubicSpline(knots, np.unwrap(angles, axis=0), bc_type="clamped")
        qadr, dadr = _joint_adr(model, J)
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        d = mujoco.MjData(model)
        for j in entry["drive"]["joints"]:
            t = j["peak_torque_time_s"]
            d.qpos[qadr], d.qvel[dadr], d.qacc[dadr] = spline(t), spline(t, 1), spline(t, 2)
            mujoco.mj_inverse(model, d)
            assert abs(d.qfrc_inverse[dadr[j["joint"]]]) == pytest.approx(j["peak_torque_nm"], rel=1e-9)


def test_physics_ranking_orders_by_clearance_peak_torque_and_mass(hand4_run, capsys):
    data = json.loads((hand4_run / "physics.json").read_text())
    by_id = {e["id"]: e for e in data["candidates"]}
    # Independent oracle: the per-candidate numbers of physics.json itself, sorted here.
    want_c = sorted(by_id, key=lambda i: -by_id[i]["min_clearance"])
    want_t = sorted(by_id, key=lambda i: max(j["peak_torque_nm"] for j in by_id[i]["drive"]["joints"]))
    want_m = sorted(by_id, key=lambda i: by_id[i]["drive"]["hand_mass_kg"])
    assert data["ranking"]["clearance"]["ids"] == want_c
    assert data["ranking"]["peak_torque"]["ids"] == want_t
    assert data["ranking"]["mass"]["ids"] == want_m
    validate_main(["physics", str(hand4_run), "--all", "--frames", "20", "--rank-by", "peak_torque"])
    rows = [ln.split()[0] for ln in capsys.readouterr().out.splitlines()[2:5]]
    assert [int(r) for r in rows] == want_t


def test_cli_exit_statuses_and_one_line_errors(hand4_run, capsys):
    status = validate_main(["physics", str(hand4_run), "--top", "1", "--payload", "0.05", "--density", "1240"])
    out = capsys.readouterr().out
    data = json.loads((hand4_run / "physics.json").read_text())
    assert status == (0 if data["passed"] else 1)
    assert data["settings"]["options"]["payload"] == 0.05 and data["settings"]["options"]["density"] == 1240.0
    assert f"candidate {data['candidates'][0]['id']}: actuators " in out
    for bad in (["--payload", "-1"], ["--density", "-2700"], ["--link-radius", "-0.1"], ["--duration", "0"],
                ["--actuator", "j0=No Such Servo"], ["--controller", "pid"], ["--safety-factor", "0.5"]):
        assert validate_main(["physics", str(hand4_run), "--top", "1", *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and bad[0].split("=")[0] in err, err
    empty = hand4_run.parent / "no-models"
    empty.mkdir()
    for f in ("task.json", "candidates.npz"):
        (empty / f).write_bytes((hand4_run / f).read_bytes())
    assert validate_main(["physics", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "no candidate models" in err and err.count("\n") == 1


def test_unknown_unit_is_refused_by_the_task_parser_in_one_line():
    from simgen.options import task_unit

    bad = dict(get_example("rr").task(), unit="furlong")
    with pytest.raises(InputError) as exc:
        task_from_dict(bad, "t.json")
    assert str(exc.value) == 't.json: field \'unit\': "furlong" is not one of m, cm, mm'
    # The physics readers take the parsed unit; a valid one passes through unchanged.
    assert task_unit(task_from_dict(dict(bad, unit="cm"))) == "cm"


# -- the verdicts the issue names ------------------------------------------------------------------
def test_paper_candidates_0_and_1_are_built_driven_and_clear(tmp_path, capsys):
    from hands_kernel.fileio import MANIFEST

    out = tmp_path / "run"
    status = validate_main(["run", "--example", "paper", "-o", str(out), "--no-record", "--no-progress",
                            "--frames", "10"])
    text = capsys.readouterr().out
    data = json.loads((out / "physics.json").read_text())
    emb = json.loads((out / "embodiment.json").read_text())
    assert status == (0 if data["passed"] else 1)
    by_id = {e["id"]: e for e in data["candidates"]}
    for cid in (0, 1):
        e = by_id[cid]
        assert e["embodiment"]["certified_clearance"] > 0 and e["contact_frames"] == [] and not e["self_collision"]
        assert e["drive"]["drivable"] and 0 < e["drive"]["duration_s"] < 60
    # the default (common-normal) embodiment of candidate 1 collides; the searched one does not
    e1 = next(c for c in emb["candidates"] if c["id"] == 1)
    assert e1["default"]["certified_clearance"] < 0 < e1["searched"]["certified_clearance"]
    assert "kin pos err" in text and "peak N m" in text and "candidate 0: actuators " in text
    files = set(json.loads((out / MANIFEST).read_text())["files"])
    stems = [p.name for p in (out / "models").glob("*.xml") if p.name.startswith(("sim_", "scene_"))]
    assert {"physics.json", "embodiment.json"} <= files and stems and all(f"models/{s}" in files for s in stems)


def _paper_run(tmp_path, **task_changes):
    run = tmp_path / "paper"
    solve_to_directory(task_from_dict(dict(get_example("paper").task(), **task_changes)), run, top=1)
    return run


def test_a_nineteen_metre_hand_is_not_drivable_and_names_the_joint(tmp_path, capsys):
    run = _paper_run(tmp_path, unit="m")  # the paper's centimetres read as metres
    assert validate_main(["physics", str(run), "--top", "1", "--frames", "10"]) == 1
    out = capsys.readouterr().out
    data = json.loads((run / "physics.json").read_text())["candidates"][0]
    assert "not_drivable" in data["failures"] and not data["drive"]["drivable"]
    short = [j for j in data["drive"]["joints"] if j["shortfall"]]
    assert short and all(j["shortfall"].startswith(f"joint {j['joint']}, ") for j in short)
    assert f"not drivable with this catalogue: {data['drive']['message']}" in out and "joint " in out


def test_only_a_tenth_of_a_newton_metre_is_not_drivable_and_names_the_joint(tmp_path, capsys):
    cat = load_catalogue()
    doc = json.loads(Path(cat.where).read_text())
    weak = dict(doc["actuators"][0], name="Weak 0.1", stall_torque=0.1, continuous_torque=0.05)
    (tmp_path / "weak.json").write_text(json.dumps(dict(doc, actuators=[weak])))
    run = _paper_run(tmp_path)
    assert validate_main(["physics", str(run), "--top", "1", "--frames", "10",
                          "--catalogue", str(tmp_path / "weak.json")]) == 1
    out = capsys.readouterr().out
    data = json.loads((run / "physics.json").read_text())["candidates"][0]
    assert "not_drivable" in data["failures"]
    short = [j for j in data["drive"]["joints"] if j["shortfall"]]
    assert short and all("Weak 0.1" in j["shortfall"] and j["shortfall"].startswith(f"joint {j['joint']}, ")
                         for j in short)
    assert "not drivable with this catalogue" in out
