"""The rule that keeps compensation from ever being worse than leaving the couch still.

With the couch still, the residual target motion is the target's own motion about where the
couch rests; with compensation, it is roughly the prediction error plus the control error.
So compensating an axis only pays while the predictor's recent error (at the latency the
controller compensates) is clearly smaller than the target's recent motion, and while the
residual actually measured (tracker sample plus the couch position when it was taken) is
smaller than that motion: a couch that lags or oscillates (a slower drive than modelled, say)
can be worse than standing still even with a perfect prediction.

Rule, per axis, evaluated every tick on running RMS values (``ScoredPredictor``):

- **learn first**: an axis starts stopped; it may start compensating once ``warmup_s`` of
  samples have been scored and ``error < resume_ratio * motion`` (default 0.5);
- **stop** when ``error > stop_ratio * motion`` (default 0.8);
- **resume** when ``error < resume_ratio * motion`` and the axis has been stopped for at
  least ``min_stop_s`` (default 5 s): hysteresis and a dwell stop chatter;
- an axis whose target hardly moves (``motion < min_motion_mm``) is not worth compensating
  and stays stopped;
- **measured residual**: once the axis has compensated for ``residual_settle_s`` (default
  1 s) after the blend into compensation, it stops when the running RMS of the measured
  residual (memory ``residual_memory_s``) exceeds ``residual_stop_ratio * motion`` (default
  1.5: clearly worse than standing still; at 1, the stops and re-engagements on irregular
  breathing cost more than they saved, measured on the corpus). Until ``residual_warmup_s``
  (default 8 s, two breaths) of samples have been scored the motion is not well known yet,
  and the threshold is ``residual_early_stop_ratio * motion`` (default 3): on the corpus
  the early ratio never exceeded 1.8 (22 runs), while a drive 0.3-0.5 s slower than
  modelled passes 3 within 3.6-5.2 s of scoring and reaches 6-13. A closed loop that
  failed once will likely fail again, so each such stop in a row doubles the dwell before
  resuming (5, 10, 20 ... s, at most ``max_stop_s``);
  ``residual_clear_s`` (default 60 s) of compensating without one resets the doubling.
  After such a stop the controller's loop itself is suspect, so the chain returns the couch
  without it: a slow proportional move back to where compensation started. After
  ``residual_fault_stops`` (default 3) such stops in a row the axis is ``unstable`` and
  does not resume by itself: the chain returns every axis the same way and, once they are
  back, latches a ``loop_unstable`` fault: a loop that failed three times is not retried
  with a patient on the couch until an operator has looked and re-armed.

While an axis is stopped the chain brings the couch slowly back to where compensation
started and holds it there (``prediction_ok`` False in the tick output): standing still at
that position is exactly the uncompensated case. ``hold_reason`` says why an axis is
stopped: ``"learning"`` (``warmup_s`` of samples not scored yet since the start), ``"still"``
(the target hardly moves), ``"prediction"`` (the prediction error is too large) or
``"residual"`` (the measured residual was worse than standing still).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

HoldReason = Literal["learning", "still", "prediction", "residual"]

HOLD_REASONS: tuple[HoldReason, ...] = get_args(HoldReason)
"""Every hold reason, in the order of their numeric codes 1-4 (see :func:`hold_code`)."""


HOLD_CODES = 1 + len(HOLD_REASONS)
"""Number of hold codes, 0 (not held) included."""


def hold_code(reason: HoldReason | None) -> int:
    """The reason as a number for numeric logs: 0 when not held, else 1 + its index in
    :data:`HOLD_REASONS` (1 learning, 2 still, 3 prediction, 4 residual)."""
    return 0 if reason is None else 1 + HOLD_REASONS.index(reason)


def hold_reason_of(code: float) -> HoldReason | None:
    """The reason a :func:`hold_code` stands for (a log's number, e.g. ``3.0``); None for 0."""
    return None if code == 0 else HOLD_REASONS[int(code) - 1]


def held_fractions(code_counts: Sequence[int], ticks: int) -> dict[str, float]:
    """Fraction (0 to 1) of ``ticks`` that the rule held an axis, by reason, from the number
    of ticks with each :func:`hold_code` (``code_counts[code]``, codes 0-4); zeros when
    ``ticks`` is 0."""
    return {r: code_counts[hold_code(r)] / ticks if ticks else 0.0 for r in HOLD_REASONS}


@dataclass(frozen=True)
class ReliabilityParams:
    """Thresholds of the rule (ratios of error to motion, times in s, motion in mm)."""

    stop_ratio: float = 0.8
    resume_ratio: float = 0.5
    min_stop_s: float = 5.0
    warmup_s: float = 1.0
    min_motion_mm: float = 0.2
    residual_stop_ratio: float = 1.5
    residual_early_stop_ratio: float = 3.0
    residual_settle_s: float = 1.0
    residual_warmup_s: float = 8.0
    residual_memory_s: float = 4.0
    max_stop_s: float = 80.0
    residual_clear_s: float = 60.0
    residual_fault_stops: int = 3

    def __post_init__(self) -> None:
        if not 0 < self.resume_ratio < self.stop_ratio <= 2:
            raise ValueError("need 0 < resume_ratio < stop_ratio <= 2")
        if self.min_stop_s < 0 or self.warmup_s < 0 or self.min_motion_mm < 0:
            raise ValueError("min_stop_s, warmup_s and min_motion_mm must be >= 0")
        if not 0 < self.residual_stop_ratio <= self.residual_early_stop_ratio <= 10:
            raise ValueError("need 0 < residual_stop_ratio <= residual_early_stop_ratio <= 10")
        if min(self.residual_settle_s, self.residual_warmup_s, self.residual_clear_s) < 0:
            raise ValueError("residual_settle_s, residual_warmup_s, residual_clear_s must be >= 0")
        if not self.residual_memory_s > 0 or self.max_stop_s < self.min_stop_s:
            raise ValueError("need residual_memory_s > 0 and max_stop_s >= min_stop_s")
        if self.residual_fault_stops < 1:
            raise ValueError("residual_fault_stops must be >= 1")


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
        self._max_stop = _ticks(params.max_stop_s, ts_s)
        self._residual_settle = _ticks(params.residual_settle_s, ts_s)
        self._residual_warmup = _ticks(params.residual_warmup_s, ts_s)
        self._residual_clear = _ticks(params.residual_clear_s, ts_s)
        self._residual_forget = math.exp(-ts_s / params.residual_memory_s)
        self.reset()

    def reset(self) -> None:
        """Back to the start: stopped, learning."""
        self._scored = 0
        self._stopped: int | None = self._min_stop  # ticks since the axis was stopped
        self._dwell = self._min_stop  # ticks a stop lasts at least
        self._residual_stops = 0  # residual stops in a row
        self._residual = _RunningMeanSquare(self._residual_forget)
        self._by_residual = False
        self._still = False  # the target hardly moved at the last scored tick

    @property
    def ok(self) -> bool:
        """True while compensation is allowed."""
        return self._stopped is None

    @property
    def hold_reason(self) -> HoldReason | None:
        """Why the axis is stopped (see the module docstring); None while it may compensate."""
        if self._stopped is None:
            return None
        if self._by_residual:
            return "residual"
        if self._still:
            return "still"
        return "learning" if self._scored < self._warmup else "prediction"

    @property
    def unstable(self) -> bool:
        """``residual_fault_stops`` residual stops in a row: the closed loop keeps failing,
        and the axis stays stopped until ``clear_residual_stops()``."""
        return self._residual_stops >= self._params.residual_fault_stops

    def clear_residual_stops(self) -> None:
        """Forget the residual stops in a row (an operator re-armed after looking)."""
        self._residual_stops = 0

    @property
    def stopped_by_residual(self) -> bool:
        """The axis is stopped because its measured residual was worse than standing still."""
        return self.hold_reason == "residual"

    def step(
        self,
        error_mm: float,
        motion_mm: float,
        residual_mm: float = math.nan,
        engaged: bool = False,
    ) -> bool:
        """Take this tick's running error and motion (mm, NaN while unknown) and the measured
        residual (mm, NaN without a sample), ``engaged`` when the axis compensated with the
        whole reference (the blend done) in the last tick; return ok."""
        p = self._params
        if math.isnan(error_mm) or math.isnan(motion_mm):
            return self.ok
        self._scored += 1
        self._still = motion_mm < p.min_motion_mm
        if self._stopped is None:
            if self._residual_too_large(residual_mm, engaged, motion_mm):
                self._stop(residual=True)
            elif self._still or error_mm > p.stop_ratio * motion_mm:
                self._stop(residual=False)
        else:
            self._stopped += 1
            if (
                not self.unstable
                and self._scored >= self._warmup
                and self._stopped >= self._dwell
                and motion_mm >= p.min_motion_mm
                and error_mm < p.resume_ratio * motion_mm
            ):
                self._stopped = None
        return self.ok

    def _residual_too_large(self, residual_mm: float, engaged: bool, motion_mm: float) -> bool:
        """Fold in the residual of a compensated tick; True when it is worse than standing
        still after the settling time. ``residual_clear_s`` of good compensation ends a run
        of stops."""
        if not engaged:
            self._residual = _RunningMeanSquare(self._residual_forget)
            return False
        if not math.isnan(residual_mm):
            self._residual.add(residual_mm)
        if self._residual.count >= self._residual_clear:
            self._residual_stops = 0
        p = self._params
        warm = self._scored >= self._residual_warmup
        ratio = p.residual_stop_ratio if warm else p.residual_early_stop_ratio
        return (
            self._residual.count >= self._residual_settle and self._residual.rms > ratio * motion_mm
        )

    def _stop(self, residual: bool) -> None:
        self._stopped = 0
        self._by_residual = residual
        if residual:
            self._residual_stops += 1
            self._dwell = min(self._max_stop, self._min_stop * 2 ** (self._residual_stops - 1))
        else:
            self._dwell = self._min_stop
        self._residual = _RunningMeanSquare(self._residual_forget)


class _RunningMeanSquare:
    """Exponentially forgotten mean square, normalised by the weights seen (no start bias)."""

    def __init__(self, forget: float) -> None:
        self._forget = forget
        self._sum = 0.0
        self._weight = 0.0
        self.count = 0

    def add(self, value: float) -> None:
        self._sum = self._forget * self._sum + value * value
        self._weight = self._forget * self._weight + 1.0
        self.count += 1

    @property
    def rms(self) -> float:
        return math.sqrt(self._sum / self._weight) if self._weight else math.nan
