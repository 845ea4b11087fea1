"""Benchmark: predictor cost of this checkout against another one, side by side.

The machines here are shared and their speed drifts by a factor of two within minutes, so
two runs of bench/predictors.py one after the other do not compare code. This script
keeps one worker process per checkout and asks them in turn (the order alternating by
round) for the same predictor on the same trace; each answer is the median µs per sample
per axis over that trace, timed as bench/predictors.py does. It prints the medians and the
median of the paired ratios (this checkout / base).

Make a base checkout first, e.g. ``git worktree add /tmp/base HEAD~1``.
Run: .venv/bin/python bench/predictor_ab.py --base /tmp/base [--predictors NAME ...]
     [--rounds N] [--candidates NAME ...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

TRACES = ("breath-irregular", "breath-marker-loss", "breath-mixed")
HERE = Path(__file__).resolve().parents[1]


def serve() -> None:
    """Worker: answer ``<predictor> <trace> [<candidate>,...]`` lines with the cost (µs) in
    this checkout; the candidates, if given, are auto's."""
    import time

    from control_core.prediction_eval import evaluate
    from control_core.predictors.auto import with_auto_params
    from control_core.signals.scenarios import builtin_scenario
    from server.profiles import load_profile

    for line in sys.stdin:
        name, trace, *candidates = line.split()
        profile = load_profile()
        if candidates:
            profile = with_auto_params(profile, candidates=candidates[0].split(","))
        trajectory = builtin_scenario(trace, profile.ts_s, seed=0)
        noise = profile.simulation.tracker_noise_mm
        result = evaluate(
            name, profile, trajectory, 0.44, 20.0, noise_mm=noise, seed=0, clock=time.perf_counter
        )
        print(result.us_per_sample, flush=True)


class Worker:
    """A worker process running this script's :func:`serve` on the code of ``checkout``."""

    def __init__(self, checkout: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(checkout))
        self._process = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--serve"],
            cwd=checkout,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def cost(self, name: str, trace: str, candidates: list[str] | None) -> float:
        assert self._process.stdin and self._process.stdout
        request = f"{name} {trace} {','.join(candidates)}" if candidates else f"{name} {trace}"
        self._process.stdin.write(request + "\n")
        self._process.stdin.flush()
        answer = self._process.stdout.readline()
        if not answer:
            raise SystemExit(f"worker failed on {name} {trace} (see its error above)")
        return float(answer)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, help="checkout of the code to compare against")
    parser.add_argument(
        "--predictors", nargs="+", default=["cv-kalman", "ridge", "harmonic", "auto"]
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--candidates", nargs="+", help="auto's candidates in both checkouts")
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve()
        return
    if args.base is None or not (args.base / "control_core").is_dir():
        parser.error("--base must be a checkout of couchtrack (it has no control_core/)")
    base, this = Worker(args.base.resolve()), Worker(HERE)
    costs = {name: {"base": [], "this": [], "ratio": []} for name in args.predictors}
    for round_ in range(args.rounds):
        print(f"round {round_ + 1} of {args.rounds} ...", file=sys.stderr)
        for name in args.predictors:
            for trace in TRACES:
                ask = (name, trace, args.candidates)
                if round_ % 2 == 0:
                    b, t = base.cost(*ask), this.cost(*ask)
                else:
                    t, b = this.cost(*ask), base.cost(*ask)
                entry = costs[name]
                entry["base"].append(b)
                entry["this"].append(t)
                entry["ratio"].append(t / b)
    print(f"µs per sample per axis, {args.rounds} rounds x {len(TRACES)} traces, base {args.base}")
    if args.candidates:
        print(f"auto's candidates: {', '.join(args.candidates)}")
    print("| predictor | base (median) | this checkout (median) | this / base (median ratio) |")
    print("| --- | --- | --- | --- |")
    for name, entry in costs.items():
        medians = [statistics.median(entry[key]) for key in ("base", "this", "ratio")]
        print(f"| {name} | {medians[0]:.1f} | {medians[1]:.1f} | {medians[2]:.2f} |")


if __name__ == "__main__":
    main()
