"""The couch drive over Modbus TCP (``--drive modbus://HOST:PORT``): an asyncio pymodbus client
speaking DESIGN.md's register map (``server.hardware.register_map``), addresses and scaling
from the profile's ``drive`` section.

Per tick the loop makes two exchanges, each bounded by ``drive.timeout_s`` with no retry:
``read()`` reads the whole input block in one request, ``write()`` writes the three velocity
requests and the heartbeat in one request. The two coils (enable, beam permit) are written in
one request only when they change, after any failed exchange, and every ``COIL_REFRESH_TICKS``
writes: a third exchange every tick would make the worst case of a slow drive three timeouts,
more than a tick, for a level that rarely changes (the heartbeat, not the enable coil, is what
proves the controller alive).

Failures. A failed, timed-out or impossible (not connected) exchange returns ``ok=False``
(``read()`` with the last good position) and is counted; ``drive.max_failures`` failed exchanges
in a row latch ``drive_comm_lost``, reported in every reading until the loop has asked for the
enable off once (the operator's re-arm); meanwhile writes send enable and beam permit off and
no motion, so a reconnection alone never restarts the couch. A lost connection is re-made in
the background (``_reconnect``: attempts bounded by the timeout, backoff from
``RECONNECT_DELAY_S`` to ``RECONNECT_MAX_S``); no tick waits for it.

Faults from the drive's status register: ``estop`` and ``range_limit`` whenever set; the
watchdog bit (latched in the drive until a rising enable) as ``drive_watchdog`` once per
arming: from this drive's rising enable until the first read that shows the trip, even if a
failed exchange or the ramp to rest came in between (the loop latches it). After that the bit
is not reported again, so that the operator's re-arm can send the rising enable that clears
it; a drive that tripped while idle is not a fault. A fine
and coarse potentiometer disagreeing by more than ``drive.coarse_tolerance_mm`` is
``drive_error``.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Awaitable, Callable

import numpy as np
from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusException
from pymodbus.pdu import ModbusPDU

from control_core.profile import AXES, Profile
from server.hardware.base import (
    AppliedCommand,
    DriveCommand,
    DriveReading,
    DriveState,
    HardwareError,
    zeros,
)
from server.hardware.register_map import InputImage, RegisterMap, status_flags

CONNECT_TIMEOUT_S = 2.0
"""How long ``configure()`` / ``activate()`` keep trying to connect and read (s)."""
CONNECT_RETRY_S = 0.2
ZERO_READS = 4
"""Reads averaged into the zero reference at ``activate()``."""
COIL_REFRESH_TICKS = 25
"""Unchanged coils are rewritten every this many writes (0.5 s at 50 Hz)."""
RECONNECT_DELAY_S = 0.05
RECONNECT_MAX_S = 1.0
EXCHANGE_HISTORY = 1000
"""Length of the ``exchange_ms`` ring buffer."""


class ModbusDrive:
    """A couch drive's analog I/O front end on Modbus TCP.

    Parameters
    ----------
    profile : Profile
        Interface range, potentiometer scaling (``axes``) and the ``drive`` map.
    host : str
        Host name or address of the drive.
    port : int
        TCP port.

    Attributes
    ----------
    exchanges, failures : int
        Exchanges the drive needed, and how many of them failed or could not be sent.
    exchange_ms : deque of float
        Durations of the recent exchanges that were sent (ms), for p50 / p99.

    Raises
    ------
    HardwareError
        A drive map whose blocks cannot be read or written in one request each.
    """

    def __init__(self, profile: Profile, host: str, port: int) -> None:
        try:
            self._map = RegisterMap(profile.drive)
        except ValueError as exc:
            raise HardwareError(f"modbus drive: {exc}") from None
        self.host, self.port = host, port
        self.name = f"modbus://{host}:{port}"
        self._drive = profile.drive
        self._fine_mm_per_v = np.array([profile.axes[a].fine_mm_per_v for a in AXES])
        self._coarse_mm_per_v = np.array([profile.axes[a].coarse_mm_per_v for a in AXES])
        self._v_min, self._v_max = profile.interface.v_min, profile.interface.v_max
        self._idle = zeros(profile)
        self._state: DriveState = "unconfigured"
        self._client: AsyncModbusTcpClient | None = None
        self._reconnect_task: asyncio.Task | None = None
        self._zero_fine = np.zeros(3)
        self._zero_coarse = np.zeros(3)
        self._last_good = np.zeros(3)
        self._heartbeat = 0
        self._coils: tuple[bool, bool] | None = None  # as last written; None: unknown
        self._coil_age = 0
        self._enable_sent = False
        self._watchdog_reportable = False  # armed by our rising enable, trip not yet reported
        self._in_a_row = 0
        self._lost = False
        self.exchanges = 0
        self.failures = 0
        self.exchange_ms: deque[float] = deque(maxlen=EXCHANGE_HISTORY)

    @property
    def state(self) -> DriveState:
        """Lifecycle state: unconfigured, inactive or active."""
        return self._state

    # --- lifecycle ------------------------------------------------------------------------

    async def configure(self) -> None:
        """Connect and read the inputs once (trying for ``CONNECT_TIMEOUT_S``).

        Raises
        ------
        HardwareError
            Naming ``host:port``: no connection or no answer in time; or called while active.
        """
        if self._state == "active":
            raise HardwareError(f"{self.name}: cannot configure while active; deactivate first")
        await self._good_reads(1)
        self._state = "inactive"

    async def activate(self) -> None:
        """Take the mean of ``ZERO_READS`` readings as the zero of both potentiometers.

        Reconnects first if needed; no-op when active.

        Raises
        ------
        HardwareError
            Not configured, or no connection or no answer within ``CONNECT_TIMEOUT_S``.
        """
        if self._state == "unconfigured":
            raise HardwareError(f"{self.name}: activate() needs configure() first")
        if self._state == "active":
            return
        images = await self._good_reads(ZERO_READS)
        self._zero_fine = np.mean([i.fine_v for i in images], axis=0)
        self._zero_coarse = np.mean([i.coarse_v for i in images], axis=0)
        self._last_good = np.zeros(3)
        self._coils, self._enable_sent, self._in_a_row, self._lost = None, False, 0, False
        self._watchdog_reportable = False
        self._state = "active"

    async def deactivate(self) -> None:
        """Velocity ``v_zero``, enable and beam permit off (best effort), then disconnect;
        active → inactive; safe in any state, never raises."""
        if self._client is not None and self._client.connected:
            client, unit = self._client, self._drive.unit_id
            self._heartbeat = (self._heartbeat + 1) & 0xFFFF
            words = self._map.encode_holding(self._idle, self._heartbeat)
            await self._exchange(
                lambda: client.write_registers(self._map.holding_start, words, device_id=unit),
                "write velocity",
            )
            coils = self._map.encode_coils(False, False)
            await self._exchange(
                lambda: client.write_coils(self._map.coil_start, coils, device_id=unit),
                "write coils",
            )
        self._enable_sent = self._watchdog_reportable = False
        await self._disconnect()
        if self._state == "active":
            self._state = "inactive"

    # --- per tick -------------------------------------------------------------------------

    def figures(self) -> dict[str, float | int]:
        """Exchanges, failed exchanges, and the median / p99 exchange time (ms) of the last
        ``EXCHANGE_HISTORY`` exchanges."""
        times = np.array(self.exchange_ms)
        return {
            "exchanges": self.exchanges,
            "failures": self.failures,
            "exchange_p50_ms": float(np.median(times)) if times.size else 0.0,
            "exchange_p99_ms": float(np.percentile(times, 99)) if times.size else 0.0,
        }

    async def read(self, t_s: float) -> DriveReading:
        """Fine-potentiometer position relative to activation (mm) and the drive's faults;
        one exchange, never raises. ``t_s`` is not used: the drive keeps its own time."""
        if self._state != "active":
            return DriveReading(
                self._last_good.copy(), ok=False, error=f"{self.name}: not active ({self._state})"
            )
        image = await self._read_inputs()
        if isinstance(image, str):
            faults = ("drive_comm_lost",) if self._lost else ()
            return DriveReading(self._last_good.copy(), ok=False, error=image, faults=faults)
        fine_mm = (image.fine_v - self._zero_fine) * self._fine_mm_per_v
        coarse_mm = (image.coarse_v - self._zero_coarse) * self._coarse_mm_per_v
        self._last_good = fine_mm
        return DriveReading(fine_mm.copy(), faults=self._faults(image, fine_mm, coarse_mm))

    async def write(self, command: DriveCommand, t_s: float) -> AppliedCommand:
        """Send one tick's command (velocity requests and heartbeat; the coils when due);
        never raises.

        The velocity is clipped to ``[v_min, v_max]`` and is ``v_zero`` while the enable is off;
        while ``drive_comm_lost`` is latched the enable and beam permit are sent off. A request
        that is not three finite numbers sends ``v_zero`` with the beam permit off and returns
        ``ok=False``. The returned velocity is what the registers carry (rounded to counts).
        """
        if self._state != "active":
            error = f"{self.name}: not active ({self._state})"
            return AppliedCommand(self._idle.copy(), False, False, ok=False, error=error)
        velocity = np.asarray(command.velocity_v, dtype=float)
        error = None
        if velocity.shape != (3,) or not np.isfinite(velocity).all():
            error = f"{self.name}: velocity request {command.velocity_v!r} is not 3 finite volts"
            velocity = self._idle
        if self._lost and not command.enable and self._in_a_row == 0:
            self._lost = False  # the loop has stopped asking for motion: the operator re-arms
        enable = bool(command.enable) and not self._lost
        beam = bool(command.beam_permit) and not self._lost and error is None
        velocity = np.clip(velocity, self._v_min, self._v_max) if enable else self._idle
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        if enable and not self._enable_sent:
            self._watchdog_reportable = True  # this rising edge re-arms the drive's watchdog
        self._enable_sent = enable
        words = self._map.encode_holding(velocity, self._heartbeat)
        sent = self._map.decode_holding(words)[0]
        client, unit = self._client, self._drive.unit_id
        result = await self._exchange(
            lambda: client.write_registers(self._map.holding_start, words, device_id=unit),
            "write velocity",
        )
        if isinstance(result, str):
            return AppliedCommand(sent, enable, beam, ok=False, error=result)
        self._coil_age += 1
        if (enable, beam) != self._coils or self._coil_age >= COIL_REFRESH_TICKS:
            coils = self._map.encode_coils(enable, beam)
            result = await self._exchange(
                lambda: client.write_coils(self._map.coil_start, coils, device_id=unit),
                "write coils",
            )
            if isinstance(result, str):
                return AppliedCommand(sent, enable, beam, ok=False, error=result)
            self._coils, self._coil_age = (enable, beam), 0
        return AppliedCommand(sent, enable, beam, ok=error is None, error=error)

    # --- helpers --------------------------------------------------------------------------

    def _faults(
        self, image: InputImage, fine_mm: np.ndarray, coarse_mm: np.ndarray
    ) -> tuple[str, ...]:
        flags = status_flags(image.status)
        faults = []
        if "watchdog" in flags and self._watchdog_reportable:
            faults.append("drive_watchdog")  # once per arming: the loop latches it
            self._watchdog_reportable = False
        if "range_limit" in flags:
            faults.append("range_limit")
        if "estop" in flags:
            faults.append("estop")
        if np.any(np.abs(fine_mm - coarse_mm) > self._drive.coarse_tolerance_mm):
            faults.append("drive_error")
        if self._lost:
            faults.append("drive_comm_lost")
        return tuple(faults)

    async def _read_inputs(self) -> InputImage | str:
        """One read of the input block: the decoded image, or what went wrong."""
        client, m = self._client, self._map
        response = await self._exchange(
            lambda: client.read_input_registers(
                m.input_start, count=m.input_count, device_id=self._drive.unit_id
            ),
            "read inputs",
        )
        if isinstance(response, str):
            return response
        if len(response.registers) != m.input_count:
            return self._failed(
                f"read inputs: {len(response.registers)} registers, not {m.input_count}"
            )
        return m.decode_inputs(response.registers)

    async def _exchange(
        self, request: Callable[[], Awaitable[ModbusPDU]], what: str
    ) -> ModbusPDU | str:
        """Send one request (bounded by the client's timeout): the response, or an error text."""
        self.exchanges += 1
        if self._client is None or not self._client.connected:
            self._start_reconnect()
            return self._failed(f"{what}: not connected to {self.host}:{self.port}")
        start = time.perf_counter()
        try:
            response = await request()
        except (ModbusException, OSError, TimeoutError) as exc:
            return self._failed(f"{what} failed: {exc}")
        finally:
            self.exchange_ms.append(1e3 * (time.perf_counter() - start))
        if response.isError():
            return self._failed(f"{what}: the drive answered with an exception ({response})")
        self._in_a_row = 0
        return response

    def _failed(self, error: str) -> str:
        """Count a failed exchange; latch ``drive_comm_lost`` after ``max_failures`` in a row."""
        self.failures += 1
        self._in_a_row += 1
        self._coils = None
        if self._in_a_row >= self._drive.max_failures:
            self._lost = True
        return f"{self.name}: {error}"

    async def _good_reads(self, count: int) -> list[InputImage]:
        """``count`` good reads of the inputs, connecting as needed, within
        ``CONNECT_TIMEOUT_S``.

        Raises
        ------
        HardwareError
            Not done in time; the message names ``host:port`` and the last error.
        """
        if self._client is None:
            self._client = AsyncModbusTcpClient(
                self.host,
                port=self.port,
                name=self.name,
                timeout=self._drive.timeout_s,
                retries=0,
                reconnect_delay=0,  # reconnection is ours: in the background, see _reconnect
            )
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        images: list[InputImage] = []
        error = "no connection"
        while len(images) < count:
            if time.monotonic() > deadline:
                raise HardwareError(
                    f"{self.name}: no answer from {self.host}:{self.port} within "
                    f"{CONNECT_TIMEOUT_S:g} s ({error})"
                )
            if not self._client.connected and not await self._client.connect():
                error = "cannot connect"
                await asyncio.sleep(CONNECT_RETRY_S)
                continue
            image = await self._read_inputs()
            if isinstance(image, str):
                error = image
            else:
                images.append(image)
        return images

    def _start_reconnect(self) -> None:
        if self._client is not None and (
            self._reconnect_task is None or self._reconnect_task.done()
        ):
            self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect())

    async def _reconnect(self) -> None:
        """Try to connect again, each attempt bounded by the timeout, with backoff."""
        delay = RECONNECT_DELAY_S
        while self._client is not None and not self._client.connected:
            await asyncio.sleep(delay)
            if self._client is not None:
                await self._client.connect()
            delay = min(2 * delay, RECONNECT_MAX_S)

    async def _disconnect(self) -> None:
        task, self._reconnect_task = self._reconnect_task, None
        if task is not None:
            task.cancel()
            await asyncio.wait([task])
        if self._client is not None:
            self._client.close()
            self._client = None
