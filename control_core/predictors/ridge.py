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

    def warmup_pairs(self, ts_s: float) -> int:
        """Training pairs (>= 1) before the first fit at sample time ``ts_s`` (s)."""
        return max(1, round(self.warmup_s / ts_s))

    def new_moments(self, d: int, outputs: int, ts_s: float) -> RidgeMoments:
        """Empty moments for a fit with these parameters, one pair per tick of ``ts_s``."""
        return RidgeMoments(d, outputs, math.exp(-ts_s / self.memory_s), self.refit_interval)


class RidgeMoments:
    """Exponentially forgotten sufficient statistics of a multi-output ridge regression,
    ``[sum phi phi' | sum phi y']``, and their solve.

    Pairs are batched and folded into the moments ``batch`` at a time (one matrix product
    instead of an outer product and a scaling per pair); the solve sees the folded ones.

    Parameters
    ----------
    d : int >= 1
        Regressor length.
    outputs : int >= 1
        Outputs per pair.
    forget : float, 0 < forget <= 1
        Factor per pair by which the older pairs are forgotten.
    batch : int >= 1
        Pairs per fold.
    """

    def __init__(self, d: int, outputs: int, forget: float, batch: int) -> None:
        self._d = d
        self._forget = forget
        # [gram | cross], side by side so that one product updates both
        self._moments = np.zeros((d, d + outputs))
        self._batch = np.zeros((batch, d + outputs))
        # forgetting of the batch's pairs at a fold: forget^(n-1), ..., forget, 1
        self._fold_weights = forget ** np.arange(batch - 1, -1, -1)
        self._batched = 0
        self.pairs = 0
        """Pairs taken since construction."""

    def add(self, phi: np.ndarray, y: np.ndarray) -> bool:
        """Take one pair (regressor ``phi``, outputs ``y``); True when it completed a batch,
        which is now folded in."""
        pair = self._batch[self._batched]
        pair[: self._d] = phi
        pair[self._d :] = y
        self._batched += 1
        self.pairs += 1
        if self._batched < len(self._batch):
            return False
        self._moments *= self._forget ** len(self._batch)
        weighted = self._batch[:, : self._d] * self._fold_weights[:, None]
        self._moments += weighted.T @ self._batch
        self._batched = 0
        return True

    def solve(self, regularisation: float) -> np.ndarray:
        """Ridge weights of the folded moments, shape (d, outputs) (:func:`solve_ridge`)."""
        d = self._d
        return solve_ridge(self._moments[:, :d], self._moments[:, d:], regularisation)


def solve_ridge(gram: np.ndarray, cross: np.ndarray, regularisation: float) -> np.ndarray:
    """Weights ``w`` of ``(gram + ridge I) w = cross``, shape (d, outputs), with the ridge
    ``regularisation`` times the mean diagonal of ``gram`` (d x d) plus :data:`RIDGE_FLOOR`.

    Raises
    ------
    numpy.linalg.LinAlgError
        If the regularised normal equations are singular.
    """
    d = len(gram)
    ridge = regularisation * np.trace(gram) / d + RIDGE_FLOOR
    # LAPACK's gesv, as np.linalg.solve calls it, without numpy's gufunc overhead
    # (half the cost at d = 32, 60 leads)
    _, _, solution, info = lapack.dgesv(gram + ridge * np.eye(d), cross)
    if info != 0:
        raise np.linalg.LinAlgError(f"ridge: normal equations singular (dgesv info {info})")
    return solution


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
        self._warmup = params.warmup_pairs(ts_s)
        super().__init__(binned_lags(params, ts_s), params, ts_s)

    def _reset_learning(self) -> None:
        d = self._features.shape[0]
        self._moments = self.params.new_moments(d, self.params.max_lead, self.ts_s)
        self.trained = False

    def _learn(self) -> None:
        """Add the pair whose last target just arrived, if real; refit when due."""
        if not self.pair_complete:
            return
        lead = self.params.max_lead
        folded = self._moments.add(self.regressor(lead), self.motion_since(lead))
        if folded and self._moments.pairs >= self._warmup:
            self._weights[1:] = self._moments.solve(self.params.regularisation).T
            self.trained = True


def build(profile: Profile) -> RidgePredictor:
    """The ridge predictor for one axis, with the profile's ``[predictors.ridge]``."""
    return RidgePredictor(params_from_profile(RidgeParams, profile, "ridge"), profile.ts_s)
