"""Built-in target trajectories reproducing the paper's test motions (Haas et al., 2.8, 3.3).

- ``paper-sinusoid``: the dosimetric phantom test (3.3.3, Table 1): 12 mm peak to peak,
  period 6.2 s, long and vert in phase, 174 s in five zones, with seeded tracker drop-outs
  in the marker-loss zone and compensation off in zone 4.
- ``paper-bilinear``: the Elekta test (3.3.2, figure 8): a square wave of random period
  and amplitude through a bilinear filter, long only.
- ``paper-sensor-3d``: the hand-moved position sensor (3.3.1, figure 7), the same signal on
  all three axes: range 50 mm, max |velocity| 16 mm/s, mean |velocity| about 4 mm/s.
- ``breath-*``: the breathing corpus of :mod:`control_core.signals.breathing` (realistic
  patient breathing for tuning and accepting predictors); the seed gives other
  realisations of the same specification.

Positions are the truth (no tracker noise; the simulator adds it) and start at 0 mm.
Velocities quoted here are finite differences of the samples, ``diff(x) / ts_s``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.signal import lfilter, lfiltic

from control_core.profile import AXES
from control_core.signals.breathing import CORPUS, corpus_description, generate_breathing
from control_core.signals.trajectory import Trajectory, Zone

SCENARIOS: dict[str, str] = {
    "paper-sinusoid": "long + vert sinusoid, 12 mm peak to peak, period 6.2 s, 174 s in the "
    "paper's Table 1 zones (marker loss 45-73 s, compensation off 104-130 s)",
    "paper-bilinear": "long only, 120 s: square wave (period 2-7 s, amplitude 6-18 mm) through "
    "a bilinear filter, peak velocity about 38 mm/s",
    "paper-sensor-3d": "hand-moved sensor, same signal on lat, long, vert, 120 s: range 50 mm, "
    "max velocity 16 mm/s, mean velocity about 4 mm/s",
}
SCENARIOS.update({name: corpus_description(name) for name in CORPUS})

MAX_TS_S = 0.1
"""Longest sample time (s) the scenarios are defined for (a profile's upper limit)."""

# paper-sinusoid (section 3.3.3, Table 1)
SINE_AMPLITUDE_MM = 6.0
SINE_PERIOD_S = 6.2
SINE_DURATION_S = 174.0
PAPER_ZONES: tuple[tuple[str, float, float, bool], ...] = (
    ("normal-1", 0.0, 45.0, True),
    ("marker-loss", 45.0, 73.0, True),
    ("normal-2", 73.0, 104.0, True),
    ("off", 104.0, 130.0, False),
    ("normal-3", 130.0, SINE_DURATION_S, True),
)
"""Name, start (s), end (s) and compensation flag of each zone of paper-sinusoid."""
DROPOUT_GAP_S = (0.1, 0.8)
"""Range of the tracker's drop-out lengths in the marker-loss zone (s, uniform)."""
DROPOUT_VISIBLE_S = (0.2, 1.5)
"""Range of the visible stretches between drop-outs (s, uniform)."""

# paper-bilinear (sections 2.8, 3.3.2)
BILINEAR_DURATION_S = 120.0
BILINEAR_PERIOD_S = (2.0, 7.0)
BILINEAR_AMPLITUDE_MM = (6.0, 18.0)
BILINEAR_OMEGA_RAD_S = 2.8
"""Natural frequency of the critically damped filter (rad/s)."""
BILINEAR_SKEW_PER_MM = 0.01
"""Relative bilinear gain change per mm of input: static gain 1 / (1 - skew * u)."""

# paper-sensor-3d (sections 2.8, 3.3.1)
SENSOR_DURATION_S = 120.0
SENSOR_RANGE_MM = 50.0
SENSOR_MAX_VELOCITY_MM_S = 16.0
SENSOR_STEP_MM = (3.0, 20.0)
SENSOR_PEAK_VELOCITY_MM_S = (5.0, SENSOR_MAX_VELOCITY_MM_S)
SENSOR_MIN_STROKE_S = 1.0
SENSOR_DWELL_S = (0.2, 1.0)
_SENSOR_STROKES = 150  # each lasts >= 1.2 s: 180 s, beyond 120 s and the time-scale margin
_SENSOR_TIME_SCALE = (0.97, 1.0)  # bracket of the final time scaling (sampling correction)
_MIN_JERK_PEAK = 1.875  # peak velocity of a minimum-jerk stroke, in distance / duration


def builtin_scenario(name: str, ts_s: float, seed: int = 0) -> Trajectory:
    """Build one of the :data:`SCENARIOS`.

    Parameters
    ----------
    name : str
        A key of :data:`SCENARIOS`.
    ts_s : float, 0 < ts_s <= MAX_TS_S
        Sample time (s).
    seed : int
        Seed of the random parts (drop-outs, square wave, hand strokes); the result is
        deterministic given the seed.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones) or a bad ``ts_s``.
    """
    if name not in _GENERATORS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    if not (np.isfinite(ts_s) and 0 < ts_s <= MAX_TS_S):
        raise ValueError(f"ts_s must be in (0, {MAX_TS_S}] s, not {ts_s!r}")
    return _GENERATORS[name](float(ts_s), np.random.default_rng(seed))


def _time(duration_s: float, ts_s: float) -> np.ndarray:
    """Sample times ``k * ts_s`` covering ``duration_s`` (s)."""
    return np.arange(round(duration_s / ts_s)) * ts_s


def _window(n: int, ts_s: float, t0_s: float, t1_s: float) -> np.ndarray:
    """Mask of the samples k with t0_s <= k * ts_s < t1_s, decided on indices (no rounding)."""
    k = np.arange(n)
    return (k >= np.ceil(t0_s / ts_s - 1e-9)) & (k < np.ceil(t1_s / ts_s - 1e-9))


def _trajectory(
    name: str,
    ts_s: float,
    positions: dict[str, np.ndarray],
    valid: np.ndarray | None = None,
    compensate: np.ndarray | None = None,
    zones: tuple[Zone, ...] | None = None,
) -> Trajectory:
    """Assemble a Trajectory; axes missing from ``positions`` stay at zero."""
    n = len(next(iter(positions.values())))
    target = np.zeros((n, len(AXES)))
    for col, axis in enumerate(AXES):
        if axis in positions:
            target[:, col] = positions[axis]
    return Trajectory(
        name=name,
        ts_s=ts_s,
        t_s=np.arange(n) * ts_s,
        target_mm=target,
        valid=np.ones(n, dtype=bool) if valid is None else valid,
        compensate=np.ones(n, dtype=bool) if compensate is None else compensate,
        moving_axes=tuple(axis for axis in AXES if axis in positions),
        zones=(Zone("normal", 0.0, n * ts_s),) if zones is None else zones,
    )


# ---------------------------------------------------------------- paper-sinusoid


def dropout_mask(t_s: np.ndarray, t0_s: float, t1_s: float, rng: np.random.Generator) -> np.ndarray:
    """Tracker drop-outs: True where the marker is lost.

    From ``t0_s`` on, visible stretches (uniform in :data:`DROPOUT_VISIBLE_S`) alternate
    with gaps (uniform in :data:`DROPOUT_GAP_S`); a gap that would end after ``t1_s`` is
    dropped, so every gap lies inside [t0_s, t1_s) and has its full drawn length. The
    expected lost fraction is 0.45 / 1.3, about a third.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times (s).
    t0_s, t1_s : float
        The interval with drop-outs (s).
    rng : numpy.random.Generator
    """
    pairs = int(np.ceil((t1_s - t0_s) / (DROPOUT_VISIBLE_S[0] + DROPOUT_GAP_S[0]))) + 1
    visible = rng.uniform(*DROPOUT_VISIBLE_S, pairs)
    gaps = rng.uniform(*DROPOUT_GAP_S, pairs)
    edges = t0_s + np.cumsum(np.column_stack([visible, gaps]).ravel())
    starts, ends = edges[0::2], edges[1::2]
    keep = ends <= t1_s
    starts, ends = starts[keep], ends[keep]
    i = np.searchsorted(starts, t_s, side="right") - 1
    lost = i >= 0
    lost[lost] = t_s[lost] < ends[i[lost]]
    return lost


def _paper_sinusoid(ts_s: float, rng: np.random.Generator) -> Trajectory:
    """Sinusoid on long and vert, Table 1 zones, drop-outs in the marker-loss zone."""
    t = _time(SINE_DURATION_S, ts_s)
    n = len(t)
    wave = SINE_AMPLITUDE_MM * np.sin(2 * np.pi * t / SINE_PERIOD_S)
    valid = np.ones(n, dtype=bool)
    compensate = np.ones(n, dtype=bool)
    zones = []
    for zone_name, t0, t1, on in PAPER_ZONES:
        end = n * ts_s if t1 == SINE_DURATION_S else t1
        zones.append(Zone(zone_name, t0, end))
        inside = _window(n, ts_s, t0, end)
        compensate[inside] = on
        if zone_name == "marker-loss":
            valid[inside] = ~dropout_mask(t[inside], t0, t1, rng)
    return _trajectory(
        "paper-sinusoid", ts_s, {"long": wave, "vert": wave.copy()}, valid, compensate, tuple(zones)
    )


# ---------------------------------------------------------------- paper-bilinear


@dataclass(frozen=True)
class BilinearFilter:
    """y(k) = a1 y(k-1) + a2 y(k-2) + b u(k-1) + eta u(k-1) y(k-1), per sample.

    With eta = 0 it is a critically damped second-order low-pass of unit static gain; the
    product term makes the gain depend on the level: static gain b / (b - eta u).
    """

    a1: float
    a2: float
    b: float
    eta: float

    @classmethod
    def critically_damped(
        cls, omega_rad_s: float, skew_per_mm: float, ts_s: float
    ) -> BilinearFilter:
        """Double pole at exp(-omega * ts), eta = skew * b (mm^-1).

        Parameters
        ----------
        omega_rad_s : float > 0
            Natural frequency (rad/s).
        skew_per_mm : float
            Static gain 1 / (1 - skew * u); stable while |skew * u| < 1.
        ts_s : float > 0
            Sample time (s).
        """
        p = float(np.exp(-omega_rad_s * ts_s))
        b = (1.0 - p) ** 2
        return cls(a1=2.0 * p, a2=-p * p, b=b, eta=skew_per_mm * b)

    def response(self, u: np.ndarray) -> np.ndarray:
        """Response from rest (y = u = 0 before sample 0) to the input ``u`` (mm).

        The filter is linear while the input is constant, so a piecewise-constant input
        (a square wave) is filtered one constant stretch at a time with ``lfilter``.
        """
        drive = np.concatenate([[0.0], u[:-1]])  # u(k-1) acts on y(k)
        bounds = np.concatenate([[0], np.flatnonzero(np.diff(drive)) + 1, [len(u)]])
        padded = np.zeros(len(u) + 2)  # padded[k + 2] = y(k); two samples of rest before
        for s, e in zip(bounds[:-1], bounds[1:], strict=True):
            level = drive[s]
            den = [1.0, -(self.a1 + self.eta * level), -self.a2]
            zi = lfiltic([1.0], den, y=[padded[s + 1], padded[s]])
            padded[s + 2 : e + 2] = lfilter([1.0], den, np.full(e - s, self.b * level), zi=zi)[0]
        return padded[2:]


def square_wave(t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Alternating +A, -A levels; each half-period lasts half a period drawn from
    :data:`BILINEAR_PERIOD_S` and has its own A from :data:`BILINEAR_AMPLITUDE_MM` (mm).
    """
    count = int(np.ceil(t_s[-1] / (BILINEAR_PERIOD_S[0] / 2))) + 1
    halves = rng.uniform(*BILINEAR_PERIOD_S, count) / 2
    levels = rng.uniform(*BILINEAR_AMPLITUDE_MM, count) * np.where(np.arange(count) % 2, -1, 1)
    return levels[np.searchsorted(np.cumsum(halves), t_s, side="right")]


def _paper_bilinear(ts_s: float, rng: np.random.Generator) -> Trajectory:
    """Seeded square wave through the bilinear filter, long axis only."""
    t = _time(BILINEAR_DURATION_S, ts_s)
    filt = BilinearFilter.critically_damped(BILINEAR_OMEGA_RAD_S, BILINEAR_SKEW_PER_MM, ts_s)
    return _trajectory("paper-bilinear", ts_s, {"long": filt.response(square_wave(t, rng))})


# ---------------------------------------------------------------- paper-sensor-3d


@dataclass(frozen=True)
class Strokes:
    """Minimum-jerk point-to-point movements, each followed by a dwell.

    Attributes
    ----------
    waypoints_mm : ndarray, shape (m + 1,)
        Position before stroke 0 and after each stroke (mm).
    durations_s : ndarray, shape (m,)
        Moving time of each stroke (s).
    starts_s : ndarray, shape (m,)
        Start time of each stroke (s); the dwell fills the time to the next start.
    """

    waypoints_mm: np.ndarray
    durations_s: np.ndarray
    starts_s: np.ndarray

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """Position (mm) at times ``t_s`` >= 0; held after the last stroke."""
        i = np.searchsorted(self.starts_s, t_s, side="right") - 1
        s = np.clip((t_s - self.starts_s[i]) / self.durations_s[i], 0.0, 1.0)
        step = self.waypoints_mm[i + 1] - self.waypoints_mm[i]
        return self.waypoints_mm[i] + step * s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _fold(x: np.ndarray, high: float) -> np.ndarray:
    """Reflect a path into [0, high] (a random walk between two walls)."""
    return high - np.abs(np.mod(x, 2.0 * high) - high)


def hand_strokes(rng: np.random.Generator) -> Strokes:
    """A hand moving a sensor: a reflected random walk of minimum-jerk strokes.

    Steps of 3-20 mm in a random direction inside [0, 50] mm, each at a peak velocity of
    5-16 mm/s but lasting at least 1 s, with a 0.2-1 s dwell after each. Among the first
    four waypoints the lowest is moved to 0 mm and the highest to 50 mm, and the longest of
    the first four strokes peaks at exactly 16 mm/s; those four strokes end before 80 s,
    so the first 120 s have range 50 mm and max velocity 16 mm/s exactly.
    """
    m = _SENSOR_STROKES
    steps = rng.uniform(*SENSOR_STEP_MM, m) * rng.choice([-1.0, 1.0], m)
    start = rng.uniform(0.0, SENSOR_RANGE_MM)
    waypoints = _fold(start + np.concatenate([[0.0], np.cumsum(steps)]), SENSOR_RANGE_MM)
    first = waypoints[1:5]
    waypoints[1 + np.argmin(first)] = 0.0
    waypoints[1 + np.argmax(first)] = SENSOR_RANGE_MM
    distance = np.abs(np.diff(waypoints))
    peak = rng.uniform(*SENSOR_PEAK_VELOCITY_MM_S, m)
    peak[np.argmax(distance[:4])] = SENSOR_MAX_VELOCITY_MM_S
    durations = np.maximum(_MIN_JERK_PEAK * distance / peak, SENSOR_MIN_STROKE_S)
    dwell = rng.uniform(*SENSOR_DWELL_S, m)
    starts = np.concatenate([[0.0], np.cumsum(durations + dwell)[:-1]])
    return Strokes(waypoints, durations, starts)


def _paper_sensor_3d(ts_s: float, rng: np.random.Generator) -> Trajectory:
    """Hand strokes, time-scaled by c in [0.97, 1] so the sampled max velocity is 16 mm/s.

    Sampling lowers the peak of a stroke slightly (by < 1 % for ts <= 0.1 s); evaluating the
    strokes at t / c for the c found by ``brentq`` restores it exactly. The range is exact
    without correction: every extreme waypoint is held for a dwell longer than ts.
    """
    strokes = hand_strokes(rng)
    t = _time(SENSOR_DURATION_S, ts_s)

    def shortfall(c: float) -> float:
        return (
            float(np.max(np.abs(np.diff(strokes.position(t / c))))) / ts_s
            - SENSOR_MAX_VELOCITY_MM_S
        )

    c = brentq(shortfall, *_SENSOR_TIME_SCALE, xtol=1e-14)
    x = strokes.position(t / c)
    x = x - x[0]
    return _trajectory("paper-sensor-3d", ts_s, {axis: x.copy() for axis in AXES})


_GENERATORS: dict[str, Callable[[float, np.random.Generator], Trajectory]] = {
    "paper-sinusoid": _paper_sinusoid,
    "paper-bilinear": _paper_bilinear,
    "paper-sensor-3d": _paper_sensor_3d,
}


def _corpus_generator(name: str) -> Callable[[float, np.random.Generator], Trajectory]:
    """The generator of the corpus trace ``name``: same trace as generate_breathing(seed)."""
    return lambda ts_s, rng: generate_breathing(CORPUS[name], ts_s, rng, name)


_GENERATORS.update({name: _corpus_generator(name) for name in CORPUS})
