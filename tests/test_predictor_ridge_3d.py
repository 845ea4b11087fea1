"""The joint ridge predictor of every axis ("ridge-3d")."""

from __future__ import annotations

import breathing_signals as bs
import numpy as np
import pytest

from control_core.prediction_eval import evaluate, forecasts
from control_core.predictors import make_bank, make_predictor
from control_core.predictors.history import binned_lags
from control_core.predictors.ridge import RIDGE_FLOOR, RidgeParams
from control_core.predictors.ridge_3d import JointRidge
from control_core.profile import ProfileError
from control_core.signals.scenarios import builtin_scenario

PROFILE = bs.shipped_profile()


def _three_axes(duration_s: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """One irregular breathing rhythm on three axes (scales 0.15, 1, 0.45, the second
    axis 0.2 s ahead of the third): the truth and the samples, each axis with its own
    0.1 mm tracker noise (mm, (n, 3) each)."""
    shape = bs.irregular_breathing(duration_s + 0.2, seed)
    lag = round(0.2 / bs.TS)
    n = len(shape) - lag
    truth = np.column_stack([0.15 * shape[lag:], shape[lag:], 0.45 * shape[:n]])
    return truth, bs.with_noise(truth, seed + 50)


def test_alone_on_one_axis_is_ridge():
    truth = bs.irregular_breathing(60.0, seed=2)
    measured, valid = bs.with_noise(truth, seed=3), bs.dropouts(len(truth), seed=2)
    samples = [float(z) if v else None for z, v in zip(measured, valid, strict=True)]
    leads = np.array([0, 1, 22, 60, 80])
    joint = bs.run_forecasts(make_predictor("ridge-3d", PROFILE), samples, leads)
    ridge = bs.run_forecasts(make_predictor("ridge", PROFILE), samples, leads)
    np.testing.assert_allclose(joint, ridge, rtol=0, atol=1e-9)


def test_joint_weights_are_the_forgotten_least_squares_fit():
    """Cross-check against the fit written out from the raw samples and solved by QR."""
    params = RidgeParams(regularisation=1e-3, memory_s=20.0)
    _, samples = _three_axes(30.0, seed=4)
    model = JointRidge(params, bs.TS, 3)
    k = 0
    while k < 1100 or model._moments.pairs % params.refit_interval:  # just after a fit
        model.take(samples[k])
        k += 1
    assert model.trained
    features = binned_lags(params, bs.TS)
    n_window, lead = features.shape[1], params.max_lead
    regressors, targets = [], []
    for t in range(n_window - 1, k - lead):  # every pair whose targets have all arrived
        regressors.append(
            np.concatenate([features @ samples[t - n_window + 1 : t + 1, a] for a in range(3)])
        )
        targets.append(
            np.concatenate([samples[t + 1 : t + lead + 1, a] - samples[t, a] for a in range(3)])
        )
    x, y = np.array(regressors), np.array(targets)
    assert len(x) == model._moments.pairs
    forget = np.exp(-bs.TS / params.memory_s) ** np.arange(len(x) - 1, -1, -1)
    gram_trace = float(np.sum(forget[:, None] * x**2))
    ridge = params.regularisation * gram_trace / x.shape[1] + RIDGE_FLOOR
    stacked_x = np.vstack([np.sqrt(forget)[:, None] * x, np.sqrt(ridge) * np.eye(x.shape[1])])
    stacked_y = np.vstack([np.sqrt(forget)[:, None] * y, np.zeros((x.shape[1], y.shape[1]))])
    expected = np.linalg.lstsq(stacked_x, stacked_y, rcond=None)[0]
    for i in range(3):
        got = model.weights(i)[1:]
        np.testing.assert_allclose(
            got, expected[:, i * lead : (i + 1) * lead].T, rtol=1e-6, atol=1e-9
        )


def test_small_axis_borrows_the_large_axis_shape():
    truth, samples = _three_axes(120.0, seed=6)
    lead = bs.LEAD_044
    valid = np.ones(len(samples), bool)
    errors = {}
    for name in ("ridge", "ridge-3d"):
        predicted, _ = forecasts(name, PROFILE, samples, valid, lead)
        error = predicted[1000:-lead] - truth[1000 + lead :]
        errors[name] = np.sqrt(np.mean(error**2, axis=0))
    # the small axes gain (measured: 0.59 and 0.37 of ridge's error); the large one pays
    # for the extra weights (measured: 1.10 times ridge's error)
    assert errors["ridge-3d"][0] < 0.8 * errors["ridge"][0], errors
    assert errors["ridge-3d"][2] < 0.8 * errors["ridge"][2], errors
    assert errors["ridge-3d"][1] < 1.15 * errors["ridge"][1], errors


@pytest.mark.parametrize("trace", ["breath-regular", "breath-slow-deep", "breath-hold"])
def test_corpus_worst_axis_improves(trace):
    trajectory = builtin_scenario(trace, PROFILE.ts_s, seed=5)
    worst = {
        name: max(
            s.relative_rmse
            for s in evaluate(name, PROFILE, trajectory, 0.44, 20.0, 0.1, seed=5).axes.values()
        )
        for name in ("ridge", "ridge-3d")
    }
    assert worst["ridge-3d"] < 0.85 * worst["ridge"], worst


def test_shared_model_needs_the_frame_first():
    bank = make_bank("ridge-3d", PROFILE, 2)
    bank.take(np.array([1.0, 2.0]))
    for predictor, z in zip(bank.predictors, (1.0, 2.0), strict=True):
        predictor.update(z)
    with pytest.raises(RuntimeError, match="take"):
        bank.predictors[0].update(1.5)


@pytest.mark.parametrize("seed", [0, 3])
def test_corpus_marker_loss_is_predicted_through_without_jumps(seed):
    trajectory = builtin_scenario("breath-marker-loss", PROFILE.ts_s, seed=seed)
    samples = bs.with_noise(trajectory.target_mm, seed)
    valid, leads = trajectory.valid, np.array([bs.LEAD_044, bs.LEAD_044 + 1])
    starts = np.flatnonzero(valid[:-1] & ~valid[1:])
    bank = make_bank("ridge-3d", PROFILE, 3)
    predicted = np.zeros((len(samples), 3, 2))
    for k, (frame, seen) in enumerate(zip(samples, valid, strict=True)):
        bank.take(frame if seen else None)
        for i, predictor in enumerate(bank.predictors):
            predictor.update(float(frame[i]) if seen else None)
            predicted[k, i] = predictor.forecast(leads)
    assert np.isfinite(predicted).all()
    changes = np.column_stack([bs.same_target_changes(predicted[:, i]) for i in range(3)])
    later = starts[starts > 1000]  # after the joint fit
    # entering a gap moves the forecast of an instant no more than a normal tick does
    # (measured: at most 0.36 mm on long, whose normal 99th percentile is 1.05-1.45 mm)
    assert (changes[later].max(axis=0) < np.percentile(changes[1000:], 99, axis=0)).all()


def test_auto_with_ridge_3d_runs_one_model_for_every_axis():
    profile = PROFILE.model_copy(
        update={"predictors": {"auto": {"candidates": ["ridge-3d", "cv-kalman"]}}}
    )
    bank = make_bank("auto", profile, 3)
    assert len(bank.joint) == 1
    _, samples = _three_axes(20.0, seed=8)
    for frame in samples:
        bank.take(frame)
        for predictor, z in zip(bank.predictors, frame, strict=True):
            predictor.update(float(z))
    assert bank.joint[0].trained


def test_profile_overrides_and_errors():
    profile = PROFILE.model_copy(update={"predictors": {"ridge-3d": {"taps": 8}}})
    model = make_bank("ridge-3d", profile, 3).joint[0]
    assert model.weights(0).shape == (61, 24)
    bad = PROFILE.model_copy(update={"predictors": {"ridge-3d": {"tapz": 8}}})
    with pytest.raises(ProfileError, match=r"predictors\.ridge-3d\.tapz"):
        make_bank("ridge-3d", bad, 3)


def test_joint_fit_waits_for_as_many_pairs_per_weight_as_ridge():
    """Three axes, three times the weights: the joint fit comes after three times the
    one-axis warm-up; until then each axis forecasts with its one-axis ridge."""
    params = RidgeParams()
    _, samples = _three_axes(30.0, seed=9)
    model, alone = JointRidge(params, bs.TS, 3), JointRidge(params, bs.TS, 1)
    warmup = round(params.warmup_s / bs.TS)
    leads = np.array([1, 22])
    for frame in samples:
        model.take(frame)
        alone.take(frame[1:2])
        pairs = model._moments.pairs
        if pairs < 3 * warmup:
            assert not model.trained
            np.testing.assert_array_equal(model.forecast(1, leads), alone.forecast(0, leads))
    assert model.trained and model.axes[1].trained
    assert pairs >= 3 * warmup
