"""Harmonic breathing-model predictor: exactness, frequency tracking, marker loss, safety,
parameters, cost; and the breathing traces and relative RMSE shared with the auto tests."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from breathing_signals import lujan_cycles
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.predictors import Predictor, make_predictor
from control_core.predictors.harmonic import (
    CycleFrequency,
    HarmonicParams,
    HarmonicPredictor,
    ekf_predict,
    frequency_reversion,
    harmonic_forecast,
    kf_update,
    measurement_vector,
    process_noise,
)
from control_core.profile import ProfileError
from server.profiles import load_profile

TS = 0.02
LEAD = 22  # 0.44 s
WARMUP_S = 30.0
PROFILE = load_profile()

# --- signals and scores (also used by test_predictor_auto) --------------------------------


def times(duration_s: float) -> np.ndarray:
    """Sample times (s) of a trace of ``duration_s``."""
    return TS * np.arange(round(duration_s / TS))


def lujan_breathing(
    duration_s: float,
    seed: int,
    n: int = 3,
    period_s: float = 4.0,
    amplitude_mm: float = 10.0,
    variability: float = 0.15,
    drift_mm: float = 1.5,
) -> np.ndarray:
    """Noise-free irregular breathing (mm) after Lujan: ``z0 - b cos^{2n}(pi t / tau - phi)``.

    Cycle by cycle, from exhale to exhale: ``-b_c sin^{2n}(pi (t - t_c) / tau_c)``, with
    ``tau_c`` and ``b_c`` varying by ``variability`` (relative std, clipped at 2.5 std)
    about ``period_s`` and ``amplitude_mm``; plus a slow baseline drift of amplitude
    ``drift_mm`` (period 70 s).
    """
    rng = np.random.default_rng(seed)
    t = times(duration_s)
    z = lujan_cycles(t, rng, n, period_s, amplitude_mm, variability)
    return z + drift_mm * np.sin(2 * np.pi * t / 70.0 + rng.uniform(0, 2 * np.pi))


def noisy(truth: np.ndarray, seed: int, noise_mm: float = 0.1) -> np.ndarray:
    """``truth`` plus white tracker noise of std ``noise_mm`` (mm)."""
    return truth + np.random.default_rng(seed).normal(0.0, noise_mm, truth.shape)


def forecasts(
    predictor: Predictor, samples: Sequence[float | None], leads: np.ndarray
) -> np.ndarray:
    """Row ``k``: the forecast at ``leads`` after sample ``k`` (mm)."""
    out = np.empty((len(samples), len(leads)))
    for k, z in enumerate(samples):
        predictor.update(z)
        out[k] = predictor.forecast(leads)
    return out


def relative_rmse(
    predicted: np.ndarray, truth: np.ndarray, lead: int = LEAD, warmup_s: float = WARMUP_S
) -> float:
    """``RMS(zhat(k|k-L) - z(k)) / RMS(z(k-L) - z(k))`` after ``warmup_s``.

    ``predicted[k]`` is the forecast made after sample ``k`` for ``k + lead``; both errors
    against the noise-free ``truth``.
    """
    start = round(warmup_s / TS)
    error = predicted[start - lead : -lead] - truth[start:]
    delayed = truth[start - lead : -lead] - truth[start:]
    return math.sqrt(np.mean(error**2) / np.mean(delayed**2))


def predictor_rmse(
    predictor: Predictor, samples: Sequence[float | None], truth: np.ndarray
) -> float:
    """Relative RMSE at :data:`LEAD` of ``predictor`` fed ``samples``."""
    return relative_rmse(forecasts(predictor, samples, np.array([LEAD]))[:, 0], truth)


def harmonic(**overrides: object) -> HarmonicPredictor:
    return HarmonicPredictor(HarmonicParams(**overrides), TS)


# --- exactness ----------------------------------------------------------------------------


def test_exact_on_a_pure_sinusoid():
    t = times(120.0)
    truth = 3.0 + 6.0 * np.sin(2 * np.pi * t / 4.0)
    pred = harmonic()
    assert predictor_rmse(pred, list(truth), truth) < 0.05
    assert pred.frequency_hz == pytest.approx(0.25, rel=1e-3)


def test_exact_on_two_harmonics():
    t = times(120.0)
    truth = 6.0 * np.sin(2 * np.pi * t / 5.0) + 2.0 * np.sin(4 * np.pi * t / 5.0 + 0.7)
    assert predictor_rmse(harmonic(), list(truth), truth) < 0.05


def test_three_harmonics_exact_on_a_cos6_breathing_shape():
    truth = lujan_breathing(120.0, seed=1, n=3, variability=0.0, drift_mm=0.0)
    assert predictor_rmse(harmonic(harmonics=3), list(truth), truth) < 0.05


def test_tracker_noise_costs_little_on_a_sinusoid():
    t = times(120.0)
    truth = 6.0 * np.sin(2 * np.pi * t / 4.0)
    assert predictor_rmse(harmonic(), list(noisy(truth, 2)), truth) < 0.15


def test_long_leads_rotate_exactly():
    t = times(60.0)
    truth = 6.0 * np.sin(2 * np.pi * t / 4.0)
    pred = harmonic()
    for z in truth:
        pred.update(float(z))
    leads = np.array([[0, 30, 60], [100, 200, 400]])
    future = 6.0 * np.sin(2 * np.pi * (t[-1] + TS * leads) / 4.0)
    out = pred.forecast(leads)
    assert out.shape == leads.shape
    np.testing.assert_allclose(out, future, atol=0.01)


# --- frequency ----------------------------------------------------------------------------


def test_tracks_a_slow_frequency_change():
    t = times(90.0)
    period = np.minimum(4.0 + t / 60.0, 5.0)  # 4 s -> 5 s over 60 s, then 5 s
    truth = 5.0 * np.sin(2 * np.pi * np.cumsum(TS / period))
    pred = harmonic()
    frequency = np.empty_like(t)
    for k, z in enumerate(truth):
        pred.update(float(z))
        frequency[k] = pred.frequency_hz
    after = slice(round(20.0 / TS), None)
    # the median of the last 3 periods lags by ~1.5 cycles (~7 s: 0.11 s of period, 2.5 %)
    np.testing.assert_allclose(frequency[after], 1.0 / period[after], rtol=0.04)
    assert predictor_rmse(harmonic(), list(truth), truth) < 0.08


@pytest.mark.parametrize(("before_s", "after_s"), [(8.0, 4.0), (9.0, 4.5)])
def test_relocks_when_breathing_doubles_its_rate(before_s, after_s):
    # after the change the new rate is the old second harmonic: without a restart the
    # filter can stay locked with its second harmonic carrying the motion
    t = times(100.0)
    truth = 5.0 * np.sin(2 * np.pi * np.cumsum(TS / np.where(t < 50.0, before_s, after_s)))
    pred = harmonic()
    predicted = forecasts(pred, list(truth), np.array([LEAD]))[:, 0]
    assert pred.relocks >= 1
    assert pred.frequency_hz == pytest.approx(1 / after_s, rel=1e-3)
    assert relative_rmse(predicted, truth, warmup_s=70.0) < 0.02


def test_cycle_frequency_ignores_offset_and_drift():
    t = times(60.0)
    z = 40.0 + 0.2 * t + 4.0 * np.sin(2 * np.pi * t / 3.0)
    cycles = CycleFrequency(HarmonicParams(), TS)
    for zk in z:
        cycles.update(float(zk))
    assert cycles.cycles == 3
    assert cycles.frequency_hz == pytest.approx(1 / 3.0, rel=0.01)


def test_cycle_frequency_drops_a_period_across_a_gap():
    t = times(40.0)
    z = 4.0 * np.sin(2 * np.pi * t / 4.0)
    cycles = CycleFrequency(HarmonicParams(frequency_cycles=20, min_cycles=1), TS)
    periods = []
    for k, zk in enumerate(z):
        gap = round(20.0 / TS) <= k < round(26.0 / TS)  # 6 s: one and a half cycles missed
        if cycles.update(None if gap else float(zk)):
            periods.append(cycles.cycles)
    assert cycles.cycles == len(periods)
    assert cycles.frequency_hz == pytest.approx(0.25, rel=0.005)  # no 8 s period stored


def test_cycle_frequency_is_clamped_to_the_band():
    t = times(60.0)
    cycles = CycleFrequency(HarmonicParams(max_frequency_hz=0.3), TS)
    for zk in 4.0 * np.sin(2 * np.pi * t / 2.5):
        cycles.update(float(zk))
    assert cycles.frequency_hz == 0.3


def test_holds_until_the_frequency_is_known_then_blends():
    truth = 6.0 * np.sin(2 * np.pi * times(30.0) / 4.0)
    pred = harmonic(blend_s=1.0, min_cycles=2)
    leads = np.array([0, LEAD])
    ticks_known = 0
    for z in truth:
        pred.update(float(z))
        out = pred.forecast(leads)
        if not pred.frequency_known:
            np.testing.assert_array_equal(out, [z, z])
            continue
        ticks_known += 1
        weight = min(1.0, ticks_known * TS / 1.0)
        pure = harmonic_forecast(pred.state, TS, leads)
        np.testing.assert_allclose(out, z + weight * (pure - z), atol=1e-12)
    assert 0 < ticks_known * TS < 30.0 - 2 * 4.0


# --- marker loss and safety ---------------------------------------------------------------


def test_marker_loss_predicts_through_and_resumes_without_a_jump():
    t = times(90.0)
    truth = 6.0 * np.sin(2 * np.pi * t / 4.0)
    gap = (t >= 60.0) & (t < 61.5)
    samples = [None if g else float(z) for z, g in zip(truth, gap, strict=True)]
    now = forecasts(harmonic(), samples, np.array([0]))[:, 0]
    np.testing.assert_allclose(now[gap], truth[gap], atol=0.05)
    around = slice(round(58.0 / TS), round(64.0 / TS))
    assert np.max(np.abs(np.diff(now[around]))) < 1.05 * np.max(np.abs(np.diff(truth[around])))


def test_marker_loss_on_irregular_breathing_predicts_through():
    truth = lujan_breathing(150.0, seed=4)
    gap = np.zeros(len(truth), bool)
    starts = np.arange(35.0, 150.0, 13.7)
    for start in starts:
        gap[round(start / TS) : round((start + 1.0) / TS)] = True
    samples = [None if g else float(z) for z, g in zip(noisy(truth, 5), gap, strict=True)]
    now = forecasts(harmonic(), samples, np.array([0]))[:, 0]
    held = forecasts(make_predictor("none", PROFILE), samples, np.array([0]))[:, 0]
    assert np.sqrt(np.mean((now - truth)[gap] ** 2)) < 0.5 * np.sqrt(
        np.mean((held - truth)[gap] ** 2)
    )
    for back in (round((start + 1.0) / TS) for start in starts):
        miss = abs(now[back - 1] - truth[back - 1])
        assert abs(now[back] - now[back - 1]) < miss + 2 * np.max(np.abs(np.diff(truth))) + 0.3


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.one_of(st.none(), st.floats(-1e3, 1e3), st.just(math.nan)), min_size=1, max_size=600
    ),
    st.integers(1, 5),
)
def test_never_nan_on_random_input(samples, harmonics):
    pred = harmonic(harmonics=harmonics, min_cycles=1, blend_s=0.0)
    leads = np.array([0, 1, LEAD, 60, 500])
    for z in samples:
        pred.update(z)
        assert np.isfinite(pred.forecast(leads)).all()


def test_never_nan_through_a_long_marker_loss():
    pred = harmonic()
    for z in 6.0 * np.sin(2 * np.pi * times(30.0) / 4.0):
        pred.update(float(z))
    for _ in range(round(600.0 / TS)):
        pred.update(None)
    assert np.isfinite(pred.forecast(np.array([0, 60]))).all()
    assert np.isfinite(pred.covariance).all()


def test_lifecycle_zeros_hold_and_reset():
    leads = np.array([0, 1, LEAD, 60])
    pred = harmonic()
    for z in (None, math.nan, math.inf):
        pred.update(z)
        assert not pred.ready
        np.testing.assert_array_equal(pred.forecast(leads), np.zeros(4))
    pred.update(2.5)
    assert pred.ready
    np.testing.assert_array_equal(pred.forecast(leads), np.full(4, 2.5))
    samples = list(noisy(lujan_breathing(30.0, seed=3), 4))
    first = forecasts(pred, samples, leads)
    pred.reset()
    assert not pred.ready and not pred.frequency_known
    np.testing.assert_array_equal(
        forecasts(pred, samples, leads), forecasts(harmonic(), samples, leads)
    )
    assert not np.array_equal(first, forecasts(harmonic(), samples, leads))


def test_non_finite_samples_are_marker_loss():
    samples: list[float | None] = list(noisy(lujan_breathing(30.0, seed=5), 6))
    with_none = samples.copy()
    for k in range(1200, 1230):
        samples[k] = math.nan if k % 2 else -math.inf
        with_none[k] = None
    leads = np.arange(0, 40, 3)
    np.testing.assert_array_equal(
        forecasts(harmonic(), samples, leads), forecasts(harmonic(), with_none, leads)
    )


def test_innovation_and_mahalanobis():
    pred = harmonic()
    pred.update(1.0)
    assert math.isnan(pred.innovation_mm) and math.isnan(pred.mahalanobis)
    for z in 6.0 * np.sin(2 * np.pi * times(30.0) / 4.0):
        pred.update(float(z))
    assert abs(pred.innovation_mm) < 0.01 and pred.mahalanobis < 1.0
    pred.update(None)
    assert math.isnan(pred.innovation_mm)


# --- the filter's pure functions ----------------------------------------------------------


def _transition(x: np.ndarray, omega_mean: float = 0.0, rho: float = 1.0) -> np.ndarray:
    return ekf_predict(x, np.eye(len(x)), np.zeros((len(x), len(x))), TS, omega_mean, rho)[0]


def test_ekf_jacobian_matches_finite_differences():
    rng = np.random.default_rng(8)
    x = np.concatenate(([1.0, 2 * np.pi * 0.27], rng.normal(0, 3, 6)))
    p = np.eye(len(x))
    omega_mean, rho = 2 * np.pi * 0.25, 0.9
    x_new, p_new = ekf_predict(x, p, np.zeros_like(p), TS, omega_mean, rho)
    assert x_new[1] == pytest.approx(omega_mean + rho * (x[1] - omega_mean))
    jac = np.empty((len(x), len(x)))
    for j in range(len(x)):
        dx = np.zeros(len(x))
        dx[j] = 1e-6
        plus, minus = (_transition(x + d, omega_mean, rho) for d in (dx, -dx))
        jac[:, j] = (plus - minus) / 2e-6
    np.testing.assert_allclose(p_new, jac @ jac.T, atol=1e-7)


def test_kf_update_is_the_textbook_update():
    rng = np.random.default_rng(9)
    a = rng.normal(size=(6, 6))
    p = a @ a.T + np.eye(6)
    x, h, r, z = rng.normal(size=6), measurement_vector(2), 0.04, 1.7
    x_new, p_new, innovation, s = kf_update(x, p, z, h, r)
    gain = p @ h / (h @ p @ h + r)
    np.testing.assert_allclose(x_new, x + gain * (z - h @ x))
    np.testing.assert_allclose(p_new, (np.eye(6) - np.outer(gain, h)) @ p, atol=1e-12)
    assert innovation == pytest.approx(z - h @ x) and s == pytest.approx(h @ p @ h + r)
    np.testing.assert_array_equal(p_new, p_new.T)


def test_forecast_function_matches_repeated_prediction():
    rng = np.random.default_rng(10)
    x = np.concatenate(([0.5, 2 * np.pi * 0.3], rng.normal(0, 3, 6)))
    leads = np.array([0, 1, 7, 60])
    expected, step = [], x
    for k in range(61):
        if k in leads:
            expected.append(measurement_vector(3) @ step)
        step = _transition(step)
    np.testing.assert_allclose(harmonic_forecast(x, TS, leads), expected, atol=1e-9)


def test_process_noise_scales_harmonics_by_order():
    q = np.diag(process_noise(HarmonicParams(harmonics=3, harmonic_noise_mm_rt_s=1.2), TS))
    np.testing.assert_allclose(q[2:], TS * 1.44 / np.repeat([1, 4, 9], 2))


def test_frequency_deviation_is_stationary():
    params = HarmonicParams(frequency_deviation_hz=0.04, frequency_time_constant_s=3.0)
    rho = frequency_reversion(params, TS)
    assert rho == pytest.approx(math.exp(-TS / 3.0))
    q = process_noise(params, TS)[1, 1]
    assert q / (1 - rho**2) == pytest.approx((2 * np.pi * 0.04) ** 2)


# --- parameters ---------------------------------------------------------------------------


def _with(overrides: dict) -> object:
    return PROFILE.model_copy(update={"predictors": {"harmonic": overrides}})


def test_build_reads_profile_overrides():
    pred = make_predictor("harmonic", _with({"harmonics": 3, "measurement_noise_mm": 1}))
    assert isinstance(pred, HarmonicPredictor)
    assert pred.params.harmonics == 3 and pred.params.measurement_noise_mm == 1.0
    assert pred.ts_s == PROFILE.ts_s
    assert make_predictor("harmonic", PROFILE).params == HarmonicParams()


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"bad": 1}, "predictors.harmonic.bad"),
        ({"harmonics": 0}, "harmonics"),
        ({"harmonics": 2.5}, "predictors.harmonic.harmonics"),
        ({"measurement_noise_mm": 0.0}, "measurement_noise_mm"),
        ({"frequency_deviation_hz": -1.0}, "frequency_deviation_hz"),
        ({"frequency_time_constant_s": 0.0}, "frequency_time_constant_s"),
        ({"min_frequency_hz": 0.3, "max_frequency_hz": 0.2}, "max_frequency_hz"),
        ({"min_cycles": 4, "frequency_cycles": 3}, "min_cycles"),
        ({"hysteresis": 1.5}, "hysteresis"),
        ({"relock_fraction": 0.0}, "relock_fraction"),
        ({"blend_s": -0.1}, "blend_s"),
    ],
)
def test_bad_overrides_name_the_field(overrides, field):
    with pytest.raises(ProfileError, match=field):
        make_predictor("harmonic", _with(overrides))


@pytest.mark.parametrize("field", ["harmonics", "frequency_cycles", "min_cycles"])
def test_counts_must_be_integers(field):
    with pytest.raises(ValueError, match=field):
        HarmonicParams(**{field: 2.5})


def test_rejects_bad_sample_time():
    with pytest.raises(ValueError, match="ts_s"):
        HarmonicPredictor(HarmonicParams(), 0.0)


# --- against cv-kalman, and cost ----------------------------------------------------------


@pytest.mark.parametrize(("n", "seed"), [(2, 11), (3, 12)])
def test_beats_cv_kalman_on_irregular_breathing(n, seed):
    truth = lujan_breathing(150.0, seed=seed, n=n)
    samples = list(noisy(truth, seed + 100))
    ours = predictor_rmse(harmonic(), samples, truth)
    cv = predictor_rmse(make_predictor("cv-kalman", PROFILE), samples, truth)
    assert ours < 0.6 * cv
    assert ours < 0.45
