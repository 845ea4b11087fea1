"""A ``couchtrack serve`` subprocess for tests: start, wait for health, log in, stop."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServeProcess:
    """``couchtrack serve`` (or any command line) in a subprocess, its output collected.

    Parameters
    ----------
    data_dir : Path
    command : list of str or None
        Default: ``python -m server.cli serve`` with the port options.
    env : dict
        Extra environment variables.
    port : int or None
        The API port the command listens on (default: a free one, passed to the default
        command).
    extra_args : list of str
        More options for the default command.
    """

    def __init__(
        self,
        data_dir: Path,
        command: list[str] | None = None,
        env: dict | None = None,
        port: int | None = None,
        extra_args: list[str] | None = None,
    ) -> None:
        self.port = port or free_port()
        self.data_dir = data_dir
        argv = command or [
            sys.executable, "-m", "server.cli", "serve",
            "--port", str(self.port), "--viser-port", "0", "--data-dir", str(data_dir),
            *(extra_args or []),
        ]  # fmt: skip
        self.proc = subprocess.Popen(
            argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, **(env or {})},
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def wait_healthy(self, timeout_s: float = 60.0) -> float:
        """Seconds until ``/api/health`` answered ok; raises with the output on timeout."""
        start = time.monotonic()
        while time.monotonic() - start < timeout_s:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited {self.proc.returncode}:\n{self.output}")
            try:
                with urllib.request.urlopen(self.url("/api/health"), timeout=1) as r:
                    if json.load(r) == {"status": "ok"}:
                        return time.monotonic() - start
            except (OSError, urllib.error.URLError):
                time.sleep(0.2)
        raise TimeoutError(f"no health within {timeout_s} s:\n{self.output}")

    def admin_password(self) -> str:
        """The first-start password from the banner (the line after 'with the password')."""
        for _ in range(50):
            text = self.output
            match = re.search(r"with the password\n\s+(\S+)", text)
            if match:
                return match.group(1)
            time.sleep(0.1)
        raise AssertionError(f"no admin password in the output:\n{self.output}")

    def request(self, method: str, path: str, token: str | None = None, body=None) -> dict:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url(path), data=data, method=method)
        req.add_header("Content-Type", "application/json")
        if token:
            req.add_header("Authorization", f"Bearer {token}")
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.load(r)

    def login(self, name: str, password: str) -> str:
        form = urllib.parse.urlencode({"username": name, "password": password}).encode()
        with urllib.request.urlopen(self.url("/api/token"), data=form, timeout=10) as r:
            return json.load(r)["access_token"]

    def compensate(self, token: str, timeout_s: float = 30.0) -> None:
        """Enable compensation until the server compensates, re-arming whatever is latched:
        this machine's own stalls may latch ``deadline_miss`` first, and the tests that call
        this are about other things."""
        start = time.monotonic()
        while time.monotonic() - start < timeout_s:
            self.request("POST", "/api/compensation", token, {"enabled": True, "rearm": True})
            if self.request("GET", "/api/status", token)["compensating"]:
                return
            time.sleep(0.5)
        raise AssertionError(f"never compensated: {self.request('GET', '/api/status', token)}")

    def signal(self, sig: int) -> None:
        os.killpg(self.proc.pid, sig)

    def wait(self, timeout_s: float = 30.0) -> int:
        return self.proc.wait(timeout_s)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.signal(signal.SIGKILL)
            self.proc.wait(10)
