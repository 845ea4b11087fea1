"""The process settings of a deadline thread (server.realtime), in a fresh interpreter each:
they are process-wide, and the test process must stay as it was."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.serve_process import REPO, ServeProcess

PROBE = """
import json, sys
import numpy, scipy.linalg  # the BLAS libraries the chain loads
from server.realtime import blas_threads, prepare_process_for_deadlines
before = blas_threads()
prepare_process_for_deadlines()
print(json.dumps({"before": before, "after": blas_threads(), "switch": sys.getswitchinterval()}))
"""


def run_probe() -> dict:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=REPO, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_blas_is_limited_to_one_thread_and_the_switch_interval_shortened():
    from server.realtime import SWITCH_INTERVAL_S

    result = run_probe()
    assert result["before"] >= 1  # OpenBLAS takes one thread per CPU by default
    assert result["after"] == 1
    assert result["switch"] == SWITCH_INTERVAL_S


def test_serve_freezes_its_startup_heap(tmp_path):
    """Once the server is up, its start-up objects are out of the collector's reach (a full
    collection of them stalled the loop for 178-233 ms)."""
    serve = ServeProcess(tmp_path)
    try:
        serve.wait_healthy()
        token = serve.login("admin", serve.admin_password())
        loop = serve.request("GET", "/api/status", token)["loop"]
    finally:
        serve.close()
    assert loop["gc_frozen_objects"] > 100_000  # measured: the web stack, viser, the chain
    assert loop["blas_threads"] == 1
