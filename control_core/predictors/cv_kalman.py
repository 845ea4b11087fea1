"""The paper's constant-velocity Kalman filter predictor (paper 2.5, after Putra et al. 2008)."""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_discrete_white_noise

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
    ``R = measurement_noise_mm**2``.

    The filter starts at the first valid sample with ``x = [z, 0]`` and
    ``P = diag(R, INITIAL_VELOCITY_STD_MM_S**2)``. Each later tick runs predict, then
    update when a sample is present (a non-finite sample counts as none). The equations
    are written out in floats: :class:`filterpy.kalman.KalmanFilter`, general in its
    dimensions, costs ten times as much per tick for these two states (the tests check
    this filter against it).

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
        q = Q_discrete_white_noise(2, dt=self.ts_s, var=params.accel_noise_mm_s2**2)
        self._q = (float(q[0, 0]), float(q[0, 1]), float(q[1, 1]))
        self._r = params.measurement_noise_mm**2
        self.reset()

    def reset(self) -> None:
        """Forget every sample; the next valid sample re-initialises the filter."""
        self._ready = False
        self._position = self._velocity = 0.0
        # P = [[p_pp, p_pv], [p_pv, p_vv]] (mm^2, mm^2/s, mm^2/s^2)
        self._p_pp, self._p_pv, self._p_vv = self._r, 0.0, INITIAL_VELOCITY_STD_MM_S**2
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
                self._predict()
            return
        if not self._ready:
            self._position = float(z_mm)
            self._ready = True
            return
        self._predict()
        self._correct(float(z_mm))

    def _predict(self) -> None:
        """``x <- F x``, ``P <- F P F' + Q``."""
        ts = self.ts_s
        q_pp, q_pv, q_vv = self._q
        self._position += ts * self._velocity
        p_pv_new = self._p_pv + ts * self._p_vv
        self._p_pp += ts * (self._p_pv + p_pv_new) + q_pp
        self._p_pv = p_pv_new + q_pv
        self._p_vv += q_vv

    def _correct(self, z: float) -> None:
        """Kalman update with ``z = position + noise``: ``P <- (I - K H) P``."""
        s = self._p_pp + self._r
        gain_p, gain_v = self._p_pp / s, self._p_pv / s
        innovation = z - self._position
        self._position += gain_p * innovation
        self._velocity += gain_v * innovation
        self._p_vv -= gain_v * self._p_pv
        self._p_pv -= gain_p * self._p_pv
        self._p_pp -= gain_p * self._p_pp
        self._innovation_mm = innovation
        self._mahalanobis = abs(innovation) / math.sqrt(s)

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
        return self._position + (self.ts_s * self._velocity) * leads

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples, >= 0), in floats."""
        return self._position + (self.ts_s * self._velocity) * lead if self._ready else 0.0

    @property
    def ready(self) -> bool:
        """True once a valid sample has initialised the filter."""
        return self._ready

    @property
    def position_mm(self) -> float:
        """Filtered target position at the latest tick (mm); 0 before the first sample."""
        return self._position

    @property
    def velocity_mm_s(self) -> float:
        """Estimated target velocity at the latest tick (mm/s); 0 before the first sample."""
        return self._velocity

    @property
    def covariance(self) -> np.ndarray:
        """The state error covariance P at the latest tick (mm^2, mm^2/s, mm^2/s^2)."""
        return np.array([[self._p_pp, self._p_pv], [self._p_pv, self._p_vv]])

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
