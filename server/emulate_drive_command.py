"""``couchtrack emulate-drive``: serve a simulated couch over the drive's Modbus TCP map
(``server.drive_emulator``), until SIGTERM or Ctrl-C.

SIGUSR1 presses the e-stop, SIGUSR2 releases it.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
from pathlib import Path

from control_core.profile import PLANT_MODELS
from server.drive_emulator import DriveEmulator
from server.profiles import DEFAULT_PROFILE, load_profile


def add_emulate_drive_parser(sub: argparse._SubParsersAction) -> None:
    """The ``emulate-drive`` sub-command's options."""
    p = sub.add_parser(
        "emulate-drive",
        help="serve a simulated couch drive over Modbus TCP",
        description="Serve a simulated couch over the drive's Modbus TCP map until SIGTERM or "
        "Ctrl-C. SIGUSR1 presses the e-stop, SIGUSR2 releases it.",
    )
    p.add_argument("--profile", default=DEFAULT_PROFILE, help="profile name or TOML path")
    p.add_argument("--plant", choices=PLANT_MODELS, help="simulated couch model (default: profile)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=5020, help="Modbus TCP port (0: any free port)")
    p.add_argument("--seed", type=int, default=0, help="seed of the potentiometer noise")
    p.add_argument("--record", type=Path, metavar="FILE.csv", help="append every physics step here")


def run_emulate_drive_command(args: argparse.Namespace) -> int:
    """Serve until SIGTERM or SIGINT; returns 0 after a clean stop."""
    profile = load_profile(args.profile)
    emulator = DriveEmulator(
        profile, args.plant, args.seed, record_path=args.record, host=args.host, port=args.port
    )
    stop = threading.Event()
    handlers = {
        signal.SIGTERM: lambda *_: stop.set(),
        signal.SIGINT: lambda *_: stop.set(),
        signal.SIGUSR1: lambda *_: emulator.press_estop(),
        signal.SIGUSR2: lambda *_: emulator.release_estop(),
    }
    previous = {sig: signal.signal(sig, handler) for sig, handler in handlers.items()}
    try:
        emulator.start()
        pid = os.getpid()
        print(
            f"couchtrack emulate-drive: {emulator.plant} couch of {profile.name} on "
            f"modbus://{args.host}:{emulator.port} (unit {profile.drive.unit_id}); "
            f"e-stop: kill -USR1 {pid}, release: kill -USR2 {pid}; "
            f"record clock: t = perf_counter - {emulator.clock_origin:.6f}",
            flush=True,
        )
        while not stop.wait(0.2):
            pass
    finally:
        emulator.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
