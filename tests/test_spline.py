"""The clamped cubic spline of the smooth motion (synth.spline) against scipy's CubicSpline."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from synth.spline import clamped_spline, clamped_spline_range


@pytest.mark.parametrize("M", [2, 3, 4, 7])
def test_motion_spline_is_scipys_clamped_cubic_spline(M):
    """Oracle: scipy's CubicSpline (an independent implementation) with the same end condition."""
    y = np.random.default_rng(M).normal(size=(M, 5))
    x = np.linspace(0.0, M - 1.0, 97)
    want = CubicSpline(np.arange(M), y, axis=0, bc_type="clamped")(x)
    np.testing.assert_allclose(clamped_spline(y, x), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("M", [1, 2, 3, 4, 7])
def test_spline_range_is_the_extremes_scipy_finds(M):
    """Oracle: scipy's spline at the roots of its derivative, and the knots; the range also
    holds every densely sampled value of the spline."""
    rng = np.random.default_rng(10 + M)
    for scale in (1e-6, 1.0, 3.0):
        y = rng.normal(size=(M, 8)) * scale
        y[:, 0] = 0.25  # a joint that does not move: no stationary point to find
        lo, hi = clamped_spline_range(y)
        want_lo, want_hi = y.min(axis=0), y.max(axis=0)
        if M >= 2:
            for k in range(y.shape[1]):
                sp = CubicSpline(np.arange(M, dtype=float), y[:, k], bc_type="clamped")
                x = sp.derivative().roots(extrapolate=False)
                if len(x):
                    v = sp(x)
                    want_lo[k], want_hi[k] = min(want_lo[k], v.min()), max(want_hi[k], v.max())
            dense = clamped_spline(y, np.linspace(0.0, M - 1.0, 2001))
            assert (dense >= lo - 1e-12 * scale).all() and (dense <= hi + 1e-12 * scale).all()
        np.testing.assert_allclose(lo, want_lo, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(hi, want_hi, rtol=0, atol=1e-12 * scale)
        if M >= 3:
            assert (hi - lo > np.ptp(y, axis=0) + 1e-9 * scale)[1:].any()  # stationary points beyond the knots
