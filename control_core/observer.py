"""Couch position and velocity observer (paper 2.7): a steady-state Kalman filter.

The couch is measured by position only (potentiometers); the controller also needs its
velocity. The observer runs the controller's linear model (:mod:`control_core.linear_model`)
with the commands that actually act on the couch, and corrects it with each position
measurement through a constant gain.

Noise model (per sample Ts), state ``x = [y (mm), v (mm/s)]``::

    x(k+1) = A x(k) + B u(k-d) + [0, w(k)],   w ~ N(0, velocity_noise_mm_s**2)
    y_meas(k) = y(k) + e(k),                   e ~ N(0, measurement_noise_mm**2)

The process noise enters through the velocity only, ``Q = diag(0, velocity_noise_mm_s**2)``:
what the model gets wrong (gain, friction, dead-zone residue, load) changes the velocity, and
the position follows it by integration. The a-priori covariance ``P`` solves the filter's
discrete algebraic Riccati equation once, at construction; the gain is
``M = P C' / (C P C' + R)``. Each tick then costs a handful of float operations.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from control_core.linear_model import DiscreteAxisModel
from control_core.profile import Observer


def steady_state_prior_covariance(model: DiscreteAxisModel, params: Observer) -> np.ndarray:
    """A-priori error covariance of the steady-state filter (mm, mm/s), shape (2, 2).

    The stabilising solution of ``P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q`` with
    ``Q = diag(0, velocity_noise_mm_s**2)`` and ``R = measurement_noise_mm**2``.
    """
    q = np.diag([0.0, params.velocity_noise_mm_s**2])
    r = np.array([[params.measurement_noise_mm**2]])
    return solve_discrete_are(model.a.T, model.c.reshape(2, 1), q, r)


class CouchObserver:
    """Steady-state Kalman observer of the couch position and velocity, one axis.

    Parameters
    ----------
    model : DiscreteAxisModel
        The controller's discretised model; its sample time is the observer's tick.
    params : Observer
        ``measurement_noise_mm > 0`` (mm, std of the position reading) and
        ``velocity_noise_mm_s > 0`` (mm/s, std of the unmodelled velocity change per sample).

    Attributes
    ----------
    gain : ndarray, shape (2,)
        Correction gain ``M`` (1, 1/s): ``x = x_prior + M (y_meas - y_prior)``.
    innovation_std_mm : float > 0
        Predicted std of the innovation, ``sqrt(C P C' + R)`` (mm).
    """

    def __init__(self, model: DiscreteAxisModel, params: Observer) -> None:
        self.model = model
        self.params = params
        p = steady_state_prior_covariance(model, params)
        s = float(p[0, 0]) + params.measurement_noise_mm**2
        gain = p[:, 0] / s
        gain.setflags(write=False)
        self.gain = gain
        self.innovation_std_mm = math.sqrt(s)
        self._m0, self._m1 = float(gain[0]), float(gain[1])
        (self._a00, self._a01), (self._a10, self._a11) = model.a.tolist()
        self._b0, self._b1 = model.b.tolist()
        self.reset()

    def reset(self, position_mm: float = 0.0) -> None:
        """Restart at rest at ``position_mm`` (mm): the prior is ``[position_mm, 0]``."""
        self._y = float(position_mm)
        self._v = 0.0
        self._innovation_mm = math.nan

    def update(self, measured_mm: float, u_acting_v: float) -> tuple[float, float]:
        """Correct the prior with y(k), return (position_mm, velocity_mm_s) at k, then
        predict to k+1 with the command acting during [k, k+1).

        Parameters
        ----------
        measured_mm : float
            Position reading y(k) (mm).
        u_acting_v : float
            u(k-d), the command acting on the couch during [k, k+1), in the controller's
            linear domain (V).

        Returns
        -------
        position_mm, velocity_mm_s : float
            A-posteriori estimate at tick k.
        """
        u = float(u_acting_v)
        innovation = float(measured_mm) - self._y
        y = self._y + self._m0 * innovation
        v = self._v + self._m1 * innovation
        self._innovation_mm = innovation
        self._y = self._a00 * y + self._a01 * v + self._b0 * u
        self._v = self._a10 * y + self._a11 * v + self._b1 * u
        return y, v

    @property
    def innovation_mm(self) -> float:
        """Latest reading minus its prediction (mm); NaN before the first update."""
        return self._innovation_mm

    @property
    def mahalanobis(self) -> float:
        """``|innovation| / innovation_std_mm`` (>= 0); NaN before the first update."""
        return abs(self._innovation_mm) / self.innovation_std_mm

    @property
    def prior(self) -> tuple[float, float]:
        """Predicted (position_mm, velocity_mm_s) for the next tick."""
        return self._y, self._v
