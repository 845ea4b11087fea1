"""PID, PID + feed-forward, Smith + PID and hold-still baselines (paper 2.6)."""

from __future__ import annotations

import math
import tomllib
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.baselines import (
    BASELINES,
    HoldStillController,
    PidController,
    PidCore,
    PidFeedForwardController,
    SmithPidController,
    make_baseline,
)
from control_core.controller import ControlInput, Controller
from control_core.linear_model import DiscreteAxisModel, discretize, from_profile
from control_core.profile import Pid, Profile, parse_profile

TS = 0.02
HORIZON = 10


def _profile(name: str = "elekta-precise-clinical") -> Profile:
    path = Path(__file__).resolve().parents[1] / "profiles" / f"{name}.toml"
    return parse_profile(tomllib.loads(path.read_text()), str(path))


PROFILE = _profile()
MODEL = from_profile(PROFILE.model, TS)


def _inp(position=0.0, reference=0.0, reference_mm=None, d=0) -> ControlInput:
    ref = np.full(HORIZON, reference) if reference_mm is None else np.asarray(reference_mm)
    return ControlInput(
        position_mm=position,
        velocity_mm_s=0.0,
        measured_mm=position,
        pending_v=np.zeros(d),
        u_prev_v=0.0,
        reference_mm=ref,
        reference_measured_mm=reference,
    )


def _core_outputs(pid: Pid, errors, u_min=-2.0, u_max=2.0) -> list[float]:
    core = PidCore(pid, TS, u_min, u_max)
    return [core.step(e) for e in errors]


# --- the PID core against hand-computed sequences ---


def test_proportional_part_and_clipping():
    pid = Pid(kp=0.5, ki=0.0, kd=0.0, derivative_filter_s=0.05)
    assert _core_outputs(pid, [1.0, -2.0, 8.0, -8.0]) == pytest.approx([0.5, -1.0, 2.0, -2.0])


def test_integral_part():
    pid = Pid(kp=0.0, ki=1.0, kd=0.0, derivative_filter_s=0.05)
    # I = 0.02, 0.04, 0.06, then 0.06 - 0.04 = 0.02
    assert _core_outputs(pid, [1.0, 1.0, 1.0, -2.0]) == pytest.approx([0.02, 0.04, 0.06, 0.02])


def test_derivative_part_on_filtered_error():
    pid = Pid(kp=0.0, ki=0.0, kd=0.1, derivative_filter_s=0.05)
    a = 1.0 - math.exp(-TS / 0.05)
    # e_f: 0, a, a + a(1 - a); no kick on the first tick (filter starts at e(0)).
    expected = [0.0, 0.1 * a / TS, 0.1 * a * (1 - a) / TS]
    assert _core_outputs(pid, [0.0, 1.0, 1.0]) == pytest.approx(expected, rel=1e-12)
    assert _core_outputs(pid, [5.0, 5.0]) == [0.0, 0.0]


def test_all_three_parts_add():
    pid = Pid(kp=0.2, ki=0.5, kd=0.05, derivative_filter_s=0.05)
    a = 1.0 - math.exp(-TS / 0.05)
    e = [1.0, 2.0]
    expected = [0.2 * 1 + 0.5 * 0.02, 0.2 * 2 + 0.5 * 0.06 + 0.05 * a * 1.0 / TS]
    assert _core_outputs(pid, e) == pytest.approx(expected, rel=1e-12)


def test_conditional_integration_holds_the_integral_in_saturation():
    pid = Pid(kp=0.0, ki=100.0, kd=0.0, derivative_filter_s=0.05)
    core = PidCore(pid, TS, -2.0, 2.0)
    assert core.step(1.0) == pytest.approx(2.0)  # I = 0.02: exactly at the bound, integrates
    for _ in range(50):
        assert core.step(1.0) == 2.0  # 100 * 0.04 would exceed it: held
    assert core.integral_mm_s == pytest.approx(0.02)
    assert core.step(-1.0) == pytest.approx(0.0)  # unwinds at once: I = 0
    for _ in range(50):
        assert core.step(-1.0) == -2.0
    assert core.integral_mm_s == pytest.approx(-0.02)


def test_integration_continues_when_error_leaves_saturation():
    pid = Pid(kp=10.0, ki=1.0, kd=0.0, derivative_filter_s=0.05)
    core = PidCore(pid, TS, -2.0, 2.0)
    core.step(1.0)  # 10 + 0.02 > 2, e > 0: held at 0
    assert core.integral_mm_s == 0.0
    core.step(-0.5)  # -5 - 0.01 < -2 but that is with e < 0 at the lower bound: held
    assert core.integral_mm_s == 0.0
    core.step(0.1)  # 1 + 0.002 inside: integrates
    assert core.integral_mm_s == pytest.approx(0.002)


def test_feed_forward_enters_before_the_clip():
    pid = Pid(kp=0.0, ki=100.0, kd=0.0, derivative_filter_s=0.05)
    core = PidCore(pid, TS, -2.0, 2.0)
    # 1.5 + 100 * 0.02 > 2 with e > 0: the integral is held, the output stays 1.5.
    assert core.step(1.0, u_ff=1.5) == 1.5
    assert core.integral_mm_s == 0.0
    assert core.step(1.0, u_ff=0.0) == pytest.approx(2.0)  # 0 + 100 * 0.02: integrates
    assert core.step(1.0, u_ff=-7.0) == -2.0  # -7 + 4 < -2 but e > 0 unwinds: integrates
    assert core.integral_mm_s == pytest.approx(0.04)


def test_bounds_are_validated():
    pid = PROFILE.pid
    with pytest.raises(ValueError):
        PidCore(pid, TS, 0.5, 2.0)
    with pytest.raises(ValueError):
        PidCore(pid, 0.0, -2.0, 2.0)
    with pytest.raises(ValueError):
        SmithPidController(pid, MODEL, -1, TS, -2.0, 2.0)
    with pytest.raises(ValueError):
        PidFeedForwardController(pid, MODEL, 0.01, -2.0, 2.0)


# --- the variants: what error each feeds the core ---


def test_pid_uses_the_measured_reference():
    pid = Pid(kp=0.1, ki=0.0, kd=0.0, derivative_filter_s=0.05)
    c = PidController(pid, TS, -2.0, 2.0)
    assert c.step(
        _inp(position=1.0, reference=4.0, reference_mm=np.full(HORIZON, 9.0))
    ).u_v == pytest.approx(0.3)


def test_pid_ff_uses_predicted_reference_and_its_slope():
    pid = Pid(kp=0.1, ki=0.0, kd=0.0, derivative_filter_s=0.05)
    c = PidFeedForwardController(pid, MODEL, TS, -2.0, 2.0)
    ref = 3.0 + 0.2 * np.arange(HORIZON)  # 10 mm/s
    out = c.step(_inp(position=1.0, reference=-50.0, reference_mm=ref))
    assert out.u_v == pytest.approx(0.1 * 2.0 + 10.0 / PROFILE.model.gain_mm_s_per_v)


def test_smith_with_zero_delay_is_plain_pid():
    rng = np.random.default_rng(0)
    pid = Pid(kp=0.3, ki=0.1, kd=0.02, derivative_filter_s=0.05)
    a, b = PidController(pid, TS, -2, 2), SmithPidController(pid, MODEL, 0, TS, -2, 2)
    for _ in range(100):
        inp = _inp(position=rng.normal(0, 3), reference=rng.normal(0, 3))
        assert a.step(inp).u_v == pytest.approx(b.step(inp).u_v, abs=1e-12)


def test_smith_feedback_is_position_plus_model_minus_delayed_model():
    pid = Pid(kp=0.1, ki=0.0, kd=0.0, derivative_filter_s=0.05)
    d = 2
    c = SmithPidController(pid, MODEL, d, TS, -2.0, 2.0)
    x = np.zeros(2)
    y_m = [0.0]
    for k in range(6):
        y_md = y_m[k - d] if k >= d else 0.0
        expected = 0.1 * (5.0 - (0.5 + y_m[k] - y_md))
        u = c.step(_inp(position=0.5, reference=5.0, d=d)).u_v
        assert u == pytest.approx(expected, abs=1e-12)
        x = MODEL.a @ x + MODEL.b * u
        y_m.append(float(x[0]))


# --- closed loop on the linear model with the drive delay ---


def _closed_loop(
    controller: Controller, ref: np.ndarray, d: int, truth: DiscreteAxisModel = MODEL
) -> tuple[np.ndarray, np.ndarray]:
    """Couch position y(k) and command u(k), u(k) acting during [k+d, k+d+1).

    Perfect prediction: reference_mm = ref(k+d+1 ... k+d+N); reference_measured = ref(k).
    """
    n = len(ref) - d - HORIZON - 1
    x = np.zeros(2)
    pending = deque([0.0] * d)
    y, u = np.empty(n), np.empty(n)
    for k in range(n):
        inp = ControlInput(
            position_mm=float(x[0]),
            velocity_mm_s=float(x[1]),
            measured_mm=float(x[0]),
            pending_v=np.array(pending),
            u_prev_v=float(u[k - 1]) if k else 0.0,
            reference_mm=ref[k + d + 1 : k + d + 1 + HORIZON],
            reference_measured_mm=float(ref[k]),
        )
        u[k] = controller.step(inp).u_v
        y[k] = x[0]
        pending.append(u[k])
        x = truth.a @ x + truth.b * pending.popleft()
    return y, u


PERIOD_S, AMPLITUDE_MM = 20.0, 6.0
DELAY = PROFILE.samples(PROFILE.model.drive_delay_s)


@pytest.mark.parametrize(("name", "bound_mm"), [("pid", 1.2), ("pid-ff", 0.3), ("smith-pid", 1.3)])
def test_tracks_a_slow_sinusoid(name, bound_mm):
    """Profile gains, 12 mm peak to peak, 20 s period, three periods. Measured max |error| per
    period after the first: pid 1.02 mm, pid-ff 0.19 mm, smith-pid 1.11 mm (6 mm uncompensated)."""
    per = round(PERIOD_S / TS)
    ref = AMPLITUDE_MM * np.sin(
        2 * np.pi * TS * np.arange(3 * per + DELAY + HORIZON + 1) / PERIOD_S
    )
    y, u = _closed_loop(make_baseline(name, PROFILE, "long", PROFILE.tuning), ref, DELAY)
    e = ref[: len(y)] - y
    peaks = [np.abs(e[i * per : (i + 1) * per]).max() for i in range(3)]
    assert max(peaks[1:]) < bound_mm
    assert peaks[2] <= 1.001 * peaks[1]  # no growth
    du = np.abs(np.diff(u))
    assert du[-per:].mean() <= 1.001 * du[per : 2 * per].mean()


def test_hold_still_is_always_zero():
    c = make_baseline("none", PROFILE, "vert", PROFILE.tuning)
    assert isinstance(c, HoldStillController)
    for r in (-5.0, 0.0, 7.0):
        assert c.step(_inp(position=1.0, reference=r)).u_v == 0.0


@pytest.mark.parametrize(("d", "iae_pid", "iae_smith"), [(3, 2.15, 1.75), (7, 6.34, 2.14)])
def test_smith_beats_pid_on_a_delayed_step(d, iae_pid, iae_smith):
    """5 mm step, kp = 0.3 V/mm, ki = 0.02: gains that the delay makes PID overshoot with.
    Measured IAE (mm s) and overshoot: d = 3 (0.06 s) PID 2.15 / 34 %, Smith 1.75 / 12 %;
    d = 7 (0.14 s) PID 6.34 / 76 %, Smith 2.14 / 12 %."""
    pid = Pid(kp=0.3, ki=0.02, kd=0.0, derivative_filter_s=0.05)
    ref = np.r_[np.zeros(5), np.full(400, 5.0)]
    results = {}
    for label, c in (
        ("pid", PidController(pid, TS, -2, 2)),
        ("smith", SmithPidController(pid, MODEL, d, TS, -2, 2)),
    ):
        y, _ = _closed_loop(c, ref, d)
        results[label] = (np.abs(ref[: len(y)] - y).sum() * TS, y.max() / 5.0 - 1.0)
    assert results["pid"][0] == pytest.approx(iae_pid, abs=0.01)
    assert results["smith"][0] == pytest.approx(iae_smith, abs=0.01)
    assert results["smith"][0] < 0.85 * results["pid"][0]
    assert results["smith"][1] < 0.5 * results["pid"][1]


@pytest.mark.parametrize("name", ["pid", "pid-ff", "smith-pid"])
def test_reset_clears_the_state(name):
    rng = np.random.default_rng(1)
    inputs = [
        _inp(
            position=rng.normal(0, 2),
            reference_mm=rng.normal(0, 2, HORIZON),
            reference=rng.normal(0, 2),
            d=DELAY,
        )
        for _ in range(30)
    ]
    used = make_baseline(name, PROFILE, "lat", PROFILE.tuning)
    for inp in inputs:
        used.step(inp)
    used.reset()
    fresh = make_baseline(name, PROFILE, "lat", PROFILE.tuning)
    assert [used.step(i).u_v for i in inputs] == [fresh.step(i).u_v for i in inputs]


_mm = st.floats(min_value=-1e4, max_value=1e4)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(BASELINES),
    ticks=st.lists(st.tuples(_mm, _mm, _mm, _mm), min_size=1, max_size=40),
)
def test_outputs_always_within_bounds(name, ticks):
    c = make_baseline(name, PROFILE, "long", PROFILE.tuning)
    lo, hi = PROFILE.interface.rel_min, PROFILE.interface.rel_max
    for position, r_measured, r0, r1 in ticks:
        ref = np.r_[r0, r1, np.full(HORIZON - 2, r1)]
        out = c.step(_inp(position=position, reference=r_measured, reference_mm=ref, d=DELAY))
        assert lo <= out.u_v <= hi
        assert out.solver_ok and not out.fallback and not out.exhausted


def test_make_baseline_wiring():
    c = make_baseline("smith-pid", PROFILE, "long", PROFILE.tuning)
    assert isinstance(c, SmithPidController)
    assert c.delay_samples == 3 == round(PROFILE.model.drive_delay_s / PROFILE.ts_s)
    assert (c.core.u_min, c.core.u_max) == (-2.0, 2.0)
    research = _profile("elekta-precise-research")
    r = make_baseline("pid", research, "lat", research.tuning)
    assert (r.core.u_min, r.core.u_max) == (research.interface.rel_min, research.interface.rel_max)
    assert isinstance(
        make_baseline("pid-ff", PROFILE, "vert", PROFILE.tuning), PidFeedForwardController
    )


def test_make_baseline_rejects_unknown_names():
    with pytest.raises(ValueError, match=r"'mpc'.*pid, pid-ff, smith-pid, none"):
        make_baseline("mpc", PROFILE, "long", PROFILE.tuning)
    with pytest.raises(ValueError, match=r"'x'.*lat, long, vert"):
        make_baseline("pid", PROFILE, "x", PROFILE.tuning)


def test_smith_model_mismatch_still_tracks():
    """Truth gain 30 % above the model's: the Smith loop stays stable and settles the step."""
    truth = discretize(1.3 * PROFILE.model.gain_mm_s_per_v, PROFILE.model.time_constant_s, TS)
    c = SmithPidController(PROFILE.pid, MODEL, DELAY, TS, -2, 2)
    ref = np.r_[np.zeros(5), np.full(1500, 5.0)]
    y, _ = _closed_loop(c, ref, DELAY, truth)
    assert np.abs(y[-200:] - 5.0).max() < 0.05
