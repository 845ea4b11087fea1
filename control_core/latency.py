"""Online latency estimation: how late the couch really answers (paper 3.3.3, figure 11).

The paper found, after the fact, an un-modelled extra lag of 0.08 s between the reference
and the couch. This module measures it while the loop runs, from what the loop itself sees
each tick: the command u(k) it sent (controller domain, V), the potentiometer reading y(k)
(mm) and the tracker sample s(k) (mm), which shows the target at k - T_tr.

Timing (samples of Ts, ``control_core.controller``): a command u(k) acts on the couch D
ticks later, during [k+D, k+D+1), so y(k+D+1) is the first reading it moves. The chain
models D as d (``model.drive_delay_s``) and compensates a total latency H_L
(``tuning.latency_s``) on the assumption that the tracker delay is T_tr = H_L - d.

(a) Drive delay D: observable. Run u through the controller's own model without delay
(the velocity lag of ``DiscreteAxisModel``) to get the position increments it explains,
dŷ(k) = ŷ(k+1) - ŷ(k), and find the shift that best aligns them with the measured increments
dy(k) = y(k+1) - y(k) ≈ g dŷ(k - D). Increments, not positions: they remove the
integrator, whose drift and offset would dominate a position correlation and flatten its
peak, and they keep the command's fast content that sharpens it. The normalised
cross-correlation is blind to the gain g, so a wrong model gain, the dead-zone inverse's
residual nonlinearity (roughly linear after compensation) and the look-up-table curve
barely move the peak; potentiometer noise and quantisation average out over the window.
Only causal shifts 0 <= D <= max_lag are searched: the feedback path (y now shapes u
later) correlates at negative shifts and must not be mistaken for the forward path. D is
what the plant does, whatever d the chain models, so changing d from the estimate does not
feed back into the estimate. It is the delay of the best linear fit "model + delay", which
is the transport delay when the compensated couch is close to linear. Measured in the
closed loop (MPC, paper sinusoid, true D = 0.14 s): 0.139-0.141 s on the ``nonlinear`` and
``linear-dz`` plants, 0.130 s on ``bilinear`` (its discrete input path leads the
zero-order-hold model by about half a sample), but 0.108 s on ``friction``: Coulomb
friction, which the dead-zone inverse does not cancel, adds a velocity step at each
reversal that the feedback then correlates with earlier commands.

(b) Total latency T_tr + D: the tracker delay T_tr is *not* observable from s, u and y. A
target that moved δ earlier, seen by a tracker δ slower, gives the same samples, the same
commands and the same couch motion; only the (unseen) error differs. The tracker samples
the target relative to the couch top, so they carry no echo of the couch motion from which
T_tr could be timed either. T_tr must therefore come from outside the loop: the tracker's
specification, a one-off calibration, or timestamps (OpenIGTLink messages are stamped; with
synchronised clocks their age is T_tr). Here it is the configured
``tracker_delay_samples_assumed``, and ``total_latency_s = T_tr + D``: the H_L the chain
should compensate.

What the target channel does measure is the end-to-end result, the paper's figure-11
observation: the couch should follow the negated target, y(k) = -s(k + T_tr), and
``residual_lag_s`` is the lag of y behind -s(. + T_tr), the latency the loop currently
leaves uncompensated. It sums the predictor's phase lag, the closed loop's tracking lag and
any latency mismatch, and the feedback partly hides a drive-delay error (in the reference
loop it stays near 0.09 s whether the extra lag is 0 or 0.14 s, while the residual error
grows fourfold through a limit cycle). It is measured against the assumed T_tr, so an
error in T_tr shifts it unseen. It is a diagnostic, not a way to set d: the chain must take d
from (a).

Cost: ``update()`` stores three samples and advances a two-state filter (a few
microseconds); every ``update_every_s`` the estimate is recomputed from ring buffers of
``window_s`` by two normalised cross-correlations (a fraction of a millisecond).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_core.linear_model import DiscreteAxisModel


class LatencyConfigError(ValueError):
    """Invalid latency-estimator parameters; the message names the field."""


@dataclass(frozen=True)
class LatencyParams:
    """Settings of the online latency estimator.

    Attributes
    ----------
    window_s : float > 0
        Length of the history correlated at each update (s); 20-30 s spans several breaths.
    update_every_s : float > 0
        Interval between updates of the estimate (s).
    max_lag_s : float > 0
        Largest lag searched (s), for the drive delay and (either sign) for the residual lag;
        at most half the window.
    min_motion_mm : float > 0
        Least peak-to-peak couch (and target) motion in the window for an estimate (mm).
    min_correlation : float in (0, 1)
        Least normalised correlation at the drive-delay peak for an estimate.
    min_residual_correlation : float in (0, 1)
        Least normalised correlation at the residual-lag peak: higher, because a window
        that mixes regimes (compensation switched on or off, a restart transient) still
        correlates well enough to give a meaningless lag.
    """

    window_s: float = 20.0
    update_every_s: float = 1.0
    max_lag_s: float = 1.0
    min_motion_mm: float = 1.0
    min_correlation: float = 0.5
    min_residual_correlation: float = 0.9

    def __post_init__(self) -> None:
        for name in ("window_s", "update_every_s", "max_lag_s", "min_motion_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise LatencyConfigError(f"{name} must be finite and > 0, not {value!r}")
        if self.max_lag_s > self.window_s / 2:
            raise LatencyConfigError(
                f"max_lag_s ({self.max_lag_s} s) must be at most half of window_s "
                f"({self.window_s} s)"
            )
        for name in ("min_correlation", "min_residual_correlation"):
            value = getattr(self, name)
            if not 0 < value < 1:
                raise LatencyConfigError(f"{name} must be in (0, 1), not {value!r}")


@dataclass(frozen=True)
class LatencyEstimate:
    """The latest latency estimate of one axis; None where the window does not tell.

    Attributes
    ----------
    drive_delay_s : float or None
        D: delay from a command u to the couch motion it causes (s), beyond the dynamics the
        controller's model explains; compare ``model.drive_delay_s``. None also when the
        peak lies on an end of [0, ``max_lag_s``] (a D under Ts/2 is not reported).
    total_latency_s : float or None
        T_tr + D: assumed tracker delay plus ``drive_delay_s`` (s), the latency H_L the chain
        should compensate.
    unmodelled_lag_s : float or None
        ``drive_delay_s`` minus the modelled drive delay (s): the paper's extra 0.08 s.
    confidence : float in [0, 1]
        Normalised correlation at the drive-delay peak; 0 when ``drive_delay_s`` is None.
    residual_lag_s : float or None
        Lag of the couch behind the negated target, with the target's time taken as the
        tracker sample's time minus the assumed tracker delay (s): the latency the loop
        currently leaves uncompensated (negative: it over-compensates).
    residual_confidence : float in [0, 1]
        Normalised correlation at the residual-lag peak; 0 when ``residual_lag_s`` is None.
    """

    drive_delay_s: float | None = None
    total_latency_s: float | None = None
    unmodelled_lag_s: float | None = None
    confidence: float = 0.0
    residual_lag_s: float | None = None
    residual_confidence: float = 0.0


def estimate_lag_s(
    reference: np.ndarray,
    response: np.ndarray,
    ts_s: float,
    max_lag_s: float,
    *,
    min_lag_s: float | None = None,
) -> tuple[float, float]:
    """Lag of ``response`` behind ``reference``: response(t) ≈ g reference(t - lag) + c, g > 0.

    Maximises the normalised cross-correlation over the integer lags in
    [``min_lag_s``, ``max_lag_s``], each computed over the same stretch of ``response``,
    then refines the peak by a parabola through it and its two neighbours. A peak on the
    edge of the range is not refined (the true lag may lie beyond).

    Parameters
    ----------
    reference, response : ndarray, shape (n,)
        Equally sampled signals of one length; NaN marks a missing sample (marker loss),
        left out of every pair it belongs to.
    ts_s : float > 0
        Sample time (s).
    max_lag_s : float >= 0
        Largest lag searched (s).
    min_lag_s : float <= max_lag_s, optional
        Smallest lag searched (s, may be negative: response leading); default ``-max_lag_s``.

    Returns
    -------
    lag_s : float
        Lag (s), NaN when either signal is constant (or missing) over the compared stretch.
    correlation : float in [-1, 1]
        Normalised correlation at the peak (0 with a NaN lag).

    Raises
    ------
    ValueError
        Bad shapes, infinite samples, bad parameters, or fewer than 3 samples compared.
    """
    lo, hi = _lag_range(ts_s, max_lag_s, min_lag_s)
    x, y = _checked_pair(reference, response, hi - lo)
    rho = _normalised_xcorr(x, y, lo, hi)
    if not np.any(rho):
        return math.nan, 0.0
    peak = int(np.argmax(rho))
    offset, value = _parabolic_peak(rho, peak)
    return (lo + peak + offset) * ts_s, value


def _lag_range(ts_s: float, max_lag_s: float, min_lag_s: float | None) -> tuple[int, int]:
    """Integer lag range [lo, hi] (samples) inside [min_lag_s, max_lag_s]."""
    if not (math.isfinite(ts_s) and ts_s > 0):
        raise ValueError(f"ts_s must be finite and > 0, not {ts_s!r}")
    if not (math.isfinite(max_lag_s) and max_lag_s >= 0):
        raise ValueError(f"max_lag_s must be finite and >= 0, not {max_lag_s!r}")
    low = -max_lag_s if min_lag_s is None else min_lag_s
    if not (math.isfinite(low) and low <= max_lag_s):
        raise ValueError(f"min_lag_s must be finite and <= max_lag_s, not {min_lag_s!r}")
    eps = 1e-9
    return math.ceil(low / ts_s - eps), math.floor(max_lag_s / ts_s + eps)


def _checked_pair(
    reference: np.ndarray, response: np.ndarray, span: int
) -> tuple[np.ndarray, np.ndarray]:
    """Both signals as float arrays, validated for a correlation over ``span`` + 1 lags."""
    x = np.asarray(reference, dtype=float)
    y = np.asarray(response, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"reference and response must be 1-D of one length: {x.shape}, {y.shape}")
    if len(x) - span < 3:
        raise ValueError(f"{len(x)} samples leave fewer than 3 to compare over {span + 1} lags")
    if np.isinf(x).any() or np.isinf(y).any():
        raise ValueError("reference and response must not be infinite (NaN marks a gap)")
    return x, y


def _normalised_xcorr(x: np.ndarray, y: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Pearson correlation of y(k) with x(k - lag) for lag = lo ... hi, over one stretch of y.

    The stretch is every k for which x(k - lag) exists for all lags. Each lag uses the pairs
    in which both samples are present (not NaN); a lag with fewer than 3 pairs, or at which
    either side is constant, correlates 0.
    """
    n = len(x)
    k0, k1 = max(0, hi), min(n, n + lo)
    xs, wx = _centred(x[k0 - hi : k1 - lo])
    ys, wy = _centred(y[k0:k1])
    if not (xs.any() and ys.any()):
        return np.zeros(hi - lo + 1)

    def xcorr(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # index: lag - lo
        return np.correlate(a, b, mode="valid")[::-1]

    count = xcorr(wx, wy)
    sx, sxx = xcorr(xs, wy), xcorr(xs * xs, wy)
    sy, syy = xcorr(wx, ys), xcorr(wx, ys * ys)
    pairs = np.maximum(count, 1.0)
    var_x, var_y = sxx - sx * sx / pairs, syy - sy * sy / pairs
    cov = xcorr(xs, ys) - sx * sy / pairs
    floor = 1e-12 * pairs  # variances are of signals scaled to a unit range
    usable = (count >= 3) & (var_x > floor) & (var_y > floor)
    denom = np.sqrt(np.where(usable, var_x * var_y, 1.0))
    return np.where(usable, cov / denom, 0.0)


def _centred(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v scaled to a unit range about its mean with gaps as 0, presence as 0/1 floats);
    all zeros when v has fewer than two distinct present values."""
    present = np.isfinite(v)
    if not present.any():
        return np.zeros_like(v), present.astype(float)
    values = v[present]
    span = float(values.max() - values.min())
    if span == 0.0:
        return np.zeros_like(v), present.astype(float)
    return np.where(present, (v - values.mean()) / span, 0.0), present.astype(float)


def _parabolic_peak(rho: np.ndarray, i: int) -> tuple[float, float]:
    """Sub-sample offset in [-0.5, 0.5] of the vertex near sample i and its value (<= 1)."""
    if i == 0 or i == len(rho) - 1:
        return 0.0, float(rho[i])
    left, mid, right = rho[i - 1], rho[i], rho[i + 1]
    curvature = left - 2.0 * mid + right
    if curvature >= 0.0:
        return 0.0, float(mid)
    offset = min(max(0.5 * (left - right) / curvature, -0.5), 0.5)
    return float(offset), float(min(mid - 0.25 * (left - right) * offset, 1.0))


class LatencyEstimator:
    """Per-axis online estimate of the drive delay and the total latency (see module doc).

    Parameters
    ----------
    params : LatencyParams
    model : DiscreteAxisModel
        The controller's couch model, sampled at ``ts_s``; its delay-free response to u is
        what the couch motion is aligned with.
    modelled_drive_delay_samples : int >= 0
        d, the drive delay the controller models (samples).
    tracker_delay_samples_assumed : int >= 0
        T_tr, the tracker delay the chain assumes, H_L - d (samples).
    ts_s : float > 0
        Sample time (s), one ``update()`` per tick.
    phase : int >= 0
        Tick (modulo the update interval) at which this estimator recomputes; give the
        axes different phases so their periodic work falls on different ticks.

    Raises
    ------
    LatencyConfigError
        Negative delays, a bad sample time, a model at another sample time, or a window
        shorter than the lag search needs.
    """

    def __init__(
        self,
        params: LatencyParams,
        model: DiscreteAxisModel,
        modelled_drive_delay_samples: int,
        tracker_delay_samples_assumed: int,
        ts_s: float,
        phase: int = 0,
    ) -> None:
        _check_setup(model, modelled_drive_delay_samples, tracker_delay_samples_assumed, ts_s)
        self.params = params
        self._ts = ts_s
        self._d = modelled_drive_delay_samples
        self._tracker = tracker_delay_samples_assumed
        self._every = max(1, round(params.update_every_s / ts_s))
        self._phase = phase % self._every  # estimators of several axes take turns
        self._n = round(params.window_s / ts_s) + 1  # readings: n - 1 increments
        if self._n - 1 - self._tracker < 3 * round(params.max_lag_s / ts_s):
            raise LatencyConfigError("window_s is too short for max_lag_s and the tracker delay")
        self._a01, self._a11 = float(model.a[0, 1]), float(model.a[1, 1])
        self._b0, self._b1 = float(model.b[0]), float(model.b[1])
        self._v = 0.0  # delay-free model velocity (mm/s)
        # each sample is written twice, at i and i + n, so buf[i+1 : i+1+n] is the window
        self._buf = np.zeros((3, 2 * self._n))  # rows: y, model increment, tracker sample
        self._ticks = 0
        self._estimate = LatencyEstimate()

    @property
    def estimate(self) -> LatencyEstimate:
        """The latest estimate (all None until a window of motion has been seen)."""
        return self._estimate

    def update(self, u_v: float, measured_couch_mm: float, target_sample_mm: float | None) -> None:
        """Record one tick k; every ``update_every_s`` recompute the estimate.

        Parameters
        ----------
        u_v : float
            Command u(k) sent this tick, controller domain (V): the one that acts d ticks
            later (0 when the chain did not drive, e.g. at a range end).
        measured_couch_mm : float
            Potentiometer reading y(k) (mm), the one u(k) was computed from.
        target_sample_mm : float or None
            Tracker sample s(k) (mm), None while the marker is lost.
        """
        increment = self._a01 * self._v + self._b0 * u_v  # ŷ(k+1) - ŷ(k)
        self._v = self._a11 * self._v + self._b1 * u_v
        i = self._ticks % self._n
        column = (
            measured_couch_mm,
            increment,
            math.nan if target_sample_mm is None else target_sample_mm,
        )
        self._buf[:, i] = column
        self._buf[:, i + self._n] = column
        self._ticks += 1
        if self._ticks >= self._n and self._ticks % self._every == self._phase:
            self._estimate = self._compute()

    def _window(self) -> np.ndarray:
        """The last n ticks, oldest first, rows as in ``_buf`` (a view)."""
        start = self._ticks % self._n
        return self._buf[:, start : start + self._n]

    def _compute(self) -> LatencyEstimate:
        """Estimate from the current window (see module doc for (a) and (b))."""
        y, increment, sample = self._window()
        if np.ptp(y) < self.params.min_motion_mm:
            return LatencyEstimate()
        drive = self._aligned(increment[:-1], np.diff(y), 0.0, self.params.min_correlation)
        residual = self._residual(y, sample)
        if drive is None:
            drive_delay = total = unmodelled = None
            confidence = 0.0
        else:
            drive_delay, confidence = drive
            total = drive_delay + self._tracker * self._ts
            unmodelled = drive_delay - self._d * self._ts
        lag, residual_confidence = (None, 0.0) if residual is None else residual
        return LatencyEstimate(
            drive_delay_s=drive_delay,
            total_latency_s=total,
            unmodelled_lag_s=unmodelled,
            confidence=confidence,
            residual_lag_s=lag,
            residual_confidence=residual_confidence,
        )

    def _residual(self, y: np.ndarray, sample: np.ndarray) -> tuple[float, float] | None:
        """Lag of y(k) behind -s(k + T_tr), or None (marker lost too long, target still)."""
        present = np.isfinite(sample)
        if present.mean() < 0.5 or np.ptp(sample[present]) < self.params.min_motion_mm:
            return None
        n = len(y) - self._tracker
        return self._aligned(
            -sample[self._tracker :],
            y[:n],
            -self.params.max_lag_s,
            self.params.min_residual_correlation,
        )

    def _aligned(
        self, reference: np.ndarray, response: np.ndarray, min_lag_s: float, min_rho: float
    ) -> tuple[float, float] | None:
        """(lag, correlation), or None when the peak is below min_rho or on the range's edge."""
        lag, rho = estimate_lag_s(
            reference, response, self._ts, self.params.max_lag_s, min_lag_s=min_lag_s
        )
        edge = self._ts / 2
        inside = min_lag_s + edge < lag < self.params.max_lag_s - edge
        if not (inside and rho >= min_rho):
            return None
        return lag, rho


def _check_setup(model: DiscreteAxisModel, d: int, tracker: int, ts_s: float) -> None:
    """Raise LatencyConfigError for an estimator that cannot be built."""
    if not (math.isfinite(ts_s) and ts_s > 0):
        raise LatencyConfigError(f"ts_s must be finite and > 0, not {ts_s!r}")
    if abs(model.ts_s - ts_s) > 1e-12:
        raise LatencyConfigError(f"model sampled at {model.ts_s} s, estimator at {ts_s} s")
    for name, value in (
        ("modelled_drive_delay_samples", d),
        ("tracker_delay_samples_assumed", tracker),
    ):
        if int(value) != value or value < 0:
            raise LatencyConfigError(f"{name} must be an integer >= 0, not {value!r}")
