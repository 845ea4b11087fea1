"""Prediction-only evaluation of a predictor on a trajectory (no couch).

At every tick k the predictor takes the sample of tick k (``None`` where the marker was
lost) and forecasts the target ``L`` samples ahead. The forecast for tick k+L is compared
with the truth at k+L, and so is the signal delayed by the latency, z(k), which is what a
system without prediction would use. The relative RMSE (Ernst et al. 2013) is the ratio of
the two RMS errors: below 1 the predictor helps, above 1 it is worse than no prediction.
Only ticks after the warm-up whose truth was seen by the tracker are scored. ``auto``
chooses its candidate by their errors at the evaluated lead, unless the profile sets
``predictors.auto.score_lead_s``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from control_core.predictors import make_predictor
from control_core.predictors.auto import MAX_SCORE_LEAD_S, with_auto_params
from control_core.profile import AXES, Profile
from control_core.signals.trajectory import Trajectory


@dataclass(frozen=True)
class AxisPrediction:
    """Scores of one predictor on one axis (mm)."""

    rmse_mm: float
    relative_rmse: float
    p95_mm: float


@dataclass(frozen=True)
class PredictionResult:
    """Scores per moving axis, and the cost per sample per axis (µs, median) when timed."""

    axes: dict[str, AxisPrediction]
    us_per_sample: float | None


def forecasts(
    name: str,
    profile: Profile,
    samples: np.ndarray,
    visible: np.ndarray,
    lead: int,
    clock: Callable[[], float] | None = None,
) -> tuple[np.ndarray, float | None]:
    """Run predictor ``name`` over one axis' samples.

    Parameters
    ----------
    samples : ndarray (n,)
        Tracker samples (mm).
    visible : ndarray of bool (n,)
        False where the marker was lost (the sample is withheld).
    lead : int >= 0
        Samples ahead.
    clock : callable, optional
        Seconds counter (e.g. ``time.perf_counter``) to time update + forecast.

    Returns
    -------
    predicted : ndarray (n,)
        ``predicted[k]`` is the forecast made at tick k for tick k + lead.
    us_per_sample : float or None
        Median µs per update + forecast, when timed.
    """
    predictor = make_predictor(name, profile)
    leads = np.array([lead])
    predicted = np.empty(len(samples))
    costs = np.empty(len(samples)) if clock else None
    for k, (z, seen) in enumerate(zip(samples.tolist(), visible.tolist(), strict=True)):
        start = clock() if clock else 0.0
        predictor.update(z if seen else None)
        predicted[k] = predictor.forecast(leads)[0]
        if clock:
            costs[k] = clock() - start
    return predicted, (float(np.median(costs)) * 1e6 if clock else None)


def auto_scored_at(profile: Profile, lead_s: float) -> Profile:
    """The profile with ``auto`` scoring its candidates ``lead_s`` ahead (s), unless the
    profile sets ``predictors.auto.score_lead_s`` itself."""
    if profile.predictors.get("auto", {}).get("score_lead_s", 0) != 0:
        return profile
    return with_auto_params(profile, score_lead_s=min(lead_s, MAX_SCORE_LEAD_S))


def score_axis(
    truth: np.ndarray, predicted: np.ndarray, visible: np.ndarray, lead: int, first: int
) -> AxisPrediction:
    """Scores of forecasts made at ticks >= ``first`` against the truth ``lead`` ticks later."""
    made = np.arange(first, len(truth) - lead)
    made = made[visible[made + lead]]
    if made.size < 2:
        raise ValueError("too few scored samples: the trajectory is shorter than warm-up + lead")
    error = predicted[made] - truth[made + lead]
    delayed = truth[made] - truth[made + lead]
    delayed_rms = float(np.sqrt(np.mean(delayed**2)))
    rmse = float(np.sqrt(np.mean(error**2)))
    return AxisPrediction(
        rmse_mm=rmse,
        relative_rmse=rmse / delayed_rms if delayed_rms > 0 else float("inf"),
        p95_mm=float(np.percentile(np.abs(error), 95.0)),
    )


def evaluate(
    name: str,
    profile: Profile,
    trajectory: Trajectory,
    latency_s: float,
    warmup_s: float,
    noise_mm: float = 0.0,
    seed: int = 0,
    clock: Callable[[], float] | None = None,
) -> PredictionResult:
    """Score predictor ``name`` on every moving axis of ``trajectory``.

    Parameters
    ----------
    latency_s : float > 0
        How far ahead to predict (s), rounded to whole samples.
    warmup_s : float >= 0
        Forecasts made before this time are not scored (s).
    noise_mm : float >= 0
        Std of tracker noise added to the samples (the truth stays noise-free).
    """
    lead = profile.samples(latency_s)
    if lead < 1:
        raise ValueError(f"latency {latency_s} s is less than one sample")
    profile = auto_scored_at(profile, latency_s)
    rng = np.random.default_rng(seed)
    first = profile.samples(warmup_s)
    axes, costs = {}, []
    for axis in trajectory.moving_axes:
        truth = trajectory.target_mm[:, AXES.index(axis)]
        samples = truth + rng.normal(0.0, noise_mm, truth.shape) if noise_mm else truth
        predicted, cost = forecasts(name, profile, samples, trajectory.valid, lead, clock)
        axes[axis] = score_axis(truth, predicted, trajectory.valid, lead, first)
        if cost is not None:
            costs.append(cost)
    return PredictionResult(axes=axes, us_per_sample=float(np.median(costs)) if costs else None)
