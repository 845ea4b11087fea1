"""Benchmark: closed-loop compensation with the prediction chain, against the issue's goals.

1. Every corpus trace (seeds 0 and 1), default plant, ``--predictor auto``: residual RMSE
   over uncompensated RMSE per moving axis (goal <= 0.4, and never above 1).
2. paper-sinusoid: residual RMSE per normal zone with ``auto`` (goal <= 0.3 mm) and C_ctrl
   no higher than the cv-kalman run.
3. paper-sinusoid with the un-modelled 0.08 s lag: the online latency estimate (goal within
   +/- 0.02 s of the simulated truth) and the residual with ``latency_s = "auto"`` against
   the fixed setting.
4. breath-regular on a drive slower than modelled (the MPC oscillates): residual over
   uncompensated and the time spent compensating, with the residual check of the rule.
Run: .venv/bin/python bench/closed_loop.py [--seeds 0 1] [--horizon S] [--candidates NAME ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from control_core.chain import ENGAGE_S
from control_core.predictors.auto import with_auto_params
from control_core.profile import Profile, with_changes
from control_core.signals.breathing import CORPUS
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import SimulationRun, run_metrics, run_simulation, zone_metrics
from server.profiles import load_profile


def simulate(
    trace: str,
    seed: int,
    candidates: list[str] | None = None,
    profile: Profile | None = None,
    **tuning_changes,
) -> SimulationRun:
    """One closed-loop run of ``trace`` with ``profile`` (default: the default profile),
    ``auto``'s ``candidates`` (default: the profile's) and the tuning changed as given."""
    profile = profile or load_profile()
    if candidates:
        profile = with_auto_params(profile, candidates=candidates)
    tuning = with_changes(profile.tuning, "bench", **tuning_changes)
    trajectory = builtin_scenario(trace, profile.ts_s, seed=seed)
    return run_simulation(trajectory, profile, tuning, profile.simulation, seed=seed)


def modelled_latency_s() -> float:
    """The default profile's modelled latency (s): tracker plus drive delay, 0.36 s."""
    model = load_profile().model
    return round(model.tracker_delay_s + model.drive_delay_s, 6)


def corpus_table(seeds: list[int], horizon_s: float | None, candidates: list[str] | None) -> int:
    """Print residual / uncompensated per trace and axis, at MPC horizon ``horizon_s`` (s;
    None: the profile's) and with ``auto``'s ``candidates`` (None: the profile's); return
    the number over the goal."""
    changes = {} if horizon_s is None else {"horizon_s": horizon_s}
    print("| trace | seed | residual / uncompensated per axis | worst | <= 0.4 | fault latched |")
    print("| --- | --- | --- | --- | --- | --- |")
    over = 0
    for trace in CORPUS:
        for seed in seeds:
            run = simulate(trace, seed, candidates, predictor="auto", **changes)
            metrics = run_metrics(run)
            ratios = {a: m["rmse_mm"] / m["uncompensated_rmse_mm"] for a, m in metrics.items()}
            worst = max(ratios.values())
            over += worst > 0.4
            cells = ", ".join(f"{a} {r:.2f}" for a, r in ratios.items())
            verdict = "yes" if worst <= 0.4 else "NO"
            fault = (
                f"at {run.trajectory.t_s[run.fault.argmax()]:.1f} s" if run.fault.any() else "no"
            )
            print(f"| {trace} | {seed} | {cells} | {worst:.2f} | {verdict} | {fault} |")
    return over


def engaged_rmse(run: SimulationRun, t0_s: float, t1_s: float) -> tuple[float, np.ndarray]:
    """Seconds from the zone start until compensation is fully engaged (it has compensated
    for the blend-in time ``ENGAGE_S`` without a break), and the residual RMSE per axis in
    the rest of the zone (mm)."""
    t, ts = run.trajectory.t_s, run.trajectory.ts_s
    in_a_row = np.zeros(len(t), dtype=int)  # ticks compensated in a row, up to each tick
    for k, compensating in enumerate(run.compensating):
        in_a_row[k] = in_a_row[k - 1] + 1 if compensating and k else int(compensating)
    zone = (t >= t0_s - 1e-9) & (t < t1_s - 1e-9)
    after = zone & (in_a_row * ts >= ENGAGE_S - 1e-9)
    first = t[after][0]
    return first - t0_s, np.sqrt(np.mean(run.error_mm[after & (t >= first)] ** 2, axis=0))


def paper_sinusoid() -> None:
    """Per-zone residual and C_ctrl of auto against cv-kalman, and auto's residual once
    compensation is engaged (without the zone's learning or blend-in at its start)."""
    runs = {p: simulate("paper-sinusoid", 0, predictor=p) for p in ("cv-kalman", "auto")}
    zones = {p: zone_metrics(run) for p, run in runs.items()}
    print(
        "\n| zone | axis | RMSE cv-kalman | RMSE auto | <= 0.3 | C_ctrl cv-kalman | C_ctrl auto "
        "| auto once engaged (from s into the zone) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for zone_cv, zone_auto in zip(zones["cv-kalman"], zones["auto"], strict=True):
        if not zone_cv["name"].startswith("normal"):
            continue
        start_s, engaged = engaged_rmse(runs["auto"], zone_auto["t0"], zone_auto["t1"])
        for i, (axis, cv) in enumerate(zone_cv["axes"].items()):
            auto = zone_auto["axes"][axis]
            ok = "yes" if auto["rmse_mm"] <= 0.3 else "NO"
            print(
                f"| {zone_cv['name']} | {axis} | {cv['rmse_mm']:.3f} | {auto['rmse_mm']:.3f} | "
                f"{ok} | {cv['c_ctrl']:.3f} | {auto['c_ctrl']:.3f} | "
                f"{engaged[i]:.3f} (from {start_s:.2f} s) |"
            )


def latency() -> None:
    """The online estimate and the effect of latency_s = auto."""
    setup = load_profile().simulation
    truth = setup.tracker_delay_s + setup.drive_delay_s + setup.extra_lag_s
    print(f"\nLatency on paper-sinusoid (simulated truth {truth:.2f} s, predictor auto)")
    print(
        "| latency_s | axis | estimated total (s) | compensated at end (s) | "
        "RMSE per normal zone (mm) |"
    )
    print("| --- | --- | --- | --- | --- |")
    for setting in (modelled_latency_s(), "auto"):
        run = simulate("paper-sinusoid", 0, predictor="auto", latency_s=setting)
        zones = [z for z in zone_metrics(run) if z["name"].startswith("normal")]
        for axis, (compensated, estimate) in run.latency.items():
            rmse = ", ".join(f"{z['name']} {z['axes'][axis]['rmse_mm']:.3f}" for z in zones)
            total = estimate.total_latency_s
            print(
                f"| {setting} | {axis} | {'-' if total is None else f'{total:.3f}'} | "
                f"{compensated:.2f} | {rmse} |"
            )


def slow_drive() -> None:
    """Residual / uncompensated on breath-regular when the drive lags more than modelled."""
    print("\nbreath-regular, drive slower than modelled (seed 0, predictor auto)")
    print("| un-modelled lag (s) | residual / uncompensated per axis | time compensating |")
    print("| --- | --- | --- |")
    profile = load_profile()
    trajectory = builtin_scenario("breath-regular", profile.ts_s, seed=0)
    for lag in (0.08, 0.3, 0.5):
        setup = with_changes(profile.simulation, "bench", extra_lag_s=lag)
        run = run_simulation(trajectory, profile, profile.tuning, setup, seed=0)
        ratios = ", ".join(
            f"{a} {m['rmse_mm'] / m['uncompensated_rmse_mm']:.2f}"
            for a, m in run_metrics(run).items()
        )
        print(f"| {lag} | {ratios} | {run.compensating.mean():.0%} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument(
        "--horizon", type=float, help="MPC horizon of the corpus runs (s; default: profile)"
    )
    parser.add_argument(
        "--candidates", nargs="+", help="auto's candidates in the corpus runs (default: profile)"
    )
    args = parser.parse_args()
    over = corpus_table(args.seeds, args.horizon, args.candidates)
    print(f"\ntraces over the goal: {over}")
    paper_sinusoid()
    latency()
    slow_drive()


if __name__ == "__main__":
    main()
