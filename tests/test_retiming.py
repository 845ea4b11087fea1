"""latency_s = "auto": the retiming rule, and the closed loop finding the paper's 0.08 s."""

import numpy as np
import pytest
from breathing_signals import sinusoid
from variants import noiseless, without_dead_zone_inverse

from control_core.chain import AxisChain
from control_core.latency import LatencyEstimate
from control_core.profile import with_changes
from control_core.retiming import DelayRetimer, RetimingParams
from control_core.signals.scenarios import builtin_scenario
from control_core.signals.trajectory import Trajectory, Zone
from control_core.simulation import run_simulation
from server.profiles import load_profile

TS = 0.02


def confident(delay_s, confidence=0.95):
    return LatencyEstimate(drive_delay_s=delay_s, confidence=confidence)


def test_moves_one_sample_after_the_hold_time():
    r = DelayRetimer(RetimingParams(hold_s=1.0), modelled_delay=3, ts_s=TS)
    changes = [r.step(confident(0.14)) for _ in range(50)]
    assert changes.index(True) == 49 and r.delay == 4
    for _ in range(200):
        r.step(confident(0.14))
    assert r.delay == 7  # 0.14 s, reached one sample at a time


def test_ignores_weak_or_missing_estimates():
    r = DelayRetimer(RetimingParams(hold_s=0.1), modelled_delay=3, ts_s=TS)
    for _ in range(100):
        r.step(confident(0.2, confidence=0.5))
        r.step(LatencyEstimate())
    assert r.delay == 3


def test_interrupted_disagreement_restarts_the_hold():
    r = DelayRetimer(RetimingParams(hold_s=1.0), modelled_delay=3, ts_s=TS)
    for _ in range(10):
        for _ in range(40):
            r.step(confident(0.14))
        r.step(confident(0.06))  # agrees with d = 3 again
    assert r.delay == 3


def test_clamped_to_the_plausible_range():
    r = DelayRetimer(RetimingParams(hold_s=0.0, max_change_s=0.1), modelled_delay=3, ts_s=TS)
    for _ in range(100):
        r.step(confident(0.6))
    assert r.delay == 8
    for _ in range(100):
        r.step(confident(0.0))
    assert r.delay == 1  # never below one sample


@pytest.mark.parametrize("kwargs", [{"min_confidence": 0.0}, {"hold_s": -1.0}])
def test_bad_params(kwargs):
    with pytest.raises(ValueError):
        RetimingParams(**kwargs)


@pytest.fixture(scope="module")
def auto_run():
    profile = load_profile()
    tuning = with_changes(profile.tuning, "test", latency_s="auto")
    trajectory = builtin_scenario("paper-sinusoid", profile.ts_s).truncated(60.0)
    return run_simulation(trajectory, profile, tuning, profile.simulation)


def test_auto_finds_the_unmodelled_lag_on_the_paper_sinusoid(auto_run):
    setup = load_profile().simulation
    truth = setup.tracker_delay_s + setup.drive_delay_s + setup.extra_lag_s  # 0.44 s
    for axis, (compensated, estimate) in auto_run.latency.items():
        assert estimate.total_latency_s == pytest.approx(truth, abs=0.02), axis
        assert estimate.unmodelled_lag_s == pytest.approx(setup.extra_lag_s, abs=0.02), axis
        assert compensated == pytest.approx(truth, abs=0.02), axis


def test_the_mpc_models_the_retimed_drive_delay():
    """On a couch that is exactly the controller's model but answers 0.08 s later than
    modelled, `auto` re-models the drive delay inside the MPC, not only the predictor lead:
    the residual vanishes. Moving the lead alone (a fixed 0.44 s) leaves far more."""
    profile = noiseless(without_dead_zone_inverse(load_profile()))
    duration_s = 60.0
    t = TS * np.arange(round(duration_s / TS))
    target = np.zeros((len(t), 3))
    target[:, 1] = sinusoid(duration_s, amplitude_mm=5.0, offset_mm=0.0)
    ones = np.ones(len(t), dtype=bool)
    trajectory = Trajectory(
        "sinusoid", TS, t, target, ones, ones, ("long",), (Zone("normal", 0.0, duration_s),)
    )
    setup = with_changes(
        profile.simulation, "test", plant="linear", extra_lag_s=0.08, tracker_noise_mm=0.0
    )
    settled = t > 45.0  # the estimate needs 20 s of motion, then one sample per 3 s
    rmse = {}
    for latency in ("auto", 0.44):
        tuning = with_changes(profile.tuning, "test", predictor="harmonic", latency_s=latency)
        run = run_simulation(trajectory, profile, tuning, setup)
        assert run.latency["long"][0] == pytest.approx(0.44)
        rmse[latency] = float(np.sqrt(np.mean(run.error_mm[settled, 0] ** 2)))
    assert rmse["auto"] < 0.02  # mm, against 5 mm of motion
    assert rmse[0.44] > 10 * rmse["auto"]


class _Measured:
    """Stands in for the chain's latency estimator: a confident estimate of a fixed delay."""

    def __init__(self, drive_delay_s):
        self.estimate = confident(drive_delay_s)

    def update(self, *_):
        pass


def test_a_retimed_chain_predicts_scores_and_plans_with_the_new_delay():
    profile = load_profile()
    chain = AxisChain(profile, with_changes(profile.tuning, "test", latency_s="auto"), "long")
    chain._latency = _Measured(0.14)
    ticks = round(4 * 3.0 / TS) + 10  # four samples of retiming, 3 s each
    for _ in range(ticks):
        chain.step(0.0, None, enabled=False)
    assert chain.delay_samples == 7
    assert chain.latency_s == pytest.approx(0.30 + 0.14)
    assert chain._predictor.score_lead == 22  # the reliability rule scores 0.44 s ahead
    assert chain._controller.params.delay_samples == 7  # the MPC plans 7 commands pending
