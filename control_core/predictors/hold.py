"""No prediction ("none"): hold the last valid sample."""

from __future__ import annotations

import numpy as np

from control_core.predictors.base import valid_sample
from control_core.profile import Profile


class HoldPredictor:
    """No prediction ("none"): every lead forecasts the last valid sample (mm)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the held sample."""
        self._ready = False
        self._last_mm = 0.0

    def update(self, z_mm: float | None) -> None:
        """Hold ``z_mm`` (mm) if it is a valid sample; keep the previous one otherwise."""
        if valid_sample(z_mm):
            self._last_mm = float(z_mm)
            self._ready = True

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """The held sample (mm) for every lead; zeros before the first sample."""
        return np.full(np.shape(leads), self._last_mm)

    def forecast_at(self, lead: int) -> float:
        """The held sample (mm); 0 before the first sample."""
        return self._last_mm

    @property
    def ready(self) -> bool:
        """True once a valid sample is held."""
        return self._ready


def build(profile: Profile) -> HoldPredictor:
    """A hold predictor (the profile is not needed)."""
    return HoldPredictor()
