"""The ``couchtrack`` command line.

Exit status: 0 success, 2 bad input (the message names the file, line or option and field),
1 anything else.
"""

from __future__ import annotations

import argparse
import sys

from control_core.chain import ChainConfigError
from control_core.profile import PLANT_MODELS, ProfileError
from control_core.signals.csv_trajectory import TrajectoryError
from control_core.signals.scenarios import SCENARIOS
from server.options import BadOption
from server.profiles import DEFAULT_PROFILE

BAD_INPUT = (ProfileError, TrajectoryError, ChainConfigError, BadOption)


def _add_simulate(sub: argparse._SubParsersAction) -> None:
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
        type=float,
        metavar="S",
        help="total latency the controller compensates, s (default: profile)",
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="couchtrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_simulate(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        if args.command == "simulate":
            from server.simulate_command import run_simulate_command

            return run_simulate_command(args)
    except BAD_INPUT as exc:
        print(f"couchtrack {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"couchtrack {args.command}: interrupted", file=sys.stderr)
        return 1
    return 1


if __name__ == "__main__":
    sys.exit(main())
