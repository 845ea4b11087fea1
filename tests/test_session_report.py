"""The session latency check, on closed loops whose un-modelled lag is known."""

from __future__ import annotations

import numpy as np
import pytest

from control_core.latency import estimate_lag_s
from control_core.profile import with_changes
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_simulation
from server.log_format import log_header
from server.profiles import load_profile
from server.session_report import read_log, session_latency
from server.sim_outputs import log_table

PROFILE = load_profile()
HEADER = log_header()


def closed_loop(extra_lag_s: float):
    setup = with_changes(PROFILE.simulation, "test", extra_lag_s=extra_lag_s)
    trajectory = builtin_scenario("paper-sinusoid", PROFILE.ts_s).truncated(45.0)
    return run_simulation(trajectory, PROFILE, PROFILE.tuning, setup)


def server_log(run) -> np.ndarray:
    """The run as the server logs it: the target column holds the tracker's samples (the
    true target, ``tracker_delay_s`` late), not the true target."""
    table = log_table(run)
    delay = PROFILE.samples(run.setup.tracker_delay_s)
    for axis in ("long", "vert"):
        column = HEADER.index(f"{axis}_target_mm")
        table[:, column] = np.concatenate((np.full(delay, np.nan), table[:-delay, column]))
    return table


@pytest.mark.parametrize("extra_lag_s", [0.0, 0.16])
def test_reports_the_lag_the_couch_has_behind_the_true_target(extra_lag_s):
    """From the tracker's samples and the assumed tracker delay, the report finds the lag
    of the couch behind the true target (which the server cannot see) within 10 ms."""
    run = closed_loop(extra_lag_s)
    report = session_latency(HEADER, server_log(run), PROFILE.ts_s, run.setup.tracker_delay_s)
    assert set(report) == {"long", "vert"}  # lat does not move
    for i, axis in enumerate(run.axes):
        m = run.compensating
        true_lag, _ = estimate_lag_s(-run.target_mm[m, i], run.couch_mm[m, i], PROFILE.ts_s, 1.0)
        assert abs(report[axis]["uncompensated_s"] - true_lag) < 0.01, (axis, report, true_lag)
        assert report[axis]["correlation"] > 0.7


def test_needs_some_compensated_time():
    table = server_log(closed_loop(0.08))[:200]  # 4 s, most of it learning
    assert session_latency(HEADER, table, PROFILE.ts_s, 0.3) is None
    assert session_latency(HEADER, np.zeros((0, len(HEADER))), PROFILE.ts_s, 0.3) is None


def test_reads_a_log_with_empty_fields():
    text = ",".join(HEADER) + "\n" + ",".join(["1"] * 5 + [""] + ["2"] * (len(HEADER) - 6)) + "\n"
    header, values = read_log(text)
    assert header == HEADER and values.shape == (1, len(HEADER)) and np.isnan(values[0, 5])
