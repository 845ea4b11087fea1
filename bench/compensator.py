"""Benchmark: the dead-zone inverse with the couch's velocity curve (the profiles' default)
against the paper's constant gains f_pos, f_neg, each with the fixed 0.36 s latency and with
``latency_s = "auto"``, predictor ``auto``, default nonlinear plant.

1. The 22 corpus runs of bench/closed_loop.py: worst-axis residual / uncompensated RMSE
   (mean, median, worst, runs <= 0.4).
2. paper-sinusoid: residual RMSE per normal zone (long, mm).
3. A mis-measured curve: paper-sinusoid normal-2 (long, mm) with the simulated couch's gain
   0.85 and 1.15 times the profile's (``[plant] gain``), the compensator left as it is.
Residuals do not depend on the machine's speed; ``--jobs`` runs that many processes
(100 runs: about 30 min with 2).
Run: .venv/bin/python bench/compensator.py [--seeds 0 1] [--jobs 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from itertools import product
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # closed_loop's runner in bench/

from bench import closed_loop  # noqa: E402
from control_core.profile import Profile, with_changes  # noqa: E402
from control_core.signals.breathing import CORPUS  # noqa: E402
from control_core.simulation import run_metrics, zone_metrics  # noqa: E402
from server.profiles import load_profile  # noqa: E402

COMPENSATORS = ("constant", "curve")
GAIN_FACTORS = (0.85, 1.15)


def latencies() -> tuple[float, str]:
    """The fixed setting (the modelled 0.36 s) and the online one."""
    return closed_loop.modelled_latency_s(), "auto"


def profile_with(compensator: str, gain_factor: float = 1.0) -> Profile:
    """The default profile with constant gains or the curve, its couch's gain scaled."""
    profile = load_profile()
    comp = profile.compensator
    if compensator == "constant":
        comp = with_changes(comp, "bench", velocity_curve_v=(), velocity_curve_mm_s=())
    plant = with_changes(profile.plant, "bench", gain=profile.plant.gain * gain_factor)
    return with_changes(profile, "bench", compensator=comp.model_dump(), plant=plant.model_dump())


def simulate(trace: str, seed: int, compensator: str, latency, gain_factor: float = 1.0):
    profile = profile_with(compensator, gain_factor)
    return closed_loop.simulate(trace, seed, profile=profile, predictor="auto", latency_s=latency)


def worst_ratio(job: tuple) -> float:
    """Worst axis' residual / uncompensated RMSE of one corpus run."""
    metrics = run_metrics(simulate(*job))
    return max(m["rmse_mm"] / m["uncompensated_rmse_mm"] for m in metrics.values())


def normal_zones_long(job: tuple) -> dict[str, float]:
    """Residual RMSE (mm) of ``long`` per normal zone of one paper-sinusoid run."""
    zones = zone_metrics(simulate("paper-sinusoid", 0, *job))
    return {
        z["name"]: z["axes"]["long"]["rmse_mm"] for z in zones if z["name"].startswith("normal")
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    args = parser.parse_args()
    setups = list(product(COMPENSATORS, latencies()))
    runs = [(trace, seed) for trace in CORPUS for seed in args.seeds]
    with ProcessPoolExecutor(args.jobs) as pool:
        corpus = {
            setup: list(pool.map(worst_ratio, [(*run, *setup) for run in runs])) for setup in setups
        }
        sinusoid = dict(zip(setups, pool.map(normal_zones_long, setups), strict=True))
        robust_jobs = list(product(COMPENSATORS, latencies(), GAIN_FACTORS))
        robust = dict(zip(robust_jobs, pool.map(normal_zones_long, robust_jobs), strict=True))
    zones = sorted(next(iter(sinusoid.values())))
    print(f"{len(runs)} corpus runs (worst-axis ratio) and paper-sinusoid long (mm)\n")
    print(
        "| compensator | latency_s | corpus mean | median | worst | runs <= 0.4 | "
        + " | ".join(zones)
        + " |"
    )
    print("| --- | --- | --- | --- | --- | --- |" + " --- |" * len(zones))
    for setup, ratios in corpus.items():
        cells = " | ".join(f"{sinusoid[setup][z]:.3f}" for z in zones)
        print(
            f"| {setup[0]} | {setup[1]} | {statistics.mean(ratios):.3f} | "
            f"{statistics.median(ratios):.3f} | {max(ratios):.3f} | "
            f"{sum(r <= 0.4 for r in ratios)} | {cells} |"
        )
    print("\nThe couch's gain off: paper-sinusoid normal-2, long (mm)\n")
    factors = " | ".join(f"gain x{f}" for f in (*GAIN_FACTORS[:1], 1.0, *GAIN_FACTORS[1:]))
    print(f"| compensator | latency_s | {factors} |")
    print("| --- | --- | --- | --- | --- |")
    for setup in setups:
        low, high = (robust[(*setup, f)]["normal-2"] for f in GAIN_FACTORS)
        print(
            f"| {setup[0]} | {setup[1]} | {low:.3f} | {sinusoid[setup]['normal-2']:.3f} "
            f"| {high:.3f} |"
        )


if __name__ == "__main__":
    main()
