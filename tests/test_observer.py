"""Couch observer: steady-state Kalman filter on the controller's linear model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from control_core.linear_model import DiscreteAxisModel, discretize
from control_core.observer import CouchObserver, steady_state_prior_covariance
from control_core.profile import Observer

TS = 0.02
K, T = 20.0, 0.1108
MODEL = discretize(K, T, TS)
PARAMS = Observer(measurement_noise_mm=0.05, velocity_noise_mm_s=2.0)


def _q(params: Observer) -> np.ndarray:
    return np.diag([0.0, params.velocity_noise_mm_s**2])


def _run(
    observer: CouchObserver,
    truth: DiscreteAxisModel,
    u: np.ndarray,
    rng=None,
    params: Observer | None = None,
    x0=(0.0, 0.0),
):
    """Simulate the truth from x0 (optionally with the modelled noise); return true and
    estimated states at every tick, shape (n, 2) each."""
    x = np.array(x0, dtype=float)
    true, est = np.empty((len(u), 2)), np.empty((len(u), 2))
    for k, uk in enumerate(u):
        noise = 0.0 if rng is None else rng.normal(0, params.measurement_noise_mm)
        true[k] = x
        est[k] = observer.update(float(x[0] + noise), float(uk))
        x = truth.a @ x + truth.b * uk
        if rng is not None:
            x[1] += rng.normal(0, params.velocity_noise_mm_s)
    return true, est


@pytest.mark.parametrize(
    "params", [PARAMS, Observer(measurement_noise_mm=0.02, velocity_noise_mm_s=0.5)]
)
def test_gain_is_the_limit_of_a_filterpy_kalman_filter(params):
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.F = np.array(MODEL.a)
    kf.B = MODEL.b.reshape(2, 1)
    kf.H = MODEL.c.reshape(1, 2)
    kf.Q = _q(params)
    kf.R = np.array([[params.measurement_noise_mm**2]])
    kf.P = np.eye(2) * 100.0
    for _ in range(3000):
        kf.predict(u=0.0)
        kf.update(0.0)
    observer = CouchObserver(MODEL, params)
    np.testing.assert_allclose(observer.gain, kf.K[:, 0], rtol=0, atol=1e-8)
    kf.predict(u=0.0)
    np.testing.assert_allclose(steady_state_prior_covariance(MODEL, params), kf.P, atol=1e-8)


def test_unrolled_step_agrees_with_the_matrix_equations():
    observer = CouchObserver(MODEL, PARAMS)
    m = observer.gain
    rng = np.random.default_rng(2)
    x_prior = np.zeros(2)
    for _ in range(500):
        y, u = rng.normal(0, 10), rng.uniform(-2, 2)
        x_post = x_prior + m * (y - MODEL.c @ x_prior)
        np.testing.assert_allclose(observer.update(y, u), x_post, rtol=1e-12, atol=1e-12)
        x_prior = MODEL.a @ x_post + MODEL.b * u
        np.testing.assert_allclose(observer.prior, x_prior, rtol=1e-12, atol=1e-12)


def test_exact_model_and_noise_position_rmse_below_measurement_noise():
    rng = np.random.default_rng(11)
    n = 20000
    u = np.clip(np.cumsum(rng.normal(0, 0.05, n)), -2, 2)
    observer = CouchObserver(MODEL, PARAMS)
    true, est = _run(observer, MODEL, u, rng, PARAMS)
    err = (est - true)[200:]
    rmse = np.sqrt(np.mean(err**2, axis=0))
    # A-posteriori covariance of the steady-state filter: (I - M C) P.
    p = steady_state_prior_covariance(MODEL, PARAMS)
    p_post = (np.eye(2) - np.outer(observer.gain, MODEL.c)) @ p
    assert rmse[0] < PARAMS.measurement_noise_mm
    np.testing.assert_allclose(rmse, np.sqrt(np.diag(p_post)), rtol=0.05)
    assert abs(err[:, 1].mean()) < 0.1


def test_velocity_converges_on_a_ramp():
    """The couch already moves at 10 mm/s from 5 mm; the observer starts at rest at 0."""
    u = np.full(3000, 0.5)
    true, est = _run(CouchObserver(MODEL, PARAMS), MODEL, u, x0=(5.0, 10.0))
    assert np.abs(est[:5, 1] - true[:5, 1]).max() > 1.0
    np.testing.assert_allclose(est[50:], true[50:], atol=1e-9)
    rng = np.random.default_rng(4)
    observer = CouchObserver(MODEL, PARAMS)
    x = np.array([5.0, 10.0])
    v_err = np.empty(len(u))
    for k in range(len(u)):
        _, v = observer.update(float(x[0] + rng.normal(0, PARAMS.measurement_noise_mm)), 0.5)
        v_err[k] = v - x[1]
        x = MODEL.a @ x + MODEL.b * 0.5
    assert abs(v_err[50:].mean()) < 0.05
    assert v_err[50:].std() < 1.5


@pytest.mark.parametrize("gain_factor", [1.3, 0.7])
def test_velocity_tracks_truth_with_30_percent_gain_mismatch(gain_factor):
    """The truth's gain is 30 % off the model's. Without a disturbance state the observer keeps
    a bias of about 20 % of the velocity the model gets wrong: after a 0.5 s transient,
    |v_hat - v| <= 0.25 * 0.3 * K * max|u| and <= 10 % of the peak true velocity (measured:
    0.61 mm/s on a 13 / 7 mm/s ramp, 1.21 mm/s on a 26 / 14 mm/s peak sinusoid)."""
    truth = discretize(K * gain_factor, T, TS)
    t = TS * np.arange(600)
    u = np.where(t < 6.0, 0.5, np.sin(2 * np.pi * t / 3.0))
    true, est = _run(CouchObserver(MODEL, PARAMS), truth, u)
    for part in (slice(25, 300), slice(325, 600)):
        v_err = np.abs(est[part, 1] - true[part, 1]).max()
        assert v_err <= 0.25 * abs(gain_factor - 1) * K * np.abs(u[part]).max()
        assert v_err <= 0.10 * np.abs(true[part, 1]).max()
    ramp_bias = est[299, 1] - true[299, 1]
    assert ramp_bias == pytest.approx(-math.copysign(0.606, gain_factor - 1), abs=0.01)
    assert np.abs(est[25:, 0] - true[25:, 0]).max() < 0.02


def test_reset_sets_the_prior_at_rest():
    observer = CouchObserver(MODEL, PARAMS)
    for k in range(50):
        observer.update(0.1 * k, 0.3)
    observer.reset(position_mm=12.5)
    assert observer.prior == (12.5, 0.0)
    assert math.isnan(observer.innovation_mm)
    assert observer.update(12.5, 0.0) == (12.5, 0.0)


def test_innovation_and_mahalanobis():
    observer = CouchObserver(MODEL, PARAMS)
    observer.update(0.3, 0.0)
    assert observer.innovation_mm == pytest.approx(0.3)
    assert observer.mahalanobis == pytest.approx(0.3 / observer.innovation_std_mm)
    p = steady_state_prior_covariance(MODEL, PARAMS)
    assert observer.innovation_std_mm == pytest.approx(
        math.sqrt(p[0, 0] + PARAMS.measurement_noise_mm**2)
    )


def test_gain_is_read_only():
    observer = CouchObserver(MODEL, PARAMS)
    with pytest.raises(ValueError):
        observer.gain[0] = 1.0
