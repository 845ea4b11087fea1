"""The Modbus TCP drive against the drive emulator over loopback: the real driver code, a real
socket (server.hardware.modbus_drive)."""

import asyncio
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymodbus.client import AsyncModbusTcpClient

from control_core.profile import AXES, with_changes
from server.drive_emulator import HISTORY_COLUMNS, DriveEmulator
from server.hardware.base import DriveCommand, HardwareError
from server.hardware.modbus_drive import ModbusDrive
from server.hardware.register_map import RegisterMap
from server.profiles import load_profile
from tests.serve_process import free_port

PROFILE = load_profile()


def with_drive(profile=PROFILE, **changes):
    return profile.model_copy(update={"drive": with_changes(profile.drive, "test", **changes)})


# Where timing is not under test: the longest exchange timeout and a long watchdog, so that a
# loaded machine does not turn a slow exchange into a fault.
RELAXED = with_drive(timeout_s=0.02, watchdog_s=1.0)
TS = PROFILE.ts_s
POSITION = slice(1, 4)  # lat_mm, long_mm, vert_mm in the emulator's history
FINE_MM_PER_V = np.array([PROFILE.axes[a].fine_mm_per_v for a in AXES])
LSB_V = 2 * PROFILE.potentiometer.adc_full_scale_v / 2**PROFILE.potentiometer.adc_bits
NOISE_MM = PROFILE.potentiometer.noise_v * FINE_MM_PER_V
assert HISTORY_COLUMNS[POSITION] == ("lat_mm", "long_mm", "vert_mm")


def command(volts=(0.0, 0.0, 0.0), enable=True, beam_permit=False):
    return DriveCommand(np.asarray(volts, dtype=float), enable, beam_permit)


@pytest.fixture
def emulator():
    em = DriveEmulator(RELAXED, plant="linear")
    em.start()
    yield em
    em.stop()


async def active(port, profile=RELAXED):
    drive = ModbusDrive(profile, "127.0.0.1", port)
    await drive.configure()
    await drive.activate()
    return drive


async def ticks(drive, cmd, seconds):
    """Read and write at 50 Hz for ``seconds``; returns the last reading."""
    start = time.perf_counter()
    k = 0
    while True:
        reading = await drive.read(k * TS)
        await drive.write(cmd, k * TS)
        k += 1
        if k * TS >= seconds:
            return reading
        await asyncio.sleep(max(0.0, start + k * TS - time.perf_counter()))


async def until(drive, predicate, timeout_s=3.0):
    """Read at 50 Hz (with idle writes) until ``predicate(reading)``; returns that reading."""
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        reading = await drive.read(0.0)
        if predicate(reading):
            return reading
        await drive.write(command(enable=False), 0.0)
        await asyncio.sleep(TS)
    raise AssertionError("condition not reached")


def test_lifecycle(emulator):
    async def check():
        drive = ModbusDrive(RELAXED, "127.0.0.1", emulator.port)
        assert (drive.name, drive.state) == (f"modbus://127.0.0.1:{emulator.port}", "unconfigured")
        assert not (await drive.read(0.0)).ok
        with pytest.raises(HardwareError, match="needs configure"):
            await drive.activate()
        await drive.configure()
        assert drive.state == "inactive"
        assert not (await drive.write(command(), 0.0)).ok
        await drive.activate()
        assert drive.state == "active"
        with pytest.raises(HardwareError, match="deactivate first"):
            await drive.configure()
        reading = await drive.read(0.0)
        assert reading.ok and reading.faults == ()
        assert np.all(np.abs(reading.position_mm) < 6 * NOISE_MM + LSB_V * FINE_MM_PER_V)
        assert (await drive.write(command(), 0.0)).ok
        await drive.deactivate()
        assert drive.state == "inactive"
        await drive.deactivate()  # safe twice
        assert not (await drive.read(0.0)).ok
        await drive.activate()  # reconnects
        assert (await drive.read(0.0)).ok
        await drive.deactivate()
        assert drive.exchanges > 10 and drive.failures == 0 and len(drive.exchange_ms) > 10

    asyncio.run(check())


def test_configure_names_the_address_it_cannot_reach():
    port = free_port()

    async def check():
        with pytest.raises(HardwareError, match=f"127.0.0.1:{port}"):
            await ModbusDrive(PROFILE, "127.0.0.1", port).configure()

    start = time.perf_counter()
    asyncio.run(check())
    assert time.perf_counter() - start < 3.0


def test_positions_relative_to_activation_match_the_emulator(emulator):
    async def run():
        drive = await active(emulator.port)
        try:
            zero = emulator.history()[-1, POSITION]
            moving = await ticks(drive, command((1.0, -0.6, 0.4)), 0.4)
            at_rest = await ticks(drive, command(), 0.6)
            return zero, moving, at_rest
        finally:
            await drive.deactivate()

    zero, moving, at_rest = asyncio.run(run())
    truth = emulator.history()[-1, POSITION] - zero
    assert truth[0] > 4 and truth[1] < -2 and truth[2] > 1  # it moved, each axis its way
    assert moving.ok and at_rest.ok and at_rest.faults == ()
    tolerance = 6 * NOISE_MM + 2 * LSB_V * FINE_MM_PER_V
    assert np.all(np.abs(at_rest.position_mm - truth) <= tolerance)


def test_write_sends_clipped_values_a_new_heartbeat_each_time_and_the_coils(emulator):
    drive_map = RegisterMap(RELAXED.drive)

    async def run():
        drive = await active(emulator.port)
        spy = AsyncModbusTcpClient("127.0.0.1", port=emulator.port, timeout=0.5, retries=0)
        await spy.connect()

        async def holding():
            r = await spy.read_holding_registers(0, count=4, device_id=1)
            return drive_map.decode_holding(r.registers)

        async def coils():
            return (await spy.read_coils(0, count=2, device_id=1)).bits[:2]

        try:
            applied = await drive.write(command((5.0, -0.3, 0.2), beam_permit=True), 0.0)
            assert applied.ok and applied.enable and applied.beam_permit
            np.testing.assert_allclose(applied.velocity_v, [2.0, -0.3, 0.2])
            sent, beat = await holding()
            np.testing.assert_allclose(sent, [2.0, -0.3, 0.2])
            assert await coils() == [True, True]
            beats = [beat]
            for _ in range(3):
                await drive.write(command((0.1234, 0.0, 0.0)), 0.0)
                velocity, beat = await holding()
                beats.append(beat)
            assert velocity[0] == 0.123  # rounded to the millivolt
            assert len(set(beats)) == 4
            assert await coils() == [True, False]
            off = await drive.write(command((1.0, 1.0, 1.0), enable=False, beam_permit=True), 0.0)
            assert off.ok and not off.enable and off.beam_permit
            np.testing.assert_array_equal(off.velocity_v, 0.0)
            np.testing.assert_array_equal((await holding())[0], 0.0)
            bad = await drive.write(command((np.nan, 0.0, 0.0), beam_permit=True), 0.0)
            assert not bad.ok and "finite" in bad.error and not bad.beam_permit
            np.testing.assert_array_equal(bad.velocity_v, 0.0)
            await drive.deactivate()
            assert await coils() == [False, False]
        finally:
            spy.close()
            await drive.deactivate()

    asyncio.run(run())


def test_a_lost_drive_is_counted_latched_and_found_again(emulator):
    port = emulator.port
    max_failures = RELAXED.drive.max_failures

    async def run():
        drive = await active(port)
        try:
            moved = await ticks(drive, command((1.0, 0.0, 0.0)), 0.3)
            emulator.stop()
            failures = drive.failures
            readings, durations = [], []
            for k in range(2 * max_failures):
                start = time.perf_counter()
                readings.append(await drive.read(k * TS))
                durations.append(time.perf_counter() - start)
                applied = await drive.write(command((1.0, 0.0, 0.0)), k * TS)
                assert not applied.ok
            assert drive.failures >= failures + 2 * max_failures
            assert all(not r.ok and r.error for r in readings)
            last_good = readings[0].position_mm
            assert all(np.array_equal(r.position_mm, last_good) for r in readings)
            assert np.all(np.abs(last_good - moved.position_mm) < 2.0)
            assert "drive_comm_lost" not in readings[0].faults
            assert all("drive_comm_lost" in r.faults for r in readings[max_failures:])
            assert max(durations) < 3 * RELAXED.drive.timeout_s + 0.05

            again = DriveEmulator(RELAXED, plant="linear", port=port)
            again.start()
            try:
                found = await until(drive, lambda r: r.ok)
                assert "drive_comm_lost" in found.faults  # until the loop stops asking
                held = await drive.write(command((1.0, 0.0, 0.0)), 0.0)
                assert not held.enable and not held.beam_permit
                np.testing.assert_array_equal(held.velocity_v, 0.0)
                await drive.read(0.0)
                assert (await drive.write(command(enable=False), 0.0)).ok
                assert (await drive.read(0.0)).faults == ()
                assert (await drive.write(command((1.0, 0.0, 0.0)), 0.0)).enable  # re-armed
            finally:
                await drive.deactivate()
                again.stop()
        finally:
            await drive.deactivate()

    asyncio.run(run())


class Blackhole:
    """A TCP proxy to the drive that can go silent (a pulled cable, a hung drive)."""

    def __init__(self, port):
        self.target = port
        self.silent = False
        self.server = None

    async def start(self):
        self.server = await asyncio.start_server(self._connection, "127.0.0.1", 0)
        return self.server.sockets[0].getsockname()[1]

    async def close(self):
        self.server.close()
        await self.server.wait_closed()

    async def _connection(self, client_r, client_w):
        drive_r, drive_w = await asyncio.open_connection("127.0.0.1", self.target)
        await asyncio.gather(self._pipe(client_r, drive_w), self._pipe(drive_r, client_w))

    async def _pipe(self, reader, writer):
        try:
            while data := await reader.read(1024):
                if not self.silent:
                    writer.write(data)
        except ConnectionError:
            pass
        finally:
            writer.close()


def test_a_silent_drive_costs_each_exchange_no_more_than_its_timeout(emulator):
    timeout_s = PROFILE.drive.timeout_s

    async def run():
        proxy = Blackhole(emulator.port)
        drive = await active(await proxy.start(), PROFILE)
        try:
            proxy.silent = True
            durations, readings = [], []
            for k in range(8):
                start = time.perf_counter()
                readings.append(await drive.read(k * TS))
                await drive.write(command(), k * TS)
                durations.append(time.perf_counter() - start)
            assert not any(r.ok for r in readings)
            assert "drive_comm_lost" in readings[-1].faults
            # A read and a write: two exchanges, each bounded by the timeout (loosely).
            assert np.median(durations) < 2 * timeout_s + 0.01
            assert max(durations) < 3 * (2 * timeout_s) + 0.1
            proxy.silent = False
            assert (await until(drive, lambda r: r.ok)).ok
        finally:
            await drive.deactivate()
            await proxy.close()

    asyncio.run(run())


def test_the_drives_own_faults_surface_in_the_readings():
    narrow = RELAXED.axes["lat"].model_copy(update={"range_mm": (-2.0, 2.0)})
    profile = RELAXED.model_copy(update={"axes": {**RELAXED.axes, "lat": narrow}})
    quick_watchdog = with_drive(profile, timeout_s=0.02, watchdog_s=0.1)
    emulator = DriveEmulator(quick_watchdog, plant="linear")
    emulator.start()

    async def run():
        drive = await active(emulator.port, quick_watchdog)
        try:
            await ticks(drive, command(), 0.1)
            assert (await drive.write(command(), 0.0)).enable  # then no heartbeat
            await asyncio.sleep(0.2)
            assert "drive_watchdog" in (await drive.read(0.0)).faults
            await drive.write(command(enable=False), 0.0)
            assert "drive_watchdog" not in (await drive.read(0.0)).faults  # not asking: idle
            await ticks(drive, command(), 0.1)  # a rising enable re-arms it
            assert (await drive.read(0.0)).faults == ()

            emulator.press_estop()
            assert "estop" in (await until(drive, lambda r: "estop" in r.faults)).faults
            emulator.release_estop()
            await until(drive, lambda r: r.faults == ())

            await ticks(drive, command(enable=False), 0.05)
            at_limit = await ticks(drive, command((2.0, 0.0, 0.0)), 0.5)
            assert "range_limit" in at_limit.faults
        finally:
            await drive.deactivate()

    try:
        asyncio.run(run())
    finally:
        emulator.stop()


def test_a_coarse_potentiometer_that_disagrees_is_a_drive_error(emulator):
    lat = RELAXED.axes["lat"]
    wrong = lat.model_copy(update={"coarse_mm_per_v": 2 * lat.coarse_mm_per_v})
    misread = RELAXED.model_copy(update={"axes": {**RELAXED.axes, "lat": wrong}})

    async def run():
        drive = await active(emulator.port, misread)
        try:
            assert "drive_error" not in (await drive.read(0.0)).faults
            return await ticks(drive, command((1.5, 0.0, 0.0)), 0.5)
        finally:
            await drive.deactivate()

    reading = asyncio.run(run())
    assert reading.ok and "drive_error" in reading.faults


def test_emulate_drive_command_serves_presses_the_estop_on_sigusr1_and_exits_on_sigterm():
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "emulate-drive", "--port", "0", "--plant", "linear"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        match = re.search(r"modbus://127\.0\.0\.1:(\d+) .*kill -USR1 (\d+)", line)
        assert match, line
        port, pid = int(match[1]), int(match[2])
        assert pid == proc.pid

        async def run():
            drive = await active(port, PROFILE)
            try:
                assert "estop" not in (await drive.read(0.0)).faults
                os.kill(proc.pid, signal.SIGUSR1)
                await until(drive, lambda r: "estop" in r.faults)
                os.kill(proc.pid, signal.SIGUSR2)
                await until(drive, lambda r: r.ok and "estop" not in r.faults)
            finally:
                await drive.deactivate()

        asyncio.run(run())
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
