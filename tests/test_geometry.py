"""Property tests of the geometry core: synth/dq.py (unit dual quaternions), synth/lines.py.

Every operation runs over batch shapes ``()``, ``(1,)`` and ``(3, 1, 2)``. Tolerances:
``TOL = 1e-12`` absolute for quantities of order 1 (unit quaternions, directions, angles):
each result takes a few dozen float64 operations with rounding ``2.2e-16`` each; lengths
are scaled by the translation range (10 here), hence ``TOL_LEN = 1e-11``. Near-identity
inputs use ``exp(1e-7 * randn)`` so that small-angle branches are hit.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from synth import dq, lines

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics

SHAPES = [(), (1,), (3, 1, 2)]
TOL = 1e-12
TOL_LEN = 1e-11
SCALE = 10.0
seeds = st.integers(0, 2**32 - 1)
prop = settings(max_examples=25, deadline=None)


def assert_same_pose(a, b, atol=TOL, what=""):
    """Equal as displacements: ``a == b`` or ``a == -b`` elementwise (sign-invariant)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    assert_close(a, sign * b, atol=atol, what=what)


def rand_dq(rng, shape):
    return dq.random(rng, shape, translation_scale=SCALE)


def rand_lines(rng, shape):
    return lines.from_point_direction(rng.uniform(-SCALE, SCALE, shape + (3,)), rng.normal(size=shape + (3,)))


def near_identity(rng, shape):
    """``exp(1e-7 * randn)``: a screw displacement of angle ~1e-7 about a random line."""
    return dq.exp_line(1e-7 * rng.normal(size=shape), rand_lines(rng, shape))


def identity(shape):
    return np.broadcast_to(dq.IDENTITY, shape + (8,))


# -- group axioms -------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_group_axioms(shape, seed):
    rng = np.random.default_rng(seed)
    a, b, c = rand_dq(rng, shape), rand_dq(rng, shape), rand_dq(rng, shape)
    assert_close(dq.mul(dq.mul(a, b), c), dq.mul(a, dq.mul(b, c)), TOL_LEN * SCALE, what="associativity")
    assert_close(dq.mul(a, identity(shape)), a, what="right identity")
    assert_close(dq.mul(identity(shape), a), a, what="left identity")
    assert_close(dq.mul(a, dq.conj(a)), identity(shape), TOL_LEN, what="a a^-1")
    assert_close(dq.mul(dq.conj(a), a), identity(shape), TOL_LEN, what="a^-1 a")
    assert_close(dq.inverse(a), dq.conj(a), TOL_LEN, what="inverse == conj for unit")
    assert_close(dq.validity_error(dq.mul(a, b), SCALE), np.zeros(shape), TOL, what="closure")
    # (ab)^-1 = b^-1 a^-1
    assert_close(dq.conj(dq.mul(a, b)), dq.mul(dq.conj(b), dq.conj(a)), TOL_LEN, what="inverse of product")


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_inverse_of_non_unit(shape, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=shape + (8,))
    a[..., 0] += 3.0 * np.sign(a[..., 0] + 0.5)  # keep the primal part well away from zero
    assert_close(dq.mul(a, dq.inverse(a)), identity(shape), 1e-10, what="a inverse(a)")
    assert_close(dq.mul(dq.inverse(a), a), identity(shape), 1e-10, what="inverse(a) a")


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_sign_invariance(shape, seed):
    rng = np.random.default_rng(seed)
    a, x, L = rand_dq(rng, shape), rng.uniform(-SCALE, SCALE, shape + (3,)), rand_lines(rng, shape)
    pos, ang = dq.pose_error(a, -a)
    assert_close(pos, np.zeros(shape), TOL_LEN, what="pose_error(a, -a) position")
    assert_close(ang, np.zeros(shape), TOL, what="pose_error(a, -a) angle")
    assert_close(dq.transform_point(-a, x), dq.transform_point(a, x), TOL_LEN, what="point")
    assert_close(dq.transform_line(-a, L), dq.transform_line(a, L), TOL_LEN * SCALE, what="line")
    R1, t1 = dq.to_rotation_translation(a)
    R2, t2 = dq.to_rotation_translation(-a)
    assert_close(R1, R2, what="rotation")
    assert_close(t1, t2, TOL_LEN, what="translation")
    assert_close(dq.canonical_sign(-a), dq.canonical_sign(a), what="canonical_sign")
    d, alpha = lines.same_line_error(L, -L)
    assert_close(d, np.zeros(shape), TOL_LEN, what="same line, opposite sense")
    assert_close(alpha, np.zeros(shape), TOL, what="same line angle")


# -- batched == looped --------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES[1:])
@prop
@given(seed=seeds)
def test_batched_equals_looped(shape, seed):
    rng = np.random.default_rng(seed)
    a, b = rand_dq(rng, shape), rand_dq(rng, shape)
    L1, L2 = rand_lines(rng, shape), rand_lines(rng, shape)
    th, x = rng.uniform(-3, 3, shape), rng.uniform(-SCALE, SCALE, shape + (3,))
    batched = {
        "mul": dq.mul(a, b),
        "inverse": dq.inverse(a),
        "exp_line": dq.exp_line(th, L1),
        "transform_line": dq.transform_line(a, L1),
        "transform_point": dq.transform_point(a, x),
        "project": dq.project(a * 1.01),
        "pose_error": np.stack(dq.pose_error(a, b), -1),
        "to_position_quaternion": np.concatenate(dq.to_position_quaternion(a), -1),
        "common_normal": np.concatenate(
            [np.concatenate(lines.common_normal(L1, L2)[:2], -1),
             np.stack(lines.common_normal(L1, L2)[2:], -1)], -1),
    }
    for idx in np.ndindex(*shape):
        ca, cb, d, al = lines.common_normal(L1[idx], L2[idx])
        looped = {
            "mul": dq.mul(a[idx], b[idx]),
            "inverse": dq.inverse(a[idx]),
            "exp_line": dq.exp_line(th[idx], L1[idx]),
            "transform_line": dq.transform_line(a[idx], L1[idx]),
            "transform_point": dq.transform_point(a[idx], x[idx]),
            "project": dq.project(a[idx] * 1.01),
            "pose_error": np.stack(dq.pose_error(a[idx], b[idx]), -1),
            "to_position_quaternion": np.concatenate(dq.to_position_quaternion(a[idx]), -1),
            "common_normal": np.concatenate([ca, cb, [d, al]]),
        }
        for name, value in looped.items():
            # identical float operations elementwise: equal to the last bit up to BLAS reordering
            assert_close(batched[name][idx], value, 1e-13 * SCALE * 10, what=f"{name} at {idx}")


# -- near identity ------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_near_identity(shape, seed):
    rng = np.random.default_rng(seed)
    th = 1e-7 * rng.normal(size=shape)
    L = rand_lines(rng, shape)
    e = dq.exp_line(th, L)
    assert_close(dq.validity_error(e, SCALE), np.zeros(shape), TOL)
    pos, ang = dq.pose_error(identity(shape), e)
    # the angle of a tiny rotation must keep its relative accuracy (atan2 form, not arccos)
    assert_close(ang, np.abs(th), 0.0, rtol=1e-9, what="tiny angle")
    # translation of a point at the origin: |th| * distance of the line from the origin
    dist = np.linalg.norm(lines.point_on_line(L), axis=-1)
    assert_close(pos, np.abs(th) * dist, 1e-20, rtol=1e-6, what="tiny translation")
    # rotation matrix round trip at tiny angles
    R, t = dq.to_rotation_translation(e)
    assert_same_pose(dq.from_rotation_translation(R, t), e, TOL, what="near-identity round trip")
    a = near_identity(rng, shape)
    assert_same_pose(dq.mul(a, dq.conj(a)), identity(shape), TOL)
    assert_close(dq.quat_from_matrix(dq.matrix_from_quat(dq.canonical_sign(a)[..., :4])),
                 dq.canonical_sign(a)[..., :4], TOL, what="quat_from_matrix near identity")


# -- screw exponential --------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_exp_line_is_rotation_about_line(shape, seed):
    rng = np.random.default_rng(seed)
    L = rand_lines(rng, shape)
    th = rng.uniform(-np.pi, np.pi, shape)
    x = rng.uniform(-SCALE, SCALE, shape + (3,))
    c = lines.point_on_line(L)
    s = L[..., :3]
    rot = Rotation.from_rotvec((th[..., None] * s).reshape(-1, 3))
    expected = (rot.apply((x - c).reshape(-1, 3)).reshape(shape + (3,))) + c
    assert_close(dq.transform_point(dq.exp_line(th, L), x), expected, TOL_LEN * 10, what="scipy Rotation")
    # Rodrigues' formula, independently of scipy
    v = x - c
    cos, sin = np.cos(th)[..., None], np.sin(th)[..., None]
    rod = v * cos + np.cross(s, v) * sin + s * np.sum(s * v, -1, keepdims=True) * (1 - cos) + c
    assert_close(dq.transform_point(dq.exp_line(th, L), x), rod, TOL_LEN * 10, what="Rodrigues")
    # points on the axis stay; the axis is invariant; angles add; the sense flips with the line
    e = dq.exp_line(th, L)
    assert_close(dq.transform_point(e, c + 3.0 * s), c + 3.0 * s, TOL_LEN * 10, what="axis point")
    assert_close(dq.transform_line(e, L), L, TOL_LEN * 10, what="axis invariant")
    phi = rng.uniform(-np.pi, np.pi, shape)
    assert_same_pose(dq.mul(dq.exp_line(th, L), dq.exp_line(phi, L)), dq.exp_line(th + phi, L), TOL_LEN)
    assert_same_pose(dq.exp_line(th, -L), dq.exp_line(-th, L), TOL)


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_transform_line_is_conjugation(shape, seed):
    rng = np.random.default_rng(seed)
    D, L = rand_dq(rng, shape), rand_lines(rng, shape)
    th = rng.uniform(-3, 3, shape)
    moved = dq.transform_line(D, L)
    assert_close(lines.validity_error(moved, SCALE), np.zeros(shape), TOL)
    # D exp(th/2 S) D^-1 = exp(th/2 D S D^-1)
    assert_same_pose(dq.mul(dq.mul(D, dq.exp_line(th, L)), dq.conj(D)), dq.exp_line(th, moved), TOL_LEN * 10)
    # as a point and a direction
    c = lines.point_on_line(L)
    R, _ = dq.to_rotation_translation(D)
    expected = lines.from_point_direction(dq.transform_point(D, c), np.einsum("...ij,...j->...i", R, L[..., :3]))
    assert_close(moved, expected, TOL_LEN * 10)


# -- conversions --------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_conversions_round_trip(shape, seed):
    rng = np.random.default_rng(seed)
    a = rand_dq(rng, shape)
    t, q = dq.to_position_quaternion(a)
    assert_close(np.linalg.norm(q, axis=-1), np.ones(shape), TOL)
    assert_same_pose(dq.from_position_quaternion(t, q), a, TOL_LEN, what="position/quaternion")
    R, t2 = dq.to_rotation_translation(a)
    assert_close(np.einsum("...ji,...jk->...ik", R, R), np.broadcast_to(np.eye(3), shape + (3, 3)), TOL)
    assert_close(np.linalg.det(R), np.ones(shape), TOL)
    assert_same_pose(dq.from_rotation_translation(R, t2), a, TOL_LEN, what="rotation/translation")
    # agrees with scipy (which stores the scalar last)
    ref = Rotation.from_quat(np.roll(q, -1, axis=-1).reshape(-1, 4)).as_matrix().reshape(shape + (3, 3))
    assert_close(R, ref, TOL, what="scipy matrix")
    # translation convention p0 = 1/2 t p
    x = rng.uniform(-SCALE, SCALE, shape + (3,))
    assert_close(dq.transform_point(a, x), np.einsum("...ij,...j->...i", R, x) + t, TOL_LEN)


def test_quat_from_matrix_half_turns():
    # trace = -1: the branch that a naive (trace-based) conversion gets wrong
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]], float)
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    R = Rotation.from_rotvec(np.pi * axes).as_matrix()
    q = dq.quat_from_matrix(R)
    assert_close(dq.matrix_from_quat(q), R, TOL)
    assert_close(np.abs(q[:, 1:]), np.abs(axes), TOL)


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_project_slightly_off(shape, seed):
    rng = np.random.default_rng(seed)
    a = rand_dq(rng, shape)
    off = a + 1e-4 * rng.normal(size=shape + (8,))
    assert np.all(dq.validity_error(off, SCALE) > 1e-7)
    p = dq.project(off)
    assert_close(dq.validity_error(p, SCALE), np.zeros(shape), TOL, what="projected is valid")
    pos, ang = dq.pose_error(p, a)
    assert np.all(pos < 1e-2) and np.all(ang < 1e-3), "projection moved the pose by more than the noise"
    assert_close(dq.project(a), a, TOL, what="valid input unchanged")
    # validity_error measures the deviation: |p| off by 1e-3
    assert_close(dq.validity_error(a * 1.001, SCALE), np.full(shape, 1e-3), 1e-12, rtol=1e-9)


# -- lines --------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_lines_basic(shape, seed):
    rng = np.random.default_rng(seed)
    c, d = rng.uniform(-SCALE, SCALE, shape + (3,)), rng.normal(size=shape + (3,))
    L = lines.from_point_direction(c, d)
    assert_close(lines.validity_error(L, SCALE), np.zeros(shape), TOL)
    # another point of the line gives the same line
    L2 = lines.from_point_direction(c + 2.5 * d, 3.0 * d)
    dist, ang = lines.same_line_error(L, L2)
    assert_close(dist, np.zeros(shape), TOL_LEN * 10)
    assert_close(ang, np.zeros(shape), TOL)
    assert_close(lines.normalize(2.0 * L), L, TOL_LEN)
    # the closest point to the origin is on the line and orthogonal to s
    p = lines.point_on_line(L)
    assert_close(np.cross(p, L[..., :3]), L[..., 3:], TOL_LEN * 10)
    assert_close(np.sum(p * L[..., :3], -1), np.zeros(shape), TOL_LEN)


@pytest.mark.parametrize("shape", SHAPES)
@prop
@given(seed=seeds)
def test_common_normal_vs_minimisation(shape, seed):
    rng = np.random.default_rng(seed)
    A, B = rand_lines(rng, shape), rand_lines(rng, shape)
    ca, cb, d, alpha = lines.common_normal(A, B)
    for idx in np.ndindex(*shape):
        a, b = A[idx], B[idx]
        pa, pb = lines.point_on_line(a), lines.point_on_line(b)

        def gap(uv, *, pa=pa, a=a, pb=pb, b=b):
            return np.sum((pa + uv[0] * a[:3] - pb - uv[1] * b[:3]) ** 2)

        res = minimize(gap, np.zeros(2), method="BFGS", options={"gtol": 1e-12})
        # BFGS stops at gradient 1e-12: distance accurate to ~1e-6 in absolute terms
        assert_close(d[idx], np.sqrt(res.fun), 1e-5, what="distance vs minimisation")
        assert_close(alpha[idx], np.arccos(np.clip(a[:3] @ b[:3], -1, 1)), 1e-9, what="angle")
    # feet on the lines, joined by a segment orthogonal to both
    for foot, L in ((ca, A), (cb, B)):
        assert_close(np.cross(foot, L[..., :3]), L[..., 3:], TOL_LEN * 10, what="foot on line")
    n = cb - ca
    assert_close(np.sum(n * A[..., :3], -1), np.zeros(shape), TOL_LEN * 10)
    assert_close(np.sum(n * B[..., :3], -1), np.zeros(shape), TOL_LEN * 10)
    assert_close(np.linalg.norm(n, axis=-1), d, TOL_LEN * 10)


def test_common_normal_parallel_and_intersecting():
    a = lines.from_point_direction([0, 0, 0], [0, 0, 1])
    b = lines.from_point_direction([3, 4, 7], [0, 0, -2])
    _, _, d, alpha = lines.common_normal(a, b)
    assert_close(d, 5.0, TOL_LEN)
    assert_close(alpha, np.pi, TOL)
    c = lines.from_point_direction([1, 1, 1], [1, 2, 3])
    e = lines.from_point_direction([1, 1, 1], [-3, 0, 1])
    ca, cb, d, _ = lines.common_normal(c, e)
    assert_close(d, 0.0, TOL_LEN)
    assert_close(ca, [1, 1, 1], TOL_LEN)
    assert_close(cb, [1, 1, 1], TOL_LEN)


def test_common_normal_feet_is_common_normal_bit_for_bit():
    # The ranking's component-first form must give the stored metrics' exact numbers: skew,
    # parallel, antiparallel, intersecting and NaN (failed-candidate) lines alike.
    rng = np.random.default_rng(7)
    n = 600
    a = lines.from_point_direction(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    b = lines.from_point_direction(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    b[:100] = lines.from_point_direction(rng.normal(size=(100, 3)), a[:100, :3])
    b[100:200] = lines.from_point_direction(rng.normal(size=(100, 3)), -a[100:200, :3])
    b[200:300] = lines.from_point_direction(lines.point_on_line(a[200:300]), rng.normal(size=(100, 3)))
    a[300] = np.nan
    a, b = a.reshape(20, 30, 6), b.reshape(20, 30, 6)
    ca, cb, d, _ = lines.common_normal(a, b)
    fa, fb, fd = lines.common_normal_feet(np.moveaxis(a, -1, 0).copy(), np.moveaxis(b, -1, 0).copy())
    # Two implementations (one vectorised over components first): equal to rounding.
    for new, old in ((fa, ca), (fb, cb)):
        new = np.moveaxis(new, 0, -1)
        assert np.array_equal(np.isnan(new), np.isnan(old))
        assert_close(np.nan_to_num(new), np.nan_to_num(old), atol=1e-12, rtol=1e-12)
    assert np.array_equal(np.isnan(fd), np.isnan(d))
    assert_close(np.nan_to_num(fd), np.nan_to_num(d), atol=1e-12, rtol=1e-12)
    assert np.isnan(fd.reshape(-1)[300]) and not np.isnan(np.delete(fd.reshape(-1), 300)).any()


def test_assert_close_rejects_nan():
    with pytest.raises(AssertionError, match="NaN"):
        assert_close(np.array([np.nan]), np.array([0.0]))
    with pytest.raises(AssertionError):
        assert_close(np.array([1.0]), np.array([1.1]))


# -- quaternion helpers: the one Hamilton product and the shortest arc ---------------------------


def test_qmul_components_is_the_rotation_matrix_product():
    """Oracle: R(a b) = R(a) R(b) with scipy's own quaternion -> matrix conversion."""
    rng = np.random.default_rng(3)
    a, b = Rotation.random(50, random_state=rng), Rotation.random(50, random_state=rng)
    qa, qb = a.as_quat(scalar_first=True), b.as_quat(scalar_first=True)
    w, x, y, z = dq.qmul_components(*qa.T, *qb.T)
    prod = np.stack([w, x, y, z], axis=-1)
    assert_close(Rotation.from_quat(prod, scalar_first=True).as_matrix(), (a * b).as_matrix())
    assert_close(dq.qmul(qa, qb), prod)  # qmul is the same formula on (..., 4) arrays


def _arc_cases(rng):
    """Random unit pairs plus the special ones: parallel, antiparallel (also along each axis)."""
    a = rng.normal(size=(40, 3))
    b = rng.normal(size=(40, 3))
    axes = np.eye(3)
    a = np.concatenate([a, a[:5], a[5:10], axes, axes, [[1.0, 1.0, 1.0]]])
    b = np.concatenate([b, a[:5], -a[5:10], axes, -axes, [[-1.0, -1.0, -1.0]]])
    def n(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    return n(a), n(b)


def test_shortest_arc_against_scipy_align_vectors():
    rng = np.random.default_rng(4)
    a, b = _arc_cases(rng)
    q = dq.shortest_arc(a, b)
    assert q.shape == (len(a), 4)
    assert_close(np.linalg.norm(q, axis=-1), np.ones(len(a)))
    R = dq.matrix_from_quat(q)
    assert_close(np.einsum("nij,nj->ni", R, a), b, atol=1e-12, what="a is taken onto b")
    # The rotation angle is the angle between a and b (shortest), which for b = -a is pi.
    angle = 2.0 * np.arctan2(np.linalg.norm(q[:, 1:], axis=-1), np.abs(q[:, 0]))
    between = np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1))
    assert_close(angle, between, atol=1e-12)
    for i in range(len(a)):
        if np.sum(a[i] * b[i]) > -0.99:  # align_vectors' answer is unique away from b = -a
            r, _ = Rotation.align_vectors(b[i][None], a[i][None])
            assert_close(R[i], r.as_matrix(), atol=1e-12, what=f"case {i}")


def test_shortest_arc_special_inputs():
    z = np.array([0.0, 0.0, 1.0])
    assert_close(dq.shortest_arc(z, z), [1.0, 0.0, 0.0, 0.0])  # parallel: the identity
    assert_close(dq.shortest_arc(z, -z), [0.0, 1.0, 0.0, 0.0])  # documented half-turn about +x
    x = np.array([1.0, 0.0, 0.0])
    assert_close(dq.shortest_arc(x, -x), [0.0, 0.0, 1.0, 0.0])  # about +y (least aligned, first)
    # Nearly opposite but above the threshold: the formula, still accurate to ~1e-10.
    d = np.array([1e-5, 0.0, -1.0]) / np.linalg.norm([1e-5, 0.0, -1.0])
    assert_close(dq.matrix_from_quat(dq.shortest_arc(z, d)) @ z, d, atol=1e-10)
