"""Scale-invariant tolerances and strict task files (issue 11).

Oracles: hand-computed spreads, forward kinematics of known designs (ground truth moved or
scaled exactly), Study-condition offsets built in by construction, and the command line's
exit status and stderr.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import simgen.geometry
from binary_hands import examples
from binary_hands.commands.validate import format_validation
from hands_kernel.errors import InputError, TaskError
from synth import dq, kinematics, lines
from synth.groundtruth import ground_truth_task
from synth.ranking import DEFAULT_METRIC, METRICS, compute_metrics
from synth.solve import solve_task
from synth.task import (
    MAX_MAGNITUDE,
    POSE_TOLERANCE,
    load_task,
    task_dict,
    task_from_dict,
)
from validate.report import ValidationReport
from validate.tolerance import default_tolerance

ROOT = Path(__file__).resolve().parents[1]

#: Seeds of the ground-truth examples in validate/examples.py (checked against the registry below).
GT_SEEDS = {"hand4": 4, "rr": 2, "pruned": 3, "hand8": 8}
#: Translation by ~2.3e6: far from the origin, where the old scale (distance from the origin)
#: made every tolerance 1e5 times looser. No rotation: the "size" metric is an axis-aligned
#: bounding box, which a rotation of the frame changes.
FAR = dq.from_position_quaternion([1e6, -2e6, 0.5e6], [1.0, 0.0, 0.0, 0.0])
TRANSFORMS = {"translated_1e6": (FAR, 1.0), "scaled_1e-6": (None, 1e-6), "scaled_1e6": (None, 1e6)}

#: The acceptance tolerance as documented (docs/CONVENTIONS.md, section 1), not the code's constant.
ACCEPT = 1e-9


def _designs():
    """``name -> (task dict, axes, angles)`` for every built-in example and one random task."""
    from synth import paper

    out = {}
    for name in examples.names():
        if name == "paper":
            d, axes, angles = paper.consistent_task()
        else:
            d, axes, angles = ground_truth_task(examples.get(name).topology, seed=GT_SEEDS[name])
        ex = examples.get(name).task()
        # The example must be this very design, or the test would check something else.
        np.testing.assert_array_equal(task_from_dict(ex).poses, task_from_dict(d).poses)
        out[name] = (ex, axes, angles)
    d, axes, angles = ground_truth_task("2-(1-(1,1),1-(1,1))", seed=1234)
    out["random"] = (d, axes, angles)
    return out


DESIGNS = _designs()


def _move(d, axes, T, s):
    """The task dict and axes scaled by ``s`` about the origin, then moved by displacement ``T``."""
    t = task_from_dict(d)
    P = t.poses.copy()
    P[..., 4:] *= s  # p0 = 1/2 t p: scaling lengths scales the dual part
    ax = np.concatenate([axes[:, :3], s * axes[:, 3:]], axis=-1)
    fixed = {k: np.concatenate([v[:3], s * v[3:]]) for k, v in t.fixed_axes.items()}
    if T is not None:
        P = dq.mul(T, P)
        ax = dq.transform_line(T, ax)
        fixed = {k: dq.transform_line(T, v) for k, v in fixed.items()}
    return task_dict(t.topology, P, list(t.names), fixed), ax


def _residuals(task, axes, angles):
    """Forward kinematics of a design against the task: ``(position, orientation)`` maxima."""
    P = kinematics.fingertip_poses(task.topology, axes[None], angles, task.reference_poses[None])  # (M, b, 8)
    pos, rot = dq.pose_error(np.swapaxes(P, 0, 1), task.poses)
    return float(pos.max()), float(rot.max())


def _shift_axis(axes, k, by):
    """Axis ``k`` moved by ``by`` perpendicular to itself (a mis-built joint)."""
    s = axes[k, :3]
    n = np.cross(s, [0.3, -0.5, 0.8])
    n /= np.linalg.norm(n)
    c = np.cross(s, axes[k, 3:]) + by * n
    out = axes.copy()
    out[k] = lines.from_point_direction(c, s)
    return out


def _error(tmp_path, content) -> str:
    path = tmp_path / "task.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(TaskError) as exc:
        load_task(path)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg.replace(str(path), "FILE")


# -- the length scale -------------------------------------------------------------------------

def _one_tip(positions, quats=None):
    quats = quats or [[1, 0, 0, 0]] * len(positions)
    return {"topology": "2", "fingertips": [
        {"poses": [{"position": list(map(float, p)), "quaternion": q} for p, q in zip(positions, quats)]}]}


@pytest.mark.parametrize("offset, factor", [(0.0, 1.0), (1e6, 1.0), (0.0, 1e-6), (-3e5, 1e6)])
def test_length_scale_is_the_spread_about_the_centroid(offset, factor):
    # (0,0,0), (3,0,0), (0,3,0): centroid (1,1,0), farthest points at sqrt(5).
    pts = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 0]], float) * factor + offset
    t = task_from_dict(_one_tip(pts))
    assert t.length_scale == pytest.approx(math.sqrt(5) * factor, rel=1e-9)


def test_simgen_and_task_share_one_length_scale_function(monkeypatch):
    d, axes, _ = DESIGNS["hand4"]
    t = task_from_dict(d)
    L = simgen.geometry.length_scale(axes, t.reference_poses, t.poses)
    assert L == t.length_scale
    monkeypatch.setattr(dq, "point_spread", lambda pts: 123.5)
    assert t.length_scale == 123.5
    assert simgen.geometry.length_scale(axes, t.reference_poses, t.poses) == 123.5


@pytest.mark.parametrize("name", list(DESIGNS))
@pytest.mark.parametrize("how", list(TRANSFORMS))
def test_length_scale_moves_with_the_task(name, how):
    d, axes, _ = DESIGNS[name]
    T, s = TRANSFORMS[how]
    moved, _ = _move(d, axes, T, s)
    # Translated by ~2e6, a 10-unit spread keeps ~1e-16 * 2e6 / 10 relative accuracy.
    assert task_from_dict(moved).length_scale == pytest.approx(s * task_from_dict(d).length_scale, rel=1e-9)


# -- verdicts and residuals: forward kinematics of the ground truth ------------------------------

@pytest.mark.parametrize("name", list(DESIGNS))
@pytest.mark.parametrize("how", list(TRANSFORMS))
def test_verdicts_and_relative_residuals_do_not_move(name, how):
    d, axes, angles = DESIGNS[name]
    T, s = TRANSFORMS[how]
    base = task_from_dict(d)
    moved_d, moved_axes = _move(d, axes, T, s)
    moved = task_from_dict(moved_d)
    for task, _ax, _by in ((base, axes, 1e-4), (moved, moved_axes, 1e-4 * s)):
        tol = default_tolerance(task)
        assert tol.position == ACCEPT * task.length_scale and tol.orientation == ACCEPT
    verdicts, rel = [], []
    for task, ax, by in ((base, axes, 1e-4), (moved, moved_axes, 1e-4 * s)):
        tol = default_tolerance(task)
        exact = _residuals(task, ax, angles)
        bad = _residuals(task, _shift_axis(ax, 0, by), angles)
        verdicts.append((exact[0] <= tol.position and exact[1] <= tol.orientation,
                         bad[0] <= tol.position and bad[1] <= tol.orientation))
        rel.append(bad[0] / task.length_scale)
    assert verdicts == [(True, False), (True, False)]
    # A 1e-4 shift gives ~1e-5 relative error. Far away, the coordinates' round-off (~1e-16 of
    # 2e6) is ~1e-10 of the spread: the two agree to 1e-6 of each other or to within the
    # verification tolerance itself.
    assert abs(rel[1] - rel[0]) <= max(1e-6 * rel[0], ACCEPT)


def test_far_hand_with_a_moved_axis_fails_like_the_hand_at_the_origin():
    d, axes, angles = ground_truth_task("2-(1-(1,1),1-(1,1))", seed=11)
    for T in (None, dq.from_position_quaternion([1e6, 0, 0], [1, 0, 0, 0])):
        td, ax = _move(d, axes, T, 1.0)
        task = task_from_dict(td)
        tol = default_tolerance(task)
        # The old scale (1e6 from the origin) made the tolerance 1e-3 here: the 1e-4 shift passed.
        assert tol.position < 1e-7
        assert _residuals(task, ax, angles)[0] <= tol.position
        pos, _ = _residuals(task, _shift_axis(ax, 3, 1e-4), angles)
        assert pos > 100 * tol.position


@pytest.mark.parametrize("name", list(DESIGNS))
@pytest.mark.parametrize("how", list(TRANSFORMS))
def test_ranking_metrics_rank_moved_designs_alike(name, how):
    d, axes, angles = DESIGNS[name]
    T, s = TRANSFORMS[how]
    res = solve_task(task_from_dict(d))
    c = res.candidates
    ok = np.all(np.isfinite(c.axes), axis=(1, 2))
    cax, cang = c.axes[ok], c.angles[ok]
    moved_d, _ = _move(d, axes, T, s)
    moved = task_from_dict(moved_d)
    max_ = np.concatenate([cax[..., :3], s * cax[..., 3:]], -1)
    if T is not None:
        max_ = dq.transform_line(T, max_)
    # min_singular_value is left out: ranking.py divides moments about the origin by L, which
    # is scale- but not translation-invariant (reported).
    names = [m for m in METRICS if m != "min_singular_value"]
    a = compute_metrics(res.task.topology, cax, cang, res.task, names)
    b = compute_metrics(res.task.topology, max_, cang, moved, names)
    for m in names:
        unit = 1.0 if m == "max_angle_range" else s
        np.testing.assert_allclose(b[m], unit * a[m], rtol=1e-7, err_msg=m)
    key = METRICS[DEFAULT_METRIC].sort_key
    np.testing.assert_array_equal(np.argsort(key(b[DEFAULT_METRIC]), kind="stable"),
                                  np.argsort(key(a[DEFAULT_METRIC]), kind="stable"))


def _solve_same(name, how):
    d, axes, _ = DESIGNS[name]
    T, s = TRANSFORMS[how]
    a = solve_task(task_from_dict(d))
    b = solve_task(task_from_dict(_move(d, axes, T, s)[0]))
    assert b.task.length_scale == pytest.approx(s * a.task.length_scale, rel=1e-9)
    np.testing.assert_array_equal(b.candidates.status, a.candidates.status)
    np.testing.assert_array_equal(b.candidates.ids, a.candidates.ids)
    ra = a.candidates.max_position_error / a.task.length_scale
    rb = b.candidates.max_position_error / b.task.length_scale
    assert np.all((np.abs(rb - ra) <= 1e-6 * ra) | (np.maximum(ra, rb) <= ACCEPT))


@pytest.mark.parametrize("name", list(DESIGNS))
def test_solve_is_invariant_under_scaling_up(name):
    _solve_same(name, "scaled_1e6")


@pytest.mark.parametrize("name", list(DESIGNS))
@pytest.mark.parametrize("how", ["translated_1e6", "scaled_1e-6"])
def test_solve_full_precision_translated_and_scaled_down(name, how):
    _solve_same(name, how)


# -- the rigidity projection -------------------------------------------------------------------

def _study_offset(d, tip, k, lam):
    """Add ``lam p`` to a pose's dual part: a Study-condition violation of exactly ``lam``."""
    d = copy.deepcopy(d)
    v = d["fingertips"][tip]["poses"][k]["dq"]
    v[4:] = [v[4 + i] + lam * v[i] for i in range(4)]
    return d


def test_tiny_hand_with_a_pose_off_by_440_sizes_is_refused(tmp_path):
    d, axes, _ = DESIGNS["hand4"]
    L = task_from_dict(d).length_scale
    tiny, _ = _move(d, axes, None, 1e-5 / L)
    assert task_from_dict(tiny).length_scale == pytest.approx(1e-5, rel=1e-12)
    msg = _error(tmp_path, _study_offset(tiny, 0, 1, 440 * 1e-5))
    assert msg.startswith("FILE: fingertip 1 (f1) pose 2: not a rigid displacement (")
    assert msg.endswith(f"tolerance {POSE_TOLERANCE} relative to the task spread 1e-05)")


@pytest.mark.parametrize("how", [None] + list(TRANSFORMS))
def test_projection_is_measured_relative_to_the_spread(how):
    d, axes, _ = DESIGNS["pruned"]
    T, s = TRANSFORMS[how] if how else (None, 1.0)
    moved, _ = _move(d, axes, T, s)
    L = task_from_dict(moved).length_scale
    t = task_from_dict(_study_offset(moved, 1, 2, 0.5 * POSE_TOLERANCE * L))
    # lam / L by construction; translated, p.p0 sums products of ~1e6: ~1e-10 / L of round-off.
    assert t.projection_error == pytest.approx(0.5 * POSE_TOLERANCE, rel=1e-6)
    assert float(np.max(np.abs(np.sum(t.poses[..., :4] * t.poses[..., 4:], axis=-1)))) <= 1e-12 * (L + 1e6)
    with pytest.raises(TaskError, match="fingertip 2 \\(f2\\) pose 3: not a rigid displacement"):
        task_from_dict(_study_offset(moved, 1, 2, 2 * POSE_TOLERANCE * L))


def test_validate_summary_shows_the_projection():
    report = {"passed": False,
              "tolerance": {"position": 1e-8, "position_relative": 1e-9, "orientation": 1e-9, "length_scale": 10.0},
              "task": {"topology": "2", "hash": "0" * 64, "fingertips": 1, "positions": 3, "joints": 2,
                       "length_scale": 10.0, "fingertip_names": ["f1"], "pose_projection_error": 3e-3},
              "mujoco": "3", "selection": {"mode": "all", "count": 0, "stored": 0, "enumerated": 0},
              "counts": {"passed": 0, "failed": 0}, "candidates": [], "failures": [], "failures_total": 0,
              "message": "no candidates to validate"}

    def format_summary(d):
        return format_validation(ValidationReport.from_json(d))

    assert ("input: poses projected onto rigid displacements by up to 3.00e-03 (relative)"
            in format_summary(report).split("\n"))
    for exact in (0.0, 1e-16):
        report["task"]["pose_projection_error"] = exact
        assert "input:" not in format_summary(report)
    del report["task"]["pose_projection_error"]  # reports written before it was recorded
    assert "input:" not in format_summary(report)


def test_coincident_positions_are_refused(tmp_path):
    same = [[1.0, 2.0, 3.0]] * 3
    msg = _error(tmp_path, _one_tip(same))
    assert msg.startswith("FILE: field 'fingertips': all task positions coincide (spread 0 about their centroid")
    # 1e-7 apart, 2e6 from the origin: 5e-14 of the coordinates, below round-off.
    far = [[2e6, 0, 0], [2e6 + 1e-7, 0, 0], [2e6, 1e-7, 0]]
    assert "all task positions coincide" in _error(tmp_path, _one_tip(far))
    # The same triangle 1e4 times larger is a (tiny) task.
    ok = [[2e6, 0, 0], [2e6 + 1e-3, 0, 0], [2e6, 1e-3, 0]]
    assert task_from_dict(_one_tip(ok)).length_scale == pytest.approx(math.sqrt(5) / 3 * 1e-3, rel=1e-6)


# -- strict keys -------------------------------------------------------------------------------

TOP = "accepted: topology, fingertips, fixed_axes, name, description, unit"


@pytest.mark.parametrize("mutate, expected", [
    (lambda t: t.update(units="m"), f"FILE: top level: unknown field 'units'; {TOP}"),
    (lambda t: t.update(fixed_axis={}), f"FILE: top level: unknown field 'fixed_axis'; {TOP}"),
    (lambda t: t["fingertips"][1].update(fixed_axes={"2": [0, 0, 1, 0, 0, 0]}),
     "FILE: fingertip 2: unknown field 'fixed_axes'; accepted: name, poses, description"),
    (lambda t: t["fingertips"][0]["poses"][1].update(extra=1),
     "FILE: fingertip 1 (f1) pose 2: unknown field 'extra'; accepted: dq"),
    (lambda t: t["fingertips"][0]["poses"].__setitem__(0, {"position": [0, 0, 0], "quaternion": [1, 0, 0, 0], "w": 1}),
     "FILE: fingertip 1 (f1) pose 1: unknown field 'w'; accepted: position, quaternion"),
    (lambda t: t["fingertips"][1]["poses"].__setitem__(2, {"pose": [1, 0, 0, 0, 0, 0, 0, 0]}),
     "FILE: fingertip 2 (f2) pose 3: unknown field 'pose'; accepted: dq, position, quaternion"),
    (lambda t: t.update(unit="inch"), "FILE: field 'unit': \"inch\" is not one of m, cm, mm"),
    (lambda t: t.update(unit=1), "FILE: field 'unit': 1 is not one of m, cm, mm"),
    (lambda t: t.update(name=3), "FILE: top level: field 'name' must be a string, got 3"),
    (lambda t: t["fingertips"][0].update(description=[1]),
     "FILE: fingertip 1: field 'description' must be a string, got [1]"),
])
def test_unknown_or_bad_keys_are_refused_naming_key_and_place(tmp_path, mutate, expected):
    d = copy.deepcopy(DESIGNS["pruned"][0])
    mutate(d)
    assert _error(tmp_path, d) == expected


@pytest.mark.parametrize("unit", ["m", "cm", "mm", None])
def test_unit_is_stored(unit):
    d = copy.deepcopy(DESIGNS["rr"][0])
    d.pop("unit", None)
    if unit:
        d["unit"] = unit
    assert task_from_dict(d).unit == (unit or "m")


def test_documented_optional_keys_are_accepted():
    d = copy.deepcopy(DESIGNS["pruned"][0])
    d.update(name="x", description="y", unit="mm")
    d["fingertips"][0].update(name="thumb", description="the thumb")
    t = task_from_dict(d)
    assert t.names[0] == "thumb" and t.unit == "mm"


# -- one-line parse errors ---------------------------------------------------------------------

def _dq_text(d, value: str) -> str:
    d = copy.deepcopy(d)
    d["fingertips"][1]["poses"][2]["dq"][5] = 0.123456789
    return json.dumps(d).replace("0.123456789", value, 1)


@pytest.mark.parametrize("value, expected", [
    ("1" * 400, "FILE: fingertip 2 (f2) pose 3.dq: number 111111111111111111111111111111111111111111111111111111111... "
                f"exceeds the accepted magnitude {MAX_MAGNITUDE:g}"),
    ("1e200", f"FILE: fingertip 2 (f2) pose 3.dq: number 1e+200 exceeds the accepted magnitude {MAX_MAGNITUDE:g}"),
    ("-2e50", f"FILE: fingertip 2 (f2) pose 3.dq: number -2e+50 exceeds the accepted magnitude {MAX_MAGNITUDE:g}"),
    ("NaN", "FILE: fingertip 2 (f2) pose 3.dq: non-finite number nan"),
    ("1e400", "FILE: fingertip 2 (f2) pose 3.dq: non-finite number inf"),
    ("9" * 5000, "FILE: task file holds a number with too many digits"),
])
def test_bad_numbers_are_one_line(tmp_path, value, expected):
    assert _error(tmp_path, _dq_text(DESIGNS["pruned"][0], value)) == expected


def test_magnitude_bound_applies_to_fixed_axes(tmp_path):
    d = copy.deepcopy(DESIGNS["paper"][0])
    k = next(iter(d["fixed_axes"]))
    d["fixed_axes"][k][4] = 1e60
    assert _error(tmp_path, d) == (f"FILE: fixed_axes[{k}]: number 1e+60 exceeds the accepted magnitude "
                                   f"{MAX_MAGNITUDE:g}")


def test_deeply_nested_task_and_spec_are_one_line(tmp_path):
    deep = "[" * 100_000 + "]" * 100_000
    assert _error(tmp_path, deep) == "FILE: task file is nested too deeply to be read"
    assert _error(tmp_path, '{"topology": "2", "fingertips": ' + deep + "}") == \
        "FILE: task file is nested too deeply to be read"
    from binary_hands.sweep import load_spec

    spec = tmp_path / "spec.json"
    spec.write_text('{"tasks": ' + deep + "}")
    with pytest.raises(InputError) as exc:
        load_spec(spec)
    assert str(exc.value) == f"{spec}: sweep spec is nested too deeply to be read"


def test_sweep_spec_huge_integer_is_one_line(tmp_path):
    from binary_hands.sweep import load_spec

    spec = tmp_path / "spec.json"
    spec.write_text('{"families": [{"topology": "2", "count": 1, "seed": 0, '
                    '"perturb": {"count": 1, "sigma_position": ' + "7" * 400 + ', "sigma_rotation": 0}}]}')
    with pytest.raises(InputError) as exc:
        load_spec(spec)
    assert str(exc.value).startswith(f"{spec}: field 'families[0].perturb.sigma_position': "
                                     "expected a finite number, got 777")


@pytest.mark.parametrize("content", ["[" * 100_000, None])
def test_cli_prints_one_line_and_exits_2(tmp_path, content):
    path = tmp_path / "t.json"
    path.write_text(content if content is not None else _dq_text(DESIGNS["pruned"][0], "1" * 400))
    r = subprocess.run([sys.executable, "-m", "synth", "solve", str(path), "-o", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"error: {path}: ")
    assert "Traceback" not in r.stderr
