r"""Spatial RR chain: exact three-position synthesis and inverse kinematics (Section 5.3).

Problem
-------
Given the reference position and two relative displacements ``D2, D3`` (fixed frame,
``D_k = P_k P_1^-1``), find every pair of lines ``(S1, S2)`` and angles with

    exp(a_k/2 S1) exp(b_k/2 S2) = ±D_k,   k = 2, 3,   a_1 = b_1 = 0.

This is the problem the paper writes as Eq. (7). It has six complex solutions and, in the
generic case, exactly two real ones, which together form a Bennett linkage (Tsai and Roth
1973; Perez-Gracia and McCarthy 2003).

Method: quadratic motion polynomial and its factorisation
----------------------------------------------------------
We do not solve Eq. (7) directly; we use the route of Brunnthaler, Schröcker and Husty (2005)
and Hegedüs, Schicho and Schröcker (2013), derived here for our conventions.

1. *Every real RR solution lies on a quadratic motion through the three poses.* For a
   rotation ``exp(th/2 S) ∝ cot(th/2) + S``. Along the coupled motion
   ``cot(b/2) = alpha cot(a/2) + beta`` (the affine map through the two points
   ``(cot a_k/2, cot b_k/2)``, k = 2, 3, which also passes through ``(inf, inf)``, position 1) the
   product ``(t - h1)(t - h2)`` with ``h_i = a_i + b_i S_i`` and ``t`` affine in ``cot(a/2)``
   is a monic quadratic polynomial with dual-quaternion coefficients. An affine change of ``t``
   puts position 1 at ``t = inf``, position 2 at ``t = 0`` and position 3 at ``t = 1``:

       C(t) = t^2 + c1 t + c0,   c0 = l2 D2,   1 + c1 + c0 = l3 D3,

   with unknown real scalars ``l2, l3`` (dual quaternions are projective: ``C(t)`` only needs
   to be proportional to the pose).
2. *The Study condition fixes ``l2, l3`` linearly.* ``C`` is a motion iff the dual part of
   its norm polynomial ``C C~`` vanishes identically. That dual part has degree <= 3 and
   vanishes at ``t = 0, 1`` already (``D2, D3`` are unit), so two coefficients remain:
   ``t^3``: ``l3 ds(D3) = l2 ds(D2)``; ``t^1``: ``l3 ds(D3 D2~) = ds(D2)`` (``ds`` = dual
   scalar part, ``p0w``; ``~`` = conjugate). Hence

       l2 = ds(D3) / ds(D3 D2~),   l3 = ds(D2) / ds(D3 D2~).

   ``ds(D) = -(d/2) sin(phi/2)`` vanishes exactly when a relative displacement has zero
   pitch (pure rotation). Then one joint can stay still between two positions and the
   quadratic degenerates: status :data:`Status.JOINT_STILL`.
3. *Factorisation.* The norm polynomial ``N = C C~`` is a real quartic, positive on the real
   line. Each real monic quadratic factor ``M`` of ``N`` (a pair of complex-conjugate roots)
   gives one factorisation ``C = (t - h1)(t - h2)``: the remainder of ``C`` divided by ``M`` is
   linear, ``R = r1 t + r0``, and its unique zero ``h2 = -r1^{-1} r0`` is the right factor;
   then ``h1 = -c1 - h2``. A positive quartic has exactly two real quadratic factors, hence
   two real RR chains; the other four pairings of its roots give the four complex solutions
   (six in all). Equal factors (a double root pair) are :data:`Status.DOUBLE_ROOT`.
4. *Axes and angles.* ``h_i = a_i + b_i S_i`` with ``b_i > 0`` and ``S_i`` a unit line. At
   parameter ``t`` the joint angle is ``th_i = 2 atan2(-b_i, t - a_i)``: 0 at ``t = inf``
   (position 1), and the angles at positions 2, 3 are read at ``t = 0, 1``, wrapped to
   ``(-pi, pi]``.

The quartic is factored in closed form (Ferrari's resolvent cubic, largest root, then two
Bairstow/Newton steps on the quadratic factor), fully vectorised. Every solution is verified
by forward kinematics; the residual is ``min_± |FK - ±D|`` (8-vector norm), reported per
solution.

Error estimate and statuses
---------------------------
Lengths are measured in the problem's own unit (``length_scale``; the hand synthesis solves in
its task's frame, where that is the task's spread), so every threshold below is relative to the
problem's size, not to its distance from the origin.
The method divides three times: by ``ds`` values (step 2), by the separation of the two root
pairs (step 3) and by the primal part of ``r1`` (step 3). The a-priori error estimate is
``eps * (kappa_l + kappa_split * kappa_div + kappa_div)``: ``kappa_l`` and ``kappa_div`` the
relative amplification of a rounding error by the first and last division, ``kappa_split``
the first-order sensitivity of the quartic's factors (a root moves by ``dN(r) / N'(r)``), which
then passes through the last division. Where that estimate (times a safety factor) or the
residual says digits may be lost, one Newton step on the 12 synthesis equations refines the
solution and replaces the estimate by the Jacobian-based forward-error bound ``|J^-1| |F|``.
Problems whose estimate exceeds ``ill_conditioned`` (default 1e-8, i.e. fewer than 8 correct
digits) are flagged :data:`Status.ILL_CONDITIONED` and still solved, so that a caller can look.
Exact degenerate inputs get their own status and no solution: coincident positions, pure
translations, planar motions (parallel rotation axes: a continuum of RR chains with parallel
axes), spherical motions (every displacement fixes a common point: a continuum of chains with
intersecting axes).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from hands_kernel.numbers import wrap_angle
from synth import dq, lines

__all__ = ["Status", "FLAGGED", "combine_status", "RRSolution", "solve_rr", "solve_rr_poses", "rr_inverse_kinematics",
           "rr_forward"]

EPS = np.finfo(np.float64).eps
#: The a-priori estimate of unrefined problems is multiplied by this factor: over 10^5 random
#: problems the observed axis error exceeded the raw estimate by at most a factor of ~6.
_APRIORI_SAFETY = 50.0


class Status(IntEnum):
    """Per-problem outcome of :func:`solve_rr` (also used per candidate by the hand synthesis)."""

    OK = 0
    COINCIDENT = 1  #: two task positions coincide (a relative displacement is the identity)
    PURE_TRANSLATION = 2  #: a relative displacement has no rotation
    PLANAR = 3  #: all rotation axes parallel: a continuum of solutions with parallel joint axes
    SPHERICAL = 4  #: all displacements fix a common point: a continuum with intersecting axes
    JOINT_STILL = 5  #: a relative displacement has zero pitch: one joint would not move
    DOUBLE_ROOT = 6  #: the norm polynomial has a double root pair: the two solutions merge
    ILL_CONDITIONED = 7  #: solved, but the error estimate exceeds the requested accuracy
    VERIFY_FAILED = 8  #: forward kinematics of the solution does not reach the task
    IK_APPROXIMATE = 9  #: pre-designed axes reach the displacement only approximately
    FITTED = 10  #: a least-squares fit of a task with more than three positions (synth.fit)

    @property
    def description(self) -> str:
        return _DESCRIPTIONS[self]


_DESCRIPTIONS = {
    Status.OK: "verified",
    Status.COINCIDENT: "two task positions coincide",
    Status.PURE_TRANSLATION: "a relative displacement is a pure translation (no rotation)",
    Status.PLANAR: "planar motion: all rotation axes are parallel, a continuum of RR chains with parallel axes",
    Status.SPHERICAL: ("spherical motion: every displacement fixes one point, "
                       "a continuum of RR chains with intersecting axes"),
    Status.JOINT_STILL: "a relative displacement has zero pitch: one joint would be still between two positions",
    Status.DOUBLE_ROOT: "double root: the two RR solutions coincide",
    Status.ILL_CONDITIONED: "ill-conditioned: the error estimate exceeds the requested accuracy",
    Status.VERIFY_FAILED: "forward kinematics of the solution does not reach the task",
    Status.IK_APPROXIMATE: "pre-designed axes reach the displacement only approximately",
    Status.FITTED: "least-squares fit of more than three positions (residual stated per candidate)",
}


#: Statuses of a solution that is usable but flagged (the same set as :data:`synth.stream.USABLE`).
FLAGGED = (Status.ILL_CONDITIONED, Status.IK_APPROXIMATE)


def combine_status(first: np.ndarray, then: np.ndarray) -> np.ndarray:
    """A design's status from the statuses of its parts, ``first`` (the stages below) before
    ``then`` (its own stage): the first failure, else the first flag (:data:`FLAGGED`), else 0.
    A failed stage is never hidden behind a flagged one below it (an approximate pre-designed pair
    under a degenerate split is a design that does not exist, not an approximate one)."""
    first, then = np.asarray(first), np.asarray(then)
    failed_first = (first != 0) & ~np.isin(first, FLAGGED)
    failed_then = (then != 0) & ~np.isin(then, FLAGGED)
    return np.where(failed_first, first, np.where(failed_then, then, np.where(first != 0, first, then)))


@dataclass
class RRSolution:
    """Solutions of a batch of RR problems, leading shape ``B``.

    ``axes``: ``(*B, 2, 2, 6)`` [solution, joint (proximal, distal), Plücker line] at the
    reference configuration; ``angles``: ``(*B, 2, 3, 2)`` [solution, position 1..3, joint]
    (row 0 is 0); ``residual``: ``(*B, 2)`` forward-kinematics residual ``max_k min_± |FK_k -
    ±D_k|`` with dual parts in units of the problem's length scale; ``status``: ``(*B,)``
    :class:`Status`; ``error_estimate``: ``(*B,)`` relative accuracy estimate; ``complex_count``:
    ``(*B,)`` number of complex solutions (6 generically, counting the two real ones; 0 where the
    problem is degenerate).
    """

    axes: np.ndarray
    angles: np.ndarray
    residual: np.ndarray
    status: np.ndarray
    error_estimate: np.ndarray
    complex_count: np.ndarray


def _norm(x, keepdims: bool = False):
    """Euclidean norm over the last axis (einsum: much faster than np.linalg.norm for 3..8 entries)."""
    x = np.asarray(x)
    n = np.sqrt(np.einsum("...i,...i->...", x, x))
    return n[..., None] if keepdims else n


def _ds(d):
    return d[..., 4]


def rr_forward(axes: npt.ArrayLike, angles: npt.ArrayLike) -> np.ndarray:
    """``exp(a/2 S1) exp(b/2 S2)``: ``axes (..., 2, 6)``, ``angles (..., 2)`` -> ``(..., 8)``.

    Expanded as ``ca cb + sa cb S1 + ca sb S2 + sa sb S1 S2`` (``ca = cos a/2``, ...) with the
    line product ``S1 S2 = -(s1.s2) + s1 x s2 + eps(-(s1.s2_0 + s1_0.s2) + s1 x s2_0 + s1_0 x s2)``:
    it depends on the axes only, so a batch of positions for the same axes costs a few scalar
    products per component instead of two exponentials and a full product.
    """
    axes = np.asarray(axes, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    s1, s10, s2, s20 = axes[..., 0, :3], axes[..., 0, 3:], axes[..., 1, :3], axes[..., 1, 3:]
    pw = -np.einsum("...i,...i->...", s1, s2)
    pv = np.cross(s1, s2)
    p0w = -(np.einsum("...i,...i->...", s1, s20) + np.einsum("...i,...i->...", s10, s2))
    p0v = np.cross(s1, s20) + np.cross(s10, s2)
    h = 0.5 * angles
    ca, sa = np.cos(h[..., 0]), np.sin(h[..., 0])
    cb, sb = np.cos(h[..., 1]), np.sin(h[..., 1])
    k1, k2, k12 = (sa * cb)[..., None], (ca * sb)[..., None], sa * sb
    shape = np.broadcast_shapes(angles.shape[:-1], axes.shape[:-2])
    out = np.empty(shape + (8,))
    out[..., 0] = ca * cb + k12 * pw
    out[..., 1:4] = k1 * s1 + k2 * s2 + k12[..., None] * pv
    out[..., 4] = k12 * p0w
    out[..., 5:8] = k1 * s10 + k2 * s20 + k12[..., None] * p0v
    return out


def _signless_residual(a, b) -> np.ndarray:
    return np.minimum(_norm(a - b), _norm(a + b))


def _rotation_angle(d) -> np.ndarray:
    return 2.0 * np.arctan2(_norm(d[..., 1:4]), np.abs(d[..., 0]))


def _classify(D2, D3, D23, tol: float) -> np.ndarray:
    """Exact-degeneracy statuses (before solving); ``tol`` is a relative threshold."""
    status = np.zeros(D2.shape[:-1], dtype=np.int32)
    ang = np.stack([_rotation_angle(D2), _rotation_angle(D3), _rotation_angle(D23)], -1)
    trans = np.stack([_norm(D[..., 4:]) for D in (D2, D3, D23)], -1)
    scale = 1.0 + np.max(trans, axis=-1)
    coincident = np.any((ang < tol) & (trans < tol * scale[..., None]), axis=-1)
    pure_t = np.any(ang < tol, axis=-1) & ~coincident
    # Parallel rotation axes (the rotations commute): planar motion. All three pairs are tested,
    # D23 included: when positions 2 and 3 nearly coincide, D3 ~ D2 and their axes agree
    # trivially, while D23's tiny rotation has a direction of rounding noise; the problem is
    # then named by its coincidence or its zero pitch, never "planar".
    v2, v3, v23 = D2[..., 1:4], D3[..., 1:4], D23[..., 1:4]
    n2, n3, n23 = _norm(v2), _norm(v3), _norm(v23)
    planar = ((_norm(np.cross(v2, v3)) < tol * n2 * n3) & (_norm(np.cross(v2, v23)) < tol * n2 * n23)
              & (_norm(np.cross(v3, v23)) < tol * n3 * n23))
    # Spherical: both are pure rotations (zero pitch) about lines through a common point.
    ds2, ds3 = np.abs(_ds(D2)), np.abs(_ds(D3))
    zero_pitch = (ds2 < tol * scale) & (ds3 < tol * scale)
    spherical = np.zeros_like(zero_pitch)
    if np.any(zero_pitch):  # rare: only then are the screw axes needed
        idx = np.nonzero(zero_pitch)
        dist, _ = lines.distance_angle(_screw_axis(D2[idx]), _screw_axis(D3[idx]))
        spherical[idx] = dist < tol * scale[idx]
    status[spherical] = Status.SPHERICAL
    status[planar & (status == 0)] = Status.PLANAR
    status[pure_t] = Status.PURE_TRANSLATION
    status[coincident] = Status.COINCIDENT
    return status


def _screw_axis(D) -> np.ndarray:
    """Screw axis line of a displacement with nonzero rotation (``(..., 6)``)."""
    p, p0 = D[..., :4], D[..., 4:]
    sin = _norm(p[..., 1:], keepdims=True)
    sin = np.where(sin == 0, 1.0, sin)
    s = p[..., 1:] / sin
    # D = cos + sin S + eps(-d/2 sin + d/2 cos S + sin S0...): the moment is the dual vector
    # part minus its component along s times cos, divided by sin.
    cos = p[..., :1]
    v0 = p0[..., 1:]
    w0 = p0[..., :1]
    # p0_vec = (d/2) cos s + sin s0, p0_w = -(d/2) sin  =>  s0 = (p0_vec + w0 cos/sin s) / sin
    s0 = (v0 + (w0 * cos / sin) * s) / sin
    return lines.normalize(np.concatenate([s, s0], axis=-1))


def _factor_positive_quartic(n3, n2, n1, n0):
    """Split ``t^4 + n3 t^3 + n2 t^2 + n1 t + n0`` (no real roots) into two real monic quadratics.

    Returns ``(u1, v1, u2, v2)`` with ``N = (t^2 + u1 t + v1)(t^2 + u2 t + v2)``. Ferrari's
    resolvent cubic (largest real root by the trigonometric/Cardano formula) gives the start;
    two Bairstow steps (Newton on the quadratic factor) bring it to full accuracy.
    """
    a = n3
    p = n2 - 3.0 * a * a / 8.0
    q = n1 - a * n2 / 2.0 + a**3 / 8.0
    r = n0 - a * n1 / 4.0 + a * a * n2 / 16.0 - 3.0 * a**4 / 256.0
    # Resolvent: 8 m^3 - 4 p m^2 - 8 r m + (4 p r - q^2) = 0, i.e. m^3 + B m^2 + C m + D = 0.
    B = -p / 2.0
    C = -r
    D = (4.0 * p * r - q * q) / 8.0
    m = _largest_real_cubic_root(B, C, D)
    w2 = np.maximum(2.0 * m - p, 0.0)
    w = np.sqrt(w2)
    z_from_w = q / (2.0 * np.where(w > 0, w, 1.0))
    z_from_m = np.copysign(np.sqrt(np.maximum(m * m - r, 0.0)), q)
    z = np.where(w2 > np.abs(m * m - r), z_from_w, z_from_m)
    # (y^2 - w y + m + z)(y^2 + w y + m - z) with y = t + a/4
    beta1, gamma1 = -w, m + z
    beta2, gamma2 = w, m - z
    s = a / 4.0
    u1, v1 = beta1 + 2 * s, s * s + beta1 * s + gamma1
    u2, v2 = beta2 + 2 * s, s * s + beta2 * s + gamma2
    coeffs = (n3, n2, n1, n0)
    u1, v1 = _bairstow(coeffs, u1, v1)
    u2, v2 = _bairstow(coeffs, u2, v2)
    return u1, v1, u2, v2


def _largest_real_cubic_root(B, C, D):
    """Largest real root of ``m^3 + B m^2 + C m + D`` (vectorised), polished by Newton steps."""
    Q = (B * B - 3.0 * C) / 9.0
    R = (2.0 * B**3 - 9.0 * B * C + 27.0 * D) / 54.0
    three_real = R * R < Q**3
    Qs = np.where(three_real, Q, 1.0)
    sq = np.sqrt(np.abs(Qs))
    cos_arg = np.clip(R / np.where(three_real, sq**3, 1.0), -1.0, 1.0)
    theta = np.arccos(cos_arg)
    m_trig = -2.0 * sq * np.cos(theta / 3.0) - B / 3.0
    m_trig2 = -2.0 * sq * np.cos((theta + 2 * np.pi) / 3.0) - B / 3.0
    m_trig3 = -2.0 * sq * np.cos((theta - 2 * np.pi) / 3.0) - B / 3.0
    m_t = np.maximum(np.maximum(m_trig, m_trig2), m_trig3)
    A_ = -np.sign(R) * np.cbrt(np.abs(R) + np.sqrt(np.maximum(R * R - Q**3, 0.0)))
    Bc = np.where(A_ != 0, Q / np.where(A_ != 0, A_, 1.0), 0.0)
    m_c = A_ + Bc - B / 3.0
    m = np.where(three_real, m_t, m_c)
    for _ in range(2):
        f = ((m + B) * m + C) * m + D
        fp = (3.0 * m + 2.0 * B) * m + C
        step = np.where(np.abs(fp) > 0, f / np.where(fp != 0, fp, 1.0), 0.0)
        m = m - step
    return m


def _bairstow(coeffs, u, v, iterations: int = 2):
    """Newton steps for the quadratic factor ``t^2 + u t + v`` of the monic quartic ``coeffs``."""
    n3, n2, n1, n0 = coeffs
    for _ in range(iterations):
        # Synthetic division of t^4 + n3 t^3 + n2 t^2 + n1 t + n0 by t^2 + u t + v.
        b4 = 1.0
        b3 = n3 - u * b4
        b2 = n2 - u * b3 - v * b4
        b1 = n1 - u * b2 - v * b3
        b0 = n0 - u * b1 - v * b2
        # N = (t^2 + u t + v)(t^2 + b3 t + b2) + b1 (t + u) + b0; Newton on (b1, b0) = 0 with
        # the partial derivatives from the same recurrence run on the b's (Bairstow).
        c4 = b4
        c3 = b3 - u * c4
        c2 = b2 - u * c3 - v * c4
        c1 = b1 - u * c2 - v * c3
        det = c2 * c2 - c3 * c1
        ok = np.abs(det) > 0
        det = np.where(ok, det, 1.0)
        du = (b1 * c2 - b0 * c3) / det
        dv = (b0 * c2 - b1 * c1) / det
        u = np.where(ok, u + du, u)
        v = np.where(ok, v + dv, v)
    return u, v


def _poly_roots_pair(u, v):
    """Roots ``(-u/2 ± i sqrt(v - u^2/4))`` of ``t^2 + u t + v`` as (real part, imag part >= 0)."""
    return -u / 2.0, np.sqrt(np.maximum(v - u * u / 4.0, 0.0))


def _split_condition(coeffs, re1, im1, re2, im2):
    """How much splitting the monic quartic ``t^4 + n3 t^3 + n2 t^2 + n1 t + n0`` (``coeffs``) into
    its two quadratic factors, roots ``re1 + i im1`` and ``re2 + i im2`` (upper halves), amplifies a
    relative error of its coefficients, per root relative to ``1 + |r|``; the larger of the two.

    First-order root perturbation: an error dN of N moves a root r of factor M1 by
    dN(r) / (M1'(r) M2(r)), |M1'(r)| = 2 Im r, |M2(r)| = |r - r2| |r - conj(r2)|, and relative
    errors eps of the coefficients make |dN(r)| at most eps * sum |n_k| |r|^(4-k)."""
    kappa = np.zeros(np.shape(re1))
    full = (np.ones(np.shape(re1)), *coeffs)
    for (re_a, im_a), (re_b, im_b) in (((re1, im1), (re2, im2)), ((re2, im2), (re1, im1))):
        mod = np.hypot(re_a, im_a)
        dn = sum(np.abs(c) * mod ** (4 - i) for i, c in enumerate(full))
        far = np.hypot(re_a - re_b, im_a - im_b) * np.hypot(re_a - re_b, im_a + im_b)
        kappa = np.maximum(kappa, dn / np.maximum(2.0 * im_a * far * (1.0 + mod), 1e-300))
    return kappa


def _rotation_factor(h):
    """``h = a + b S`` (``(..., 8)``, rotation quaternion) -> ``(a, b > 0, S (..., 6))``."""
    a = h[..., 0]
    vec = np.concatenate([h[..., 1:4], h[..., 5:8]], axis=-1)
    b = _norm(h[..., 1:4])
    S = lines.normalize(vec / np.where(b > 0, b, 1.0)[..., None])
    return a, b, S


def _angle_at(a, b, t):
    th = 2.0 * np.arctan2(-b, t - a)
    return np.where(th > np.pi, th - 2 * np.pi, np.where(th <= -np.pi, th + 2 * np.pi, th))


def solve_rr(D2: npt.ArrayLike, D3: npt.ArrayLike, *, ill_conditioned: float = 1e-8,
             degenerate_tol: float = 1e-12, length_scale: float | None = None) -> RRSolution:
    """Solve a batch of spatial RR three-position problems.

    ``D2, D3``: ``(..., 8)`` relative displacements ``P_k P_1^-1`` in the fixed frame (unit
    dual quaternions; either sign). ``ill_conditioned``: relative accuracy below which a
    problem is flagged. ``degenerate_tol``: relative threshold for the exact degeneracies.
    ``length_scale``: the problem's size (scalar or per problem); default: the larger translation
    of ``D2, D3`` (1 where both are zero). The problem is solved with lengths in that unit, so
    every threshold is relative to it (scaling a problem changes no verdict), and ``residual`` is
    relative too: the dual parts of the forward-kinematics error are divided by it.
    Returns :class:`RRSolution`; problems never raise: each gets a :class:`Status`.
    """
    D2, D3 = np.broadcast_arrays(np.asarray(D2, dtype=np.float64), np.asarray(D3, dtype=np.float64))
    shape = D2.shape[:-1]
    # Contiguous copies: numpy's vectorised kernels (cbrt, hypot, arctan2, ...) may round a last
    # bit differently from its strided loops, so a problem's solution would depend on the layout
    # of the batch it came in (a stage solved for all pairs, or for the few a streamed search
    # picks). Contiguous input makes every batch lay a problem's numbers out alike.
    D2, D3 = np.ascontiguousarray(D2.reshape(-1, 8)), np.ascontiguousarray(D3.reshape(-1, 8))
    if length_scale is None:
        L = np.maximum(_norm(D2[:, 4:]), _norm(D3[:, 4:]))
        L = np.where(L > 0, L, 1.0)
    else:
        L = np.broadcast_to(np.asarray(length_scale, np.float64), shape).reshape(-1)
    unit = bool(np.all(L == 1.0))  # the hand's normalised frame: nothing to rescale
    if not unit:
        D2, D3 = D2.copy(), D3.copy()
        D2[:, 4:] /= L[:, None]
        D3[:, 4:] /= L[:, None]
    with np.errstate(all="ignore"):  # degenerate problems are masked and named, not warned about
        sol = _solve_rr(D2, D3, ill_conditioned, degenerate_tol)
    if not unit:
        sol.axes[..., 3:] *= L[:, None, None, None]
    return RRSolution(*(getattr(sol, f).reshape(shape + getattr(sol, f).shape[1:])
                        for f in ("axes", "angles", "residual", "status", "error_estimate", "complex_count")))


def _solve_rr(D2, D3, ill_conditioned, degenerate_tol) -> RRSolution:
    D2, D3 = np.broadcast_arrays(D2, D3)
    shape = D2.shape[:-1]
    D23 = dq.mul(D3, dq.conj(D2))
    status = _classify(D2, D3, D23, degenerate_tol)

    ds2, ds3, ds23 = _ds(D2), _ds(D3), _ds(D23)
    scale = 1.0 + np.maximum(_norm(D2[..., 4:]), _norm(D3[..., 4:]))
    min_ds = np.minimum(np.minimum(np.abs(ds2), np.abs(ds3)), np.abs(ds23))
    still = (min_ds < degenerate_tol * scale) & (status == 0)
    status[still] = Status.JOINT_STILL
    # Step 2: l2, l3 (safe denominators where degenerate; those problems are masked later).
    den = np.where(np.abs(ds23) > 0, ds23, 1.0)
    l2 = ds3 / den
    l3 = ds2 / den
    kappa_l = 2.0 * scale * (1.0 / np.maximum(np.abs(ds2), 1e-300) + 1.0 / np.maximum(np.abs(ds3), 1e-300)
                             + 1.0 / np.maximum(np.abs(ds23), 1e-300))
    one = np.zeros(shape + (8,))
    one[..., 0] = 1.0
    c0 = l2[..., None] * D2
    c1 = l3[..., None] * D3 - one - c0
    # Step 3: norm polynomial (primal parts only; its dual part vanishes by construction).
    a, bq = c1[..., :4], c0[..., :4]
    n3 = 2.0 * a[..., 0]
    n2 = 2.0 * bq[..., 0] + np.sum(a * a, -1)
    n1 = 2.0 * np.sum(a * bq, -1)
    n0 = np.sum(bq * bq, -1)
    u1, v1, u2, v2 = _factor_positive_quartic(n3, n2, n1, n0)
    re1, im1 = _poly_roots_pair(u1, v1)
    re2, im2 = _poly_roots_pair(u2, v2)
    root_scale = 1.0 + np.maximum(np.hypot(re1, im1), np.hypot(re2, im2))
    # Separation of the two root pairs: distance between r1 and the nearer of r2, conj(r2).
    sep = np.hypot(re1 - re2, im1 - im2)
    kappa_split = _split_condition((n3, n2, n1, n0), re1, im1, re2, im2)
    double = (sep < 1e-7 * root_scale) & (status == 0)
    status[double] = Status.DOUBLE_ROOT
    no_real = (np.minimum(im1, im2) <= 0) & (status == 0)
    status[no_real] = Status.VERIFY_FAILED

    axes = np.zeros(shape + (2, 2, 6))
    angles = np.zeros(shape + (2, 3, 2))
    kappa_div = np.zeros(shape)
    for j, (u, v) in enumerate(((u1, v1), (u2, v2))):
        r1 = c1.copy()
        r1[..., 0] -= u
        r0 = c0.copy()
        r0[..., 0] -= v
        pn = _norm(r1[..., :4])
        # h2 = -r1^-1 r0: relative errors in r1, r0 (rounding, and the factor's error, which
        # enters as kappa_split below) are amplified by |r1| / |primal(r1)|.
        kappa_div = np.maximum(kappa_div, (1.0 + _norm(r1)) / np.maximum(pn, 1e-300))
        r1s = np.where((pn > 0)[..., None], r1, one)
        h2 = -dq.mul(dq.inverse(r1s), r0)
        h1 = -c1 - h2
        a1, b1, S1 = _rotation_factor(h1)
        a2, b2, S2 = _rotation_factor(h2)
        axes[..., j, 0, :] = S1
        axes[..., j, 1, :] = S2
        for k, t in ((1, 0.0), (2, 1.0)):
            angles[..., j, k, 0] = _angle_at(a1, b1, t)
            angles[..., j, k, 1] = _angle_at(a2, b2, t)

    estimate = EPS * (kappa_l + kappa_split * kappa_div + kappa_div)
    # Verification by forward kinematics.
    res = _residual(axes, angles, D2, D3)
    # Newton refinement where the closed form may have lost digits: a residual above the
    # rounding level, or an a-priori estimate that would flag the problem (a refined problem
    # is flagged only on its Jacobian-based estimate). It also yields the condition number
    # of the 12 x 12 synthesis equations, which turns into the reported error estimate.
    solvable = status == 0
    refine = solvable & ((np.max(res, axis=-1) > 1e-11 * scale) | (_APRIORI_SAFETY * estimate > ill_conditioned))
    if np.any(refine):
        idx = np.nonzero(refine)
        ax_r, an_r, est_r = _newton_refine(axes[idx], angles[idx], D2[idx], D3[idx], scale[idx])
        axes[idx], angles[idx] = ax_r, an_r
        estimate[idx] = est_r
        res[idx] = _residual(ax_r, an_r, D2[idx], D3[idx])
    estimate = np.where(refine, estimate, _APRIORI_SAFETY * np.maximum(estimate, np.max(res, axis=-1) / scale))
    bound = 1e-10 * scale[..., None]
    bad = ~np.all(np.isfinite(res) & (res <= bound), axis=-1) & (status == 0)
    ill = (estimate > ill_conditioned) & (status == 0)
    status[ill] = Status.ILL_CONDITIONED
    status[bad & (status == 0)] = Status.VERIFY_FAILED
    # Degenerate problems get no solution, and no spurious numbers.
    degenerate = np.isin(status, [Status.COINCIDENT, Status.PURE_TRANSLATION, Status.PLANAR,
                                  Status.SPHERICAL, Status.JOINT_STILL])
    axes[degenerate] = np.nan
    angles[degenerate] = np.nan
    res = np.where(degenerate[..., None], np.nan, res)
    complex_count = np.where(degenerate | (status == Status.DOUBLE_ROOT), 0, 6).astype(np.int32)
    estimate = np.where(degenerate, np.inf, estimate)
    return RRSolution(axes, angles, res, status, estimate, complex_count)


def _residual(axes, angles, D2, D3):
    fk = rr_forward(axes[..., None, :, :], angles[..., 1:, :])  # (..., sol, 2 positions, 8)
    return np.maximum(_signless_residual(fk[..., 0, :], D2[..., None, :]),
                      _signless_residual(fk[..., 1, :], D3[..., None, :]))


def _perpendicular_frame(s):
    """Two unit vectors completing unit ``s`` (..., 3) to an orthonormal frame."""
    pick = np.where((np.abs(s[..., 0]) < 0.9)[..., None], np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    e1 = np.cross(s, pick)
    e1 /= _norm(e1, keepdims=True)
    return e1, np.cross(s, e1)


def _pose_residual_vector(D, G, scale):
    """6-vector ``(rotation, translation / scale)`` of ``D^-1 G``, sign-invariant, first order."""
    rel = dq.mul(dq.conj(D), G)
    rel = np.where(rel[..., :1] < 0, -rel, rel)
    t, _ = dq.to_position_quaternion(rel)
    return np.concatenate([2.0 * rel[..., 1:4], t / scale[..., None]], -1)


_PROBES = np.random.default_rng(12345).normal(size=(12, 2))


def _newton_refine(axes, angles, D2, D3, scale, iterations: int = 1):
    """Newton on the 12 synthesis equations (2 positions x 6) in 12 unknowns.

    ``axes (K, 2, 2, 6)``, ``angles (K, 2, 3, 2)``, ``D2, D3 (K, 8)``, ``scale (K,)``. Each line
    is moved by 4 parameters (tilt of the direction about two perpendiculars, shift of its
    closest point along them, in units of ``scale``), plus the 4 angles. Returns refined axes,
    angles, and the error estimate ``|last step| + eps * cond(J)``.
    """
    K = axes.shape[0]
    sc = np.broadcast_to(scale[:, None], (K, 2))
    D2b = np.broadcast_to(D2[:, None, :], (K, 2, 8))
    D3b = np.broadcast_to(D3[:, None, :], (K, 2, 8))
    est = np.zeros((K, 2))
    for _it in range(iterations):
        s = axes[..., :3]
        c = lines.point_on_line(axes)
        e1, e2 = _perpendicular_frame(s)

        # The current iteration's frame and angles, bound now (``angles`` is rebound below).
        def apply(x, *, s=s, c=c, e1=e1, e2=e2, angles=angles):
            xs = x[..., :8].reshape(x.shape[:-1] + (2, 4))
            d = s + xs[..., 0:1] * e1 + xs[..., 1:2] * e2
            p = c + (xs[..., 2:3] * e1 + xs[..., 3:4] * e2) * sc[..., None, None]
            L = lines.from_point_direction(p, d)
            th = angles[..., 1:, :] + x[..., 8:].reshape(x.shape[:-1] + (2, 2))
            return L, th

        def F(x):
            L, th = apply(x)
            fk = rr_forward(L[..., None, :, :], th)
            f2 = _pose_residual_vector(D2b, fk[..., 0, :], sc)
            f3 = _pose_residual_vector(D3b, fk[..., 1, :], sc)
            return np.concatenate([f2, f3], -1)

        x0 = np.zeros((K, 2, 12))
        f0 = F(x0)
        h = 1e-7
        J = np.empty((K, 2, 12, 12))
        for i in range(12):
            xi = x0.copy()
            xi[..., i] = h
            J[..., i] = (F(xi) - f0) / h
        # One LU for the Newton step and two probe vectors that estimate |J^-1| (cheaper than
        # an SVD; the probe estimate is scaled by sqrt(12) to make it an upper bound in practice).
        rhs = np.concatenate([f0[..., None], np.broadcast_to(_PROBES, f0.shape[:-1] + _PROBES.shape)], -1)
        try:
            sol = np.linalg.solve(J, rhs)
        except np.linalg.LinAlgError:  # an exactly singular Jacobian somewhere in the batch
            sol = np.einsum("...ij,...jk->...ik", np.linalg.pinv(J, rcond=1e-14), rhs)
        step = -sol[..., 0]
        inv_norm = (np.sqrt(12.0) * np.max(np.linalg.norm(sol[..., 1:], axis=-2), axis=-1)
                    / np.linalg.norm(_PROBES, axis=0).min())
        f1 = F(step)
        L, th = apply(step)
        axes = L
        angles = angles.copy()
        angles[..., 1:, :] = wrap_angle(th)
    # First-order forward error bound: |x - x*| <= |F(x)| / sigma_min(J), plus rounding
    # amplified by the condition number.
    jnorm = np.linalg.norm(J, axis=(-2, -1))
    est = inv_norm * _norm(f1) + EPS * inv_norm * jnorm
    return axes, angles, np.max(est, axis=-1)


def solve_rr_poses(P1: npt.ArrayLike, P2: npt.ArrayLike, P3: npt.ArrayLike,
                   **kwargs: Any) -> RRSolution:
    """Same as :func:`solve_rr` from three absolute poses ``(..., 8)``: ``D_k = P_k P_1^-1``."""
    P1c = dq.conj(np.asarray(P1, float))
    return solve_rr(dq.mul(P2, P1c), dq.mul(P3, P1c), **kwargs)


def _pair_scale(axes, D) -> np.ndarray:
    """Length scale of an IK problem: the largest of the lines' distances from the origin and of
    the displacement's translation (1 where all are zero: lengths then play no part)."""
    t, _ = dq.to_position_quaternion(D)
    L = np.maximum(np.maximum(_norm(lines.point_on_line(axes[..., 0, :])), _norm(lines.point_on_line(axes[..., 1, :]))),
                   _norm(t))
    return np.where(L > 0, L, 1.0)


def _ik_rank_one(axes, D):
    """Angles from the rotation alone: the rank-one fit of Eq. (8) (exact for non-parallel axes)."""
    shape = D.shape[:-1]
    s1 = np.concatenate([np.zeros(shape + (1,)), axes[..., 0, :3]], -1)
    s2 = np.concatenate([np.zeros(shape + (1,)), axes[..., 1, :3]], -1)
    one = np.zeros(shape + (4,))
    one[..., 0] = 1.0
    basis = np.stack([one, s1, s2, dq.qmul(s1, s2)], axis=-1)  # (..., 4, 4) columns
    # pinv rather than solve: parallel axes make the basis singular, and one such problem must
    # not abort the batch (the fit is then the least-squares one; the planar start covers it).
    coords = np.einsum("...ij,...j->...i", np.linalg.pinv(basis), D[..., :4])
    X = np.stack([np.stack([coords[..., 0], coords[..., 2]], -1), np.stack([coords[..., 1], coords[..., 3]], -1)], -2)
    U, _sv, Vt = np.linalg.svd(X)
    ua, vb = U[..., :, 0], Vt[..., 0, :]
    return np.stack([2.0 * np.arctan2(ua[..., 1], ua[..., 0]), 2.0 * np.arctan2(vb[..., 1], vb[..., 0])], -1)


def _ik_planar(axes, D):
    """Closed form of the planar 2R problem (parallel axes), applied with the mean direction.

    Both joints rotate about ``s``; the rotation fixes the sum ``phi = a + sigma b`` (``sigma`` the
    relative sense of the axes). With ``c_i`` the feet of the lines in the plane through the origin
    normal to ``s``, ``R_phi`` and ``R_a`` rotations about ``s`` through the origin, the
    translation is ``t = (I - R_phi) c2 + (R_a - I)(c2 - c1)``: ``R_a`` turns ``d = c2 - c1`` into
    ``d + w`` with ``w = t - (I - R_phi) c2`` (in-plane parts), which gives ``a``, then ``b``.
    """
    s1, s2 = axes[..., 0, :3], axes[..., 1, :3]
    sigma = np.where(np.einsum("...i,...i->...", s1, s2) < 0, -1.0, 1.0)
    s = s1 + sigma[..., None] * s2
    s = s / _norm(s, keepdims=True)
    p = D[..., :4]
    phi = 2.0 * np.arctan2(np.einsum("...i,...i->...", p[..., 1:], s), p[..., 0])

    def perp(v):
        return v - np.einsum("...i,...i->...", v, s)[..., None] * s

    c1 = perp(lines.point_on_line(axes[..., 0, :]))
    c2 = perp(lines.point_on_line(axes[..., 1, :]))
    t = perp(dq.to_position_quaternion(D)[0])
    rc2 = c2 * np.cos(phi)[..., None] + np.cross(s, c2) * np.sin(phi)[..., None]
    d = c2 - c1
    e = d + t - (c2 - rc2)
    a = np.arctan2(np.einsum("...i,...i->...", s, np.cross(d, e)), np.einsum("...i,...i->...", d, e))
    return np.stack([a, sigma * (phi - a)], -1)


def _ik_error(axes, D, th, L):
    """:func:`_pose_residual_vector` of the chain's pose at angles ``th`` against ``D``."""
    return _pose_residual_vector(D, rr_forward(axes, th), L)


#: Levenberg-Marquardt: a step of at most this relative size ends the iteration (a few ulps: the
#: central-difference Jacobian is good to ~1e-10, so the last steps shrink geometrically).
_LM_STEP_TOL = 8.0 * EPS
#: Central-difference step (truncation h^2 ~ 1e-12, rounding eps / h ~ 1e-10 relative).
_LM_H = 1e-6


def rr_inverse_kinematics(axes: npt.ArrayLike, D: npt.ArrayLike, *,
                          length_scale: float | None = None,
                          max_iterations: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles of an RR chain with given axes reaching displacement ``D`` (Eq. 8).

    ``axes``: ``(..., 2, 6)``; ``D``: ``(..., 8)``; ``length_scale``: the length dividing
    translation errors in the fit (scalar or per problem; default: the pair's own scale, the
    largest of the lines' distances from the origin and ``D``'s translation). Returns ``(angles
    (..., 2) in (-pi, pi], position error, orientation error)``, the errors of the best fit.

    Starts (the better of the two per problem): the rank-one fit of the rotation in the basis
    ``{1, s1, s2, s1 s2}`` (Eq. 8), which is the exact answer for non-parallel axes, intersecting
    ones (the spherical 2R problem: a full orientation has one solution modulo 2 pi) included;
    and the planar 2R closed form (:func:`_ik_planar`), exact for parallel axes, where the
    rotation alone fixes only the sum of the angles. Then damped Levenberg-Marquardt on
    ``|rotation vector|^2 + |translation / length_scale|^2`` until the step is a few ulps
    (relative) or the cost stops decreasing: exact motions end at rounding level, unreachable
    ones at their least-squares optimum. Never raises on degenerate axes (a coincident pair
    gets the damped least-squares answer with the sum of the angles right).
    """
    axes = np.asarray(axes, float)
    D = np.asarray(D, float)
    shape = np.broadcast_shapes(axes.shape[:-2], D.shape[:-1])
    axes = np.broadcast_to(axes, shape + (2, 6)).reshape(-1, 2, 6)
    D = np.broadcast_to(D, shape + (8,)).reshape(-1, 8)
    L = _pair_scale(axes, D) if length_scale is None else np.broadcast_to(
        np.asarray(length_scale, float), shape).reshape(-1)
    with np.errstate(all="ignore"):  # degenerate pairs are handled by the damping, not warned about
        ang = _ik_solve(axes, D, L, max_iterations)
    ang = wrap_angle(ang)
    pos_err, rot_err = dq.pose_error(rr_forward(axes, ang), D)
    return ang.reshape(shape + (2,)), pos_err.reshape(shape), rot_err.reshape(shape)


def _ik_solve(axes, D, L, max_iterations):
    starts = [_ik_rank_one(axes, D), _ik_planar(axes, D)]
    errs = [_ik_error(axes, D, th, L) for th in starts]
    costs = np.stack([np.einsum("...i,...i->...", e, e) for e in errs], -1)
    costs = np.where(np.isfinite(costs), costs, np.inf)
    pick = np.argmin(costs, axis=-1)
    th = np.where((pick == 0)[:, None], starts[0], starts[1])
    th = np.where(np.isfinite(th), th, 0.0)
    th = wrap_angle(th)
    e = _ik_error(axes, D, th, L)
    cost = np.einsum("...i,...i->...", e, e)
    lam = np.full(th.shape[0], 1e-3)
    active = np.isfinite(cost)
    eye = np.eye(2)
    for _ in range(max_iterations):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        ax, Di, Li, thi, ei = axes[idx], D[idx], L[idx], th[idx], e[idx]
        J = np.stack([(_ik_error(ax, Di, thi + _LM_H * eye[i], Li) - _ik_error(ax, Di, thi - _LM_H * eye[i], Li))
                      / (2 * _LM_H) for i in range(2)], -1)  # (k, 6, 2)
        A = np.einsum("kai,kaj->kij", J, J)
        g = np.einsum("kai,ka->ki", J, ei)
        # Marquardt's scaling by diag(A); a 2 x 2 solve by hand, guarded: a coincident pair makes
        # A singular and the damping then keeps it invertible.
        d0 = A[:, 0, 0] * (1 + lam[idx])
        d1 = A[:, 1, 1] * (1 + lam[idx])
        off = A[:, 0, 1]
        det = d0 * d1 - off * off
        ok = det > 0
        det = np.where(ok, det, 1.0)
        step = -np.stack([(d1 * g[:, 0] - off * g[:, 1]) / det, (d0 * g[:, 1] - off * g[:, 0]) / det], -1)
        step = np.where(ok[:, None], step, 0.0)
        th_new = thi + step
        e_new = _ik_error(ax, Di, th_new, Li)
        c_new = np.einsum("...i,...i->...", e_new, e_new)
        accept = c_new <= cost[idx]
        th[idx] = np.where(accept[:, None], th_new, thi)
        e[idx] = np.where(accept[:, None], e_new, ei)
        small = np.max(np.abs(step), axis=-1) <= _LM_STEP_TOL * (1.0 + np.max(np.abs(thi), axis=-1))
        done = small | ~ok | (c_new == 0) | (lam[idx] > 1e16)
        cost[idx] = np.where(accept, c_new, cost[idx])
        lam[idx] = np.where(accept, lam[idx] / 3.0, lam[idx] * 4.0)
        active[idx[done]] = False
    return th
