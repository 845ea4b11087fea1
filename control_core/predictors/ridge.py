"""Online ridge regression on binned past samples ("ridge").

A direct multi-output linear predictor: the regressor is ``taps`` bin means of the last
``span_s`` seconds, each minus the latest sample (so a baseline drift does not matter),
and one weight row per lead ``1 .. max_lead`` maps it to the future motion relative to
the latest sample (:mod:`control_core.predictors.history`). The weights solve a ridge
problem on exponentially forgotten sufficient statistics, refitted every
``refit_interval`` training pairs.

A training pair is a regressor and the ``max_lead`` samples that followed it: it enters
the statistics ``max_lead`` ticks late, once every target has arrived, and only if the
regressor's window and all its targets are real samples.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import lapack

from control_core.predictors.base import params_from_profile
from control_core.predictors.history import (
    BinnedParams,
    LinearLeadPredictor,
    binned_lags,
    check_field,
)
from control_core.profile import Profile

RIDGE_FLOOR = 1e-12
"""Absolute ridge (mm^2) added to the relative one, so that a flat signal still solves."""


@dataclasses.dataclass(frozen=True)
class RidgeParams(BinnedParams):
    """Parameters of the ridge predictor (defaults tuned at 50 Hz, leads 0.3-0.5 s), beyond
    those of :class:`~control_core.predictors.history.BinnedParams`.

    Parameters
    ----------
    memory_s : float > 0
        Time constant of the forgetting (s of training pairs).
    regularisation : float, 0 < regularisation <= 1
        Ridge, relative to the mean diagonal of the regressor's Gram matrix.
    refit_interval : int >= 1
        Training pairs between refits of the weights.
    warmup_s : float >= 0
        Training pairs (s) before the first fit; until then the forecast holds.
    """

    memory_s: float = 60.0
    regularisation: float = 1e-5
    refit_interval: int = 10
    warmup_s: float = 5.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_field(self.memory_s > 0, "memory_s", self.memory_s, "> 0")
        check_field(
            0 < self.regularisation <= 1, "regularisation", self.regularisation, "in (0, 1]"
        )
        check_field(self.refit_interval >= 1, "refit_interval", self.refit_interval, ">= 1")
        check_field(self.warmup_s >= 0, "warmup_s", self.warmup_s, ">= 0")


class RidgePredictor(LinearLeadPredictor):
    """Online ridge regression predictor for one axis; ``trained`` is False until the first
    fit (until then the forecast holds the latest sample).

    Parameters
    ----------
    params : RidgeParams
    ts_s : float > 0
        Sample time (s).
    """

    def __init__(self, params: RidgeParams, ts_s: float) -> None:
        super().__init__(binned_lags(params, ts_s), params, ts_s)
        self._forget = math.exp(-ts_s / params.memory_s)
        self._warmup = max(1, round(params.warmup_s / ts_s))
        # forgetting of the batch's pairs at a fold: forget^(n-1), ..., forget, 1
        self._fold_weights = self._forget ** np.arange(params.refit_interval - 1, -1, -1)

    def _reset_learning(self) -> None:
        d, lead = self._features.shape[0], self.params.max_lead
        # [gram | cross]: forgotten sums of phi phi' (d x d) and phi dx' (d x max_lead),
        # kept side by side so that one product updates both
        self._moments = np.zeros((d, d + lead))
        # [phi, dx] of the pairs not yet in the moments, folded in every refit_interval
        # pairs: one matrix product instead of an outer product and a scaling per pair
        self._batch = np.zeros((self.params.refit_interval, d + lead))
        self._batched = 0
        self._pairs = 0
        self.trained = False

    def _learn(self) -> None:
        """Add the pair whose last target just arrived, if real; refit when due."""
        lead = self.params.max_lead
        if self._trainable_leads() < lead:
            return
        phi = self._phis.window(1, ago=lead)[0]
        past = self._history.window(lead + 1)
        pair = self._batch[self._batched]
        pair[: len(phi)] = phi
        np.subtract(past[1:], past[0], out=pair[len(phi) :])
        self._batched += 1
        self._pairs += 1
        if self._batched == len(self._batch):
            self._fold_batch()
            if self._pairs >= self._warmup:
                self._refit()

    def _fold_batch(self) -> None:
        """Forget the moments by one factor per batched pair and add the batch's pairs,
        each forgotten by the pairs that came after it."""
        n, d = len(self._batch), self._moments.shape[0]
        self._moments *= self._forget**n
        weighted = self._batch[:, :d] * self._fold_weights[:, None]
        self._moments += weighted.T @ self._batch
        self._batched = 0

    def _refit(self) -> None:
        """Solve the ridge normal equations for every lead at once."""
        d = self._moments.shape[0]
        gram, cross = self._moments[:, :d], self._moments[:, d:]
        ridge = self.params.regularisation * np.trace(gram) / d + RIDGE_FLOOR
        a = gram + ridge * np.eye(d)
        # LAPACK's gesv, as np.linalg.solve calls it, without numpy's gufunc overhead
        # (half the cost at d = 32, 60 leads)
        _, _, solution, info = lapack.dgesv(a, cross)
        if info != 0:
            raise np.linalg.LinAlgError(f"ridge: normal equations singular (dgesv info {info})")
        self._weights[1:] = solution.T
        self.trained = True


def build(profile: Profile) -> RidgePredictor:
    """The ridge predictor for one axis, with the profile's ``[predictors.ridge]``."""
    return RidgePredictor(params_from_profile(RidgeParams, profile, "ridge"), profile.ts_s)
