"""Benchmark: every predictor on every corpus trace, prediction only (no couch).

Relative RMSE (Ernst 2013: prediction error / error of the signal delayed by the latency) at
0.44 s and 50 Hz, tracker noise from the profile, 20 s warm-up; the best predictor per trace
and the goal (<= 0.2 on every trace); cost per sample per axis (median µs, goal < 200).
The last column is a floor for linear predictors: ridge-3d's regression fitted in hindsight
(:func:`hindsight_ridge_3d`).
Run: .venv/bin/python bench/predictors.py [--latency S] [--seed N] [--candidates NAME ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from control_core.prediction_eval import evaluate, tracker_samples
from control_core.predictors import PREDICTORS
from control_core.predictors.auto import with_auto_params
from control_core.predictors.base import params_from_profile
from control_core.predictors.history import binned_lags
from control_core.predictors.ridge import RidgeParams, solve_ridge
from control_core.profile import Profile
from control_core.signals.breathing import CORPUS
from control_core.signals.scenarios import builtin_scenario
from control_core.signals.trajectory import Trajectory
from server.profiles import load_profile


def hindsight_ridge_3d(
    profile: Profile,
    trajectory: Trajectory,
    latency_s: float,
    warmup_s: float,
    noise_mm: float,
    seed: int,
) -> float:
    """Worst moving axis' relative RMSE of ridge-3d's regression (binned history of every
    moving axis, the profile's taps and span) with one set of weights fitted in hindsight
    on the trace's own pairs and scored on them: every pair whose window and target the
    tracker saw, made after ``warmup_s``; the samples as :func:`evaluate` draws them from ``seed``.

    These are the best fixed weights of that form for this very trace: an online fit can
    do better only by weights that change with the breathing. A floor for the linear
    predictors, then, not for every predictor.
    """
    params = params_from_profile(RidgeParams, profile, "ridge-3d")
    lags = binned_lags(params, profile.ts_s)  # (taps, window), oldest sample first
    lead, window = profile.samples(latency_s), lags.shape[1]
    truth, samples = tracker_samples(trajectory, noise_mm, seed)
    windows = sliding_window_view(samples[: len(samples) - lead], window, axis=0)
    features = (windows @ lags.T).reshape(len(windows), -1)  # every axis' taps, one row a pair
    latest = np.arange(window - 1, len(samples) - lead)  # tick of each pair's newest sample
    seen = sliding_window_view(trajectory.valid, window + lead).all(axis=1)
    pairs = seen & (latest >= profile.samples(warmup_s))
    x, k = features[pairs], latest[pairs]
    weights = solve_ridge(x.T @ x, x.T @ (samples[k + lead] - samples[k]), params.regularisation)
    error = samples[k] + x @ weights - truth[k + lead]
    delayed = truth[k] - truth[k + lead]
    return float(np.max(np.sqrt(np.mean(error**2, axis=0) / np.mean(delayed**2, axis=0))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=0.44)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warmup", type=float, default=20.0)
    parser.add_argument("--candidates", nargs="+", help="auto's candidates (default: profile)")
    args = parser.parse_args()
    profile = load_profile()
    if args.candidates:
        profile = with_auto_params(profile, candidates=args.candidates)
        print(f"auto's candidates: {', '.join(args.candidates)}")
    names = [p for p in PREDICTORS if p != "none"]
    noise = profile.simulation.tracker_noise_mm
    print(f"Relative RMSE at {args.latency} s (worst moving axis), seed {args.seed}\n")
    print("| trace | " + " | ".join(names) + " | best | <= 0.2 | ridge-3d in hindsight |")
    print("| --- " * (len(names) + 4) + "|")
    costs: dict[str, list[float]] = {n: [] for n in names}
    failures = 0
    for trace in ["paper-sinusoid", *CORPUS]:
        trajectory = builtin_scenario(trace, profile.ts_s, seed=args.seed)
        row = {}
        for name in names:
            r = evaluate(
                name,
                profile,
                trajectory,
                args.latency,
                args.warmup,
                noise_mm=noise,
                seed=args.seed,
                clock=time.perf_counter,
            )
            row[name] = max(s.relative_rmse for s in r.axes.values())
            costs[name].append(r.us_per_sample)
        best = min(row, key=row.get)
        ok = row[best] <= 0.2
        failures += not ok
        cells = " | ".join(f"{row[n]:.3f}" for n in names)
        floor = hindsight_ridge_3d(profile, trajectory, args.latency, args.warmup, noise, args.seed)
        print(
            f"| {trace} | {cells} | {best} {row[best]:.3f} | {'yes' if ok else 'NO'} "
            f"| {floor:.3f} |"
        )
    print("\n| predictor | us per sample per axis (median over traces) | < 200 |")
    print("| --- | --- | --- |")
    for name in names:
        cost = statistics.median(costs[name])
        print(f"| {name} | {cost:.1f} | {'yes' if cost < 200 else 'NO'} |")
    print(f"\ntraces over the goal: {failures}")


if __name__ == "__main__":
    main()
