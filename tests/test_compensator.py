"""Dead-zone inverse (paper 2.6) against the clinical profile's dead zone: the constant
gains, and the inverse of the couch's velocity curve the profiles ship."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from control_core.compensator import DeadZoneInverse
from control_core.profile import Profile, ProfileError, parse_profile, with_changes

PROFILES = Path(__file__).resolve().parents[1] / "profiles"
CLINICAL_TOML = PROFILES / "elekta-precise-clinical.toml"


def _profile(name: str = "elekta-precise-clinical") -> Profile:
    path = PROFILES / f"{name}.toml"
    return parse_profile(tomllib.loads(path.read_text()), str(path))


def _constant_gains(profile: Profile) -> Profile:
    """The profile with the velocity curve removed: the paper's constant f_pos, f_neg."""
    comp = with_changes(profile.compensator, "test", velocity_curve_v=(), velocity_curve_mm_s=())
    return with_changes(profile, "test", compensator=comp.model_dump())


CLINICAL = _profile()
K = CLINICAL.model.gain_mm_s_per_v
C = CLINICAL.compensator
COMP = DeadZoneInverse(_constant_gains(CLINICAL).compensator, K)
CURVE = DeadZoneInverse(C, K)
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
    profile = _constant_gains(_profile(name))
    comp = DeadZoneInverse(profile.compensator, profile.model.gain_mm_s_per_v)
    i = profile.interface
    assert comp.apply(i.rel_max) == pytest.approx(i.rel_max, abs=1e-9)
    assert comp.apply(i.rel_min) == pytest.approx(i.rel_min, abs=1e-9)


@pytest.mark.parametrize("comp", [COMP, CURVE], ids=["constant", "curve"])
def test_nan_requests_no_motion(comp):
    assert comp.apply(math.nan) == 0.0


def _couch_speed(profile: Profile, request_v: float) -> float:
    """The simulated nonlinear couch's steady velocity (mm/s) for an interface request (V),
    computed with numpy's interpolation (independent of the compensator's own curve)."""
    lo, hi = profile.plant.dead_zone_v
    x = request_v - hi if request_v > hi else request_v - lo if request_v < lo else 0.0
    p = profile.plant
    return float(p.gain * np.sign(x) * np.interp(abs(x), p.lut_v, p.lut_mm_s))


@pytest.mark.parametrize("name", ["elekta-precise-clinical", "elekta-precise-research"])
def test_curve_makes_the_couch_move_at_the_models_speed(name):
    """Compensator + simulated couch give K * u mm/s at every command, forwards to the top
    and backwards as far as the interface reaches (the curve is the couch's, to 3 decimals)."""
    profile = _profile(name)
    k = profile.model.gain_mm_s_per_v
    comp = DeadZoneInverse(profile.compensator, k)
    i = profile.interface
    for u in np.linspace(profile.compensator.small_offset_v + 1e-6, i.rel_max, 400):
        assert _couch_speed(profile, comp.apply(u)) == pytest.approx(k * u, abs=2e-3)
        backward = comp.apply(-u)
        if backward >= i.rel_min:
            assert _couch_speed(profile, backward) == pytest.approx(-k * u, abs=2e-3)


def test_constant_gains_miss_the_models_speed_at_low_speed():
    """What the curve is for: with the constant gains the simulated couch moves at 0.67 of
    the model's speed at 0.05 V (1 mm/s) and 1.0 only at the top."""
    ratio_low = _couch_speed(CLINICAL, COMP.apply(0.05)) / (K * 0.05)
    ratio_top = _couch_speed(CLINICAL, COMP.apply(U_MAX)) / (K * U_MAX)
    assert ratio_low < 0.7 and ratio_top == pytest.approx(1.0, abs=1e-3)


def test_curve_backward_top_is_beyond_the_interface():
    """The interface's backward end gives less than the model's top speed (a larger dead
    zone): the request exceeds it and the chain clips it, as with the constant gains."""
    assert CURVE.apply(-U_MAX) < CLINICAL.interface.rel_min
    assert CURVE.apply(U_MAX) == pytest.approx(U_MAX, abs=1e-3)


@pytest.mark.parametrize("comp", [COMP, CURVE], ids=["constant", "curve"])
@given(u=st.floats(-U_MAX, U_MAX))
def test_command_of_inverts_apply(comp, u):
    expected = 0.0 if abs(u) <= C.small_offset_v else u
    assert comp.command_of(comp.apply(u)) == pytest.approx(expected, abs=1e-9)


@given(st.floats(-U_MAX, U_MAX), st.floats(-U_MAX, U_MAX))
def test_curve_monotone(u1, u2):
    lo, hi = sorted((u1, u2))
    assert CURVE.apply(lo) <= CURVE.apply(hi)


@pytest.mark.parametrize(
    ("curve_v", "curve_mm_s", "message"),
    [
        ((0.0, 0.3, 0.2), (0.0, 10.0, 41.0), "velocity_curve_v must be strictly increasing"),
        ((0.0, 0.3, 0.6), (0.0, 20.0, 20.0), "velocity_curve_mm_s must be strictly increasing"),
        ((0.0, 0.6), (0.0, 20.0, 41.0), "need the same length"),
        ((0.1, 0.6), (0.0, 41.0), "must start at (0 V, 0 mm/s)"),
        ((0.0, 0.6), (0.0, 39.0), "velocity_curve_mm_s ends at 39.0 mm/s, below the model's top"),
        ((0.0, 0.7), (0.0, 40.0), "velocity_curve_v at the model's top speed (2.0767 V) exceeds"),
    ],
)
def test_bad_curve_is_rejected_naming_the_field(curve_v, curve_mm_s, message):
    data = tomllib.loads(CLINICAL_TOML.read_text())
    data["compensator"]["velocity_curve_v"] = list(curve_v)
    data["compensator"]["velocity_curve_mm_s"] = list(curve_mm_s)
    with pytest.raises(ProfileError, match="compensator") as err:
        parse_profile(data, "test.toml")
    assert message in str(err.value)
