"""The telemetry websocket over a real socket: uvicorn on a loopback port, in a thread.

Unlike the in-process ``TestClient`` (tests/test_api.py), frames here go through the kernel's
TCP buffers, so a client that stops reading really exerts backpressure on the server: its
own bounded queue must overflow (frames counted as dropped) while every other client keeps
getting every tick and the control loop keeps its deadlines.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import uvicorn
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from server.api.app import create_app
from server.runtime import Runtime
from server.settings import ServeSettings
from tests.conftest import PASSWORD, ROLES

REPO = Path(__file__).resolve().parents[1]
AXES = ("lat", "long", "vert")
CONTRACT_KEYS = {"t", "beam_on", "compensating"} | {
    f"{axis}_{field}"
    for axis in AXES
    for field in ("target_mm", "couch_mm", "predicted_mm", "error_mm", "u_v", "drive_v")
}
MIN_RATE_HZ = 45.0
"""Frames a second a reader gets, not counting the ticks the loop itself skipped (no client
can get those; how many the loop skips is the loop's and the machine's affair, bounded by
the stuck-client test against the machine's own misses)."""
RECV_TIMEOUT_S = 2.0
DROP_WAIT_S = 15.0
"""Longest wait for the stuck client's queue (100 frames, 2 s at 50 Hz) to overflow, once
the TCP and websocket buffers between it and the server have filled."""


WAKEUP_PROBE = """
import os, sys, threading, time
from server.control_loop import ControlLoop, new_event_loop
from server.realtime import request_realtime_priority

ts_s, cpu = float(sys.argv[1]), int(sys.argv[2])
os.sched_setaffinity(0, {cpu})
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()

async def probe():
    t0 = time.perf_counter()
    print("started", flush=True)
    misses, k = 0, 1
    while not stop.is_set():
        wake = await ControlLoop._sleep_until(t0 + k * ts_s)
        skipped = int((wake - t0) / ts_s) - k
        if skipped > 0:
            misses, k = misses + skipped, k + skipped
        k += 1
    return misses

request_realtime_priority()
loop = new_event_loop()
print(loop.run_until_complete(probe()), flush=True)
"""
"""An empty loop pinned to one CPU that waits for its 50 Hz deadlines exactly as the server's
loop does (same wait, same real-time priority) in a process of its own, with no work and
no GIL to share: the deadlines it misses are that CPU's own stalls (on this VM they reach
tens of ms, a few a second at times), not the server's. It runs until its stdin closes,
then prints its misses."""

MAX_PROBED_CPUS = 8
MAX_SHARED_PROCESS_MISS_FRACTION = 0.02
"""Ticks the server's loop may miss beyond the probes' misses (see the stuck-client test)."""


class MachineFloor:
    """Deadline misses the machine causes by itself while the ``with`` block runs: one
    WAKEUP_PROBE per CPU this process may run on (the loop thread migrates between them, so
    a stall of any of them can make it miss), summed."""

    def __init__(self, ts_s: float) -> None:
        self.ts_s = ts_s
        self.cpus = sorted(os.sched_getaffinity(0))[:MAX_PROBED_CPUS]
        self.procs: list[subprocess.Popen] = []
        self.started = 0.0  # perf_counter s, once every probe runs

    def __enter__(self) -> MachineFloor:
        for cpu in self.cpus:
            self.procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", WAKEUP_PROBE, str(self.ts_s), str(cpu)],
                    cwd=REPO,
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                )
            )
        for proc in self.procs:
            line = proc.stdout.readline()
            assert line.strip() == "started", f"wake-up probe did not start: {line!r}"
        self.started = time.perf_counter()
        return self

    def stop(self) -> list[int]:
        """End the probes; the deadline misses of each since they all started."""
        for proc in self.procs:
            proc.stdin.close()
        misses = [int(proc.stdout.readline()) for proc in self.procs]
        for proc in self.procs:
            proc.wait(5.0)
        return misses

    def __exit__(self, *exc) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()


@dataclass
class RealServer:
    runtime: Runtime
    port: int
    tokens: dict[str, str]

    def ws_url(self, token: str | None = None, decimate: int | None = None) -> str:
        query = []
        if token is not None:
            query.append(f"token={token}")
        if decimate is not None:
            query.append(f"decimate={decimate}")
        return f"ws://127.0.0.1:{self.port}/ws/telemetry" + ("?" + "&".join(query) if query else "")

    @property
    def deadline_misses(self) -> int:
        return self.runtime.loop.stats.deadline_misses


@pytest.fixture(scope="module")
def real_server(tmp_path_factory) -> Iterator[RealServer]:
    """The app (own runtime, a user per role) served by uvicorn on a free loopback port."""
    settings = ServeSettings(data_dir=tmp_path_factory.mktemp("data"), viser_port=0)
    runtime = Runtime(settings)
    for name, role in ROLES.items():
        runtime.users.add(name, role, PASSWORD)
    # Bound here and handed to uvicorn: no window in which another process takes the port.
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # Accepted sockets inherit a fixed send buffer. Left to autotuning (up to tcp_wmem's
    # 4 MiB), the kernel would absorb a stuck client's frames for over a minute before the
    # server saw any backpressure; with it, the stuck client's queue overflows in ~3 s.
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
    listener.bind(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    config = uvicorn.Config(
        create_app(runtime),
        host="127.0.0.1",
        port=port,
        log_level="warning",
        timeout_graceful_shutdown=5,
    )
    server = uvicorn.Server(config)
    # Off the main thread uvicorn installs no signal handlers (they need the main thread).
    thread = threading.Thread(
        target=server.run, kwargs={"sockets": [listener]}, name="uvicorn", daemon=True
    )
    thread.start()
    deadline = time.monotonic() + 30.0
    while not server.started:
        assert thread.is_alive(), "uvicorn exited during startup"
        assert time.monotonic() < deadline, "uvicorn did not start within 30 s"
        time.sleep(0.05)
    try:
        tokens = {}
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
            for name in ROLES:
                response = http.post("/api/token", data={"username": name, "password": PASSWORD})
                assert response.status_code == 200, response.text
                tokens[name] = response.json()["access_token"]
        yield RealServer(runtime, port, tokens)
    finally:
        server.should_exit = True
        thread.join(30.0)
        listener.close()
        assert not thread.is_alive(), "uvicorn did not shut down within 30 s"
    assert not runtime.loop.running


def settle(real_server: RealServer, ticks: int = 50) -> None:
    """Let the loop run ``ticks`` more ticks (its start-up ticks are the slow ones)."""
    target = real_server.runtime.loop.stats.ticks + ticks
    deadline = time.monotonic() + 10.0
    while real_server.runtime.loop.stats.ticks < target:
        assert time.monotonic() < deadline, "the control loop does not tick"
        time.sleep(0.02)


def recv_frame(ws: ClientConnection) -> dict:
    return json.loads(ws.recv(timeout=RECV_TIMEOUT_S))


def wait_for_no_subscriber(real_server: RealServer, timeout_s: float = 5.0) -> None:
    """Until every websocket handler has unsubscribed (each notices its client is gone at
    its next write, within a tick or so)."""
    deadline = time.monotonic() + timeout_s
    while real_server.runtime.telemetry.clients:
        assert time.monotonic() < deadline, f"{real_server.runtime.telemetry.clients} left"
        time.sleep(0.02)


def assert_rate(frames: int, elapsed_s: float, loop_misses: int) -> None:
    rate = (frames + loop_misses) / elapsed_s
    assert rate >= MIN_RATE_HZ, (
        f"{frames} frames in {elapsed_s:.2f} s ({frames / elapsed_s:.1f}/s), "
        f"the loop skipped {loop_misses} ticks"
    )


def unexplained_gaps(ticks: list[int], loop_misses: int) -> int:
    """Ticks missing from a decimate=1 stream beyond those the loop itself skipped."""
    assert all(b > a for a, b in zip(ticks, ticks[1:], strict=False)), "ticks out of order"
    missing = sum(b - a - 1 for a, b in zip(ticks, ticks[1:], strict=False))
    return max(0, missing - loop_misses)


def stuck_client(url: str, port: int) -> ClientConnection:
    """A websocket client on a socket with a 4 KiB receive buffer that is never read: the
    client library stops reading once it buffers one frame (``max_queue=1``), so the TCP
    window closes and the server's writes back up. No compression (frames stay full size,
    the buffers fill sooner), no client pings (their pongs could not be read)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    return connect(
        url,
        sock=sock,
        compression=None,
        max_queue=1,
        ping_interval=None,
        close_timeout=1.0,
        open_timeout=5.0,
    )


def test_stuck_client_loses_its_own_frames_only(real_server):
    """The stuck client's queue overflows (frames counted as dropped); a reader alongside gets
    every tick at the full rate, before and after the overflow; the loop keeps its deadlines:
    it keeps at least 98 % of the ticks beyond those the machine's own stalls account for,
    measured over the same time by an empty loop per CPU. A loop the stuck client blocked
    would miss every tick from the overflow on; the 2 % is for what the probes cannot see:
    the loop shares its process (and the GIL) with uvicorn and this test's reader, which on
    this VM costs a tick now and then (CI measured 2 misses in ~4 s with the probes at 0)."""
    runtime = real_server.runtime
    token = real_server.tokens["viewer"]
    settle(real_server)
    dropped_at_start = runtime.telemetry.frames_dropped

    with MachineFloor(runtime.profile.ts_s) as floor:
        misses_at_start = real_server.deadline_misses
        with (
            stuck_client(real_server.ws_url(token), real_server.port),
            connect(real_server.ws_url(token, decimate=1), open_timeout=5.0) as reader,
        ):
            recv_frame(reader)  # the subscription is live
            misses_before = real_server.deadline_misses
            start = time.perf_counter()
            ticks: list[int] = []
            frames_after_drop = 0
            # Read continuously (a reader that paused would become a slow client itself)
            # until 150 frames are in and the stuck client has overflowed for 50 more.
            while len(ticks) < 150 or frames_after_drop < 50:
                ticks.append(recv_frame(reader)["tick"])
                if runtime.telemetry.frames_dropped > dropped_at_start:
                    frames_after_drop += 1
                elif time.perf_counter() - start > DROP_WAIT_S:
                    pytest.fail(
                        f"no frame dropped for the stuck client within {DROP_WAIT_S} s "
                        f"({len(ticks)} frames read by the other client)"
                    )
            elapsed = time.perf_counter() - start
            loop_misses = real_server.deadline_misses - misses_before
            dropped = runtime.telemetry.frames_dropped - dropped_at_start
            clients_while_open = runtime.telemetry.clients
        test_misses = real_server.deadline_misses - misses_at_start
        test_ticks = (time.perf_counter() - floor.started) / runtime.profile.ts_s
        machine_misses = floor.stop()

    assert_rate(len(ticks) - 1, elapsed, loop_misses)
    assert unexplained_gaps(ticks, loop_misses) == 0, (ticks, loop_misses)
    assert dropped > 0
    assert clients_while_open == 2
    allowed = sum(machine_misses) + max(1, round(MAX_SHARED_PROCESS_MISS_FRACTION * test_ticks))
    assert test_misses <= allowed, (
        f"the loop missed {test_misses} of {test_ticks:.0f} deadlines during the test; empty "
        f"loops pinned to CPUs {floor.cpus} missed {machine_misses}"
    )
    # Both handlers end once their clients are gone (the stuck one was blocked in a write).
    wait_for_no_subscriber(real_server)


def test_telemetry_rate_and_contract_over_a_real_socket(real_server):
    settle(real_server)
    with connect(real_server.ws_url(real_server.tokens["viewer"]), open_timeout=5.0) as ws:
        recv_frame(ws)  # the subscription is live
        misses_before = real_server.deadline_misses
        frames = []
        start = time.perf_counter()
        while (elapsed := time.perf_counter() - start) < 3.0:
            frames.append(recv_frame(ws))
        loop_misses = real_server.deadline_misses - misses_before
    assert_rate(len(frames), elapsed, loop_misses)
    for frame in frames:
        assert frame.keys() >= CONTRACT_KEYS, sorted(CONTRACT_KEYS - frame.keys())
        assert isinstance(frame["t"], float)
        assert isinstance(frame["beam_on"], bool) and isinstance(frame["compensating"], bool)
    assert unexplained_gaps([f["tick"] for f in frames], loop_misses) == 0
    wait_for_no_subscriber(real_server)


@pytest.mark.parametrize(
    "query",
    [
        pytest.param({}, id="no-token"),
        pytest.param({"token": ""}, id="empty-token"),
        pytest.param({"token": "bogus"}, id="bad-token"),
        pytest.param({"token": "viewer", "decimate": 0}, id="decimate-0"),
        pytest.param({"token": "viewer", "decimate": 51}, id="decimate-51"),
    ],
)
def test_websocket_refused(real_server, query):
    """The app closes before accepting (1008 in-process); over HTTP uvicorn turns that into
    a 403 answer to the upgrade request, so the handshake itself fails."""
    token = query.get("token")
    url = real_server.ws_url(real_server.tokens.get(token, token), query.get("decimate"))
    with pytest.raises(InvalidStatus) as excinfo, connect(url, open_timeout=5.0):
        pass
    assert excinfo.value.response.status_code == 403
