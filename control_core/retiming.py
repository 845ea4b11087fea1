"""``latency_s = "auto"``: when to change the drive delay d that the chain models.

The online estimator (``control_core.latency``) measures the command-to-motion delay D; the
chain then predicts the target tracker delay + d ahead and its MPC plans with the last d
commands pending. Changing d on a noisy estimate
would shake the reference, so the rule, evaluated every tick, is:

- an estimate counts only with confidence >= ``min_confidence``;
- the wanted delay is round(D / Ts) samples, clamped to ``d_model +/- max_change_s``;
- d moves by one sample at a time, and only after the wanted delay has differed from d
  for ``hold_s`` seconds of consecutive confident estimates.

The total latency compensated is then the tracker delay (configured: it cannot be observed
from inside the loop, see ``control_core.latency``) plus d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from control_core.latency import LatencyEstimate


@dataclass(frozen=True)
class RetimingParams:
    """Thresholds of the rule (confidence 0..1, times in s)."""

    min_confidence: float = 0.8
    hold_s: float = 3.0
    max_change_s: float = 0.1

    def __post_init__(self) -> None:
        if not 0 < self.min_confidence <= 1:
            raise ValueError("min_confidence must be in (0, 1]")
        if self.hold_s < 0 or self.max_change_s < 0:
            raise ValueError("hold_s and max_change_s must be >= 0")


class DelayRetimer:
    """Tracks the modelled drive delay d (samples) for one axis.

    Parameters
    ----------
    params : RetimingParams
    modelled_delay : int >= 1
        The profile's drive delay (samples), the start value and the centre of the clamp.
    ts_s : float > 0
    """

    def __init__(self, params: RetimingParams, modelled_delay: int, ts_s: float) -> None:
        self._params = params
        self._ts = ts_s
        span = math.floor(params.max_change_s / ts_s + 1e-9)
        self._lo, self._hi = max(1, modelled_delay - span), modelled_delay + span
        self._hold = max(1, math.ceil(params.hold_s / ts_s - 1e-9))
        self.delay = modelled_delay
        self._differing = 0

    @property
    def longest(self) -> int:
        """The longest drive delay (samples) the rule can reach."""
        return self._hi

    def step(self, estimate: LatencyEstimate) -> bool:
        """Take this tick's estimate; return True when ``delay`` has just changed."""
        d_est = estimate.drive_delay_s
        if d_est is None or estimate.confidence < self._params.min_confidence:
            self._differing = 0
            return False
        wanted = min(max(round(d_est / self._ts), self._lo), self._hi)
        if wanted == self.delay:
            self._differing = 0
            return False
        self._differing += 1
        if self._differing < self._hold:
            return False
        self.delay += 1 if wanted > self.delay else -1
        self._differing = 0
        return True
