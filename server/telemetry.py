"""Telemetry fan-out: every tick's record, as one JSON frame, to each websocket client.

The loop thread only schedules one callback per tick on the HTTP event loop (and none while
no client listens); the frame is built there once and offered to every client's own bounded
queue. A slow or stuck client loses its own frames (counted), never anyone else's, and never
holds up the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field

from control_core.profile import AXES
from control_core.reliability import hold_reason_of
from server.control_loop import TickRecord
from server.log_format import log_header

CLIENT_QUEUE_FRAMES = 100
"""Frames (2 s at 50 Hz) a client may fall behind before it loses frames."""

_HEADER = log_header()


def finite_or_none(value: float | None) -> float | None:
    """A number for JSON: NaN (unknown, e.g. while the marker is lost) becomes None."""
    return None if value is None or math.isnan(value) else value


def frame_of(record: TickRecord) -> dict:
    """The telemetry frame of one tick: the session-log columns (NaN → null) plus the tick
    number, enable state, latched fault codes, and per axis the predictor, its running error
    and why the reliability rule holds the axis (null while it compensates)."""
    frame: dict = {name: finite_or_none(v) for name, v in zip(_HEADER, record.row, strict=True)}
    for flag in ("beam_on", "compensating", "target_seen", "prediction_ok", "fault"):
        frame[flag] = bool(frame[flag])
    frame["tick"] = record.tick
    frame["enabled"] = record.enabled
    frame["faults"] = list(record.faults)
    frame["predictors"] = record.predictors
    frame["predictor_error_mm"] = {
        a: finite_or_none(v) for a, v in record.predictor_error_mm.items()
    }
    frame["hold_reasons"] = {a: hold_reason_of(frame[f"{a}_hold"]) for a in AXES}
    return frame


@dataclass(eq=False)
class TelemetryClient:
    """One subscriber: frames every ``decimate``-th tick into its own queue."""

    decimate: int
    queue: asyncio.Queue[str] = field(default_factory=lambda: asyncio.Queue(CLIENT_QUEUE_FRAMES))
    dropped: int = 0


class TelemetryHub:
    """Subscribers and the hand-over from the loop thread to the HTTP event loop."""

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clients: set[TelemetryClient] = set()
        self.frames_dropped = 0

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The HTTP server's event loop, where frames are built and queued."""
        self._loop = loop

    @property
    def clients(self) -> int:
        return len(self._clients)

    def publish(self, record: TickRecord) -> None:
        """Loop-thread sink: schedule the fan-out of one tick (nothing when no one listens)."""
        loop = self._loop
        if loop is None or not self._clients or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the HTTP loop closed after the check
            loop.call_soon_threadsafe(self._fan_out, record)

    def _fan_out(self, record: TickRecord) -> None:
        receivers = [c for c in self._clients if record.tick % c.decimate == 0]
        if not receivers:
            return
        text = json.dumps(frame_of(record), separators=(",", ":"))
        for client in receivers:
            try:
                client.queue.put_nowait(text)
            except asyncio.QueueFull:
                client.dropped += 1
                self.frames_dropped += 1

    @asynccontextmanager
    async def subscribe(self, decimate: int = 1) -> AsyncIterator[TelemetryClient]:
        """Register a client for the duration of the ``async with`` block."""
        client = TelemetryClient(decimate=max(1, decimate))
        self._clients.add(client)
        try:
            yield client
        finally:
            self._clients.discard(client)
