"""Benchmark: every predictor on every corpus trace, prediction only (no couch).

Relative RMSE (Ernst 2013: prediction error / error of the signal delayed by the latency) at
0.44 s and 50 Hz, tracker noise from the profile, 20 s warm-up; the best predictor per trace
and the goal (<= 0.2 on every trace); cost per sample per axis (median µs, goal < 200).
Run: .venv/bin/python bench/predictors.py [--latency S] [--seed N] [--candidates NAME ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

from control_core.prediction_eval import evaluate
from control_core.predictors import PREDICTORS
from control_core.predictors.auto import with_auto_params
from control_core.signals.breathing import CORPUS
from control_core.signals.scenarios import builtin_scenario
from server.profiles import load_profile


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
    print("| trace | " + " | ".join(names) + " | best | <= 0.2 |")
    print("| --- " * (len(names) + 3) + "|")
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
        print(f"| {trace} | {cells} | {best} {row[best]:.3f} | {'yes' if ok else 'NO'} |")
    print("\n| predictor | us per sample per axis (median over traces) | < 200 |")
    print("| --- | --- | --- |")
    for name in names:
        cost = statistics.median(costs[name])
        print(f"| {name} | {cost:.1f} | {'yes' if cost < 200 else 'NO'} |")
    print(f"\ntraces over the goal: {failures}")


if __name__ == "__main__":
    main()
