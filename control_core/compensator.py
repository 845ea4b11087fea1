"""Dead-zone inverse compensator (paper 2.6).

The couch's interface ignores requests inside an asymmetric dead zone ``(-neg, +pos)`` and
its velocity grows non-linearly with the request beyond it. The compensator maps the
controller's linear-domain command ``u`` (V) to the interface request ``u_c`` (V, relative
to the zero-motion voltage) so that dead zone and compensator together look linear::

    u >  small:  u_c = pos_offset + beyond(u)
    u < -small:  u_c = -neg_offset - beyond(-u)
    otherwise:   u_c = 0

With constant gains (the paper's usual choice) ``beyond(u)`` is ``f_pos * u`` or
``f_neg * u``. With the couch's measured velocity curve (``velocity_curve_v``,
``velocity_curve_mm_s``) it is the request beyond the edge at which the couch moves at the
model's ``K * u`` (mm/s), so compensator and couch look like the controller's model at
every speed, not only on average.

``small`` is a narrow symmetric dead zone that keeps tiny tracking errors from chattering
the couch across the interface's dead zone. The output is not clipped: rate, range and
interface limits are applied downstream; a profile is validated so that the controller's
interface range maps inside the interface (with a curve: forwards; a backward request the
interface cannot give is clipped there).
"""

from __future__ import annotations

from control_core.piecewise import PiecewiseLinear
from control_core.profile import Compensator


class DeadZoneInverse:
    """The paper's compensator: the dead-zone offsets, then constant gains ``f_pos``,
    ``f_neg`` or the inverse of the couch's velocity curve.

    Parameters
    ----------
    params : Compensator
        ``small_offset_v`` in [0, 0.5] V; ``pos_offset_v``, ``neg_offset_v`` >= 0 (V, the
        dead-zone edges ``+pos`` and ``-neg``); ``f_pos``, ``f_neg`` > 0 (V/V); optionally
        the velocity curve (V beyond the edge -> mm/s).
    model_gain_mm_s_per_v : float > 0
        K, the controller model's velocity per volt: with a curve, a command u asks for
        ``K * u`` mm/s.
    """

    def __init__(self, params: Compensator, model_gain_mm_s_per_v: float) -> None:
        self.params = params
        self._small = params.small_offset_v
        self._pos, self._neg = params.pos_offset_v, params.neg_offset_v
        self._f_pos, self._f_neg = params.f_pos, params.f_neg
        self._gain = model_gain_mm_s_per_v
        self._speed_of = (
            PiecewiseLinear(params.velocity_curve_v, params.velocity_curve_mm_s)
            if params.velocity_curve_v
            else None
        )
        self._volts_for = self._speed_of.inverse() if self._speed_of else None

    def apply(self, u_v: float) -> float:
        """Interface request (V, relative to zero motion) for controller command ``u_v`` (V).

        Exactly at ``±small_offset_v`` the result is 0.
        """
        if u_v > self._small:
            return self._pos + self._beyond(u_v, self._f_pos)
        if u_v < -self._small:
            return -self._neg - self._beyond(-u_v, self._f_neg)
        return 0.0

    def command_of(self, request_v: float) -> float:
        """The controller command (V) that :meth:`apply` turns into ``request_v`` (V,
        relative to zero motion); 0 for a request inside the dead zone. For reading logged
        drive voltages back into the controller's domain."""
        if request_v > self._pos:
            return self._command(request_v - self._pos, self._f_pos)
        if request_v < -self._neg:
            return -self._command(-request_v - self._neg, self._f_neg)
        return 0.0

    def _beyond(self, command_v: float, gain: float) -> float:
        """Request beyond the dead-zone edge (V) for a command of magnitude ``command_v``."""
        if self._volts_for is None:
            return gain * command_v
        return self._volts_for(self._gain * command_v)

    def _command(self, beyond_v: float, gain: float) -> float:
        """Command magnitude (V) whose request lies ``beyond_v`` past the edge."""
        if self._speed_of is None:
            return beyond_v / gain
        return self._speed_of(beyond_v) / self._gain
