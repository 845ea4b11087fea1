"""PiecewiseLinear against numpy's interp, its ends and its inverse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.piecewise import PiecewiseLinear

XS = (0.0, 0.05, 0.1, 0.2, 0.6233)
YS = (0.0, 2.198, 4.877, 10.821, 40.002)
CURVE = PiecewiseLinear(XS, YS)


@settings(max_examples=200)
@given(st.floats(-1.0, 2.0))
def test_matches_numpy_interp_and_holds_the_ends(x):
    assert CURVE(x) == pytest.approx(np.interp(x, XS, YS), abs=1e-12)


def test_at_the_points_it_gives_their_values():
    assert [CURVE(x) for x in XS] == pytest.approx(list(YS), abs=1e-12)


@given(st.floats(0.0, 40.002))
def test_inverse_undoes_the_curve(y):
    assert CURVE(CURVE.inverse()(y)) == pytest.approx(y, abs=1e-9)


@pytest.mark.parametrize(
    ("xs", "ys", "message"),
    [
        ((0.0,), (0.0,), "length >= 2"),
        ((0.0, 1.0), (0.0, 1.0, 2.0), "got 2 and 3"),
        ((0.0, 1.0, 1.0), (0.0, 1.0, 2.0), "strictly increasing"),
    ],
)
def test_bad_points_are_rejected(xs, ys, message):
    with pytest.raises(ValueError, match=message):
        PiecewiseLinear(xs, ys)


def test_a_curve_that_falls_has_no_inverse():
    with pytest.raises(ValueError, match="strictly increasing"):
        PiecewiseLinear((0.0, 1.0, 2.0), (0.0, 2.0, 1.0)).inverse()
