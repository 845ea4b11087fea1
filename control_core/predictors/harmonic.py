"""Harmonic breathing-model predictor ("harmonic"): an extended Kalman filter on a baseline
plus harmonics of a tracked breathing frequency.

The target is modelled as a drifting baseline plus ``K`` harmonics of one fundamental
breathing frequency, each harmonic a rotating ``(cos, sin)`` pair whose amplitude and phase
wander slowly. The fundamental angular frequency is a state of the filter (so an early or
late breath, a stretched or shortened cycle, is followed within the cycle) that reverts
to a robust outside estimate: the median period between upward crossings of the detrended
signal over the last few cycles, clamped to a breathing band. Forecasts rotate the harmonic
state exactly at the current frequency, for any lead.

Units: mm, s, Hz (rad/s for the angular frequency state); leads in samples.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from control_core.predictors.base import params_from_profile, valid_sample
from control_core.profile import Profile

INITIAL_AMPLITUDE_STD_MM = 10.0
"""Prior standard deviation (mm) of each harmonic component at the first sample.

Above the amplitude of any breathing harmonic, so the first cycles set the harmonic state.
"""

OMEGA = 1
"""Index of the angular frequency (rad/s) in the state ``[b, omega, c1, s1, ..., cK, sK]``."""


@dataclass(frozen=True)
class HarmonicParams:
    """Parameters of the harmonic predictor (profile table ``[predictors.harmonic]``).

    Parameters
    ----------
    harmonics : int, 1 to 5
        Number ``K`` of harmonics of the fundamental in the model.
    measurement_noise_mm : float > 0
        Standard deviation of the tracker noise (mm).
    baseline_noise_mm_rt_s : float > 0
        Random-walk intensity of the baseline (mm/sqrt(s)): its drift over ``t`` seconds
        has standard deviation ``baseline_noise_mm_rt_s * sqrt(t)``.
    harmonic_noise_mm_rt_s : float > 0
        Random-walk intensity (mm/sqrt(s)) of each component of the fundamental; harmonic
        ``i`` gets ``1/i`` of it. How fast amplitude and shape may change between cycles.
    frequency_deviation_hz : float > 0
        Standard deviation (Hz) of the fundamental frequency about the cycle-period
        estimate: how far one breath's rate may stray from the recent median.
    frequency_time_constant_s : float > 0
        Correlation time (s) of that deviation (the frequency state reverts to the
        cycle-period estimate with this time constant).
    relock_fraction : float, 0.05 to 1
        When a new cycle-period estimate differs from the filter's frequency by more than
        this fraction of it, the filter has locked onto something else (typically a
        harmonic) and restarts its frequency and harmonics from the estimate.
    min_frequency_hz, max_frequency_hz : float, 0.01 <= min < max <= 2
        Band (Hz) the fundamental frequency is kept in.
    frequency_cycles : int, 1 to 20
        The cycle-period estimate is the median over this many of the latest periods.
    min_cycles : int, 1 to ``frequency_cycles``
        Cycles measured before the frequency is estimated and the harmonic forecast used;
        until then the forecast holds the latest sample.
    detrend_time_constant_s : float > 0
        Time constant (s) of the running mean removed before crossings are found.
    hysteresis : float, 0 to 1
        Crossing hysteresis, as a fraction of the running RMS of the detrended signal: a
        crossing counts only after the signal went below ``-hysteresis * rms`` and then
        above ``+hysteresis * rms``.
    blend_s : float, 0 to 60
        Once the frequency is known, the forecast moves from the held sample to the
        harmonic forecast linearly over this time (s), so the reference does not jump.
    """

    harmonics: int = 2
    measurement_noise_mm: float = 0.2
    baseline_noise_mm_rt_s: float = 1.0
    harmonic_noise_mm_rt_s: float = 1.5
    frequency_deviation_hz: float = 0.05
    frequency_time_constant_s: float = 2.0
    relock_fraction: float = 0.3
    min_frequency_hz: float = 0.1
    max_frequency_hz: float = 0.5
    frequency_cycles: int = 3
    min_cycles: int = 2
    detrend_time_constant_s: float = 3.0
    hysteresis: float = 0.3
    blend_s: float = 1.0

    def __post_init__(self) -> None:
        _check_int(self, "harmonics", 1, 5)
        for name in (
            "measurement_noise_mm",
            "baseline_noise_mm_rt_s",
            "harmonic_noise_mm_rt_s",
            "frequency_deviation_hz",
            "frequency_time_constant_s",
            "detrend_time_constant_s",
        ):
            value = getattr(self, name)
            _check(0 < value < math.inf, name, "must be > 0 and finite", value)
        low, high = self.min_frequency_hz, self.max_frequency_hz
        _check(0.01 <= low < 2, "min_frequency_hz", "must be 0.01 to 2", low)
        _check(low < high <= 2, "max_frequency_hz", "must exceed min_frequency_hz, <= 2", high)
        _check_int(self, "frequency_cycles", 1, 20)
        _check_int(self, "min_cycles", 1, self.frequency_cycles)
        _check(0 <= self.hysteresis <= 1, "hysteresis", "must be 0 to 1", self.hysteresis)
        _check(
            0.05 <= self.relock_fraction <= 1,
            "relock_fraction",
            "must be 0.05 to 1",
            self.relock_fraction,
        )
        _check(0 <= self.blend_s <= 60, "blend_s", "must be 0 to 60", self.blend_s)


def _check(ok: bool, name: str, rule: str, value: object) -> None:
    if not ok:
        raise ValueError(f"{name} {rule}, got {value!r}")


def _check_int(params: HarmonicParams, name: str, low: int, high: int) -> None:
    value = getattr(params, name)
    ok = isinstance(value, int) and not isinstance(value, bool) and low <= value <= high
    _check(ok, name, f"must be an integer {low} to {high}", value)


# --- the filter as pure functions -------------------------------------------------------


def measurement_vector(harmonics: int) -> np.ndarray:
    """``h`` with ``z = h @ x``: the baseline plus every cosine component."""
    h = np.zeros(2 + 2 * harmonics)
    h[0] = 1.0
    h[2::2] = 1.0
    return h


def frequency_reversion(params: HarmonicParams, ts_s: float) -> float:
    """Per-tick factor ``rho = exp(-ts / frequency_time_constant_s)`` by which the frequency
    deviation from the cycle-period estimate decays."""
    return math.exp(-ts_s / params.frequency_time_constant_s)


def process_noise(params: HarmonicParams, ts_s: float) -> np.ndarray:
    """Per-tick process noise covariance ``Q`` (mm^2, rad^2/s^2) of the state.

    Baseline and harmonics are random walks (variance ``noise^2 * ts``); the frequency
    deviation is a first-order Gauss-Markov process of stationary standard deviation
    ``2 pi frequency_deviation_hz`` (variance ``sigma^2 (1 - rho^2)`` per tick).
    """
    baseline = params.baseline_noise_mm_rt_s**2 * ts_s
    rho = frequency_reversion(params, ts_s)
    frequency = (2 * math.pi * params.frequency_deviation_hz) ** 2 * (1 - rho**2)
    orders = np.repeat(np.arange(1, params.harmonics + 1), 2)
    harmonics = (params.harmonic_noise_mm_rt_s / orders) ** 2 * ts_s
    return np.diag(np.concatenate(([baseline, frequency], harmonics)))


@lru_cache(maxsize=8)
def _jacobian_layout(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Harmonic orders ``1..K``, the flat indices, in an ``n x n`` matrix, of the Jacobian
    entries that :func:`ekf_predict` fills (per harmonic its rotation block and frequency
    column, then the frequency's own entry) and the identity those entries are written into
    (read-only: copy it)."""
    flat = []
    for c in range(2, n, 2):
        s = c + 1
        flat += [c * n + c, c * n + s, s * n + c, s * n + s, c * n + OMEGA, s * n + OMEGA]
    flat.append(OMEGA * n + OMEGA)
    identity = np.eye(n)
    identity.flags.writeable = False
    return np.arange(1, (n - 2) // 2 + 1), np.array(flat), identity


def ekf_predict(
    x: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    ts_s: float,
    omega_mean: float,
    rho: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Extended Kalman predict over one tick of ``ts_s`` (s).

    Harmonic ``i`` rotates by ``i * omega * ts``: ``[c, s] <- [[cos, -sin], [sin, cos]] [c, s]``;
    the baseline stays; the frequency reverts to ``omega_mean`` (rad/s):
    ``omega <- omega_mean + rho (omega - omega_mean)``. ``P <- J P J' + Q`` (kept
    symmetric) with ``J`` the Jacobian, whose frequency column is
    ``d[c', s']/d omega = i * ts * [-s', c']`` and ``d omega'/d omega = rho``.

    The few harmonics are rotated in plain floats: numpy's per-call cost would be most of
    the time on vectors this short.
    """
    _, flat, identity = _jacobian_layout(len(x))
    state = x.tolist()
    omega = state[OMEGA]
    state[OMEGA] = omega_mean + rho * (omega - omega_mean)
    entries = []
    for c in range(2, len(state), 2):
        order = c // 2
        angle = order * omega * ts_s
        cos, sin = math.cos(angle), math.sin(angle)
        c_new = cos * state[c] - sin * state[c + 1]
        s_new = sin * state[c] + cos * state[c + 1]
        state[c], state[c + 1] = c_new, s_new
        w = order * ts_s
        entries += [cos, -sin, sin, cos, -w * s_new, w * c_new]
    entries.append(rho)
    jac = identity.copy()
    jac.flat[flat] = entries
    p_new = jac @ p @ jac.T
    p_new += p_new.T
    p_new *= 0.5
    p_new += q
    return np.array(state), p_new


def kf_update(
    x: np.ndarray, p: np.ndarray, z: float, h: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Kalman update with scalar measurement ``z = h @ x + v``, ``var(v) = r``.

    Returns
    -------
    x, p : ndarray
        Updated state and covariance ``P - P h' h P / S`` (exactly symmetric if ``P`` is).
    innovation : float
        ``z - h @ x`` before the update.
    s : float
        Innovation variance ``S = h P h' + r``.
    """
    ph = p @ h
    s = float(h @ ph) + r
    innovation = z - float(h @ x)
    g = ph / math.sqrt(s)
    return x + ph * (innovation / s), p - g[:, None] * g, innovation, s


def harmonic_forecast(x: np.ndarray, ts_s: float, leads: np.ndarray) -> np.ndarray:
    """Forecast (mm) ``leads`` ticks ahead of state ``x``: the harmonics rotated exactly.

    ``b + sum_i (c_i cos(i omega L ts) - s_i sin(i omega L ts))``; ``leads`` 1-D, int >= 0.
    """
    orders = _jacobian_layout(len(x))[0]
    angle = np.multiply.outer(orders, (x[OMEGA] * ts_s) * leads)
    return x[0] + x[2::2] @ np.cos(angle) - x[3::2] @ np.sin(angle)


# --- the frequency estimate -------------------------------------------------------------


class CycleFrequency:
    """The fundamental frequency from the periods between upward crossings of the
    detrended signal.

    Each valid sample is detrended by a running (exponential) mean; a Schmitt trigger
    (levels ``±hysteresis * rms`` of the detrended signal) finds upward crossings, timed by
    linear interpolation between ticks. A period is the time between two successive
    crossings with no marker loss between them; it is kept if it lies within half the
    shortest and twice the longest period of the band. The estimate is the median of the
    last ``frequency_cycles`` periods, clamped to the band.

    Parameters
    ----------
    params : HarmonicParams
    ts_s : float > 0
        Sample time (s).
    """

    def __init__(self, params: HarmonicParams, ts_s: float) -> None:
        self.params = params
        self.ts_s = ts_s
        self._alpha = min(1.0, ts_s / params.detrend_time_constant_s)
        self._shortest_s = 0.5 / params.max_frequency_hz
        self._longest_s = 2.0 / params.min_frequency_hz
        self.reset()

    def reset(self) -> None:
        """Forget every sample and period."""
        self._tick = 0
        self._mean = math.nan
        self._mean_square = 0.0
        self._previous = math.nan  # detrended sample at the previous tick, NaN if none
        self._armed = False
        self._last_crossing = math.nan  # tick (fractional) of the latest upward crossing
        self._periods: deque[float] = deque(maxlen=self.params.frequency_cycles)

    @property
    def cycles(self) -> int:
        """Number of periods (at most ``frequency_cycles``) the estimate is based on."""
        return len(self._periods)

    @property
    def frequency_hz(self) -> float:
        """Median frequency of the stored periods, clamped to the band (Hz); NaN if none."""
        if not self._periods:
            return math.nan
        p = self.params
        return min(p.max_frequency_hz, max(p.min_frequency_hz, 1.0 / _median(self._periods)))

    def update(self, z_mm: float | None) -> bool:
        """Take one tick's sample (mm) or ``None``; True if a new period was stored."""
        self._tick += 1
        if not valid_sample(z_mm):
            self._previous = math.nan
            self._armed = False
            self._last_crossing = math.nan
            return False
        z = float(z_mm)
        self._mean = z if math.isnan(self._mean) else self._mean + self._alpha * (z - self._mean)
        d = z - self._mean
        self._mean_square += self._alpha * (d * d - self._mean_square)
        level = self.params.hysteresis * math.sqrt(self._mean_square)
        previous, self._previous = self._previous, d
        if d < -level:
            self._armed = True
        elif self._armed and d > level and not math.isnan(previous):
            self._armed = False
            fraction = (level - previous) / (d - previous) if previous < level else 1.0
            return self._crossing(self._tick - 1 + fraction)
        return False

    def _crossing(self, tick: float) -> bool:
        last, self._last_crossing = self._last_crossing, tick
        period_s = (tick - last) * self.ts_s
        if not self._shortest_s <= period_s <= self._longest_s:  # also False if last is NaN
            return False
        self._periods.append(period_s)
        return True


def _median(values: deque[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


# --- the predictor ----------------------------------------------------------------------


class HarmonicPredictor:
    """Extended Kalman filter on a baseline + ``K``-harmonic breathing model.

    State ``x = [b, omega, c1, s1, ..., cK, sK]``: baseline ``b`` (mm, random walk),
    fundamental angular frequency ``omega`` (rad/s) and harmonic ``i`` as a pair (mm)
    rotating by ``i * omega * ts`` per tick, with random-walk process noise. Measurement
    ``z = b + c1 + ... + cK`` (mm). ``omega`` deviates from the cycle-period estimate of
    :class:`CycleFrequency` as a first-order Gauss-Markov process (standard deviation
    ``frequency_deviation_hz``, correlation time ``frequency_time_constant_s``), so one
    breath may run fast or slow while the filter cannot drift off to a harmonic; it is
    also clamped to the band after each update.

    Until ``min_cycles`` periods are measured, ``omega`` is held at the band's geometric
    centre (zero variance, so the filter is linear) and the forecast holds the latest
    sample. The first cycle estimate sets ``omega``; the forecast then blends from the held
    sample into the harmonic forecast over ``blend_s``. Marker loss predicts through (the
    harmonics keep rotating, the baseline stays, the frequency reverts to the estimate).

    Parameters
    ----------
    params : HarmonicParams
    ts_s : float > 0
        Sample time (s), the interval between calls to :meth:`update`.

    Raises
    ------
    ValueError
        If ``ts_s`` is not positive.
    """

    def __init__(self, params: HarmonicParams, ts_s: float) -> None:
        if not ts_s > 0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.params = params
        self.ts_s = float(ts_s)
        self._h = measurement_vector(params.harmonics)
        self._r = params.measurement_noise_mm**2
        self._q = process_noise(params, self.ts_s)
        self._q_fixed = self._q.copy()  # frequency held (no noise) while it is unknown
        self._q_fixed[OMEGA, OMEGA] = 0.0
        self._rho = frequency_reversion(params, self.ts_s)
        self._deviation_var = (2 * math.pi * params.frequency_deviation_hz) ** 2
        self._omega_band = (
            2 * math.pi * params.min_frequency_hz,
            2 * math.pi * params.max_frequency_hz,
        )
        self._blend_step = 1.0 if params.blend_s == 0 else min(1.0, ts_s / params.blend_s)
        self._cycles = CycleFrequency(params, self.ts_s)
        diagonal = np.arange(2, len(self._h))
        self._harmonic_diagonal = (diagonal, diagonal)
        self.reset()

    def reset(self) -> None:
        """Forget every sample and the frequency; the next valid sample starts the filter."""
        self._ready = False
        self._known = False
        self._cycles.reset()
        self._x = np.zeros(len(self._h))
        self._x[OMEGA] = math.sqrt(self._omega_band[0] * self._omega_band[1])
        self._omega_mean = self._x[OMEGA]
        self._p = np.diag(np.full(len(self._h), INITIAL_AMPLITUDE_STD_MM**2))
        self._p[0, 0] = self._r
        self._p[OMEGA, OMEGA] = 0.0
        self._last_mm = 0.0
        self._blend = 0.0
        self._relocks = 0
        self._innovation_mm = math.nan
        self._mahalanobis = math.nan

    def update(self, z_mm: float | None) -> None:
        """Advance one tick with tracker sample ``z_mm`` (mm) or ``None`` (no sample).

        Without a sample the filter only predicts; before the first valid sample nothing
        happens.
        """
        self._innovation_mm = math.nan
        self._mahalanobis = math.nan
        if self._cycles.update(z_mm) and self._cycles.cycles >= self.params.min_cycles:
            self._anchor_frequency(2 * math.pi * self._cycles.frequency_hz)
        if self._known:
            self._blend = min(1.0, self._blend + self._blend_step)
        if not self._ready:
            if valid_sample(z_mm):
                self._start(float(z_mm))
            return
        q, rho = (self._q, self._rho) if self._known else (self._q_fixed, 1.0)
        self._x, self._p = ekf_predict(self._x, self._p, q, self.ts_s, self._omega_mean, rho)
        if valid_sample(z_mm):
            self._correct(float(z_mm))

    def _start(self, z: float) -> None:
        self._x[0] = z
        self._last_mm = z
        self._ready = True

    def _correct(self, z: float) -> None:
        self._last_mm = z
        self._x, self._p, innovation, s = kf_update(self._x, self._p, z, self._h, self._r)
        self._x[OMEGA] = min(self._omega_band[1], max(self._omega_band[0], self._x[OMEGA]))
        self._innovation_mm = innovation
        self._mahalanobis = abs(innovation) / math.sqrt(s)

    def _anchor_frequency(self, omega: float) -> None:
        """Take a new cycle-period estimate (rad/s) as the frequency's mean.

        The first one starts the frequency state there, with its stationary variance; a
        later one far from the state (``relock_fraction``) restarts frequency and harmonics.
        """
        self._omega_mean = omega
        if not self._known:
            self._known = True
            self._start_frequency(omega, harmonics=False)
        elif abs(self._x[OMEGA] - omega) > self.params.relock_fraction * omega:
            self._relocks += 1
            self._start_frequency(omega, harmonics=True)

    def _start_frequency(self, omega: float, harmonics: bool) -> None:
        """Set the frequency state to ``omega`` (rad/s), uncorrelated, with its stationary
        variance; with ``harmonics``, give the harmonics back their prior variance too."""
        self._x[OMEGA] = omega
        restart = slice(OMEGA, None) if harmonics else slice(OMEGA, OMEGA + 1)
        self._p[restart, :] = 0.0
        self._p[:, restart] = 0.0
        self._p[OMEGA, OMEGA] = self._deviation_var
        if harmonics:
            self._p[self._harmonic_diagonal] = INITIAL_AMPLITUDE_STD_MM**2

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """Predicted target (mm) ``leads`` samples after the latest tick.

        Parameters
        ----------
        leads : ndarray of int >= 0
            Samples after the latest tick, any shape.

        Returns
        -------
        ndarray of float
            The shape of ``leads``; zeros before the first sample, the held latest sample
            until the frequency is known.
        """
        leads = np.asarray(leads)
        if self._blend == 0.0:
            return np.full(leads.shape, self._last_mm)
        out = harmonic_forecast(self._x, self.ts_s, leads.ravel()).reshape(leads.shape)
        if self._blend < 1.0:
            out = self._last_mm + self._blend * (out - self._last_mm)
        return out

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples, >= 0), in floats."""
        if self._blend == 0.0:
            return self._last_mm
        state = self._x.tolist()
        step = (state[OMEGA] * self.ts_s) * lead
        out = state[0]
        for c in range(2, len(state), 2):
            angle = (c // 2) * step
            out += state[c] * math.cos(angle) - state[c + 1] * math.sin(angle)
        return out if self._blend == 1.0 else self._last_mm + self._blend * (out - self._last_mm)

    @property
    def ready(self) -> bool:
        """True once a valid sample has started the filter."""
        return self._ready

    @property
    def frequency_known(self) -> bool:
        """True once ``min_cycles`` periods are measured and the frequency is estimated."""
        return self._known

    @property
    def frequency_hz(self) -> float:
        """Fundamental frequency of the filter (Hz); the band's geometric centre until known."""
        return float(self._x[OMEGA]) / (2 * math.pi)

    @property
    def relocks(self) -> int:
        """How often the filter restarted its frequency and harmonics (see
        ``relock_fraction``) since construction or reset."""
        return self._relocks

    @property
    def state(self) -> np.ndarray:
        """A copy of ``x = [b, omega, c1, s1, ..., cK, sK]`` (mm, rad/s) at the latest tick."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the state error covariance ``P`` at the latest tick."""
        return self._p.copy()

    @property
    def innovation_mm(self) -> float:
        """Latest sample minus its one-step prediction (mm); NaN without a sample."""
        return self._innovation_mm

    @property
    def mahalanobis(self) -> float:
        """``|innovation| / sqrt(S)`` (>= 0); NaN whenever :attr:`innovation_mm` is."""
        return self._mahalanobis


def build(profile: Profile) -> HarmonicPredictor:
    """The harmonic predictor for one axis, with the profile's ``[predictors.harmonic]``."""
    return HarmonicPredictor(params_from_profile(HarmonicParams, profile, "harmonic"), profile.ts_s)
