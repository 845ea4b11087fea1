"""The compensation chain: one object per axis, and the three-axis chain over them.

Per axis, each tick (paper 2.7, DESIGN.md architecture)::

    tracker sample ─► predictor ─► reference ─► controller (MPC or baseline)
                                                  ▲          │ u (linear domain, V)
    potentiometer ─► observer (position, velocity)┘          ▼
                                              dead-zone inverse ─► limits ─► drive (V)

Timing (samples of Ts, see ``control_core.controller``): the tracker sample that arrives at
tick k shows the target at k - (H_L - d), where H_L is the total latency the controller
compensates (``tuning.latency_s``) and d the modelled drive delay; so the couch position
y(k+d+1+i) is steered to the negated prediction H_L+1+i samples past the latest sample.

The chain owns no clock: ``step()`` is called once per tick by the offline simulator or by
the real-time server, with the same code path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_core.baselines import make_baseline
from control_core.compensator import DeadZoneInverse
from control_core.controller import ControlInput, Controller
from control_core.gating import BeamGate
from control_core.latency import LatencyEstimate, LatencyEstimator, LatencyParams
from control_core.linear_model import DiscreteAxisModel, from_profile
from control_core.mpc import MpcController, MpcParams
from control_core.observer import CouchObserver
from control_core.predictors import Predictor, PredictorBank, make_bank, make_predictor
from control_core.predictors.scoring import ScoredPredictor
from control_core.profile import AXES, Profile, Tuning
from control_core.reliability import HoldReason, ReliabilityParams, ReliabilityRule
from control_core.retiming import DelayRetimer, RetimingParams

RELIABILITY_MEMORY_S = 4.0
"""Memory (s) of the running prediction error and target motion the reliability rule uses."""

ENGAGE_S = 1.0
"""Time (s) over which the reference blends from where the couch was into compensation when
compensation starts or resumes: no jolt for the patient."""

HOME_SPEED_MM_S = 5.0
"""Speed (mm/s) at which a couch whose prediction is unreliable returns to where compensation
started (see ``control_core.reliability``)."""

GENTLE_HOME_S = 2.0
"""Time constant (s) of the return after a residual stop, which bypasses the controller."""

HOME_TOLERANCE_MM = 0.25
"""Distance (mm) from where compensation started at which the slow return stops pushing."""

HOMED_MM = 0.5
"""Distance (mm) from where compensation started within which a returning couch is back..."""

HOMED_S = 0.5
"""...once it has stayed there this long (s): an oscillating couch only passes through."""

UNSTABLE_HOME_S = 10.0
"""Longest wait (s) for every axis to return after one became unstable, before the chain
latches anyway."""


def _tuned(profile: Profile, tuning: Tuning) -> Profile:
    """The profile with ``tuning`` in it: the predictors read the latency."""
    return profile.model_copy(update={"tuning": tuning})


def tuned_bank(profile: Profile, tuning: Tuning, n_axes: int) -> PredictorBank:
    """``tuning.predictor`` built for the ``n_axes`` axes of one chain."""
    return make_bank(tuning.predictor, _tuned(profile, tuning), n_axes)


class ChainConfigError(ValueError):
    """The profile and tuning do not make a runnable chain; the message names the field."""


@dataclass(frozen=True, slots=True)
class AxisTick:
    """What one axis did in one tick.

    Attributes
    ----------
    u_v : float
        Controller output, linear domain (V, relative to zero motion); 0 when not compensating.
    u_limited_v : float
        The command after the interlocks (range of motion, velocity, acceleration; V).
    drive_v : float
        Absolute voltage requested from the drive, after the dead-zone inverse and limits.
    predicted_mm : float
        Predicted target position at this tick (mm; the latest sample carried over the
        tracker delay).
    reference_mm : float
        Couch reference for the tick at which u_v starts to act (mm).
    torque : float
        theta1 (theta2 u - theta3 v) for the applied command, with v predicted for the tick
        the command acts (mm/s^2 equivalent).
    violation : bool
        The applied command breaks a velocity or torque constraint.
    solver_ok, fallback, exhausted : bool
        Controller status (see ``ControlOutput``).
    compensating : bool
        The controller steered this axis against the target this tick; otherwise it holds
        the couch at the start position (prediction unreliable) or, when disabled or after
        the marker has been lost for longer than ``model.marker_hold_s``, the command ramps
        to rest.
    prediction_ok : bool
        The reliability rule allows compensation (see ``control_core.reliability``).
    hold_reason : str or None
        Why the rule holds the axis (``"learning"``, ``"still"``, ``"prediction"``,
        ``"residual"``); None while it allows compensation.
    predictor_error_mm, target_motion_mm : float
        Running RMS prediction error at the compensated latency, and running RMS target
        motion (mm; NaN until known).
    residual_mm : float
        Residual as the system measures it: this tick's tracker sample plus the couch
        position when the sample was taken (mm; NaN without a sample).
    """

    u_v: float
    u_limited_v: float
    drive_v: float
    predicted_mm: float
    reference_mm: float
    torque: float
    violation: bool
    solver_ok: bool
    fallback: bool
    exhausted: bool
    compensating: bool
    prediction_ok: bool
    hold_reason: HoldReason | None
    predictor_error_mm: float
    target_motion_mm: float
    residual_mm: float


def timing(profile: Profile, tuning: Tuning) -> tuple[int, int]:
    """(tracker delay, modelled drive delay) in samples that the chain starts with.

    With a fixed ``latency_s`` the tracker delay is what the latency leaves beyond the
    modelled drive delay; with ``"auto"`` it is the profile's ``model.tracker_delay_s`` (it
    cannot be observed from inside the loop) and the drive delay is re-estimated online.

    Raises
    ------
    ChainConfigError
        If the drive delay is under one sample or the latency is shorter than it.
    """
    delay = profile.samples(profile.model.drive_delay_s)
    if delay < 1:
        raise ChainConfigError("model.drive_delay_s must be at least one sample (ts_s)")
    if tuning.latency_s == "auto":
        return profile.samples(profile.model.tracker_delay_s), delay
    latency = profile.samples(tuning.latency_s)
    if latency < delay:
        raise ChainConfigError(
            f"latency_s ({tuning.latency_s} s) is shorter than the modelled drive delay "
            f"({profile.model.drive_delay_s} s)"
        )
    return latency - delay, delay


def with_drive_delay(profile: Profile, samples: int) -> Profile:
    """``profile`` with the controller's model delay ``model.drive_delay_s`` set to
    ``samples`` ticks."""
    model = profile.model.model_copy(update={"drive_delay_s": samples * profile.ts_s})
    return profile.model_copy(update={"model": model})


def make_controller(
    profile: Profile, tuning: Tuning, axis: str, model: DiscreteAxisModel
) -> Controller:
    """The controller named by ``tuning.controller`` for one axis."""
    if tuning.controller == "mpc":
        return MpcController(MpcParams.from_profile(profile, axis, tuning), model)
    return make_baseline(tuning.controller, profile, axis, tuning)


class AxisChain:
    """Predictor, observer, controller, dead-zone inverse and limits for one axis.

    Parameters
    ----------
    profile : Profile
    tuning : Tuning
        Frozen; a tuning change builds a new chain.
    axis : {"lat", "long", "vert"}
    predictor : Predictor, optional
        This axis' predictor from the chain's bank (:func:`tuned_bank`); by default
        ``tuning.predictor`` built for this axis alone.
    """

    _TORQUE_TOLERANCE = 1e-3  # relative excess over t_max counted as a violation

    def __init__(
        self, profile: Profile, tuning: Tuning, axis: str, predictor: Predictor | None = None
    ) -> None:
        ts = profile.ts_s
        self._ts = ts
        self._engage_step = ts / ENGAGE_S
        self._model = from_profile(profile.model, ts)
        tracker, delay = timing(profile, tuning)
        self._tracker_delay = tracker
        self._horizon = profile.samples(tuning.horizon_s)
        self._predictor_name = tuning.predictor
        if predictor is None:
            predictor = make_predictor(tuning.predictor, _tuned(profile, tuning))
        self._predictor = ScoredPredictor(
            predictor,
            score_lead=tracker + delay,
            ts_s=ts,
            time_constant_s=RELIABILITY_MEMORY_S,
        )
        self._reliability = ReliabilityRule(ReliabilityParams(), ts)
        self._ramp_v = profile.interface.max_acceleration_mm_s2 * ts / profile.model.gain_mm_s_per_v
        self._model_gain = profile.model.gain_mm_s_per_v
        # just past the compensator's small band (V) in speed (mm/s)
        self._min_home_speed = 1.25 * profile.compensator.small_offset_v * self._model_gain
        self._observer = CouchObserver(self._model, profile.observer)
        self._controllers: dict[int, Controller] = {}  # by modelled drive delay (samples)
        self._make_controller = lambda d: make_controller(
            with_drive_delay(profile, d), tuning, axis, self._model
        )
        self._compensator = DeadZoneInverse(profile.compensator, self._model_gain)
        self._interface = profile.interface
        self._range = profile.axes[axis].range_mm
        self._torque = profile.torque
        self._latency = LatencyEstimator(
            LatencyParams(), self._model, delay, tracker, ts, phase=7 * AXES.index(axis)
        )
        self._retimer = (
            DelayRetimer(RetimingParams(), delay, ts) if tuning.latency_s == "auto" else None
        )
        longest = delay if self._retimer is None else self._retimer.longest
        self._sent = np.zeros(longest)  # the last commands sent, oldest first
        self._use_drive_delay(delay)
        self._u_prev = 0.0
        self._last_sample: float | None = None
        self._near_home = 0  # ticks in a row within HOMED_MM of where compensation started
        self._homed_ticks = profile.samples(HOMED_S)
        self._was_enabled = False
        self._unseen = 0  # ticks since the last tracker sample
        self._marker_hold = profile.samples(profile.model.marker_hold_s)
        self._couch_then = np.zeros(tracker + 1)  # measured couch positions, a ring
        self._newest = 0
        self._engaged = 0.0  # time into the blend-in, as a fraction of ENGAGE_S
        self._engaged_from = 0.0  # couch position (mm) when the blend started
        self._compensated = False  # the last tick compensated with the whole reference

    def _use_drive_delay(self, drive_delay: int) -> None:
        """Model a drive delay d (samples): the controller plans with d commands pending,
        it steers y(k+d+1 ...), and the total latency compensated (the predictor lead, and
        the lead the reliability rule scores) is the tracker delay plus d."""
        self._delay = drive_delay
        controller = self._controllers.get(drive_delay)
        if controller is None:
            controller = self._controllers[drive_delay] = self._make_controller(drive_delay)
        controller.reset()
        self._controller = controller
        self._latency_samples = self._tracker_delay + drive_delay
        self._predictor.set_score_lead(self._latency_samples)
        self._leads = np.arange(
            self._latency_samples + 1, self._latency_samples + self._horizon + 1
        )
        ahead = np.arange(drive_delay + 1, drive_delay + 1 + self._horizon)  # ticks from now
        self._home_steps = HOME_SPEED_MM_S * self._ts * ahead
        self._engage_ahead = self._engage_step * ahead

    @property
    def latency_estimate(self) -> LatencyEstimate:
        """The online latency estimate of this axis."""
        return self._latency.estimate

    @property
    def latency_s(self) -> float:
        """Total latency compensated now (s): tracker delay + (estimated) drive delay."""
        return self._latency_samples * self._ts

    @property
    def predictor_in_use(self) -> str:
        """Name of the predictor whose forecast steers the axis now (``auto`` reports the
        candidate it has chosen)."""
        inner = self._predictor.predictor
        return getattr(inner, "active", self._predictor_name)

    @property
    def delay_samples(self) -> int:
        """Modelled drive delay d (samples)."""
        return self._delay

    def step(
        self, measured_mm: float, sample_mm: float | None, enabled: bool, home: bool = False
    ) -> AxisTick:
        """Advance one tick.

        Parameters
        ----------
        measured_mm : float
            Couch position from the potentiometer (mm).
        sample_mm : float or None
            Tracker sample of the target (mm), None when the marker is not seen.
        enabled : bool
            Compensation requested (operator enable and no latched fault).
        home : bool
            Return to where compensation started without the controller, as after a
            residual stop, and do not compensate (another axis' loop is unstable).
        """
        self._predictor.update(sample_mm)
        residual = self._measured_residual(measured_mm, sample_mm)
        if sample_mm is not None:
            self._last_sample = sample_mm
            self._unseen = 0
        else:
            self._unseen += 1
        marker_held = self._unseen <= self._marker_hold
        pending = self._sent[-self._delay :]  # sent, not acting yet, oldest first
        position, velocity = self._observer.update(measured_mm, float(pending[0]))
        self._near_home = self._near_home + 1 if abs(position) <= HOMED_MM else 0
        reference = -self._predictor.forecast(self._leads)
        predicted_now = self._predictor.forecast_at(self._tracker_delay)

        prediction_ok = self._reliability.step(
            self._predictor.error_mm, self._predictor.motion_mm, residual, self._compensated
        )
        compensating = (
            enabled and not home and marker_held and prediction_ok and self._last_sample is not None
        )
        if compensating:
            if self._engaged == 0.0:
                self._engaged_from = position
            self._engaged = min(1.0, self._engaged + self._engage_step)
            if self._engaged < 1.0:
                reference = self._blend_in(reference)
            measured_reference = -self._last_sample
        else:  # holding: back to where compensation started, slowly
            self._engaged = 0.0
            reference = self._home_reference(position)
            measured_reference = float(reference[0])
        controlled = enabled and marker_held
        # After a residual stop the controller's loop itself is suspect: home gently instead.
        gentle = controlled and (home or self._reliability.stopped_by_residual)
        if controlled and not gentle and not self._was_enabled:
            self._controller.reset()
        self._was_enabled = controlled and not gentle
        if gentle:
            u, solver_ok, fallback, exhausted = self._gentle_home(position), True, False, False
        elif controlled:
            out = self._controller.step(
                ControlInput(
                    position_mm=position,
                    velocity_mm_s=velocity,
                    measured_mm=measured_mm,
                    pending_v=pending,
                    u_prev_v=self._u_prev,
                    reference_mm=reference,
                    reference_measured_mm=measured_reference,
                )
            )
            u, solver_ok, fallback, exhausted = out.u_v, out.solver_ok, out.fallback, out.exhausted
        else:
            u, solver_ok, fallback, exhausted = self._toward_rest(), True, False, False

        u_limited = self._limit(u, measured_mm)
        drive_rel = self._clip_to_interface(self._compensator.apply(u_limited))
        u_effective = u_limited if drive_rel != 0.0 else 0.0
        torque = self._torque_of(u_effective, position, velocity, pending)
        violation = not self._interface.rel_min <= drive_rel <= self._interface.rel_max or abs(
            torque
        ) > self._torque.t_max * (1 + self._TORQUE_TOLERANCE)
        self._compensated = compensating and self._engaged >= 1.0
        sent = self._sent
        sent[:-1] = sent[1:]
        sent[-1] = u_effective
        self._u_prev = u_limited
        self._latency.update(u_effective, measured_mm, sample_mm)
        if self._retimer is not None and self._retimer.step(self._latency.estimate):
            self._use_drive_delay(self._retimer.delay)
        return AxisTick(
            u_v=u,
            u_limited_v=u_limited,
            drive_v=self._interface.v_zero + drive_rel,
            predicted_mm=predicted_now,
            reference_mm=float(reference[0]),
            torque=torque,
            violation=violation,
            solver_ok=solver_ok,
            fallback=fallback,
            exhausted=exhausted,
            compensating=compensating,
            prediction_ok=prediction_ok,
            hold_reason=self._reliability.hold_reason,
            predictor_error_mm=self._predictor.error_mm,
            target_motion_mm=self._predictor.motion_mm,
            residual_mm=residual,
        )

    def _measured_residual(self, measured_mm: float, sample_mm: float | None) -> float:
        """Record the couch position; the sample plus the couch position when the sample was
        taken, ``tracker delay`` ticks ago (mm; NaN without a sample)."""
        self._newest = (self._newest + 1) % len(self._couch_then)
        self._couch_then[self._newest] = measured_mm
        if sample_mm is None:
            return math.nan
        return sample_mm + float(self._couch_then[(self._newest + 1) % len(self._couch_then)])

    def _blend_in(self, reference_mm: np.ndarray) -> np.ndarray:
        """The couch reference (mm) during the blend-in: from where the couch was when the
        blend started to the compensation reference. The weight rises over ``ENGAGE_S`` as
        ``3 s^2 - 2 s^3`` of the time ``s`` (0..1) of each instant the reference is for, so
        the blend starts and ends without a step in velocity, every tick's plan sees the
        same blend at the same instant, and the controller steers the couch along it rather
        than towards where the couch already is."""
        s = np.minimum(self._engaged + self._engage_ahead, 1.0)
        weight = s * s * (3.0 - 2.0 * s)
        return self._engaged_from + weight * (reference_mm - self._engaged_from)

    def _home_reference(self, position_mm: float) -> np.ndarray:
        """Couch reference from ``position_mm`` back to 0 at ``HOME_SPEED_MM_S`` (mm)."""
        return math.copysign(1.0, position_mm) * np.maximum(
            abs(position_mm) - self._home_steps, 0.0
        )

    def _gentle_home(self, position_mm: float) -> float:
        """Command (V) back to where compensation started, without the controller: a
        proportional return with time constant ``GENTLE_HOME_S``, at most ``HOME_SPEED_MM_S``
        and, until within ``HOME_TOLERANCE_MM``, at least the speed that gets past the
        dead-zone inverse's small band (below it the couch would stall short of the start);
        slow enough to stay stable whatever the loop's real latency."""
        distance = abs(position_mm)
        if distance <= HOME_TOLERANCE_MM:
            return 0.0
        speed = min(max(distance / GENTLE_HOME_S, self._min_home_speed), HOME_SPEED_MM_S)
        return -math.copysign(speed, position_mm) / self._model_gain

    def _toward_rest(self) -> float:
        """The last command moved toward 0 V by at most the acceleration limit."""
        u = self._u_prev
        return u - math.copysign(min(abs(u), self._ramp_v), u)

    def _limit(self, u: float, measured_mm: float) -> float:
        """The interlocks on a command (linear domain, V), in this order: range of motion (no
        request further out past a range end), velocity (the interface's range), then
        acceleration (at most ``interface.max_acceleration_mm_s2`` from the last command)."""
        lo, hi = self._range
        if (measured_mm >= hi and u > 0) or (measured_mm <= lo and u < 0):
            u = 0.0
        u = min(max(u, self._interface.rel_min), self._interface.rel_max)
        return min(max(u, self._u_prev - self._ramp_v), self._u_prev + self._ramp_v)

    def _clip_to_interface(self, drive_rel: float) -> float:
        """The dead-zone inverse's output kept inside the interface's voltage range."""
        return min(max(drive_rel, self._interface.rel_min), self._interface.rel_max)

    @property
    def loop_unstable(self) -> bool:
        """The reliability rule stopped this axis for its measured residual too many times in
        a row (``ReliabilityParams.residual_fault_stops``)."""
        return self._reliability.unstable

    @property
    def homed(self) -> bool:
        """The couch has stayed within ``HOMED_MM`` of where compensation started for
        ``HOMED_S``."""
        return self._near_home >= self._homed_ticks

    def clear_residual_stops(self) -> None:
        """Re-armed: the residual stops in a row start again from none."""
        self._reliability.clear_residual_stops()

    @property
    def marker_lost(self) -> bool:
        """The marker has not been seen for longer than ``model.marker_hold_s``."""
        return self._unseen > self._marker_hold

    def _torque_of(self, u: float, position: float, velocity: float, pending: np.ndarray) -> float:
        """Torque-constraint value of command u, with the velocity predicted (through the
        pending commands) for the tick at which u starts to act."""
        a, b = self._model.a, self._model.b
        y, v = position, velocity
        for u_sent in pending:
            y, v = a[0, 0] * y + a[0, 1] * v + b[0] * u_sent, a[1, 1] * v + b[1] * u_sent
        t = self._torque
        return t.theta1 * (t.theta2 * u - t.theta3 * v)


@dataclass(frozen=True, slots=True)
class TickOutput:
    """The three-axis chain's result for one tick.

    Attributes
    ----------
    axes : dict of str to AxisTick
    beam_on : bool
        Gating allows the beam.
    compensating : bool
        At least one axis is driven by its controller this tick.
    prediction_ok : bool
        Some axis' target moves and the reliability rule allows every axis whose target
        moves (False: nothing moves yet, or some moving axis holds the couch because its
        prediction is worse than standing still). An axis whose target hardly moves
        (``ReliabilityParams.min_motion_mm``) has nothing to compensate and does not count.
    error_estimate_mm : dict of str to float
        Residual error as the system measures it: the latest tracker sample plus the couch
        position at the time of that sample (NaN while the marker is lost).
    marker_lost : bool
        The marker has been lost for longer than ``model.marker_hold_s``: the couch ramps to
        rest.
    """

    axes: dict[str, AxisTick]
    beam_on: bool
    compensating: bool
    prediction_ok: bool
    error_estimate_mm: dict[str, float]
    marker_lost: bool


class CouchChain:
    """Independent axis chains plus beam gating on their combined error.

    Parameters
    ----------
    profile : Profile
    tuning : Tuning
    axes : tuple of str
        The axes to run (default all three; the simulator runs only the moving ones).
    bank : PredictorBank, optional
        One predictor per axis; by default ``tuning.predictor`` built for the axes
        (:func:`tuned_bank`). ``bench/control_floor.py`` passes the true future instead.
    """

    def __init__(
        self,
        profile: Profile,
        tuning: Tuning,
        axes: tuple[str, ...] = AXES,
        bank: PredictorBank | None = None,
    ) -> None:
        self.profile, self.tuning, self.axes = profile, tuning, axes
        self._bank = tuned_bank(profile, tuning, len(axes)) if bank is None else bank
        self._chains = {
            axis: AxisChain(profile, tuning, axis, predictor)
            for axis, predictor in zip(axes, self._bank.predictors, strict=True)
        }
        self._gate = BeamGate(tuning.gating, profile.ts_s)
        self._fault = False
        self._unstable: tuple[str, ...] = ()
        self._returning_ticks = 0  # ticks every axis has been returning for an unstable one
        self._return_ticks = profile.samples(UNSTABLE_HOME_S)
        self._still_mm = ReliabilityParams().min_motion_mm

    def _prediction_ok(self, ticks: dict[str, AxisTick]) -> bool:
        """Some axis moves, and the rule allows every axis that moves."""
        moving = [t for t in ticks.values() if not t.target_motion_mm < self._still_mm]
        return bool(moving) and all(t.prediction_ok for t in moving)

    def predictors_in_use(self) -> dict[str, str]:
        """Per axis: the predictor steering it now."""
        return {axis: c.predictor_in_use for axis, c in self._chains.items()}

    def latency(self) -> dict[str, tuple[float, LatencyEstimate]]:
        """Per axis: the latency compensated now (s) and the online estimate."""
        return {axis: (c.latency_s, c.latency_estimate) for axis, c in self._chains.items()}

    @property
    def faulted(self) -> bool:
        """A controller ran out of fallback; compensation stays off until ``rearm()``."""
        return self._fault

    @property
    def unstable_axes(self) -> tuple[str, ...]:
        """The axes whose closed loop kept failing (``AxisChain.loop_unstable``), latched
        once every axis had returned to where compensation started; compensation stays off
        until ``rearm()``. Empty when not latched."""
        return self._unstable

    def _latch_when_returned(self) -> None:
        """An axis' loop is unstable and every axis is returning: latch once all are back
        (or after ``UNSTABLE_HOME_S``), so that the latched stop leaves the couch there."""
        self._returning_ticks += 1
        chains = self._chains.values()
        if all(c.homed for c in chains) or self._returning_ticks >= self._return_ticks:
            self._unstable = tuple(a for a, c in self._chains.items() if c.loop_unstable)

    def rearm(self) -> None:
        """Clear a latched controller fault or unstable loop."""
        self._fault = False
        self._unstable = ()
        self._returning_ticks = 0
        for chain in self._chains.values():
            chain.clear_residual_stops()

    def step(self, couch_mm: np.ndarray, target_mm: np.ndarray | None, enabled: bool) -> TickOutput:
        """Advance every axis one tick.

        Parameters
        ----------
        couch_mm : ndarray, shape (len(axes),)
            Potentiometer readings (mm).
        target_mm : ndarray, shape (len(axes),), or None
            Tracker sample (mm), None while the marker is lost.
        enabled : bool
            Compensation requested.
        """
        run = enabled and not self._fault and not self._unstable
        home = any(c.loop_unstable for c in self._chains.values())
        self._bank.take(target_mm)
        ticks = {}
        for i, (axis, chain) in enumerate(self._chains.items()):
            sample = None if target_mm is None else float(target_mm[i])
            ticks[axis] = chain.step(float(couch_mm[i]), sample, run, home)
        if any(t.exhausted for t in ticks.values()):
            self._fault = True
        if home and not self._unstable:
            self._latch_when_returned()
        error = np.array([t.residual_mm for t in ticks.values()])
        beam_on = self._gate.step(error)
        return TickOutput(
            axes=ticks,
            beam_on=beam_on,
            compensating=any(t.compensating for t in ticks.values()),
            prediction_ok=self._prediction_ok(ticks),
            error_estimate_mm=dict(zip(self.axes, error.tolist(), strict=True)),
            marker_lost=any(c.marker_lost for c in self._chains.values()),
        )
