"""The never-worse-than-standing-still rule, alone and in the closed loop."""

import numpy as np
import pytest

from control_core.profile import with_changes
from control_core.reliability import ReliabilityParams, ReliabilityRule
from control_core.signals.scenarios import builtin_scenario
from control_core.signals.trajectory import Trajectory, Zone
from control_core.simulation import run_simulation
from server.profiles import load_profile

TS = 0.02


def ticks(seconds):
    return round(seconds / TS)


def test_learns_first_then_compensates_when_the_error_is_small():
    p = ReliabilityParams()
    rule = ReliabilityRule(p, TS)
    assert not rule.ok  # starts stopped: learning
    assert not any(rule.step(0.1, 1.0) for _ in range(ticks(p.warmup_s) - 1))
    assert rule.step(0.1, 1.0)


def test_never_starts_while_the_error_is_large():
    rule = ReliabilityRule(ReliabilityParams(), TS)
    assert not any(rule.step(0.7, 1.0) for _ in range(ticks(30.0)))  # between the ratios


def started(p):
    rule = ReliabilityRule(p, TS)
    for _ in range(ticks(p.warmup_s)):
        rule.step(0.1, 1.0)
    assert rule.ok
    return rule


def test_stops_at_once_and_resumes_only_after_dwell_and_below_resume_ratio():
    p = ReliabilityParams()
    rule = started(p)
    assert rule.step(0.7, 1.0)  # between the ratios: hysteresis keeps it compensating
    assert not rule.step(0.9, 1.0)  # above stop_ratio: stops at once
    assert not any(rule.step(0.1, 1.0) for _ in range(ticks(p.min_stop_s) - 1))
    assert rule.step(0.1, 1.0)


def test_unknown_values_change_nothing():
    rule = started(ReliabilityParams())
    assert rule.step(float("nan"), 1.0) and rule.step(1.0, float("nan"))


def test_still_target_is_not_compensated():
    rule = started(ReliabilityParams())
    assert not rule.step(0.01, 0.05)


@pytest.mark.parametrize("kwargs", [{"stop_ratio": 0.4}, {"resume_ratio": 0.0}, {"min_stop_s": -1}])
def test_bad_params_are_refused(kwargs):
    with pytest.raises(ValueError):
        ReliabilityParams(**kwargs)


def closed_loop(trajectory):
    profile = load_profile()
    setup = with_changes(profile.simulation, "test", tracker_noise_mm=0.1)
    return run_simulation(trajectory, profile, profile.tuning, setup)


def white_noise(seconds=60.0, std_mm=3.0):
    rng = np.random.default_rng(7)
    n = ticks(seconds)
    t = np.arange(n) * TS
    target = np.zeros((n, 3))
    target[:, 1] = rng.normal(0.0, std_mm, n)
    ones = np.ones(n, dtype=bool)
    return Trajectory(
        "white-noise", TS, t, target, ones, ones, ("long",), (Zone("normal", 0.0, seconds),)
    )


def test_white_noise_stops_compensation_and_is_no_worse_than_standing_still():
    run = closed_loop(white_noise())
    t = run.trajectory.t_s
    assert not run.prediction_ok[t > 10.0].any()  # stopped within 10 s and stays stopped
    late = t > 15.0
    residual = np.sqrt(np.mean(run.error_mm[late, 0] ** 2))
    still = np.sqrt(np.mean((run.target_mm[late, 0] + run.couch_mm[late, 0].mean()) ** 2))
    assert np.abs(run.velocity_mm_s[late]).max() < 0.5  # the couch is at rest
    assert residual <= still * 1.01


def test_regular_breathing_compensates_after_learning_and_never_stops():
    profile = load_profile()
    trajectory = builtin_scenario("paper-sinusoid", profile.ts_s).truncated(45.0)
    run = closed_loop(trajectory)
    started = int(np.argmax(run.prediction_ok))
    assert started * TS < 6.0  # learning: warm-up plus the running error settling
    assert run.prediction_ok[started:].all()
    assert np.abs(run.couch_mm[: started - 1]).max() < 0.05  # still while learning
