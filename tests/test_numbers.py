"""The numerical contract (hands_kernel.numbers) against definitions made outside the code."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hands_kernel.errors import InputError
from hands_kernel.numbers import ACCEPT_RELATIVE, UNITS, unit_factor, wrap_angle

#: Results that depend on rounding: run again with limited CPU dispatch (dev.sh test).
pytestmark = pytest.mark.numerics


def test_units_are_the_si_prefixes():
    # centi = 10^-2, milli = 10^-3 (SI brochure, Table 7); exact decimal literals, not the table.
    assert unit_factor("m") == 1.0
    assert unit_factor("cm") == 0.01
    assert unit_factor("mm") == 0.001
    assert set(UNITS) == {"m", "cm", "mm"}


@pytest.mark.parametrize("bad", ["km", "M", "", None, 1.0, "m "])
def test_unknown_unit_is_one_line_naming_where(bad):
    with pytest.raises(InputError, match=r"^task\.json: field 'unit': unknown unit"):
        unit_factor(bad, "task.json: field 'unit'")


def test_acceptance_is_one_nanometre_per_metre_of_spread():
    assert ACCEPT_RELATIVE == 1e-9


def test_wrap_angle_edges():
    # (-pi, pi]: pi stays, -pi becomes pi, whole turns vanish, in-range values are untouched.
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(2 * math.pi) == 0.0
    assert abs(wrap_angle(3 * math.pi) - math.pi) <= 4e-16 * 3 * math.pi or wrap_angle(3 * math.pi) == math.pi
    x = np.nextafter(-math.pi, 0.0)
    assert wrap_angle(x) == x
    assert np.isnan(wrap_angle(np.nan)) and np.isinf(wrap_angle(np.inf))


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_angle_is_the_same_angle_in_the_interval(a):
    w = float(wrap_angle(a))
    assert -math.pi < w <= math.pi
    # The same direction: the difference is whole turns, to the rounding of |a| (independent
    # check by complex exponentials, not by the function's own arithmetic).
    assert abs(np.exp(1j * w) - np.exp(1j * a)) <= 8 * np.finfo(float).eps * max(1.0, abs(a))
    if -math.pi < a <= math.pi:
        assert w == a
    assert float(wrap_angle(w)) == w  # idempotent


def test_wrap_angle_keeps_shapes():
    a = np.linspace(-20, 20, 24).reshape(2, 3, 4)
    w = wrap_angle(a)
    assert w.shape == a.shape and np.all((w > -np.pi) & (w <= np.pi))
    assert wrap_angle(np.zeros((0, 3))).shape == (0, 3)
