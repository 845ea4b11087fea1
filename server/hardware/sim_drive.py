"""The simulated couch drive: the ``control_core.plants`` models behind the ``Drive`` interface.

Timing is that of ``control_core.simulation.run_simulation``. The couch is stepped lazily at
the profile's sample time Ts: a call at loop time ``t_s`` first advances the plants to sample
``round(t_s / Ts)``, so the simulation follows wall time when the loop skips ticks (the drive
holds its last applied request meanwhile; at most ``MAX_CATCH_UP_S`` are caught up at once).
At tick k, ``read()`` returns the fine-potentiometer reading at the end of sample k - 1 (with
its noise, one draw per sample) and ``write()`` sets the request for sample k, which reaches
the couch ``simulation.drive_delay_s + simulation.extra_lag_s`` later (rounded to samples, a
FIFO of requests).

``activate()`` starts afresh from the plants' current state: the requests in flight are
dropped, the true position is taken as zero and the next call sets the time origin. While
inactive the plants are not stepped (the simulated couch pauses).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from control_core.plants import make_couch_model
from control_core.profile import AXES, PLANT_MODELS, Profile
from server.hardware.base import (
    AppliedCommand,
    DriveCommand,
    DriveReading,
    DriveState,
    HardwareError,
    zeros,
)

MAX_CATCH_UP_S = 1.0
"""Longest loop-time jump (s) simulated in one call; a longer pause advances the couch by this."""


class SimDrive:
    """A simulated couch: one ``control_core`` plant model per axis, in-process.

    Parameters
    ----------
    profile : Profile
        Interface, axes, plant and ``simulation`` (plant model and delays) of the couch.
    plant : str, optional
        One of ``control_core.profile.PLANT_MODELS``; default ``profile.simulation.plant``.
    seed : int >= 0
        Seeds the potentiometer noise (the plants of lat, long, vert share one generator).

    Raises
    ------
    HardwareError
        Unknown plant model (the message lists the choices).
    """

    def __init__(self, profile: Profile, plant: str | None = None, seed: int = 0) -> None:
        model = profile.simulation.plant if plant is None else plant
        if model not in PLANT_MODELS:
            raise HardwareError(
                f"sim drive: unknown plant model {model!r} (choices: {', '.join(PLANT_MODELS)})"
            )
        self.name = "sim" if plant is None else f"sim:{plant}"
        self.plant = model
        rng = np.random.default_rng(seed)
        self._plants = [make_couch_model(model, profile, axis, rng) for axis in AXES]
        self._ts = profile.ts_s
        self._delay = profile.samples(
            profile.simulation.drive_delay_s + profile.simulation.extra_lag_s
        )
        self._max_steps = profile.samples(MAX_CATCH_UP_S)
        self._v_min, self._v_max = profile.interface.v_min, profile.interface.v_max
        self._idle = zeros(profile)
        self._range = np.array([profile.axes[axis].range_mm for axis in AXES])
        self._state: DriveState = "unconfigured"
        self._in_flight: deque[np.ndarray] = deque()
        self._held = self._idle
        self._tick: int | None = None
        self._zero = np.zeros(3)
        self._reading = np.zeros(3)
        self._last_good = np.zeros(3)

    @property
    def state(self) -> DriveState:
        """Lifecycle state: unconfigured, inactive or active (the simulation has no error)."""
        return self._state

    @property
    def position_true_mm(self) -> np.ndarray:
        """True table-top position per axis (mm, shape (3,)), relative to the last activation."""
        return self._true() - self._zero

    async def configure(self) -> None:
        """Unconfigured → inactive (nothing to connect); no-op when inactive.

        Raises
        ------
        HardwareError
            When active.
        """
        if self._state == "active":
            raise HardwareError("sim drive: cannot configure while active; deactivate first")
        self._state = "inactive"

    async def activate(self) -> None:
        """Inactive → active: zero the position at the true one, drop requests in flight.

        No-op when active.

        Raises
        ------
        HardwareError
            When not configured.
        """
        if self._state == "unconfigured":
            raise HardwareError("sim drive: activate() needs configure() first")
        if self._state == "active":
            return
        self._in_flight = deque([self._idle] * self._delay)
        self._held = self._idle
        self._tick = None
        self._zero = self._true()
        self._reading = np.array([p.read() for p in self._plants])
        self._state = "active"

    async def deactivate(self) -> None:
        """Request ``v_zero``, enable and beam permit off, active → inactive; safe in any state."""
        self._held = self._idle
        if self._state == "active":
            self._state = "inactive"

    def figures(self) -> dict[str, float | int]:
        """No communication: nothing to report."""
        return {}

    async def read(self, t_s: float) -> DriveReading:
        """Potentiometer positions at loop time ``t_s`` (s) relative to activation; never raises.

        ``faults`` holds ``range_limit`` while an axis is at or beyond its ``range_mm`` from the
        activation position, or at the plant's end stop.
        """
        error = self._unusable(t_s)
        if error:
            return DriveReading(self._last_good.copy(), ok=False, error=error)
        self._advance(t_s)
        self._last_good = self._reading - self._zero
        return DriveReading(self._last_good.copy(), faults=self._faults())

    async def write(self, command: DriveCommand, t_s: float) -> AppliedCommand:
        """Apply one tick's request at loop time ``t_s`` (s) after limiting; never raises.

        The velocity is clipped to ``[v_min, v_max]``; it is ``v_zero`` while ``enable`` is
        off. A request that is not three finite numbers applies ``v_zero`` with the beam
        permit off and returns ``ok=False``.
        """
        error = self._unusable(t_s)
        if error:
            return AppliedCommand(self._idle.copy(), False, False, ok=False, error=error)
        self._advance(t_s)
        velocity = np.asarray(command.velocity_v, dtype=float)
        if velocity.shape != (3,) or not np.isfinite(velocity).all():
            self._held = self._idle
            return AppliedCommand(
                self._idle.copy(),
                bool(command.enable),
                False,
                ok=False,
                error=f"sim drive: velocity request {command.velocity_v!r} is not 3 finite volts",
            )
        self._held = np.clip(velocity, self._v_min, self._v_max) if command.enable else self._idle
        return AppliedCommand(self._held.copy(), bool(command.enable), bool(command.beam_permit))

    def _unusable(self, t_s: float) -> str | None:
        """Why a read or write at ``t_s`` cannot be served, or None."""
        if self._state != "active":
            return f"sim drive: not active (state {self._state})"
        if not math.isfinite(t_s):
            return f"sim drive: loop time {t_s!r} is not finite"
        return None

    def _advance(self, t_s: float) -> None:
        """Step the plants up to sample ``round(t_s / Ts)``; the first call sets the origin."""
        tick = round(t_s / self._ts)
        if self._tick is None:
            self._tick = tick
        for _ in range(min(tick - self._tick, self._max_steps)):
            self._step()
        self._tick = max(tick, self._tick)

    def _step(self) -> None:
        """One sample: the held request enters the FIFO, the oldest one drives the plants."""
        self._in_flight.append(self._held)
        acting = self._in_flight.popleft()
        self._reading = np.array(
            [p.step(float(v)) for p, v in zip(self._plants, acting, strict=True)]
        )

    def _true(self) -> np.ndarray:
        """True positions of the plants (mm) from where they were built."""
        return np.array([p.position_mm for p in self._plants])

    def _faults(self) -> tuple[str, ...]:
        """``("range_limit",)`` when an axis is at or beyond its range, else ()."""
        lo, hi = self._range[:, 0], self._range[:, 1]
        true = self._true()
        relative = true - self._zero
        beyond = (relative <= lo) | (relative >= hi) | (true <= lo) | (true >= hi)
        return ("range_limit",) if beyond.any() else ()
