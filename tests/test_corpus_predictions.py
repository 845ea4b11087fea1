"""Every predictor on every corpus trace: finite forecasts, and better than no prediction
where the breathing is regular enough to predict at all."""

import numpy as np
import pytest

from control_core.prediction_eval import evaluate, forecasts
from control_core.predictors import PREDICTORS
from control_core.signals.breathing import CORPUS
from control_core.signals.scenarios import builtin_scenario
from server.profiles import load_profile

PROFILE = load_profile()
SINGLE = [p for p in PREDICTORS if p != "auto"]  # auto runs all of them as candidates


@pytest.mark.parametrize("trace", sorted(CORPUS))
def test_forecasts_are_finite_on_every_trace(trace):
    trajectory = builtin_scenario(trace, PROFILE.ts_s, seed=3)
    rng = np.random.default_rng(3)
    samples = trajectory.target_mm[:, 1] + rng.normal(0, 0.1, len(trajectory.t_s))
    for name in SINGLE:
        predicted, _ = forecasts(name, PROFILE, samples, trajectory.valid, lead=22)
        assert np.isfinite(predicted).all(), name


@pytest.mark.parametrize("trace", ["breath-regular", "breath-slow-deep", "breath-3d-loop"])
def test_auto_beats_the_paper_predictor_and_no_prediction(trace):
    trajectory = builtin_scenario(trace, PROFILE.ts_s, seed=4)
    scores = {
        name: evaluate(name, PROFILE, trajectory, 0.44, 20.0, noise_mm=0.1, seed=4)
        for name in ("none", "cv-kalman", "auto")
    }
    main = {name: r.axes["long"].relative_rmse for name, r in scores.items()}
    # measured on seed 4: auto 0.26-0.38, cv-kalman 0.55-0.75, none 1.0
    assert main["auto"] < 0.7 * main["cv-kalman"] and main["auto"] < 0.45, main
