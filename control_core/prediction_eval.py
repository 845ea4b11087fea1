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

from control_core.predictors import make_bank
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
    """Run predictor ``name`` over the samples of one or more axes, built as one bank (so
    that a joint predictor sees every axis).

    Parameters
    ----------
    samples : ndarray (n,) or (n, axes)
        Tracker samples (mm).
    visible : ndarray of bool (n,)
        False where the marker was lost (the tick's samples are withheld).
    lead : int >= 0
        Samples ahead.
    clock : callable, optional
        Seconds counter (e.g. ``time.perf_counter``) to time update + forecast.

    Returns
    -------
    predicted : ndarray, the shape of ``samples``
        ``predicted[k]`` is the forecast made at tick k for tick k + lead.
    us_per_sample : float or None
        Median over ticks of the µs per update + forecast of one axis, when timed.
    """
    frames = samples.reshape(len(samples), -1)
    n_axes = frames.shape[1]
    bank = make_bank(name, profile, n_axes)
    leads = np.array([lead])
    predicted = np.empty(frames.shape)
    costs = np.empty(len(frames)) if clock else None
    for k, (frame, seen) in enumerate(zip(frames, visible.tolist(), strict=True)):
        start = clock() if clock else 0.0
        bank.take(frame if seen else None)
        for i, predictor in enumerate(bank.predictors):
            predictor.update(float(frame[i]) if seen else None)
            predicted[k, i] = predictor.forecast(leads)[0]
        if clock:
            costs[k] = clock() - start
    us = float(np.median(costs)) * 1e6 / n_axes if clock else None
    return predicted.reshape(samples.shape), us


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


def tracker_samples(
    trajectory: Trajectory, noise_mm: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The truth and the tracker's samples of it (mm), one column per moving axis: the
    truth plus white noise of std ``noise_mm``, drawn from ``seed`` one axis after another."""
    rng = np.random.default_rng(seed)
    truth = trajectory.target_mm[:, [AXES.index(axis) for axis in trajectory.moving_axes]]
    samples = np.column_stack(
        [t + rng.normal(0.0, noise_mm, t.shape) if noise_mm else t for t in truth.T]
    )
    return truth, samples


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
    first = profile.samples(warmup_s)
    moving = trajectory.moving_axes
    truth, samples = tracker_samples(trajectory, noise_mm, seed)
    predicted, cost = forecasts(name, profile, samples, trajectory.valid, lead, clock)
    axes = {
        axis: score_axis(truth[:, i], predicted[:, i], trajectory.valid, lead, first)
        for i, axis in enumerate(moving)
    }
    return PredictionResult(axes=axes, us_per_sample=cost)
