"""The OpenIGTLink surrogate source (``igtl://HOST:PORT``): a pyigtl client reading a tracker.

The source connects as a client to a tracker's OpenIGTLink server (e.g. PLUS) and reads the
TRANSFORM or POSITION messages named ``tracker.device_name`` (DESIGN.md, "OpenIGTLink
surrogate source"): a TRANSFORM's translation column, or a POSITION's first position, is the
target position in mm, lat, long, vert = x, y, z. Messages of other names and types are
ignored.

A pump thread takes the newest message every ``POLL_S`` and checks it: its position must be
finite, and the speed it implies from the last accepted sample must not exceed
``tracker.max_speed_mm_s``. The time between the two samples comes from the message
timestamps (the sender's clock) when both have one and they increase, else from their arrival
times plus ``ARRIVAL_JITTER_S``; so after a long gap a real large displacement is accepted.
A rejected sample is counted and not used. ``read()`` holds the last accepted sample
(the tracker streams at about 30 Hz, the loop reads at 50 Hz) until none has arrived for
``tracker.silence_s``, which is marker loss.

pyigtl 0.3.4, as read in its source and checked:

- ``OpenIGTLinkClient`` installs no signal handlers (only ``OpenIGTLinkServer`` does), so
  nothing has to be restored in the server process.
- Its thread reconnects after a socket error and retries a refused connection every 10 ms,
  but when the server closes the connection cleanly it never notices: it keeps
  ``is_connected()`` true and spins on the dead socket (a full core). So the pump replaces
  the client when a connected stream has been silent for ``max(RECONNECT_MIN_S,
  2 * tracker.silence_s)``; this also recovers a half-open connection. A server that is
  connected but sends nothing is reconnected at that interval too, which is harmless.
- Messages carry the sender's timestamp (s since 1970, 0 = none); the client keeps only the
  newest message per device name.
- It connects over IPv4 only; ``start()`` resolves the host once.
- Its POSITION decoder expects pyigtl's own layout (items of 136 bytes), so a standard
  28-byte POSITION body decodes to no position: such a message is counted as rejected.
- It prints a traceback to stderr on a socket error.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
import pyigtl

from control_core.profile import Profile
from server.hardware.base import HardwareError, SourceSample

logger = logging.getLogger(__name__)

POLL_S = 0.005
"""Period at which the pump thread takes messages from the pyigtl client (s)."""

ARRIVAL_JITTER_S = 0.02
"""Added to the time between arrivals when timestamps cannot be used (s): messages held up in
the network and arriving together must not look like a jump."""

RECONNECT_MIN_S = 0.5
"""Shortest silence of a connected stream after which the client is replaced (s)."""


@dataclass(frozen=True, slots=True)
class _Accepted:
    """An accepted sample: position (mm, (3,)), sender timestamp (s, or None), arrival
    (``time.monotonic``, s)."""

    position_mm: np.ndarray
    timestamp_s: float | None
    arrival_s: float


class IgtlSource:
    """Target positions from a tracker's OpenIGTLink stream (see the module docstring).

    Parameters
    ----------
    profile : Profile
        Its ``tracker`` section: device name, speed bound, silence that is marker loss.
    host : str
        The tracker's OpenIGTLink server (name or IPv4 address).
    port : int, 1-65535

    Attributes
    ----------
    received : int
        TRANSFORM and POSITION messages of the device name received since construction.
    rejected : int
        Of those, rejected as not finite or an implausible jump.
    reconnects : int
        Times the client was replaced after a silent connection.

    Notes
    -----
    The counters and the held sample are written only by the pump thread; ``read()`` only
    reads them (single reference reads, atomic in CPython), so it never waits for the thread.
    """

    def __init__(self, profile: Profile, host: str, port: int) -> None:
        self.name = f"igtl://{host}:{port}"
        self.host = host
        self.port = port
        self.received = 0
        self.rejected = 0
        self.reconnects = 0
        self._tracker = profile.tracker
        self._reconnect_after_s = max(RECONNECT_MIN_S, 2.0 * profile.tracker.silence_s)
        self._held: _Accepted | None = None
        self._reported_rejected = 0
        self._client: pyigtl.OpenIGTLinkClient | None = None
        self._pump: threading.Thread | None = None
        self._stopping = threading.Event()

    @property
    def last_sample_age_s(self) -> float | None:
        """Time since the newest accepted sample arrived (s); None before the first."""
        held = self._held
        return None if held is None else time.monotonic() - held.arrival_s

    async def start(self) -> None:
        """Resolve the host and start the client and the pump thread; no-op if started.

        The tracker need not be up yet: the client keeps trying to connect.

        Raises
        ------
        HardwareError
            The host name cannot be resolved to an IPv4 address.
        """
        if self._pump is not None:
            return
        address = await asyncio.to_thread(_resolve, self.name, self.host, self.port)
        self._stopping.clear()
        self._pump = threading.Thread(
            target=self._run, args=(address,), name="igtl-source", daemon=True
        )
        self._pump.start()

    async def stop(self) -> None:
        """Stop the pump thread and the client and wait for them; safe to call twice."""
        pump, self._pump = self._pump, None
        if pump is None:
            return
        self._stopping.set()
        await asyncio.to_thread(pump.join)

    def read(self, t_s: float) -> SourceSample:
        """The newest accepted sample, held until it is ``tracker.silence_s`` old.

        ``t_s`` is not used: a live source reports what has arrived by now. Target None while
        not started, before the first sample and when the stream is silent (marker loss);
        ``rejected`` counts the samples rejected since the previous read. Never blocks.
        """
        held, rejected = self._held, self.rejected
        new_rejected, self._reported_rejected = rejected - self._reported_rejected, rejected
        age_s = None if held is None else time.monotonic() - held.arrival_s
        if self._pump is None or age_s is None or age_s > self._tracker.silence_s:
            return SourceSample(None, new_rejected)
        return SourceSample(held.position_mm.copy(), new_rejected)

    # --- the pump thread ---------------------------------------------------------------------

    def _run(self, address: tuple[str, int]) -> None:
        """Take and check messages every ``POLL_S`` until stopped; replace a silent client."""
        self._client = _client(address)
        heard_s = time.monotonic()
        try:
            while not self._stopping.wait(POLL_S):
                now = time.monotonic()
                messages = self._client.get_latest_messages()
                for message in messages:
                    self._take(message, now)
                if messages or not self._client.is_connected():
                    heard_s = now
                elif now - heard_s > self._reconnect_after_s:
                    self._reconnect(address)
                    heard_s = time.monotonic()
        finally:
            self._client.stop()

    def _take(self, message: pyigtl.MessageBase, arrival_s: float) -> None:
        """Count and check one message; hold it if it is a plausible sample of the device."""
        if message.device_name != self._tracker.device_name:
            return
        position = _position_mm(message)
        if position is None:
            return
        self.received += 1
        sample = _Accepted(position, message.timestamp or None, arrival_s)
        if _plausible(self._held, sample, self._tracker.max_speed_mm_s):
            self._held = sample
        else:
            self.rejected += 1

    def _reconnect(self, address: tuple[str, int]) -> None:
        """Replace the client (pyigtl's does not notice a connection the server closed)."""
        logger.warning("%s: connected but silent; reconnecting", self.name)
        self._client.stop()
        self._client = _client(address)
        self.reconnects += 1


def _resolve(name: str, host: str, port: int) -> tuple[str, int]:
    """The IPv4 address of ``host`` and ``port``; ``HardwareError`` naming ``name`` if none."""
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_STREAM)
    except OSError as exc:
        raise HardwareError(f"source {name}: cannot resolve {host!r}: {exc}") from None
    return infos[0][4][0], port


def _client(address: tuple[str, int]) -> pyigtl.OpenIGTLinkClient:
    """A started pyigtl client; its thread connects, and retries, on its own."""
    return pyigtl.OpenIGTLinkClient(host=address[0], port=address[1])


def _position_mm(message: pyigtl.MessageBase) -> np.ndarray | None:
    """The target position a message carries (mm, (3,)); None if it is no sample type.

    A POSITION that decodes to no position gives NaN, so it is counted as rejected.
    """
    if message.message_type == "TRANSFORM":
        return np.asarray(message.matrix, dtype=float)[:3, 3].copy()
    if message.message_type == "POSITION":
        if not message.positions:
            return np.full(3, np.nan)
        return np.asarray(message.positions[0], dtype=float)
    return None


def _plausible(previous: _Accepted | None, sample: _Accepted, max_speed_mm_s: float) -> bool:
    """The sample is finite and implies at most ``max_speed_mm_s`` (mm/s) from ``previous``."""
    if not np.all(np.isfinite(sample.position_mm)):
        return False
    if previous is None:
        return True
    distance_mm = float(np.linalg.norm(sample.position_mm - previous.position_mm))
    return distance_mm <= max_speed_mm_s * _elapsed_s(previous, sample)


def _elapsed_s(previous: _Accepted, sample: _Accepted) -> float:
    """Time between two samples (s): by timestamps if both have one and they increase, else
    by arrival plus ``ARRIVAL_JITTER_S``."""
    t0, t1 = previous.timestamp_s, sample.timestamp_s
    if t0 is not None and t1 is not None and t1 > t0:
        return t1 - t0
    return sample.arrival_s - previous.arrival_s + ARRIVAL_JITTER_S
