"""The simulated couch: five per-axis plant models (paper 2.3, figures 1-3), stepped at Ts.

Every model takes the absolute drive voltage, holds it for one sample Ts, and returns the
fine-potentiometer reading at the end of the tick. Common to all (class `CouchModel`):

- input saturation: the drive is clipped to ``[interface.v_min, interface.v_max]``, then
  taken relative to ``interface.v_zero`` (``u``, V);
- output saturation: the position is clipped to ``axes[axis].range_mm``; a clipped couch
  sits at its end stop with zero velocity;
- potentiometer: ``round((y / mm_per_v + noise) / lsb) * lsb * mm_per_v`` (nearest code,
  ties to even) with ``lsb = 2 * adc_full_scale_v / 2**adc_bits`` (V) and Gaussian noise of
  std ``noise_v`` (V) drawn from the model's generator, one sample per reading.

The dead zone ``(lo, hi) = plant.dead_zone_v`` maps ``u`` to ``x = u - hi`` above ``hi``,
``u - lo`` below ``lo`` and 0 between. ``vc`` is the commanded steady-state velocity (mm/s);
the velocity follows it with the lag ``dv/dt = (vc - v) / T``, ``dy/dt = v``,
``T = plant.time_constant_s``:

- ``linear``: ``vc = k u``, ``k = max_velocity / rel_max``;
- ``linear-dz``: ``vc = k x``, ``k = max_velocity / (rel_max - hi)``;
- ``nonlinear`` (figure 1): ``vc = gain sign(x) LUT(|x|)``, the look-up table interpolated
  linearly and held at its last value beyond it;
- ``friction`` (figure 2): static friction holds a couch at rest until ``u > hi`` or
  ``u < lo``; a moving couch sees the Coulomb threshold ``c = coulomb_fraction * hi``
  (forward) or ``coulomb_fraction * lo`` (backward), ``vc = k (u - c)``,
  ``k = max_velocity / (rel_max - coulomb_fraction * hi)``; when the velocity reaches zero
  the couch sticks there, exactly, until it breaks away again;
- ``bilinear`` (figure 3, equation 1), discrete at Ts, see below.

The input is constant over a tick, so the first four use the exact zero-order-hold
solution. ``friction`` solves the tick piecewise exactly: the instant the velocity reaches
zero is computed in closed form, the couch sticks there and, if the input is beyond the
breakaway threshold, starts again in the opposite direction for the rest of the tick. This is
the limit of integrating with ever finer sub-steps, with no sub-step error and no chatter.

Bilinear model. Equation (1) as printed has the characteristic polynomial
``1 + (a1 - 1) z^-1 + a1 z^-2``, which does not contain the integrator ``1 - z^-1`` that the
text (``w(k) = u(k) / (1 - z^-1)``) and figure 3 describe. Implemented is the consistent
``(1 - z^-1)(1 + a1 z^-1) = 1 + (a1 - 1) z^-1 - a1 z^-2``::

    y(k) = -(a1 - 1) y(k-1) + a1 y(k-2) + b0 u(k-1)
           + eta01 w(k-1) x(k-1) - eta01 w(k-2) x(k-2),      w(k) = w(k-1) + u(k)

with ``u`` the dead-zone output (V), ``x = y`` the model's own noise-free position (the paper
uses an observer estimate), and the paper's ``e(k) - e(k-1)`` being the potentiometer noise,
added to the reading only. The velocity is ``(y(k) - y(k-1)) / Ts``. The pole of the
recursion is ``-a1 + eta01 w``: at an end stop ``w`` is held (anti-windup), otherwise a couch
pushed against its stop would integrate ``w`` until the model became unstable.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from control_core.piecewise import PiecewiseLinear
from control_core.profile import AXES, PLANT_MODELS, Profile, ProfileError


class CouchModel(ABC):
    """One simulated couch axis, stepped at the profile's sample time.

    Parameters
    ----------
    profile : Profile
        Interface, axis, potentiometer and plant values.
    axis : {"lat", "long", "vert"}
    rng : numpy.random.Generator
        Source of the potentiometer noise (same seed, same readings).

    Raises
    ------
    ValueError
        Unknown axis.
    ProfileError
        The dead zone does not lie inside the interface range.
    """

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        if axis not in AXES:
            raise ValueError(f"unknown axis {axis!r} (known: {', '.join(AXES)})")
        iface, pot, plant = profile.interface, profile.potentiometer, profile.plant
        self._ts = profile.ts_s
        self._v_min, self._v_max, self._v_zero = iface.v_min, iface.v_max, iface.v_zero
        self._rel_max = iface.rel_max
        self._max_velocity = iface.max_velocity_mm_s
        self._dz_lo, self._dz_hi = plant.dead_zone_v
        if not (iface.rel_min < self._dz_lo and self._dz_hi < iface.rel_max):
            raise ProfileError(
                f"plant.dead_zone_v {plant.dead_zone_v} must lie inside the interface range "
                f"({iface.rel_min}, {iface.rel_max}) V relative to v_zero"
            )
        self._y_min, self._y_max = profile.axes[axis].range_mm
        self._mm_per_v = profile.axes[axis].fine_mm_per_v
        self._lsb_v = 2.0 * pot.adc_full_scale_v / 2**pot.adc_bits
        self._lsb_mm = self._lsb_v * self._mm_per_v
        self._noise_v = pot.noise_v
        self._normal = rng.standard_normal
        self._y = 0.0
        self._v = 0.0

    @property
    def position_mm(self) -> float:
        """True table-top position relative to the start (mm), within ``range_mm``."""
        return self._y

    @property
    def velocity_mm_s(self) -> float:
        """True table-top velocity (mm/s); 0 at an end stop."""
        return self._v

    def step(self, drive_v: float) -> float:
        """Hold a drive voltage for one sample and read the potentiometer.

        Parameters
        ----------
        drive_v : float
            Absolute drive voltage (V); clipped to ``[interface.v_min, interface.v_max]``.

        Returns
        -------
        float
            Potentiometer reading (mm) at the end of the tick.

        Raises
        ------
        ValueError
            `drive_v` is NaN.
        """
        drive_v = float(drive_v)
        if drive_v != drive_v:
            raise ValueError("drive_v is NaN")
        y = self._advance(min(max(drive_v, self._v_min), self._v_max) - self._v_zero)
        if y >= self._y_max:
            self._stop_at(self._y_max)
        elif y <= self._y_min:
            self._stop_at(self._y_min)
        return self.read()

    def read(self) -> float:
        """Potentiometer reading (mm) of the current position, with a fresh noise sample."""
        volts = self._y / self._mm_per_v + self._noise_v * self._normal()
        return round(volts / self._lsb_v) * self._lsb_mm

    @abstractmethod
    def _advance(self, u: float) -> float:
        """Advance the dynamics by Ts under the relative input u (V); return the position."""

    def _stop_at(self, y_mm: float) -> None:
        """Put the couch at rest at an end stop."""
        self._y = y_mm
        self._v = 0.0

    def _dead_zone(self, u: float) -> float:
        """Asymmetric dead zone: volts beyond the edge, 0 inside."""
        if u > self._dz_hi:
            return u - self._dz_hi
        if u < self._dz_lo:
            return u - self._dz_lo
        return 0.0


class _VelocityLag(CouchModel):
    """Velocity lag plus integrator, advanced by the exact zero-order-hold solution."""

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        super().__init__(profile, axis, rng)
        self._tau = profile.plant.time_constant_s
        self._p = math.exp(-self._ts / self._tau)
        self._tau_1mp = self._tau * (1.0 - self._p)

    def _lag(self, vc: float) -> float:
        """One tick under the commanded velocity vc (mm/s); return the position."""
        dv = self._v - vc
        self._y += vc * self._ts + dv * self._tau_1mp
        self._v = vc + dv * self._p
        return self._y


class LinearCouch(_VelocityLag):
    """``linear``: ``vc = k u`` with ``k = max_velocity_mm_s / rel_max`` (mm/s per V)."""

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        super().__init__(profile, axis, rng)
        self._k = self._max_velocity / self._rel_max

    def _advance(self, u: float) -> float:
        return self._lag(self._k * u)


class LinearDeadZoneCouch(_VelocityLag):
    """``linear-dz``: ``vc = k x``, x the dead-zone output, ``k = max_velocity / (rel_max - hi)``"""

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        super().__init__(profile, axis, rng)
        self._k = self._max_velocity / (self._rel_max - self._dz_hi)

    def _advance(self, u: float) -> float:
        return self._lag(self._k * self._dead_zone(u))


class NonlinearCouch(_VelocityLag):
    """``nonlinear``: ``vc = gain sign(x) LUT(|x|)``, x the dead-zone output (paper figure 1)."""

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        super().__init__(profile, axis, rng)
        plant = profile.plant
        self._speed = PiecewiseLinear(plant.lut_v, [plant.gain * m for m in plant.lut_mm_s])

    def _advance(self, u: float) -> float:
        x = self._dead_zone(u)
        return self._lag(math.copysign(self._speed(abs(x)), x))


class FrictionCouch(_VelocityLag):
    """``friction``: static (breakaway) and Coulomb friction switched on the velocity (figure 2).

    At rest (velocity exactly 0) the couch breaks away only when ``u > hi`` or ``u < lo``;
    moving forward it keeps moving while ``u > coulomb_fraction * hi``, backward while
    ``u < coulomb_fraction * lo``.
    """

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        super().__init__(profile, axis, rng)
        cf = profile.plant.coulomb_fraction
        self._c_hi, self._c_lo = cf * self._dz_hi, cf * self._dz_lo
        self._k = self._max_velocity / (self._rel_max - self._c_hi)

    def _advance(self, u: float) -> float:
        v = self._v
        if v == 0.0:
            return self._break_away(u, self._ts)
        vc = self._k * (u - (self._c_hi if v > 0.0 else self._c_lo))
        if (vc + (v - vc) * self._p > 0.0) == (v > 0.0):
            return self._lag(vc)
        # The velocity reaches zero at t_stop within the tick; vc and v have opposite signs.
        t_stop = min(self._tau * math.log1p(-v / vc), self._ts)
        self._y += vc * t_stop + v * self._tau
        self._v = 0.0
        return self._break_away(u, self._ts - t_stop)

    def _break_away(self, u: float, dt: float) -> float:
        """From rest, move for dt (s) if u is beyond the static-friction band; return y."""
        if u > self._dz_hi:
            vc = self._k * (u - self._c_hi)
        elif u < self._dz_lo:
            vc = self._k * (u - self._c_lo)
        else:
            return self._y
        rise = -math.expm1(-dt / self._tau)
        self._y += vc * (dt - self._tau * rise)
        self._v = vc * rise
        return self._y


class BilinearCouch(CouchModel):
    """``bilinear``: the corrected equation (1) at Ts (see the module docstring).

    Uses ``plant.bilinear``: ``a1`` in (-1, 0), ``b0`` (mm per V per sample) and ``eta01``
    (1/(V sample)); the steady velocity is ``b0 x / ((1 + a1) Ts)`` when ``eta01 = 0``.
    """

    def __init__(self, profile: Profile, axis: str, rng: np.random.Generator) -> None:
        super().__init__(profile, axis, rng)
        bl = profile.plant.bilinear
        self._a1, self._b0, self._eta = bl.a1, bl.b0, bl.eta01
        self._y_prev = 0.0  # y(k-1)
        self._w = 0.0  # w(k-1), the integrated dead-zone output (V sample)
        self._w_prev = 0.0  # w(k-2)

    def _advance(self, u: float) -> float:
        ud = self._dead_zone(u)
        y, y_prev, w_prev = self._y, self._y_prev, self._w
        w = w_prev + ud
        y_new = (
            (1.0 - self._a1) * y
            + self._a1 * y_prev
            + self._b0 * ud
            + self._eta * (w * y - w_prev * y_prev)
        )
        self._w_prev, self._w = w_prev, w
        self._y_prev, self._y = y, y_new
        self._v = (y_new - y) / self._ts
        return y_new

    def _stop_at(self, y_mm: float) -> None:
        super()._stop_at(y_mm)
        self._y_prev = y_mm
        self._w = self._w_prev


_MODELS: dict[str, type[CouchModel]] = {
    "linear": LinearCouch,
    "linear-dz": LinearDeadZoneCouch,
    "friction": FrictionCouch,
    "nonlinear": NonlinearCouch,
    "bilinear": BilinearCouch,
}


def make_couch_model(
    model: str, profile: Profile, axis: str, rng: np.random.Generator
) -> CouchModel:
    """Build one simulated couch axis, at rest at 0 mm.

    Parameters
    ----------
    model : {"linear", "linear-dz", "friction", "nonlinear", "bilinear"}
        One of `control_core.profile.PLANT_MODELS`.
    profile : Profile
    axis : {"lat", "long", "vert"}
    rng : numpy.random.Generator
        Potentiometer noise source.

    Raises
    ------
    ValueError
        Unknown model or axis.
    """
    try:
        cls = _MODELS[model]
    except KeyError:
        raise ValueError(
            f"unknown plant model {model!r} (known: {', '.join(PLANT_MODELS)})"
        ) from None
    return cls(profile, axis, rng)
