"""The embodiment: capsule distances, the checked pairs, the certificate and the search (embody).

Oracles: brute-force minimisation of the distance between two segments, MuJoCo's own
``mj_geomDistance`` between capsules, finite differences, a dense resampling of the motion (the
certificate must never exceed it), and constructed designs: one whose collision-free embodiment
is known (a witness with a proved clearance), one where none can exist (two fingertips meet).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from embody.capsules import segment_distance
from embody.model import Design, Embodiment, Radii, default_embodiment, design_of, structure
from embody.parts import embodiment_parts
from embody.search import SearchOptions, search
from embody.sweep import Sweep, certify, closest_approach
from synth import lines
from synth.groundtruth import ground_truth_task
from synth.task import task_from_dict
from synth.topology import parse

pytestmark = pytest.mark.numerics


# ----------------------------------------------------------------------------- capsule distance
def _segments(rng, n):
    p1, q1, p2, q2 = (rng.normal(size=(n, 3)) for _ in range(4))
    k = n // 6
    q2[:k] = p2[:k] + (q1[:k] - p1[:k]) * rng.uniform(-2, 2, (k, 1))  # parallel
    p2[k:2 * k] = p1[k:2 * k] + (q1[k:2 * k] - p1[k:2 * k]) * rng.uniform(-1, 1, (k, 1))  # collinear, overlapping
    q2[k:2 * k] = p1[k:2 * k] + (q1[k:2 * k] - p1[k:2 * k]) * rng.uniform(0, 2, (k, 1))
    q1[2 * k:3 * k] = p1[2 * k:3 * k]  # a point
    q1[3 * k:4 * k], q2[3 * k:4 * k] = p1[3 * k:4 * k], p2[3 * k:4 * k]  # two points
    mid = 0.5 * (p1[4 * k:5 * k] + q1[4 * k:5 * k])  # crossing segments: distance 0
    p2[4 * k:5 * k], q2[4 * k:5 * k] = mid - rng.normal(size=(k, 3)), mid
    return p1, q1, p2, q2


def _brute(p1, q1, p2, q2):
    """The minimum over s, t in [0, 1] of |p1 + s d1 - p2 - t d2|: a grid, then a bounded polish."""
    grid = np.linspace(0, 1, 41)
    S, T = np.meshgrid(grid, grid)
    out = []
    for a, b, c, d in zip(p1, q1, p2, q2):
        def f(z, a=a, b=b, c=c, d=d):
            return np.linalg.norm(a + z[0] * (b - a) - c - z[1] * (d - c))

        vals = np.linalg.norm(a + S[..., None] * (b - a) - c - T[..., None] * (d - c), axis=-1)
        i = np.unravel_index(np.argmin(vals), vals.shape)
        res = minimize(f, [S[i], T[i]], bounds=[(0, 1), (0, 1)], method="L-BFGS-B", options={"ftol": 1e-15})
        out.append(min(float(res.fun), float(vals.min())))
    return np.array(out)


def test_segment_distance_is_the_minimum_over_both_segments():
    rng = np.random.default_rng(3)
    p1, q1, p2, q2 = _segments(rng, 240)
    got = segment_distance(p1, q1, p2, q2)
    want = _brute(p1, q1, p2, q2)
    # Never above the minimum (it is attained), and the brute force's polish reaches it to ~1e-8.
    assert np.all(got.distance <= want + 1e-12)
    assert np.all(got.distance >= want - 1e-7)
    # The closest points are on the segments and at that distance.
    c1 = p1 + got.s[:, None] * (q1 - p1)
    c2 = p2 + got.t[:, None] * (q2 - p2)
    assert np.all((got.s >= 0) & (got.s <= 1) & (got.t >= 0) & (got.t <= 1))
    np.testing.assert_allclose(np.linalg.norm(c1 - c2, axis=-1), got.distance, atol=1e-12)


def test_segment_distance_gradient_is_the_finite_difference():
    rng = np.random.default_rng(4)
    p1, q1, p2, q2 = (rng.normal(size=(200, 3)) for _ in range(4))
    g = segment_distance(p1, q1, p2, q2).gradient()
    h = 1e-6
    for k in range(4):
        for i in range(3):
            moved = [x.copy() for x in (p1, q1, p2, q2)]
            moved[k][:, i] += h
            up = segment_distance(*moved).distance
            moved[k][:, i] -= 2 * h
            down = segment_distance(*moved).distance
            np.testing.assert_allclose(g[k][:, i], (up - down) / (2 * h), atol=1e-6)


def test_capsule_clearance_is_mujocos_geom_distance():
    mujoco = pytest.importorskip("mujoco")
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        (a1, b1, a2, b2), (r1, r2) = rng.normal(size=(4, 3)), rng.uniform(0.05, 0.3, 2)
        fromto = lambda a, b: " ".join(repr(float(v)) for v in (*a, *b))  # noqa: E731
        xml = (f'<mujoco><worldbody><geom name="a" type="capsule" size="{float(r1)!r}" fromto="{fromto(a1, b1)}"/>'
               f'<geom name="b" type="capsule" size="{float(r2)!r}" fromto="{fromto(a2, b2)}"/></worldbody></mujoco>')
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        got = segment_distance(a1, b1, a2, b2).distance - r1 - r2
        want = mujoco.mj_geomDistance(m, d, 0, 1, 10.0, None)
        if got < 10.0:
            assert abs(float(got) - want) <= 1e-9
            checked += 1
    assert checked >= 30


# ----------------------------------------------------------------------------- the model
def _paper_design(cid: int):
    from binary_hands import examples
    from synth.solve import solve_task

    task = task_from_dict(examples.get("paper").task())
    c = solve_task(task).candidates
    r = list(c.ids).index(cid)
    return design_of(task.topology, c.axes[r], c.angles[r], task.reference_poses, task.poses, task.length_scale)


def test_default_embodiment_runs_links_along_the_common_normals():
    d = _paper_design(1)
    e = default_embodiment(d, Radii.relative(d.scale))
    _, parts, _ = embodiment_parts(d, e)
    st = structure(d.topology)
    for n, c in enumerate(st.link_child):
        link = parts.name.index(f"link{c}")
        v = parts.b[link] - parts.a[link]
        p = int(st.link_parent[n])
        # Perpendicular to both lines, ends on both (the common normal), as long as their distance.
        assert abs(v @ d.directions[p]) <= 1e-12 * d.scale and abs(v @ d.directions[c]) <= 1e-12 * d.scale
        _, _, dist, _ = lines.common_normal(d.axes[p], d.axes[c])
        assert np.linalg.norm(v) == pytest.approx(float(dist), rel=1e-12, abs=1e-12 * d.scale)
    for f, k in enumerate(st.finger_joint):
        finger = parts.name.index(f"finger{st.finger_tip[f] + 1}")
        assert np.allclose(parts.b[finger], d.tips[st.finger_tip[f]])
        assert abs((parts.b[finger] - parts.a[finger]) @ d.directions[k]) <= 1e-12 * d.scale


def test_checked_pairs_exclude_only_what_never_moves_and_cut_joined_parts_at_the_joint():
    # 2-(1,1): body 0 (wrist), body 1 (wrist), bodies 2, 3 (fingers, children of 1).
    task, _, _ = ground_truth_task("2-(1,1)", seed=2)
    t = task_from_dict(task)
    from synth.solve import solve_task

    c = solve_task(t).candidates
    d = design_of(t.topology, c.axes[0], c.angles[0], t.reference_poses, t.poses, t.length_scale)
    _, parts, pairs = embodiment_parts(d, default_embodiment(d, Radii.relative(d.scale)))
    names = {frozenset((parts.name[i], parts.name[j])): tuple(s) for (i, j), s in zip(pairs.index, pairs.span)}
    # Never moving relative to each other: a housing and its parent body's parts, sibling housings.
    for gone in (("housing1", "link1"), ("housing1", "housing0"), ("housing2", "link2"), ("housing2", "palm1"),
                 ("housing2", "housing3"), ("housing2", "link3")):
        assert frozenset(gone) not in names, gone
    # Moving ones are checked: grandparent and child, the parent's link and a child's finger...
    for kept in (("housing0", "housing2"), ("link1", "finger1"), ("finger1", "finger2"), ("housing2", "finger2")):
        assert frozenset(kept) in names, kept
    # ... and parts joined at one joint only beyond its envelope: link2 ends on line 2 where
    # finger1 starts.
    span = np.array(names[frozenset(("link2", "finger1"))])
    assert np.all(span[:, 1] - span[:, 0] < 1.0) and np.all(span[:, 1] > span[:, 0])
    assert np.array_equal(names[frozenset(("finger1", "finger2"))], [[0, 1], [0, 1]])


# ----------------------------------------------------------------------------- the certificate
@pytest.mark.parametrize("topology,seed", [("2-(1,1)", 1), ("2-(1-(1,1),1-(1,1))", 4), ("2-(1-(1,1),1)", 3)])
def test_certified_clearance_never_exceeds_a_dense_resampling(topology, seed):
    from synth.solve import solve_task

    task = task_from_dict(ground_truth_task(topology, seed=seed)[0])
    c = solve_task(task).candidates
    for r in range(min(c.count, 3)):
        d = design_of(task.topology, c.axes[r], c.angles[r], task.reference_poses, task.poses, task.length_scale)
        e = default_embodiment(d, Radii.relative(d.scale, link=0.005, housing=0.01, palm=0.015))
        _, parts, pairs = embodiment_parts(d, e)
        cert = certify(d, parts, pairs, e.t_in, frames=12)
        dense = Sweep.of(d, 600)
        C = dense.clearance(parts, pairs)
        k = np.arange(pairs.count)
        _, fine = closest_approach(d, parts, pairs, k, dense.phase, np.argmin(C, axis=0))
        truth = min(float(C.min()), float(fine.min()))
        assert cert.clearance <= truth + 1e-12 * d.scale
        assert cert.clearance >= truth - 2e-3 * d.scale  # the tolerance of the proof (1e-3 L) and the sampling


# ----------------------------------------------------------------------------- the search
def _two_axis_design(spin: float) -> Design:
    """An RR chain: line 0 the z axis, line 1 parallel through (1, 0, 0); the fingertip at the
    origin's height on the far side, (2, 0, 0), turned about line 1 by -spin, 0, +spin: at
    spin = pi it passes through line 0."""
    axes = np.array([lines.from_point_direction([0, 0, 0], [0, 0, 1]),
                     lines.from_point_direction([1, 0, 0], [0, 0, 1])])
    angles = np.array([[0.0, 0.0], [0.0, -spin], [0.0, spin]])
    tips = np.array([[2.0, 0.0, 0.0]])
    return Design(parse("2"), axes, angles, tips, np.array([1.0, 0.0, 0.0]), 1.0)


def test_search_finds_the_embodiment_that_provably_exists():
    # spin 0.95 pi: the finger sweeps to within 0.16 of line 0, where the default housing sits
    # (the parallel lines' normal through line 0's reference point, at the finger's height).
    d = _two_axis_design(0.95 * np.pi)
    radii = Radii(link=0.05, housing=0.1, palm=0.1)
    start = default_embodiment(d, radii)
    _, parts, pairs = embodiment_parts(d, start)
    assert certify(d, parts, pairs, start.t_in).clearance < 0
    # The witness: the link 0 -> 1 raised to z = 1 (housing 0 with it), the finger left at z = 0.
    witness = Embodiment(np.array([1.0]), np.array([1.0]), np.array([0.0]), np.full((1, 3), np.nan), radii,
                         start.min_housing)
    _, wp, wq = embodiment_parts(d, witness)
    assert certify(d, wp, wq, witness.t_in).clearance > 0.05
    res = search(d, start, SearchOptions(reach=2.0, work=300_000))
    assert res.certificate.clearance > 0
    assert res.default_certificate.clearance < 0


def test_no_embodiment_when_two_fingertips_meet_and_the_parts_and_time_are_named():
    # 2-(1,1) where fingertips 1 and 2 are at the same point at task position 2.
    axes = np.array([lines.from_point_direction([0, 0, 0], [0, 0, 1]),
                     lines.from_point_direction([0, 0, 0], [1, 0, 0]),
                     lines.from_point_direction([0, 1, 0], [0, 0, 1]),
                     lines.from_point_direction([0, -1, 0], [0, 0, 1])])
    tips = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0]])
    # At position 2 joints 2 and 3 turn the tips (radius 1 about lines 2, 3) onto (0, 0, 0)... both
    # meet at the origin: fingertip 1 about (0, 1, 0) by -90 deg, fingertip 2 about (0, -1, 0) by +90.
    angles = np.array([[0, 0, 0, 0], [0, 0, -np.pi / 2, np.pi / 2], [0, 0, 0.3, -0.3]], float)
    d = Design(parse("2-(1,1)"), axes, angles, tips, np.zeros(3), 1.0)
    P = d.point(np.array([2, 3]), np.zeros(2))
    assert np.allclose(P, [[0, 1, 0], [0, -1, 0]])
    res = search(d, default_embodiment(d, Radii(0.05, 0.1, 0.12)), SearchOptions(work=300_000))
    cert = res.certificate
    # The fingers' axes meet: the deepest overlap possible, the sum of their radii (0.05 each).
    assert cert.clearance == pytest.approx(-0.1, abs=1e-3)
    assert {res.parts.name[cert.pair[0]], res.parts.name[cert.pair[1]]} == {"finger1", "finger2"}
    # Named at a time when they do touch that deep: around task position 2 (phase 1).
    i, j = cert.pair
    A, B = Sweep.at(d, np.array([cert.phase])).ends(res.parts)
    at = segment_distance(A[0, i], B[0, i], A[0, j], B[0, j]).distance - 0.1
    assert at == pytest.approx(-0.1, abs=2e-3) and 0.8 < cert.phase < 1.2


def test_search_is_deterministic_for_a_work_budget():
    d = _paper_design(3)
    start = default_embodiment(d, Radii.relative(d.scale))
    a = search(d, start, SearchOptions(work=400_000, seed=1))
    b = search(d, start, SearchOptions(work=400_000, seed=1))
    assert np.array_equal(a.embodiment.vector(), b.embodiment.vector())
    assert a.certificate.clearance == b.certificate.clearance and a.stopped_by == "work"
