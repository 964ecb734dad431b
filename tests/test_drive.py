"""drive: the actuator catalogue, the motion in seconds, inverse-dynamics torques, the assignment.

Oracles: the catalogue's numbers against the datasheet text each entry quotes; the trajectory
against scipy's CubicSpline (an independent implementation) on the same knots, its derivatives
against finite differences of itself, the fastest motion against the closed form of one segment,
a brute-force search over shapes and dense sampling; the torques against independent
``mj_inverse`` calls on states from scipy's spline, against MuJoCo's ``qfrc_bias`` at the
keyframes and against the pendulum's equation of motion; the assignment against a brute-force
search of the catalogue with the criteria written out here.
"""

from __future__ import annotations

import json
import math
import re

import mujoco
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from drive.assign import DEFAULT_CONTINUOUS_FRACTION, DEFAULT_SAFETY_FACTOR, assign_actuators, check_actuator
from drive.catalogue import FORMAT, load_catalogue, parse_catalogue
from drive.dynamics import Friction, required_torques
from drive.trajectory import fastest_motion, motion_of_duration, sample_times, timed_spline
from hands_kernel.errors import InputError
from synth.kinematics import unwrap_angles
from synth.spline import clamped_spline

G = 9.81


# --------------------------------------------------------------------------- the catalogue
#: Where each hobby servo's quoted datasheet text gives the figures at the entry's voltage.
HOBBY = {"TowerPro SG90": (r"stall torque ([\d.]+) kgf\.cm", r"operating speed ([\d.]+) s/60"),
         "TowerPro MG90S": (r"([\d.]+) kgf\.cm \(6 V\)", r"([\d.]+) s/60 degree \(6 V\)"),
         "Hitec HS-311": (r"at 6\.0 V: ([\d.]+) kg\.cm", r"at 6\.0 V: [\d.]+ kg\.cm \([^)]*\), ([\d.]+) s/60")}

def test_builtin_catalogue_figures_are_the_datasheets_own():
    """Every number of the built-in file is the datasheet's printed figure (quoted in the entry's
    ``datasheet`` text) converted by the stated factor; nothing is invented."""
    cat = load_catalogue()
    assert len(cat) >= 15
    kinds = {a.kind for a in cat}
    assert {"micro smart servo", "smart servo", "hobby servo"} <= kinds
    assert min(a.stall_torque for a in cat) < 0.2 and max(a.stall_torque for a in cat) > 10.0
    for a in cat:
        text = a.datasheet
        assert a.source.maker and a.source.title, a.name
        for field in ("continuous_torque", "reflected_inertia", "shaft_axis"):
            if getattr(a, field) is None:
                assert field.replace("_", " ") in a.notes, (a.name, field)
        if a.source.maker == "ROBOTIS":
            stall = float(re.search(r"stall torque ([\d.]+) N\.m \(at ([\d.]+) V", text).group(1))
            volt = float(re.search(r"stall torque [\d.]+ N\.m \(at ([\d.]+) V", text).group(1))
            rpm = float(re.search(r"no-load speed ([\d.]+) rev/min", text).group(1))
            grams = float(re.search(r"weight ([\d.]+) g", text).group(1))
            dims = [float(x) for x in re.search(r"\(W x H x D\) ([\d.]+) x ([\d.]+) x ([\d.]+) mm", text).groups()]
            assert a.source.url.startswith("https://emanual.robotis.com/docs/en/dxl/")
            assert (a.stall_torque, a.voltage) == (stall, volt)
            assert a.no_load_speed == pytest.approx(rpm * 2 * math.pi / 60, rel=1e-15)
        else:  # hobby servos: kgf.cm and s/60 degree at the entry's voltage
            torque_re, speed_re = HOBBY[a.name]
            kgf = float(re.search(torque_re, text).group(1))
            sec = float(re.search(speed_re, text).group(1))
            grams = float(re.search(r"weight ([\d.]+) g", text).group(1))
            dims = [float(x) for x in re.search(r"([\d.]+) x ([\d.]+) x ([\d.]+) mm", text).groups()]
            assert a.stall_torque == pytest.approx(kgf * 0.0980665, rel=1e-15), a.name
            assert a.no_load_speed == pytest.approx(math.pi / 3 / sec, rel=1e-15), a.name
            assert a.shaft_axis == 2
        assert a.mass == pytest.approx(grams / 1000, rel=1e-15), a.name
        assert list(a.size) == pytest.approx([d / 1000 for d in dims], rel=1e-15), a.name


def _entry(**kw):
    e = {"name": "Test servo", "stall_torque": 1.0, "continuous_torque": 0.3, "no_load_speed": 5.0, "mass": 0.05,
         "size": [0.03, 0.04, 0.02], "shaft_axis": 2, "reflected_inertia": 1e-4, "voltage": 12.0,
         "source": {"maker": "Acme", "title": "Test datasheet", "url": "https://example.org/ds.pdf"}}
    e.update(kw)
    return e


def _write(tmp_path, doc, name="cat.json"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def test_user_catalogue_reads_back():
    doc = {"format": FORMAT, "actuators": [_entry(), _entry(name="B", continuous_torque=None, notes="not given",
                                                            coulomb_friction=0.01, viscous_friction=0.002)]}
    cat = parse_catalogue(doc, "mine.json")
    assert cat.names == ("Test servo", "B")
    assert cat.get("B").continuous_torque is None and cat.get("B").coulomb_friction == 0.01
    assert parse_catalogue({"format": FORMAT, "actuators": [a.to_dict() for a in cat]}, "again").names == cat.names


@pytest.mark.parametrize("doc, expect", [
    ({"format": FORMAT, "actuators": []}, "field 'actuators': the catalogue is empty"),
    ({"format": FORMAT}, "field 'actuators': expected a list"),
    ({"format": "other/1", "actuators": [_entry()]}, "field 'format'"),
    ({"format": FORMAT, "actuators": [_entry()], "extra": 1}, "unknown top-level field 'extra'"),
    ({"format": FORMAT, "actuators": [_entry(colour="red")]}, "actuator 0 (Test servo): unknown field 'colour'"),
    ({"format": FORMAT, "actuators": [{k: v for k, v in _entry().items() if k != "mass"}]},
     "actuator 0 (Test servo): missing field 'mass'"),
    ({"format": FORMAT, "actuators": [_entry(stall_torque=-1.0)]}, "field 'stall_torque': must be a positive"),
    ({"format": FORMAT, "actuators": [_entry(stall_torque=0)]}, "field 'stall_torque': must be a positive"),
    ({"format": FORMAT, "actuators": [_entry(continuous_torque=-0.1)]}, "field 'continuous_torque': must be a pos"),
    ({"format": FORMAT, "actuators": [_entry(no_load_speed=0.0)]}, "field 'no_load_speed': must be a positive"),
    ({"format": FORMAT, "actuators": [_entry(mass=-0.01)]}, "field 'mass': must be a positive"),
    ({"format": FORMAT, "actuators": [_entry(mass=True)]}, "field 'mass': expected a number"),
    ({"format": FORMAT, "actuators": [_entry(stall_torque="2")]}, "field 'stall_torque': expected a number"),
    ({"format": FORMAT, "actuators": [_entry(continuous_torque=2.0)]}, "exceeds the stall torque"),
    ({"format": FORMAT, "actuators": [_entry(size=[0.1, 0.2])]}, "field 'size'"),
    ({"format": FORMAT, "actuators": [_entry(shaft_axis=3)]}, "field 'shaft_axis'"),
    ({"format": FORMAT, "actuators": [_entry(reflected_inertia=None)]}, "field 'reflected_inertia' is null"),
    ({"format": FORMAT, "actuators": [_entry(source={"maker": "A", "title": "T"})]}, "missing field 'url'"),
    ({"format": FORMAT, "actuators": [_entry(viscous_friction=-1.0)]}, "field 'viscous_friction': must be 0"),
    ({"format": FORMAT, "actuators": [_entry(), _entry()]}, "actuator 1: field 'name': 'Test servo' repeats"),
    ([1, 2], "expected a JSON object"),
])
def test_bad_catalogue_is_one_line_naming_file_entry_and_field(tmp_path, doc, expect):
    p = _write(tmp_path, doc)
    with pytest.raises(InputError) as e:
        load_catalogue(p)
    msg = str(e.value)
    assert expect in msg and str(p) in msg and "\n" not in msg, msg


def test_catalogue_file_faults(tmp_path):
    for text, expect in (("{not json", "not valid JSON"), (None, "not found")):
        p = tmp_path / "c.json" if text is None else _write(tmp_path, text)
        with pytest.raises(InputError, match=expect):
            load_catalogue(p)


# --------------------------------------------------------------------------- the trajectory
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("M", [2, 3, 5])
def test_timed_spline_is_scipys_clamped_spline_on_the_same_knots(M, seed):
    rng = np.random.default_rng(100 * M + seed)
    y = rng.normal(size=(M, 4)) * rng.uniform(0.1, 2.0)
    h = rng.uniform(0.05, 3.0, M - 1)
    tr = timed_spline(y, h, unwrap=False)
    cs = CubicSpline(np.concatenate([[0], np.cumsum(h)]), y, bc_type="clamped")
    t = np.concatenate([np.linspace(0, tr.duration, 777), tr.knots])
    q, qd, qdd = tr.evaluate(t)
    scale = np.abs(y).max()
    for k, got in enumerate((q, qd, qdd)):
        np.testing.assert_allclose(got, cs(t, k), rtol=0, atol=1e-11 * scale / h.min() ** k)
    np.testing.assert_array_equal(tr.evaluate(tr.knots[:-1])[0], y[:-1])  # the task angles, exactly
    # derivatives against finite differences of the positions themselves
    ti = np.linspace(0.01, tr.duration - 0.01, 101)
    e = 1e-5 * h.min()
    dq = (tr.evaluate(ti + e)[0] - tr.evaluate(ti - e)[0]) / (2 * e)
    ddq = (tr.evaluate(ti + e)[1] - tr.evaluate(ti - e)[1]) / (2 * e)
    np.testing.assert_allclose(dq, tr.evaluate(ti)[1], rtol=0, atol=1e-6 * scale / h.min())
    np.testing.assert_allclose(ddq, tr.evaluate(ti)[2], rtol=0, atol=1e-5 * scale / h.min() ** 2)
    # exact extremes, against scipy's roots of the derivative and dense sampling
    lo, hi = tr.range()
    dense = cs(np.linspace(0, tr.duration, 20001))
    assert (dense >= lo - 1e-12 * scale).all() and (dense <= hi + 1e-12 * scale).all()
    for j in range(y.shape[1]):
        r = CubicSpline(tr.knots, y[:, j], bc_type="clamped").derivative().roots(extrapolate=False)
        vals = np.concatenate([y[:, j], CubicSpline(tr.knots, y[:, j], bc_type="clamped")(r)])
        assert lo[j] == pytest.approx(vals.min(), abs=1e-11 * scale)
        assert hi[j] == pytest.approx(vals.max(), abs=1e-11 * scale)
    v, vt = tr.peak_speed()
    assert (v >= np.abs(cs(np.linspace(0, tr.duration, 20001), 1)).max(axis=0) * (1 - 1e-12)).all()
    np.testing.assert_allclose(np.abs(cs(vt, 1)[np.arange(4), np.arange(4)]), v, rtol=1e-12)


def test_equal_durations_run_the_replayed_path():
    """With equal segments the path is synth's replayed spline (unit knots) at a constant phase rate."""
    rng = np.random.default_rng(7)
    a = rng.uniform(-3, 3, (4, 6))
    plan = motion_of_duration(a, 2.4)
    t = np.linspace(0, 2.4, 301)
    want = clamped_spline(unwrap_angles(a), t / 0.8)
    np.testing.assert_allclose(plan.trajectory.evaluate(t)[0], want, rtol=0, atol=1e-12)
    assert plan.trajectory.durations.tolist() == pytest.approx([0.8] * 3)
    shaped = motion_of_duration(a, 3.0, shape=[1, 2, 3])
    assert shaped.trajectory.durations.tolist() == pytest.approx([0.5, 1.0, 1.5])


@pytest.mark.parametrize("bad", [0, 0.0, -1.0, float("nan"), float("inf"), "x"])
def test_duration_must_be_positive(bad):
    with pytest.raises(InputError, match="duration"):
        motion_of_duration(np.zeros((3, 2)) + [[0, 0], [1, 0], [0, 1]], bad)


def _dense_utilisation(tr, V, A=None, n=20001):
    cs = CubicSpline(tr.knots, tr.angles, bc_type="clamped")
    t = np.linspace(0, tr.duration, n)
    u = (np.abs(cs(t, 1)) / V).max()
    if A is not None:
        u = max(u, np.sqrt(np.abs(cs(t, 2)) / A).max())
    return u


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fastest_motion_is_feasible_and_tight(seed):
    """Dense sampling of scipy's spline on the planned knots: no joint exceeds its speed (or
    acceleration) limit, and some joint reaches it, so no uniform speed-up is feasible."""
    rng = np.random.default_rng(seed)
    M, J = int(rng.integers(3, 6)), int(rng.integers(1, 7))
    a = rng.uniform(-np.pi, np.pi, (M, J))
    V = rng.uniform(0.5, 8.0, J)
    for A in (None, rng.uniform(0.5, 20.0, J)):
        plan = fastest_motion(a, V, A)
        u = _dense_utilisation(plan.trajectory, V, A)
        assert u <= 1.0 + 1e-12 and u >= 1.0 - 1e-6, u
        assert plan.utilisation <= 1.0  # not even by an ulp: the plan's exact peaks are within the limits
        assert plan.duration <= plan.equal_duration * (1 + 1e-12)
        if A is None:
            v, _ = plan.trajectory.peak_speed()
            assert (v <= V * (1 + 1e-12)).all() and (v / V).max() >= 1 - 1e-12


def test_fastest_single_segment_is_the_closed_form():
    """One rest-to-rest cubic: peak speed 1.5 |dq| / T, peak acceleration 6 |dq| / T^2."""
    dq = np.array([0.7, -1.9, 0.2])
    V, A = np.array([1.0, 3.0, 0.1]), np.array([2.0, 2.0, 0.5])
    assert fastest_motion([np.zeros(3), dq], V).duration == pytest.approx((1.5 * np.abs(dq) / V).max(), rel=1e-14)
    want = max((1.5 * np.abs(dq) / V).max(), np.sqrt(6 * np.abs(dq) / A).max())
    assert fastest_motion([np.zeros(3), dq], V, A).duration == pytest.approx(want, rel=1e-14)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_fastest_three_positions_match_a_brute_force_search(seed):
    """M = 3: the shape has one free ratio; a grid of ratios (401 over four decades, then 401 about the
    best of them), each scaled to its limit by dense sampling of scipy's spline, finds no faster
    motion than the search."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-2, 2, (3, 3))
    V = rng.uniform(0.5, 3.0, 3)
    plan = fastest_motion(a, V)
    y = unwrap_angles(a)

    def duration(r):
        knots = np.array([0.0, 1.0, 1.0 + r])
        cs = CubicSpline(knots, y, bc_type="clamped")
        return (np.abs(cs(np.linspace(0, knots[-1], 1501), 1)) / V).max() * knots[-1]

    coarse = np.linspace(np.log(1e-2), np.log(1e2), 401)
    i = int(np.argmin([duration(np.exp(x)) for x in coarse]))
    fine = np.linspace(coarse[max(i - 2, 0)], coarse[min(i + 2, 400)], 401)
    best = min(duration(np.exp(x)) for x in fine)
    assert plan.duration <= best * (1 + 1e-4), (plan.duration, best)
    assert plan.duration >= best * (1 - 2e-3)


def test_fastest_refuses_a_still_motion_and_bad_limits():
    with pytest.raises(InputError, match="moves no joint"):
        fastest_motion(np.ones((3, 2)), [1.0, 1.0])
    with pytest.raises(InputError, match="speed limit of joint 1"):
        fastest_motion([[0, 0], [1, 1], [0, 2]], [1.0, 0.0])
    with pytest.raises(InputError, match="one limit per joint"):
        fastest_motion([[0, 0], [1, 1], [0, 2]], [1.0, 1.0, 1.0])


def test_sample_times():
    tr = timed_spline([[0.0], [1.0], [0.5]], [0.25, 0.5])
    t = sample_times(tr, timestep=0.1)
    assert t[0] == 0 and t[-1] == 0.75 and np.all(np.diff(t) > 0) and np.diff(t).max() <= 0.1 + 1e-15
    t = sample_times(tr, per_segment=5)
    assert len(t) == 11 and set(tr.knots) <= set(t)
    with pytest.raises(InputError):
        sample_times(tr)


# --------------------------------------------------------------------------- test models
def hand_xml(parents, pos, axes, ends, *, actuators=None, link_radius=0.004, density=2700.0, payload=0.0,
             timestep=2e-3):
    """A hand for the tests: joint ``k`` (parent ``parents[k]``, -1 for the base) at ``pos[k]`` about
    ``axes[k]``, its body a capsule from the joint to ``ends[k]`` (metres, world frame at ``q = 0``).
    Actuator ``k`` (``actuators[k]``) is a box of its mass and size on the parent's body at the joint
    (the wrist's on a fixed base body), with its reflected inertia as the joint's armature."""
    J = len(parents)
    acts = actuators or [None] * J
    kids = {k: [c for c in range(J) if parents[c] == k] for k in range(-1, J)}
    out = [f'<mujoco><compiler angle="radian" autolimits="true"/><option timestep="{timestep!r}"/><worldbody>'
           '<body name="base">']

    def box(k):
        a = acts[k]
        if a is None:
            return ""
        s = " ".join(repr(x / 2) for x in a.size)
        return f'<geom type="box" size="{s}" pos="{" ".join(map(repr, pos[k]))}" mass="{a.mass!r}"/>'

    def body(k):
        arm = acts[k].reflected_inertia or 0.0 if acts[k] is not None else 0.0
        s = [f'<body name="b{k}"><joint name="j{k}" type="hinge" pos="{" ".join(map(repr, pos[k]))}" '
             f'axis="{" ".join(map(repr, axes[k]))}" armature="{arm!r}"/>'
             f'<geom type="capsule" size="{link_radius!r}" density="{density!r}" '
             f'fromto="{" ".join(map(repr, list(pos[k]) + list(ends[k])))}"/>']
        if not kids[k] and payload:
            s.append(f'<body pos="{" ".join(map(repr, ends[k]))}"><inertial pos="0 0 0" mass="{payload!r}" '
                     f'diaginertia="1e-9 1e-9 1e-9"/></body>')
        for c in kids[k]:
            s.append(box(c))
            s.append(body(c))
        s.append("</body>")
        return "".join(s)

    for r in kids[-1]:
        out.append(box(r))
        out.append(body(r))
    out.append("</body></worldbody></mujoco>")
    return "".join(out)


def chain(n, length, **kw):
    """``n`` links of ``length`` m along x, joint 0 about z (a wrist yaw), the others about y."""
    pos = [(k * length, 0.0, 0.0) for k in range(n)]
    ends = [((k + 1) * length, 0.0, 0.0) for k in range(n)]
    axes = [(0, 0, 1)] + [(0, 1, 0)] * (n - 1)
    return lambda acts=None: mujoco.MjModel.from_xml_string(
        hand_xml(list(range(-1, n - 1)), pos, axes, ends, actuators=acts, **kw))


def two_finger_hand(L=0.06, **kw):
    """2-(1,1): a wrist (j0 about z, j1 about y) and two fingers (j2, j3 about y) from j1's palm."""
    parents = [-1, 0, 1, 1]
    pos = [(0, 0, 0), (0.2 * L, 0, 0), (L, 0.3 * L, 0), (L, -0.3 * L, 0)]
    ends = [(0.2 * L, 0, 0), (L, 0, 0), (2 * L, 0.3 * L, 0), (1.8 * L, -0.3 * L, 0)]
    axes = [(0, 0, 1), (0, 1, 0), (0, 1, 0), (0, 1, 0)]
    return lambda acts=None: mujoco.MjModel.from_xml_string(hand_xml(parents, pos, axes, ends, actuators=acts, **kw))


ANGLES3 = np.array([[0.0, 0.0, 0.0], [0.6, -0.9, 0.8], [-0.3, 0.4, 1.5]])
ANGLES4 = np.array([[0.0, 0.0, 0.0, 0.0], [0.5, -0.7, 0.9, 0.6], [-0.4, 0.3, 1.4, -0.5]])


# --------------------------------------------------------------------------- inverse dynamics
def test_pendulum_torque_is_the_equation_of_motion():
    """A point mass m at distance r on a hinge about +y, gravity -z: the mass is at (r cos q, 0,
    -r sin q), so tau = (m r^2 + I) qdd - m g r cos q."""
    m, r, I = 0.37, 0.23, 1e-7
    xml = (f'<mujoco><option gravity="0 0 -{G}"/><worldbody><body><joint name="j0" type="hinge" axis="0 1 0"/>'
           f'<inertial pos="{r} 0 0" mass="{m}" diaginertia="{I} {I} {I}"/></body></worldbody></mujoco>')
    model = mujoco.MjModel.from_xml_string(xml)
    tr = timed_spline([[0.0], [1.2], [-0.7]], [0.4, 0.9])
    prof = required_torques(model, tr, per_segment=50)
    q, qdd = prof.q[:, 0], prof.qdd[:, 0]
    want = (m * r * r + I) * qdd - m * G * r * np.cos(q)
    np.testing.assert_allclose(prof.total[:, 0], want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(prof.gravity[:, 0], -m * G * r * np.cos(q), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(prof.inertia[:, 0], (m * r * r + I) * qdd, rtol=1e-9, atol=1e-15)
    assert np.abs(prof.velocity).max() <= 1e-12 * np.abs(want).max()  # one hinge: no Coriolis term


@pytest.mark.parametrize("seed", [0, 1])
def test_torques_equal_independent_inverse_dynamics(seed):
    """At random times: the state from scipy's spline on the same knots, one mj_inverse call of our
    own with contacts and constraints off; equal to 1e-9 relative. The parts sum to the total."""
    cat = load_catalogue()
    build = two_finger_hand(payload=0.02)
    acts = [cat.get("ROBOTIS DYNAMIXEL XM430-W350"), cat.get("ROBOTIS DYNAMIXEL XL430-W250-T"),
            cat.get("ROBOTIS DYNAMIXEL XL330-M288-T"), cat.get("TowerPro SG90")]
    model = build(acts)
    tr = fastest_motion(ANGLES4, [2.0, 2.5, 3.0, 3.5]).trajectory
    prof = required_torques(model, tr, per_segment=30)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(prof.times), 12, replace=False)
    cs = CubicSpline(tr.knots, unwrap_angles(ANGLES4), bc_type="clamped")
    d = mujoco.MjData(model)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    for i in idx:
        t = prof.times[i]
        for k in range(4):
            jid = model.joint(f"j{k}").id
            d.qpos[model.jnt_qposadr[jid]] = cs(t)[k]
            d.qvel[model.jnt_dofadr[jid]] = cs(t, 1)[k]
            d.qacc[model.jnt_dofadr[jid]] = cs(t, 2)[k]
        mujoco.mj_inverse(model, d)
        want = np.array([d.qfrc_inverse[model.joint(f"j{k}").dofadr[0]] for k in range(4)])
        np.testing.assert_allclose(prof.total[i], want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    np.testing.assert_allclose(prof.gravity + prof.inertia + prof.velocity + prof.friction, prof.total,
                               rtol=0, atol=1e-12 * np.abs(prof.total).max())
    assert prof.peak_torque.shape == (4,) and (prof.rms_torque <= prof.peak_torque + 1e-15).all()


def test_gravity_at_rest_is_qfrc_bias_at_the_keyframes():
    """The gravity part at each task position is MuJoCo's bias force at that pose with zero velocity."""
    build = two_finger_hand(payload=0.01)
    model = build(None)
    tr = motion_of_duration(ANGLES4, 3.0).trajectory
    prof = required_torques(model, tr, per_segment=4)
    d = mujoco.MjData(model)
    for m, t in enumerate(tr.knots):
        i = int(np.argmin(np.abs(prof.times - t)))
        assert prof.times[i] == t
        for k in range(4):
            d.qpos[model.joint(f"j{k}").qposadr[0]] = unwrap_angles(ANGLES4)[m, k]
        d.qvel[:] = 0
        mujoco.mj_forward(model, d)
        want = np.array([d.qfrc_bias[model.joint(f"j{k}").dofadr[0]] for k in range(4)])
        np.testing.assert_allclose(prof.gravity[i], want, rtol=1e-12, atol=1e-15)


def test_rms_torque_is_the_time_integral():
    """RMS over the motion's time: the pendulum's torque from scipy's spline, integrated by
    scipy.integrate.quad per segment, against the samples' trapezoidal rule (2000 per segment)."""
    from scipy.integrate import quad

    m, r = 0.5, 0.2
    xml = (f'<mujoco><option gravity="0 0 -{G}"/><worldbody><body><joint name="j0" type="hinge" axis="0 1 0"/>'
           f'<inertial pos="{r} 0 0" mass="{m}" diaginertia="1e-9 1e-9 1e-9"/></body></worldbody></mujoco>')
    tr = timed_spline([[0.3], [1.4], [-0.2]], [0.7, 0.5])
    prof = required_torques(mujoco.MjModel.from_xml_string(xml), tr, per_segment=2000)
    cs = CubicSpline(tr.knots, tr.angles[:, 0], bc_type="clamped")

    def tau2(t):
        return ((m * r * r + 1e-9) * cs(t, 2) - m * G * r * np.cos(cs(t))) ** 2

    integral = sum(quad(tau2, tr.knots[k], tr.knots[k + 1], epsabs=0, epsrel=1e-12)[0] for k in range(2))
    assert prof.rms_torque[0] == pytest.approx(math.sqrt(integral / tr.duration), rel=1e-6)


def test_friction_option_adds_coulomb_and_viscous_terms():
    model = chain(3, 0.05)(None)
    tr = fastest_motion(ANGLES3, 2.0).trajectory
    base = required_torques(model, tr, per_segment=20)
    fr = Friction.make([0.01, 0.02, 0.0], 0.003, 3)
    with_f = required_torques(model, tr, per_segment=20, friction=fr)
    qd = base.qd
    sign = np.where(qd != 0, np.sign(qd), np.sign(base.total))
    np.testing.assert_allclose(with_f.total - base.total, fr.coulomb * sign + 0.003 * qd, rtol=0, atol=1e-15)
    with pytest.raises(InputError, match="viscous friction"):
        Friction.make(0.0, [-1.0, 0, 0], 3)


def test_model_must_hold_the_design_joints():
    model = chain(2, 0.05)(None)
    with pytest.raises(InputError, match="no joint named 'j2'"):
        required_torques(model, timed_spline(ANGLES3, [1.0, 1.0]), per_segment=2)


# --------------------------------------------------------------------------- the assignment
def _brute_force_lightest(prof, cat, k, f=DEFAULT_SAFETY_FACTOR, cf=DEFAULT_CONTINUOUS_FRACTION):
    """The criteria written out: the lightest entry with f |tau| / S + |w| / W <= 1 at every sample,
    the RMS within the continuous torque (or cf x stall) and the peak speed within W."""
    tau, w = np.abs(prof.total[:, k]), np.abs(prof.qd[:, k])
    dt = np.diff(prof.times)
    rms = math.sqrt(float(np.sum(0.5 * dt * (tau[1:] ** 2 + tau[:-1] ** 2))) / prof.times[-1])
    ok = [a for a in cat if (f * tau / a.stall_torque + w / a.no_load_speed).max() <= 1.0
          and rms <= (a.continuous_torque if a.continuous_torque is not None else cf * a.stall_torque)
          and prof.peak_speed[k] <= a.no_load_speed]
    return min(a.mass for a in ok) if ok else None


def test_assignment_reaches_a_fixed_point_of_lightest_feasible_actuators():
    cat = load_catalogue()
    build = two_finger_hand(L=0.08, payload=0.05)
    res = assign_actuators(build, ANGLES4, cat, per_segment=40)
    assert res.converged and res.drivable and res.settled_by == "lightest", res.message
    assert res.passes >= 2 and len(res.history) == res.passes
    assert res.history[-1] == tuple(a.name for a in res.actuators)
    # the model carries the actuators' masses (the wrist's on the fixed base)
    links = build(None)
    assert res.hand_mass == pytest.approx(float(np.sum(links.body_mass)) + res.actuator_mass, rel=1e-12)
    # independently: torques in a model rebuilt with the final actuators, the motion planned from their
    # speeds, and a brute-force search of the catalogue give back the same masses (the fixed point)
    model = build(res.actuators)
    plan = fastest_motion(ANGLES4, [0.5 * a.no_load_speed for a in res.actuators])
    assert plan.duration == pytest.approx(res.plan.duration, rel=1e-12)
    prof = required_torques(model, plan.trajectory, per_segment=40)
    for k, c in enumerate(res.joints):
        assert c.ok and c.line_margin >= 0 and c.continuous_margin >= 0 and c.speed_margin >= 0
        assert _brute_force_lightest(prof, cat, k) == c.actuator.mass
        assert c.peak_torque == pytest.approx(float(np.abs(prof.total[:, k]).max()), rel=1e-9)
    # the wrist carries the fingers' motors: without a payload its torque is half as much again as the
    # bare links ask
    light = two_finger_hand(L=0.08)
    res0 = assign_actuators(light, ANGLES4, cat, per_segment=40)
    bare = required_torques(light(None), res0.plan.trajectory, per_segment=40)
    assert res0.drivable and res0.torques.peak_torque[1] > 1.3 * bare.peak_torque[1]
    d = res.to_dict()
    assert d["drivable"] and d["motion"]["method"] == "fastest" and len(d["joints"]) == 4
    json.dumps(d)


def test_a_bound_on_passes_is_reported_as_not_converged():
    res = assign_actuators(two_finger_hand(L=0.08, payload=0.05), ANGLES4, load_catalogue(), per_segment=20,
                           max_passes=1)
    assert not res.converged and not res.drivable and res.passes == 1 and res.settled_by is None
    assert "did not settle" in res.message


def test_nineteen_metre_hand_is_not_drivable_and_names_the_joint():
    res = assign_actuators(chain(3, 19.0, link_radius=0.38), ANGLES3, load_catalogue(), per_segment=20)
    assert res.converged and not res.drivable
    assert res.message.startswith("not drivable with this catalogue")
    bad = [c for c in res.joints if not c.ok]
    assert {c.joint for c in bad} >= {1, 2}
    for c in bad:
        assert c.shortfall.startswith(f"joint {c.joint}, ") and "short by" in c.shortfall


def test_a_weak_only_catalogue_fails_with_the_shortfall(tmp_path):
    doc = {"format": FORMAT, "actuators": [_entry(name="Weak 0.1", stall_torque=0.1, continuous_torque=0.05,
                                                  no_load_speed=6.0, mass=0.01, reflected_inertia=None,
                                                  notes="reflected inertia not given")]}
    cat = load_catalogue(_write(tmp_path, doc))
    res = assign_actuators(chain(3, 0.12, payload=0.1), ANGLES3, cat, duration=3.0, per_segment=30)
    assert not res.drivable and res.passes == 1 and res.plan.duration == 3.0
    assert res.joints[1].shortfall is not None and "Weak 0.1" in res.joints[1].shortfall
    assert "torque at speed: needs 1.5 x " in res.joints[1].shortfall
    assert str(tmp_path) in res.message


def test_fixed_actuators_are_kept_and_checked():
    cat = load_catalogue()
    build = chain(3, 0.06)
    res = assign_actuators(build, ANGLES3, cat, fixed={0: "ROBOTIS DYNAMIXEL XM540-W270"}, per_segment=20)
    assert res.joints[0].actuator.name == "ROBOTIS DYNAMIXEL XM540-W270" and res.joints[0].fixed
    weak = assign_actuators(chain(3, 0.15, payload=0.2), ANGLES3, cat, duration=4.0, per_segment=20,
                            fixed={1: "TowerPro SG90"})
    assert not weak.drivable and weak.joints[1].actuator.name == "TowerPro SG90"
    assert weak.joints[1].shortfall.startswith("joint 1, TowerPro SG90:")
    with pytest.raises(InputError, match="--actuator j2=NAME: the fixed actuator of joint 2, .*not in the actuator"):
        assign_actuators(build, ANGLES3, cat, fixed={2: "Nonesuch 9000"}, per_segment=5)
    with pytest.raises(InputError, match="joint 7"):
        assign_actuators(build, ANGLES3, cat, fixed={7: "TowerPro SG90"}, per_segment=5)


@pytest.mark.parametrize("kw, expect", [
    (dict(duration=0.0), "duration"), (dict(safety_factor=0.5), "safety-factor"),
    (dict(speed_fraction=1.0), "speed-fraction"), (dict(continuous_fraction=0), "continuous-fraction"),
])
def test_assignment_options_are_checked(kw, expect):
    with pytest.raises(InputError, match=expect):
        assign_actuators(chain(3, 0.06), ANGLES3, load_catalogue(), per_segment=5, **kw)


def test_torque_speed_line():
    """The linear torque-speed line: at speed w an actuator supplies S (1 - w / W). A strong slow drive
    fails where the motion asks torque at speed, a weaker fast one passes, and a speed beyond W is
    named as a speed shortfall."""
    slow, fast = parse_catalogue({"format": FORMAT, "actuators": [
        _entry(name="slow", stall_torque=5.0, continuous_torque=2.0, no_load_speed=1.0),
        _entry(name="fast", stall_torque=1.6, continuous_torque=1.0, no_load_speed=20.0)]})
    tau, w, t = np.array([0.2, 0.9, 0.4]), np.array([0.0, 0.8, 0.3]), np.array([0.0, 1.0, 2.0])
    c = check_actuator(3, slow, tau, w, t, rms=0.6, peak_speed=0.8, peak_speed_time=1.0, safety_factor=1.5)
    assert not c.ok and c.worst_time == 1.0
    assert c.line_margin == pytest.approx(1 - (1.5 * 0.9 / 5.0 + 0.8 / 1.0), rel=1e-14)
    assert "supplies 1 N m there" in c.shortfall and "short by 0.35 N m" in c.shortfall  # 1.35 - 5 (1 - 0.8)
    c = check_actuator(3, fast, tau, w, t, rms=0.6, peak_speed=0.8, peak_speed_time=1.0, safety_factor=1.5)
    assert c.ok and c.line_margin == pytest.approx(1 - (1.5 * 0.9 / 1.6 + 0.8 / 20.0), rel=1e-14)
    c = check_actuator(0, slow, tau, w * 2, t, rms=0.6, peak_speed=1.6, peak_speed_time=1.0)
    assert "speed: needs 1.6 rad/s, no-load speed 1 rad/s, short by 0.6 rad/s" in c.shortfall
    c = check_actuator(0, fast, tau, w, t, rms=1.1, peak_speed=0.8, peak_speed_time=1.0)
    assert "continuous torque: RMS 1.1 N m exceeds 1 N m (datasheet)" in c.shortfall


def test_a_cycle_of_choices_settles_monotonically_and_says_so(tmp_path):
    """A builder whose hand gets a heavy payload when the light drive is on joint 1: the light drives
    then fail, the strong ones pass, the payload goes, and the lightest choice comes back to the light
    drives. From the heaviest choice of each joint over the cycle, the monotone continuation settles;
    with the pass bound inside the cycle, the result is not converged even though the last model
    passes."""
    doc = {"format": FORMAT, "actuators": [
        _entry(name="light", stall_torque=0.3, continuous_torque=0.3, no_load_speed=8.0, mass=0.01),
        _entry(name="strong", stall_torque=20.0, continuous_torque=20.0, no_load_speed=8.0, mass=0.2)]}
    cat = load_catalogue(_write(tmp_path, doc))
    heavy, light = chain(3, 0.1, payload=2.0), chain(3, 0.1)

    def build(acts):
        return (heavy if acts[1].name == "light" else light)(acts)

    res = assign_actuators(build, ANGLES3, cat, duration=4.0, per_segment=10)
    cycle = (("light",) * 3, ("light", "strong", "strong"), ("light", "strong", "light"))
    assert res.cycle == cycle and res.history[:3] == cycle
    assert res.converged and res.drivable and res.settled_by == "monotone after a cycle"
    assert tuple(a.name for a in res.actuators) == ("light", "strong", "strong") and res.passes == 4
    assert "a lighter set may exist" in res.message
    cut = assign_actuators(build, ANGLES3, cat, duration=4.0, per_segment=10, max_passes=3)
    assert all(c.ok for c in cut.joints) and not cut.converged and not cut.drivable
    assert cut.settled_by is None and "did not settle in 3 passes" in cut.message
