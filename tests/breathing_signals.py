"""Test signals and the relative-RMSE score shared by the linear-predictor tests.

The irregular trace follows Lujan et al. (1999), ``z(t) = z0 - b cos^{2n}(pi t / tau - phi)``,
written per cycle as ``z0 - b_c sin^{2n}(pi (t - t_c) / tau_c)`` so that each cycle starts
and ends at exhale (``z0``), where the shape is flat: period and amplitude may change from
cycle to cycle without a kink.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from control_core.predictors import Predictor
from control_core.profile import Profile, parse_profile

TS = 0.02
"""Sample time (s) of every test signal."""
LEAD_044 = 22
"""The paper's total latency, 0.44 s, in samples at :data:`TS`."""
WARMUP_S = 20.0
"""Start of the scoring (s): the predictors are still learning before it."""


def shipped_profile(name: str = "elekta-precise-clinical") -> Profile:
    """A profile shipped in ``profiles/``."""
    path = Path(__file__).resolve().parents[1] / "profiles" / f"{name}.toml"
    return parse_profile(tomllib.loads(path.read_text()), str(path))


def sinusoid(
    duration_s: float, period_s: float = 4.0, amplitude_mm: float = 6.0, offset_mm: float = 3.0
) -> np.ndarray:
    """Samples (mm) of ``offset + amplitude * sin(2 pi t / period)``."""
    t = TS * np.arange(round(duration_s / TS))
    return offset_mm + amplitude_mm * np.sin(2 * np.pi * t / period_s)


def two_sinusoids(duration_s: float) -> np.ndarray:
    """Samples (mm): a 4 s breathing sinusoid plus its 2nd harmonic and a 1.3 s ripple."""
    t = TS * np.arange(round(duration_s / TS))
    return 6.0 * np.sin(2 * np.pi * t / 4.0) + 2.0 * np.sin(2 * np.pi * t / 1.3 + 0.7)


def lujan_cycles(
    t: np.ndarray,
    rng: np.random.Generator,
    n: int,
    period_s: float,
    amplitude_mm: float,
    variability: float,
) -> np.ndarray:
    """Lujan cycles from exhale to exhale, ``-b_c sin^{2n}(pi (t - t_c) / tau_c)`` (mm), with
    each cycle's period and depth drawn about their means (relative std ``variability``,
    clipped at 2.5 std)."""
    z = np.zeros_like(t)
    start = 0.0
    while start < t[-1]:
        tau, b = (
            x * (1 + variability * float(np.clip(rng.normal(), -2.5, 2.5)))
            for x in (period_s, amplitude_mm)
        )
        cycle = (t >= start) & (t < start + tau)
        z[cycle] = -b * np.sin(np.pi * (t[cycle] - start) / tau) ** (2 * n)
        start += tau
    return z


def irregular_breathing(
    duration_s: float,
    seed: int,
    period_s: float = 4.0,
    amplitude_mm: float = 10.0,
    n: int = 2,
    variability: float = 0.15,
    drift_mm: float = 2.0,
) -> np.ndarray:
    """Noise-free irregular breathing (mm), Lujan shape.

    Parameters
    ----------
    duration_s : float > 0
    seed : int
    period_s : float > 0
        Mean cycle period (s).
    amplitude_mm : float > 0
        Mean peak-to-peak amplitude (mm).
    n : int >= 1
        Lujan shape exponent (``cos^{2n}``); 2-3 are typical.
    variability : float >= 0
        Standard deviation of each cycle's period and amplitude, relative to their means
        (clipped to +-2.5 standard deviations).
    drift_mm : float >= 0
        Amplitude of the slow baseline drift (two sinusoids of periods 47 s and 83 s).
    """
    rng = np.random.default_rng(seed)
    t = TS * np.arange(round(duration_s / TS))
    z = lujan_cycles(t, rng, n, period_s, amplitude_mm, variability)
    phase = rng.uniform(0, 2 * np.pi, 2)
    drift = np.sin(2 * np.pi * t / 47.0 + phase[0]) + np.sin(2 * np.pi * t / 83.0 + phase[1])
    return z + 0.5 * drift_mm * drift


def with_noise(truth: np.ndarray, seed: int, noise_mm: float = 0.1) -> np.ndarray:
    """``truth`` plus white Gaussian tracker noise of std ``noise_mm`` (mm)."""
    return truth + np.random.default_rng(seed).normal(0.0, noise_mm, truth.shape)


def run_forecasts(
    predictor: Predictor, samples: Iterable[float | None], leads: np.ndarray
) -> np.ndarray:
    """Feed ``samples`` one per tick; row ``k`` is the forecast after sample ``k`` (mm)."""
    return np.array([_step(predictor, z, leads) for z in samples])


def _step(predictor: Predictor, z: float | None, leads: np.ndarray) -> np.ndarray:
    predictor.update(z)
    return predictor.forecast(leads)


def relative_rmse(
    predictor: Predictor,
    measured: np.ndarray,
    truth: np.ndarray,
    lead: int = LEAD_044,
    valid: np.ndarray | None = None,
) -> float:
    """Ernst's relative RMSE of ``predictor`` at ``lead`` samples, after :data:`WARMUP_S`.

    The prediction of ``truth[k]`` made ``lead`` ticks earlier, against ``truth[k - lead]``
    (no prediction); both errors against the noise-free ``truth``. ``valid`` (bool,
    optional) marks the samples given to the predictor; the others are ``None``.
    """
    samples = [float(z) if valid is None or valid[i] else None for i, z in enumerate(measured)]
    predicted = run_forecasts(predictor, samples, np.array([lead]))[:, 0]
    start = max(lead, math.ceil(WARMUP_S / TS))
    error = predicted[start - lead : -lead] - truth[start:]
    delayed = truth[start - lead : -lead] - truth[start:]
    return float(np.sqrt(np.mean(error**2) / np.mean(delayed**2)))


def dropouts(
    n: int,
    seed: int,
    start_s: float = WARMUP_S,
    gap_s: tuple = (0.1, 1.5),
    visible_s: tuple = (0.5, 3.0),
) -> np.ndarray:
    """Validity mask (bool, ``n`` ticks): from ``start_s`` on, marker-loss gaps and visible
    stretches of uniformly random lengths (s) alternate."""
    rng = np.random.default_rng(seed)
    valid = np.ones(n, bool)
    k = round(start_s / TS)
    while k < n:
        gap = max(1, round(rng.uniform(*gap_s) / TS))
        valid[k : k + gap] = False
        k += gap + round(rng.uniform(*visible_s) / TS)
    return valid


def same_target_changes(forecasts: np.ndarray) -> np.ndarray:
    """How much the prediction of one instant changes from one tick to the next (mm).

    ``forecasts[k]`` holds the forecasts for leads ``L`` and ``L + 1`` after sample ``k``;
    element ``k`` of the result is ``|forecasts[k + 1, 0] - forecasts[k, 1]|``.
    """
    return np.abs(forecasts[1:, 0] - forecasts[:-1, 1])


def check_lifecycle(make: Callable[[], Predictor]) -> None:
    """The protocol's life cycle: zeros and not ready before the first valid sample (``None``
    and NaN do not count); a hold of the first sample; ``reset`` equals a fresh build."""
    leads = np.array([0, 1, 22, 60])
    pred = make()
    for z in (None, math.nan, math.inf):
        pred.update(z)
        assert not pred.ready
        np.testing.assert_array_equal(pred.forecast(leads), np.zeros(4))
    pred.update(2.5)
    assert pred.ready
    np.testing.assert_array_equal(pred.forecast(leads), np.full(4, 2.5))
    samples = with_noise(irregular_breathing(30.0, seed=3), seed=4)
    fresh = make()
    run_forecasts(pred, samples, leads)
    pred.reset()
    assert not pred.ready
    np.testing.assert_array_equal(pred.forecast(leads), np.zeros(4))
    np.testing.assert_array_equal(
        run_forecasts(pred, samples, leads), run_forecasts(fresh, samples, leads)
    )


def check_non_finite_is_none(make: Callable[[], Predictor]) -> None:
    """A NaN or infinite sample is marker loss, exactly like ``None``."""
    samples: list[float | None] = list(with_noise(irregular_breathing(30.0, seed=5), seed=6))
    with_none = samples.copy()
    for k in range(1200, 1230):
        samples[k] = math.nan if k % 2 else -math.inf
        with_none[k] = None
    leads = np.arange(0, 40, 3)
    np.testing.assert_array_equal(
        run_forecasts(make(), samples, leads), run_forecasts(make(), with_none, leads)
    )


def check_leads(make: Callable[[], Predictor], max_lead: int) -> None:
    """Any lead array works: its shape is kept, lead 0 is the latest sample, leads beyond
    ``max_lead`` get the ``max_lead`` forecast, every value is finite."""
    pred = make()
    samples = with_noise(irregular_breathing(30.0, seed=7), seed=8)
    run_forecasts(pred, samples, np.array([1]))
    leads = np.arange(0, 2 * max_lead).reshape(2, -1)
    out = pred.forecast(leads)
    assert out.shape == leads.shape
    assert np.isfinite(out).all()
    assert out[0, 0] == samples[-1]
    np.testing.assert_allclose(out[1], pred.forecast(np.array([max_lead]))[0], rtol=1e-12)


def check_offset_invariance(make: Callable[[], Predictor], offset_mm: float = 25.0) -> None:
    """A constant added to every sample shifts every forecast by that constant."""
    samples = with_noise(irregular_breathing(40.0, seed=11), seed=12)
    leads = np.array([0, 10, 22, 45])
    np.testing.assert_allclose(
        run_forecasts(make(), samples + offset_mm, leads),
        run_forecasts(make(), samples, leads) + offset_mm,
        atol=1e-6,
    )


def check_long_gap(make: Callable[[], Predictor], max_gap_s: float) -> float:
    """Through a loss longer than ``max_gap_s`` the forecast ends in a finite hold; once the
    marker is back the predictor recovers. Returns the relative RMSE (noise-free
    sinusoid, lead 22) over the 20 s that start 10 s after the marker is back."""
    truth = sinusoid(90.0)
    gap = range(round(30.0 / TS), round((32.0 + max_gap_s) / TS))
    samples = [None if k in gap else float(z) for k, z in enumerate(truth)]
    pred = make()
    forecasts = run_forecasts(pred, samples, np.array([0, 1, 22]))
    assert np.isfinite(forecasts).all()
    held = forecasts[gap.stop - 20 : gap.stop]
    np.testing.assert_array_equal(held, np.full_like(held, held[0, 0]))
    start, stop = gap.stop + round(10.0 / TS), gap.stop + round(30.0 / TS)
    error = forecasts[start - LEAD_044 : stop - LEAD_044, 2] - truth[start:stop]
    delayed = truth[start - LEAD_044 : stop - LEAD_044] - truth[start:stop]
    return float(np.sqrt(np.mean(error**2) / np.mean(delayed**2)))


def gap_jumps(
    make: Callable[[], Predictor],
    truth: np.ndarray,
    gap_start_s: float,
    gap_s: float,
    seed: int = 13,
) -> tuple[float, float, float]:
    """A marker loss of ``gap_s`` in noisy ``truth``: the change of the lead-22 prediction
    of one instant at the gap's start and at its end (mm), and the largest such change on
    the 10 s before the gap (normal operation)."""
    start, stop = round(gap_start_s / TS), round((gap_start_s + gap_s) / TS)
    measured = with_noise(truth, seed)
    samples = [None if start <= k < stop else float(z) for k, z in enumerate(measured)]
    forecasts = run_forecasts(make(), samples, np.array([LEAD_044, LEAD_044 + 1]))
    assert np.isfinite(forecasts).all()
    changes = same_target_changes(forecasts)
    return (
        float(changes[start - 1]),
        float(changes[stop - 1]),
        float(changes[start - round(10.0 / TS) : start - 1].max()),
    )
