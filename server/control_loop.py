"""The 50 Hz real-time loop: its own thread, its own event loop, absolute deadlines.

Each tick k (deadline ``t0 + k·Ts`` on ``time.perf_counter``): run the commands queued by the
API (tuning swap, enable, re-arm), read the drive and the surrogate source, step the
``control_core`` chain, write the drive, and hand the tick's record to the sinks (session
recorder, telemetry). A loop that wakes after the next deadline skips the ticks it missed
and counts them; it never runs two ticks back to back to catch up.

Safety: a latched fault (``server.faults``) or an operator disable makes the chain ramp its
commands to rest; the drive enable stays on until every axis has ramped to zero, and the
beam permit is off while any fault is latched.
"""

from __future__ import annotations

import asyncio
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from control_core.chain import CouchChain, TickOutput
from control_core.profile import AXES, Profile, Tuning
from control_core.reliability import ReliabilityParams, hold_code
from server.faults import FaultLatch
from server.hardware.base import AppliedCommand, Drive, DriveCommand, DriveReading, Source
from server.loop_stats import LoopStats
from server.realtime import blas_threads, prepare_process_for_deadlines, request_realtime_priority
from server.retune import ChainInput, InputHistory, replay, warm_chain

EVENT_LOOP_MARGIN_S = 0.002
"""The loop waits on its event loop (where I/O of the drive and source is served) until
this long (s) before a deadline: event-loop timers are only good to about 1 ms (tech
notes)."""

SPIN_S = 0.0006
"""Then it sleeps the thread (which frees the interpreter for the HTTP threads) until this
long (s) before the deadline, and spins the rest: enough to cover the interpreter's switch
interval (``server.realtime.SWITCH_INTERVAL_S``) when it wakes."""

MISSES_IN_A_ROW_FAULT = 3
"""Consecutive missed ticks that latch a ``deadline_miss`` fault."""

STOP_TIMEOUT_S = 5.0
"""Longest ramp to rest on shutdown before the drive is disabled regardless (s)."""


@dataclass(frozen=True, slots=True)
class TickRecord:
    """One tick as the sinks see it.

    Attributes
    ----------
    tick : int
        Tick number since the loop started (skipped ticks count).
    row : tuple of float
        The session log's row, in ``server.log_format.log_header()`` order; ``t`` is loop
        time (s).
    enabled : bool
        Operator enable, no fault latched.
    faults : tuple of str
        Codes of the latched faults.
    predictors : dict of str to str
        Per axis, the predictor steering it.
    predictor_error_mm : dict of str to float
        Per axis, running RMS prediction error (mm; NaN until known).
    """

    tick: int
    row: tuple[float, ...]
    enabled: bool
    faults: tuple[str, ...]
    predictors: dict[str, str]
    predictor_error_mm: dict[str, float]


def unstable_message(axes: tuple[str, ...]) -> str:
    """What an operator reads when the reliability rule gave up on the closed loop."""
    p = ReliabilityParams()
    return (
        f"{', '.join(axes)}: the measured residual exceeded {p.residual_stop_ratio:g} x the "
        f"target motion {p.residual_fault_stops} times in a row (is the drive slower than "
        "the profile models?); check the couch, then re-arm"
    )


Sink = Callable[[TickRecord], None]
"""Receives every tick's record on the loop thread; must return at once and never raise."""


def log_row(
    t_s: float,
    out: TickOutput,
    reading: DriveReading,
    sample: np.ndarray | None,
    applied: AppliedCommand,
    fault: bool,
) -> tuple[float, ...]:
    """The tick's session-log row (``server.log_format.log_header()`` order); the beam
    column is the permit the drive applied."""
    row = [
        t_s,
        float(applied.beam_permit),
        float(out.compensating),
        float(sample is not None),
        float(out.prediction_ok),
        float(fault),
    ]
    for i, axis in enumerate(AXES):
        tick = out.axes[axis]
        position = float(reading.position_mm[i])
        row += [
            math.nan if sample is None else float(sample[i]),
            position,
            tick.predicted_mm,
            out.error_estimate_mm[axis],
            tick.u_v,
            tick.drive_v,
            float(applied.velocity_v[i]),
            position,
            tick.reference_mm,
            float(hold_code(tick.hold_reason)),
        ]
    return tuple(row)


def new_event_loop() -> asyncio.AbstractEventLoop:
    """uvloop's event loop where installed (tighter wake-ups), else asyncio's."""
    try:
        import uvloop
    except ImportError:
        return asyncio.new_event_loop()
    return uvloop.new_event_loop()


class ControlLoop:
    """The compensation chain run at the profile's rate against a drive and a source.

    Parameters
    ----------
    profile : Profile
    tuning : Tuning
        Initial tuning; later changes through ``retune()``.
    drive : Drive
    source : Source
    sinks : sequence of Sink
        Called with every tick's record (recorder, telemetry).
    """

    def __init__(
        self,
        profile: Profile,
        tuning: Tuning,
        drive: Drive,
        source: Source,
        sinks: Sequence[Sink] = (),
    ) -> None:
        self.profile = profile
        self.drive = drive
        self.source = source
        self.faults = FaultLatch()
        self.stats = LoopStats(profile.ts_s)
        self._sinks = tuple(sinks)
        self._chain = CouchChain(profile, tuning)
        self._history = InputHistory(profile.ts_s)
        self._commands: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._enabled = False
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._start_error: BaseException | None = None
        self._seq = 0
        self._moving = False
        self.latest: TickRecord | None = None
        self.on_fault: Callable[[str, str], None] | None = None
        """Called (loop thread) with (code, message) when a new fault latches."""

    @property
    def tuning(self) -> Tuning:
        return self._chain.tuning

    @property
    def chain(self) -> CouchChain:
        """The chain running now (read-only use from other threads)."""
        return self._chain

    @property
    def enabled(self) -> bool:
        """Compensation requested by the operator."""
        return self._enabled

    # --- control from other threads -------------------------------------------------------

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the loop thread; returns once the drive is active and ticks run.

        Raises
        ------
        HardwareError
            If the drive or the source could not be configured or started (re-raised).
        """
        prepare_process_for_deadlines()
        self._thread = threading.Thread(target=self._thread_main, name="control-loop", daemon=True)
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise TimeoutError(f"control loop did not start within {timeout_s} s")
        if self._start_error is not None:
            raise self._start_error

    def stop(self, timeout_s: float = STOP_TIMEOUT_S + 2.0) -> None:
        """Ramp the couch to rest, disable the drive, stop the source, end the thread."""
        self._stopping = True
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def set_enabled(self, enabled: bool) -> None:
        """Operator enable: compensate, or ramp to rest (applied at the next tick)."""
        self._commands.put(lambda: setattr(self, "_enabled", bool(enabled)))

    def rearm(self) -> list[str]:
        """Clear every latched fault (and the chain's controller fault); returns the codes."""
        cleared = [f.code for f in self.faults.clear()]
        self._commands.put(self._chain.rearm)
        return cleared

    def retune(self, tuning: Tuning, timeout_s: float = 5.0) -> None:
        """Build a warmed-up chain for ``tuning`` on the calling thread and swap it in at a
        tick boundary; returns once it runs.

        Raises
        ------
        ChainConfigError
            If the tuning does not make a runnable chain (nothing is changed).
        TimeoutError
            If the loop did not take the new chain in time.
        """
        chain, last = warm_chain(self.profile, tuning, self._history)
        swapped = threading.Event()

        def swap() -> None:
            replay(chain, self._history.since(last))
            self._chain = chain
            swapped.set()

        self._commands.put(swap)
        if not swapped.wait(timeout_s):
            raise TimeoutError("the control loop did not take the new tuning")

    # --- the loop thread ------------------------------------------------------------------

    def _thread_main(self) -> None:
        self.stats.realtime = request_realtime_priority()
        self.stats.blas_threads = blas_threads()
        loop = new_event_loop()
        try:
            loop.run_until_complete(self._run())
        except BaseException as exc:  # a failure to start is reported to start()'s caller
            self._start_error = exc
            self._started.set()
        finally:
            loop.close()

    async def _run(self) -> None:
        await self.drive.configure()
        await self.source.start()
        await self.drive.activate()
        try:
            await self._ticks()
        finally:
            await self.drive.deactivate()
            await self.source.stop()

    async def _ticks(self) -> None:
        ts = self.profile.ts_s
        t0 = time.perf_counter()
        self.stats.start(t0)
        self._started.set()
        k = 0
        stop_deadline = math.inf
        while True:
            wake = await self._sleep_until(t0 + k * ts)
            late_ticks = int((wake - t0) / ts) - k
            if late_ticks > 0:
                k += late_ticks
                self._count_misses(late_ticks)
            else:
                self.stats.missed(0)
            jitter = wake - (t0 + k * ts)
            at_rest = await self._tick(k, k * ts)
            self.stats.tick(jitter, time.perf_counter() - wake, time.perf_counter())
            if self._stopping:
                self._enabled = False
                stop_deadline = min(stop_deadline, wake + STOP_TIMEOUT_S)
                if at_rest or wake > stop_deadline:
                    return
            k += 1

    @staticmethod
    async def _sleep_until(deadline: float) -> float:
        """Wait on the event loop, sleep the thread, then spin until ``deadline``
        (perf-counter s); returns the wake-up time."""
        remaining = deadline - time.perf_counter() - EVENT_LOOP_MARGIN_S
        if remaining > 0:
            await asyncio.sleep(remaining)
        remaining = deadline - time.perf_counter() - SPIN_S
        if remaining > 0:
            time.sleep(remaining)
        now = time.perf_counter()
        while now < deadline:
            now = time.perf_counter()
        return now

    def _count_misses(self, count: int) -> None:
        """Count skipped ticks; while the couch is driven, too many in a row is a fault (at
        rest a late tick moves nothing: it is counted, not latched)."""
        self.stats.missed(count)
        driven = self._enabled or self._moving
        if driven and self.stats.consecutive_misses >= MISSES_IN_A_ROW_FAULT:
            self._fault("deadline_miss", f"{self.stats.consecutive_misses} ticks in a row missed")

    def _fault(self, code: str, message: str) -> None:
        if self.faults.raise_fault(code, message) is not None and self.on_fault is not None:
            self.on_fault(code, message)

    async def _tick(self, k: int, t_s: float) -> bool:
        """Run one tick at loop time ``t_s``; returns True when every command is at rest."""
        while not self._commands.empty():
            self._commands.get_nowait()()
        reading = await self.drive.read(t_s)
        source_sample = self.source.read(t_s)
        self.stats.samples_rejected += source_sample.rejected
        sample = source_sample.target_mm
        self._check_drive(reading)
        run = self._enabled and not self.faults.active
        chain = self._chain
        out = chain.step(reading.position_mm, sample, run)
        if chain.faulted:
            self._fault("solver_failure", "the controller found no solution beyond its fallback")
        if chain.unstable_axes:
            self._fault("loop_unstable", unstable_message(chain.unstable_axes))
        if out.marker_lost and self._enabled:
            self._fault("marker_lost", "the target marker was lost beyond the hold time")
        velocity = np.array([out.axes[a].drive_v for a in AXES])
        moving = bool(np.any(velocity != self.profile.interface.v_zero))
        self._moving = moving
        command = DriveCommand(
            velocity_v=velocity,
            enable=run or moving,
            beam_permit=out.beam_on and not self.faults.active,
        )
        applied = await self.drive.write(command, t_s)
        if not applied.ok:
            self.stats.drive_errors += 1
        self._history.append(ChainInput(self._seq, reading.position_mm, sample, run))
        self._seq += 1
        record = TickRecord(
            tick=k,
            row=log_row(t_s, out, reading, sample, applied, self.faults.active),
            enabled=run,
            faults=self.faults.codes(),
            predictors=chain.predictors_in_use(),
            predictor_error_mm={a: out.axes[a].predictor_error_mm for a in AXES},
        )
        self.latest = record
        for sink in self._sinks:
            sink(record)
        return not moving

    def _check_drive(self, reading: DriveReading) -> None:
        """Latch what the drive reports as a fault; a single failed exchange is only counted
        (the drive itself reports ``drive_comm_lost`` when failures persist)."""
        if not reading.ok:
            self.stats.drive_errors += 1
        for code in reading.faults:
            self._fault(code, f"the drive reports {code.replace('_', ' ')}")
