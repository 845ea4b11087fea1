"""Shared machinery of the adaptive linear predictors ("ridge", "nlms", "wlms").

Each of them forecasts the target ``L`` samples after the latest tick ``k`` as

    z_hat(k + L) = x(k) + W[L] @ phi(k),    phi(k) = T @ window(k),

where ``x`` is the sample history (real samples and, during marker loss, the predictor's
own one-step forecasts), ``window(k)`` its last ``N`` values (oldest first), ``T`` a fixed
``d x N`` feature map whose rows each sum to zero (so ``phi`` ignores the baseline) and
``W`` one learnt weight row per lead ``1 .. max_lead`` (a direct multi-output model; lead 0
is ``x(k)`` itself). The subclasses differ in ``T`` and in how they learn ``W``; this
module owns the history, the predict-through during marker loss and the forecast.

Training pairs (``phi(k - L)``, ``x(k) - x(k - L)``) are used only when the window at
``k - L`` and every sample up to ``k`` are real: with ``run`` the number of consecutive
real samples ending at ``k``, lead ``L`` is trainable iff ``L <= run - N``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from control_core.predictors.base import valid_sample

IMPUTE_MARGIN = 0.5
"""Imputed samples are clamped to the window's range widened by this fraction each side."""


def check_field(ok: bool, name: str, value: object, rule: str) -> None:
    """Raise ValueError naming parameter ``name`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name} must be {rule}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class LeadParams:
    """Parameters every linear lead predictor has.

    Parameters
    ----------
    max_lead : int, 1 .. 500
        Longest lead learnt (samples). Longer leads get the ``max_lead`` forecast.
    max_gap_s : float > 0
        Longest marker loss (s) predicted through; after it the forecast holds the last
        imputed position until the marker returns.
    """

    max_lead: int = 60
    max_gap_s: float = 3.0

    def __post_init__(self) -> None:
        check_field(1 <= self.max_lead <= 500, "max_lead", self.max_lead, "in 1 .. 500")
        check_field(self.max_gap_s > 0, "max_gap_s", self.max_gap_s, "> 0")


@dataclasses.dataclass(frozen=True)
class BinnedParams(LeadParams):
    """Parameters of a binned-lag regressor (:func:`binned_lags`).

    Parameters
    ----------
    taps : int, 2 .. 100
        Regressor length (bins).
    span_s : float > 0
        History the regressor covers (s).
    """

    taps: int = 32
    span_s: float = 3.2

    def __post_init__(self) -> None:
        super().__post_init__()
        check_field(2 <= self.taps <= 100, "taps", self.taps, "in 2 .. 100")
        check_field(self.span_s > 0, "span_s", self.span_s, "> 0")


def binned_lags(params: BinnedParams, ts_s: float) -> np.ndarray:
    """Feature map of ``params.taps`` bin means over the last ``params.span_s`` seconds,
    each minus the latest sample (mm).

    Bin ``i`` (``0 <= i < taps``) holds the samples ``i*w + 1`` to ``(i+1)*w`` ticks
    before the latest, ``w = max(1, round(span_s / (taps * ts_s)))``: averaging each bin
    rejects tracker noise; ``w = 1`` gives plain lagged differences.

    Returns
    -------
    ndarray, shape (taps, taps*w + 1)
        ``T`` acting on a window ordered oldest first; each row sums to zero.
    """
    w = max(1, round(params.span_s / (params.taps * ts_s)))
    n = params.taps * w + 1
    t = np.zeros((params.taps, n))
    for i in range(params.taps):
        t[i, n - 1 - (i + 1) * w : n - 1 - i * w] = 1.0 / w
    t[:, -1] -= 1.0
    return t


class Ring:
    """The last ``size`` entries (scalars, or rows of ``width``), newest last.

    Stored twice in a buffer of ``2 * size`` so that every window is a contiguous view.
    ``run`` counts the consecutive entries pushed as real ending at the latest one.
    """

    def __init__(self, size: int, width: int | None = None) -> None:
        self.size = size
        self._buf = np.zeros((2 * size,) if width is None else (2 * size, width))
        self._pos = 0  # the latest entry is at _pos and _pos + size
        self.run = 0

    def fill(self, value: float) -> None:
        """Make every entry ``value``, none of them real."""
        self._buf[:] = value
        self.run = 0

    def push(self, value: float | np.ndarray, real: bool = True) -> None:
        """Append one entry, dropping the oldest."""
        self._pos = (self._pos + 1) % self.size
        self._buf[self._pos] = self._buf[self._pos + self.size] = value
        self.run = self.run + 1 if real else 0

    def add(self, deltas: np.ndarray) -> None:
        """Add ``deltas`` (oldest first) to the latest ``len(deltas)`` entries."""
        index = (self._pos - np.arange(len(deltas))[::-1]) % self.size
        self._buf[index] += deltas
        self._buf[index + self.size] += deltas

    def window(self, n: int, ago: int = 0) -> np.ndarray:
        """View of ``n`` entries, oldest first, the newest ``ago`` pushes before the latest.

        ``n + ago`` must not exceed ``size``.
        """
        stop = self._pos + self.size - ago + 1
        return self._buf[stop - n : stop]

    @property
    def latest(self) -> float:
        """The latest entry (of a scalar ring)."""
        return float(self._buf[self._pos])


class LinearLeadPredictor:
    """Base of the adaptive linear predictors: history, predict-through, forecast.

    Subclasses set ``self._weights[1:]`` (one row per lead; row 0 stays zero) in
    :meth:`_learn`, called after every real sample, and clear their learning state in
    :meth:`_reset_learning`. Until they have learnt anything the weights are zero and the
    forecast holds the latest sample.

    Parameters
    ----------
    features : ndarray, shape (d, N)
        Feature map ``T`` on a window of ``N`` samples, oldest first (rows sum to zero).
    params : LeadParams
    ts_s : float > 0
        Sample time (s).

    Raises
    ------
    ValueError
        If ``ts_s`` is not positive.
    """

    def __init__(self, features: np.ndarray, params: LeadParams, ts_s: float) -> None:
        if not ts_s > 0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.params = params
        self.ts_s = float(ts_s)
        self._features = np.asarray(features, dtype=float)
        self._n_window = self._features.shape[1]
        self._max_gap = max(1, round(params.max_gap_s / self.ts_s))
        self._history = Ring(self._n_window + params.max_lead + 1)
        self._phis = Ring(params.max_lead + 1, self._features.shape[0])  # phi(k - L), L >= 0
        self._weights = np.zeros((params.max_lead + 1, self._features.shape[0]))
        self.reset()

    def reset(self) -> None:
        """Forget every sample and everything learnt, as if newly built."""
        self._ready = False
        self._gap = 0
        self._bounds = (-math.inf, math.inf)  # of the imputed samples, set at a gap's start
        self._history.fill(0.0)
        self._phis.fill(0.0)
        self._phi = np.zeros(self._features.shape[0])
        self._weights[:] = 0.0
        self._reset_learning()

    def _reset_learning(self) -> None:
        """Clear the subclass's learning state."""

    def _learn(self) -> None:
        """Learn from the training pairs that the latest (real) sample completes."""

    def update(self, z_mm: float | None) -> None:
        """Take this tick's tracker sample (mm), or ``None``; a non-finite one is none.

        Without a sample the history is continued by the one-step forecast, never learnt
        from; after ``max_gap_s`` the forecast holds. The first sample, and the first after
        a hold, fill the history (a flat past: the forecast starts as a hold).
        """
        if not valid_sample(z_mm):
            if self._ready:
                self._gap += 1
                self._push(self._impute(), real=False)
            return
        if not self._ready or self.holding:
            self._history.fill(float(z_mm))
        elif self._gap:
            self._repair_gap(float(z_mm))
        self._ready = True
        self._gap = 0
        self._push(float(z_mm), real=True)
        self._learn()

    def _push(self, x_mm: float, real: bool) -> None:
        self._history.push(x_mm, real)
        self._phi = self._features @ self._history.window(self._n_window)
        self._phis.push(self._phi)

    def _impute(self) -> float:
        """The pseudo-sample (mm) for a tick without one: the one-step forecast, clamped to
        the range of the window before the gap widened by :data:`IMPUTE_MARGIN` each side;
        the latest sample when holding.
        """
        latest = self._history.latest
        if self.holding:
            return latest
        if self._gap == 1:
            window = self._history.window(self._n_window)
            lo, hi = float(window.min()), float(window.max())
            margin = IMPUTE_MARGIN * (hi - lo)
            self._bounds = (lo - margin, hi + margin)
        return self._one_step()

    def _one_step(self) -> float:
        """The forecast for the next tick (mm), clamped to the gap's bounds."""
        latest = self._history.latest
        step = latest + float(self._weights[1] @ self._phi)
        lo, hi = self._bounds
        return min(max(step, lo), hi) if math.isfinite(step) else latest

    def _repair_gap(self, z_mm: float) -> None:
        """Bend the imputed samples of the gap that ``z_mm`` ends so that they run into it:
        the mismatch between ``z_mm`` and its one-step forecast, added in linearly over
        the gap (zero at its start), removes the step a regressor would otherwise see."""
        g = self._gap
        n = min(g, self._history.size - 1)
        mismatch = z_mm - self._one_step()
        self._history.add(mismatch * np.arange(g - n + 1, g + 1) / (g + 1))

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """Predicted target (mm) ``leads`` samples after the latest tick.

        Parameters
        ----------
        leads : ndarray of int >= 0
            Lead 0 is the latest sample; leads beyond ``max_lead`` get its forecast.

        Returns
        -------
        ndarray of float, the shape of ``leads``
            Zeros before the first sample; the latest sample for every lead while holding.
        """
        leads = np.asarray(leads)
        if not self._ready:
            return np.zeros(leads.shape)
        latest = self._history.latest
        if self.holding:
            return np.full(leads.shape, latest)
        rows = np.minimum(leads, self.params.max_lead)  # leads >= 0: np.clip costs 6x more
        return latest + self._weights[rows] @ self._phi

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples, >= 0), without the array's cost."""
        if not self._ready:
            return 0.0
        latest = self._history.latest
        if self.holding:
            return latest
        return latest + float(self._weights[min(lead, self.params.max_lead)] @ self._phi)

    @property
    def ready(self) -> bool:
        """True once a valid sample has been taken since construction or reset."""
        return self._ready

    @property
    def window_samples(self) -> int:
        """Samples ``N`` the regressor reads (the latest and ``N - 1`` before it)."""
        return self._n_window

    @property
    def weights(self) -> np.ndarray:
        """A copy of the weights, shape (max_lead + 1, d): row ``L`` maps the regressor to
        the motion ``L`` samples ahead relative to the latest sample (row 0 is zero)."""
        return self._weights.copy()

    def _trainable_leads(self) -> int:
        """How many leads (1, 2, ...) the latest sample completes a real training pair for."""
        return max(0, min(self.params.max_lead, self._history.run - self._n_window))

    @property
    def pair_complete(self) -> bool:
        """The latest sample completes a real training pair for every lead up to
        ``max_lead``: :meth:`regressor` ``(max_lead)`` and :meth:`motion_since` are one."""
        return self._trainable_leads() >= self.params.max_lead

    def regressor(self, ago: int = 0) -> np.ndarray:
        """The regressor ``phi`` (view, shape (d,)) of the tick ``ago`` ticks before the
        latest (0 .. ``max_lead``)."""
        return self._phis.window(1, ago=ago)[0]

    def motion_since(self, ago: int) -> np.ndarray:
        """The history's last ``ago`` values minus the value ``ago`` ticks before the latest
        (mm, oldest first): the targets of the training pair at ``regressor(ago)``."""
        past = self._history.window(ago + 1)
        return past[1:] - past[0]

    @property
    def latest(self) -> float:
        """The history's latest value (mm): the latest sample, or the imputed one in a gap."""
        return self._history.latest

    @property
    def holding(self) -> bool:
        """Marker lost for longer than ``max_gap_s``: the forecast holds the latest value."""
        return self._gap > self._max_gap
