"""Target-motion predictors: CV Kalman (filterpy) and hold, and the registry."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise

from control_core.predictors import PREDICTORS, Predictor, make_predictor
from control_core.predictors.cv_kalman import INITIAL_VELOCITY_STD_MM_S, CvKalmanPredictor
from control_core.predictors.hold import HoldPredictor
from control_core.profile import CvKalman, Profile, parse_profile

TS = 0.02
PARAMS = CvKalman(accel_noise_mm_s2=30.0, measurement_noise_mm=0.1)
LEADS = np.array([0, 1, 10, 28])


def _profile(name: str = "elekta-precise-clinical") -> Profile:
    path = Path(__file__).resolve().parents[1] / "profiles" / f"{name}.toml"
    return parse_profile(tomllib.loads(path.read_text()), str(path))


def _ramp(n: int, z0: float, v: float) -> np.ndarray:
    return z0 + v * TS * np.arange(n)


# --- pure-function reference: the same KF equations, written independently of filterpy ---


def _kf_predict(x, p, f, q):
    return f @ x, f @ p @ f.T + q


def _kf_update(x, p, z, h, r):
    s = h @ p @ h.T + r
    k = p @ h.T / s
    innovation = z - (h @ x)[0]
    x = x + k[:, 0] * innovation
    p = (np.eye(2) - k @ h) @ p
    return x, p, innovation, abs(innovation) / math.sqrt(s[0, 0])


def test_agrees_with_pure_function_kf():
    rng = np.random.default_rng(1)
    n = 600
    z = 10.0 * np.sin(2 * np.pi * TS * np.arange(n) / 4.0) + rng.normal(0, 0.1, n)
    gaps = (np.arange(n) % 97) > 85
    f = np.array([[1.0, TS], [0.0, 1.0]])
    q = Q_discrete_white_noise(2, TS, PARAMS.accel_noise_mm_s2**2)
    h = np.array([[1.0, 0.0]])
    r = np.array([[PARAMS.measurement_noise_mm**2]])
    pred = CvKalmanPredictor(PARAMS, TS)
    x = np.array([z[0], 0.0])
    p = np.diag([r[0, 0], INITIAL_VELOCITY_STD_MM_S**2])
    pred.update(float(z[0]))
    for k in range(1, n):
        x, p = _kf_predict(x, p, f, q)
        if gaps[k]:
            pred.update(None)
            assert math.isnan(pred.innovation_mm) and math.isnan(pred.mahalanobis)
        else:
            x, p, innovation, d = _kf_update(x, p, z[k], h, r)
            pred.update(float(z[k]))
            assert pred.innovation_mm == pytest.approx(innovation, abs=1e-9)
            assert pred.mahalanobis == pytest.approx(d, abs=1e-9)
        np.testing.assert_allclose([pred.position_mm, pred.velocity_mm_s], x, atol=1e-9)
        np.testing.assert_allclose(pred.covariance, p, atol=1e-9)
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


def test_make_predictor_uses_profile_values():
    profile = _profile()
    pred = make_predictor("cv-kalman", profile)
    assert isinstance(pred, CvKalmanPredictor)
    assert pred.params == profile.cv_kalman
    assert pred.ts_s == profile.ts_s


def test_make_predictor_rejects_unknown_name():
    with pytest.raises(ValueError, match=r"'fuzzy-logic'.*known: .*cv-kalman"):
        make_predictor("fuzzy-logic", _profile())
