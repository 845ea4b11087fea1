"""Normalised least-mean-squares predictor ("nlms"), and the LMS learner wLMS shares.

The regressor is the one of :mod:`control_core.predictors.ridge` (bin means of the last
``span_s`` seconds minus the latest sample); one weight row per lead ``1 .. max_lead``
(:mod:`control_core.predictors.history`). Each lead learns as soon as its target
arrives: the sample at tick ``k`` corrects lead ``L`` with the regressor of tick ``k - L``,

    W[L] += step * e_L * D phi(k-L) / (phi(k-L)' D phi(k-L) + epsilon * d),
    e_L = x(k) - x(k-L) - W[L] @ phi(k-L),

where ``D`` is the inverse running power of each feature (power-normalised, or
transform-domain, NLMS: each feature is scaled to unit power before the normalised
update, which speeds up convergence when features differ in power) and ``d`` the number of
features. With ``0 < step < 2`` every update shrinks the error on its own pair by the
factor ``1 - step``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from control_core.predictors.base import params_from_profile
from control_core.predictors.history import (
    BinnedParams,
    LeadParams,
    LinearLeadPredictor,
    binned_lags,
    check_field,
)
from control_core.profile import Profile

POWER_FLOOR_MM2 = 1e-12
"""Floor (mm^2) of a feature's running power, so that a flat signal divides safely."""


@dataclasses.dataclass(frozen=True)
class LmsParams(LeadParams):
    """Parameters of the LMS learner (shared by "nlms" and "wlms").

    Parameters
    ----------
    step : float, 0 < step < 2
        Normalised step size (the fraction of each pair's error corrected).
    epsilon : float >= 0
        Regularisation of the normalisation, relative to the mean feature power.
    power_memory_s : float > 0
        Time constant (s) of the running power of each feature.
    """

    step: float = 0.03
    epsilon: float = 1.0
    power_memory_s: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_field(0 < self.step < 2, "step", self.step, "in (0, 2)")
        check_field(self.epsilon >= 0, "epsilon", self.epsilon, ">= 0")
        check_field(self.power_memory_s > 0, "power_memory_s", self.power_memory_s, "> 0")


@dataclasses.dataclass(frozen=True)
class NlmsParams(LmsParams, BinnedParams):
    """Parameters of the NLMS predictor (defaults tuned at 50 Hz, leads 0.3-0.5 s): those of
    :class:`LmsParams` and :class:`~control_core.predictors.history.BinnedParams`.
    """


class LmsPredictor(LinearLeadPredictor):
    """Power-normalised LMS predictor for one axis, on any zero-sum feature map.

    Parameters
    ----------
    features : ndarray, shape (d, N)
        Feature map on a window of ``N`` samples, oldest first (rows sum to zero).
    params : LmsParams
    ts_s : float > 0
        Sample time (s).
    """

    def __init__(self, features: np.ndarray, params: LmsParams, ts_s: float) -> None:
        super().__init__(features, params, ts_s)
        self._power_rate = 1.0 - math.exp(-ts_s / params.power_memory_s)

    def _reset_learning(self) -> None:
        self._power = np.zeros(self._features.shape[0])
        self._powered = 0  # real windows seen

    def _learn(self) -> None:
        """Track the feature power and correct every lead whose target just arrived."""
        if self._history.run >= self._n_window:
            self._track_power()
        n = self._trainable_leads()
        if n:
            self._correct(n)

    def _track_power(self) -> None:
        """Running mean square of each feature (mm^2) over real windows: the plain mean of
        the first ``power_memory_s``, exponentially forgetting after."""
        self._powered += 1
        rate = max(self._power_rate, 1.0 / self._powered)
        self._power += rate * (self._phi * self._phi - self._power)

    def _correct(self, n: int) -> None:
        """Correct leads ``1 .. n`` with the latest sample."""
        phis = self._phis.window(n, ago=1)[::-1]  # phi(k-1), ..., phi(k-n)
        refs = self._history.window(n + 1)[-2::-1]  # x(k-1), ..., x(k-n)
        weights = self._weights[1 : n + 1]
        errors = self._history.latest - refs - np.vecdot(weights, phis)
        scale = 1.0 / (self._power + POWER_FLOOR_MM2)
        scaled = phis * scale
        norms = np.vecdot(scaled, phis) + self.params.epsilon * len(scale)
        weights += (self.params.step * errors / norms)[:, None] * scaled


def build(profile: Profile) -> LmsPredictor:
    """The NLMS predictor for one axis, with the profile's ``[predictors.nlms]``."""
    params = params_from_profile(NlmsParams, profile, "nlms")
    return LmsPredictor(binned_lags(params, profile.ts_s), params, profile.ts_s)
