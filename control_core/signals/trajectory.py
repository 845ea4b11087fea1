"""A target trajectory on the loop's sample grid, with its marker-visibility and zones."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from control_core.profile import AXES


@dataclass(frozen=True)
class Zone:
    """A named time interval [t0_s, t1_s) used for per-zone metrics.

    Names start with ``normal``, ``marker-loss`` or ``off`` for the paper's zones.
    """

    name: str
    t0_s: float
    t1_s: float


@dataclass(frozen=True)
class Trajectory:
    """Target motion relative to the couch top, sampled every ``ts_s``.

    Attributes
    ----------
    name : str
        Scenario name or file path.
    ts_s : float > 0
        Sample time (s); ``t_s[i] = i * ts_s``.
    t_s : ndarray, shape (n,)
    target_mm : ndarray, shape (n, 3)
        Target position in lat, long, vert (mm); an axis that does not move is all zeros.
    valid : ndarray of bool, shape (n,)
        False where the tracker lost the marker; those samples never reach the controller.
    compensate : ndarray of bool, shape (n,)
        The scenario's compensation schedule (False in ``off`` zones).
    moving_axes : tuple of str
        Axes that move, in AXES order.
    zones : tuple of Zone
        Covering the whole trajectory, in time order.
    """

    name: str
    ts_s: float
    t_s: np.ndarray
    target_mm: np.ndarray
    valid: np.ndarray
    compensate: np.ndarray
    moving_axes: tuple[str, ...]
    zones: tuple[Zone, ...] = field(default=())

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if self.target_mm.shape != (n, len(AXES)):
            raise ValueError(f"target_mm must have shape ({n}, 3), not {self.target_mm.shape}")
        if self.valid.shape != (n,) or self.compensate.shape != (n,):
            raise ValueError("valid and compensate must have one entry per sample")
        unknown = set(self.moving_axes) - set(AXES)
        if unknown:
            raise ValueError(f"unknown axes {sorted(unknown)}")

    @property
    def duration_s(self) -> float:
        """Length of the trajectory (s)."""
        return len(self.t_s) * self.ts_s

    def truncated(self, duration_s: float) -> Trajectory:
        """The first ``duration_s`` seconds (zones clipped, empty ones dropped)."""
        n = min(len(self.t_s), max(1, round(duration_s / self.ts_s)))
        end = n * self.ts_s
        zones = tuple(Zone(z.name, z.t0_s, min(z.t1_s, end)) for z in self.zones if z.t0_s < end)
        return Trajectory(
            self.name,
            self.ts_s,
            self.t_s[:n],
            self.target_mm[:n],
            self.valid[:n],
            self.compensate[:n],
            self.moving_axes,
            zones,
        )
