"""Turn command-line options into validated profile, tuning and simulation objects."""

from __future__ import annotations

import argparse
from pathlib import Path

from control_core.profile import Profile, Simulation, Tuning, with_changes
from control_core.signals.csv_trajectory import TrajectoryError, parse_trajectory_csv
from control_core.signals.scenarios import builtin_scenario
from control_core.signals.trajectory import Trajectory


class BadOption(ValueError):
    """An option value argparse accepted but that cannot be used; the message names it."""


def tuning_from_args(profile: Profile, args: argparse.Namespace) -> Tuning:
    """The profile's tuning with --latency, --horizon, --predictor, --controller,
    --gating and --threshold applied."""
    tuning = profile.tuning
    for option, field in (
        ("latency", "latency_s"),
        ("horizon", "horizon_s"),
        ("predictor", "predictor"),
        ("controller", "controller"),
    ):
        value = getattr(args, option)
        if value is not None:
            tuning = with_changes(tuning, f"--{option}", **{field: value})
    for option, field in (("gating", "method"), ("threshold", "threshold_mm")):
        value = getattr(args, option)
        if value is not None:
            gating = with_changes(tuning.gating, f"--{option}", **{field: value})
            tuning = with_changes(tuning, f"--{option}", gating=gating.model_dump())
    return tuning


def setup_from_args(profile: Profile, args: argparse.Namespace) -> Simulation:
    """The profile's simulation set-up with --plant and the delay options applied."""
    setup = profile.simulation
    for option, field in (
        ("plant", "plant"),
        ("tracker_delay", "tracker_delay_s"),
        ("drive_delay", "drive_delay_s"),
        ("extra_lag", "extra_lag_s"),
    ):
        value = getattr(args, option)
        if value is not None:
            setup = with_changes(setup, f"--{option.replace('_', '-')}", **{field: value})
    return setup


def trajectory_from_args(profile: Profile, args: argparse.Namespace) -> Trajectory:
    """The built-in scenario or the CSV file, cut to --duration."""
    if args.scenario:
        trajectory = builtin_scenario(args.scenario, profile.ts_s, seed=args.seed)
    else:
        path = Path(args.trajectory)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise TrajectoryError(f"cannot read: {exc}", source=str(path)) from None
        trajectory = parse_trajectory_csv(text, str(path), profile.ts_s)
    if args.duration is not None:
        if not args.duration > 0:
            raise BadOption(f"--duration: must be > 0 s, not {args.duration}")
        trajectory = trajectory.truncated(args.duration)
    return trajectory
