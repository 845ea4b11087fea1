"""The latency estimator: the offline lag function on known shifts, the online estimator in
a closed loop with a mis-modelled drive delay, and on the paper's sinusoid with the extra
0.08 s lag (Haas et al. 3.3.3)."""

import time
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.compensator import DeadZoneInverse
from control_core.latency import (
    LatencyConfigError,
    LatencyEstimator,
    LatencyParams,
    estimate_lag_s,
)
from control_core.linear_model import from_profile
from control_core.plants import make_couch_model
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_simulation
from server.profiles import load_profile

TS = 0.02
MODELLED_DELAY = 3  # samples, the profile's model.drive_delay_s = 0.06 s
TRACKER_DELAY = 15  # samples, the profile's simulated tracker delay 0.30 s


@pytest.fixture(scope="module")
def profile():
    return load_profile()


# ------------------------------------------------------------------ estimate_lag_s


def band_limited(t_s, rng, f_max_hz=2.0, n_tones=20):
    """A random sum of tones up to f_max_hz, as a function of (possibly shifted) time."""
    freq = rng.uniform(0.05, f_max_hz, n_tones)
    phase = rng.uniform(0, 2 * np.pi, n_tones)
    amp = rng.uniform(0.5, 1.5, n_tones)

    def at(shift_s):
        return (amp * np.sin(2 * np.pi * freq * (t_s[:, None] - shift_s) + phase)).sum(axis=1)

    return at


@settings(max_examples=40, deadline=None)
@given(lag_s=st.floats(-0.5, 0.5), seed=st.integers(0, 2**16))
def test_lag_of_band_limited_noise_any_fractional_shift(lag_s, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(1500) * TS
    signal = band_limited(t, rng)
    reference, response = signal(0.0), 0.7 * signal(lag_s) + 3.0
    response = response + rng.normal(0, 0.05 * response.std(), len(t))
    lag, rho = estimate_lag_s(reference, response, TS, 1.0)
    assert lag == pytest.approx(lag_s, abs=0.005)
    assert rho > 0.95


@pytest.mark.parametrize("lag_s", [0.0, 0.06, 0.08, 0.14, 0.2, 0.333, -0.25])
def test_lag_of_noisy_breathing_sinusoid(lag_s):
    rng = np.random.default_rng(1)
    t = np.arange(1000) * TS
    reference = 6.0 * np.sin(2 * np.pi * t / 6.2) + rng.normal(0, 0.1, len(t))
    response = 6.0 * np.sin(2 * np.pi * (t - lag_s) / 6.2) + rng.normal(0, 0.1, len(t))
    lag, rho = estimate_lag_s(reference, response, TS, 1.0)
    assert lag == pytest.approx(lag_s, abs=0.005)
    assert rho == pytest.approx(1.0, abs=0.01)


def test_integer_shift_to_a_hundredth_of_a_sample():
    x = band_limited(np.arange(1200) * TS, np.random.default_rng(2))(0.0)
    lag, rho = estimate_lag_s(x[7:], x[:-7], TS, 0.5)  # response(k) = reference(k - 7)
    assert lag == pytest.approx(7 * TS, abs=0.01 * TS)
    assert rho == pytest.approx(1.0, abs=1e-9)


def test_causal_search_range_and_unrefined_edge():
    x = band_limited(np.arange(1200) * TS, np.random.default_rng(3))(0.0)
    leading = np.roll(x, -5)  # the response leads by 0.1 s: outside [0, max]
    lag, _ = estimate_lag_s(x, leading, TS, 0.5, min_lag_s=0.0)
    assert lag == 0.0  # the edge of the range, not refined past it


def test_gaps_are_left_out_not_filled():
    """Marker loss: NaN samples drop out of the pairs instead of biasing the lag."""
    rng = np.random.default_rng(6)
    t = np.arange(1500) * TS
    signal = band_limited(t, rng, f_max_hz=0.5)
    reference, response = signal(0.0), signal(0.08)
    reference[rng.random(len(t)) < 0.3] = np.nan  # 30 % lost, scattered
    reference[600:700] = np.nan  # and 2 s at once
    response[200:260] = np.nan
    lag, rho = estimate_lag_s(reference, response, TS, 1.0)
    assert lag == pytest.approx(0.08, abs=0.002)
    assert rho == pytest.approx(1.0, abs=1e-3)


def test_constant_signal_has_no_lag():
    x = np.sin(np.arange(500) * 0.1)
    assert estimate_lag_s(x, np.full(500, 2.0), TS, 0.5) == (pytest.approx(np.nan, nan_ok=True), 0)
    assert np.isnan(estimate_lag_s(np.zeros(500), x, TS, 0.5)[0])


@pytest.mark.parametrize(
    ("args", "kwargs"),
    [
        ((np.zeros(10), np.zeros(11), TS, 0.02), {}),
        ((np.zeros((10, 2)), np.zeros((10, 2)), TS, 0.02), {}),
        ((np.zeros(10), np.zeros(10), TS, 0.1), {}),  # 11 lags leave too few samples
        ((np.zeros(10), np.zeros(10), 0.0, 0.02), {}),
        ((np.zeros(10), np.zeros(10), TS, -0.02), {}),
        ((np.zeros(10), np.zeros(10), TS, 0.02), {"min_lag_s": 0.04}),
        ((np.full(10, np.inf), np.zeros(10), TS, 0.02), {}),
    ],
)
def test_bad_input_is_refused(args, kwargs):
    with pytest.raises(ValueError):
        estimate_lag_s(*args, **kwargs)


# ------------------------------------------------------------------ online estimator


def breathing_mm(t_s, rng):
    """Irregular breathing (Lujan cos^4 shape): period 3.5-5 s and amplitude 5-8 mm drift."""
    period = 4.2 + 0.6 * np.sin(2 * np.pi * t_s / 37.0 + rng.uniform(0, 6.3))
    phase = np.cumsum(np.pi * TS / period)
    amplitude = 6.5 + 1.5 * np.sin(2 * np.pi * t_s / 23.0 + rng.uniform(0, 6.3))
    return amplitude * np.cos(phase) ** 4 - 3.0


def delayed_model_couch(model, u, delay):
    """Model increments of u without delay, and the couch position they give ``delay``
    samples late: y(k+1) - y(k) = increment(k - delay)."""
    v, increments = 0.0, np.zeros(len(u))
    for k, uk in enumerate(u):
        increments[k] = model.a[0, 1] * v + model.b[0] * uk
        v = model.a[1, 1] * v + model.b[1] * uk
    late = np.concatenate((np.zeros(delay), increments[: len(u) - delay]))
    return increments, np.concatenate(([0.0], np.cumsum(late[:-1])))


def make_estimator(profile):
    model = from_profile(profile.model, profile.ts_s)
    return LatencyEstimator(LatencyParams(), model, MODELLED_DELAY, TRACKER_DELAY, profile.ts_s)


def closed_loop(profile, delay_s, duration_s=30.0, moving=True, drive_on=True, seed=0):
    """Feed-forward plus P feedback of the couch onto -target (known d + 1 ticks ahead, as a
    perfect predictor would give), through the dead-zone inverse, the command reaching the
    nonlinear couch delay_s late (the controller assumes 0.06 s); the estimator watches."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(duration_s / TS)) * TS
    target = breathing_mm(t, rng) if moving else np.zeros(len(t))
    reference = -target
    feed_forward = np.gradient(reference, TS) / profile.model.gain_mm_s_per_v
    couch = make_couch_model("nonlinear", profile, "long", rng)
    compensator = DeadZoneInverse(profile.compensator, profile.model.gain_mm_s_per_v)
    estimator = make_estimator(profile)
    in_flight = deque([profile.interface.v_zero] * round(delay_s / TS))
    y = couch.read()
    lead = MODELLED_DELAY + 1
    for k in range(len(t)):
        j = min(k + lead, len(t) - 1)
        u = float(np.clip(feed_forward[j] + 0.15 * (reference[j] - y), -2.0, 2.0))
        sample = target[k - TRACKER_DELAY] + rng.normal(0, 0.1) if k >= TRACKER_DELAY else None
        estimator.update(u, y, sample)
        drive_rel = compensator.apply(u) if drive_on else 0.0
        in_flight.append(profile.interface.v_zero + drive_rel)
        y = couch.step(in_flight.popleft())
    return estimator


@pytest.mark.parametrize("delay_s", [0.06, 0.10, 0.14, 0.20])
def test_drive_delay_found_within_30_s(profile, delay_s):
    est = closed_loop(profile, delay_s).estimate
    assert est.drive_delay_s == pytest.approx(delay_s, abs=0.02)
    assert est.unmodelled_lag_s == pytest.approx(delay_s - MODELLED_DELAY * TS, abs=0.02)
    assert est.total_latency_s == pytest.approx(TRACKER_DELAY * TS + delay_s, abs=0.02)
    assert est.confidence > 0.8


def test_nothing_before_a_full_window(profile):
    est = closed_loop(profile, 0.14, duration_s=19.0).estimate
    assert est.drive_delay_s is None and est.residual_lag_s is None
    assert est.confidence == 0.0


@pytest.mark.parametrize(("moving", "drive_on"), [(False, True), (True, False)])
def test_still_couch_gives_none_not_a_number(profile, moving, drive_on):
    est = closed_loop(profile, 0.14, moving=moving, drive_on=drive_on).estimate
    assert est.drive_delay_s is None
    assert est.total_latency_s is None and est.unmodelled_lag_s is None
    assert est.residual_lag_s is None
    assert est.confidence == 0.0 and est.residual_confidence == 0.0


def test_estimator_agrees_with_the_offline_function(profile):
    """One implementation: the estimate equals estimate_lag_s on the same window."""
    model = from_profile(profile.model, TS)
    rng = np.random.default_rng(4)
    t = np.arange(1200) * TS
    u = 0.3 * np.sin(2 * np.pi * t / 4.0) + rng.normal(0, 0.05, len(t))
    increments, y = delayed_model_couch(model, u, 6)
    estimator = make_estimator(profile)
    for k in range(len(t)):
        estimator.update(u[k], y[k], None)
    n = round(estimator.params.window_s / TS) + 1
    lag, rho = estimate_lag_s(increments[-n:-1], np.diff(y[-n:]), TS, 1.0, min_lag_s=0.0)
    assert estimator.estimate.drive_delay_s == lag == pytest.approx(6 * TS, abs=1e-4)
    assert estimator.estimate.confidence == rho


def test_residual_lag_is_the_uncompensated_latency(profile):
    """The couch 0.08 s late behind the target, the target seen 0.30 s late."""
    t = np.arange(1500) * TS
    target = breathing_mm(t, np.random.default_rng(5))
    couch = -np.interp(t - 0.08, t, target)
    estimator = make_estimator(profile)
    for k in range(len(t)):
        sample = target[k - TRACKER_DELAY] if k >= TRACKER_DELAY else None
        marker_lost = 800 <= k < 900  # 2 s of marker loss inside the window
        estimator.update(0.0, couch[k], None if marker_lost else sample)
    est = estimator.estimate
    assert est.residual_lag_s == pytest.approx(0.08, abs=0.005)
    assert est.residual_confidence > 0.99
    assert est.drive_delay_s is None  # no command explains this motion


def test_paper_sinusoid_with_the_extra_lag(profile):
    """Acceptance: the default simulation (drive 0.06 s modelled + 0.08 s un-modelled, MPC,
    nonlinear couch), estimate within 0.02 s of the truth on both axes after 30 s."""
    setup = profile.simulation
    assert setup.extra_lag_s == 0.08
    trajectory = builtin_scenario("paper-sinusoid", TS).truncated(30.0)
    run = run_simulation(trajectory, profile, profile.tuning, setup, seed=0)
    tracker = profile.samples(setup.tracker_delay_s)
    noise = np.random.default_rng(0).normal(0, setup.tracker_noise_mm, run.target_mm.shape)
    truth_drive = setup.drive_delay_s + setup.extra_lag_s
    for i in range(len(run.axes)):
        estimator = make_estimator(profile)
        for k in range(len(run.u_v)):
            j = k - tracker
            sample = run.target_mm[j, i] + noise[j, i] if j >= 0 else None
            estimator.update(run.u_v[k, i], run.measured_mm[k, i], sample)
        est = estimator.estimate
        assert est.drive_delay_s == pytest.approx(truth_drive, abs=0.02)
        assert est.unmodelled_lag_s == pytest.approx(setup.extra_lag_s, abs=0.02)
        assert est.total_latency_s == pytest.approx(setup.tracker_delay_s + truth_drive, abs=0.02)


def test_cost_per_tick_and_per_estimate(profile, record_property):
    """Measured, not asserted: the median tick and the periodic estimate (wall time)."""
    estimator = make_estimator(profile)
    t = np.arange(3000) * TS
    u = 0.3 * np.sin(2 * np.pi * t / 4.0) + np.random.default_rng(7).normal(0, 0.05, len(t))
    _, y = delayed_model_couch(from_profile(profile.model, TS), u, 7)
    s = -np.roll(y, TRACKER_DELAY)  # the couch on the negated target
    every = round(estimator.params.update_every_s / TS)
    ticks, estimates = [], []
    for k in range(len(t)):
        t0 = time.perf_counter()
        estimator.update(float(u[k]), float(y[k]), float(s[k]))
        elapsed = time.perf_counter() - t0
        (estimates if (k + 1) % every == 0 and k > 1000 else ticks).append(elapsed)
    tick_us, estimate_ms = np.median(ticks) * 1e6, np.median(estimates) * 1e3
    record_property("tick_median_us", tick_us)
    record_property("estimate_median_ms", estimate_ms)
    print(f"latency estimator: tick median {tick_us:.2f} us, estimate median {estimate_ms:.3f} ms")
    assert estimator.estimate.drive_delay_s is not None


@pytest.mark.parametrize(
    "changes",
    [
        {"window_s": 0.0},
        {"update_every_s": float("nan")},
        {"max_lag_s": 11.0},
        {"min_motion_mm": -1.0},
        {"min_correlation": 1.0},
        {"min_residual_correlation": 0.0},
    ],
)
def test_bad_params_are_refused(changes):
    with pytest.raises(LatencyConfigError, match=next(iter(changes))):
        LatencyParams(**changes)


def test_bad_estimator_setup_is_refused(profile):
    model = from_profile(profile.model, TS)
    with pytest.raises(LatencyConfigError, match="model sampled"):
        LatencyEstimator(LatencyParams(), model, 3, 15, 0.01)
    with pytest.raises(LatencyConfigError, match="tracker_delay_samples_assumed"):
        LatencyEstimator(LatencyParams(), model, 3, -1, TS)
    with pytest.raises(LatencyConfigError, match="window_s"):
        LatencyEstimator(LatencyParams(window_s=2.0), model, 3, 15, TS)


def test_params_are_frozen():
    params = LatencyParams()
    with pytest.raises(AttributeError):
        params.window_s = 5.0  # type: ignore[misc]
