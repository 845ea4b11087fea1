"""Wavelet-based multiscale LMS predictor ("wlms", after Ernst et al. 2013).

The recent signal is split by the causal a-trous Haar transform into ``scales`` detail
bands and a smooth continuum: ``c_0 = x``,
``c_j(k) = (c_{j-1}(k) + c_{j-1}(k - 2^(j-1))) / 2`` (the mean of the last ``2^j``
samples) and ``W_j(k) = c_{j-1}(k) - c_j(k)``, so that ``x = W_1 + ... + W_J + c_J``. The
regressor holds, per scale ``j``, the ``coefficients`` values ``W_j(k - i 2^j)``
(``i = 0, 1, ...``; the multiscale autoregressive lags of Renaud et al. 2005), and the
continuum's change ``c_J(k - i 2^J) - c_J(k)`` (``i = 1 .. coefficients``). One LMS filter
on these coefficients per lead predicts the motion relative to the latest sample, learnt
with the power-normalised NLMS of :mod:`control_core.predictors.nlms`: the bands are
nearly uncorrelated and scaled to unit power, so LMS converges far faster than on raw
lagged samples.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from control_core.predictors.base import params_from_profile
from control_core.predictors.history import check_field
from control_core.predictors.nlms import LmsParams, LmsPredictor
from control_core.profile import Profile


@dataclasses.dataclass(frozen=True)
class WlmsParams(LmsParams):
    """Parameters of the wLMS predictor (defaults tuned at 50 Hz, leads 0.3-0.5 s), beyond
    those of :class:`~control_core.predictors.nlms.LmsParams`.

    Parameters
    ----------
    scales : int, 1 .. 8
        Detail bands ``J``; the regressor reaches ``(coefficients + 1) * 2^J`` samples back.
    coefficients : int, 1 .. 32
        Coefficients per band (and continuum changes).
    """

    scales: int = 6
    coefficients: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        check_field(1 <= self.scales <= 8, "scales", self.scales, "in 1 .. 8")
        check_field(1 <= self.coefficients <= 32, "coefficients", self.coefficients, "in 1 .. 32")


def _mean_row(n: int, lag: int, width: int) -> np.ndarray:
    """Row on a window of ``n`` (oldest first): the mean of ``width`` samples, the newest
    ``lag`` ticks before the latest."""
    row = np.zeros(n)
    row[n - lag - width : n - lag] = 1.0 / width
    return row


def haar_features(scales: int, coefficients: int) -> np.ndarray:
    """Feature map of the a-trous Haar regressor (module docstring).

    Returns
    -------
    ndarray, shape ((scales + 1) * coefficients, (coefficients + 1) * 2**scales)
        Detail coefficients of band 1, ..., band ``scales``, then the continuum changes;
        on a window ordered oldest first. Each row sums to zero.
    """
    n = (coefficients + 1) * 2**scales
    rows = [
        _mean_row(n, i * 2**j, 2 ** (j - 1)) - _mean_row(n, i * 2**j, 2**j)
        for j in range(1, scales + 1)
        for i in range(coefficients)
    ]
    smooth = 2**scales
    rows += [
        _mean_row(n, i * smooth, smooth) - _mean_row(n, 0, smooth)
        for i in range(1, coefficients + 1)
    ]
    return np.array(rows)


def build(profile: Profile) -> LmsPredictor:
    """The wLMS predictor for one axis, with the profile's ``[predictors.wlms]``."""
    params = params_from_profile(WlmsParams, profile, "wlms")
    features = haar_features(params.scales, params.coefficients)
    return LmsPredictor(features, params, profile.ts_s)
