"""``couchtrack serve`` as a process: the README's run command, SIGTERM, SIGKILL, bind checks."""

from __future__ import annotations

import csv
import io
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

from server.database import database_path
from server.log_format import log_header
from server.profiles import load_profile
from tests.serve_process import REPO, ServeProcess, free_port

PROFILE = load_profile()


@pytest.fixture
def serve(tmp_path):
    started: list[ServeProcess] = []

    def start(**kwargs) -> ServeProcess:
        process = ServeProcess(tmp_path / "data", **kwargs)
        started.append(process)
        return process

    yield start
    for process in started:
        process.close()


def session_rows(data_dir, session_id: int) -> tuple[str, list[list[str]]]:
    """Status and log rows of a session, read straight from the database file."""
    conn = sqlite3.connect(database_path(data_dir))
    try:
        (status,) = conn.execute(
            "SELECT status FROM sessions WHERE id = ?", (session_id,)
        ).fetchone()
        lines = [r[0] for r in conn.execute(
            "SELECT line FROM ticks WHERE session_id = ? ORDER BY seq", (session_id,)
        )]  # fmt: skip
    finally:
        conn.close()
    return status, list(csv.reader(io.StringIO("\n".join(lines))))


def test_readme_run_command_serves_health_within_30_s(serve, tmp_path):
    """``scripts/run`` with no arguments; only the ports and data folder are moved, through
    the environment, so that the test does not collide with a server already running."""
    port = free_port()
    process = serve(
        command=["bash", str(REPO / "scripts" / "run")],
        env={
            "COUCHTRACK_PORT": str(port),
            "COUCHTRACK_VISER_PORT": "0",
            "COUCHTRACK_DATA_DIR": str(tmp_path / "run-data"),
        },
        port=port,
    )
    assert process.wait_healthy(timeout_s=60) <= 30.0
    assert f"http://127.0.0.1:{port}/" in process.output
    assert "couchtrack users add" in process.output  # first start: how to add users


def test_sigterm_ramps_to_rest_and_closes_the_session_cleanly(serve):
    process = serve()
    process.wait_healthy()
    token = process.login("admin", process.admin_password())
    session_id = process.request("POST", "/api/sessions", token, {"label": "sigterm"})["id"]
    process.compensate(token)
    time.sleep(2.0)
    process.signal(signal.SIGTERM)
    assert process.wait(30) == 0, process.output
    state, rows = session_rows(process.data_dir, session_id)
    assert state == "clean"
    header = log_header()
    u = np.array([[float(r[header.index(f"{a}_u_v")]) for a in ("long", "vert")] for r in rows])
    drive = np.array(
        [[float(r[header.index(f"{a}_drive_v")]) for a in ("lat", "long", "vert")] for r in rows]
    )
    assert np.all(drive[-1] == PROFILE.interface.v_zero)  # the last tick recorded is at rest
    ramp_v = PROFILE.interface.max_acceleration_mm_s2 * PROFILE.ts_s / PROFILE.model.gain_mm_s_per_v
    compensating = np.array([r[header.index("compensating")] == "1" for r in rows])
    last_on = int(np.flatnonzero(compensating)[-1])
    steps = np.abs(np.diff(u[last_on:], axis=0))
    assert steps.max() <= ramp_v + 1e-3  # the ramp to rest respects the acceleration limit
    assert "couch at rest" in process.output


def test_sigkill_leaves_an_interrupted_session_with_its_rows(serve):
    first = serve()
    first.wait_healthy()
    password = first.admin_password()
    token = first.login("admin", password)
    session_id = first.request("POST", "/api/sessions", token, {"label": "killed"})["id"]
    time.sleep(3.0)
    first.signal(signal.SIGKILL)
    first.wait(10)
    _, committed = session_rows(first.data_dir, session_id)
    assert len(committed) >= (3.0 - 1.0) * 50  # every commit is at most 0.5 s old
    second = serve()
    second.wait_healthy()
    token = second.login("admin", password)
    meta = second.request("GET", f"/api/sessions/{session_id}", token)
    assert meta["status"] == "interrupted"
    assert meta["rows"] == len(committed)
    with urllib.request.urlopen(
        urllib.request.Request(
            second.url(f"/api/sessions/{session_id}/log.csv"),
            headers={"Authorization": f"Bearer {token}"},
        )
    ) as r:
        rows = list(csv.reader(io.StringIO(r.read().decode())))
    assert rows[0] == log_header() and rows[1:] == committed
    assert "interrupted" in [e["action"].split(".")[-1] for e in meta["audit"]]


def test_non_loopback_bind_without_tls_is_refused(tmp_path):
    argv = [sys.executable, "-m", "server.cli", "serve", "--host", "0.0.0.0"]
    result = subprocess.run(
        [*argv, "--data-dir", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "--insecure-http" in result.stderr and "0.0.0.0" in result.stderr
