"""The 3D view: a real viser server on a free port, fed fixed frames."""

from __future__ import annotations

import math
import socket
import threading
import time
import urllib.request

import numpy as np
import pytest

from server.log_format import log_header
from server.profiles import load_profile
from server.scene import (
    BEAM_OFF_STYLE,
    BEAM_ON_STYLE,
    CouchScene,
    Frame,
    frame_from_row,
    readout_markdown,
)

COUCH_MM = (3.0, -12.0, 4.5)
TARGET_MM = (-2.0, 10.0, -4.0)
BEAM_ON = Frame(COUCH_MM, TARGET_MM, beam_on=True, compensating=True)


class Feed:
    """A thread-safe ``latest`` callable returning whatever frame was set last."""

    def __init__(self, frame: Frame | None) -> None:
        self._lock = threading.Lock()
        self._frame = frame

    def set(self, frame: Frame | None) -> None:
        with self._lock:
            self._frame = frame

    def __call__(self) -> Frame | None:
        with self._lock:
            return self._frame


def _wait_for(predicate, timeout_s: float = 2.0) -> None:
    end = time.perf_counter() + timeout_s
    while not predicate():
        assert time.perf_counter() < end, "timed out"
        time.sleep(0.01)


def _settle(scene: CouchScene) -> None:
    """Wait for two more updates, so the last frame set has been shown."""
    n = scene.frames_sent
    _wait_for(lambda: scene.frames_sent >= n + 2)


@pytest.fixture(scope="module")
def profile():
    return load_profile()


@pytest.fixture
def running(profile):
    feed = Feed(BEAM_ON)
    scene = CouchScene(profile, port=0, rate_hz=25.0)
    scene.start(feed)
    yield scene, feed
    scene.stop()


def test_serves_client_and_updates_at_rate(running):
    scene, _ = running
    assert scene.port > 0
    with urllib.request.urlopen(f"http://127.0.0.1:{scene.port}/", timeout=5) as r:
        assert r.status == 200
        assert b"<html" in r.read().lower()
    n0 = scene.frames_sent
    time.sleep(0.5)
    sent = scene.frames_sent - n0
    assert 5 <= sent <= 20


def test_handles_follow_the_frame(running, profile):
    scene, _ = running
    _settle(scene)
    h = scene.handles
    couch_m = np.array(COUCH_MM) / 1000
    top_z_m = -profile.table.top_below_isocentre_mm / 1000
    box_centre_z_m = top_z_m - profile.table.thickness_mm / 2 / 1000
    np.testing.assert_allclose(h.table.position, couch_m + (0, 0, box_centre_z_m), atol=1e-9)
    np.testing.assert_allclose(h.couch_marker.position, couch_m + (0, 0, top_z_m), atol=1e-9)
    target_m = (np.array(COUCH_MM) + TARGET_MM) / 1000
    np.testing.assert_allclose(h.target.position, target_m, atol=1e-9)
    np.testing.assert_allclose(h.residual.points, [[(0, 0, 0), target_m]], atol=1e-6)
    assert h.target.visible and h.residual.visible
    assert "+1.00 | -2.00 | +0.50" in h.readout.content


def test_beam_and_lost_target_switch_the_view(running):
    scene, feed = running
    h = scene.handles
    _settle(scene)
    assert (h.beam.color, h.beam.opacity) == BEAM_ON_STYLE
    assert h.label.text == "beam ON"
    feed.set(Frame(COUCH_MM, None, beam_on=False, compensating=False))
    _settle(scene)
    assert (h.beam.color, h.beam.opacity) == BEAM_OFF_STYLE
    assert h.label.text == "beam OFF"
    assert not h.target.visible and not h.residual.visible
    assert "lost" in h.readout.content and "not compensating" in h.readout.content


def test_table_top_dimensions_come_from_the_profile(profile):
    table = profile.table.model_copy(
        update={"width_mm": 600.0, "length_mm": 2200.0, "thickness_mm": 80.0}
    )
    scene = CouchScene(profile.model_copy(update={"table": table}), port=0)
    scene.start(lambda: None)
    try:
        np.testing.assert_allclose(scene.handles.table.dimensions, (0.6, 2.2, 0.08))
    finally:
        scene.stop()


def test_no_frame_yet_sends_nothing(profile):
    scene = CouchScene(profile, port=0, rate_hz=50.0)
    scene.start(lambda: None)
    try:
        time.sleep(0.1)
        assert scene.frames_sent == 0
        assert scene.handles.label.text == "beam OFF"
    finally:
        scene.stop()


def test_stop_is_idempotent_and_frees_the_port(profile):
    scene = CouchScene(profile, port=0)
    scene.stop()  # never started: nothing to do
    scene.start(Feed(BEAM_ON))
    port = scene.port
    scene.stop()
    scene.stop()
    n = scene.frames_sent
    time.sleep(0.1)
    assert scene.frames_sent == n
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen()
    with pytest.raises(RuntimeError):
        _ = scene.port


def test_start_twice_is_refused(running):
    scene, feed = running
    with pytest.raises(RuntimeError):
        scene.start(feed)


def test_frame_from_row():
    header = log_header()
    values = dict.fromkeys(header, 0.0)
    values.update(beam_on=1.0, compensating=0.0)
    for axis, couch, target in zip(("lat", "long", "vert"), COUCH_MM, TARGET_MM, strict=True):
        values[f"{axis}_couch_mm"] = couch
        values[f"{axis}_target_mm"] = target
        values[f"{axis}_error_mm"] = 99.0  # not read: the scene computes target + couch
    row = tuple(values[name] for name in header)
    assert frame_from_row(header, row) == Frame(COUCH_MM, TARGET_MM, True, False)

    values.update({f"{axis}_target_mm": math.nan for axis in ("lat", "long", "vert")})
    lost = frame_from_row(header, tuple(values[name] for name in header))
    assert lost.target_mm is None
    assert lost.couch_mm == COUCH_MM


def test_readout_names_profile_and_residual():
    text = readout_markdown("p1", BEAM_ON)
    assert "`p1`" in text and "beam **ON**" in text
    assert "+1.00 | -2.00 | +0.50" in text
