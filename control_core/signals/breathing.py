"""Synthetic respiratory tumour motion, and the breathing corpus used to tune and accept
motion predictors.

Each breath follows Lujan et al. (1999), z(t) = z0 - b cos^{2n}(pi t / tau - phi),
generalised cycle by cycle (George et al. 2005): breath k has its own period tau_k, its own
peak-to-peak amplitude b_k and its own exponent n_k. Its shape, :func:`lujan_shape`, is
``cos^{2n}`` of a phase warped so that the inhalation takes ``inhale_fraction`` of the
cycle and the exhalation, with its end-exhale dwell, the rest. Shape and slope are zero at
end-exhale and the slope is zero at end-inhale, so the breaths are joined there without a
jump in position or velocity: the amplitude changes at end-exhale, the period at
end-inhale (``period_s`` is the end-inhale to end-inhale interval, as measured on a trace).
A half-breath that would move faster than :data:`MAX_BREATH_SPEED_MM_S` is lengthened.

On top of the breaths (every part continuous in time, so a trace sampled at 100 Hz and at
50 Hz agrees sample for sample):

- cycle-to-cycle variability: log-normal period and amplitude factors with the given mean
  and coefficient of variation, AR(1)-correlated between successive breaths;
- axes: each axis moves ``axis_ratios[axis]`` times the main-axis wave (the sign is the
  direction of inhalation), delayed by ``phase_lags_s[axis]`` (hysteresis loops);
- baseline: a linear drift per axis plus a slow wander (random sinusoids, periods 20-120 s);
- events (Poisson, after the first :data:`EVENT_FREE_START_S` seconds): deep breaths (a
  breath 1.5-2.5 times deeper and sqrt(factor) times longer), breath-holds at end-exhale,
  coughs (a fast bump towards exhalation) and marker loss (``valid`` False; the truth goes
  on underneath).

The positions are the truth: no tracker noise (the simulator adds it). They start at 0 mm.

Literature behind the corpus figures: Seppenwoolde et al. 2002 (periods about 3-6 s,
peak-to-peak 5-25 mm mostly superior-inferior = ``long``; AP = ``vert`` 0.3-0.6 and LR =
``lat`` 0.1-0.3 of it; hysteresis 1-5 mm), George et al. 2005 and Ernst et al. 2013
(cycle-to-cycle period CV 10-25 %, amplitude CV 10-30 %, baseline drift 1-2 mm/min).
In IEC 61217 table-top coordinates with the patient supine, head to the gantry, inhalation
moves a lung tumour inferior (``long`` -) and anterior (``vert`` +).
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real

import numpy as np
from scipy.signal import lfilter

from control_core.profile import AXES
from control_core.signals.trajectory import Trajectory, Zone

MAX_TS_S = 0.2
"""Longest sample time (s): the trajectory CSV contract's 5 Hz."""
EVENT_FREE_START_S = 10.0
"""Events (deep breaths, holds, coughs, marker loss) start after this time (s): a
predictor's warm-up on ordinary breathing."""
ZONE_RECOVERY_S = 2.0
"""An event's zone lasts this long (s) after the event ends: the recovery is not "normal"."""
PERIOD_FACTOR_LIMITS = (0.5, 2.0)
"""A breath's period stays within these multiples of the mean period."""
AMPLITUDE_FACTOR_LIMITS = (0.3, 2.5)
"""A breath's amplitude stays within these multiples of the mean amplitude (before any
deep-breath factor)."""
DEEP_BREATH_PERIOD_EXPONENT = 0.5
"""A deep breath of amplitude factor f lasts f ** 0.5 times as long as its ordinary self."""
MAX_BREATH_SPEED_MM_S = 50.0
"""Physiological limit: a half-breath that would move the main axis faster than this
(mm/s) is lengthened until it does not (deep, fast breaths take longer)."""
COUGH_RISE_FRACTION = 0.3
"""Fraction of a cough's duration spent reaching its peak."""
WANDER_PERIOD_S = (20.0, 120.0)
"""Periods of the baseline wander's sinusoids (s, log-uniform)."""
WANDER_COMPONENTS = 8
"""Number of sinusoids in each axis's baseline wander."""

_STREAMS = ("cycles", "deep", "hold", "cough", "loss", "wander")
"""Independent random streams, one per part: changing one event rate leaves the rest of the
trace unchanged."""

_ZONE_KINDS = ("normal", "deep-breath", "hold", "cough", "marker-loss")
"""Zone names in increasing priority: where events overlap, the later kind names the zone."""


# ------------------------------------------------------------------ the specification

_SCALAR_LIMITS: dict[str, tuple[float, float]] = {
    "duration_s": (1.0, 3600.0),
    "period_s": (1.0, 12.0),
    "period_cv": (0.0, 0.5),
    "amplitude_mm": (0.5, 60.0),
    "amplitude_cv": (0.0, 0.5),
    "cycle_correlation": (0.0, 0.95),
    "inhale_fraction": (0.25, 0.5),
    "baseline_wander_mm": (0.0, 5.0),
    "deep_breath_rate_per_min": (0.0, 6.0),
    "cough_rate_per_min": (0.0, 10.0),
    "breath_hold_rate_per_min": (0.0, 4.0),
    "marker_loss_rate_per_min": (0.0, 30.0),
    "long_loss_fraction": (0.0, 1.0),
}
_RANGE_LIMITS: dict[str, tuple[float, float]] = {
    "shape_n": (1.0, 4.0),
    "deep_breath_factor": (1.0, 4.0),
    "cough_amplitude_mm": (0.0, 20.0),
    "cough_duration_s": (0.1, 2.0),
    "breath_hold_s": (0.5, 60.0),
    "marker_loss_s": (0.02, 5.0),
    "long_loss_s": (0.5, 30.0),
}
_AXIS_LIMITS: dict[str, float] = {
    "axis_ratios": 1.0,
    "phase_lags_s": 1.0,
    "drift_mm_per_min": 5.0,
}
_MIN_BREATHING_FRACTION = 0.25  # holds and deep-breath lengthening leave this much time


@dataclass(frozen=True)
class BreathingSpec:
    """Everything that describes one breathing trace; validated on construction.

    Ranges are inclusive. A pair ``(low, high)`` needs ``low <= high``; values are drawn
    uniformly between them. A triple is per axis, in lat, long, vert order.

    Attributes
    ----------
    duration_s : float in [1, 3600]
        Length of the trace (s).
    period_s : float in [1, 12]
        Mean period of ordinary breaths, end-inhale to end-inhale (s).
    period_cv : float in [0, 0.5]
        Coefficient of variation of the period, breath to breath.
    amplitude_mm : float in [0.5, 60]
        Mean peak-to-peak amplitude of ordinary breaths on the main axis (mm).
    amplitude_cv : float in [0, 0.5]
        Coefficient of variation of the amplitude, breath to breath.
    cycle_correlation : float in [0, 0.95]
        Correlation of successive breaths' (log) period and (log) amplitude factors.
    shape_n : (float, float), each in [1, 4]
        Range of Lujan's exponent n, drawn per breath (larger: longer end-exhale dwell).
    inhale_fraction : float in [0.25, 0.5]
        Fraction of the cycle from end-exhale to end-inhale (0.5: Lujan's symmetric shape).
    axis_ratios : (float, float, float), each in [-1, 1]
        Peak-to-peak amplitude of each axis over ``amplitude_mm``; the sign is the direction
        of inhalation. The largest magnitude must be 1 (the main axis); 0: the axis does not
        move.
    phase_lags_s : (float, float, float), each in [-1, 1]
        Delay of each axis's breathing (s); unequal lags make hysteresis loops.
    drift_mm_per_min : (float, float, float), each in [-5, 5]
        Linear baseline drift of each axis (mm/min); 0 on an axis that does not move.
    baseline_wander_mm : float in [0, 5]
        Standard deviation of the slow baseline wander on the main axis (mm); other axes
        get ``|ratio|`` times it.
    deep_breath_rate_per_min : float in [0, 6]
        Mean number of deep breaths per minute.
    deep_breath_factor : (float, float), each in [1, 4]
        Amplitude factor of a deep breath.
    cough_rate_per_min : float in [0, 10]
        Mean number of coughs per minute.
    cough_amplitude_mm : (float, float), each in [0, 20]
        Peak displacement of a cough on the main axis, towards exhalation (mm).
    cough_duration_s : (float, float), each in [0.1, 2]
        Duration of a cough (s).
    breath_hold_rate_per_min : float in [0, 4]
        Mean number of breath-holds per minute; each starts at an end-exhale.
    breath_hold_s : (float, float), each in [0.5, 60]
        Duration of a breath-hold (s).
    marker_loss_rate_per_min : float in [0, 30]
        Mean number of tracker drop-outs per minute.
    marker_loss_s : (float, float), each in [0.02, 5]
        Duration of an ordinary drop-out (s).
    long_loss_fraction : float in [0, 1]
        Fraction of drop-outs that are long ones.
    long_loss_s : (float, float), each in [0.5, 30]
        Duration of a long drop-out (s).

    Raises
    ------
    ValueError
        On construction, for a value out of range; the message names the field. Also when
        holds and deep breaths would fill more than 3/4 of the time.
    """

    duration_s: float = 150.0
    period_s: float = 4.0
    period_cv: float = 0.15
    amplitude_mm: float = 12.0
    amplitude_cv: float = 0.15
    cycle_correlation: float = 0.3
    shape_n: tuple[float, float] = (2.0, 3.0)
    inhale_fraction: float = 0.4
    axis_ratios: tuple[float, float, float] = (0.15, -1.0, 0.45)
    phase_lags_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drift_mm_per_min: tuple[float, float, float] = (0.0, 0.0, 0.0)
    baseline_wander_mm: float = 0.3
    deep_breath_rate_per_min: float = 0.0
    deep_breath_factor: tuple[float, float] = (1.5, 2.5)
    cough_rate_per_min: float = 0.0
    cough_amplitude_mm: tuple[float, float] = (2.0, 6.0)
    cough_duration_s: tuple[float, float] = (0.3, 0.8)
    breath_hold_rate_per_min: float = 0.0
    breath_hold_s: tuple[float, float] = (3.0, 15.0)
    marker_loss_rate_per_min: float = 0.0
    marker_loss_s: tuple[float, float] = (0.1, 1.0)
    long_loss_fraction: float = 0.0
    long_loss_s: tuple[float, float] = (1.0, 4.0)

    def __post_init__(self) -> None:
        for name, (low, high) in _SCALAR_LIMITS.items():
            _check_scalar(name, getattr(self, name), low, high)
        for name, (low, high) in _RANGE_LIMITS.items():
            _check_pair(name, getattr(self, name), low, high)
        for name, bound in _AXIS_LIMITS.items():
            _check_triple(name, getattr(self, name), bound)
        ratios = np.abs(self.axis_ratios)
        if ratios.max() != 1.0:
            raise ValueError(
                f"axis_ratios: the largest magnitude must be 1 (the main axis), not "
                f"{self.axis_ratios}"
            )
        if np.any((ratios == 0) & (np.asarray(self.drift_mm_per_min) != 0)):
            raise ValueError(
                f"drift_mm_per_min: an axis with ratio 0 does not move, so it cannot drift "
                f"({self.drift_mm_per_min} with axis_ratios {self.axis_ratios})"
            )
        if _breathing_fraction(self) < _MIN_BREATHING_FRACTION:
            raise ValueError(
                "breath_hold_rate_per_min: holds and deep breaths leave less than "
                f"{_MIN_BREATHING_FRACTION:.0%} of the time for ordinary breathing"
            )

    @property
    def moving_axes(self) -> tuple[str, ...]:
        """Axes with a non-zero ratio, in AXES order."""
        return tuple(axis for axis, r in zip(AXES, self.axis_ratios, strict=True) if r != 0)

    @property
    def main_axis(self) -> str:
        """The axis whose ratio has magnitude 1 (the first, if several)."""
        return AXES[int(np.argmax(np.abs(self.axis_ratios)))]


def _check_scalar(name: str, value: object, low: float, high: float) -> None:
    """Raise ValueError naming ``name`` unless ``low <= value <= high``."""
    if not (isinstance(value, Real) and low <= value <= high):
        raise ValueError(f"{name}: must be a number in [{low:g}, {high:g}], not {value!r}")


def _check_pair(name: str, value: object, low: float, high: float) -> None:
    """Raise ValueError naming ``name`` unless value is (a, b) with low <= a <= b <= high."""
    if not (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, Real) for v in value)
        and low <= value[0] <= value[1] <= high
    ):
        raise ValueError(
            f"{name}: must be a pair (low, high) with {low:g} <= low <= high <= {high:g}, "
            f"not {value!r}"
        )


def _check_triple(name: str, value: object, bound: float) -> None:
    """Raise ValueError naming ``name`` unless value is 3 numbers in [-bound, bound]."""
    if not (
        isinstance(value, tuple)
        and len(value) == len(AXES)
        and all(isinstance(v, Real) and -bound <= v <= bound for v in value)
    ):
        raise ValueError(
            f"{name}: must be 3 numbers (lat, long, vert) in [{-bound:g}, {bound:g}], not {value!r}"
        )


def _mean_sqrt(pair: tuple[float, float]) -> float:
    """E[sqrt(f)] for f uniform on ``pair``."""
    low, high = pair
    if high == low:
        return float(np.sqrt(low))
    return (2.0 / 3.0) * (high**1.5 - low**1.5) / (high - low)


def _breathing_fraction(spec: BreathingSpec) -> float:
    """1 - the expected fraction of time the deep-breath lengthening and the holds take."""
    per_min = spec.period_s / 60.0
    deep = spec.deep_breath_rate_per_min * per_min * (_mean_sqrt(spec.deep_breath_factor) - 1)
    hold = spec.breath_hold_rate_per_min * np.mean(spec.breath_hold_s) / 60.0
    return 1.0 - deep - hold


def _event_probabilities(spec: BreathingSpec) -> tuple[float, float]:
    """Per-breath probabilities of a deep breath and of a following hold.

    With p = rate * T, where T (min) is the expected time per breath including the
    lengthening and the holds, the counts per minute of wall time equal the rates:
    T = (period / 60) / (1 - deep lengthening - hold time fractions).
    """
    per_breath_min = spec.period_s / 60.0 / _breathing_fraction(spec)
    return (
        min(1.0, spec.deep_breath_rate_per_min * per_breath_min),
        min(1.0, spec.breath_hold_rate_per_min * per_breath_min),
    )


# ------------------------------------------------------------------ the breath shape


def lujan_shape(theta: np.ndarray, n: np.ndarray | float, inhale_fraction: float) -> np.ndarray:
    """Lujan's cos^{2n} breath on one cycle, 0 at end-exhale and 1 at end-inhale.

    ``cos^{2n}(pi u - pi/2) = sin^{2n}(pi u)`` with the phase ``u`` warped piecewise
    linearly so that u = 1/2 (end-inhale) falls at ``theta = inhale_fraction``. Value and
    slope are zero at theta = 0 and 1, and the slope is zero on both sides of the peak, so
    the shape is continuously differentiable across cycles and across the warp's kink.

    Parameters
    ----------
    theta : ndarray, values in [0, 1]
        Phase within the cycle (fraction of the period).
    n : float or ndarray broadcastable to theta, >= 1
        Lujan's exponent.
    inhale_fraction : float in (0, 1)
        Phase of end-inhale.

    Returns
    -------
    ndarray, values in [0, 1]
    """
    u = np.where(
        theta < inhale_fraction,
        0.5 * theta / inhale_fraction,
        0.5 + 0.5 * (theta - inhale_fraction) / (1.0 - inhale_fraction),
    )
    return np.sin(np.pi * u) ** (2.0 * np.asarray(n))


@dataclass(frozen=True)
class Breaths:
    """Breathing as consecutive segments: inhalations, exhalations and breath-holds.

    Breath k is an inhalation (end-exhale to end-inhale) and an exhalation (back to
    end-exhale), both of amplitude b_k, the halves of one :func:`lujan_shape` cycle; a hold
    may follow it. The period tau_k runs from end-inhale k to end-inhale k + 1: exhalation k
    lasts ``(1 - inhale_fraction) * tau_k`` and inhalation k + 1 ``inhale_fraction * tau_k``
    (both times sqrt(f) for a deep breath of factor f), so the peak-to-peak intervals of
    ordinary breaths are exactly the drawn periods. Amplitudes change only at end-exhale,
    where the shape is 0.

    Attributes
    ----------
    starts_s : ndarray, shape (m,)
        Start of each segment (s), increasing; the first is before t = 0.
    durations_s : ndarray, shape (m,)
        Length of each segment (s), > 0.
    amplitudes_mm : ndarray, shape (m,)
        Peak-to-peak main-axis amplitude of the breath (mm); 0 for a hold.
    shape_n : ndarray, shape (m,)
        Lujan exponent of the breath.
    phase_start, phase_span : ndarray, shape (m,)
        The segment covers the phases ``phase_start + [0, 1] * phase_span`` of the
        :func:`lujan_shape` cycle: (0, f) for an inhalation, (f, 1 - f) for an exhalation.
    inhale_fraction : float
        The f of every breath.
    deep_s, holds_s : (ndarray, ndarray)
        Start and end (s) of each deep breath (inhalation and exhalation) and of each hold.
    """

    starts_s: np.ndarray
    durations_s: np.ndarray
    amplitudes_mm: np.ndarray
    shape_n: np.ndarray
    phase_start: np.ndarray
    phase_span: np.ndarray
    inhale_fraction: float
    deep_s: tuple[np.ndarray, np.ndarray]
    holds_s: tuple[np.ndarray, np.ndarray]

    def wave(self, t_s: np.ndarray) -> np.ndarray:
        """Inhalation depth on the main axis (mm, >= 0) at times ``t_s`` >= starts_s[0]."""
        i = np.searchsorted(self.starts_s, t_s, side="right") - 1
        theta = np.clip((t_s - self.starts_s[i]) / self.durations_s[i], 0.0, 1.0)
        phase = self.phase_start[i] + theta * self.phase_span[i]
        return self.amplitudes_mm[i] * lujan_shape(phase, self.shape_n[i], self.inhale_fraction)


def _max_slope(n: np.ndarray) -> np.ndarray:
    """max over u of |d sin^{2n}(pi u) / du|, reached where tan^2(pi u) = 2n - 1.

    A half-breath of amplitude A and duration d covers u in half a unit, so it peaks at
    ``A * _max_slope(n) / (2 d)`` (mm/s).
    """
    two_n = 2.0 * np.asarray(n)
    return two_n * np.pi * np.sqrt((1.0 - 1.0 / two_n) ** (two_n - 1.0) / two_n)


def _log_normal_factors(
    rng: np.random.Generator, count: int, cv: float, correlation: float, limits: tuple
) -> np.ndarray:
    """Factors of mean 1 and coefficient of variation ``cv``, AR(1)-correlated, clipped."""
    sigma = np.sqrt(np.log1p(cv * cv))
    white = rng.standard_normal(count)
    white[1:] *= np.sqrt(1.0 - correlation**2)  # unit variance for every breath
    x = lfilter([1.0], [1.0, -correlation], white)
    return np.clip(np.exp(sigma * x - sigma * sigma / 2.0), *limits)


def breaths(spec: BreathingSpec, rng: dict[str, np.random.Generator]) -> Breaths:
    """The breaths and holds covering the trace and the largest phase lag either side.

    Parameters
    ----------
    spec : BreathingSpec
    rng : dict of str to numpy.random.Generator
        Independent streams ``cycles``, ``deep`` and ``hold``.
    """
    f = spec.inhale_fraction
    lead_s = max(0.0, *spec.phase_lags_s) + spec.period_s * rng["cycles"].uniform()
    span_s = spec.duration_s + lead_s + max(0.0, *(-lag for lag in spec.phase_lags_s))
    count = int(np.ceil(span_s / (spec.period_s * PERIOD_FACTOR_LIMITS[0]))) + 2
    periods = spec.period_s * _log_normal_factors(
        rng["cycles"], count + 1, spec.period_cv, spec.cycle_correlation, PERIOD_FACTOR_LIMITS
    )
    amplitudes = spec.amplitude_mm * _log_normal_factors(
        rng["cycles"], count, spec.amplitude_cv, spec.cycle_correlation, AMPLITUDE_FACTOR_LIMITS
    )
    shape_n = rng["cycles"].uniform(*spec.shape_n, count)
    halves = np.column_stack([f * periods[:-1], (1.0 - f) * periods[1:]])  # breath k's halves
    inhale_starts = -lead_s + np.concatenate([[0.0], np.cumsum(halves.sum(axis=1))[:-1]])
    eligible = inhale_starts >= EVENT_FREE_START_S
    p_deep, p_hold = _event_probabilities(spec)
    deep = eligible & (rng["deep"].uniform(size=count) < p_deep)
    factor = np.where(deep, rng["deep"].uniform(*spec.deep_breath_factor, count), 1.0)
    hold = eligible & (rng["hold"].uniform(size=count) < p_hold)
    hold_s = np.where(hold, rng["hold"].uniform(*spec.breath_hold_s, count), 0.0)
    depth = amplitudes * factor
    halves = np.maximum(
        halves * factor[:, None] ** DEEP_BREATH_PERIOD_EXPONENT,
        (depth * _max_slope(shape_n) / (2.0 * MAX_BREATH_SPEED_MM_S))[:, None],
    )
    # Segments 3k, 3k + 1, 3k + 2: inhalation, exhalation and hold of breath k.
    durations = np.column_stack([halves, hold_s]).ravel()
    starts = -lead_s + np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    ends = starts + durations
    keep = durations > 0  # holds of length 0 are no segments
    return Breaths(
        starts_s=starts[keep],
        durations_s=durations[keep],
        amplitudes_mm=np.repeat(depth, 3)[keep] * np.tile([1, 1, 0], count)[keep],
        shape_n=np.repeat(shape_n, 3)[keep],
        phase_start=np.tile([0.0, f, 0.0], count)[keep],
        phase_span=np.tile([f, 1.0 - f, 0.0], count)[keep],
        inhale_fraction=f,
        deep_s=(starts[0::3][deep], ends[1::3][deep]),
        holds_s=(starts[2::3][hold], ends[2::3][hold]),
    )


# ------------------------------------------------------------------ events and baseline


def _poisson_starts(rng: np.random.Generator, rate_per_min: float, duration_s: float) -> np.ndarray:
    """Sorted event times (s), a Poisson process on [EVENT_FREE_START_S, duration_s)."""
    window_s = max(0.0, duration_s - EVENT_FREE_START_S)
    count = rng.poisson(rate_per_min * window_s / 60.0)
    return np.sort(rng.uniform(EVENT_FREE_START_S, EVENT_FREE_START_S + window_s, count))


def coughs(spec: BreathingSpec, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Start (s), duration (s) and main-axis peak (mm) of each cough."""
    starts = _poisson_starts(rng, spec.cough_rate_per_min, spec.duration_s)
    durations = rng.uniform(*spec.cough_duration_s, starts.size)
    peaks = rng.uniform(*spec.cough_amplitude_mm, starts.size)
    return starts, durations, peaks


def cough_wave(
    t_s: np.ndarray, starts_s: np.ndarray, durations_s: np.ndarray, peaks_mm: np.ndarray
) -> np.ndarray:
    """Sum of the cough bumps (mm, >= 0) at the increasing times ``t_s``.

    A bump is one :func:`lujan_shape` cycle with n = 1 peaking at COUGH_RISE_FRACTION of
    its duration: a fast rise, a slower fall. Only the samples inside a cough are touched.
    """
    first = np.searchsorted(t_s, starts_s)
    counts = np.searchsorted(t_s, starts_s + durations_s) - first
    owner = np.repeat(np.arange(starts_s.size), counts)
    index = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts - first, counts)
    theta = (t_s[index] - starts_s[owner]) / durations_s[owner]
    bumps = peaks_mm[owner] * lujan_shape(theta, 1.0, COUGH_RISE_FRACTION)
    return np.bincount(index, weights=bumps, minlength=t_s.size)


def drop_outs(spec: BreathingSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (s) of each tracker drop-out (they may overlap)."""
    starts = _poisson_starts(rng, spec.marker_loss_rate_per_min, spec.duration_s)
    long = rng.uniform(size=starts.size) < spec.long_loss_fraction
    lengths = np.where(
        long,
        rng.uniform(*spec.long_loss_s, starts.size),
        rng.uniform(*spec.marker_loss_s, starts.size),
    )
    return starts, starts + lengths


def wander(t_s: np.ndarray, std_mm: float, rng: np.random.Generator) -> np.ndarray:
    """Slow baseline wander (mm): random sinusoids of periods in WANDER_PERIOD_S.

    Each of the WANDER_COMPONENTS sinusoids has amplitude ``std_mm * sqrt(2 / K)``, so the
    expected variance is ``std_mm ** 2``.
    """
    k = WANDER_COMPONENTS
    periods = np.exp(rng.uniform(*np.log(WANDER_PERIOD_S), k))
    phases = rng.uniform(0.0, 2.0 * np.pi, k)
    waves = np.cos(2.0 * np.pi * t_s[:, None] / periods[None, :] + phases[None, :])
    return std_mm * np.sqrt(2.0 / k) * waves.sum(axis=1)


def covered(t_s: np.ndarray, starts_s: np.ndarray, ends_s: np.ndarray) -> np.ndarray:
    """True where ``t_s`` lies in any interval [start, end)."""
    order = np.argsort(starts_s)
    starts = starts_s[order]
    ends = np.maximum.accumulate(ends_s[order]) if order.size else ends_s
    i = np.searchsorted(starts, t_s, side="right") - 1
    inside = i >= 0
    out = np.zeros(t_s.shape, dtype=bool)
    out[inside] = t_s[inside] < ends[i[inside]]
    return out


def zones_from_events(t_s: np.ndarray, ts_s: float, events: dict) -> tuple[Zone, ...]:
    """Zones covering the trace, named ``{kind}-{k}``: k numbers the zones of each kind
    in time order from 1 (an event interrupted by a higher-priority one gives two zones).

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times ``k * ts_s`` (s).
    ts_s : float > 0
        Sample time (s).
    events : dict of str to (ndarray, ndarray)
        Start and end (s) of the events of each kind of ``_ZONE_KINDS`` but ``normal``;
        each event's zone runs from its start to ZONE_RECOVERY_S after its end. Where
        events overlap, the kind later in ``_ZONE_KINDS`` names the sample.
    """
    code = np.zeros(t_s.size, dtype=int)
    for level, kind in enumerate(_ZONE_KINDS[1:], start=1):
        starts, ends = events[kind]
        code[covered(t_s, starts, ends + ZONE_RECOVERY_S)] = level
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(code)) + 1, [t_s.size]])
    counts = dict.fromkeys(_ZONE_KINDS, 0)
    zones = []
    for i0, i1 in zip(bounds[:-1], bounds[1:], strict=True):
        kind = _ZONE_KINDS[code[i0]]
        counts[kind] += 1
        zones.append(Zone(f"{kind}-{counts[kind]}", i0 * ts_s, i1 * ts_s))
    return tuple(zones)


# ------------------------------------------------------------------ the trace


def generate_breathing(
    spec: BreathingSpec,
    ts_s: float,
    seed: int | np.random.Generator,
    name: str = "breathing",
) -> Trajectory:
    """One realisation of ``spec``, sampled every ``ts_s``.

    Parameters
    ----------
    spec : BreathingSpec
    ts_s : float, 0 < ts_s <= MAX_TS_S
        Sample time (s).
    seed : int >= 0, or numpy.random.Generator
        The realisation: the same seed gives the same trace, and the same continuous-time
        motion at any ``ts_s``. A fresh ``default_rng(seed)`` is equivalent to ``seed``.
    name : str
        Name of the trajectory.

    Returns
    -------
    Trajectory
        ``round(duration_s / ts_s)`` samples starting at 0 mm; ``valid`` False during
        drop-outs; ``compensate`` all True; ``moving_axes`` the axes with a non-zero ratio;
        zones ``normal-k``, ``deep-breath-k``, ``hold-k``, ``cough-k``, ``marker-loss-k``.

    Raises
    ------
    ValueError
        For a bad ``ts_s``.
    """
    if not (np.isfinite(ts_s) and 0 < ts_s <= MAX_TS_S):
        raise ValueError(f"ts_s must be in (0, {MAX_TS_S}] s, not {ts_s!r}")
    rng = dict(zip(_STREAMS, np.random.default_rng(seed).spawn(len(_STREAMS)), strict=True))
    n = round(spec.duration_s / ts_s)
    t = np.arange(n) * ts_s
    table = breaths(spec, rng)
    cough_table = coughs(spec, rng["cough"])
    target = _positions(spec, t, table, cough_table, rng["wander"])
    loss = drop_outs(spec, rng["loss"])
    cough_starts, cough_durations, _ = cough_table
    events = {
        "deep-breath": table.deep_s,
        "hold": table.holds_s,
        "cough": (cough_starts, cough_starts + cough_durations),
        "marker-loss": loss,
    }
    return Trajectory(
        name=name,
        ts_s=float(ts_s),
        t_s=t,
        target_mm=target - target[0],
        valid=~covered(t, *loss),
        compensate=np.ones(n, dtype=bool),
        moving_axes=spec.moving_axes,
        zones=zones_from_events(t, float(ts_s), events),
    )


def _positions(
    spec: BreathingSpec,
    t_s: np.ndarray,
    table: Breaths,
    cough_table: tuple[np.ndarray, ...],
    rng: np.random.Generator,
) -> np.ndarray:
    """Target positions (mm), shape (n, 3), before the start offset is removed."""
    cough = cough_wave(t_s, *cough_table)
    target = np.zeros((t_s.size, len(AXES)))
    for col, ratio in enumerate(spec.axis_ratios):
        std = abs(ratio) * spec.baseline_wander_mm
        target[:, col] = (
            ratio * (table.wave(t_s - spec.phase_lags_s[col]) - cough)
            + spec.drift_mm_per_min[col] * t_s / 60.0
            + wander(t_s, std, rng)
        )
    return target


# ------------------------------------------------------------------ the corpus

CORPUS: dict[str, BreathingSpec] = {
    "breath-regular": BreathingSpec(
        duration_s=150.0,
        period_s=4.0,
        period_cv=0.10,
        amplitude_mm=12.0,
        amplitude_cv=0.10,
        drift_mm_per_min=(0.0, 0.5, -0.2),
        baseline_wander_mm=0.2,
    ),
    "breath-irregular": BreathingSpec(
        duration_s=180.0,
        period_s=4.0,
        period_cv=0.25,
        amplitude_mm=12.0,
        amplitude_cv=0.30,
        cycle_correlation=0.5,
        shape_n=(1.5, 3.0),
        axis_ratios=(-0.2, -1.0, 0.4),
        drift_mm_per_min=(0.0, -1.0, 0.4),
        baseline_wander_mm=0.5,
        deep_breath_rate_per_min=0.5,
        marker_loss_rate_per_min=0.5,
    ),
    "breath-fast": BreathingSpec(
        duration_s=150.0,
        period_s=3.0,
        period_cv=0.15,
        amplitude_mm=8.0,
        amplitude_cv=0.15,
        shape_n=(1.5, 2.5),
        axis_ratios=(0.1, -1.0, 0.5),
        drift_mm_per_min=(0.0, 0.8, -0.3),
        baseline_wander_mm=0.2,
        marker_loss_rate_per_min=0.5,
    ),
    "breath-slow-deep": BreathingSpec(
        duration_s=180.0,
        period_s=5.8,
        period_cv=0.15,
        amplitude_mm=22.0,
        amplitude_cv=0.15,
        shape_n=(2.5, 3.5),
        axis_ratios=(0.1, -1.0, 0.35),
        drift_mm_per_min=(0.0, 1.2, -0.4),
        baseline_wander_mm=0.5,
        deep_breath_rate_per_min=0.3,
    ),
    "breath-drift": BreathingSpec(
        duration_s=180.0,
        period_s=4.2,
        amplitude_mm=10.0,
        drift_mm_per_min=(0.3, 2.0, -1.0),
        baseline_wander_mm=1.0,
    ),
    "breath-cough": BreathingSpec(
        duration_s=150.0,
        period_s=3.8,
        amplitude_mm=12.0,
        amplitude_cv=0.20,
        axis_ratios=(0.15, -1.0, 0.5),
        drift_mm_per_min=(0.0, 0.8, -0.3),
        cough_rate_per_min=1.5,
    ),
    "breath-hold": BreathingSpec(
        duration_s=180.0,
        period_s=4.5,
        amplitude_mm=14.0,
        drift_mm_per_min=(0.0, -0.6, 0.2),
        breath_hold_rate_per_min=1.0,
    ),
    "breath-3d-loop": BreathingSpec(
        duration_s=150.0,
        period_s=4.0,
        amplitude_mm=15.0,
        axis_ratios=(0.3, -1.0, 0.6),
        phase_lags_s=(-0.2, 0.0, 0.3),
        drift_mm_per_min=(0.2, 1.0, -0.5),
        baseline_wander_mm=0.3,
    ),
    "breath-marker-loss": BreathingSpec(
        duration_s=150.0,
        period_s=4.0,
        amplitude_mm=12.0,
        drift_mm_per_min=(0.0, 0.8, -0.3),
        marker_loss_rate_per_min=6.0,
        long_loss_fraction=0.15,
    ),
    "breath-shallow": BreathingSpec(
        duration_s=150.0,
        period_s=3.5,
        period_cv=0.20,
        amplitude_mm=5.0,
        amplitude_cv=0.25,
        shape_n=(1.5, 2.5),
        axis_ratios=(0.3, -1.0, 0.6),
        drift_mm_per_min=(0.0, 0.5, 0.2),
        marker_loss_rate_per_min=0.5,
    ),
    "breath-mixed": BreathingSpec(
        duration_s=180.0,
        period_s=3.8,
        period_cv=0.20,
        amplitude_mm=14.0,
        amplitude_cv=0.25,
        cycle_correlation=0.4,
        axis_ratios=(-0.2, -1.0, 0.5),
        phase_lags_s=(0.0, 0.0, 0.2),
        drift_mm_per_min=(0.2, 1.0, -0.5),
        baseline_wander_mm=0.5,
        deep_breath_rate_per_min=0.5,
        cough_rate_per_min=0.5,
        breath_hold_rate_per_min=0.3,
        marker_loss_rate_per_min=2.0,
        long_loss_fraction=0.1,
    ),
}
"""The breathing corpus: named specifications; seed 0 is each trace's reference
realisation, other seeds give unseen traces of the same kind."""

CORPUS_NOTES: dict[str, str] = {
    "breath-regular": "calm regular breathing",
    "breath-irregular": "irregular breathing, strongly varying period and depth",
    "breath-fast": "fast shallow breathing",
    "breath-slow-deep": "slow deep breathing, lower-lobe tumour",
    "breath-drift": "baseline drift and wander",
    "breath-cough": "breathing interrupted by coughs",
    "breath-hold": "breath-holds at end-exhale",
    "breath-3d-loop": "3D motion with hysteresis (phase lags between axes)",
    "breath-marker-loss": "frequent tracker drop-outs, some long",
    "breath-shallow": "small-amplitude, irregular tumour motion",
    "breath-mixed": "everything at once: variability, drift, lags and every event",
}
"""What each corpus trace is for, in a few words."""

_EVENT_FIELDS = (
    ("deep_breath_rate_per_min", "deep breaths"),
    ("cough_rate_per_min", "coughs"),
    ("breath_hold_rate_per_min", "holds"),
    ("marker_loss_rate_per_min", "drop-outs"),
)


def describe(spec: BreathingSpec) -> str:
    """A one-line summary of the spec's figures."""
    ratios = "/".join(f"{abs(r):g}" for r in spec.axis_ratios)
    events = ", ".join(
        f"{getattr(spec, field):g}/min {label}"
        for field, label in _EVENT_FIELDS
        if getattr(spec, field) > 0
    )
    drift = max(spec.drift_mm_per_min, key=abs)
    parts = [
        f"{spec.duration_s:g} s",
        f"period {spec.period_s:g} s (CV {spec.period_cv:g})",
        f"{spec.amplitude_mm:g} mm p-p {spec.main_axis} (CV {spec.amplitude_cv:g})",
        f"lat/long/vert {ratios}",
    ]
    if any(spec.phase_lags_s):
        parts.append("lags " + "/".join(f"{lag:g}" for lag in spec.phase_lags_s) + " s")
    if drift:
        parts.append(f"drift up to {abs(drift):g} mm/min")
    parts.append(f"events: {events or 'none'}")
    return ", ".join(parts)


def corpus_description(name: str) -> str:
    """One line for a corpus trace: its note, then its figures."""
    return f"{CORPUS_NOTES[name]}: {describe(CORPUS[name])}"
