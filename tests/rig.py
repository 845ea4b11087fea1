"""The hardware-in-the-loop rig: ``couchtrack serve`` driving ``couchtrack emulate-drive``
over Modbus TCP (two subprocesses) and reading a breathing trace from an OpenIGTLink tracker
in the test process, all on loopback.

Clocks: the tracker streams on the emulator's clock (it prints its origin on the system-wide
monotonic clock), so the emulator's record of the couch and the streamed target line up
without any guessing.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pyigtl

from control_core.profile import AXES, Profile
from control_core.signals.scenarios import builtin_scenario
from server.drive_emulator import HISTORY_COLUMNS
from server.session_report import read_log
from tests.serve_process import REPO, ServeProcess, free_port

STREAM_HZ = 30.0
MODES = ("breathing", "silent", "nan", "jump")


def igtl_server(port: int) -> pyigtl.OpenIGTLinkServer:
    """A pyigtl server on loopback, with the SIGINT/SIGTERM handlers it installs put back."""
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    server = pyigtl.OpenIGTLinkServer(port, local_server=True)
    for sig, handler in previous.items():
        signal.signal(sig, handler)
    return server


class Tracker:
    """A pyigtl server streaming ``TargetToCouch`` at 30 Hz: the breathing target as a video
    tracker reports it, ``simulation.tracker_delay_s`` late.

    ``mode``: ``breathing`` (the trace), ``silent`` (nothing), ``nan`` (NaN translations),
    ``jump`` (the trace plus 10 m); ``offset_mm`` is added to every sample.
    """

    def __init__(self, profile: Profile, clock, scenario: str = "paper-sinusoid") -> None:
        trajectory = builtin_scenario(scenario, profile.ts_s)
        self._t = trajectory.t_s
        self._target = trajectory.target_mm
        self._delay = profile.simulation.tracker_delay_s
        self._device = profile.tracker.device_name
        self._clock = clock
        self.mode = "breathing"
        self.offset_mm = np.zeros(3)
        self.port = free_port()
        self._server = igtl_server(self.port)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tracker", daemon=True)
        self._thread.start()

    def target_mm(self, t_s: np.ndarray) -> np.ndarray:
        """The true target at emulator times ``t_s`` (s), shape (n, 3), mm."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self._t[-1])
        return np.column_stack([np.interp(t, self._t, self._target[:, i]) for i in range(3)])

    def _sample(self) -> np.ndarray | None:
        if self.mode == "silent":
            return None
        if self.mode == "nan":
            return np.full(3, np.nan)
        position = self.target_mm(np.array([self._clock() - self._delay]))[0] + self.offset_mm
        return position + 10_000.0 if self.mode == "jump" else position

    def _run(self) -> None:
        while not self._stopping.wait(1.0 / STREAM_HZ):
            position = self._sample()
            if position is None or not self._server.is_connected():
                continue
            matrix = np.eye(4)
            matrix[:3, 3] = position
            message = pyigtl.TransformMessage(matrix, device_name=self._device)
            self._server.send_message(message, wait=False)

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join()
        self._server.stop()


class EmulatorProcess:
    """``couchtrack emulate-drive`` in a subprocess, recording to a CSV file."""

    def __init__(self, work_dir: Path, port: int | None = None) -> None:
        self.port = port or free_port()
        work_dir.mkdir(parents=True, exist_ok=True)
        self.record_path = work_dir / f"emulator-{time.monotonic_ns()}.csv"
        self.proc = subprocess.Popen(
            [
                sys.executable, "-m", "server.cli", "emulate-drive",
                "--port", str(self.port), "--record", str(self.record_path),
            ],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        line = self.proc.stdout.readline()
        match = re.search(r"perf_counter - ([0-9.]+)", line)
        if match is None:
            self.proc.kill()
            raise RuntimeError(f"emulate-drive did not start: {line!r}")
        self.clock_origin = float(match.group(1))

    def time_s(self) -> float:
        """The emulator's clock (s), the time base of its record."""
        return time.perf_counter() - self.clock_origin

    def history(self) -> np.ndarray:
        """The record so far, one row per physics step (``HISTORY_COLUMNS``)."""
        return np.loadtxt(self.record_path, delimiter=",", skiprows=1, ndmin=2)

    def press_estop(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def release_estop(self) -> None:
        self.proc.send_signal(signal.SIGUSR2)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.proc.stdout.close()


class Rig:
    """Emulator, tracker and server, started together; ``close()`` ends all three."""

    def __init__(self, data_dir: Path, profile: Profile, profile_arg: str | None = None) -> None:
        self.profile = profile
        self.work_dir = data_dir
        self.emulator = EmulatorProcess(data_dir)
        self.tracker: Tracker | None = None
        self.serve: ServeProcess | None = None
        try:
            self.tracker = Tracker(profile, lambda: self.emulator.time_s())
            args = ["--profile", profile_arg] if profile_arg else []
            self.serve = ServeProcess(
                data_dir,
                extra_args=[
                    "--drive", f"modbus://127.0.0.1:{self.emulator.port}",
                    "--source", f"igtl://127.0.0.1:{self.tracker.port}",
                    *args,
                ],
            )  # fmt: skip
            self.serve.wait_healthy()
            self.token = self.serve.login("admin", self.serve.admin_password())
        except BaseException:  # what started must not run on, loading the rest of the suite
            self.close()
            raise

    def request(self, method: str, path: str, body=None) -> dict:
        return self.serve.request(method, path, self.token, body)

    def status(self) -> dict:
        return self.request("GET", "/api/status")

    def fault_codes(self) -> list[str]:
        return [f["code"] for f in self.status()["faults"]]

    def compensate(self, timeout_s: float = 30.0) -> None:
        """Enable (re-arming whatever is latched) until the server compensates."""
        self.serve.compensate(self.token, timeout_s)

    def clear_faults(self, timeout_s: float = 10.0) -> None:
        """Re-arm, compensation off, until nothing is latched: a stall of this machine while
        the rig started may latch ``drive_comm_lost`` or ``deadline_miss``, and the tests
        that call this are about other faults."""
        start = time.monotonic()
        while codes := self.fault_codes():
            if time.monotonic() - start > timeout_s:
                raise AssertionError(f"still latched after {timeout_s} s of re-arms: {codes}")
            self.request("POST", "/api/compensation", {"enabled": False, "rearm": True})
            time.sleep(0.1)

    def poll_fault(self, code: str, timeout_s: float = 10.0) -> dict | None:
        """The status once ``code`` is latched, or None if it did not latch in ``timeout_s``."""
        start = time.monotonic()
        while time.monotonic() - start < timeout_s:
            status = self.status()
            if code in [f["code"] for f in status["faults"]]:
                return status
            time.sleep(0.05)
        return None

    def wait_fault(self, code: str, timeout_s: float = 10.0) -> dict:
        """Wait until ``code`` is latched; returns the status then."""
        status = self.poll_fault(code, timeout_s)
        if status is None:
            raise AssertionError(f"{code} never latched: {self.status()}")
        return status

    def session_status(self, session_id: int) -> str:
        """``recording``, ``clean`` or ``interrupted``."""
        return self.request("GET", f"/api/sessions/{session_id}")["status"]

    def start_session(self, label: str) -> int:
        return self.request("POST", "/api/sessions", {"label": label})["id"]

    def stop_session(self, session_id: int) -> dict:
        return self.request("POST", f"/api/sessions/{session_id}/stop")

    def session_log(self, session_id: int) -> dict[str, np.ndarray]:
        """The session's log.csv: column name → values (empty fields NaN)."""
        request = urllib.request.Request(
            self.serve.url(f"/api/sessions/{session_id}/log.csv"),
            headers={"Authorization": f"Bearer {self.token}"},
        )
        with urllib.request.urlopen(request, timeout=30) as response:
            header, values = read_log(response.read().decode())
        return {name: values[:, i] for i, name in enumerate(header)}

    def restart_emulator(self) -> None:
        """A new emulator (couch at its start position) on the same port."""
        port = self.emulator.port
        self.emulator.stop()
        self.emulator = EmulatorProcess(self.work_dir, port)

    def couch_record(self) -> dict[str, np.ndarray]:
        """The emulator's own record: column name → values."""
        history = self.emulator.history()
        return {name: history[:, i] for i, name in enumerate(HISTORY_COLUMNS)}

    def residual_mm(self, t0_s: float, t1_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(residual target motion in the room, target motion) over emulator times
        [t0, t1], shape (n, 3) each: target + couch, and the target alone."""
        record = self.couch_record()
        keep = (record["t"] >= t0_s) & (record["t"] <= t1_s)
        couch = np.column_stack([record[f"{a}_mm"][keep] for a in AXES])
        target = self.tracker.target_mm(record["t"][keep])
        return target + couch, target

    def close(self) -> None:
        if self.serve is not None:
            self.serve.close()
        if self.tracker is not None:
            self.tracker.stop()
        self.emulator.stop()
