"""The drive emulator against a plain pymodbus client over loopback (server.drive_emulator)."""

import asyncio
import time

import numpy as np
import pytest
from pymodbus.client import AsyncModbusTcpClient

from control_core.profile import AXES, with_changes
from server.drive_emulator import COARSE_START_V, FINE_START_V, HISTORY_COLUMNS, DriveEmulator
from server.hardware.base import HardwareError
from server.hardware.register_map import STATUS_BITS, RegisterMap, words_to_volts
from server.profiles import load_profile

PROFILE = load_profile()
MAP = RegisterMap(PROFILE.drive)
UNIT = PROFILE.drive.unit_id
DELAY_S = PROFILE.simulation.drive_delay_s + PROFILE.simulation.extra_lag_s
K_LINEAR = PROFILE.interface.max_velocity_mm_s / PROFILE.interface.rel_max  # mm/s per V
LSB_V = 2 * PROFILE.potentiometer.adc_full_scale_v / 2**PROFILE.potentiometer.adc_bits
NOISE_V = PROFILE.potentiometer.noise_v
COL = {name: i for i, name in enumerate(HISTORY_COLUMNS)}
# A long watchdog where it is not under test: a loaded machine may stall the heartbeat.
RELAXED = PROFILE.model_copy(update={"drive": with_changes(PROFILE.drive, "test", watchdog_s=1.0)})


def with_lat_range(lo, hi):
    lat = with_changes(RELAXED.axes["lat"], "test", range_mm=(lo, hi))
    return RELAXED.model_copy(update={"axes": {**RELAXED.axes, "lat": lat}})


@pytest.fixture
def emulator():
    em = DriveEmulator(RELAXED, plant="linear")
    em.start()
    yield em
    em.stop()


class Client:
    """A plain Modbus client that plays the controller: heartbeat, velocity, coils."""

    def __init__(self, port):
        self.modbus = AsyncModbusTcpClient("127.0.0.1", port=port, timeout=0.5, retries=0)
        self.heartbeat = 0
        self.velocity = np.zeros(3)
        self._beating = None

    async def __aenter__(self):
        assert await self.modbus.connect()
        return self

    async def __aexit__(self, *exc):
        await self.stop_heartbeat()
        self.modbus.close()

    async def inputs(self):
        r = await self.modbus.read_input_registers(0, count=14, device_id=UNIT)
        assert not r.isError(), r
        return MAP.decode_inputs(r.registers)

    async def send(self, velocity=None):
        """Write the velocity requests with a new heartbeat."""
        if velocity is not None:
            self.velocity = np.asarray(velocity, dtype=float)
        self.heartbeat += 1
        words = MAP.encode_holding(self.velocity, self.heartbeat)
        assert not (await self.modbus.write_registers(0, words, device_id=UNIT)).isError()

    async def coils(self, enable, beam_permit=False):
        """Write the coils and wait for the next physics step to publish the status."""
        values = MAP.encode_coils(enable, beam_permit)
        assert not (await self.modbus.write_coils(0, values, device_id=UNIT)).isError()
        await asyncio.sleep(0.005)

    async def arm(self, velocity=(0.0, 0.0, 0.0)):
        """Rising enable and a heartbeat every 20 ms from now on."""
        await self.send(velocity)
        await self.coils(False)
        await self.coils(True)
        self._beating = asyncio.create_task(self._beat())

    async def stop_heartbeat(self):
        if self._beating is not None:
            self._beating.cancel()
            await asyncio.wait([self._beating])
            self._beating = None

    async def _beat(self):
        while True:
            await asyncio.sleep(0.02)
            await self.send()


def run(coro):
    return asyncio.run(coro)


def test_the_registers_sit_at_the_design_addresses(emulator):
    async def check():
        async with Client(emulator.port) as c:
            first = await c.inputs()
            await asyncio.sleep(0.01)
            r = await c.modbus.read_input_registers(0, count=14, device_id=UNIT)
            fine = [words_to_volts(*r.registers[a : a + 2], 1e6) for a in (0, 2, 4)]
            coarse = [words_to_volts(*r.registers[a : a + 2], 1e6) for a in (6, 8, 10)]
            np.testing.assert_allclose(fine, FINE_START_V, atol=6 * NOISE_V + LSB_V)
            np.testing.assert_allclose(coarse, COARSE_START_V, atol=6 * NOISE_V + LSB_V)
            assert r.registers[13] != first.counter  # the sample counter at 13 moves
            holding = await c.modbus.read_holding_registers(0, count=4, device_id=UNIT)
            assert holding.registers == [0, 0, 0, 0]
            coils = await c.modbus.read_coils(0, count=2, device_id=UNIT)
            assert coils.bits[:2] == [False, False]
            beyond = await c.modbus.read_input_registers(0, count=15, device_id=UNIT)
            assert beyond.isError()

    run(check())


def test_the_physics_runs_at_least_at_500_hz_of_wall_time(emulator):
    async def check():
        async with Client(emulator.port) as c:
            t0, first = time.perf_counter(), (await c.inputs()).counter
            await asyncio.sleep(1.0)
            t1, last = time.perf_counter(), (await c.inputs()).counter
        return ((last - first) & 0xFFFF) / (t1 - t0)

    counted_hz = run(check())
    assert emulator.step_rate_hz >= 500
    assert emulator.update_rate_hz >= 500
    assert counted_hz >= 500


def test_a_velocity_request_moves_the_couch_as_the_plant_model_after_the_delay(emulator):
    request = np.array([1.0, 0.0, -0.5])

    async def move():
        async with Client(emulator.port) as c:
            await c.arm()
            await asyncio.sleep(0.1)
            t_request = emulator.time_s()
            await c.send(request)
            await asyncio.sleep(0.3)
            await c.send(np.zeros(3))
            await asyncio.sleep(DELAY_S + 0.6)  # the delayed stop, then ~5 time constants
            return t_request, await c.inputs()

    t_request, inputs = run(move())
    h = emulator.history()
    moving = h[:, COL["lat_v"]] == 1.0
    assert h[moving, COL["t"]][0] - t_request == pytest.approx(DELAY_S, abs=0.03)
    np.testing.assert_array_equal(h[moving, COL["vert_v"]], -0.5)
    # Linear plant from rest to rest: displacement = k * u * time the request acted.
    expected = K_LINEAR * request * moving.sum() * (h[1, 0] - h[0, 0])
    final = h[-1, [COL["lat_mm"], COL["long_mm"], COL["vert_mm"]]]
    assert expected[0] > 4
    np.testing.assert_allclose(final, expected, rtol=0.01, atol=1e-6)
    # ... and the fine potentiometers say so, from their start voltages.
    mm_per_v = np.array([PROFILE.axes[a].fine_mm_per_v for a in AXES])
    seen = (inputs.fine_v - FINE_START_V) * mm_per_v
    assert np.all(np.abs(seen - final) <= (6 * NOISE_V + LSB_V) * mm_per_v)


def test_the_watchdog_trips_when_the_heartbeat_stops_and_rearms_on_a_rising_enable():
    emulator = DriveEmulator(PROFILE, plant="linear")
    emulator.start()

    async def check():
        async with Client(emulator.port) as c:
            await asyncio.sleep(PROFILE.drive.watchdog_s + 0.02)
            # No heartbeat ever: the watchdog (status register 12, bit1) has tripped.
            assert (await c.inputs()).status == STATUS_BITS["watchdog"]
            await c.arm(velocity=(0.5, 0.0, 0.0))
            await asyncio.sleep(0.2)
            assert (await c.inputs()).status == STATUS_BITS["enabled"]
            await c.stop_heartbeat()
            t_last = emulator.time_s()
            await c.send()
            await asyncio.sleep(0.04)
            assert (await c.inputs()).status == STATUS_BITS["enabled"]
            await asyncio.sleep(0.12)
            assert (await c.inputs()).status == STATUS_BITS["watchdog"]
            await c.send()  # a heartbeat alone does not re-arm
            await asyncio.sleep(0.03)
            assert (await c.inputs()).status == STATUS_BITS["watchdog"]
            await c.coils(True)  # nor does an enable that is already on
            assert (await c.inputs()).status == STATUS_BITS["watchdog"]
            await c.coils(False)
            await c.coils(True)
            await c.send()
            await asyncio.sleep(0.01)
            assert (await c.inputs()).status == STATUS_BITS["enabled"]
            return t_last

    try:
        t_last = run(check())
    finally:
        emulator.stop()
    h = emulator.history()
    tripped = (h[:, COL["status"]].astype(int) & STATUS_BITS["watchdog"]) > 0
    after = h[:, COL["t"]] > t_last
    t_trip = h[tripped & after, COL["t"]][0]
    assert t_trip - t_last >= PROFILE.drive.watchdog_s - 0.002
    assert t_trip - t_last <= PROFILE.drive.watchdog_s + 0.05
    np.testing.assert_array_equal(h[tripped & after, COL["lat_v"]], 0.0)


def test_the_estop_latches_bit3_stops_the_couch_and_needs_a_rising_enable(emulator):
    async def check():
        async with Client(emulator.port) as c:
            await c.arm(velocity=(0.8, 0.0, 0.0))
            await asyncio.sleep(DELAY_S + 0.05)
            t_press = emulator.time_s()
            emulator.press_estop()
            await asyncio.sleep(0.05)
            assert (await c.inputs()).status == STATUS_BITS["estop"]
            await c.coils(False)
            await c.coils(True)  # no re-arm while pressed
            assert (await c.inputs()).status == STATUS_BITS["estop"]
            emulator.release_estop()
            await asyncio.sleep(0.01)
            assert (await c.inputs()).status == 0  # released, not yet armed
            await c.coils(False)
            await c.coils(True)
            assert (await c.inputs()).status == STATUS_BITS["enabled"]
            return t_press

    t_press = run(check())
    h = emulator.history()
    before = h[:, COL["t"]] < t_press - 0.01  # a step is stamped with its end, up to 1 ms late
    pressed = (h[:, COL["status"]].astype(int) & STATUS_BITS["estop"]) > 0
    assert h[before, COL["lat_v"]][-1] == 0.8
    np.testing.assert_array_equal(h[pressed, COL["lat_v"]], 0.0)


def test_the_range_limit_holds_the_axis_and_sets_bit2():
    em = DriveEmulator(with_lat_range(-3.0, 3.0), plant="linear")
    em.start()

    async def check():
        async with Client(em.port) as c:
            await c.arm(velocity=(2.0, 0.0, 0.0))
            await asyncio.sleep(DELAY_S + 0.3)
            at_limit = await c.inputs()
            await c.send((-1.0, 0.0, 0.0))
            await asyncio.sleep(DELAY_S + 0.1)
            return at_limit, await c.inputs()

    try:
        at_limit, back = run(check())
    finally:
        em.stop()
    assert at_limit.status == STATUS_BITS["enabled"] | STATUS_BITS["range_limit"]
    assert back.status == STATUS_BITS["enabled"]
    lat = em.history()[:, COL["lat_mm"]]
    assert lat.max() == 3.0
    assert lat[-1] < 2.5


def test_potentiometer_values_are_multiples_of_the_adc_step(emulator):
    async def read_many():
        async with Client(emulator.port) as c:
            return [await c.inputs() for _ in range(20)]

    volts = np.array([[*i.fine_v, *i.coarse_v] for i in run(read_many())])
    codes = volts / LSB_V
    np.testing.assert_allclose(codes, np.round(codes), atol=0.5e-6 / LSB_V + 1e-9)
    assert len(np.unique(volts[:, 0])) > 1  # with noise


def test_the_record_is_readable_while_running_and_history_matches(tmp_path):
    path = tmp_path / "record.csv"
    em = DriveEmulator(RELAXED, record_path=path)
    em.start()
    try:
        time.sleep(0.4)
        running = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    finally:
        em.stop()
    with path.open() as f:
        assert f.readline().strip() == ",".join(HISTORY_COLUMNS)
    assert running.shape[1] == len(HISTORY_COLUMNS)
    assert len(running) >= 0.2 * 50
    final = np.loadtxt(path, delimiter=",", skiprows=1)
    history = em.history()
    np.testing.assert_allclose(final[-1], history[-1], atol=1e-4)
    assert np.all(np.diff(final[:, 0]) > 0)
    em.stop()  # idempotent


def test_a_busy_port_and_bad_settings_are_refused(emulator):
    with pytest.raises(HardwareError, match=f"cannot listen on 127.0.0.1:{emulator.port}"):
        DriveEmulator(PROFILE, port=emulator.port).start()
    with pytest.raises(HardwareError, match="choices: linear"):
        DriveEmulator(PROFILE, plant="spring")
    with pytest.raises(HardwareError, match=">= 500"):
        DriveEmulator(PROFILE, rate_hz=100)
