"""The normalised LMS predictor ("nlms") and the LMS learner it shares with "wlms"."""

from __future__ import annotations

import breathing_signals as bs
import numpy as np
import pytest

from control_core.predictors import make_predictor
from control_core.predictors.history import binned_lags
from control_core.predictors.nlms import LmsPredictor, NlmsParams
from control_core.profile import ProfileError


def _nlms(**changes) -> LmsPredictor:
    params = NlmsParams(**changes)
    return LmsPredictor(binned_lags(params, bs.TS), params, bs.TS)


def test_pure_sinusoid_converges():
    truth = bs.sinusoid(60.0)
    assert bs.relative_rmse(_nlms(), truth, truth) < 0.005
    assert bs.relative_rmse(_nlms(), bs.with_noise(truth, seed=1), truth) < 0.1


def test_two_sinusoids():
    truth = bs.two_sinusoids(120.0)
    assert bs.relative_rmse(_nlms(), truth, truth) < 0.3
    assert bs.relative_rmse(_nlms(), bs.with_noise(truth, seed=2), truth) < 0.3


@pytest.mark.parametrize(("seed", "n", "period_s"), [(0, 2, 3.5), (1, 3, 4.0)])
def test_irregular_breathing_beats_cv_kalman(seed, n, period_s):
    truth = bs.irregular_breathing(120.0, seed, period_s=period_s, n=n)
    measured = bs.with_noise(truth, seed + 100)
    nlms = bs.relative_rmse(_nlms(), measured, truth)
    kalman = bs.relative_rmse(make_predictor("cv-kalman", bs.shipped_profile()), measured, truth)
    assert nlms < 0.5
    assert nlms < 0.7 * kalman


def test_step_trades_convergence_for_noise():
    truth = bs.sinusoid(30.0)
    slow, fast = (bs.relative_rmse(_nlms(step=step), truth, truth) for step in (0.003, 0.3))
    assert fast < 0.01 < slow


@pytest.mark.parametrize("gap_s", [0.5, 2.0])
def test_marker_loss_is_predicted_through_without_jumps(gap_s):
    start, end, normal = bs.gap_jumps(_nlms, bs.sinusoid(60.0), 40.0, gap_s)
    assert start < 0.05
    assert end < 0.7
    assert normal < 1.5


def test_long_marker_loss_holds_then_recovers():
    assert bs.check_long_gap(_nlms, NlmsParams().max_gap_s) < 0.02


def test_each_lead_learns_only_from_real_pairs():
    truth = bs.sinusoid(60.0, period_s=3.0)
    pred = _nlms()
    bs.run_forecasts(pred, truth[:1500], np.array([1]))
    n_window = pred.window_samples
    bs.run_forecasts(pred, [None] * 50 + list(truth[1550 : 1550 + n_window]), np.array([1]))
    before = pred.weights
    for lead in range(1, 5):
        pred.update(float(truth[1549 + n_window + lead]))
        after = pred.weights
        changed = np.flatnonzero(np.any(after != before, axis=1))
        np.testing.assert_array_equal(changed, np.arange(1, lead + 1))
        before = after


def test_lifecycle():
    bs.check_lifecycle(_nlms)


def test_non_finite_sample_is_marker_loss():
    bs.check_non_finite_is_none(_nlms)


def test_serves_any_lead():
    bs.check_leads(_nlms, NlmsParams().max_lead)


def test_baseline_offset_does_not_matter():
    bs.check_offset_invariance(_nlms)


def test_flat_signal_stays_finite():
    pred = _nlms()
    forecasts = bs.run_forecasts(pred, np.full(1000, 4.0), np.array([0, 22, 60]))
    np.testing.assert_array_equal(forecasts, np.full_like(forecasts, 4.0))


def test_built_from_the_profile():
    profile = bs.shipped_profile()
    pred = make_predictor("nlms", profile)
    assert isinstance(pred, LmsPredictor)
    assert pred.params == NlmsParams()
    tuned = profile.model_copy(update={"predictors": {"nlms": {"step": 0.1, "taps": 10}}})
    assert make_predictor("nlms", tuned).params == NlmsParams(step=0.1, taps=10)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"bad": 1}, r"predictors\.nlms\.bad: unknown parameter"),
        ({"step": "big"}, r"predictors\.nlms\.step: expected float"),
        ({"step": 2.0}, r"predictors\.nlms: step must be in \(0, 2\)"),
        ({"epsilon": -0.1}, r"predictors\.nlms: epsilon must be >= 0"),
        ({"power_memory_s": 0.0}, r"predictors\.nlms: power_memory_s must be > 0"),
        ({"taps": 101}, r"predictors\.nlms: taps must be in 2 \.\. 100"),
        ({"max_lead": 501}, r"predictors\.nlms: max_lead must be in 1 \.\. 500"),
    ],
)
def test_bad_profile_overrides_name_the_field(overrides, message):
    profile = bs.shipped_profile().model_copy(update={"predictors": {"nlms": overrides}})
    with pytest.raises(ProfileError, match=message):
        make_predictor("nlms", profile)
