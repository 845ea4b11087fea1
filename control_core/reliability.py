"""The rule that keeps compensation from ever being worse than leaving the couch still.

With the couch still, the residual target motion is the target's own motion about where the
couch rests; with compensation, it is roughly the prediction error plus the control error.
So compensating an axis only pays while the predictor's recent error (at the latency the
controller compensates) is clearly smaller than the target's recent motion.

Rule, per axis, evaluated every tick on running RMS values (``ScoredPredictor``):

- **learn first**: an axis starts stopped; it may start compensating once ``warmup_s`` of
  samples have been scored and ``error < resume_ratio * motion`` (default 0.5);
- **stop** when ``error > stop_ratio * motion`` (default 0.8);
- **resume** when ``error < resume_ratio * motion`` and the axis has been stopped for at
  least ``min_stop_s`` (default 5 s): hysteresis and a dwell stop chatter;
- an axis whose target hardly moves (``motion < min_motion_mm``) is not worth compensating
  and stays stopped.

While an axis is stopped the chain brings the couch slowly back to where compensation
started and holds it there (``prediction_ok`` False in the tick output): standing still at
that position is exactly the uncompensated case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ReliabilityParams:
    """Thresholds of the rule (ratios of error to motion, times in s, motion in mm)."""

    stop_ratio: float = 0.8
    resume_ratio: float = 0.5
    min_stop_s: float = 5.0
    warmup_s: float = 1.0
    min_motion_mm: float = 0.2

    def __post_init__(self) -> None:
        if not 0 < self.resume_ratio < self.stop_ratio <= 2:
            raise ValueError("need 0 < resume_ratio < stop_ratio <= 2")
        if self.min_stop_s < 0 or self.warmup_s < 0 or self.min_motion_mm < 0:
            raise ValueError("min_stop_s, warmup_s and min_motion_mm must be >= 0")


def _ticks(seconds: float, ts_s: float) -> int:
    """Whole ticks covering a duration (s), tolerant to rounding."""
    return max(0, math.ceil(seconds / ts_s - 1e-9))


class ReliabilityRule:
    """Decides, tick by tick, whether prediction is good enough to compensate one axis.

    Parameters
    ----------
    params : ReliabilityParams
    ts_s : float > 0
        Sample time (s).
    """

    def __init__(self, params: ReliabilityParams, ts_s: float) -> None:
        self._params = params
        self._warmup = _ticks(params.warmup_s, ts_s)
        self._min_stop = _ticks(params.min_stop_s, ts_s)
        self.reset()

    def reset(self) -> None:
        """Back to the start: stopped, learning."""
        self._scored = 0
        self._stopped: int | None = self._min_stop  # ticks since the axis was stopped

    @property
    def ok(self) -> bool:
        """True while compensation is allowed."""
        return self._stopped is None

    def step(self, error_mm: float, motion_mm: float) -> bool:
        """Take this tick's running error and motion (mm, NaN while unknown); return ok."""
        p = self._params
        if math.isnan(error_mm) or math.isnan(motion_mm):
            return self.ok
        self._scored += 1
        if self._stopped is None:
            if motion_mm < p.min_motion_mm or error_mm > p.stop_ratio * motion_mm:
                self._stopped = 0
        else:
            self._stopped += 1
            if (
                self._scored >= self._warmup
                and self._stopped >= self._min_stop
                and motion_mm >= p.min_motion_mm
                and error_mm < p.resume_ratio * motion_mm
            ):
                self._stopped = None
        return self.ok
