"""Benchmark: 3-axis chain step time and the real-time factor of `simulate`.

Goals (issue 2): step p99 < 1 ms; simulate paper-sinusoid >= 200x real time.
Run: .venv/bin/python bench/step_time.py [--ticks N] [--repeats R]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from control_core.chain import CouchChain
from control_core.plants import make_couch_model
from control_core.profile import AXES
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_simulation
from server.profiles import load_profile


def chain_step_times(ticks: int) -> np.ndarray:
    """Seconds per 3-axis chain.step() in closed loop with the default plant."""
    profile = load_profile()
    chain = CouchChain(profile, profile.tuning, AXES)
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


def realtime_factors(repeats: int) -> list[float]:
    """Simulated seconds per wall second of the paper-sinusoid run."""
    profile = load_profile()
    trajectory = builtin_scenario("paper-sinusoid", profile.ts_s)
    factors = []
    for _ in range(repeats):
        start = time.perf_counter()
        run_simulation(trajectory, profile, profile.tuning, profile.simulation)
        factors.append(trajectory.duration_s / (time.perf_counter() - start))
    return factors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    steps = chain_step_times(args.ticks) * 1e3
    factors = realtime_factors(args.repeats)
    print("| measure | median | p99 | goal | reached |")
    print("| --- | --- | --- | --- | --- |")
    p99 = float(np.percentile(steps, 99))
    print(
        f"| 3-axis chain step (ms, {len(steps)} ticks) | {np.median(steps):.3f} | {p99:.3f} "
        f"| p99 < 1 ms | {'yes' if p99 < 1 else 'no'} |"
    )
    med = statistics.median(factors)
    print(
        f"| simulate paper-sinusoid real-time factor ({args.repeats} runs) | {med:.0f}x | "
        f"min {min(factors):.0f}x | >= 200x | {'yes' if med >= 200 else 'no'} |"
    )


if __name__ == "__main__":
    main()
