"""Hardware in the loop: the server compensates the emulated couch over Modbus TCP from an
OpenIGTLink breathing stream, then every fault is injected over the real protocols."""

from __future__ import annotations

import signal
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pytest

from control_core.compensator import DeadZoneInverse
from server.profiles import load_profile
from tests.rig import Rig
from tests.serve_process import REPO

PROFILE = load_profile()
LEARN_S = 8.0  # learning, engaging and settling before the residual is measured
MEASURE_S = 15.0
ATTEMPTS = 8


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp("hil"), PROFILE)
    yield rig
    rig.close()


def clean_window(rig: Rig) -> tuple[float, float]:
    """Compensate, wait out the learning, and return the emulator-time window of
    ``MEASURE_S`` in which no fault latched. This machine stalls whole processes for tens of
    ms now and then (bench/wakeup_probe.py); a stall of 3 ticks latches ``deadline_miss``,
    which stops the couch as it should. Such a window is not a measure of the tracking, so
    it is given up as soon as a fault latches and tried again after a re-arm, for at most
    ``ATTEMPTS`` full windows' time."""
    window_s = LEARN_S + MEASURE_S
    give_up = time.monotonic() + ATTEMPTS * window_s
    faults = []
    while time.monotonic() < give_up:
        rig.compensate()
        t0 = rig.emulator.time_s() + LEARN_S
        end = time.monotonic() + window_s
        while time.monotonic() < end and not (faults := rig.status()["faults"]):
            time.sleep(0.25)
        if not faults and rig.status()["compensating"]:
            return t0, t0 + MEASURE_S
    raise AssertionError(f"no {window_s:.0f} s window without a fault: {rig.status()}")


def test_compensates_the_emulated_couch_from_the_stream(rig):
    t0, t1 = clean_window(rig)
    residual, target = rig.residual_mm(t0, t1)
    long = 1  # the main axis of paper-sinusoid (long and vert move alike)
    rmse = np.sqrt(np.mean(residual[:, long] ** 2))
    uncompensated = np.sqrt(np.mean(target[:, long] ** 2))
    assert rmse <= 0.35 * uncompensated, (rmse, uncompensated)
    record = rig.couch_record()
    for axis in ("lat", "long", "vert"):
        v = record[f"{axis}_v"]
        assert PROFILE.interface.v_min <= v.min() and v.max() <= PROFILE.interface.v_max


RAMP_V = PROFILE.interface.max_acceleration_mm_s2 * PROFILE.ts_s / PROFILE.model.gain_mm_s_per_v
LOG_ROUNDING_V = 1e-3  # 4-decimal drive voltages mapped back through the compensator


COMPENSATOR = DeadZoneInverse(PROFILE.compensator, PROFILE.model.gain_mm_s_per_v)


def commanded_v(drive_v: np.ndarray) -> np.ndarray:
    """The linear-domain command after the interlocks (V) that the dead-zone inverse turned
    into the logged drive voltages ``drive_v`` (within ``small_offset_v`` where the request
    is zero motion). The log's ``u_v`` is the controller's output before the interlocks."""
    rel = drive_v - PROFILE.interface.v_zero
    return np.array([COMPENSATOR.command_of(float(r)) for r in rel])


def assert_stopped_safely(rig: Rig, session_id: int, code: str) -> None:
    """After ``code`` latched: no automatic re-arm, and in the session log the beam permit
    is off from the tick the fault was detected, the command sent to the drive ramps to rest
    within the acceleration limit, and no row was lost."""
    time.sleep(1.5)  # the condition is gone by now; nothing re-arms by itself
    status = rig.status()
    assert code in [f["code"] for f in status["faults"]] and not status["compensating"]
    stopped = rig.stop_session(session_id)
    assert stopped["status"] == "clean" and stopped["rows_lost"] == 0
    log = rig.session_log(session_id)
    first = int(np.argmax(log["fault"] == 1))
    assert first > 0, "the session has no row before the fault"
    assert log["fault"][first] == 1 and log["fault"][first:].all()
    assert not log["beam_on"][first:].any()  # held from the detecting tick on
    for axis in ("lat", "long", "vert"):
        u = commanded_v(log[f"{axis}_drive_v"][first - 1 :])
        ramp_tolerance = PROFILE.compensator.small_offset_v + LOG_ROUNDING_V
        assert np.abs(np.diff(u)).max() <= RAMP_V + ramp_tolerance, axis
        assert u[-1] == 0.0 and log[f"{axis}_drive_v"][-1] == PROFILE.interface.v_zero
    assert len(log["t"]) == stopped["rows"]


STALL_FAULTS = frozenset({"deadline_miss", "drive_comm_lost", "drive_watchdog"})
INJECT_ATTEMPTS = 4


@dataclass
class Injection:
    session_id: int
    before: dict  # the server's status just before the fault was injected
    latched: dict  # its status once the expected fault had latched


@contextmanager
def recording(rig: Rig, label: str):
    """A session recording while the block runs, stopped at its end unless the block did."""
    session_id = rig.start_session(label)
    try:
        yield session_id
    finally:
        if rig.session_status(session_id) == "recording":
            rig.stop_session(session_id)


def inject(rig: Rig, label: str, code: str, fault, timeout_s: float = 10.0) -> Injection:
    """Compensate with a session recording, inject ``fault`` (a context manager: the fault
    lasts while it is open), wait for ``code`` to latch and assert that the couch stopped
    safely (``assert_stopped_safely``).

    A stall of this machine can latch ``deadline_miss`` or a drive timeout (``STALL_FAULTS``)
    before the injection, or stop the couch before the injected condition is reached (the
    range test's drift). Such an attempt does not test the injected fault: its session is
    stopped and the injection tried again, at most ``INJECT_ATTEMPTS`` times. Any other
    outcome is the test's result."""
    attempts = []
    for _ in range(INJECT_ATTEMPTS):
        rig.compensate()
        with recording(rig, label) as session_id:
            time.sleep(1.0)  # rows before the fault, to see the detecting tick
            before = rig.status()
            if before["faults"]:
                attempts.append(f"latched before the injection: {before['faults']}")
                continue
            with fault():
                latched = rig.poll_fault(code, timeout_s)
            if latched is None:
                status = rig.status()
                codes = {f["code"] for f in status["faults"]}
                assert codes and codes <= STALL_FAULTS, f"{code} never latched: {status}"
                attempts.append(f"a stall stopped the couch first: {status['faults']}")
                continue
            assert_stopped_safely(rig, session_id, code)
            if attempts:
                warnings.warn(f"{code}: tried again after {attempts}", stacklevel=2)
            return Injection(session_id, before, latched)
    raise AssertionError(f"{code}: no undisturbed attempt in {INJECT_ATTEMPTS}: {attempts}")


@contextmanager
def tracker_mode(rig: Rig, mode: str):
    rig.tracker.mode = mode
    try:
        yield
    finally:
        rig.tracker.mode = "breathing"


def test_tracker_silent_beyond_the_hold_time(rig):
    inject(rig, "silent", "marker_lost", lambda: tracker_mode(rig, "silent"), timeout_s=5.0)


@pytest.mark.parametrize("mode", ["nan", "jump"])
def test_nan_and_10_m_jumps_are_rejected(rig, mode):
    """Nothing usable arrives, so the marker is lost; no bad sample reaches the chain."""
    result = inject(rig, mode, "marker_lost", lambda: tracker_mode(rig, mode), timeout_s=5.0)
    rejected = result.before["loop"]["samples_rejected"]
    assert result.latched["loop"]["samples_rejected"] > rejected
    log = rig.session_log(result.session_id)
    assert np.nanmax(np.abs(log["long_target_mm"])) < 20.0


@contextmanager
def estop_pressed(rig: Rig):
    rig.emulator.press_estop()
    try:
        yield
    finally:
        rig.emulator.release_estop()


def test_estop_pressed(rig):
    inject(rig, "estop", "estop", lambda: estop_pressed(rig))


@contextmanager
def controller_frozen(rig: Rig):
    """The server stopped for 0.3 s, three times the drive's watchdog of 0.1 s."""
    rig.serve.signal(signal.SIGSTOP)
    time.sleep(0.3)
    rig.serve.signal(signal.SIGCONT)
    yield


def test_controller_frozen_trips_the_drive_watchdog(rig):
    inject(rig, "frozen", "drive_watchdog", lambda: controller_frozen(rig))


@contextmanager
def target_drift(rig: Rig, to_mm: float):
    """The target drifts along ``long`` to ``to_mm`` at 15 mm/s and stays there."""
    try:
        for step in np.linspace(0.0, to_mm, 60):
            rig.tracker.offset_mm = np.array([0.0, step, 0.0])
            time.sleep(0.05)
        yield
    finally:
        rig.tracker.offset_mm = np.zeros(3)


def test_range_limit_reached(rig):
    """Following a 45 mm drift takes the couch past its 40 mm."""
    try:
        inject(rig, "range", "range_limit", lambda: target_drift(rig, -45.0))
    finally:
        rig.restart_emulator()  # the couch rests at its range end: start the next test afresh


@contextmanager
def emulator_killed(rig: Rig):
    """The drive gone until the fault latched, then back (nothing re-arms by itself)."""
    rig.emulator.stop()
    try:
        yield
    finally:
        rig.restart_emulator()


def test_emulator_killed_mid_run(rig):
    inject(rig, "killed", "drive_comm_lost", lambda: emulator_killed(rig))


def test_solver_forced_to_fail(tmp_path):
    """A profile whose OSQP may take one iteration: every solve fails, the fallback runs out,
    ``solver_failure`` latches."""
    text = (REPO / "profiles" / "elekta-precise-clinical.toml").read_text()
    changes = {
        "max_iter = 4000": "max_iter = 1",
        # This machine's stalls must not latch drive_comm_lost first: a lenient drive timeout.
        "timeout_s = 0.008": "timeout_s = 0.015",
        "max_failures = 5": "max_failures = 25",
    }
    for old, new in changes.items():
        assert text.count(old) == 1, f"the profile no longer has exactly one {old!r}"
        text = text.replace(old, new)
    path = tmp_path / "one-iteration.toml"
    path.write_text(text)
    rig = Rig(tmp_path / "data", PROFILE, profile_arg=str(path))
    try:
        rig.clear_faults()  # so that the session log's first fault is the solver's
        session_id = rig.start_session("solver")
        time.sleep(1.0)  # rows before the fault, to see the detecting tick
        rig.request("POST", "/api/compensation", {"enabled": True, "rearm": True})
        rig.wait_fault("solver_failure", timeout_s=20.0)
        assert_stopped_safely(rig, session_id, "solver_failure")
    finally:
        rig.close()
