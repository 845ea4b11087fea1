"""Benchmark: 3-axis chain step time and the real-time factor of `simulate`.

Goals (issue 2): step p99 < 1 ms; simulate paper-sinusoid >= 200x real time. Measured side
by side in one run with the paper's cv-kalman predictor and with the default ``auto``
(which runs its candidate predictors on every axis).
Run: .venv/bin/python bench/step_time.py [--ticks N] [--repeats R]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from control_core.chain import CouchChain
from control_core.plants import make_couch_model
from control_core.profile import AXES, with_changes
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_simulation
from server.profiles import load_profile


def tuned(predictor: str):
    profile = load_profile()
    return profile, with_changes(profile.tuning, "bench", predictor=predictor)


def chain_step_times(ticks: int, predictor: str) -> np.ndarray:
    """Seconds per 3-axis chain.step() in closed loop with the default plant."""
    profile, tuning = tuned(predictor)
    chain = CouchChain(profile, tuning, AXES)
    rng = np.random.default_rng(1)
    plants = [make_couch_model(profile.simulation.plant, profile, a, rng) for a in AXES]
    t = np.arange(ticks) * profile.ts_s
    target = np.stack(
        [
            3 * np.sin(2 * np.pi * t / 4.1),
            6 * np.sin(2 * np.pi * t / 6.2),
            5 * np.sin(2 * np.pi * t / 5.3 + 1),
        ],
        axis=1,
    )
    measured = np.zeros(3)
    times = np.empty(ticks)
    for k in range(ticks):
        start = time.perf_counter()
        out = chain.step(measured, target[k], True)
        times[k] = time.perf_counter() - start
        measured = np.array(
            [p.step(out.axes[a].drive_v) for p, a in zip(plants, AXES, strict=True)]
        )
    return times[100:]  # skip start-up


def realtime_factors(repeats: int, predictor: str) -> list[float]:
    """Simulated seconds per wall second of the paper-sinusoid run."""
    profile, tuning = tuned(predictor)
    trajectory = builtin_scenario("paper-sinusoid", profile.ts_s)
    factors = []
    for _ in range(repeats):
        start = time.perf_counter()
        run_simulation(trajectory, profile, tuning, profile.simulation)
        factors.append(trajectory.duration_s / (time.perf_counter() - start))
    return factors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print("| predictor | measure | median | p99 | goal | reached |")
    print("| --- | --- | --- | --- | --- | --- |")
    for predictor in ("cv-kalman", "auto"):
        steps = chain_step_times(args.ticks, predictor) * 1e3
        p99 = float(np.percentile(steps, 99))
        print(
            f"| {predictor} | 3-axis chain step (ms, {len(steps)} ticks) | "
            f"{np.median(steps):.3f} | {p99:.3f} | p99 < 1 ms | {'yes' if p99 < 1 else 'no'} |"
        )
        factors = realtime_factors(args.repeats, predictor)
        med = statistics.median(factors)
        print(
            f"| {predictor} | simulate paper-sinusoid real-time factor ({args.repeats} runs) "
            f"| {med:.0f}x | min {min(factors):.0f}x | >= 200x | "
            f"{'yes' if med >= 200 else 'no'} |"
        )


if __name__ == "__main__":
    main()
