"""``couchtrack simulate``: run the chain offline and report it like the paper's Table 1."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from control_core.profile import PLANT_MODELS, Profile, Tuning
from control_core.reliability import HOLD_CODES, held_fractions
from control_core.signals.scenarios import SCENARIOS
from control_core.simulation import (
    SimulationRun,
    gating_of,
    run_metrics,
    run_simulation,
    zone_metrics,
)
from server.options import (
    BadOption,
    latency_value,
    setup_from_args,
    trajectory_from_args,
    tuning_from_args,
)
from server.profiles import DEFAULT_PROFILE, load_profile


def add_simulate_parser(sub: argparse._SubParsersAction) -> None:
    """The ``simulate`` sub-command's options."""
    p = sub.add_parser(
        "simulate",
        help="run the compensation chain offline against a simulated couch",
        description="Closed-loop simulation of the compensation chain.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", choices=sorted(SCENARIOS), help="a built-in scenario")
    src.add_argument("--trajectory", metavar="CSV", help="a trajectory CSV (t,lat,long,vert,valid)")
    p.add_argument("--profile", default=DEFAULT_PROFILE, help="profile name or TOML path")
    p.add_argument("--plant", choices=PLANT_MODELS, help="simulated couch model (default: profile)")
    p.add_argument("--predictor", help="motion predictor (default: profile tuning)")
    p.add_argument("--controller", help="mpc, pid, pid-ff, smith-pid or none (default: profile)")
    p.add_argument(
        "--latency",
        type=latency_value,
        metavar="S|auto",
        help="total latency the controller compensates, s, or auto (default: profile)",
    )
    p.add_argument(
        "--gating", choices=("current", "predictive"), help="beam gating method (default: profile)"
    )
    p.add_argument(
        "--threshold", type=float, metavar="MM", help="gating threshold, mm (default: profile)"
    )
    p.add_argument("--horizon", type=float, metavar="S", help="MPC horizon, s (default: profile)")
    p.add_argument("--tracker-delay", type=float, metavar="S", help="simulated tracker delay, s")
    p.add_argument("--drive-delay", type=float, metavar="S", help="simulated drive delay, s")
    p.add_argument(
        "--extra-lag",
        type=float,
        metavar="S",
        help="simulated un-modelled extra lag, s (paper: 0.08)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="simulate only the first S seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario and noise (default 0)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", metavar="DIR", help="write log.csv, result.json and PNG plots here")


def compensated_latency_s(run: SimulationRun, tuning: Tuning) -> float:
    """The latency the run compensated (s): the fixed ``latency_s``, or with ``"auto"`` the
    mean over the moving axes of what each compensated at the end (``latency.axes``)."""
    if tuning.latency_s != "auto":
        return float(tuning.latency_s)
    return float(np.mean([compensated for compensated, _ in run.latency.values()]))


def simulation_result(run: SimulationRun, profile: Profile, tuning: Tuning, wall_s: float) -> dict:
    """The contract's ``simulate --json`` object, plus gating and set-up extensions."""
    duration = run.trajectory.duration_s
    setup = run.setup
    return {
        "scenario": run.trajectory.name,
        "profile": profile.name,
        "plant": setup.plant,
        "predictor": tuning.predictor,
        "controller": tuning.controller,
        "latency_s": compensated_latency_s(run, tuning),
        "duration_s": duration,
        "wall_s": wall_s,
        "realtime_factor": duration / wall_s if wall_s > 0 else float("inf"),
        "simulated_latency_s": setup.tracker_delay_s + setup.drive_delay_s + setup.extra_lag_s,
        "axes": run_metrics(run),
        "zones": zone_metrics(run),
        "gating": asdict(gating_of(run, tuning))
        | {"method": tuning.gating.method, "threshold_mm": tuning.gating.threshold_mm},
        "solver_failures": run.solver_failures,
        "compensating_fraction": float(run.compensating.mean()),
        "held_fraction": {
            axis: held_fractions(np.bincount(run.hold[:, i], minlength=HOLD_CODES), len(run.hold))
            for i, axis in enumerate(run.axes)
        },
        "latency": {
            "mode": "auto" if tuning.latency_s == "auto" else "fixed",
            "axes": {
                axis: {"compensated_s": compensated, **asdict(estimate)}
                for axis, (compensated, estimate) in run.latency.items()
            },
        },
    }


_COLUMNS = (
    ("rmse_mm", "RMSE", "{:6.2f}"),
    ("mean_mm", "mean", "{:6.2f}"),
    ("std_mm", "std", "{:6.2f}"),
    ("p95_mm", "p95", "{:6.2f}"),
    ("max_mm", "max", "{:6.2f}"),
    ("c_ctrl", "C_ctrl", "{:7.3f}"),
    ("uncompensated_rmse_mm", "uncomp", "{:7.2f}"),
    ("max_velocity_mm_s", "max|v|", "{:7.1f}"),
    ("constraint_violations", "viol", "{:5d}"),
)


def format_table(result: dict) -> str:
    """A readable report: the run's settings, per-zone and whole-run metrics, gating."""
    head = (
        f"{result['scenario']} | profile {result['profile']} | plant {result['plant']} | "
        f"predictor {result['predictor']} | controller {result['controller']} | "
        f"latency {result['latency']['mode']} {result['latency_s']:.2f} s "
        f"(simulated {result['simulated_latency_s']:.2f} s)"
    )
    lines = [
        head,
        f"{result['duration_s']:.1f} s simulated in {result['wall_s']:.2f} s "
        f"({result['realtime_factor']:.0f}x real time)",
        "",
        "Residual target motion (error = target + couch), mm; C_ctrl in V",
        f"{'zone':<13}{'t [s]':>12}  {'axis':<5}"
        + "".join(f"{title:>{len(fmt.format(0))}}" for _, title, fmt in _COLUMNS),
    ]
    rows = [(z["name"], f"{z['t0']:.0f}-{z['t1']:.0f}", z["axes"]) for z in result["zones"]]
    rows.append(("whole run", f"0-{result['duration_s']:.0f}", result["axes"]))
    for name, span, axes in rows:
        for axis, m in axes.items():
            cells = "".join(fmt.format(m[key]) for key, _, fmt in _COLUMNS)
            lines.append(f"{name:<13}{span:>12}  {axis:<5}{cells}")
    g = result["gating"]
    lines += [
        "",
        f"Gating ({g['method']}, {g['threshold_mm']:.1f} mm): beam on "
        f"{100 * g['duty_cycle']:.1f} % of the time, {g['switch_count']} switches, "
        f"{g['short_on_periods']} short beam-on periods of {g['beam_on_periods']}",
    ]
    lines.append(
        f"Compensating {100 * result['compensating_fraction']:.1f} % of the time; "
        "held by the reliability rule:"
    )
    for axis, held in result["held_fraction"].items():
        reasons = [f"{reason} {100 * f:.1f} %" for reason, f in held.items() if f > 0]
        lines.append(f"  {axis:<5} {', '.join(reasons) or 'never'}")
    lines.append(f"Latency ({result['latency']['mode']}), at the end of the run:")
    for axis, lat in result["latency"]["axes"].items():
        est = "not enough motion to estimate"
        if lat["drive_delay_s"] is not None:
            est = (
                f"estimated total {lat['total_latency_s']:.3f} s = drive "
                f"{lat['drive_delay_s']:.3f} s (un-modelled {lat['unmodelled_lag_s']:+.3f} s)"
                f" + assumed tracker, confidence {lat['confidence']:.2f}"
            )
        lines.append(f"  {axis:<5} compensated {lat['compensated_s']:.2f} s; {est}")
    if result["solver_failures"]:
        lines.append(f"Solver failures: {result['solver_failures']} ticks (fallback used)")
    return "\n".join(lines)


def run_simulate_command(args: argparse.Namespace) -> int:
    """Parse, simulate, report; returns the exit status."""
    profile = load_profile(args.profile)
    tuning = tuning_from_args(profile, args)
    setup = setup_from_args(profile, args)
    trajectory = trajectory_from_args(profile, args)
    out_dir = Path(args.out) if args.out else None
    if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
        raise BadOption(f"--out: {out_dir} exists and is not a folder")
    start = time.perf_counter()
    run = run_simulation(trajectory, profile, tuning, setup, seed=args.seed)
    result = simulation_result(run, profile, tuning, time.perf_counter() - start)
    if out_dir is not None:
        from server.sim_outputs import write_outputs

        write_outputs(out_dir, run, result, tuning)
        print(f"wrote {out_dir}/log.csv, result.json, tracking.png, control.png", file=sys.stderr)
    print(json.dumps(result) if args.json else format_table(result))
    return 0
