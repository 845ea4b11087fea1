"""The OpenIGTLink source against a real pyigtl server streaming at 30 Hz on loopback."""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pyigtl
import pytest

from control_core.profile import with_changes
from server.hardware.base import HardwareError
from server.hardware.factory import make_source
from server.hardware.igtl_source import IgtlSource
from server.profiles import load_profile
from tests.rig import igtl_server
from tests.serve_process import free_port

PROFILE = load_profile()
DEVICE = PROFILE.tracker.device_name
SIGNALS = (signal.SIGINT, signal.SIGTERM)
STREAM_HZ = 30.0


def with_tracker(**changes):
    """The default profile with some ``tracker`` fields changed."""
    tracker = with_changes(PROFILE.tracker, "test", **changes)
    return PROFILE.model_copy(update={"tracker": tracker})


@dataclass(frozen=True)
class Frame:
    """What the streamer sends each tick: a TRANSFORM (rotated, so that only its translation
    column is the position) or a POSITION, stamped at ``time.time() + clock_offset_s``, or
    unstamped (timestamp 0)."""

    position_mm: tuple[float, float, float]
    kind: str = "transform"
    device: str = DEVICE
    clock_offset_s: float = 0.0
    stamped: bool = True

    def message(self) -> pyigtl.MessageBase:
        stamp = time.time() + self.clock_offset_s if self.stamped else 0.0
        if self.kind == "position":
            return pyigtl.PositionMessage(
                self.position_mm, [0.0, 0.0, 0.0, 1.0], timestamp=stamp, device_name=self.device
            )
        c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
        matrix = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        matrix[:3, 3] = self.position_mm
        return pyigtl.TransformMessage(matrix, timestamp=stamp, device_name=self.device)


class Streamer:
    """A pyigtl server sending ``frame`` at 30 Hz from a thread while a client is connected
    (nothing while ``frame`` is None)."""

    def __init__(self, port: int, frame: Frame | None = Frame((1.5, -2.25, 3.0))) -> None:
        self.frame = frame
        self._server = igtl_server(port)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stopping.wait(1.0 / STREAM_HZ):
            frame = self.frame
            if frame is not None and self._server.is_connected():
                self._server.send_message(frame.message(), wait=False)

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join()
        self._server.stop()


@contextmanager
def streaming(profile=PROFILE, frame: Frame | None = Frame((1.5, -2.25, 3.0))):
    """A streamer on a free port and a started source connected to it."""
    port = free_port()
    streamer = Streamer(port, frame)
    source = IgtlSource(profile, "127.0.0.1", port)
    asyncio.run(source.start())
    try:
        yield streamer, source
    finally:
        asyncio.run(source.stop())
        streamer.stop()


def wait_for(source: IgtlSource, position_mm, timeout_s: float = 2.0) -> list:
    """Read until the source gives ``position_mm``, fail after ``timeout_s``; the samples read."""
    samples = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        samples.append(source.read(0.0))
        target = samples[-1].target_mm
        if target is not None and np.allclose(target, position_mm, atol=1e-4):
            return samples
        time.sleep(0.005)
    pytest.fail(f"source did not give {position_mm} within {timeout_s} s")


def read_for(source: IgtlSource, duration_s: float, period_s: float = 0.005) -> list:
    """Every sample read during ``duration_s``."""
    samples = []
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        samples.append(source.read(0.0))
        time.sleep(period_s)
    return samples


def test_streamed_translation_is_read_and_held_between_messages():
    with streaming() as (_, source):
        wait_for(source, (1.5, -2.25, 3.0))
        received = source.received
        samples = read_for(source, 0.5)
        assert all(np.allclose(s.target_mm, (1.5, -2.25, 3.0), atol=1e-4) for s in samples)
        assert 10 <= source.received - received < len(samples) / 2  # held between messages
        assert source.rejected == 0
        assert 0.0 <= source.last_sample_age_s < 0.1


def test_position_messages_are_accepted():
    with streaming(frame=Frame((-4.0, 0.5, 7.25), kind="position")) as (_, source):
        wait_for(source, (-4.0, 0.5, 7.25))
        assert source.rejected == 0


def test_another_device_name_is_ignored():
    with streaming(frame=Frame((1.0, 2.0, 3.0), device="ProbeToCouch")) as (streamer, source):
        assert all(s.target_mm is None for s in read_for(source, 0.3))
        assert source.received == 0
        streamer.frame = Frame((1.0, 2.0, 3.0))
        wait_for(source, (1.0, 2.0, 3.0))


def test_device_name_comes_from_the_profile():
    profile = with_tracker(device_name="ProbeToCouch")
    with streaming(profile, Frame((1.0, 2.0, 3.0), device="ProbeToCouch")) as (_, source):
        wait_for(source, (1.0, 2.0, 3.0))


@pytest.mark.parametrize("bad", [(np.nan, 2.0, 3.0), (1.0, 10_002.0, 3.0)], ids=["nan", "10m"])
def test_non_finite_and_jumping_samples_are_rejected_and_the_last_good_one_held(bad):
    with streaming(with_tracker(silence_s=1.0), Frame((1.0, 2.0, 3.0))) as (streamer, source):
        wait_for(source, (1.0, 2.0, 3.0))
        source.read(0.0)
        streamer.frame = Frame(bad)
        samples = read_for(source, 0.3)
        assert all(np.allclose(s.target_mm, (1.0, 2.0, 3.0), atol=1e-4) for s in samples)
        assert source.rejected >= 5
        streamer.frame = Frame((1.0, 2.5, 3.0))
        samples += wait_for(source, (1.0, 2.5, 3.0))
        assert sum(s.rejected for s in samples) == source.rejected


def test_a_silent_stream_is_marker_loss():
    silence_s = PROFILE.tracker.silence_s
    with streaming() as (streamer, source):
        wait_for(source, (1.5, -2.25, 3.0))
        streamer.frame = None
        paused = time.monotonic()
        assert source.read(0.0).target_mm is not None
        while source.read(0.0).target_mm is not None:
            time.sleep(0.002)
        assert silence_s - 0.05 < time.monotonic() - paused < silence_s + 0.1
        assert source.last_sample_age_s > silence_s


def test_the_source_reconnects_when_the_server_comes_back():
    port = free_port()
    streamer = Streamer(port)
    source = IgtlSource(PROFILE, "127.0.0.1", port)
    asyncio.run(source.start())
    try:
        wait_for(source, (1.5, -2.25, 3.0))
        streamer.stop()
        time.sleep(PROFILE.tracker.silence_s + 0.05)
        assert source.read(0.0).target_mm is None
        streamer = Streamer(port, Frame((2.0, -2.0, 3.5)))
        wait_for(source, (2.0, -2.0, 3.5), timeout_s=5.0)
        assert source.reconnects >= 1
    finally:
        asyncio.run(source.stop())
        streamer.stop()


def test_the_speed_check_uses_message_timestamps():
    # silence_s = 1 s: the pause below stays shorter than the silent-connection reconnect.
    profile = with_tracker(silence_s=1.0)
    with streaming(profile, Frame((0.0, 0.0, 0.0))) as (streamer, source):
        wait_for(source, (0.0, 0.0, 0.0))
        # 100 mm within one frame, but 10 s apart by the sender's clock: 10 mm/s.
        streamer.frame = Frame((0.0, 100.0, 0.0), clock_offset_s=10.0)
        wait_for(source, (0.0, 100.0, 0.0))
        assert source.rejected == 0
        # 100 mm after a 1.5 s pause (67 mm/s), but stamped only ~0.1 s later: rejected.
        streamer.frame = None
        time.sleep(1.5)
        streamer.frame = Frame((0.0, 200.0, 0.0), clock_offset_s=10.0 - 1.4)
        samples = read_for(source, 0.2)
        assert source.rejected >= 1
        assert all(s.target_mm is None for s in samples[-10:])
        assert source.reconnects == 0


def test_without_timestamps_arrival_times_are_used():
    with streaming(frame=Frame((0.0, 0.0, 0.0), stamped=False)) as (streamer, source):
        wait_for(source, (0.0, 0.0, 0.0))
        streamer.frame = Frame((0.0, 1.0, 0.0), stamped=False)
        wait_for(source, (0.0, 1.0, 0.0))
        assert source.rejected == 0
        streamer.frame = Frame((0.0, 100.0, 0.0), stamped=False)
        read_for(source, 0.15)
        assert source.rejected >= 1


def test_start_leaves_the_signal_handlers_alone_and_stop_is_idempotent():
    before = [signal.getsignal(sig) for sig in SIGNALS]
    with streaming() as (_, source):
        wait_for(source, (1.5, -2.25, 3.0))
        assert [signal.getsignal(sig) for sig in SIGNALS] == before
    asyncio.run(source.stop())
    assert source.read(0.0).target_mm is None


def test_an_unknown_host_fails_to_start():
    source = IgtlSource(PROFILE, "no-such-host.invalid", 18944)
    with pytest.raises(HardwareError, match="igtl://no-such-host.invalid:18944: cannot resolve"):
        asyncio.run(source.start())
    asyncio.run(source.stop())


def test_factory_makes_the_source_from_its_spec():
    source = make_source("igtl://127.0.0.1:18944", PROFILE)
    assert isinstance(source, IgtlSource)
    assert (source.name, source.host, source.port) == ("igtl://127.0.0.1:18944", "127.0.0.1", 18944)


@pytest.mark.parametrize(
    "spec",
    [
        "igtl:127.0.0.1:18944",
        "igtl://127.0.0.1",
        "igtl://:18944",
        "igtl://h:0",
        "igtl://h:65536",
        "igtl://h:1/x",
        "igtl://h:１",
    ],
)
def test_a_bad_igtl_spec_names_the_accepted_form(spec):
    with pytest.raises(HardwareError, match="expected igtl://HOST:PORT"):
        make_source(spec, PROFILE)
