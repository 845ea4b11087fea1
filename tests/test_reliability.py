"""The never-worse-than-standing-still rule, alone and in the closed loop."""

import numpy as np
import pytest

from control_core import chain as chain_module
from control_core.chain import HOME_SPEED_MM_S, HOMED_MM
from control_core.profile import with_changes
from control_core.reliability import (
    HOLD_CODES,
    HOLD_REASONS,
    ReliabilityParams,
    ReliabilityRule,
    held_fractions,
    hold_code,
    hold_reason_of,
)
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
    assert not rule.ok and rule.hold_reason == "learning"  # starts stopped: learning
    assert not any(rule.step(0.1, 1.0) for _ in range(ticks(p.warmup_s) - 1))
    assert rule.hold_reason == "learning"
    assert rule.step(0.1, 1.0) and rule.hold_reason is None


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
    assert rule.hold_reason == "prediction"
    assert not any(rule.step(0.1, 1.0) for _ in range(ticks(p.min_stop_s) - 1))
    assert rule.step(0.1, 1.0)


def test_unknown_values_change_nothing():
    rule = started(ReliabilityParams())
    assert rule.step(float("nan"), 1.0) and rule.step(1.0, float("nan"))


def test_still_target_is_not_compensated():
    rule = started(ReliabilityParams())
    assert not rule.step(0.01, 0.05)
    assert rule.hold_reason == "still"
    assert not rule.step(0.9, 1.0)  # moving again, but the prediction is too poor
    assert rule.hold_reason == "prediction"


def engaged_until_residual_stop(rule, residual_mm, seconds=30.0):
    """Feed a good prediction and a constant measured residual (motion 1 mm) to a running
    rule; return the seconds until it stops (None if it never does)."""
    for k in range(ticks(seconds)):
        if not rule.step(0.1, 1.0, residual_mm, engaged=True):
            return k * TS
    return None


def warmed_up(p):
    rule = started(p)
    for _ in range(ticks(p.residual_warmup_s)):
        rule.step(0.1, 1.0)  # not engaged: the residual is not judged
    assert rule.ok
    return rule


def test_a_residual_above_the_stop_ratio_stops_after_the_settling_time():
    p = ReliabilityParams()
    rule = warmed_up(p)
    stopped_after = engaged_until_residual_stop(rule, 1.1 * p.residual_stop_ratio)
    assert stopped_after == pytest.approx(p.residual_settle_s, abs=2 * TS)
    assert rule.stopped_by_residual and rule.hold_reason == "residual"


def test_a_residual_below_the_stop_ratio_never_stops():
    p = ReliabilityParams()
    rule = warmed_up(p)
    assert engaged_until_residual_stop(rule, 0.95 * p.residual_stop_ratio, seconds=120.0) is None


def test_before_the_motion_is_known_only_a_residual_above_the_early_ratio_stops():
    p = ReliabilityParams()
    rule = started(p)  # scored only warmup_s so far
    stopped_after = engaged_until_residual_stop(rule, 0.99 * p.residual_early_stop_ratio)
    assert stopped_after == pytest.approx(p.residual_warmup_s - p.warmup_s, abs=2 * TS)
    rule = started(p)
    stopped_after = engaged_until_residual_stop(rule, 1.1 * p.residual_early_stop_ratio)
    assert stopped_after == pytest.approx(p.residual_settle_s, abs=2 * TS)


def test_residual_stops_in_a_row_double_the_dwell():
    p = ReliabilityParams(residual_fault_stops=4)  # three stops without becoming unstable
    rule = warmed_up(p)
    dwells = []
    for _ in range(3):
        assert engaged_until_residual_stop(rule, 2.0 * p.residual_stop_ratio) is not None
        k = 0
        while not rule.step(0.1, 1.0):
            k += 1
        dwells.append(k * TS)
    assert dwells == pytest.approx([p.min_stop_s, 2 * p.min_stop_s, 4 * p.min_stop_s], abs=2 * TS)


def test_residual_stops_in_a_row_leave_the_axis_stopped_until_cleared():
    p = ReliabilityParams()
    rule = warmed_up(p)
    for stop in range(1, p.residual_fault_stops + 1):
        assert not rule.unstable
        assert engaged_until_residual_stop(rule, 2.0 * p.residual_stop_ratio) is not None
        if stop < p.residual_fault_stops:
            while not rule.step(0.1, 1.0):  # resumes after its dwell
                pass
    assert rule.unstable and rule.hold_reason == "residual"
    assert not any(rule.step(0.1, 1.0) for _ in range(ticks(2 * p.max_stop_s)))
    rule.clear_residual_stops()
    assert not rule.unstable
    assert rule.step(0.1, 1.0)  # its dwell is long over


def test_a_prediction_stop_is_not_a_residual_stop():
    rule = warmed_up(ReliabilityParams())
    assert not rule.step(0.9, 1.0, 0.5, engaged=True)
    assert not rule.stopped_by_residual and rule.hold_reason == "prediction"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"stop_ratio": 0.4},
        {"resume_ratio": 0.0},
        {"min_stop_s": -1},
        {"residual_early_stop_ratio": 1.0},  # below residual_stop_ratio
    ],
)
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


def test_hold_codes_number_every_reason_once_and_count_back_to_fractions():
    codes = [hold_code(reason) for reason in (None, *HOLD_REASONS)]
    assert codes == list(range(HOLD_CODES)) == [0, 1, 2, 3, 4]
    assert [hold_reason_of(float(code)) for code in codes] == [None, *HOLD_REASONS]
    assert held_fractions([10, 20, 0, 50, 20], 100) == {
        "learning": 0.2,
        "still": 0.0,
        "prediction": 0.5,
        "residual": 0.2,
    }
    assert held_fractions([0] * HOLD_CODES, 0) == dict.fromkeys(HOLD_REASONS, 0.0)


def test_white_noise_stops_compensation_and_is_no_worse_than_standing_still():
    run = closed_loop(white_noise())
    t = run.trajectory.t_s
    assert not run.prediction_ok[t > 10.0].any()  # stopped within 10 s and stays stopped
    assert (run.hold[t > 10.0, 0] == hold_code("prediction")).all()  # and says why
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
    assert set(run.hold[:started].ravel()) == {hold_code("learning")}
    assert not run.hold[started:].any()


def lagging_drive_run():
    """breath-regular on a drive 0.3 s slower than the profile models: the MPC oscillates."""
    profile = load_profile()
    setup = with_changes(profile.simulation, "test", extra_lag_s=0.3)
    trajectory = builtin_scenario("breath-regular", profile.ts_s, seed=0)
    return run_simulation(trajectory, profile, profile.tuning, setup)


def worst_ratio(run):
    residual = np.sqrt(np.mean(run.error_mm**2, axis=0))
    uncompensated = np.sqrt(np.mean(run.target_mm**2, axis=0))
    return float(np.max(residual / uncompensated))


def test_an_oscillating_closed_loop_is_stopped_and_homes_without_the_controller(monkeypatch):
    guarded = lagging_drive_run()
    monkeypatch.setattr(
        chain_module, "ReliabilityParams", lambda: ReliabilityParams(residual_settle_s=1e9)
    )
    unguarded = lagging_drive_run()
    # measured: 1.7 against 8.5 (lat, whose own motion is 0.15 of long's)
    assert worst_ratio(guarded) < 0.3 * worst_ratio(unguarded)
    # the first stop comes before the 8 s residual warm-up, by the early threshold
    first_stop = guarded.trajectory.t_s[np.argmax((guarded.hold == hold_code("residual")).any(1))]
    assert first_stop < 6.0  # measured 5.06 s: compensating from 2.1 s
    assert guarded.compensating.mean() < 0.3 < unguarded.compensating.mean()
    # stopped for a second or more: no oscillation left, only the slow return
    n = ticks(1.0)
    idle = np.convolve(~guarded.compensating, np.ones(n))[: len(guarded.compensating)]
    stopped_long = idle >= n
    assert stopped_long[guarded.trajectory.t_s > 10.0].mean() > 0.5
    assert np.abs(guarded.velocity_mm_s[stopped_long]).max() < 1.2 * HOME_SPEED_MM_S
    # three stops in a row: every axis returned, then the chain latched (measured at 32 s)
    latched = int(np.argmax(guarded.fault))
    assert guarded.fault[latched:].all() and not guarded.compensating[latched:].any()
    assert np.abs(guarded.couch_mm[latched:]).max() < 1.5 * HOMED_MM
