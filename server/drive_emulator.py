"""The couch drive emulator behind ``couchtrack emulate-drive``: a Modbus TCP server serving a
profile's drive map (``server.hardware.register_map``), backed by ``control_core`` couch models
running in wall-clock time, so that the real driver (``server.hardware.modbus_drive``) is tested
over a real socket.

Physics. A thread steps the device every ``1 / rate_hz`` of wall time (>= 500 Hz; late steps
are caught up, a stall longer than ``MAX_CATCH_UP_S`` is skipped with the couch holding). Each
step takes the velocity requests that have waited ``simulation.drive_delay_s +
simulation.extra_lag_s`` (a FIFO stamped with the wall time of the write), applies the drive's
own limits, advances the plants, and publishes a fresh register image: potentiometer voltages
with new noise, the status and the sample counter. The continuous-time models (``linear``,
``linear-dz``, ``friction``, ``nonlinear``) are exact zero-order-hold solutions for any step, so
they are built at the physics step (a profile copy whose ``ts_s`` is ``1 / rate_hz``: the
profile's bound on ``ts_s`` is for the control loop, not for an integration step). The
``bilinear`` model is discrete at the profile's Ts by definition (its coefficients are per
sample), so it is stepped once per Ts of wall time and its position held between.

The drive's rules (status bits of ``STATUS_BITS``):

- the couch moves only while the enable coil is on, the drive is armed and the e-stop is
  released; otherwise the applied request is ``v_zero``. A rising edge of the enable coil arms
  the drive (and clears a tripped watchdog), unless the e-stop is pressed;
- watchdog: the heartbeat register unchanged for ``drive.watchdog_s`` trips it (bit1, disarmed)
  until the next rising enable; a drive that has never seen a heartbeat trips too;
- range limit: an axis at or beyond ``axes[axis].range_mm`` from the start position is held
  against requests further out (bit2);
- e-stop: ``press_estop()`` latches bit3 and disarms; ``release_estop()`` clears it (motion then
  needs a rising enable).

Potentiometers: absolute voltage ``start_v + position / mm_per_v`` plus Gaussian noise of std
``potentiometer.noise_v``, quantised to the ``adc_bits`` ADC over ``±adc_full_scale_v`` (fine and
coarse alike; the start voltages are not 0 V, as on a real couch).

Timing: like a real drive, the emulator answers whatever else the machine does. Its physics
and server threads ask for SCHED_FIFO at ``server.realtime.DEVICE_PRIORITY`` (below the
control loop's) and the process for the loop's process settings
(``server.realtime.prepare_process_for_deadlines``); without the permission they run at
normal priority.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

import numpy as np
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from control_core.plants import make_couch_model
from control_core.profile import AXES, PLANT_MODELS, Profile
from server.hardware.base import HardwareError
from server.hardware.register_map import STATUS_BITS, InputImage, RegisterMap
from server.realtime import (
    DEVICE_PRIORITY,
    prepare_process_for_deadlines,
    request_realtime_priority,
)

HISTORY_COLUMNS = (
    "t",
    "lat_mm",
    "long_mm",
    "vert_mm",
    "lat_v",
    "long_v",
    "vert_v",
    "enable",
    "beam_permit",
    "status",
)
"""Columns of ``history()`` and of the record CSV: time since start (s), true couch position
relative to the start (mm), applied velocity request (absolute V), coils (0/1), status word."""

FINE_START_V = (1.25, -0.8, 2.1)
"""Default fine-potentiometer voltages at the start position, lat, long, vert (V)."""
COARSE_START_V = (0.35, -0.42, 0.6)
"""Default coarse-potentiometer voltages at the start position (V)."""
MIN_RATE_HZ = 500.0
MAX_CATCH_UP_S = 0.1
"""Longest physics stall caught up; beyond it the missed time is skipped (the couch holds)."""
FLUSH_S = 0.1
"""The record CSV is flushed this often (s of emulator time)."""
RECORD_BUFFER_BYTES = 1 << 20
START_TIMEOUT_S = 5.0

_WRITE_HOLDING = frozenset({6, 16})
_WRITE_COILS = frozenset({5, 15})
_READ_INPUTS = 4


class DriveEmulator:
    """A simulated couch drive on Modbus TCP, running in two threads of its own.

    Parameters
    ----------
    profile : Profile
        Drive map, interface, axes, potentiometer, plant and ``simulation`` delays.
    plant : str, optional
        One of ``control_core.profile.PLANT_MODELS``; default ``profile.simulation.plant``.
    seed : int >= 0
        Seeds the potentiometer noise.
    rate_hz : float >= 500
        Physics and register update rate (Hz of wall time).
    record_path : Path, optional
        Append one CSV row (``HISTORY_COLUMNS``) per physics step to this file (with a header
        when the file is new), flushed every ``FLUSH_S``.
    host : str
        Address to listen on.
    port : int
        TCP port; 0 picks a free one (see ``port`` after ``start()``).
    fine_start_v, coarse_start_v : sequence of 3 floats
        Potentiometer voltages at the start position (V).
    history_s : float > 0
        How much of the recent history ``history()`` keeps (s).

    Raises
    ------
    HardwareError
        Unknown plant model, rate below 500 Hz, or a drive map that cannot be served.
    """

    def __init__(
        self,
        profile: Profile,
        plant: str | None = None,
        seed: int = 0,
        rate_hz: float = 1000.0,
        record_path: Path | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        fine_start_v: Sequence[float] = FINE_START_V,
        coarse_start_v: Sequence[float] = COARSE_START_V,
        history_s: float = 60.0,
    ) -> None:
        model = profile.simulation.plant if plant is None else plant
        if model not in PLANT_MODELS:
            choices = ", ".join(PLANT_MODELS)
            raise HardwareError(
                f"drive emulator: unknown plant model {model!r} (choices: {choices})"
            )
        if not rate_hz >= MIN_RATE_HZ:
            raise HardwareError(
                f"drive emulator: rate_hz must be >= {MIN_RATE_HZ:g}, not {rate_hz}"
            )
        try:
            self._map = RegisterMap(profile.drive)
        except ValueError as exc:
            raise HardwareError(f"drive emulator: {exc}") from None
        self.plant = model
        self.host = host
        self._requested_port = port
        self._record_path = record_path
        self._dt = 1.0 / rate_hz
        self._rng = np.random.default_rng(seed)
        if model == "bilinear":
            plant_profile, plant_dt = profile, profile.ts_s
        else:
            plant_profile, plant_dt = profile.model_copy(update={"ts_s": self._dt}), self._dt
        self._plants = [make_couch_model(model, plant_profile, a, self._rng) for a in AXES]
        self._plant_dt = plant_dt
        self._plant_steps = 0
        iface, pot, drive = profile.interface, profile.potentiometer, profile.drive
        self._v_zero = iface.v_zero
        self._idle = np.full(3, iface.v_zero)
        self._delay_s = profile.simulation.drive_delay_s + profile.simulation.extra_lag_s
        self._watchdog_s = drive.watchdog_s
        self._lo = np.array([profile.axes[a].range_mm[0] for a in AXES])
        self._hi = np.array([profile.axes[a].range_mm[1] for a in AXES])
        self._fine_mm_per_v = np.array([profile.axes[a].fine_mm_per_v for a in AXES])
        self._coarse_mm_per_v = np.array([profile.axes[a].coarse_mm_per_v for a in AXES])
        self._fine_start = np.asarray(fine_start_v, dtype=float)
        self._coarse_start = np.asarray(coarse_start_v, dtype=float)
        self._noise_v = pot.noise_v
        self._lsb_v = 2.0 * pot.adc_full_scale_v / 2**pot.adc_bits
        self._code_max = 2 ** (pot.adc_bits - 1)
        self._history: deque[tuple[float, ...]] = deque(maxlen=max(1, round(history_s * rate_hz)))
        self._max_catch_up = max(1, round(MAX_CATCH_UP_S * rate_hz))
        self._flush_every = max(1, round(FLUSH_S * rate_hz))

        # Device state, shared by the physics thread and the server thread under _lock.
        self._lock = threading.Lock()
        self._fifo: deque[tuple[float, np.ndarray]] = deque()
        self._request = self._idle.copy()
        self._holding = self._map.encode_holding(self._idle, 0)
        self._heartbeat_t = 0.0
        self._enable = self._beam = self._armed = self._tripped = self._estop = False
        self._status = 0
        self._counter = 0
        self._inputs: list[int] = []

        self._t0 = 0.0
        self._steps = 0
        self._updates = 0
        self._record: TextIO | None = None
        self._stopping = threading.Event()
        self._ready = threading.Event()
        self._physics_thread: threading.Thread | None = None
        self._server_thread: threading.Thread | None = None
        self._server: ModbusTcpServer | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._port: int | None = None
        self._start_error: str | None = None
        self._publish(0.0, self._idle)

    # --- life cycle -----------------------------------------------------------------------

    def start(self) -> None:
        """Start the physics and the server; returns once the server listens.

        Raises
        ------
        HardwareError
            The address cannot be listened on (the message names it), or already started.
        """
        if self._server_thread is not None:
            raise HardwareError("drive emulator: already started")
        if self._record_path is not None:
            # A buffer far larger than a flush interval's rows: the file always ends on a row.
            self._record = open(  # noqa: SIM115
                self._record_path, "a", encoding="utf-8", buffering=RECORD_BUFFER_BYTES
            )
            if self._record.tell() == 0:
                self._record.write(",".join(HISTORY_COLUMNS) + "\n")
                self._record.flush()
        prepare_process_for_deadlines()
        self._t0 = time.perf_counter()
        self._physics_thread = threading.Thread(
            target=self._run_physics, name="drive-emulator-physics", daemon=True
        )
        self._physics_thread.start()
        self._server_thread = threading.Thread(
            target=lambda: asyncio.run(self._serve()), name="drive-emulator-modbus", daemon=True
        )
        self._server_thread.start()
        if not self._ready.wait(START_TIMEOUT_S) or self._start_error:
            error = self._start_error or "the server did not start"
            self.stop()
            raise HardwareError(
                f"drive emulator: cannot listen on {self.host}:{self._requested_port}: {error}"
            )

    def stop(self) -> None:
        """Stop serving (clients see the connection close) and the physics; idempotent."""
        self._stopping.set()
        if self._server is not None and self._loop is not None and not self._loop.is_closed():
            with contextlib.suppress(TimeoutError):
                asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop).result(2.0)
        for thread in (self._server_thread, self._physics_thread):
            if thread is not None:
                thread.join(2.0)
        if self._record is not None:
            self._record.close()
            self._record = None

    @property
    def port(self) -> int:
        """The TCP port the server listens on (after ``start()``)."""
        if self._port is None:
            raise HardwareError("drive emulator: not started")
        return self._port

    # --- operator and test access ---------------------------------------------------------

    def press_estop(self) -> None:
        """Press the e-stop: latched status bit3, the couch stops, the drive disarms."""
        with self._lock:
            self._estop = True
            self._armed = False

    def release_estop(self) -> None:
        """Release the e-stop; motion needs a rising enable afterwards."""
        with self._lock:
            self._estop = False

    @property
    def status(self) -> int:
        """The status register now (bits of ``STATUS_BITS``)."""
        with self._lock:
            return self._status

    @property
    def clock_origin(self) -> float:
        """``time.perf_counter()`` at ``start()``: the emulator's clock is perf_counter minus
        this (on Linux perf_counter is the system-wide monotonic clock, so another process
        can line its own times up with the record)."""
        return self._t0

    def time_s(self) -> float:
        """The emulator's clock (s since ``start()``), the time base of ``history()``."""
        return time.perf_counter() - self._t0

    def history(self) -> np.ndarray:
        """The recent physics steps, shape (n, len(HISTORY_COLUMNS)), oldest first."""
        with self._lock:
            rows = list(self._history)
        return np.array(rows, dtype=float).reshape(-1, len(HISTORY_COLUMNS))

    @property
    def step_rate_hz(self) -> float:
        """Physics steps per second of wall time since the start."""
        elapsed = self.time_s()
        return self._steps / elapsed if elapsed > 0 else 0.0

    @property
    def update_rate_hz(self) -> float:
        """Register-image updates (wake-ups of the physics thread) per second of wall time."""
        elapsed = self.time_s()
        return self._updates / elapsed if elapsed > 0 else 0.0

    # --- physics thread -------------------------------------------------------------------

    def _run_physics(self) -> None:
        request_realtime_priority(DEVICE_PRIORITY)
        k = flushed = 0
        while not self._stopping.is_set():
            due = int(self.time_s() / self._dt)
            if due - k > self._max_catch_up:  # skip the stall: the couch holds
                k = due - self._max_catch_up
                with self._lock:
                    self._plant_steps = self._plant_sample(k * self._dt)
            while k < due:  # the lock step by step: a catch-up does not hold up the server
                k += 1
                with self._lock:
                    self._step(k * self._dt)
            self._updates += 1
            if self._record is not None and self._steps - flushed >= self._flush_every:
                self._record.flush()
                flushed = self._steps
            time.sleep(max(0.0, (k + 1) * self._dt - self.time_s()))

    def _step(self, t: float) -> None:
        """One physics step ending at emulator time ``t`` (s); called with ``_lock`` held."""
        while self._fifo and self._fifo[0][0] <= t:
            self._request = self._fifo.popleft()[1]
        if not self._tripped and t - self._heartbeat_t >= self._watchdog_s:
            self._tripped, self._armed = True, False
        moving = self._enable and self._armed and not self._estop
        velocity = self._request.copy() if moving else self._idle.copy()
        y = np.array([p.position_mm for p in self._plants])
        outward = ((y >= self._hi) & (velocity > self._v_zero)) | (
            (y <= self._lo) & (velocity < self._v_zero)
        )
        velocity[outward] = self._v_zero
        due = self._plant_sample(t)
        for _ in range(due - self._plant_steps):
            for p, v in zip(self._plants, velocity, strict=True):
                p.step(float(v))
        self._plant_steps = max(due, self._plant_steps)
        self._steps += 1
        self._counter = (self._counter + 1) & 0xFFFF
        self._publish(t, velocity)

    def _plant_sample(self, t: float) -> int:
        """Index of the plant sample that ends at or before emulator time ``t`` (s)."""
        return math.floor(t / self._plant_dt + 1e-9)

    def _publish(self, t: float, velocity: np.ndarray) -> None:
        """Status, potentiometers and counter into the register image; record the step."""
        y = np.array([p.position_mm for p in self._plants])
        at_limit = bool(np.any((y >= self._hi) | (y <= self._lo)))
        self._status = (
            STATUS_BITS["enabled"] * (self._enable and self._armed and not self._estop)
            | STATUS_BITS["watchdog"] * self._tripped
            | STATUS_BITS["range_limit"] * at_limit
            | STATUS_BITS["estop"] * self._estop
        )
        noise = self._noise_v * self._rng.standard_normal(6)
        fine = self._adc(self._fine_start + y / self._fine_mm_per_v + noise[:3])
        coarse = self._adc(self._coarse_start + y / self._coarse_mm_per_v + noise[3:])
        self._inputs = self._map.encode_inputs(
            InputImage(fine, coarse, self._status, self._counter)
        )
        row = (t, *y, *velocity, float(self._enable), float(self._beam), float(self._status))
        self._history.append(row)
        if self._record is not None:
            self._record.write(
                f"{t:.4f},{y[0]:.5f},{y[1]:.5f},{y[2]:.5f},{velocity[0]:.4f},{velocity[1]:.4f},"
                f"{velocity[2]:.4f},{int(self._enable)},{int(self._beam)},{self._status}\n"
            )

    def _adc(self, volts: np.ndarray) -> np.ndarray:
        """Volts quantised to the ADC's nearest code, clipped to its range."""
        codes = np.clip(np.rint(volts / self._lsb_v), -self._code_max, self._code_max - 1)
        return codes * self._lsb_v

    # --- server thread --------------------------------------------------------------------

    async def _serve(self) -> None:
        m = self._map
        device = SimDevice(
            id=self._map.drive.unit_id,
            simdata=(
                [SimData(m.coil_start, values=[False, False], datatype=DataType.BITS)],
                [SimData(0, values=[False], datatype=DataType.BITS)],  # no discrete inputs
                [SimData(m.holding_start, values=list(self._holding), datatype=DataType.REGISTERS)],
                [SimData(m.input_start, count=m.input_count, datatype=DataType.REGISTERS)],
            ),
            action=self._on_access,
        )
        server = ModbusTcpServer(device, address=(self.host, self._requested_port))
        try:
            await server.serve_forever(background=True)
        except RuntimeError as exc:
            self._start_error = str(exc)
            self._ready.set()
            return
        self._server, self._loop = server, asyncio.get_running_loop()
        request_realtime_priority(DEVICE_PRIORITY)
        self._port = server.transport.sockets[0].getsockname()[1]
        self._ready.set()
        await server.serving

    async def _on_access(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> None:
        """pymodbus's hook on every access: serve the inputs, take the commands."""
        now = self.time_s()
        with self._lock:
            if function_code == _READ_INPUTS:
                registers[: len(self._inputs)] = self._inputs
            elif function_code in _WRITE_HOLDING and set_values:
                self._take_holding(now, address, [int(v) for v in set_values])
            elif function_code in _WRITE_COILS and set_values:
                self._take_coils(now, address, [bool(v) for v in set_values])

    def _take_holding(self, now: float, address: int, values: list[int]) -> None:
        """A write of holding registers: the request enters the delay FIFO."""
        offset = address - self._map.holding_start
        words = list(self._holding)
        words[offset : offset + len(values)] = values
        _, previous = self._map.decode_holding(self._holding)
        velocity, heartbeat = self._map.decode_holding(words)
        self._holding = words
        if heartbeat != previous:
            self._heartbeat_t = now
        self._fifo.append((now + self._delay_s, velocity))

    def _take_coils(self, now: float, address: int, values: list[bool]) -> None:
        """A write of coils: a rising enable clears the watchdog and arms (unless e-stop)."""
        drive = self._map.drive
        for bit, value in enumerate(values, start=address):
            if bit == drive.coil_beam_permit:
                self._beam = value
            elif bit == drive.coil_enable:
                if value and not self._enable:
                    self._tripped, self._heartbeat_t = False, now
                    self._armed = not self._estop
                self._enable = value
