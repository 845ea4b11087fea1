"""Beam gating on the residual tracking error (paper 2.9 and 3.4).

The gate decides once per tick whether the beam may be on, from the residual target motion
in the room (``error = target + couch``, mm) of every moving axis. Two methods:

``"current"``
    The beam is on iff every axis has ``|error| < threshold_mm`` (paper 2.9, first method).
    No minimum on or off times.

``"predictive"``
    Per axis, a polynomial of degree ``order`` is fitted by least squares (over the sample
    index) to the last ``n_past`` errors, the latest one included, and extrapolated to the
    next ``n_future`` ticks. The fit is one precomputed matrix product (see
    :func:`poly_projection`), not a fit per tick. The predicted error is *below threshold*
    when every predicted ``|error| < threshold_mm`` on every axis. Rules, safety first:

    (a) The beam is never on while any current ``|error| >= threshold_mm``: it switches
        off at once, whatever ``min_on_s`` says.
    (b) Off to on only when the current errors are below threshold, the predicted errors
        are below threshold, and the beam has been off for at least ``min_off_s``.
    (c) On to off early (anticipated) when the predicted error is not below threshold
        (``>= threshold_mm`` somewhere) and the beam has been on for at least ``min_on_s``.
        Before ``min_on_s`` the beam stays on unless rule (a) applies.
    (d) Until ``n_past`` samples exist there is no prediction: the gate behaves like
        ``"current"`` but never switches on before ``min_off_s``.

Common to both methods: a NaN (or infinite) error on any axis, meaning the position is
unknown, switches the beam off. In ``"predictive"`` it also clears the error history,
because the fit assumes consecutive samples; the gate is then back in rule (d) until
``n_past`` valid samples exist.

Timing, in ticks of ``ts_s``: a state lasts ``m`` ticks when ``m`` consecutive steps
returned it. The minimum times are ``ceil(min_s / ts_s)`` ticks. After construction or
:meth:`BeamGate.reset` the beam is off and that off period starts at the first step, so
``min_off_s`` holds from the start as well: every off period of the predictive gate that
ends in beam on has lasted at least ``min_off_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_core.profile import Gating

_TIME_EPS_S = 1e-9  # durations within this of a whole number of ticks round down


def poly_projection(order: int, n_past: int, n_future: int) -> np.ndarray:
    """The least-squares polynomial extrapolation as one matrix.

    For samples ``y`` (oldest first, ``y[-1]`` the latest), ``poly_projection(...) @ y``
    equals ``polyval(polyfit(arange(n_past), y, order), arange(n_past, n_past + n_future))``.

    Parameters
    ----------
    order : int, 1..3 (any >= 0 works)
        Polynomial degree.
    n_past : int > order
        Samples fitted.
    n_future : int >= 1
        Ticks predicted after the latest sample.

    Returns
    -------
    ndarray, shape (n_future, n_past)
    """
    if n_past <= order or n_future < 1:
        raise ValueError("need n_past > order and n_future >= 1")
    # Index 0 at the latest sample, scaled to about [-1, 0] for a well-conditioned fit.
    past = (np.arange(n_past) - (n_past - 1)) / n_past
    future = np.arange(1, n_future + 1) / n_past
    fit = np.linalg.pinv(np.vander(past, order + 1))
    return np.vander(future, order + 1) @ fit


def _ticks(seconds: float, ts_s: float) -> int:
    """Whole ticks needed to cover a duration (ceil, tolerant to rounding)."""
    return max(0, math.ceil((seconds - _TIME_EPS_S) / ts_s))


class BeamGate:
    """Per-tick beam on/off decision; see the module docstring for the rules.

    Parameters
    ----------
    params : Gating
        Method, threshold (mm), minimum on/off times (s) and the fit (order, n_past,
        n_future). Frozen: a tuning change builds a new gate.
    ts_s : float > 0
        Sample time (s).
    """

    def __init__(self, params: Gating, ts_s: float) -> None:
        if not ts_s > 0:
            raise ValueError("ts_s must be > 0")
        self._params = params
        self._threshold = params.threshold_mm
        self._predictive = params.method == "predictive"
        self._min_on = _ticks(params.min_on_s, ts_s)
        self._min_off = _ticks(params.min_off_s, ts_s)
        self._projection = poly_projection(params.order, params.n_past, params.n_future)
        self.reset()

    @property
    def params(self) -> Gating:
        """The gating parameters this gate was built with."""
        return self._params

    @property
    def beam_on(self) -> bool:
        """The decision of the last step (False after construction or reset)."""
        return self._on

    @property
    def predicted_max_mm(self) -> float:
        """Last predicted max |error| over the next n_future ticks and all axes (mm, >= 0).

        NaN for method ``"current"``, before ``n_past`` samples exist, and after an
        unknown (non-finite) error until ``n_past`` valid samples exist again.
        """
        return self._predicted_max

    def reset(self) -> None:
        """Beam off, history cleared; the next step starts a new off period."""
        self._on = False
        self._held = 0
        self._count = 0
        self._predicted_max = math.nan
        self._history: np.ndarray | None = None

    def step(self, error_mm: np.ndarray) -> bool:
        """Decide this tick.

        Parameters
        ----------
        error_mm : array_like, shape (n_axes,)
            Residual error per moving axis (mm), NaN if unknown. The number of axes is
            fixed by the first step.

        Returns
        -------
        bool
            True if the beam may be on at this tick.
        """
        error = np.asarray(error_mm, dtype=float)
        if error.ndim != 1 or error.size == 0:
            raise ValueError(f"error_mm must have shape (n_axes,), got {error.shape}")
        current_max = float(np.max(np.abs(error)))  # NaN if any axis is NaN
        if self._predictive:
            self._predicted_max = self._predict(error, current_max)
        on = self._decide(current_max)
        self._held = self._held + 1 if on == self._on else 1
        self._on = on
        return on

    def _predict(self, error: np.ndarray, current_max: float) -> float:
        """Push the sample into the history; predicted max |error|, NaN without a fit."""
        history = self._history
        if history is None:
            history = self._history = np.zeros((self._params.n_past, error.shape[0]))
        elif error.shape != history.shape[1:]:
            raise ValueError(f"expected {history.shape[1]} axes, got shape {error.shape}")
        if not math.isfinite(current_max):
            self._count = 0
            return math.nan
        history[:-1] = history[1:]
        history[-1] = error
        self._count = min(self._count + 1, history.shape[0])
        if self._count < history.shape[0]:
            return math.nan
        return float(np.max(np.abs(self._projection @ history)))

    def _decide(self, current_max: float) -> bool:
        """Rules (a)-(d); ``current_max`` is NaN if any axis is unknown."""
        if not current_max < self._threshold:  # rule (a), and NaN
            return False
        if not self._predictive:
            return True
        predicted = self._predicted_max
        predicted_below = math.isnan(predicted) or predicted < self._threshold  # NaN: rule (d)
        if self._on:
            return predicted_below or self._held < self._min_on  # rule (c)
        return predicted_below and self._held >= self._min_off  # rules (b), (d)


def gate_trace(error_mm: np.ndarray, params: Gating, ts_s: float) -> np.ndarray:
    """Run a fresh :class:`BeamGate` over a recorded error trace.

    Parameters
    ----------
    error_mm : array_like, shape (n_ticks, n_axes)
        Residual error per tick and axis (mm).
    params : Gating
    ts_s : float > 0
        Sample time (s).

    Returns
    -------
    ndarray of bool, shape (n_ticks,)
        Beam on per tick.
    """
    errors = np.asarray(error_mm, dtype=float)
    if errors.ndim != 2:
        raise ValueError("error_mm must have shape (n_ticks, n_axes)")
    gate = BeamGate(params, ts_s)
    return np.fromiter((gate.step(e) for e in errors), dtype=bool, count=errors.shape[0])


@dataclass(frozen=True)
class GatingSummary:
    """Beam-on statistics of one run.

    Attributes
    ----------
    duty_cycle : float, 0..1
        Fraction of ticks with the beam on.
    switch_count : int >= 0
        On/off transitions between consecutive ticks (the state before the first tick is
        not assumed).
    beam_on_periods : int >= 0
        Maximal runs of beam-on ticks, including runs cut by the start or end of the record.
    short_on_periods : int >= 0
        Beam-on periods shorter than ``short_period_s`` (observed length, also for runs cut
        by the record's ends).
    mean_on_period_s : float >= 0
        Mean beam-on period (s); 0.0 when there is none.
    """

    duty_cycle: float
    switch_count: int
    beam_on_periods: int
    short_on_periods: int
    mean_on_period_s: float


def on_period_lengths(beam_on: np.ndarray) -> np.ndarray:
    """Lengths (ticks) of the maximal runs of True, in order.

    Parameters
    ----------
    beam_on : array_like of bool, shape (n_ticks,)

    Returns
    -------
    ndarray of int, shape (n_periods,)
    """
    on = np.asarray(beam_on, dtype=bool)
    edges = np.diff(np.concatenate(([False], on, [False])).astype(np.int8))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def summarize_gating(beam_on: np.ndarray, ts_s: float, short_period_s: float) -> GatingSummary:
    """Duty cycle, switching and beam-on periods of a beam-on sequence.

    Parameters
    ----------
    beam_on : array_like of bool, shape (n_ticks,), n_ticks >= 1
        Beam on per tick; each tick stands for ``ts_s`` of beam time.
    ts_s : float > 0
        Sample time (s).
    short_period_s : float > 0
        On periods strictly shorter than this (s) count as short.

    Returns
    -------
    GatingSummary
    """
    on = np.asarray(beam_on, dtype=bool)
    if on.ndim != 1 or on.size == 0:
        raise ValueError("beam_on must be a non-empty 1-D sequence")
    if not ts_s > 0:
        raise ValueError("ts_s must be > 0")
    lengths = on_period_lengths(on)
    return GatingSummary(
        duty_cycle=float(np.mean(on)),
        switch_count=int(np.count_nonzero(on[1:] != on[:-1])),
        beam_on_periods=int(lengths.size),
        short_on_periods=int(np.count_nonzero(lengths < _ticks(short_period_s, ts_s))),
        mean_on_period_s=float(np.mean(lengths)) * ts_s if lengths.size else 0.0,
    )
