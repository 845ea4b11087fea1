"""A predictor's online estimate of its own prediction error.

:class:`ScoredPredictor` wraps any predictor: each tick it remembers the forecast made for
``score_lead`` samples ahead and, when the sample for that tick arrives, folds the
difference into an exponentially weighted RMS error. It also keeps the running RMS of the
target position itself: the residual left if the couch stood still where compensation
started, which is what compensation has to beat.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.predictors.base import Predictor, valid_sample


class ScoredPredictor:
    """A predictor plus its running error at one lead.

    Parameters
    ----------
    predictor : Predictor
    score_lead : int >= 1
        Lead (samples) whose error is tracked: the latency the controller compensates.
    ts_s : float > 0
        Sample time (s).
    time_constant_s : float > 0
        Memory of the running averages (s).
    settle_s : float >= 0
        Forecasts made in this time after the predictor's first sample are not scored: a
        cold start's errors would linger in the running average (s).

    Raises
    ------
    ValueError
        If ``score_lead < 1``, or ``ts_s`` or ``time_constant_s`` is not positive.
    """

    def __init__(
        self,
        predictor: Predictor,
        score_lead: int,
        ts_s: float,
        time_constant_s: float = 10.0,
        settle_s: float = 0.5,
    ) -> None:
        self.set_score_lead(score_lead)
        if not (ts_s > 0 and time_constant_s > 0):
            raise ValueError(f"ts_s and time_constant_s must be > 0, got {ts_s}, {time_constant_s}")
        self.predictor = predictor
        self._alpha = min(1.0, ts_s / time_constant_s)
        self._settle = max(0, round(settle_s / ts_s))
        self.reset_scores()

    def reset_scores(self) -> None:
        """Forget the running error and motion, and the forecasts in flight."""
        self._drop_in_flight()
        self._age = 0  # ticks since the predictor became ready
        self._mean_square_error = math.nan
        self._mean_square_motion = math.nan

    def set_score_lead(self, score_lead: int) -> None:
        """Track the error at ``score_lead`` (samples >= 1) from now on. The running
        averages are kept; the forecasts in flight, made at the old lead, are not scored."""
        if score_lead < 1:
            raise ValueError(f"score_lead must be >= 1, got {score_lead}")
        self.score_lead = score_lead
        self._drop_in_flight()

    def _drop_in_flight(self) -> None:
        """Forget the forecasts made for the coming ``score_lead`` ticks."""
        self._pending = [math.nan] * self.score_lead  # forecasts for the coming ticks
        self._slot = 0

    def reset(self) -> None:
        """Reset the predictor and its scores."""
        self.predictor.reset()
        self.reset_scores()

    def update(self, z_mm: float | None) -> None:
        """Score the forecast that was made for this tick, then feed the predictor."""
        due = self._pending[self._slot]
        if valid_sample(z_mm):
            z = float(z_mm)
            if not math.isnan(due):
                self._mean_square_error = self._average(self._mean_square_error, (z - due) ** 2)
            self._mean_square_motion = self._average(self._mean_square_motion, z * z)
        self.predictor.update(z_mm)
        self._age += self.predictor.ready
        settled = self._age > self._settle
        ahead = self.predictor.forecast_at(self.score_lead) if settled else math.nan
        self._pending[self._slot] = ahead
        self._slot = (self._slot + 1) % self.score_lead

    def _average(self, old: float, new: float) -> float:
        return new if math.isnan(old) else old + self._alpha * (new - old)

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """The wrapped predictor's forecast (mm)."""
        return self.predictor.forecast(leads)

    def forecast_at(self, lead: int) -> float:
        """The wrapped predictor's forecast (mm) at one lead."""
        return self.predictor.forecast_at(lead)

    @property
    def ready(self) -> bool:
        return self.predictor.ready

    @property
    def error_mm(self) -> float:
        """Running RMS error of the forecast at ``score_lead`` (mm); NaN until scored."""
        return math.sqrt(self._mean_square_error)

    @property
    def motion_mm(self) -> float:
        """Running RMS of the target position (mm): the residual with the couch still at its
        start position; NaN before any sample."""
        return math.sqrt(self._mean_square_motion)
