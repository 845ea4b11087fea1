"""The ``couchtrack`` command line.

Exit status: 0 success, 2 bad input (the message names the file, line or option and field),
1 anything else.
"""

from __future__ import annotations

import argparse
import sys

from control_core.chain import ChainConfigError
from control_core.profile import ProfileError
from control_core.signals.csv_trajectory import TrajectoryError
from server.auth import UserError
from server.emulate_drive_command import add_emulate_drive_parser, run_emulate_drive_command
from server.hardware.base import HardwareError
from server.make_trace_command import add_make_trace_parser, run_make_trace_command
from server.options import BadOption
from server.predict_command import add_predict_parser, run_predict_command
from server.serve_command import add_serve_parser, run_serve_command
from server.simulate_command import add_simulate_parser, run_simulate_command
from server.users_command import add_users_parser, run_users_command

BAD_INPUT = (ProfileError, TrajectoryError, ChainConfigError, BadOption, UserError, HardwareError)


COMMANDS = {
    "serve": (add_serve_parser, run_serve_command),
    "simulate": (add_simulate_parser, run_simulate_command),
    "predict": (add_predict_parser, run_predict_command),
    "make-trace": (add_make_trace_parser, run_make_trace_command),
    "users": (add_users_parser, run_users_command),
    "emulate-drive": (add_emulate_drive_parser, run_emulate_drive_command),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="couchtrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add_parser, _ in COMMANDS.values():
        add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    _, run = COMMANDS[args.command]
    try:
        return run(args)
    except BAD_INPUT as exc:
        print(f"couchtrack {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"couchtrack {args.command}: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
