"""Simulated surrogate sources: a target trajectory played on loop time, looping forever.

The source emulates the tracker of ``control_core.simulation.run_simulation``: the sample
available at loop time ``t_s`` is the target of sample ``floor(t_s / Ts) - d``, with
``d = round(simulation.tracker_delay_s / Ts)``, plus Gaussian noise of std
``simulation.tracker_noise_mm`` on the axes that move; it is None before the first delayed
sample and where the trajectory marks the marker as lost. The trajectory's ``compensate``
schedule and zones are not used: the loop decides when to compensate.

Loop wrap. A trace rarely ends where it starts (``paper-sinusoid`` ends 2 mm away, moving),
and a jump would look like a real target step to the predictor. So the last
``min(BLEND_S, n / 4)`` of the trace is cross-faded (raised-cosine weight, continuous in
position and velocity) into the same length at its start, and the playback then continues
from there: the first pass plays the trace unchanged up to the blend, every later pass is
``n - blend`` samples long and starts inside the blend. A blended sample is valid only if
both samples it mixes are.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from control_core.profile import AXES, Profile
from control_core.signals.csv_trajectory import TrajectoryError, parse_trajectory_csv
from control_core.signals.scenarios import SCENARIOS, builtin_scenario
from control_core.signals.trajectory import Trajectory
from server.hardware.base import HardwareError, SourceSample

BLEND_S = 1.0
"""Length of the cross-fade from the end of the trace into its start (s)."""

_TIME_TOLERANCE = 1e-6  # samples: a t_s this little below k * Ts counts as sample k


class TrajectorySource:
    """Plays a trajectory as the tracker would report it, looping forever.

    Parameters
    ----------
    trajectory : Trajectory
        Sampled at ``profile.ts_s``.
    profile : Profile
        Sample time and ``simulation`` (tracker delay and noise).
    seed : int >= 0
        Seeds the tracker noise; the noise of a sample does not depend on when it is read.
    name : str, optional
        Configuration spec; default the trajectory's name.

    Raises
    ------
    HardwareError
        The trajectory is sampled at another rate than the profile.
    """

    def __init__(
        self, trajectory: Trajectory, profile: Profile, seed: int = 0, name: str | None = None
    ) -> None:
        if abs(trajectory.ts_s - profile.ts_s) > 1e-12:
            raise HardwareError(
                f"source {trajectory.name}: sampled at {trajectory.ts_s} s, "
                f"the profile at {profile.ts_s} s"
            )
        self.name = trajectory.name if name is None else name
        self.trajectory = trajectory
        n = len(trajectory.t_s)
        self._ts = profile.ts_s
        self._blend = min(profile.samples(BLEND_S), n // 4)
        self._period = n - self._blend
        self._target, self._valid = _blended(trajectory, self._blend)
        self._delay = profile.samples(profile.simulation.tracker_delay_s)
        self._noise_mm = profile.simulation.tracker_noise_mm
        self._moving = np.array([axis in trajectory.moving_axes for axis in AXES])
        self._seed = seed
        self._noise_block = -1
        self._noise = np.zeros((n, 3))
        self._running = False

    async def start(self) -> None:
        """Start reporting samples (nothing to open)."""
        self._running = True

    async def stop(self) -> None:
        """Stop reporting samples; safe to call twice."""
        self._running = False

    def read(self, t_s: float) -> SourceSample:
        """The tracker's sample at loop time ``t_s`` (s); target None while not started.

        Never raises: a non-finite ``t_s`` gives no target.
        """
        if not (self._running and math.isfinite(t_s)):
            return SourceSample(None)
        j = self._sample(t_s) - self._delay
        if j < 0:
            return SourceSample(None)
        i = self._index(j)
        if not self._valid[i]:
            return SourceSample(None)
        return SourceSample(self._target[i] + self._noise_of(j))

    def true_target_mm(self, t_s: float) -> np.ndarray:
        """The played target now, at loop time ``t_s`` >= 0 (s): no delay, no noise (mm, (3,))."""
        return self._target[self._index(max(self._sample(t_s), 0))].copy()

    def _sample(self, t_s: float) -> int:
        """Index of the newest sample at or before ``t_s``."""
        return math.floor(t_s / self._ts + _TIME_TOLERANCE)

    def _index(self, j: int) -> int:
        """Row of the blended trace played at sample ``j`` >= 0 (see the module docstring)."""
        if j < self._period:
            return j
        p = j % self._period
        return self._period + p if p < self._blend else p

    def _noise_of(self, j: int) -> np.ndarray:
        """Tracker noise of sample ``j`` (mm); block b of samples drawn from seed (seed, b)."""
        n = len(self._noise)
        block = j // n
        if block != self._noise_block:
            rng = np.random.default_rng([self._seed, block])
            self._noise = rng.normal(0.0, self._noise_mm, size=(n, 3)) * self._moving
            self._noise_block = block
        return self._noise[j % n]


def _blended(trajectory: Trajectory, blend: int) -> tuple[np.ndarray, np.ndarray]:
    """Target (n, 3) and validity (n,) with the last ``blend`` samples faded into the first."""
    target = trajectory.target_mm.copy()
    valid = trajectory.valid.copy()
    if blend:
        start = len(target) - blend
        w = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, blend + 1) / (blend + 1))
        target[start:] = w[:, None] * target[:blend] + (1.0 - w[:, None]) * target[start:]
        valid[start:] &= trajectory.valid[:blend]
    return target, valid


def builtin_source(name: str, profile: Profile, seed: int = 0) -> TrajectorySource:
    """A built-in scenario of ``control_core.signals.scenarios`` as a looping source.

    Parameters
    ----------
    name : str
        A key of ``SCENARIOS``.
    profile : Profile
    seed : int >= 0
        Seeds the scenario's random parts and the tracker noise.

    Raises
    ------
    HardwareError
        Unknown name (the message lists the known ones).
    """
    if name not in SCENARIOS:
        raise HardwareError(f"unknown built-in source {name!r} (known: {', '.join(SCENARIOS)})")
    trajectory = builtin_scenario(name, profile.ts_s, seed)
    return TrajectorySource(trajectory, profile, seed, name=f"builtin:{name}")


def file_source(path: str | Path, profile: Profile, seed: int = 0) -> TrajectorySource:
    """A trajectory CSV file (DESIGN.md, "Trajectory CSV") as a looping source.

    Raises
    ------
    HardwareError
        The file cannot be read (naming the path).
    TrajectoryError
        The file is not UTF-8 or not a valid trajectory CSV (naming file, line and field).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise HardwareError(f"{path}: cannot read trajectory: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"not UTF-8 text: {exc.reason}", str(path)) from None
    trajectory = parse_trajectory_csv(text, str(path), profile.ts_s)
    return TrajectorySource(trajectory, profile, seed, name=f"file:{path}")
