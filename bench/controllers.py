"""Benchmark: the paper's controllers side by side on the three built-in scenarios.

PID, PID + Kalman feed-forward, Smith predictor + PID and MPC (all with the cv-kalman
predictor where they use one), default profile and plant, each scenario with the surrogate
source the paper used for it: the sinusoid from the video tracker (the profile's 0.30 s
tracker delay, 0.36 s compensated latency), the bilinear trace from a file and the 3-D trace
from a position sensor (no tracker delay; the controller compensates its modelled 0.06 s
drive delay). The un-modelled 0.08 s extra lag is always there. Prints a Markdown table of
the residual RMSE per axis (normal zones), control effort and constraint violations.
Run: .venv/bin/python bench/controllers.py
"""

from __future__ import annotations

import numpy as np

from control_core.profile import with_changes
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_metrics, run_simulation
from server.profiles import load_profile

CONTROLLERS = ("none", "pid", "pid-ff", "smith-pid", "mpc")
DIRECT_SOURCE = {"tracker_delay_s": 0.0, "latency_s": 0.06}
SOURCES = {
    "paper-sinusoid": ("video", {"latency_s": 0.36}),  # the paper's H_L
    "paper-bilinear": ("file", DIRECT_SOURCE),
    "paper-sensor-3d": ("sensor", DIRECT_SOURCE),
}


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
        "| scenario (source) | controller | RMSE per axis, normal zones (mm) | C_ctrl (V) "
        "| max abs v (mm/s) | violations |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for scenario in sorted(SOURCES):
        source, changes = SOURCES[scenario]
        trajectory = builtin_scenario(scenario, profile.ts_s)
        mask = normal_mask(trajectory)
        setup = profile.simulation
        if "tracker_delay_s" in changes:
            setup = with_changes(setup, "bench", tracker_delay_s=changes["tracker_delay_s"])
        latency = changes["latency_s"]
        for controller in CONTROLLERS:
            tuning = with_changes(
                profile.tuning,
                "bench",
                controller=controller,
                predictor="cv-kalman",
                latency_s=latency,
            )
            metrics = run_metrics(run_simulation(trajectory, profile, tuning, setup), mask)
            rmse = ", ".join(f"{a} {m['rmse_mm']:.2f}" for a, m in metrics.items())
            c_ctrl = max(m["c_ctrl"] for m in metrics.values())
            vmax = max(m["max_velocity_mm_s"] for m in metrics.values())
            viol = sum(m["constraint_violations"] for m in metrics.values())
            print(
                f"| {scenario} ({source}) | {controller} | {rmse} | {c_ctrl:.3f} "
                f"| {vmax:.1f} | {viol} |"
            )


if __name__ == "__main__":
    main()
