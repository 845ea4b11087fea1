"""The wavelet-based multiscale LMS predictor ("wlms")."""

from __future__ import annotations

import breathing_signals as bs
import numpy as np
import pytest

from control_core.predictors import make_predictor
from control_core.predictors.nlms import LmsPredictor
from control_core.predictors.wlms import WlmsParams, haar_features
from control_core.profile import ProfileError


def _wlms(**changes) -> LmsPredictor:
    params = WlmsParams(**changes)
    return LmsPredictor(haar_features(params.scales, params.coefficients), params, bs.TS)


def _a_trous(x: np.ndarray, scales: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Causal a-trous Haar transform by its recursion: details W_1..W_J and continuum c_J,
    valid from index 2^J - 1 on."""
    c, details = x.copy(), []
    for j in range(scales):
        smoother = c.copy()
        smoother[2**j :] = 0.5 * (c[2**j :] + c[: -(2**j)])
        details.append(c - smoother)
        c = smoother
    return details, c


def test_features_are_the_a_trous_coefficients():
    scales, coefficients = 4, 3
    features = haar_features(scales, coefficients)
    n = features.shape[1]
    assert features.shape == ((scales + 1) * coefficients, (coefficients + 1) * 2**scales)
    np.testing.assert_allclose(features.sum(axis=1), 0.0, atol=1e-15)
    x = np.random.default_rng(0).normal(size=n)
    details, smooth = _a_trous(x, scales)
    latest = n - 1
    expected = [
        details[j][latest - i * 2 ** (j + 1)] for j in range(scales) for i in range(coefficients)
    ]
    expected += [
        smooth[latest - i * 2**scales] - smooth[latest] for i in range(1, coefficients + 1)
    ]
    np.testing.assert_allclose(features @ x, expected, atol=1e-12)
    assert sum(d[latest] for d in details) + smooth[latest] == pytest.approx(x[latest])


def test_pure_sinusoid_converges():
    truth = bs.sinusoid(60.0)
    assert bs.relative_rmse(_wlms(), truth, truth) < 0.01
    assert bs.relative_rmse(_wlms(), bs.with_noise(truth, seed=1), truth) < 0.1


def test_two_sinusoids():
    truth = bs.two_sinusoids(60.0)
    assert bs.relative_rmse(_wlms(), truth, truth) < 0.2
    assert bs.relative_rmse(_wlms(), bs.with_noise(truth, seed=2), truth) < 0.25


@pytest.mark.parametrize(("seed", "n", "period_s"), [(0, 2, 3.5), (1, 3, 4.0)])
def test_irregular_breathing_beats_cv_kalman(seed, n, period_s):
    truth = bs.irregular_breathing(120.0, seed, period_s=period_s, n=n)
    measured = bs.with_noise(truth, seed + 100)
    wlms = bs.relative_rmse(_wlms(), measured, truth)
    kalman = bs.relative_rmse(make_predictor("cv-kalman", bs.shipped_profile()), measured, truth)
    assert wlms < 0.42
    assert wlms < 0.6 * kalman


def test_frequent_marker_loss_stays_useful():
    truth = bs.irregular_breathing(120.0, seed=1, n=3)
    measured, valid = bs.with_noise(truth, seed=101), bs.dropouts(len(truth), seed=1)
    assert bs.relative_rmse(_wlms(), measured, truth, valid=valid) < 0.8


@pytest.mark.parametrize("gap_s", [0.5, 2.0])
def test_marker_loss_is_predicted_through_without_jumps(gap_s):
    start, end, normal = bs.gap_jumps(_wlms, bs.sinusoid(60.0), 40.0, gap_s)
    assert start < 0.4
    assert end < 0.4
    assert normal < 2.5


def test_long_marker_loss_holds_then_recovers():
    assert bs.check_long_gap(_wlms, WlmsParams().max_gap_s) < 0.02


def test_lifecycle():
    bs.check_lifecycle(_wlms)


def test_non_finite_sample_is_marker_loss():
    bs.check_non_finite_is_none(_wlms)


def test_serves_any_lead():
    bs.check_leads(_wlms, WlmsParams().max_lead)


def test_baseline_offset_does_not_matter():
    bs.check_offset_invariance(_wlms)


def test_built_from_the_profile():
    profile = bs.shipped_profile()
    pred = make_predictor("wlms", profile)
    assert isinstance(pred, LmsPredictor)
    assert pred.params == WlmsParams()
    tuned = profile.model_copy(update={"predictors": {"wlms": {"scales": 4, "step": 0.1}}})
    assert make_predictor("wlms", tuned).params == WlmsParams(scales=4, step=0.1)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"bad": 1}, r"predictors\.wlms\.bad: unknown parameter"),
        ({"scales": 0}, r"predictors\.wlms: scales must be in 1 \.\. 8"),
        ({"coefficients": 33}, r"predictors\.wlms: coefficients must be in 1 \.\. 32"),
        ({"step": 0.0}, r"predictors\.wlms: step must be in \(0, 2\)"),
        ({"max_gap_s": -1.0}, r"predictors\.wlms: max_gap_s must be > 0"),
    ],
)
def test_bad_profile_overrides_name_the_field(overrides, message):
    profile = bs.shipped_profile().model_copy(update={"predictors": {"wlms": overrides}})
    with pytest.raises(ProfileError, match=message):
        make_predictor("wlms", profile)
