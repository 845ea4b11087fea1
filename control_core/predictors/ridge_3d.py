"""Online ridge regression on every axis' history ("ridge-3d").

The axes of a breathing target move with one rhythm, but their tracker noise is
independent, and the small ones are mostly noise: on the corpus `lat` moves 0.1-0.3 times
as much as `long` with the same 0.1 mm noise, and a one-axis ridge leaves it at a relative
RMSE of 0.39-0.58 where the same signal without noise gives 0.19-0.53. Regressing each
axis' future on the regressors of all axes lets the small axes borrow the shape of the
large one (and an axis that lags another read its future from it).

Each axis keeps a one-axis :class:`~control_core.predictors.ridge.RidgePredictor` for its
history and regressor, its predict-through in marker loss (continued with the one-axis
one-step forecast: iterating the joint one compounds the errors of every axis, and on a
test trace with frequent gaps left its forecasts in the gaps 1.3-1.7 times as far off),
and the forecast until the joint fit, which waits for ``n_axes`` times the one-axis
warm-up (the same pairs per weight). The joint model forecasts axis ``i``, ``L`` samples
ahead, as

    z_hat_i(k + L) = x_i(k) + W_i[L] @ [phi_1(k), ..., phi_m(k)],

with ``phi_j`` axis ``j``'s binned regressor, and learns every ``W_i`` from one set of
forgotten moments (the regressor is the same for every axis), refitted every
``refit_interval`` pairs with the parameters of ``[predictors.ridge-3d]``
(:class:`~control_core.predictors.ridge.RidgeParams`).

The axes of a chain share one :class:`JointRidge`, which takes each tick's whole frame
(:meth:`JointRidge.take`) before the axes' predictors update: a
:class:`~control_core.predictors.base.PredictorBank` does this. Built for one axis alone
(``make_predictor``), it forecasts as ``ridge`` does.
"""

from __future__ import annotations

import numpy as np

from control_core.predictors.base import PredictorBank, params_from_profile
from control_core.predictors.ridge import RidgeParams, RidgePredictor
from control_core.profile import Profile


class JointRidge:
    """The joint ridge model of ``n_axes`` axes.

    Parameters
    ----------
    params : RidgeParams
    ts_s : float > 0
        Sample time (s).
    n_axes : int >= 1
    """

    def __init__(self, params: RidgeParams, ts_s: float, n_axes: int) -> None:
        if n_axes < 1:
            raise ValueError(f"n_axes must be >= 1, got {n_axes}")
        self.params, self._ts = params, ts_s
        # as many pairs per weight before the first fit as the one-axis ridge has: on
        # breath-irregular seed 1 a fit after warmup_s (5 s) left lat's residual over the
        # first 30 s at 2.22 times its motion, against 1.24 with the one-axis ridge
        self._warmup = n_axes * params.warmup_pairs(ts_s)
        self._d = params.taps
        self._weights = np.zeros((n_axes, params.max_lead + 1, self._d * n_axes))
        self._phi = np.zeros(self._d * n_axes)  # the joint regressor of the latest tick
        self._pair_phi = np.zeros(self._d * n_axes)  # that of the pair being learnt
        self.axes = [RidgePredictor(params, ts_s) for _ in range(n_axes)]
        self.takes = 0
        """Frames taken since construction (never reset)."""
        self.reset()

    def reset(self) -> None:
        """Forget every sample and everything learnt, on every axis."""
        n, lead = len(self.axes), self.params.max_lead
        self._weights[:] = 0.0
        self._phi[:] = 0.0
        for axis in self.axes:
            axis.reset()
        self._moments = self.params.new_moments(self._d * n, n * lead, self._ts)
        self.trained = False

    def take(self, frame: np.ndarray | None) -> None:
        """Take one tick's tracker frame (mm, one value per axis), or None when the marker
        is lost; a non-finite value is no sample on its axis. A pair is learnt only when
        every axis completes one."""
        for i, axis in enumerate(self.axes):
            axis.update(None if frame is None else float(frame[i]))
        self.takes += 1
        self._gather(self._phi, ago=0)
        if frame is not None and all(axis.pair_complete for axis in self.axes):
            self._learn()

    def _gather(self, out: np.ndarray, ago: int) -> None:
        """Write the axes' regressors of the tick ``ago`` ticks back into ``out``, axis 0's
        bins first (no allocation in the tick)."""
        for i, axis in enumerate(self.axes):
            out[i * self._d : (i + 1) * self._d] = axis.regressor(ago)

    def _learn(self) -> None:
        lead = self.params.max_lead
        self._gather(self._pair_phi, ago=lead)
        motion = np.concatenate([axis.motion_since(lead) for axis in self.axes])
        if self._moments.add(self._pair_phi, motion) and self._moments.pairs >= self._warmup:
            solution = self._moments.solve(self.params.regularisation)
            for i in range(len(self.axes)):
                self._weights[i, 1:] = solution[:, i * lead : (i + 1) * lead].T
            self.trained = True

    def _one_axis(self, axis: RidgePredictor) -> bool:
        """The axis forecasts with its one-axis ridge: before the joint fit, before its
        first sample, and while it holds through a long gap."""
        return not self.trained or not axis.ready or axis.holding

    def weights(self, i: int) -> np.ndarray:
        """A copy of axis ``i``'s joint weights, shape (max_lead + 1, d * n_axes): row ``L``
        maps the joint regressor (axis 0's bins first) to the motion ``L`` samples ahead
        relative to the latest sample (row 0 is zero)."""
        return self._weights[i].copy()

    def forecast(self, i: int, leads: np.ndarray) -> np.ndarray:
        """Axis ``i``'s predicted target (mm) ``leads`` samples after the latest tick: the
        one-axis ridge's until the joint fit and while holding through a long gap."""
        axis = self.axes[i]
        if self._one_axis(axis):
            return axis.forecast(leads)
        rows = np.minimum(np.asarray(leads), self.params.max_lead)
        return axis.latest + self._weights[i, rows] @ self._phi

    def forecast_at(self, i: int, lead: int) -> float:
        """:meth:`forecast` of axis ``i`` at one lead (samples, >= 0)."""
        axis = self.axes[i]
        if self._one_axis(axis):
            return axis.forecast_at(lead)
        return axis.latest + float(self._weights[i, min(lead, self.params.max_lead)] @ self._phi)


class JointRidgeAxis:
    """One axis' view of a :class:`JointRidge` (a :class:`~control_core.predictors.Predictor`),
    whose tick's frame the model has taken before ``update``, which only checks that it
    was (the sample itself is the frame's).

    Parameters
    ----------
    model : JointRidge
    index : int
        The axis' index in the model's frames.
    """

    def __init__(self, model: JointRidge, index: int) -> None:
        self.model, self.index = model, index
        self._takes_seen = model.takes  # the model's frame count at this view's last update

    def update(self, z_mm: float | None) -> None:
        """Take this tick's sample (mm), or ``None``.

        Raises
        ------
        RuntimeError
            If the model was not given this tick's frame first.
        """
        if self.model.takes == self._takes_seen:
            raise RuntimeError(
                f"ridge-3d axis {self.index}: no frame taken since this axis' last update; "
                "take() each tick's frame before the axes update"
            )
        self._takes_seen = self.model.takes

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """Predicted target (mm) ``leads`` samples after the latest tick."""
        return self.model.forecast(self.index, leads)

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples, >= 0)."""
        return self.model.forecast_at(self.index, lead)

    @property
    def ready(self) -> bool:
        """True once the model has taken a frame with a valid sample."""
        return self.model.axes[self.index].ready

    @property
    def trained(self) -> bool:
        """True once the forecast stops holding: the axis' one-axis ridge has been fitted
        (it forecasts until the joint fit, ``n_axes`` times later)."""
        return self.model.axes[self.index].trained

    def reset(self) -> None:
        """Forget everything; a shared model forgets every axis."""
        self.model.reset()


def _params(profile: Profile) -> RidgeParams:
    return params_from_profile(RidgeParams, profile, "ridge-3d")


def build_bank(profile: Profile, n_axes: int) -> PredictorBank:
    """ridge-3d for ``n_axes`` axes sharing one model, which the bank feeds each frame."""
    model = JointRidge(_params(profile), profile.ts_s, n_axes)
    views = tuple(JointRidgeAxis(model, i) for i in range(n_axes))
    return PredictorBank(views, (model,))
