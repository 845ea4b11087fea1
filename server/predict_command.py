"""``couchtrack predict``: how well each predictor forecasts a trajectory (no couch)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict

from control_core.prediction_eval import PredictionResult, evaluate
from control_core.predictors import PREDICTORS
from server.options import BadOption, trajectory_from_args
from server.profiles import DEFAULT_PROFILE, load_profile


def add_predict_parser(sub: argparse._SubParsersAction) -> None:
    """The ``predict`` sub-command's options."""
    p = sub.add_parser(
        "predict",
        help="score motion predictors on a trajectory, no couch",
        description="Prediction-only scores: RMSE, relative RMSE (Ernst 2013: "
        "prediction error / error of the signal delayed by the latency), p95, "
        "and computing cost.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--trajectory", metavar="CSV", help="a trajectory CSV")
    src.add_argument("--scenario", help="a built-in scenario (tracker noise from the profile)")
    p.add_argument(
        "--latency", type=float, required=True, metavar="S", help="how far ahead to predict, s"
    )
    p.add_argument("--predictor", default="all", help=f"one of {', '.join(PREDICTORS)}, or all")
    p.add_argument("--profile", default=DEFAULT_PROFILE, help="profile name or TOML path")
    p.add_argument(
        "--warmup",
        type=float,
        default=20.0,
        metavar="S",
        help="forecasts made before this time are not scored (default 20 s)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="use only the first S seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario and noise")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _names(choice: str) -> list[str]:
    if choice == "all":
        return list(PREDICTORS)
    if choice not in PREDICTORS:
        raise BadOption(
            f"--predictor: unknown predictor {choice!r} (known: {', '.join(PREDICTORS)}, all)"
        )
    return [choice]


def format_table(latency_s: float, results: dict[str, PredictionResult]) -> str:
    """Predictor x axis table of the scores."""
    lines = [
        f"Prediction {latency_s:.2f} s ahead (relative RMSE < 1: better than no prediction)",
        f"{'predictor':<11}{'axis':<6}{'RMSE mm':>9}{'rel. RMSE':>11}{'p95 mm':>9}"
        f"{'us/sample':>11}",
    ]
    for name, result in results.items():
        for axis, s in result.axes.items():
            lines.append(
                f"{name:<11}{axis:<6}{s.rmse_mm:9.3f}{s.relative_rmse:11.3f}"
                f"{s.p95_mm:9.3f}{result.us_per_sample:11.1f}"
            )
    return "\n".join(lines)


def run_predict_command(args: argparse.Namespace) -> int:
    """Score the chosen predictors; returns the exit status."""
    if not args.latency > 0:
        raise BadOption(f"--latency: must be > 0 s, not {args.latency}")
    if args.warmup < 0:
        raise BadOption(f"--warmup: must be >= 0 s, not {args.warmup}")
    profile = load_profile(args.profile)
    trajectory = trajectory_from_args(profile, args)
    noise = profile.simulation.tracker_noise_mm if args.scenario else 0.0
    results = {}
    for name in _names(args.predictor):
        print(f"predict: {name} ...", file=sys.stderr)
        try:
            results[name] = evaluate(
                name,
                profile,
                trajectory,
                args.latency,
                args.warmup,
                noise_mm=noise,
                seed=args.seed,
                clock=time.perf_counter,
            )
        except ValueError as exc:
            raise BadOption(f"{trajectory.name}: {exc}") from None
    if args.json:
        print(
            json.dumps(
                {
                    "latency_s": args.latency,
                    "warmup_s": args.warmup,
                    "source": trajectory.name,
                    "predictors": {
                        name: {
                            "axes": {a: asdict(s) for a, s in r.axes.items()},
                            "us_per_sample": r.us_per_sample,
                        }
                        for name, r in results.items()
                    },
                }
            )
        )
    else:
        print(format_table(args.latency, results))
    return 0
