"""ScoredPredictor: running error at one lead, running motion, gaps, reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_core.predictors.base import Predictor
from control_core.predictors.hold import HoldPredictor
from control_core.predictors.scoring import ScoredPredictor

TS = 0.02


class DeadReckoningRamp(Predictor):
    """Forecasts the ramp's value at the latest tick for every lead, even during gaps.

    It knows the slope and counts ticks since the last valid sample, so its error at lead
    ``L`` on the ramp is exactly ``slope * L * ts`` whatever the gaps.
    """

    def __init__(self, slope_mm_s: float) -> None:
        self.slope_mm_s = slope_mm_s
        self.reset()

    def reset(self) -> None:
        self._ready = False
        self._last_mm = 0.0
        self._since = 0

    def update(self, z_mm: float | None) -> None:
        self._since += 1
        if z_mm is not None and math.isfinite(z_mm):
            self._last_mm, self._since, self._ready = float(z_mm), 0, True

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        return np.full(np.shape(leads), self._last_mm + self.slope_mm_s * TS * self._since)

    @property
    def ready(self) -> bool:
        return self._ready


class Biased(Predictor):
    """Forecasts ``truth + bias`` from a known trace; ``bias`` can be changed between ticks."""

    def __init__(self, truth: np.ndarray) -> None:
        self.truth = truth
        self.bias_mm = 0.0
        self.reset()

    def reset(self) -> None:
        self._tick = -1

    def update(self, z_mm: float | None) -> None:
        self._tick += 1

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        return self.truth[self._tick + np.asarray(leads)] + self.bias_mm

    @property
    def ready(self) -> bool:
        return self._tick >= 0


def _ramp(n: int, slope_mm_s: float, z0: float = 3.0) -> np.ndarray:
    return z0 + slope_mm_s * TS * np.arange(n)


@pytest.mark.parametrize(("lead", "slope"), [(1, 5.0), (7, -12.0), (22, 3.3)])
def test_hold_on_a_ramp_scores_slope_times_lead(lead, slope):
    scored = ScoredPredictor(HoldPredictor(), lead, TS, time_constant_s=1.0)
    for z in _ramp(300, slope):
        scored.update(float(z))
    assert scored.error_mm == pytest.approx(abs(slope) * lead * TS, rel=1e-9)


def test_not_scored_until_a_forecast_is_due():
    lead = 10
    scored = ScoredPredictor(HoldPredictor(), lead, TS, settle_s=0.0)
    assert math.isnan(scored.error_mm) and math.isnan(scored.motion_mm)
    for z in _ramp(lead, 4.0):
        scored.update(float(z))
        assert math.isnan(scored.error_mm)
    scored.update(99.0)
    assert math.isfinite(scored.error_mm)


def test_gaps_at_random_ticks_keep_the_alignment():
    rng = np.random.default_rng(3)
    slope, lead, n = 6.0, 22, 3000
    z = _ramp(n, slope)
    gaps = rng.random(n) < 0.3
    gaps[:5] = False
    scored = ScoredPredictor(DeadReckoningRamp(slope), lead, TS, time_constant_s=0.5)
    for k in range(n):
        scored.update(None if gaps[k] else float(z[k]))
    assert scored.error_mm == pytest.approx(slope * lead * TS, rel=1e-9)


def test_non_finite_samples_count_as_gaps():
    slope, lead = -4.0, 5
    z = _ramp(400, slope)
    scored = ScoredPredictor(DeadReckoningRamp(slope), lead, TS)
    for k, zk in enumerate(z):
        scored.update(math.nan if k % 7 == 3 else float(zk))
    assert scored.error_mm == pytest.approx(abs(slope) * lead * TS, rel=1e-9)


def test_a_new_score_lead_keeps_the_error_and_scores_at_the_new_lead():
    """Hold on a ramp errs by slope * lead * ts: after the change the running error moves
    from the old lead's value to the new one's, never through a forecast made at the old
    lead and scored as if at the new one."""
    slope, old, new = 5.0, 18, 22
    z = _ramp(1200, slope)
    scored = ScoredPredictor(HoldPredictor(), old, TS, time_constant_s=0.2)
    for zk in z[:600]:
        scored.update(float(zk))
    assert scored.error_mm == pytest.approx(slope * old * TS, rel=1e-9)
    scored.set_score_lead(new)
    errors = []
    for zk in z[600:]:
        scored.update(float(zk))
        errors.append(scored.error_mm)
    assert errors[:new] == pytest.approx([slope * old * TS] * new, rel=1e-9)  # kept, no score
    assert min(errors) >= slope * old * TS * (1 - 1e-9)
    assert errors[-1] == pytest.approx(slope * new * TS, rel=1e-9)
    with pytest.raises(ValueError, match="score_lead"):
        scored.set_score_lead(0)


def test_error_forgets_with_the_time_constant():
    n, lead, tau = 2000, 3, 2.0
    truth = np.zeros(n + lead + 1)
    model = Biased(truth)
    scored = ScoredPredictor(model, lead, TS, time_constant_s=tau)
    model.bias_mm = 2.0
    for _ in range(500):
        scored.update(0.0)
    model.bias_mm = 1.0
    for _ in range(lead):  # forecasts still due with the old bias
        scored.update(0.0)
    m = 100
    for _ in range(m):
        scored.update(0.0)
    expected = 1.0 + (4.0 - 1.0) * (1.0 - TS / tau) ** m
    assert scored.error_mm == pytest.approx(math.sqrt(expected), rel=1e-9)


def test_motion_is_the_rms_of_the_target_offset_included():
    """What standing still at the start position leaves: offset and oscillation."""
    amplitude, period, tau = 7.0, 4.0, 30.0
    t = TS * np.arange(round(300.0 / TS))
    scored = ScoredPredictor(HoldPredictor(), 10, TS, time_constant_s=tau)
    for z in 2.0 + amplitude * np.sin(2 * np.pi * t / period):
        scored.update(float(z))
    assert scored.motion_mm == pytest.approx(math.sqrt(2.0**2 + amplitude**2 / 2), rel=0.02)


def test_the_first_second_is_not_scored():
    lead, settle = 10, round(1.0 / TS)
    scored = ScoredPredictor(HoldPredictor(), lead, TS, settle_s=1.0)
    for z in _ramp(settle + lead, 4.0):
        scored.update(float(z))
        assert math.isnan(scored.error_mm)
    scored.update(99.0)
    assert math.isfinite(scored.error_mm)


def test_reset_forgets_scores_and_predictor():
    scored = ScoredPredictor(HoldPredictor(), 4, TS, settle_s=0.0)
    for z in _ramp(50, 10.0):
        scored.update(float(z))
    assert math.isfinite(scored.error_mm) and scored.ready
    scored.reset()
    assert not scored.ready
    assert math.isnan(scored.error_mm) and math.isnan(scored.motion_mm)
    for z in _ramp(50, 1.0):
        scored.update(float(z))
    assert scored.error_mm == pytest.approx(1.0 * 4 * TS, rel=1e-9)


def test_reset_scores_keeps_the_predictor():
    scored = ScoredPredictor(HoldPredictor(), 4, TS)
    scored.update(5.0)
    scored.reset_scores()
    assert scored.ready and math.isnan(scored.motion_mm)
    np.testing.assert_array_equal(scored.forecast(np.array([0, 3])), [5.0, 5.0])


@pytest.mark.parametrize(
    ("lead", "ts", "tau"), [(0, TS, 1.0), (3, 0.0, 1.0), (3, TS, 0.0), (3, TS, -2.0)]
)
def test_rejects_bad_arguments(lead, ts, tau):
    with pytest.raises(ValueError):
        ScoredPredictor(HoldPredictor(), lead, ts, time_constant_s=tau)
