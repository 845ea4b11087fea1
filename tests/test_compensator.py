"""Dead-zone inverse (paper 2.6) against the clinical profile's dead zone."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from control_core.compensator import DeadZoneInverse
from control_core.profile import Profile, parse_profile


def _profile(name: str = "elekta-precise-clinical") -> Profile:
    path = Path(__file__).resolve().parents[1] / "profiles" / f"{name}.toml"
    return parse_profile(tomllib.loads(path.read_text()), str(path))


CLINICAL = _profile()
C = CLINICAL.compensator
COMP = DeadZoneInverse(C)
HI, LO = C.pos_offset_v, -C.neg_offset_v
U_MAX = CLINICAL.interface.rel_max


def _dead_zone(x: float) -> float:
    """The interface's dead zone: x - hi above hi, x - lo below lo, else 0 (V)."""
    if x > HI:
        return x - HI
    if x < LO:
        return x - LO
    return 0.0


_positive = st.floats(min_value=C.small_offset_v, max_value=U_MAX, exclude_min=True)
_negative = st.floats(min_value=-U_MAX, max_value=-C.small_offset_v, exclude_max=True)


def test_three_branches():
    assert COMP.apply(1.0) == pytest.approx(C.f_pos * 1.0 + C.pos_offset_v)
    assert COMP.apply(-1.0) == pytest.approx(C.f_neg * -1.0 - C.neg_offset_v)
    assert COMP.apply(0.0) == 0.0
    assert COMP.apply(0.5 * C.small_offset_v) == 0.0
    assert COMP.apply(-0.5 * C.small_offset_v) == 0.0


def test_edges_exactly_at_small_offset_give_zero():
    small = C.small_offset_v
    assert COMP.apply(small) == 0.0
    assert COMP.apply(-small) == 0.0
    above, below = math.nextafter(small, math.inf), math.nextafter(-small, -math.inf)
    assert COMP.apply(above) == pytest.approx(C.f_pos * small + C.pos_offset_v, abs=1e-15)
    assert COMP.apply(below) == pytest.approx(-C.f_neg * small - C.neg_offset_v, abs=1e-15)


@given(_positive, _positive)
def test_gain_is_constant_on_the_positive_branch(u1, u2):
    assert COMP.apply(u2) - COMP.apply(u1) == pytest.approx(C.f_pos * (u2 - u1), abs=1e-12)


@given(_negative, _negative)
def test_gain_is_constant_on_the_negative_branch(u1, u2):
    assert COMP.apply(u2) - COMP.apply(u1) == pytest.approx(C.f_neg * (u2 - u1), abs=1e-12)


@given(_positive)
def test_dead_zone_after_compensator_is_linear_above(u):
    assert _dead_zone(COMP.apply(u)) == pytest.approx(C.f_pos * u, abs=1e-12)


@given(_negative)
def test_dead_zone_after_compensator_is_linear_below(u):
    assert _dead_zone(COMP.apply(u)) == pytest.approx(C.f_neg * u, abs=1e-12)


@given(st.floats(min_value=-C.small_offset_v, max_value=C.small_offset_v))
def test_inside_small_offset_nothing_moves(u):
    assert _dead_zone(COMP.apply(u)) == 0.0


@given(st.floats(-U_MAX, U_MAX), st.floats(-U_MAX, U_MAX))
def test_monotone(u1, u2):
    lo, hi = sorted((u1, u2))
    assert COMP.apply(lo) <= COMP.apply(hi)


@pytest.mark.parametrize("name", ["elekta-precise-clinical", "elekta-precise-research"])
def test_controller_range_maps_onto_interface_range(name):
    profile = _profile(name)
    comp = DeadZoneInverse(profile.compensator)
    i = profile.interface
    assert comp.apply(i.rel_max) == pytest.approx(i.rel_max, abs=1e-9)
    assert comp.apply(i.rel_min) == pytest.approx(i.rel_min, abs=1e-9)


def test_nan_requests_no_motion():
    assert COMP.apply(math.nan) == 0.0
