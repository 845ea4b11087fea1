"""The simulated drive, the trajectory sources and the hardware factory."""

import asyncio

import numpy as np
import pytest

from control_core.plants import make_couch_model
from control_core.profile import AXES, PLANT_MODELS, with_changes
from control_core.signals.csv_trajectory import TrajectoryError
from control_core.signals.scenarios import builtin_scenario
from control_core.signals.trajectory import Trajectory
from server.hardware.base import DriveCommand, HardwareError
from server.hardware.factory import DEFAULT_SOURCE, make_drive, make_source
from server.hardware.sim_drive import SimDrive
from server.hardware.sources import TrajectorySource, builtin_source, file_source
from server.profiles import load_profile

PROFILE = load_profile()
TS = PROFILE.ts_s
DRIVE_DELAY = PROFILE.samples(PROFILE.simulation.drive_delay_s + PROFILE.simulation.extra_lag_s)
TRACKER_DELAY = PROFILE.samples(PROFILE.simulation.tracker_delay_s)


def with_simulation(**changes):
    """The default profile with some ``simulation`` fields changed."""
    simulation = with_changes(PROFILE.simulation, "test", **changes)
    return PROFILE.model_copy(update={"simulation": simulation})


def command(volts, enable=True, beam_permit=True):
    return DriveCommand(np.asarray(volts, dtype=float), enable, beam_permit)


async def active_drive(plant=None, seed=0, profile=PROFILE):
    drive = SimDrive(profile, plant, seed)
    await drive.configure()
    await drive.activate()
    return drive


def constant_request(measured_mm):
    return np.array([1.8, -1.9, 1.6])


def proportional(measured_mm):
    return np.clip(0.5 * (np.array([10.0, -10.0, 5.0]) - measured_mm), -2.0, 2.0)


def by_hand(plant, seed, n, control):
    """The plants of control_core stepped as run_simulation does, with the delay FIFO."""
    rng = np.random.default_rng(seed)
    plants = [make_couch_model(plant, PROFILE, axis, rng) for axis in AXES]
    in_flight = [np.zeros(3)] * DRIVE_DELAY
    measured = np.array([p.read() for p in plants])
    readings, true = [], []
    for _ in range(n):
        readings.append(measured)
        true.append([p.position_mm for p in plants])
        in_flight.append(control(measured))
        acting = in_flight.pop(0)
        measured = np.array([p.step(v) for p, v in zip(plants, acting, strict=True)])
    return np.array(readings), np.array(true)


async def drive_loop(plant, seed, n, control):
    drive = await active_drive(plant, seed)
    readings, true = [], []
    for k in range(n):
        reading = await drive.read(k * TS)
        readings.append(reading.position_mm)
        true.append(drive.position_true_mm)
        await drive.write(command(control(reading.position_mm)), k * TS)
    return np.array(readings), np.array(true)


@pytest.mark.parametrize("plant", ["nonlinear", "friction", "bilinear"])
@pytest.mark.parametrize("control", [constant_request, proportional])
def test_sim_drive_reproduces_the_plants_stepped_by_hand(plant, control):
    expected_readings, expected_true = by_hand(plant, 3, 200, control)
    readings, true = asyncio.run(drive_loop(plant, 3, 200, control))
    np.testing.assert_allclose(readings, expected_readings, rtol=0, atol=1e-9)
    np.testing.assert_allclose(true, expected_true, rtol=0, atol=1e-9)
    assert np.abs(true[-1]).min() > 1.0  # every axis moved


def test_a_request_reaches_the_couch_after_the_simulated_delay():
    assert DRIVE_DELAY == 7  # 0.06 s drive delay + 0.08 s extra lag
    _, true = asyncio.run(drive_loop("nonlinear", 0, 12, lambda _: np.full(3, 2.0)))
    assert np.all(true[: DRIVE_DELAY + 1] == 0.0)
    assert np.all(true[DRIVE_DELAY + 1] > 0.0)


def ramp(k):
    """A velocity request that changes every tick (V)."""
    return np.array([1.5 + 0.01 * k, -1.5 - 0.01 * k, 1.7 - 0.005 * k])


async def skipping(skipped):
    """Positions and readings at tick 30 when ticks in ``skipped`` are not run."""
    drive = await active_drive(seed=5)
    held = ramp(0)
    for k in range(31):
        if k in skipped:
            continue
        reading = await drive.read(k * TS)
        held = ramp(k)
        await drive.write(command(held), k * TS)
    return drive.position_true_mm, reading.position_mm


async def every_tick_holding(skipped):
    """The same run with every tick run, repeating the last request over ``skipped``."""
    drive = await active_drive(seed=5)
    held = ramp(0)
    for k in range(31):
        reading = await drive.read(k * TS)
        if k not in skipped:
            held = ramp(k)
        await drive.write(command(held), k * TS)
    return drive.position_true_mm, reading.position_mm


def test_skipped_ticks_advance_the_plant_by_the_skipped_samples():
    skipped = set(range(12, 17))
    true, reading = asyncio.run(skipping(skipped))
    expected_true, expected_reading = asyncio.run(every_tick_holding(skipped))
    np.testing.assert_allclose(true, expected_true, rtol=0, atol=1e-12)
    np.testing.assert_allclose(reading, expected_reading, rtol=0, atol=1e-12)
    unskipped, _ = asyncio.run(skipping(set()))
    assert np.abs(true - unskipped).max() > 0.01


def test_a_pause_longer_than_a_second_advances_the_couch_by_one_second():
    async def run(times):
        drive = await active_drive()
        for t in times:
            await drive.read(t)
            await drive.write(command([2.0, 2.0, -2.0]), t)
        return drive.position_true_mm

    paused = asyncio.run(run([0.0, 100.0, 100.0 + TS]))
    caught_up = asyncio.run(run([0.0, 50 * TS, 51 * TS]))
    np.testing.assert_allclose(paused, caught_up, rtol=0, atol=1e-12)


def test_requests_are_clipped_to_the_interface():
    async def run():
        drive = await active_drive()
        return await drive.write(command([3.0, -5.0, 1.0]), 0.0)

    applied = asyncio.run(run())
    assert applied.ok and applied.error is None
    np.testing.assert_array_equal(applied.velocity_v, [2.0, -2.0, 1.0])
    assert applied.enable and applied.beam_permit


def test_disabled_drive_applies_v_zero_and_the_couch_coasts_to_rest():
    async def run():
        drive = await active_drive()
        for k in range(30):
            await drive.read(k * TS)
            await drive.write(command([2.0, -2.0, 2.0]), k * TS)
        moving = drive.position_true_mm
        for k in range(30, 150):
            await drive.read(k * TS)
            applied = await drive.write(command([2.0, -2.0, 2.0], enable=False), k * TS)
        settled = drive.position_true_mm
        await drive.read(160 * TS)
        return applied, moving, settled, drive.position_true_mm

    applied, moving, settled, later = asyncio.run(run())
    np.testing.assert_array_equal(applied.velocity_v, np.zeros(3))
    assert applied.ok and not applied.enable
    assert np.all(np.abs(settled) > np.abs(moving) + 5.0)  # on for the delay, then coasting
    assert np.all(np.abs(settled) < 30.0)  # not at an end stop
    assert np.abs(later - settled).max() < 1e-3  # and came to rest


@pytest.mark.parametrize("volts", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [1.0, 1.0]])
def test_a_bad_request_applies_v_zero_and_reports_it(volts):
    async def run():
        drive = await active_drive()
        return await drive.write(command(volts), 0.0)

    applied = asyncio.run(run())
    assert not applied.ok and "finite" in applied.error
    np.testing.assert_array_equal(applied.velocity_v, np.zeros(3))
    assert not applied.beam_permit


def test_read_and_write_outside_the_active_state_report_and_do_not_raise():
    async def run():
        drive = SimDrive(PROFILE)
        results = [await drive.read(0.0), await drive.write(command(np.zeros(3)), 0.0)]
        await drive.configure()
        results.append(await drive.read(0.0))
        await drive.activate()
        results.append(await drive.read(0.0))
        await drive.deactivate()
        await drive.deactivate()
        results.append(await drive.write(command(np.zeros(3)), TS))
        return drive, results

    drive, (unconfigured, write, inactive, active, after) = asyncio.run(run())
    assert not unconfigured.ok and "unconfigured" in unconfigured.error
    np.testing.assert_array_equal(unconfigured.position_mm, np.zeros(3))
    assert not write.ok and "unconfigured" in write.error
    assert not inactive.ok and "inactive" in inactive.error
    assert active.ok
    assert not after.ok and "inactive" in after.error
    assert drive.state == "inactive"


def test_lifecycle_errors_raise_hardware_error():
    async def activate_unconfigured():
        await SimDrive(PROFILE).activate()

    async def configure_active():
        drive = await active_drive()
        await drive.configure()

    for misuse in (activate_unconfigured, configure_active):
        with pytest.raises(HardwareError):
            asyncio.run(misuse())


def test_non_finite_loop_time_is_reported():
    async def run():
        drive = await active_drive()
        return await drive.read(float("nan"))

    reading = asyncio.run(run())
    assert not reading.ok and "not finite" in reading.error


def test_range_limit_is_reported_at_the_end_of_travel():
    async def run():
        drive = await active_drive()
        faults = []
        for k in range(150):
            faults.append((await drive.read(k * TS)).faults)
            await drive.write(command([0.0, 2.0, 0.0]), k * TS)
        return faults, drive.position_true_mm

    faults, true = asyncio.run(run())
    assert faults[0] == ()
    assert faults[-1] == ("range_limit",)
    assert true[1] == PROFILE.axes["long"].range_mm[1]


def test_reactivation_takes_the_current_position_as_zero():
    async def run():
        drive = await active_drive()
        for k in range(60):
            await drive.read(k * TS)
            await drive.write(command([0.0, 2.0, 0.0]), k * TS)
        await drive.deactivate()
        await drive.activate()
        return drive.position_true_mm, await drive.read(0.0)

    true, reading = asyncio.run(run())
    np.testing.assert_array_equal(true, np.zeros(3))
    assert np.abs(reading.position_mm).max() < 0.05  # potentiometer noise and quantisation


def test_unknown_plant_names_the_choices():
    with pytest.raises(HardwareError, match="choices: " + ", ".join(PLANT_MODELS)):
        SimDrive(PROFILE, "spring")


# ---------------------------------------------------------------- sources


def synthetic(n=500, lost=()):
    """A sine on long (6 mm, period 6.2 s) over n samples, marker lost at ``lost``."""
    t = np.arange(n) * TS
    target = np.zeros((n, 3))
    target[:, 1] = 6.0 * np.sin(2 * np.pi * t / 6.2)
    valid = np.ones(n, dtype=bool)
    valid[list(lost)] = False
    return Trajectory("sine", TS, t, target, valid, np.ones(n, dtype=bool), ("long",))


def started(source):
    asyncio.run(source.start())
    return source


def test_the_sample_is_the_target_one_tracker_delay_ago():
    source = started(builtin_source("paper-bilinear", with_simulation(tracker_noise_mm=0.0)))
    assert TRACKER_DELAY == 15
    for k in range(TRACKER_DELAY):
        assert source.read(k * TS).target_mm is None
    for k in range(TRACKER_DELAY, 2000):
        expected = source.true_target_mm(k * TS - PROFILE.simulation.tracker_delay_s)
        np.testing.assert_array_equal(source.read(k * TS).target_mm, expected)
    scenario = builtin_scenario("paper-bilinear", TS, 0)
    np.testing.assert_array_equal(source.true_target_mm(100 * TS), scenario.target_mm[100])


def test_tracker_noise_is_seeded_and_only_on_moving_axes():
    source = started(builtin_source("paper-sinusoid", PROFILE, seed=2))
    again = started(builtin_source("paper-sinusoid", PROFILE, seed=2))
    times = np.arange(TRACKER_DELAY, 2000) * TS
    samples = np.array([source.read(t).target_mm for t in times])
    noise = samples - np.array([source.true_target_mm(t - TRACKER_DELAY * TS) for t in times])
    np.testing.assert_array_equal(samples, [again.read(t).target_mm for t in times[::-1]][::-1])
    assert np.all(noise[:, 0] == 0.0)  # lat does not move
    np.testing.assert_allclose(noise[:, 1:].std(axis=0), 0.1, rtol=0.1)
    np.testing.assert_array_equal(source.read(times[7]).target_mm, source.read(times[7]).target_mm)


def test_the_loop_plays_the_trace_then_fades_its_end_into_its_start():
    trajectory = synthetic()
    source = TrajectorySource(trajectory, PROFILE)
    n, blend = 500, 50
    played = np.array([source.true_target_mm(k * TS) for k in range(4 * n)])
    np.testing.assert_array_equal(played[: n - blend], trajectory.target_mm[: n - blend])
    period = n - blend  # every later pass starts inside the blend
    np.testing.assert_array_equal(played[period:-period], played[2 * period :])
    step = np.abs(np.diff(played[:, 1])).max()
    trace_step = np.abs(np.diff(trajectory.target_mm[:, 1])).max()
    assert abs(trajectory.target_mm[-1, 1] - trajectory.target_mm[0, 1]) > 3.0  # naive jump
    assert step < 2.0 * trace_step
    assert np.all(played[:, [0, 2]] == 0.0)


def test_marker_loss_gives_no_sample_on_every_pass():
    lost = range(100, 110)
    source = started(TrajectorySource(synthetic(lost=lost), with_simulation(tracker_noise_mm=0.0)))
    period = 450
    for lap in range(3):
        seen = [
            source.read((j + TRACKER_DELAY + lap * period) * TS).target_mm is not None
            for j in range(90, 120)
        ]
        assert seen == [not 100 <= j < 110 for j in range(90, 120)]


def test_a_blended_sample_is_lost_if_either_of_its_samples_is():
    source = started(TrajectorySource(synthetic(lost=[10]), with_simulation(tracker_noise_mm=0.0)))
    assert source.read((450 + 10 + TRACKER_DELAY) * TS).target_mm is None  # blends 460 and 10
    assert source.read((450 + 11 + TRACKER_DELAY) * TS).target_mm is not None


def test_no_sample_before_start_or_after_stop():
    source = builtin_source("paper-bilinear", PROFILE)
    assert source.read(10.0).target_mm is None
    asyncio.run(source.start())
    assert source.read(10.0).target_mm is not None
    asyncio.run(source.stop())
    asyncio.run(source.stop())
    assert source.read(10.0).target_mm is None


def test_file_source_plays_the_csv(tmp_path):
    path = tmp_path / "trace.csv"
    rows = "\n".join(f"{k / 10:.1f},{k / 2:g},{int(k != 20)}" for k in range(51))
    path.write_text(f"# 10 Hz ramp on long\nt,long,valid\n{rows}\n", encoding="utf-8")
    source = started(file_source(path, with_simulation(tracker_noise_mm=0.0)))
    assert source.name == f"file:{path}"
    assert source.trajectory.moving_axes == ("long",)
    t = 1.0 + PROFILE.simulation.tracker_delay_s
    np.testing.assert_allclose(source.read(t).target_mm, [0.0, 5.0, 0.0], atol=1e-12)
    assert source.read(2.0 + PROFILE.simulation.tracker_delay_s).target_mm is None


def test_a_bad_csv_raises_trajectory_error_naming_the_line(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("t,long\n0.0,1.0\n0.1,abc\n", encoding="utf-8")
    with pytest.raises(TrajectoryError) as caught:
        file_source(path, PROFILE)
    assert (caught.value.line, caught.value.field) == (3, "long")
    assert str(caught.value).startswith(f"{path}:3: long:")


def test_an_unreadable_file_names_the_path(tmp_path):
    missing = tmp_path / "missing.csv"
    with pytest.raises(HardwareError, match=str(missing)):
        file_source(missing, PROFILE)


def test_unknown_builtin_source_lists_the_known_names():
    with pytest.raises(HardwareError, match="known: paper-sinusoid, paper-bilinear"):
        builtin_source("paper-circle", PROFILE)


def test_a_source_at_another_sample_time_is_refused():
    with pytest.raises(HardwareError, match="sampled at 0.05 s"):
        TrajectorySource(builtin_scenario("paper-bilinear", 0.05), PROFILE)


# ---------------------------------------------------------------- factory


def test_factory_makes_the_simulated_drive():
    default = make_drive("sim", PROFILE)
    linear = make_drive("sim:linear", PROFILE)
    assert (default.name, default.plant) == ("sim", PROFILE.simulation.plant)
    assert (linear.name, linear.plant) == ("sim:linear", "linear")


def test_factory_makes_the_sources(tmp_path):
    path = tmp_path / "trace.csv"
    path.write_text("t,vert\n" + "".join(f"{k / 5},{k}\n" for k in range(6)), encoding="utf-8")
    assert make_source(DEFAULT_SOURCE, PROFILE).name == "builtin:paper-sinusoid"
    assert make_source(f"file:{path}", PROFILE).trajectory.moving_axes == ("vert",)


@pytest.mark.parametrize("spec", ["simulated", "sim:", "tcp://host:5020", ""])
def test_unknown_drive_spec_names_the_accepted_forms(spec):
    with pytest.raises(HardwareError, match="accepted forms: sim, sim:PLANT .* modbus://HOST:PORT"):
        make_drive(spec, PROFILE)


@pytest.mark.parametrize("spec", ["paper-sinusoid", "builtin", "file:", "udp://host:1"])
def test_unknown_source_spec_names_the_accepted_forms(spec):
    with pytest.raises(HardwareError, match="accepted forms: builtin:NAME, file:PATH.csv, igtl://"):
        make_source(spec, PROFILE)


def test_unknown_plant_in_a_drive_spec_names_the_choices():
    with pytest.raises(HardwareError, match="choices: linear, linear-dz"):
        make_drive("sim:spring", PROFILE)


def test_factory_makes_the_modbus_drive_and_names_its_form():
    drive = make_drive("modbus://127.0.0.1:5020", PROFILE)
    assert (drive.name, drive.host, drive.port, drive.state) == (
        "modbus://127.0.0.1:5020",
        "127.0.0.1",
        5020,
        "unconfigured",
    )
    for spec in ("modbus://", "modbus://host", "modbus://host:0", "modbus:host:502"):
        with pytest.raises(HardwareError, match="expected modbus://HOST:PORT"):
            make_drive(spec, PROFILE)
