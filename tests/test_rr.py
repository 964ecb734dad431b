"""Spatial RR synthesis (synth.rr): completeness, accuracy, Bennett linkage, degeneracies, IK."""

import numpy as np
import pytest

from synth import dq, lines
from synth.groundtruth import random_lines
from synth.rr import Status, rr_forward, rr_inverse_kinematics, solve_rr, solve_rr_poses

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics


def _problems(n, seed, point_range=10.0, angle_range=2.0):
    rng = np.random.default_rng(seed)
    S = random_lines(rng, (n, 2), point_range)
    ang = rng.uniform(-angle_range, angle_range, size=(n, 2, 2))
    return S, ang, rr_forward(S, ang[:, 0]), rr_forward(S, ang[:, 1])


def _gt_error(sol, S, scale):
    """Relative line error of the solution nearest the ground truth, per problem."""
    errs = []
    for j in range(2):
        d, a = lines.same_line_error(sol.axes[:, j], S)
        errs.append(np.max(np.maximum(d / scale, a), axis=-1))
    return np.min(np.stack(errs, -1), axis=-1)


def test_ten_thousand_random_problems_complete_and_accurate():
    S, ang, D2, D3 = _problems(10_000, seed=42)
    sol = solve_rr(D2, D3)
    assert np.all(sol.status == Status.OK)
    # Both real solutions, distinct, each reaching both positions.
    assert np.all(np.max(np.abs(sol.axes[:, 0] - sol.axes[:, 1]), axis=(-1, -2)) > 1e-6)
    dual = np.maximum(np.linalg.norm(D2[:, 4:], axis=-1), np.linalg.norm(D3[:, 4:], axis=-1))
    assert np.all(sol.residual <= 1e-10 * (1.0 + dual[:, None]))
    # The ground truth is one of the two, in every case (points in [-10, 10]^3: scale 10).
    assert np.all(_gt_error(sol, S, 10.0) < 1e-8)
    # Angles at position 1 are zero; the complex count is six.
    assert np.all(sol.angles[:, :, 0, :] == 0.0)
    assert np.all(sol.complex_count == 6)


def test_batched_equals_looped_and_poses_form():
    S, ang, D2, D3 = _problems(20, seed=1)
    batch = solve_rr(D2.reshape(4, 5, 8), D3.reshape(4, 5, 8))
    assert batch.axes.shape == (4, 5, 2, 2, 6) and batch.status.shape == (4, 5)
    for i in range(20):
        one = solve_rr(D2[i], D3[i])
        assert one.status.shape == ()
        np.testing.assert_allclose(one.axes, batch.axes.reshape(20, 2, 2, 6)[i], atol=1e-12)
    rng = np.random.default_rng(3)
    P1 = dq.random(rng, (20,), 5.0)
    via_poses = solve_rr_poses(P1, dq.mul(D2, P1), dq.mul(D3, P1))
    assert np.all(via_poses.status == Status.OK)
    assert np.all(_gt_error(via_poses, S, 10.0) < 1e-8)


def test_sign_of_displacements_is_irrelevant():
    S, ang, D2, D3 = _problems(50, seed=5)
    a = solve_rr(D2, D3)
    b = solve_rr(-D2, D3)
    assert np.all(b.status == Status.OK)
    for j in range(2):
        d, ang_err = lines.same_line_error(a.axes[:, j], b.axes[:, j])
        assert np.max(d) < 1e-9 and np.max(ang_err) < 1e-9


def test_two_solutions_form_a_bennett_linkage():
    """Closed 4R loop S1-S2-S2'-S1' with Bennett's conditions (Perez-Gracia and McCarthy 2003)."""
    S, ang, D2, D3 = _problems(500, seed=7)
    sol = solve_rr(D2, D3)
    A1, A2 = sol.axes[:, 0, 0], sol.axes[:, 0, 1]
    B1, B2 = sol.axes[:, 1, 0], sol.axes[:, 1, 1]
    d_a, al_a = lines.distance_angle(A1, A2)  # coupler-side link of chain A
    d_b, al_b = lines.distance_angle(B1, B2)
    d_g, al_g = lines.distance_angle(A1, B1)  # ground link
    d_c, al_c = lines.distance_angle(A2, B2)  # coupler link
    # Opposite links equal (angles up to the sense of the axes).
    np.testing.assert_allclose(d_a, d_b, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.sin(al_a), np.sin(al_b), atol=1e-8)
    np.testing.assert_allclose(d_g, d_c, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.sin(al_g), np.sin(al_c), atol=1e-8)
    # Bennett's ratio a / sin(alpha) is the same for adjacent links.
    np.testing.assert_allclose(d_a / np.sin(al_a), d_g / np.sin(al_g), rtol=1e-5)


def _assert_honest(sol, S, scale, expect, factor=10.0):
    """Each problem is either flagged or accurate to what its error estimate states, and the
    family gets the statuses it should.

    ``expect = (min_ok, dominant, min_dominant, allowed)``: at least ``min_ok`` of the problems
    are OK (a near-degenerate family that is still well posed must mostly be solved), at least
    ``min_dominant`` have status ``dominant`` (the flag the family's degeneracy calls for: a
    family that no longer determines its lines must say so, not just fail to be OK), and every
    status is in ``allowed``. The shares were measured on these seeded families of 300 problems
    (:data:`MEASURED`); each bound sits at least 3 binomial standard deviations,
    ``3 sqrt(p (1 - p) / 300)``, and at least 0.03 from the measured share, so a change in
    rounding (numpy, BLAS, platform) does not flip them while a lost solution or flag does. The
    one exception is an exact degeneracy (a joint still to 1e-12 rad), which must be named for
    every problem.
    """
    min_ok, dominant, min_dominant, allowed = expect
    err = _gt_error(sol, S, scale)
    ok = sol.status == Status.OK
    assert np.all(err[ok] <= factor * sol.error_estimate[ok] + 1e-13), (err[ok].max(), sol.error_estimate[ok].max())
    names = sorted({Status(int(v)).name for v in np.unique(sol.status)})
    assert set(names) <= {a.name for a in allowed}, names
    assert np.mean(ok) >= min_ok, (np.mean(ok), names)
    assert np.mean(sol.status == dominant) >= min_dominant, (np.mean(sol.status == dominant), names)
    return ok


OK, ILL, STILL, VFAIL, SPH = (Status.OK, Status.ILL_CONDITIONED, Status.JOINT_STILL, Status.VERIFY_FAILED,
                              Status.SPHERICAL)

#: Status counts of the 300 problems of each family as measured (seeds as below), for the bounds.
MEASURED = {
    ("parallel", 1e-3): {"OK": 298, "ILL_CONDITIONED": 2},
    ("parallel", 1e-5): {"OK": 257, "ILL_CONDITIONED": 43},
    ("parallel", 1e-7): {"ILL_CONDITIONED": 299, "JOINT_STILL": 1},
    ("intersecting", 1e-3): {"OK": 300},
    ("intersecting", 1e-6): {"ILL_CONDITIONED": 300},
    ("intersecting", 1e-9): {"ILL_CONDITIONED": 234, "JOINT_STILL": 65, "SPHERICAL": 1},
    ("tiny", 1e-2): {"OK": 273, "ILL_CONDITIONED": 27},
    ("tiny", 1e-4): {"OK": 9, "ILL_CONDITIONED": 291},
    ("tiny", 1e-6): {"ILL_CONDITIONED": 277, "VERIFY_FAILED": 23},
    ("still", 1e-4): {"OK": 299, "ILL_CONDITIONED": 1},
    ("still", 1e-8): {"OK": 145, "VERIFY_FAILED": 147, "ILL_CONDITIONED": 7, "JOINT_STILL": 1},
    ("still", 1e-12): {"JOINT_STILL": 300},
    ("offset", 1e2): {"OK": 300}, ("offset", 1e3): {"OK": 300}, ("offset", 1e4): {"OK": 300},
}


def _family(n, seed, make):
    rng = np.random.default_rng(seed)
    S, ang = make(rng, n)
    return S, ang, rr_forward(S, ang[:, 0]), rr_forward(S, ang[:, 1])


@pytest.mark.parametrize("eps, expect", [
    (1e-3, (0.95, OK, 0.95, {OK, ILL})),
    (1e-5, (0.75, OK, 0.75, {OK, ILL})),
    # 1e-7 rad between the directions: the common normal is lost in rounding, so none is OK.
    (1e-7, (0.0, ILL, 0.95, {ILL, STILL})),
])
def test_nearly_parallel_axes(eps, expect):
    def make(rng, n):
        c = rng.uniform(-10, 10, (n, 2, 3))
        d = rng.normal(size=(n, 3))
        tilt = np.cross(d, rng.normal(size=(n, 3)))
        tilt /= np.linalg.norm(tilt, axis=-1, keepdims=True)
        d2 = d / np.linalg.norm(d, axis=-1, keepdims=True) + eps * tilt
        S = lines.from_point_direction(c, np.stack([d, d2], 1))
        return S, rng.uniform(-2, 2, (n, 2, 2))

    S, ang, D2, D3 = _family(300, 11, make)
    sol = solve_rr(D2, D3)
    _assert_honest(sol, S, 10.0, expect)


@pytest.mark.parametrize("eps, expect", [
    (1e-3, (0.95, OK, 0.95, {OK, ILL})),
    # Offsets of 1e-6 and below over a scale of 10: the axes intersect to working precision;
    # intersecting axes make the displacements near-pure rotations (zero pitch, or spherical).
    (1e-6, (0.0, ILL, 0.95, {ILL, STILL, SPH})),
    (1e-9, (0.0, ILL, 0.7, {ILL, STILL, SPH})),
])
def test_nearly_intersecting_axes(eps, expect):
    def make(rng, n):
        p = rng.uniform(-10, 10, (n, 3))
        d = rng.normal(size=(n, 2, 3))
        off = np.cross(d[:, 0], d[:, 1])
        off /= np.linalg.norm(off, axis=-1, keepdims=True)
        S = lines.from_point_direction(np.stack([p, p + eps * off], 1), d)
        return S, rng.uniform(-2, 2, (n, 2, 2))

    S, ang, D2, D3 = _family(300, 12, make)
    sol = solve_rr(D2, D3)
    _assert_honest(sol, S, 10.0, expect)


@pytest.mark.parametrize("size, expect", [
    (1e-2, (0.8, OK, 0.8, {OK, ILL})),
    # three poses within 1e-4 rad of each other fix two lines only to ~1e-8 / 1e-4: mostly flagged
    (1e-4, (0.0, ILL, 0.9, {OK, ILL})),
    (1e-6, (0.0, ILL, 0.85, {ILL, VFAIL})),
])
def test_tiny_angles(size, expect):
    def make(rng, n):
        return random_lines(rng, (n, 2)), rng.uniform(-size, size, (n, 2, 2))

    S, ang, D2, D3 = _family(300, 13, make)
    sol = solve_rr(D2, D3)
    ok = _assert_honest(sol, S, 10.0, expect)
    if size <= 1e-4:  # three poses within 1e-4 rad of each other cannot fix two lines to 1e-8
        assert np.mean(ok) <= 0.1


@pytest.mark.parametrize("still, expect", [
    (1e-4, (0.95, OK, 0.95, {OK, ILL})),
    # 1e-8 rad: about half are solved; the rest fail their own verification or are flagged.
    (1e-8, (0.35, OK, 0.35, {OK, ILL, STILL, VFAIL})),
    # 1e-12 rad is still to working precision: the exact degeneracy is named for every problem.
    (1e-12, (0.0, STILL, 1.0, {STILL})),
])
def test_one_joint_nearly_still(still, expect):
    def make(rng, n):
        ang = rng.uniform(-2, 2, (n, 2, 2))
        ang[:, 0, 1] = still  # the distal joint barely moves between positions 1 and 2
        return random_lines(rng, (n, 2)), ang

    S, ang, D2, D3 = _family(300, 14, make)
    sol = solve_rr(D2, D3)
    _assert_honest(sol, S, 10.0, expect)


@pytest.mark.parametrize("offset", [1e2, 1e3, 1e4])
def test_large_offsets(offset):
    def make(rng, n):
        return random_lines(rng, (n, 2), offset), rng.uniform(-2, 2, (n, 2, 2))

    S, ang, D2, D3 = _family(300, 15, make)
    sol = solve_rr(D2, D3)
    ok = _assert_honest(sol, S, offset, (0.95, OK, 0.95, {OK, ILL}))
    dual = np.maximum(np.linalg.norm(D2[:, 4:], axis=-1), np.linalg.norm(D3[:, 4:], axis=-1))
    assert np.all(sol.residual[ok] <= 1e-10 * (1 + dual[ok, None]))


def test_exact_degenerate_inputs_are_named():
    rng = np.random.default_rng(3)
    S = random_lines(rng, (2,))
    D = rr_forward(S, np.array([0.5, 0.7]))
    I = dq.IDENTITY
    Dt = dq.from_position_quaternion([1.0, 2, 3], [1.0, 0, 0, 0])
    par = lines.from_point_direction(np.array([[0, 0, 0], [1, 0, 0.0]]), np.array([[0, 0, 1], [0, 0, 1.0]]))
    sph = lines.from_point_direction(np.array([[1, 1, 1], [1, 1, 1.0]]), np.array([[0, 0, 1], [0, 1, 1.0]]))
    D2 = np.stack([I, Dt, rr_forward(par, np.array([0.5, 0.3])), rr_forward(sph, np.array([0.5, 0.3])),
                   rr_forward(S, np.array([0.5, 0.0])), D])
    D3 = np.stack([D, D, rr_forward(par, np.array([-0.4, 0.9])), rr_forward(sph, np.array([-0.4, 0.9])),
                   rr_forward(S, np.array([-0.4, 0.9])), rr_forward(S, np.array([1.0, -1.2]))])
    with np.errstate(all="raise"):  # no warnings leak out of the masked problems
        sol = solve_rr(D2, D3)
    assert [Status(s) for s in sol.status] == [
        Status.COINCIDENT, Status.PURE_TRANSLATION, Status.PLANAR, Status.SPHERICAL, Status.JOINT_STILL, Status.OK]
    assert np.all(np.isnan(sol.axes[:5])) and np.all(np.isfinite(sol.axes[5]))
    assert np.all(np.isinf(sol.error_estimate[:5]))
    assert all(Status(s).description for s in sol.status)


def test_inverse_kinematics_exact_and_least_squares():
    S, ang, D2, D3 = _problems(200, seed=9)
    th, pe, re = rr_inverse_kinematics(S, D2, length_scale=10.0)
    wrapped = (th - ang[:, 0] + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(wrapped)) < 1e-9 and pe.max() < 1e-10 and re.max() < 1e-12
    # Either sign of D gives the same angles (mod 2 pi).
    th2, _, _ = rr_inverse_kinematics(S, -D2, length_scale=10.0)
    assert np.max(np.abs((th2 - th + np.pi) % (2 * np.pi) - np.pi)) < 1e-9
    # Unreachable displacement: a small perturbation gives the least-squares angles and a residual
    # of the size of the perturbation.
    bump = dq.from_position_quaternion([1e-3, 0, 0], [1.0, 0, 0, 0])
    th3, pe3, re3 = rr_inverse_kinematics(S, dq.mul(bump, D2), length_scale=10.0)
    assert np.all(pe3 > 1e-5) and np.all(pe3 < 2e-3)
    assert np.max(np.abs((th3 - th + np.pi) % (2 * np.pi) - np.pi)) < 1e-2


@pytest.mark.parametrize("seed", range(4))
def test_largest_real_cubic_root_is_numpys_largest_real_root(seed):
    # Oracle: numpy.roots (companion-matrix eigenvalues) on cubics with one and with three real roots.
    from synth.rr import _largest_real_cubic_root

    rng = np.random.default_rng(seed)
    three = rng.normal(size=(50, 3)) * 3.0  # three real roots r1, r2, r3: m^3 + B m^2 + C m + D
    B = -three.sum(axis=1)
    C = three[:, 0] * three[:, 1] + three[:, 1] * three[:, 2] + three[:, 0] * three[:, 2]
    D = -three.prod(axis=1)
    one = rng.normal(size=(50, 3))  # one real root: (m - r)(m^2 + p m + q) with p^2 < 4 q
    r, p = one[:, 0], one[:, 1]
    q = p * p / 4.0 + np.abs(one[:, 2]) + 0.1
    B2, C2, D2 = p - r, q - r * p, -r * q
    for b, c, d in ((B, C, D), (B2, C2, D2)):
        got = _largest_real_cubic_root(b, c, d)
        for k in range(b.size):
            roots = np.roots([1.0, b[k], c[k], d[k]])
            want = roots[np.abs(roots.imag) < 1e-7].real.max()
            assert abs(got[k] - want) <= 1e-10 * max(1.0, abs(want))
    # Roots over six decades: the closed form loses digits there, and its Newton polish must
    # bring the largest back to rounding (the roots themselves are the oracle).
    decades = 10 ** rng.uniform(-3, 3, (200, 3))
    spread = decades * np.array([1.0, -1.0, 1.0])
    b, c, d = (-spread.sum(1), spread[:, 0] * spread[:, 1] + spread[:, 1] * spread[:, 2] + spread[:, 0] * spread[:, 2],
               -spread.prod(1))
    got = _largest_real_cubic_root(b, c, d)
    assert np.all(np.abs(got - spread.max(1)) <= 1e-12 * np.maximum(1.0, spread.max(1)))


@pytest.mark.parametrize("roots", [(3 + 0.5j, 3 + 0.9j), (0.3 + 0.5j, -1.2 + 0.4j), (-2 + 0.05j, 1 + 2j)])
def test_split_condition_bounds_the_measured_root_movement(roots):
    """The split's condition number (synth.rr._split_condition) against the roots themselves: the
    quartic with those root pairs, every coefficient moved by a relative 1e-9 with random signs,
    solved again by numpy.roots; each root's movement relative to 1 + |r| is at most the condition
    number times 1e-9 (first order, so within 1 %), and the worst of 200 sign patterns reaches at
    least a twentieth of it (the bound is not loose). Two pairs with one real part (3 + 0.5i,
    3 + 0.9i) are the case where the pairs' distance matters most."""
    from synth.rr import _split_condition

    r1, r2 = roots
    quad = [np.poly([r, np.conj(r)]).real for r in (r1, r2)]
    c = np.polymul(*quad)  # monic: 1, n3, n2, n1, n0
    kappa = float(_split_condition(tuple(c[1:]), r1.real, r1.imag, r2.real, r2.imag))
    rng = np.random.default_rng(0)
    worst = 0.0
    eps = 1e-9
    for _ in range(200):
        moved = c * (1.0 + eps * rng.choice([-1.0, 1.0], c.size))
        moved[0] = 1.0
        got = np.roots(moved)
        for r in (r1, r2):
            d = np.abs(got - r).min()
            worst = max(worst, d / (1.0 + abs(r)) / eps)
    assert worst <= 1.01 * kappa
    assert worst >= kappa / 20.0
