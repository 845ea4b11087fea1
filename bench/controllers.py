"""Benchmark: the paper's controllers side by side on the three built-in scenarios.

PID, PID + Kalman feed-forward, Smith predictor + PID and MPC (all with the cv-kalman
predictor where they use one), default profile and plant. Prints a Markdown table of the
residual RMSE per axis (normal zones), control effort and constraint violations.
Run: .venv/bin/python bench/controllers.py
"""

from __future__ import annotations

import numpy as np

from control_core.profile import with_changes
from control_core.signals.scenarios import SCENARIOS, builtin_scenario
from control_core.simulation import run_metrics, run_simulation
from server.profiles import load_profile

CONTROLLERS = ("none", "pid", "pid-ff", "smith-pid", "mpc")


def normal_mask(trajectory) -> np.ndarray:
    """Ticks inside zones whose name starts with 'normal'."""
    t = trajectory.t_s
    mask = np.zeros(len(t), dtype=bool)
    for zone in trajectory.zones:
        if zone.name.startswith("normal"):
            mask |= (t >= zone.t0_s) & (t < zone.t1_s)
    return mask


def main() -> None:
    profile = load_profile()
    print(
        "| scenario | controller | RMSE per axis, normal zones (mm) | C_ctrl (V) | "
        "max abs v (mm/s) | violations |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for scenario in sorted(SCENARIOS):
        trajectory = builtin_scenario(scenario, profile.ts_s)
        mask = normal_mask(trajectory)
        for controller in CONTROLLERS:
            tuning = with_changes(profile.tuning, "bench", controller=controller)
            run = run_simulation(trajectory, profile, tuning, profile.simulation)
            metrics = run_metrics(run, mask)
            rmse = ", ".join(f"{a} {m['rmse_mm']:.2f}" for a, m in metrics.items())
            c_ctrl = max(m["c_ctrl"] for m in metrics.values())
            vmax = max(m["max_velocity_mm_s"] for m in metrics.values())
            viol = sum(m["constraint_violations"] for m in metrics.values())
            print(f"| {scenario} | {controller} | {rmse} | {c_ctrl:.3f} | {vmax:.1f} | {viol} |")


if __name__ == "__main__":
    main()
