"""Turn command-line options into validated profile, tuning and simulation objects."""

from __future__ import annotations

import argparse
from pathlib import Path

from control_core.profile import M, Profile, Simulation, Tuning, with_changes
from control_core.signals.csv_trajectory import TrajectoryError, parse_trajectory_csv
from control_core.signals.scenarios import builtin_scenario
from control_core.signals.trajectory import Trajectory


class BadOption(ValueError):
    """An option value argparse accepted but that cannot be used; the message names it."""


def latency_value(text: str) -> float | str:
    """``--latency``: seconds, or ``auto`` (estimated online)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds or 'auto', not {text!r}") from None


TUNING_OPTIONS = (
    ("latency", "latency_s"),
    ("horizon", "horizon_s"),
    ("predictor", "predictor"),
    ("controller", "controller"),
)
GATING_OPTIONS = (("gating", "method"), ("threshold", "threshold_mm"))
SETUP_OPTIONS = (
    ("plant", "plant"),
    ("tracker_delay", "tracker_delay_s"),
    ("drive_delay", "drive_delay_s"),
    ("extra_lag", "extra_lag_s"),
)


def _override(obj: M, args: argparse.Namespace, options: tuple[tuple[str, str], ...]) -> M:
    """A validated copy of ``obj`` with each given option's value put in its field."""
    for option, field in options:
        value = getattr(args, option)
        if value is not None:
            obj = with_changes(obj, f"--{option.replace('_', '-')}", **{field: value})
    return obj


def tuning_from_args(profile: Profile, args: argparse.Namespace) -> Tuning:
    """The profile's tuning with the tuning and gating options applied."""
    tuning = _override(profile.tuning, args, TUNING_OPTIONS)
    gating = _override(tuning.gating, args, GATING_OPTIONS)
    return with_changes(tuning, "--gating", gating=gating.model_dump())


def setup_from_args(profile: Profile, args: argparse.Namespace) -> Simulation:
    """The profile's simulation set-up with --plant and the delay options applied."""
    return _override(profile.simulation, args, SETUP_OPTIONS)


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
