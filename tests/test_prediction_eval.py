"""Prediction-only scores, and `couchtrack predict` as a user runs it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from control_core.prediction_eval import auto_scored_at, evaluate, score_axis
from control_core.predictors.auto import AutoParams, score_lead
from control_core.predictors.base import params_from_profile
from control_core.signals.trajectory import Trajectory, Zone
from server.profiles import load_profile

TS = 0.02


def trace(values, valid=None):
    n = len(values)
    target = np.zeros((n, 3))
    target[:, 1] = values
    valid = np.ones(n, dtype=bool) if valid is None else valid
    return Trajectory(
        "t",
        TS,
        np.arange(n) * TS,
        target,
        valid,
        np.ones(n, dtype=bool),
        ("long",),
        (Zone("normal", 0.0, n * TS),),
    )


def test_holding_the_sample_is_exactly_the_delayed_signal():
    t = np.arange(3000) * TS
    result = evaluate("none", load_profile(), trace(5 * np.sin(2 * np.pi * t / 4.3)), 0.44, 5.0)
    assert result.axes["long"].relative_rmse == pytest.approx(1.0, abs=1e-12)


def test_constant_velocity_is_exact_on_a_ramp():
    t = np.arange(1500) * TS
    result = evaluate("cv-kalman", load_profile(), trace(3.0 * t - 20.0), 0.44, 5.0)
    assert result.axes["long"].rmse_mm < 1e-3
    assert result.axes["long"].relative_rmse < 1e-3


def test_score_axis_by_hand():
    truth = np.array([0.0, 1.0, 2.0, 4.0, 8.0])
    predicted = np.array([1.5, 2.0, 5.0, 0.0, 0.0])  # made at k for k + 1
    visible = np.array([True, True, True, False, True])
    s = score_axis(truth, predicted, visible, lead=1, first=0)
    # scored: made at 0 (truth 1.0), 1 (truth 2.0), 3 (truth 8.0); 2 skipped (truth not seen)
    err = np.array([0.5, 0.0, -8.0])
    delayed = np.array([-1.0, -1.0, -4.0])
    assert s.rmse_mm == pytest.approx(np.sqrt(np.mean(err**2)))
    assert s.relative_rmse == pytest.approx(np.sqrt(np.mean(err**2) / np.mean(delayed**2)))
    assert s.p95_mm == pytest.approx(np.percentile(np.abs(err), 95))


def test_auto_is_scored_at_the_evaluated_lead_unless_the_profile_says_otherwise():
    profile = load_profile()

    def lead_of(p):
        return score_lead(params_from_profile(AutoParams, p, "auto"), p)

    assert lead_of(profile) == 32  # the closed loop's: latency "auto" (0.44 s) + horizon 0.2 s
    fixed = profile.model_copy(
        update={"tuning": profile.tuning.model_copy(update={"latency_s": 0.36})}
    )
    assert lead_of(fixed) == 28  # latency 0.36 s + horizon 0.2 s
    assert lead_of(auto_scored_at(profile, 0.44)) == 22
    assert lead_of(auto_scored_at(profile, 5.0)) == 100  # AutoParams' longest, 2 s
    own = profile.model_copy(update={"predictors": {"auto": {"score_lead_s": 0.3}}})
    assert lead_of(auto_scored_at(own, 0.44)) == 15


def test_too_short_for_the_warmup_is_an_error():
    with pytest.raises(ValueError, match="too few"):
        evaluate("none", load_profile(), trace(np.zeros(100)), 0.44, 5.0)


def predict(*args):
    return subprocess.run(
        [sys.executable, "-m", "server.cli", "predict", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_json_shape(tmp_path):
    path = tmp_path / "trace.csv"
    t = np.arange(0, 40, 0.05)
    rows = "\n".join(f"{a:.3f},{5 * np.sin(a):.4f},{2 * np.cos(a):.4f}" for a in t)
    path.write_text("t,long,vert\n" + rows + "\n")
    proc = predict(
        "--trajectory", str(path), "--latency", "0.3", "--predictor", "cv-kalman", "--json"
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["latency_s"] == 0.3
    entry = out["predictors"]["cv-kalman"]
    assert set(entry["axes"]) == {"long", "vert"}
    assert set(entry["axes"]["long"]) == {"rmse_mm", "relative_rmse", "p95_mm"}
    assert entry["us_per_sample"] > 0
    assert entry["axes"]["long"]["relative_rmse"] < 1.0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--latency", "0"], "--latency"),
        (["--latency", "0.4", "--predictor", "crystal-ball"], "crystal-ball"),
        (["--latency", "0.4", "--warmup", "-1"], "--warmup"),
        (["--latency", "0.4", "--duration", "10"], "too few"),
    ],
)
def test_bad_options_exit_2(args, needle):
    proc = predict("--scenario", "paper-sinusoid", *args)
    assert proc.returncode == 2, proc.stdout
    assert needle in proc.stderr and "Traceback" not in proc.stderr
