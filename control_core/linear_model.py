"""The controller's linear couch model, discretised once (zero-order hold).

Continuous model (paper 2.3.2, type-1 second order): the velocity v follows the command
with a first-order lag, the position y integrates the velocity::

    dv/dt = (K u - v) / T,    dy/dt = v

State x = [y (mm), v (mm/s)], input u (V, controller domain), output y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_core.profile import Model


@dataclass(frozen=True)
class DiscreteAxisModel:
    """x(k+1) = A x(k) + B u(k), y(k) = C x(k), sampled at ts_s.

    Attributes
    ----------
    a, b, c : ndarray
        Shapes (2, 2), (2,), (2,).
    ts_s : float > 0
        Sample time (s).
    gain_mm_s_per_v : float > 0
        Steady-state velocity per volt, K.
    time_constant_s : float > 0
        Velocity lag, T.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    ts_s: float
    gain_mm_s_per_v: float
    time_constant_s: float


def discretize(gain_mm_s_per_v: float, time_constant_s: float, ts_s: float) -> DiscreteAxisModel:
    """Exact zero-order-hold discretisation of K / (s (T s + 1)).

    Parameters
    ----------
    gain_mm_s_per_v : float > 0
    time_constant_s : float > 0
    ts_s : float > 0
    """
    k, t = gain_mm_s_per_v, time_constant_s
    p = math.exp(-ts_s / t)
    a = np.array([[1.0, t * (1.0 - p)], [0.0, p]])
    b = np.array([k * (ts_s - t * (1.0 - p)), k * (1.0 - p)])
    a.setflags(write=False)
    b.setflags(write=False)
    c = np.array([1.0, 0.0])
    c.setflags(write=False)
    return DiscreteAxisModel(a=a, b=b, c=c, ts_s=ts_s, gain_mm_s_per_v=k, time_constant_s=t)


def from_profile(model: Model, ts_s: float) -> DiscreteAxisModel:
    """The profile's controller model at the loop's sample time."""
    return discretize(model.gain_mm_s_per_v, model.time_constant_s, ts_s)
