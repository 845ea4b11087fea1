"""The real-time loop with the simulated couch and a built-in source, no HTTP."""

from __future__ import annotations

import asyncio
import contextlib
import time

import numpy as np
import pytest

from control_core import chain as chain_module
from control_core.chain import HOMED_MM
from control_core.profile import AXES, with_changes
from control_core.reliability import ReliabilityParams, hold_code
from server.control_loop import MISSES_IN_A_ROW_FAULT, ControlLoop, TickRecord
from server.hardware.base import HardwareError
from server.hardware.sim_drive import SimDrive
from server.hardware.sources import builtin_source
from server.log_format import log_header
from server.profiles import load_profile

PROFILE = load_profile()
HEADER = log_header()
V_ZERO = PROFILE.interface.v_zero
RAMP_V = PROFILE.interface.max_acceleration_mm_s2 * PROFILE.ts_s / PROFILE.model.gain_mm_s_per_v


class Records:
    """A sink keeping every record (and, optionally, stalling the loop once). With ``loop``
    set, ``misses[i]`` is the loop's deadline-miss count when record ``i`` was made: read in
    the loop thread, so it is consistent with the tick numbers (a count read from the test's
    thread can include a miss whose record has not been made yet)."""

    def __init__(self) -> None:
        self.items: list[TickRecord] = []
        self.misses: list[int] = []
        self.loop: ControlLoop | None = None
        self.stall_s = 0.0

    def __call__(self, record: TickRecord) -> None:
        self.items.append(record)
        self.misses.append(self.loop.stats.deadline_misses if self.loop else 0)
        if self.stall_s:
            stall, self.stall_s = self.stall_s, 0.0
            time.sleep(stall)

    def column(self, name: str, since: int = 0) -> np.ndarray:
        i = HEADER.index(name)
        return np.array([r.row[i] for r in self.items[since:]])


@contextlib.contextmanager
def loop_on(profile):
    """A started loop on the simulated couch and the built-in sinusoid, with its records;
    stopped on leaving."""
    records = Records()
    loop = ControlLoop(
        profile,
        profile.tuning,
        SimDrive(profile),
        builtin_source("paper-sinusoid", profile),
        sinks=(records,),
    )
    records.loop = loop
    loop.start()
    try:
        yield loop, records
    finally:
        loop.stop()


@pytest.fixture
def running():
    with loop_on(PROFILE) as started:
        yield started


def wait_for(condition, timeout_s: float = 10.0) -> None:
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout_s, "timed out"
        time.sleep(0.02)


def compensate(loop: ControlLoop, records: Records, timeout_s: float = 20.0) -> None:
    """Enable and wait until the chain compensates. This machine's own wake-up stalls (tens
    of ms, measured with a bare sleep loop) can latch a ``deadline_miss`` before that; such
    a fault is re-armed here, as an operator would, since these tests are about other
    things."""
    loop.set_enabled(True)
    start = time.monotonic()
    while not (records.items and records.items[-1].row[HEADER.index("compensating")]):
        assert time.monotonic() - start < timeout_s, "never compensated"
        if loop.faults.active:
            loop.rearm()
        time.sleep(0.02)


def test_runs_at_the_profile_rate(running):
    loop, records = running
    time.sleep(2.0)
    snapshot = loop.stats.snapshot()
    assert 45 <= snapshot["rate_hz"] <= 51
    ticks = [r.tick for r in records.items]
    assert ticks == sorted(ticks)
    assert len(records.items) == loop.stats.ticks
    t = records.column("t")
    assert np.allclose(np.diff(t), PROFILE.ts_s * np.diff(ticks))  # loop time is k·Ts


def test_a_late_tick_is_skipped_not_burst(running):
    loop, records = running
    time.sleep(0.5)
    n = len(records.items)
    records.stall_s = 0.095  # 4.75 periods
    wait_for(lambda: len(records.items) > n + 20)
    end = len(records.items) - 1
    ticks = np.array([r.tick for r in records.items[n - 1 : end + 1]])
    gaps = np.diff(ticks)
    assert gaps.max() >= 4  # the ticks whose deadlines passed were skipped ...
    assert records.misses[end] - records.misses[n - 1] == (gaps - 1).sum()  # ... and counted
    assert np.all(gaps >= 1)  # one record per tick number, no tick run twice


def test_missed_ticks_while_driving_latch_a_fault_that_ramps_to_rest(running):
    loop, records = running
    compensate(loop, records)
    wait_for(lambda: abs(records.column("long_u_v")[-1]) > 0.5 * RAMP_V)
    n = len(records.items)
    records.stall_s = (MISSES_IN_A_ROW_FAULT + 1.5) * PROFILE.ts_s  # skips that many ticks
    wait_for(lambda: "deadline_miss" in [f.code for f in loop.faults.faults()])
    wait_for(lambda: all(records.column(f"{a}_drive_v")[-1] == V_ZERO for a in AXES))
    first = next(i for i in range(n, len(records.items)) if not records.items[i].enabled)
    after = records.items[first - 1 :]  # from the last command before the fault
    u = np.array([[r.row[HEADER.index(f"{a}_u_v")] for a in AXES] for r in after])
    assert np.abs(np.diff(u, axis=0)).max() <= RAMP_V + 1e-9  # ramped within the limit
    assert not records.column("beam_on", first).any()  # beam held from the fault on
    assert not any(r.enabled for r in after[1:])
    assert loop.rearm() == ["deadline_miss"]
    assert not loop.faults.active


def test_retune_swaps_a_warm_chain(running):
    loop, records = running
    compensate(loop, records)
    wait_for(lambda: records.items[-1].row[HEADER.index("prediction_ok")])
    new = with_changes(
        PROFILE.tuning,
        "test",
        axes={**PROFILE.tuning.model_dump()["axes"], "long": {"q": 3.0, "r": 10.0}},
    )
    n = len(records.items)
    loop.retune(new)
    assert loop.tuning.axes["long"].q == 3.0
    assert loop.chain.tuning is new
    wait_for(lambda: len(records.items) > n + 25)
    # replayed on the last 10 s of inputs: no re-learning (a fresh chain learns ~1.5 s)
    assert records.column("prediction_ok", n).all()


def test_stop_ramps_to_rest_and_deactivates(running):
    loop, records = running
    compensate(loop, records)
    wait_for(lambda: abs(records.column("long_u_v")[-1]) > 0.5 * RAMP_V)
    loop.stop()
    assert not loop.running
    assert loop.drive.state == "inactive"
    drive = [records.column(f"{a}_drive_v")[-1] for a in AXES]
    assert drive == [V_ZERO] * 3


def test_a_drive_that_cannot_be_configured_fails_start():
    drive = SimDrive(PROFILE)
    asyncio.run(drive.configure())
    asyncio.run(drive.activate())  # already active: configure() refuses
    loop = ControlLoop(PROFILE, PROFILE.tuning, drive, builtin_source("paper-sinusoid", PROFILE))
    with pytest.raises(HardwareError):
        loop.start()


def test_an_unstable_loop_returns_the_couch_then_latches_loop_unstable(monkeypatch):
    """A drive 0.3 s slower than modelled makes the MPC oscillate; with the rule made quick
    (one residual stop latches), the loop returns the couch, then latches ``loop_unstable``
    with the beam held and the couch at rest until re-armed."""
    quick = ReliabilityParams(residual_warmup_s=1.0, residual_settle_s=0.5, residual_fault_stops=1)
    monkeypatch.setattr(chain_module, "ReliabilityParams", lambda: quick)
    slow = with_changes(PROFILE.simulation, "test", extra_lag_s=0.3)
    profile = PROFILE.model_copy(update={"simulation": slow})
    with loop_on(profile) as (loop, records):
        compensate(loop, records)
        start = time.monotonic()
        while "loop_unstable" not in loop.faults.codes():
            assert time.monotonic() - start < 40.0, "never latched loop_unstable"
            if loop.faults.active:  # a stall's deadline_miss: re-arm as an operator would
                loop.rearm()
            time.sleep(0.02)
        latched = next(i for i, r in enumerate(records.items) if "loop_unstable" in r.faults)
        wait_for(lambda: len(records.items) > latched + 50)
    message = next(f.message for f in loop.faults.faults() if f.code == "loop_unstable")
    named = set(message.split(":")[0].split(", "))
    assert named and named <= {"long", "vert"} and "re-arm" in message, message  # moving axes
    couch = np.array([[r.row[HEADER.index(f"{a}_couch_mm")] for a in AXES] for r in records.items])
    assert np.abs(couch[latched]).max() <= 2 * HOMED_MM  # returned (read by the potentiometer)
    assert np.abs(np.diff(couch[latched:], axis=0)).max() < 0.2  # then at rest: no oscillation
    assert not records.column("compensating", latched).any()
    assert not records.column("beam_on", latched).any()
    for axis in named:  # the log says why: the measured residual
        assert (records.column(f"{axis}_hold", latched) == hold_code("residual")).all()
