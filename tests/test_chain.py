"""The chain's timing convention, limits and fault latch, end to end with a matched plant."""

import dataclasses

import numpy as np
import pytest
from variants import noiseless, without_dead_zone_inverse

from control_core.chain import ENGAGE_S, AxisChain, ChainConfigError, CouchChain
from control_core.controller import ControlOutput
from control_core.profile import with_changes
from control_core.signals.trajectory import Trajectory, Zone
from control_core.simulation import run_simulation
from server.profiles import load_profile


@pytest.fixture(scope="module")
def profile():
    return load_profile()


def matched(profile):
    """A profile whose simulated couch is exactly the controller's model when run with the
    linear plant: no dead-zone inverse, no noise; the CV predictor is exact on ramps."""
    p = noiseless(without_dead_zone_inverse(profile))
    return with_changes(
        p, "test", tuning=with_changes(p.tuning, "test", predictor="cv-kalman").model_dump()
    )


def ramp(profile, speed_mm_s=5.0, duration_s=7.0):
    n = round(duration_s / profile.ts_s)
    t = np.arange(n) * profile.ts_s
    target = np.zeros((n, 3))
    target[:, 1] = speed_mm_s * t - 15.0
    ones = np.ones(n, dtype=bool)
    return Trajectory(
        "ramp", profile.ts_s, t, target, ones, ones, ("long",), (Zone("normal", 0.0, duration_s),)
    )


def test_modelled_latency_is_compensated_exactly(profile):
    p = matched(profile)
    setup = with_changes(
        p.simulation, "test", plant="linear", extra_lag_s=0.0, tracker_noise_mm=0.0
    )
    run = run_simulation(ramp(p, duration_s=9.0), p, p.tuning, setup)
    settled = run.trajectory.t_s > 6.0
    # one tick of timing error would leave 5 mm/s * 0.02 s = 0.1 mm
    assert np.abs(run.error_mm[settled, 0]).max() < 0.02


def test_unmodelled_lag_degrades_but_stays_stable(profile):
    """The DESIGN pitfall: a drive delay the model lacks (0.08 s) disturbs the feedback loop.
    On a ramp it shows as a larger, slower-decaying error after engaging, that must decay."""
    p = matched(profile)
    errors = {}
    for lag in (0.0, 0.08):
        setup = with_changes(
            p.simulation, "test", plant="linear", extra_lag_s=lag, tracker_noise_mm=0.0
        )
        run = run_simulation(ramp(p, duration_s=10.0), p, p.tuning, setup)
        errors[lag] = (run.trajectory.t_s, np.abs(run.error_mm[:, 0]))
    t, lagged = errors[0.08]
    _, exact = errors[0.0]
    window = (t > 5.0) & (t < 7.0)
    assert lagged[window].max() > 10 * exact[window].max()  # clearly worse than matched
    early, late = lagged[window].max(), lagged[t > 8.5].max()
    assert late < early / 3  # decays: the loop stays stable
    assert late < 5.0 * 0.08  # below v * lag


def test_drive_delay_shorter_than_a_tick_is_refused(profile):
    model = with_changes(profile.model, "test", drive_delay_s=0.0)
    bad = with_changes(profile, "test", model=model.model_dump())
    with pytest.raises(ChainConfigError, match="drive_delay_s"):
        AxisChain(bad, bad.tuning, "long")


def test_latency_below_drive_delay_is_refused(profile):
    tuning = with_changes(profile.tuning, "test", latency_s=0.04)
    with pytest.raises(ChainConfigError, match="latency_s"):
        AxisChain(profile, tuning, "long")


def test_disabled_chain_requests_no_motion(profile):
    chain = CouchChain(profile, profile.tuning)
    for k in range(50):
        out = chain.step(np.zeros(3), np.array([0.0, 5.0 * np.sin(k / 10), 0.0]), False)
        assert not out.compensating
        for tick in out.axes.values():
            assert tick.u_v == 0.0 and tick.drive_v == profile.interface.v_zero


def test_interlocks_apply_range_then_velocity_then_acceleration(profile):
    chain = AxisChain(profile, profile.tuning, "long")
    lo, hi = profile.axes["long"].range_mm
    ramp = profile.interface.max_acceleration_mm_s2 * profile.ts_s / profile.model.gain_mm_s_per_v
    assert chain._limit(1.0, hi + 1.0) == 0.0 and chain._limit(-1.0, lo - 1.0) == 0.0
    assert chain._limit(-1.0, hi + 1.0) == -ramp  # inward is allowed, within the ramp
    chain._u_prev = profile.interface.rel_max
    assert chain._limit(5.0, 0.0) == profile.interface.rel_max  # velocity: the interface
    assert chain._limit(1.0, hi + 1.0) == profile.interface.rel_max - ramp  # range, ramped


def test_commands_never_change_faster_than_the_acceleration_limit(profile):
    """A 20 mm target jump: the controller asks for a step, the interlocks ramp it."""
    interface = with_changes(profile.interface, "test", max_acceleration_mm_s2=100.0)
    profile = profile.model_copy(update={"interface": interface})
    ramp = 100.0 * profile.ts_s / profile.model.gain_mm_s_per_v
    chain = CouchChain(profile, with_changes(profile.tuning, "test", predictor="none"), ("long",))
    limited, requested = [], []
    for k in range(400):
        target = np.array([0.0 if k < 200 else 20.0])
        tick = chain.step(np.zeros(1), target, True).axes["long"]
        limited.append(tick.u_limited_v)
        requested.append(tick.u_v)
    assert np.abs(np.diff(requested)).max() > ramp  # the limit was needed ...
    assert np.abs(np.diff(limited)).max() <= ramp + 1e-12  # ... and held


def test_marker_lost_beyond_the_hold_time(profile):
    chain = CouchChain(profile, profile.tuning, ("long",))
    hold = profile.samples(profile.model.marker_hold_s)
    for _ in range(50):
        chain.step(np.zeros(1), np.array([1.0]), True)
    flags = [chain.step(np.zeros(1), None, True).marker_lost for _ in range(hold + 1)]
    assert flags == [False] * hold + [True]
    assert not chain.step(np.zeros(1), np.array([1.0]), True).marker_lost


class _Exhausted:
    def step(self, inp):
        return ControlOutput(u_v=0.0, solver_ok=False, fallback=False, exhausted=True)

    def reset(self):
        pass


def test_exhausted_solver_latches_a_fault_until_rearmed(profile):
    chain = CouchChain(profile, profile.tuning, ("long",))
    chain._chains["long"]._controller = _Exhausted()
    chain.step(np.zeros(1), np.array([1.0]), True)
    assert chain.faulted
    out = chain.step(np.zeros(1), np.array([1.0]), True)
    assert not out.compensating and out.axes["long"].drive_v == 0.0
    chain.rearm()
    assert not chain.faulted


def test_gating_holds_the_beam_while_the_marker_is_lost(profile):
    chain = CouchChain(profile, profile.tuning, ("long",))
    for _ in range(100):  # longer than min_off_s and the tracker delay
        chain.step(np.zeros(1), np.array([0.0]), True)
    assert chain.step(np.zeros(1), np.array([0.0]), True).beam_on
    assert not chain.step(np.zeros(1), None, True).beam_on


def test_blend_in_steers_from_where_the_couch_was_to_compensation(profile):
    """Compensation switched on at 4 s with the couch at rest 5 mm from compensating a
    5 mm/s ramp. The reference starts at the couch (no jump); over ENGAGE_S the couch
    follows the smooth blend from there to compensation, residual (1 - w) * target with w
    the blend weight (measured 3.76 mm RMS, the exact blend 3.82; the blend towards where
    the couch already was, before 2026-12-21, left 4.32), and then compensates exactly."""
    p = matched(profile)
    setup = with_changes(
        p.simulation, "test", plant="linear", extra_lag_s=0.0, tracker_noise_mm=0.0
    )
    trajectory = ramp(p, duration_s=8.0)
    trajectory = dataclasses.replace(trajectory, compensate=trajectory.t_s >= 4.0)
    run = run_simulation(trajectory, p, p.tuning, setup)
    first = int(np.argmax(run.compensating))
    assert run.trajectory.t_s[first] == pytest.approx(4.0)
    gap = abs(run.error_mm[first, 0])
    assert gap > 4.9
    assert abs(run.reference_mm[first, 0] - run.couch_mm[first, 0]) < 0.05 * gap  # no jump
    n = p.samples(ENGAGE_S)
    s = np.arange(n) / n
    exact = (1.0 - s * s * (3.0 - 2.0 * s)) * run.target_mm[first : first + n, 0]
    blend = run.error_mm[first : first + n, 0]
    assert np.sqrt(np.mean(blend**2)) < 1.05 * np.sqrt(np.mean(exact**2))
    assert np.abs(run.error_mm[first + n :, 0]).max() < 0.1
