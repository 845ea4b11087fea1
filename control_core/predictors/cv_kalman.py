"""The paper's constant-velocity Kalman filter predictor (paper 2.5, after Putra et al. 2008)."""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from control_core.predictors.base import valid_sample
from control_core.profile import CvKalman, Profile

INITIAL_VELOCITY_STD_MM_S = 100.0
"""Prior velocity standard deviation (mm/s) at the first sample of a CV filter.

Far above breathing velocities (tens of mm/s at most), so the first few samples set the
velocity estimate and the filter reaches its steady state within a few ticks.
"""


class CvKalmanPredictor:
    """Constant-velocity Kalman filter predictor (paper 2.5, after Putra et al. 2008).

    State ``x = [position (mm), velocity (mm/s)]``, ``F = [[1, ts], [0, 1]]``,
    ``H = [[1, 0]]``, ``Q`` the discrete white-noise acceleration model
    (``filterpy.common.Q_discrete_white_noise(2, ts, accel_noise_mm_s2**2)``),
    ``R = measurement_noise_mm**2``. Built on :class:`filterpy.kalman.KalmanFilter`.

    The filter starts at the first valid sample with ``x = [z, 0]`` and
    ``P = diag(R, INITIAL_VELOCITY_STD_MM_S**2)``. Each later tick runs predict, then
    update when a sample is present (a non-finite sample counts as none).

    Parameters
    ----------
    params : CvKalman
        ``accel_noise_mm_s2 > 0`` (mm/s^2, std of the white acceleration) and
        ``measurement_noise_mm > 0`` (mm, std of the tracker noise).
    ts_s : float > 0
        Sample time (s), the interval between calls to :meth:`update`.

    Raises
    ------
    ValueError
        If ``ts_s`` is not positive.
    """

    def __init__(self, params: CvKalman, ts_s: float) -> None:
        if not ts_s > 0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.params = params
        self.ts_s = float(ts_s)
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.F = np.array([[1.0, self.ts_s], [0.0, 1.0]])
        kf.H = np.array([[1.0, 0.0]])
        kf.Q = Q_discrete_white_noise(2, dt=self.ts_s, var=params.accel_noise_mm_s2**2)
        kf.R = np.array([[params.measurement_noise_mm**2]])
        kf.inv = np.reciprocal  # S is 1x1: its inverse is 1/S, a third of update's cost
        self._kf = kf
        self.reset()

    def reset(self) -> None:
        """Forget every sample; the next valid sample re-initialises the filter."""
        self._ready = False
        self._kf.x = np.zeros((2, 1))
        self._kf.P = np.diag([self.params.measurement_noise_mm**2, INITIAL_VELOCITY_STD_MM_S**2])
        self._innovation_mm = math.nan
        self._mahalanobis = math.nan

    def update(self, z_mm: float | None) -> None:
        """Advance one tick with tracker sample ``z_mm`` (mm) or ``None`` (no sample).

        Without a sample the filter only predicts (the line continues); before the first
        valid sample nothing happens.
        """
        self._innovation_mm = math.nan
        self._mahalanobis = math.nan
        if not valid_sample(z_mm):
            if self._ready:
                self._kf.predict()
            return
        if not self._ready:
            self._kf.x = np.array([[float(z_mm)], [0.0]])
            self._ready = True
            return
        self._kf.predict()
        self._kf.update(float(z_mm))
        innovation = float(self._kf.y[0, 0])
        self._innovation_mm = innovation
        self._mahalanobis = abs(innovation) / math.sqrt(float(self._kf.S[0, 0]))

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """Exact CV forecast ``x0 + leads * ts * x1`` (mm); zeros before the first sample.

        Parameters
        ----------
        leads : ndarray of int >= 0
            Samples after the latest tick.
        """
        leads = np.asarray(leads, dtype=float)
        if not self._ready:
            return np.zeros_like(leads)
        x = self._kf.x
        return x[0, 0] + (self.ts_s * x[1, 0]) * leads

    @property
    def ready(self) -> bool:
        """True once a valid sample has initialised the filter."""
        return self._ready

    @property
    def position_mm(self) -> float:
        """Filtered target position at the latest tick (mm); 0 before the first sample."""
        return float(self._kf.x[0, 0])

    @property
    def velocity_mm_s(self) -> float:
        """Estimated target velocity at the latest tick (mm/s); 0 before the first sample."""
        return float(self._kf.x[1, 0])

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the state error covariance P at the latest tick (mm^2, mm^2/s, mm^2/s^2)."""
        return self._kf.P.copy()

    @property
    def innovation_mm(self) -> float:
        """Latest sample minus its one-step prediction (mm).

        NaN on ticks without a sample and at the initialising sample (no prediction yet).
        """
        return self._innovation_mm

    @property
    def mahalanobis(self) -> float:
        """``|innovation| / sqrt(S)``, the innovation in units of its predicted std (>= 0).

        NaN whenever :attr:`innovation_mm` is. Values well above 3 flag an implausible sample.
        """
        return self._mahalanobis


def build(profile: Profile) -> CvKalmanPredictor:
    """The profile's CV Kalman predictor for one axis."""
    return CvKalmanPredictor(profile.cv_kalman, profile.ts_s)
