"""The hardware abstraction: what the real-time loop needs from a couch drive and from a
surrogate (target position) source.

After ros2_control: a drive has a lifecycle (``configure`` → ``activate`` → ``deactivate``)
and ``read()`` / ``write()`` that report errors in their result instead of raising into the
loop. A simulated drive and a real one differ only by configuration (``server.hardware.
factory``). All calls are coroutines run on the loop's own event loop; a call must return
well within one tick (20 ms).

Vectors are always the three axes in the order lat, long, vert (``control_core.profile.AXES``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from control_core.profile import Profile

DriveState = Literal["unconfigured", "inactive", "active", "error"]


class HardwareError(RuntimeError):
    """A drive or source could not be configured or started; the message says which and why."""


@dataclass(frozen=True, slots=True)
class DriveReading:
    """One read of the couch drive.

    Attributes
    ----------
    position_mm : ndarray, shape (3,)
        Couch position per axis from the fine potentiometers (mm), relative to the position at
        ``activate()``; the last good value when ``ok`` is False.
    ok : bool
        The read succeeded.
    error : str or None
        What went wrong, when not ok.
    faults : tuple of str
        Fault codes the drive itself reports (DESIGN.md codes: ``drive_watchdog``,
        ``range_limit``, ``estop``); empty when none.
    """

    position_mm: np.ndarray
    ok: bool = True
    error: str | None = None
    faults: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DriveCommand:
    """What the loop asks of the drive in one tick.

    Attributes
    ----------
    velocity_v : ndarray, shape (3,)
        Velocity request per axis, absolute interface voltage (V).
    enable : bool
        Drive enable (dead-man): on only while compensating.
    beam_permit : bool
        Beam permit to the linac interlock: on only while gating allows the beam.
    """

    velocity_v: np.ndarray
    enable: bool
    beam_permit: bool


@dataclass(frozen=True, slots=True)
class AppliedCommand:
    """What the drive actually applied after its own limiting.

    Attributes
    ----------
    velocity_v : ndarray, shape (3,)
        Applied velocity request (V), clipped to the interface range; zeros (``v_zero``) while
        disabled.
    enable, beam_permit : bool
        Applied enable and beam-permit lines.
    ok : bool
        The write reached the drive.
    error : str or None
        What went wrong, when not ok.
    """

    velocity_v: np.ndarray
    enable: bool
    beam_permit: bool
    ok: bool = True
    error: str | None = None


class Drive(Protocol):
    """A couch drive (simulated or real)."""

    name: str
    """Configuration spec it was made from, e.g. ``sim`` or ``modbus://host:5020``."""

    @property
    def state(self) -> DriveState: ...

    async def configure(self) -> None:
        """Connect and check the hardware; raises ``HardwareError`` if it cannot."""

    async def activate(self) -> None:
        """Take the current position as zero and accept commands."""

    async def deactivate(self) -> None:
        """Velocity to zero, enable and beam permit off; safe to call in any state."""

    async def read(self, t_s: float) -> DriveReading:
        """Couch position at loop time ``t_s`` (s); never raises."""

    async def write(self, command: DriveCommand, t_s: float) -> AppliedCommand:
        """Send one tick's command at loop time ``t_s`` (s); never raises."""

    def figures(self) -> dict[str, float | int]:
        """Communication figures for ``/api/status`` (empty for an in-process drive)."""


@dataclass(frozen=True, slots=True)
class SourceSample:
    """The surrogate's newest sample as the loop sees it in one tick.

    Attributes
    ----------
    target_mm : ndarray, shape (3,), or None
        Target position relative to the couch (mm) as the tracker reports it now, or None
        while the marker is not seen (marker loss, stream silent, sample rejected).
    rejected : int
        Samples rejected since the last read (not finite, implausible jump).
    """

    target_mm: np.ndarray | None
    rejected: int = 0


class Source(Protocol):
    """A surrogate of the target motion (built-in scenario, file, tracker)."""

    name: str
    """Configuration spec it was made from, e.g. ``builtin:paper-sinusoid``."""

    async def start(self) -> None:
        """Open the source; raises ``HardwareError`` if it cannot."""

    async def stop(self) -> None:
        """Close the source; safe to call twice."""

    def read(self, t_s: float) -> SourceSample:
        """The sample available at loop time ``t_s`` (s); never blocks, never raises."""


def zeros(profile: Profile) -> np.ndarray:
    """Velocity requests for no motion on every axis (V)."""
    return np.full(3, profile.interface.v_zero)
