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


def test_stops_after_warmup_when_error_exceeds_motion():
    rule = ReliabilityRule(ReliabilityParams(), TS)
    assert all(rule.step(2.0, 1.0) for _ in range(ticks(5.0) - 1))  # warming up
    assert not rule.step(2.0, 1.0)


def test_resumes_only_after_dwell_and_below_resume_ratio():
    p = ReliabilityParams()
    rule = ReliabilityRule(p, TS)
    for _ in range(ticks(p.warmup_s)):
        rule.step(2.0, 1.0)
    assert not rule.ok
    assert not any(rule.step(0.1, 1.0) for _ in range(ticks(p.min_stop_s) - 2))
    for _ in range(3):
        rule.step(0.1, 1.0)
    assert rule.ok
    # between the ratios: hysteresis keeps it as it is
    rule2 = ReliabilityRule(p, TS)
    for _ in range(ticks(20)):
        rule2.step(0.7, 1.0)
    assert rule2.ok


def test_unknown_values_change_nothing():
    rule = ReliabilityRule(ReliabilityParams(warmup_s=0.0), TS)
    assert rule.step(float("nan"), 1.0) and rule.step(1.0, float("nan"))


def test_still_target_is_not_compensated():
    rule = ReliabilityRule(ReliabilityParams(warmup_s=0.0), TS)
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


def test_regular_breathing_never_stops_compensation():
    profile = load_profile()
    trajectory = builtin_scenario("paper-sinusoid", profile.ts_s).truncated(45.0)
    run = closed_loop(trajectory)
    assert run.prediction_ok.all()
