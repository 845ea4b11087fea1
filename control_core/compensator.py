"""Dead-zone inverse compensator (paper 2.6).

The couch's interface ignores requests inside an asymmetric dead zone ``(-neg, +pos)`` and
its velocity grows non-linearly with the request beyond it. The compensator maps the
controller's linear-domain command ``u`` (V) to the interface request ``u_c`` (V, relative
to the zero-motion voltage) so that dead zone and compensator together look linear::

    u >  small:  u_c = f_pos * u + pos_offset
    u < -small:  u_c = f_neg * u - neg_offset
    otherwise:   u_c = 0

``small`` is a narrow symmetric dead zone that keeps tiny tracking errors from chattering
the couch across the interface's dead zone. The output is not clipped: rate, range and
interface limits are applied downstream; a profile is validated so that the controller's
interface range maps inside the interface.
"""

from __future__ import annotations

from control_core.profile import Compensator


class DeadZoneInverse:
    """The paper's compensator with constant gains ``f_pos``, ``f_neg``.

    Parameters
    ----------
    params : Compensator
        ``small_offset_v`` in [0, 0.5] V; ``pos_offset_v``, ``neg_offset_v`` >= 0 (V, the
        dead-zone edges ``+pos`` and ``-neg``); ``f_pos``, ``f_neg`` > 0 (V/V).
    """

    def __init__(self, params: Compensator) -> None:
        self.params = params
        self._small = params.small_offset_v
        self._pos, self._neg = params.pos_offset_v, params.neg_offset_v
        self._f_pos, self._f_neg = params.f_pos, params.f_neg

    def apply(self, u_v: float) -> float:
        """Interface request (V, relative to zero motion) for controller command ``u_v`` (V).

        Exactly at ``±small_offset_v`` the result is 0.
        """
        if u_v > self._small:
            return self._f_pos * u_v + self._pos
        if u_v < -self._small:
            return self._f_neg * u_v - self._neg
        return 0.0
