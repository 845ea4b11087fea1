"""The online ridge-regression predictor ("ridge")."""

from __future__ import annotations

import breathing_signals as bs
import numpy as np
import pytest

from control_core.predictors import make_predictor
from control_core.predictors.ridge import RidgeParams, RidgePredictor
from control_core.profile import ProfileError


def _ridge(**changes) -> RidgePredictor:
    return RidgePredictor(RidgeParams(**changes), bs.TS)


def test_pure_sinusoid_is_predicted_exactly():
    truth = bs.sinusoid(60.0)
    assert bs.relative_rmse(_ridge(), truth, truth) < 0.02
    pred = _ridge()
    forecasts = bs.run_forecasts(pred, truth[:2500], np.arange(61))
    np.testing.assert_allclose(forecasts[-1], truth[2499:2560], atol=1e-3)


def test_sinusoid_with_tracker_noise():
    truth = bs.sinusoid(60.0)
    assert bs.relative_rmse(_ridge(), bs.with_noise(truth, seed=1), truth) < 0.02


def test_two_sinusoids():
    truth = bs.two_sinusoids(60.0)
    assert bs.relative_rmse(_ridge(), truth, truth) < 0.02
    assert bs.relative_rmse(_ridge(), bs.with_noise(truth, seed=2), truth) < 0.02


@pytest.mark.parametrize(("seed", "n", "period_s"), [(0, 2, 3.5), (1, 3, 4.0)])
def test_irregular_breathing_beats_cv_kalman(seed, n, period_s):
    truth = bs.irregular_breathing(120.0, seed, period_s=period_s, n=n)
    measured = bs.with_noise(truth, seed + 100)
    ridge = bs.relative_rmse(_ridge(), measured, truth)
    kalman = bs.relative_rmse(make_predictor("cv-kalman", bs.shipped_profile()), measured, truth)
    assert ridge < 0.35
    assert ridge < 0.55 * kalman


def test_frequent_marker_loss_stays_useful():
    truth = bs.irregular_breathing(120.0, seed=1, n=3)
    measured, valid = bs.with_noise(truth, seed=101), bs.dropouts(len(truth), seed=1)
    score = bs.relative_rmse(_ridge(), measured, truth, valid=valid)
    kalman = bs.relative_rmse(
        make_predictor("cv-kalman", bs.shipped_profile()), measured, truth, valid=valid
    )
    assert score < 0.7
    assert score < 0.5 * kalman


@pytest.mark.parametrize("gap_s", [0.5, 2.0])
def test_marker_loss_is_predicted_through_without_jumps(gap_s):
    start, end, normal = bs.gap_jumps(_ridge, bs.sinusoid(60.0), 40.0, gap_s)
    assert start < 0.02
    assert end < 0.1
    assert normal < 0.05


def test_irregular_breathing_through_marker_loss():
    start, end, normal = bs.gap_jumps(_ridge, bs.irregular_breathing(60.0, seed=0), 40.0, 1.0)
    assert start < normal < 1.5
    assert end < 0.3


def test_long_marker_loss_holds_then_recovers():
    assert bs.check_long_gap(_ridge, RidgeParams().max_gap_s) < 0.02


def test_never_learns_from_imputed_samples():
    truth = bs.sinusoid(60.0, period_s=3.0)
    pred = _ridge(refit_interval=1)
    bs.run_forecasts(pred, truth[:1500], np.array([1]))
    before = pred.weights
    n_window, max_lead = pred.window_samples, pred.params.max_lead
    samples = [None] * 50 + list(truth[1550 : 1550 + n_window + max_lead - 1])
    bs.run_forecasts(pred, samples, np.array([1]))
    np.testing.assert_array_equal(pred.weights, before)
    pred.update(float(truth[1550 + n_window + max_lead - 1]))
    assert not np.array_equal(pred.weights, before)


def test_holds_until_warm():
    pred = _ridge(warmup_s=5.0)
    truth = bs.sinusoid(12.0)
    forecasts = bs.run_forecasts(pred, truth, np.array([22]))
    n_window, max_lead = pred.window_samples, pred.params.max_lead
    first_fit = n_window + max_lead + round(5.0 / bs.TS) - 2  # the tick of the 250th pair
    np.testing.assert_array_equal(forecasts[:first_fit, 0], truth[:first_fit])
    np.testing.assert_allclose(forecasts[first_fit:-22, 0], truth[first_fit + 22 :], atol=0.01)


def test_lifecycle():
    bs.check_lifecycle(_ridge)


def test_non_finite_sample_is_marker_loss():
    bs.check_non_finite_is_none(_ridge)


def test_serves_any_lead():
    bs.check_leads(_ridge, RidgeParams().max_lead)


def test_baseline_offset_does_not_matter():
    bs.check_offset_invariance(_ridge)


def test_built_from_the_profile():
    profile = bs.shipped_profile()
    pred = make_predictor("ridge", profile)
    assert isinstance(pred, RidgePredictor)
    assert pred.params == RidgeParams()
    tuned = profile.model_copy(update={"predictors": {"ridge": {"taps": 8, "memory_s": 30}}})
    assert make_predictor("ridge", tuned).params == RidgeParams(taps=8, memory_s=30.0)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"bad": 1}, r"predictors\.ridge\.bad: unknown parameter"),
        ({"taps": 2.5}, r"predictors\.ridge\.taps: expected int"),
        ({"taps": 1}, r"predictors\.ridge: taps must be in 2 \.\. 100"),
        ({"memory_s": 0.0}, r"predictors\.ridge: memory_s must be > 0"),
        ({"regularisation": 0.0}, r"predictors\.ridge: regularisation must be in \(0, 1\]"),
        ({"refit_interval": 0}, r"predictors\.ridge: refit_interval must be >= 1"),
        ({"warmup_s": -1.0}, r"predictors\.ridge: warmup_s must be >= 0"),
        ({"span_s": 0.0}, r"predictors\.ridge: span_s must be > 0"),
        ({"max_lead": 0}, r"predictors\.ridge: max_lead must be in 1 \.\. 500"),
        ({"max_gap_s": 0.0}, r"predictors\.ridge: max_gap_s must be > 0"),
    ],
)
def test_bad_profile_overrides_name_the_field(overrides, message):
    profile = bs.shipped_profile().model_copy(update={"predictors": {"ridge": overrides}})
    with pytest.raises(ProfileError, match=message):
        make_predictor("ridge", profile)
