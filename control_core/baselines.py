"""Benchmark controllers of paper 2.6: PID, PID + prediction feed-forward, Smith + PID, none.

All implement :class:`control_core.controller.Controller` and follow its timing convention:
at tick k the couch position y(k) is known and u(k) is computed; u(k) moves the couch
during [k+d, k+d+1). The three PID variants share one discrete PID core
(:class:`PidCore`) and differ only in the error they feed it and the feed-forward they add.

Units: error in mm, command in V (controller linear domain, before the dead-zone inverse).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

from control_core.controller import ControlInput, Controller, ControlOutput
from control_core.linear_model import DiscreteAxisModel, from_profile
from control_core.profile import AXES, Pid, Profile, Tuning

BASELINES: tuple[str, ...] = ("pid", "pid-ff", "smith-pid", "none")


def _check_bounds(u_min: float, u_max: float) -> None:
    if not u_min <= 0.0 <= u_max or u_min == u_max:
        raise ValueError(f"need u_min <= 0 <= u_max and u_min < u_max, got [{u_min}, {u_max}]")


def _check_ts(model: DiscreteAxisModel, ts_s: float) -> None:
    if not math.isclose(model.ts_s, ts_s, rel_tol=1e-12):
        raise ValueError(f"model sampled at {model.ts_s} s, controller at {ts_s} s")


class PidCore:
    """Discrete PID on a scalar error, with filtered derivative and anti-windup.

    Each tick, with error e (mm) and an optional feed-forward ``u_ff`` (V)::

        e_f(k) = e_f(k-1) + alpha (e(k) - e_f(k-1)),   alpha = 1 - exp(-ts / derivative_filter_s)
        D(k)   = (e_f(k) - e_f(k-1)) / ts
        I(k)   = I(k-1) + e(k) ts          (held when it would deepen a saturation)
        u(k)   = clip(kp e(k) + ki I(k) + kd D(k) + u_ff, u_min, u_max)

    The derivative filter starts at the first error, so the first tick has no derivative
    kick. Conditional integration: the integral is not updated on a tick where the
    unclipped output with the updated integral is beyond a bound and e pushes further that way.

    Parameters
    ----------
    pid : Pid
        ``kp`` (V/mm), ``ki`` (V/(mm s)), ``kd`` (V s/mm), all >= 0;
        ``derivative_filter_s`` > 0 (s).
    ts_s : float > 0
        Sample time (s).
    u_min, u_max : float
        Output bounds (V), ``u_min <= 0 <= u_max``, ``u_min < u_max``.
    """

    __slots__ = ("_alpha", "_e_f", "_i", "_kd_ts", "_ki", "_kp", "_primed", "_ts", "u_max", "u_min")

    def __init__(self, pid: Pid, ts_s: float, u_min: float, u_max: float) -> None:
        if not ts_s > 0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        _check_bounds(u_min, u_max)
        self._kp, self._ki, self._kd_ts = pid.kp, pid.ki, pid.kd / ts_s
        self._ts = float(ts_s)
        self._alpha = 1.0 - math.exp(-ts_s / pid.derivative_filter_s)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.reset()

    def reset(self) -> None:
        """Zero the integral and forget the derivative filter."""
        self._i = 0.0
        self._e_f = 0.0
        self._primed = False

    def step(self, e: float, u_ff: float = 0.0) -> float:
        """One tick: error ``e`` (mm), feed-forward ``u_ff`` (V) -> clipped command (V)."""
        e_f_prev = self._e_f if self._primed else e
        e_f = e_f_prev + self._alpha * (e - e_f_prev)
        base = self._kp * e + self._kd_ts * (e_f - e_f_prev) + u_ff
        integral = self._i + e * self._ts
        u = base + self._ki * integral
        if (u > self.u_max and e > 0.0) or (u < self.u_min and e < 0.0):
            integral = self._i
            u = base + self._ki * integral
        self._i, self._e_f, self._primed = integral, e_f, True
        return min(max(u, self.u_min), self.u_max)

    @property
    def integral_mm_s(self) -> float:
        """The error integral I (mm s)."""
        return self._i


class PidController:
    """Plain feedback PID (the paper's benchmark), without prediction.

    ``e = reference_measured_mm - position_mm``: the negated latest tracker sample against
    the observed couch position.

    Parameters
    ----------
    pid : Pid
    ts_s : float > 0
        Sample time (s).
    u_min, u_max : float
        Command bounds (V), ``u_min <= 0 <= u_max``.
    """

    def __init__(self, pid: Pid, ts_s: float, u_min: float, u_max: float) -> None:
        self.core = PidCore(pid, ts_s, u_min, u_max)

    def step(self, inp: ControlInput) -> ControlOutput:
        """u(k) from the current tracking error."""
        return ControlOutput(u_v=self.core.step(inp.reference_measured_mm - inp.position_mm))

    def reset(self) -> None:
        """Clear the integral and derivative state."""
        self.core.reset()


class PidFeedForwardController:
    """PID on the predicted reference plus velocity feed-forward of its slope.

    ``e = reference_mm[0] - position_mm``: the reference for y(k+d+1), the first position
    u(k) moves. ``u_ff = (reference_mm[1] - reference_mm[0]) / ts / K``: the command whose
    steady velocity matches the predicted reference slope, with K the model's gain.

    Parameters
    ----------
    pid : Pid
    model : DiscreteAxisModel
        Supplies K (mm/s per V); sampled at ``ts_s``.
    ts_s : float > 0
        Sample time (s).
    u_min, u_max : float
        Command bounds (V), ``u_min <= 0 <= u_max``.

    Notes
    -----
    ``inp.reference_mm`` must hold at least two samples.
    """

    def __init__(
        self, pid: Pid, model: DiscreteAxisModel, ts_s: float, u_min: float, u_max: float
    ) -> None:
        _check_ts(model, ts_s)
        self.core = PidCore(pid, ts_s, u_min, u_max)
        self._ff_v_per_mm = 1.0 / (ts_s * model.gain_mm_s_per_v)

    def step(self, inp: ControlInput) -> ControlOutput:
        """u(k) from the predicted error and the predicted reference slope."""
        r0, r1 = float(inp.reference_mm[0]), float(inp.reference_mm[1])
        u_ff = (r1 - r0) * self._ff_v_per_mm
        return ControlOutput(u_v=self.core.step(r0 - inp.position_mm, u_ff))

    def reset(self) -> None:
        """Clear the integral and derivative state."""
        self.core.reset()


class SmithPidController:
    """Smith predictor around the PID, for the drive delay.

    An internal copy of the model runs undelayed on the controller's own commands: y_m(k)
    is its position under u(..., k-1) acting at once, y_md(k) = y_m(k-d) the same delayed by
    d samples. The PID sees ``e = reference_measured_mm - (position_mm + y_m - y_md)``: with
    an exact model, the couch position as it will be once the pending commands have acted.
    The model starts at rest at 0 (the compensation start) on construction and reset.

    Parameters
    ----------
    pid : Pid
    model : DiscreteAxisModel
        Sampled at ``ts_s``.
    delay_samples : int >= 0
        Drive delay d (samples); 0 makes this a plain PID.
    ts_s : float > 0
        Sample time (s).
    u_min, u_max : float
        Command bounds (V), ``u_min <= 0 <= u_max``.
    """

    def __init__(
        self,
        pid: Pid,
        model: DiscreteAxisModel,
        delay_samples: int,
        ts_s: float,
        u_min: float,
        u_max: float,
    ) -> None:
        _check_ts(model, ts_s)
        if delay_samples < 0 or int(delay_samples) != delay_samples:
            raise ValueError(f"delay_samples must be an int >= 0, got {delay_samples}")
        self.core = PidCore(pid, ts_s, u_min, u_max)
        self.delay_samples = int(delay_samples)
        (self._a00, self._a01), (self._a10, self._a11) = model.a.tolist()
        self._b0, self._b1 = model.b.tolist()
        self.reset()

    def reset(self) -> None:
        """Clear the PID state and put the internal model at rest at 0."""
        self.core.reset()
        self._y_m = 0.0
        self._v_m = 0.0
        # y_m(k-d) ... y_m(k-1); step() appends y_m(k) before reading the oldest.
        self._history: deque[float] = deque(
            [0.0] * self.delay_samples, maxlen=self.delay_samples + 1
        )

    def step(self, inp: ControlInput) -> ControlOutput:
        """u(k) from the error against the delay-free model's prediction."""
        self._history.append(self._y_m)
        feedback = inp.position_mm + self._y_m - self._history[0]
        u = self.core.step(inp.reference_measured_mm - feedback)
        y_m, v_m = self._y_m, self._v_m
        self._y_m = self._a00 * y_m + self._a01 * v_m + self._b0 * u
        self._v_m = self._a10 * y_m + self._a11 * v_m + self._b1 * u
        return ControlOutput(u_v=u)


class HoldStillController:
    """No compensation ("none"): u = 0 on every tick."""

    def step(self, inp: ControlInput) -> ControlOutput:
        """Always 0 V."""
        return ControlOutput(u_v=0.0)

    def reset(self) -> None:
        """Nothing to forget."""


def _builders(profile: Profile) -> dict[str, Callable[[], Controller]]:
    ts, lo, hi = profile.ts_s, profile.interface.rel_min, profile.interface.rel_max
    model = from_profile(profile.model, ts)
    delay = profile.samples(profile.model.drive_delay_s)
    return {
        "pid": lambda: PidController(profile.pid, ts, lo, hi),
        "pid-ff": lambda: PidFeedForwardController(profile.pid, model, ts, lo, hi),
        "smith-pid": lambda: SmithPidController(profile.pid, model, delay, ts, lo, hi),
        "none": HoldStillController,
    }


def make_baseline(name: str, profile: Profile, axis: str, tuning: Tuning) -> Controller:
    """Build the baseline controller called ``name`` for one axis.

    Command bounds are the interface's ``[rel_min, rel_max]`` (V), the Smith delay is
    ``round(model.drive_delay_s / ts_s)`` samples, the gains are ``profile.pid``.

    Parameters
    ----------
    name : str
        One of :data:`BASELINES`: ``"pid"``, ``"pid-ff"``, ``"smith-pid"``, ``"none"``.
    profile : Profile
    axis : str
        One of ``AXES``.
    tuning : Tuning
        Accepted for a factory signature shared with the MPC. The baselines use none of
        its fields: their gains are per profile, the same on every axis.

    Raises
    ------
    ValueError
        Naming an unknown controller (and the known ones) or an unknown axis.
    """
    if axis not in AXES:
        raise ValueError(f"unknown axis {axis!r}; known: {', '.join(AXES)}")
    builders = _builders(profile)
    if name not in builders:
        raise ValueError(f"unknown baseline controller {name!r}; known: {', '.join(BASELINES)}")
    return builders[name]()
