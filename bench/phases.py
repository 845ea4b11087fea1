"""What the loop benchmarks share: a simulated-drive server driven like ``tests.rig.Rig``, one
measured phase of compensation (with the machine's own floor measured alongside), and the
median formatting of their tables. Import after putting the repository on ``sys.path``."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from tests.serve_process import ServeProcess

WAKEUP_PROBE = Path(__file__).with_name("wakeup_probe.py")


class SimRig:
    """``couchtrack serve`` with the simulated drive, logged in as the first-start admin."""

    def __init__(self, data_dir: Path) -> None:
        self.serve = ServeProcess(data_dir)
        self.serve.wait_healthy()
        self.password = self.serve.admin_password()
        self.token = self.serve.login("admin", self.password)

    def request(self, method: str, path: str, body=None) -> dict:
        return self.serve.request(method, path, self.token, body)

    def close(self) -> None:
        self.serve.close()


def run_phase(rig, warmup_s: float, duration_s: float, with_floor: bool = False) -> dict:
    """Compensate for ``warmup_s``, then measure for ``duration_s`` (re-arming any latched
    fault once a second, counted); returns the loop and drive figures. ``with_floor`` runs
    ``bench/wakeup_probe.py`` over the measured time: the machine's own misses and jitter."""
    rig.request("POST", "/api/compensation", {"enabled": True, "rearm": True})
    time.sleep(warmup_s)
    probe = None
    if with_floor:
        argv = [sys.executable, str(WAKEUP_PROBE), "--duration", str(duration_s)]
        probe = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
    start = rig.request("GET", "/api/status")
    rearms, end_at = 0, time.monotonic() + duration_s
    while time.monotonic() < end_at:
        time.sleep(1.0)
        status = rig.request("GET", "/api/status")
        if status["faults"]:
            rearms += 1
            rig.request("POST", "/api/compensation", {"enabled": True, "rearm": True})
    end = rig.request("GET", "/api/status")
    loop0, loop1 = start["loop"], end["loop"]
    result = {
        "jitter_p99_ms": loop1["jitter_p99_ms"],
        "step_p99_ms": loop1["step_p99_ms"],
        "misses": loop1["deadline_misses"] - loop0["deadline_misses"],
        "ticks": loop1["ticks"] - loop0["ticks"],
        "rearms": rearms,
        "exchange_p50_ms": end["drive"].get("exchange_p50_ms"),
        "exchange_p99_ms": end["drive"].get("exchange_p99_ms"),
        "failed_exchanges": end["drive"].get("failures", 0) - start["drive"].get("failures", 0),
    }
    if probe is not None:
        floor = json.loads(probe.communicate(timeout=duration_s + 30)[0])
        result["floor_jitter_p99_ms"] = floor["jitter_p99_ms"]
        result["floor_misses"] = floor["deadline_misses"]
    return result


def median_text(values: list, unit: str = "") -> str:
    """The median of the values that are not None, 3 decimals; "—" when there are none."""
    values = [v for v in values if v is not None]
    return f"{statistics.median(values):.3f}{unit}" if values else "—"
