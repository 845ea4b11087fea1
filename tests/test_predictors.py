"""Target-motion predictors: CV Kalman (checked against filterpy) and hold, and the registry."""

from __future__ import annotations

import math
import tomllib
import typing
from pathlib import Path

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from control_core.predictors import PREDICTORS, Predictor, make_predictor
from control_core.predictors.cv_kalman import INITIAL_VELOCITY_STD_MM_S, CvKalmanPredictor
from control_core.predictors.hold import HoldPredictor
from control_core.profile import CvKalman, PredictorName, Profile, parse_profile
from control_core.signals.scenarios import builtin_scenario

TS = 0.02
PARAMS = CvKalman(accel_noise_mm_s2=30.0, measurement_noise_mm=0.1)
LEADS = np.array([0, 1, 10, 28])


def _profile(name: str = "elekta-precise-clinical") -> Profile:
    path = Path(__file__).resolve().parents[1] / "profiles" / f"{name}.toml"
    return parse_profile(tomllib.loads(path.read_text()), str(path))


def _ramp(n: int, z0: float, v: float) -> np.ndarray:
    return z0 + v * TS * np.arange(n)


# --- reference: filterpy's general Kalman filter, set up as the class docstring says ---


def _filterpy_cv(z0: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, TS], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.Q = Q_discrete_white_noise(2, TS, PARAMS.accel_noise_mm_s2**2)
    kf.R = np.array([[PARAMS.measurement_noise_mm**2]])
    kf.x = np.array([[z0], [0.0]])
    kf.P = np.diag([PARAMS.measurement_noise_mm**2, INITIAL_VELOCITY_STD_MM_S**2])
    return kf


def test_agrees_with_filterpy():
    rng = np.random.default_rng(1)
    n = 600
    z = 10.0 * np.sin(2 * np.pi * TS * np.arange(n) / 4.0) + rng.normal(0, 0.1, n)
    gaps = (np.arange(n) % 97) > 85
    pred = CvKalmanPredictor(PARAMS, TS)
    kf = _filterpy_cv(z[0])
    pred.update(float(z[0]))
    for k in range(1, n):
        kf.predict()
        if gaps[k]:
            pred.update(None)
            assert math.isnan(pred.innovation_mm) and math.isnan(pred.mahalanobis)
        else:
            kf.update(z[k])
            pred.update(float(z[k]))
            assert pred.innovation_mm == pytest.approx(kf.y[0, 0], abs=1e-9)
            assert pred.mahalanobis == pytest.approx(abs(kf.y[0, 0]) / math.sqrt(kf.S[0, 0]))
        x = kf.x[:, 0]
        np.testing.assert_allclose([pred.position_mm, pred.velocity_mm_s], x, atol=1e-9)
        np.testing.assert_allclose(pred.covariance, kf.P, atol=1e-9)
        np.testing.assert_allclose(pred.forecast(LEADS), x[0] + LEADS * TS * x[1], atol=1e-9)


def test_converges_exactly_to_a_ramp():
    pred = CvKalmanPredictor(PARAMS, TS)
    z = _ramp(250, -3.0, 7.5)
    for zk in z:
        pred.update(float(zk))
    truth = z[-1] + 7.5 * TS * LEADS
    assert np.max(np.abs(pred.forecast(LEADS) - truth)) < 1e-3
    assert pred.velocity_mm_s == pytest.approx(7.5, abs=1e-3)


def test_first_sample_initialises_position_with_zero_velocity():
    pred = CvKalmanPredictor(PARAMS, TS)
    assert not pred.ready
    np.testing.assert_array_equal(pred.forecast(LEADS), np.zeros(4))
    pred.update(4.2)
    assert pred.ready
    assert math.isnan(pred.innovation_mm)
    np.testing.assert_array_equal(pred.forecast(LEADS), np.full(4, 4.2))


@pytest.mark.parametrize("v", [-12.0, 3.0, 15.0])
def test_velocity_estimate_unbiased_on_noisy_ramps(v):
    rng = np.random.default_rng(7)
    runs, n = 150, 200
    errors = np.empty(runs)
    for i in range(runs):
        pred = CvKalmanPredictor(PARAMS, TS)
        for zk in _ramp(n, 5.0, v) + rng.normal(0, PARAMS.measurement_noise_mm, n):
            pred.update(float(zk))
        errors[i] = pred.velocity_mm_s - v
    standard_error = errors.std(ddof=1) / math.sqrt(runs)
    assert abs(errors.mean()) < 4 * standard_error


def test_gap_predicts_through_and_never_pulls_toward_zero():
    pred = CvKalmanPredictor(PARAMS, TS)
    z = _ramp(300, 30.0, -4.0)
    for zk in z[:200]:
        pred.update(float(zk))
    for k in range(200, 260):
        pred.update(None)
        assert pred.position_mm == pytest.approx(z[k], abs=1e-3)
        assert pred.velocity_mm_s == pytest.approx(-4.0, abs=1e-3)
        assert math.isnan(pred.innovation_mm)
    for k in range(260, 300):
        pred.update(float(z[k]))
        assert abs(pred.innovation_mm) < 1e-3
    assert pred.position_mm == pytest.approx(z[-1], abs=1e-3)


def test_none_before_first_sample_keeps_it_unready():
    pred = CvKalmanPredictor(PARAMS, TS)
    for _ in range(5):
        pred.update(None)
    assert not pred.ready
    pred.update(2.0)
    pred.update(2.0)
    assert pred.position_mm == pytest.approx(2.0)


def test_non_finite_sample_counts_as_none():
    pred = CvKalmanPredictor(PARAMS, TS)
    for zk in _ramp(100, 1.0, 2.0):
        pred.update(float(zk))
    before = pred.forecast(np.array([1]))[0]
    pred.update(math.nan)
    assert pred.position_mm == pytest.approx(before, abs=1e-12)
    assert math.isnan(pred.innovation_mm)


def test_lead_zero_is_filtered_position_and_forecast_is_linear():
    rng = np.random.default_rng(3)
    pred = CvKalmanPredictor(PARAMS, TS)
    for zk in _ramp(100, 0.0, 5.0) + rng.normal(0, 0.1, 100):
        pred.update(float(zk))
    leads = np.arange(40)
    out = pred.forecast(leads)
    assert out.shape == (40,)
    assert out[0] == pred.position_mm
    np.testing.assert_allclose(out, pred.position_mm + leads * TS * pred.velocity_mm_s, atol=1e-12)


def test_mahalanobis_flags_an_outlier():
    rng = np.random.default_rng(5)
    pred = CvKalmanPredictor(PARAMS, TS)
    for zk in _ramp(200, 0.0, 3.0) + rng.normal(0, 0.1, 200):
        pred.update(float(zk))
        assert pred.mahalanobis < 5 or math.isnan(pred.mahalanobis)
    pred.update(pred.forecast(np.array([1]))[0] + 5.0)
    assert pred.mahalanobis > 10


def test_reset_forgets():
    pred = CvKalmanPredictor(PARAMS, TS)
    for zk in _ramp(50, 3.0, 2.0):
        pred.update(float(zk))
    pred.reset()
    assert not pred.ready
    np.testing.assert_array_equal(pred.forecast(LEADS), np.zeros(4))
    fresh = CvKalmanPredictor(PARAMS, TS)
    for p in (pred, fresh):
        for zk in _ramp(20, -1.0, 1.0):
            p.update(float(zk))
    np.testing.assert_array_equal(pred.forecast(LEADS), fresh.forecast(LEADS))


def test_hold_predictor_holds_last_valid_sample():
    pred = HoldPredictor()
    np.testing.assert_array_equal(pred.forecast(LEADS), np.zeros(4))
    pred.update(None)
    assert not pred.ready
    pred.update(1.5)
    pred.update(None)
    pred.update(math.nan)
    assert pred.ready
    np.testing.assert_array_equal(pred.forecast(LEADS), np.full(4, 1.5))
    pred.reset()
    assert not pred.ready
    np.testing.assert_array_equal(pred.forecast(LEADS), np.zeros(4))


@pytest.mark.parametrize("name", PREDICTORS)
def test_make_predictor_builds_every_known_name(name):
    pred = make_predictor(name, _profile())
    assert isinstance(pred, Predictor)
    pred.update(1.0)
    assert pred.ready


@pytest.mark.parametrize("name", PREDICTORS)
def test_forecast_at_one_lead_is_the_array_forecast(name):
    """On breathing with marker loss: before the first sample, through short and long gaps,
    while ridge or harmonic still hold, during auto's crossfades and past ``max_lead``."""
    profile = _profile()
    trajectory = builtin_scenario("breath-marker-loss", profile.ts_s, seed=2)
    samples = trajectory.target_mm[:2500, 1]
    seen = trajectory.valid[:2500].copy()
    seen[1500:1700] = False  # 4 s: longer than the linear predictors' max_gap_s, they hold
    pred = make_predictor(name, profile)
    leads = [0, 1, 22, 60, 100]
    assert pred.forecast_at(22) == 0.0
    crossfading = 0
    for z, visible in zip(samples, seen, strict=True):
        pred.update(float(z) if visible else None)
        expected = pred.forecast(np.array(leads))
        got = [pred.forecast_at(lead) for lead in leads]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        crossfading += getattr(pred, "crossfade_weight", 1.0) < 1.0
    if name == "auto":
        assert crossfading > 0  # the crossfade was checked too


def test_make_predictor_uses_profile_values():
    profile = _profile()
    pred = make_predictor("cv-kalman", profile)
    assert isinstance(pred, CvKalmanPredictor)
    assert pred.params == profile.cv_kalman
    assert pred.ts_s == profile.ts_s


def test_make_predictor_rejects_unknown_name():
    with pytest.raises(ValueError, match=r"'fuzzy-logic'.*known: .*cv-kalman"):
        make_predictor("fuzzy-logic", _profile())


def test_tuning_names_every_registered_predictor():
    assert typing.get_args(PredictorName) == PREDICTORS
