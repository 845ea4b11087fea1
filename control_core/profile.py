"""Couch profile: every number that describes one couch, validated on load.

A profile is a frozen, validated object built from a mapping (parsed TOML). Reading the file
is the caller's job (``server.profiles``); this module only checks and exposes the values.
Units: mm, s, V. Voltages in ``plant``, ``compensator``, ``model`` and ``tuning`` are
*relative* to ``interface.v_zero`` (the voltage that requests no motion).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from control_core.piecewise import PiecewiseLinear

AXES: tuple[str, str, str] = ("lat", "long", "vert")
PLANT_MODELS: tuple[str, ...] = ("linear", "linear-dz", "friction", "nonlinear", "bilinear")

M = TypeVar("M", bound=BaseModel)


class ProfileError(ValueError):
    """A profile value is missing or out of range; the message names the key."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Interface(_Frozen):
    """The drive's velocity-request interface (absolute volts)."""

    v_min: float
    v_max: float
    v_zero: float
    max_velocity_mm_s: float = Field(gt=0, le=100)
    max_acceleration_mm_s2: float = Field(gt=0, le=2000)

    @model_validator(mode="after")
    def _ordered(self) -> Interface:
        if not self.v_min < self.v_zero < self.v_max:
            raise ValueError("need v_min < v_zero < v_max")
        return self

    @property
    def rel_min(self) -> float:
        """Lowest request relative to v_zero (V, < 0)."""
        return self.v_min - self.v_zero

    @property
    def rel_max(self) -> float:
        """Highest request relative to v_zero (V, > 0)."""
        return self.v_max - self.v_zero


class Axis(_Frozen):
    """One translational axis: potentiometers and range of motion."""

    fine_mm_per_v: float = Field(gt=0)
    coarse_mm_per_v: float = Field(gt=0)
    range_mm: tuple[float, float]

    @model_validator(mode="after")
    def _range(self) -> Axis:
        lo, hi = self.range_mm
        if not lo < 0 < hi:
            raise ValueError("range_mm must be [negative, positive] around the start position")
        return self


class Potentiometer(_Frozen):
    """Position read-back: ADC resolution and noise of the fine potentiometer."""

    adc_bits: int = Field(ge=8, le=32)
    adc_full_scale_v: float = Field(gt=0)
    noise_v: float = Field(ge=0)


class Bilinear(_Frozen):
    """Coefficients of the bilinear model, paper equation (1), per sample Ts."""

    a1: float = Field(gt=-1, lt=0)
    b0: float = Field(gt=0)
    eta01: float


class Plant(_Frozen):
    """The simulated couch (the truth the controller does not see)."""

    gain: float = Field(gt=0)
    time_constant_s: float = Field(gt=0, le=2)
    dead_zone_v: tuple[float, float]
    lut_v: tuple[float, ...]
    lut_mm_s: tuple[float, ...]
    coulomb_fraction: float = Field(gt=0, le=1)
    bilinear: Bilinear

    @model_validator(mode="after")
    def _check(self) -> Plant:
        lo, hi = self.dead_zone_v
        if not lo < 0 < hi:
            raise ValueError("dead_zone_v must be [negative, positive]")
        _check_curve("lut_v", self.lut_v, "lut_mm_s", self.lut_mm_s, invertible=False)
        return self


def _check_curve(
    v_name: str, volts: tuple, mm_s_name: str, speeds: tuple, *, invertible: bool
) -> None:
    """Raise ValueError naming the fields unless (volts, speeds) is a velocity curve: the same
    length >= 2, from (0 V, 0 mm/s), volts strictly increasing (and speeds too if it must
    have an inverse)."""
    if len(volts) != len(speeds) or len(volts) < 2:
        raise ValueError(f"{v_name} and {mm_s_name} need the same length, at least 2")
    if any(b <= a for a, b in zip(volts, volts[1:], strict=False)):
        raise ValueError(f"{v_name} must be strictly increasing")
    if invertible and any(b <= a for a, b in zip(speeds, speeds[1:], strict=False)):
        raise ValueError(f"{mm_s_name} must be strictly increasing (the curve is inverted)")
    if volts[0] != 0 or speeds[0] != 0:
        raise ValueError(f"{v_name}, {mm_s_name} must start at (0 V, 0 mm/s)")


def _check_curve_fits(c: Compensator, top_mm_s: float, rel_max_v: float) -> None:
    """Raise ValueError unless the compensator's velocity curve reaches the model's top speed
    ``top_mm_s`` (mm/s) and asks for it inside the interface (``rel_max_v``, V)."""
    if c.velocity_curve_mm_s[-1] < top_mm_s - 1e-9:
        raise ValueError(
            f"compensator.velocity_curve_mm_s ends at {c.velocity_curve_mm_s[-1]} mm/s, "
            f"below the model's top speed {top_mm_s:g} mm/s (model.gain_mm_s_per_v * v_max)"
        )
    volts_for = PiecewiseLinear(c.velocity_curve_v, c.velocity_curve_mm_s).inverse()
    request_v = c.pos_offset_v + volts_for(top_mm_s)
    if request_v > rel_max_v + 1e-9:
        raise ValueError(
            f"compensator: pos_offset_v + velocity_curve_v at the model's top speed "
            f"({request_v:g} V) exceeds the interface ({rel_max_v:g} V)"
        )


class Simulation(_Frozen):
    """What the simulated loop adds that the real system has."""

    plant: Literal["linear", "linear-dz", "friction", "nonlinear", "bilinear"]
    tracker_delay_s: float = Field(ge=0, le=2)
    drive_delay_s: float = Field(ge=0, le=1)
    extra_lag_s: float = Field(ge=0, le=1)
    tracker_noise_mm: float = Field(ge=0, le=5)


class Model(_Frozen):
    """The controller's linear model: velocity lag plus integrator, its drive delay, the
    tracker delay it assumes when ``tuning.latency_s`` is ``"auto"``, and how long it
    predicts through marker loss before the couch ramps to rest (``marker_hold_s``)."""

    gain_mm_s_per_v: float = Field(gt=0)
    time_constant_s: float = Field(gt=0, le=2)
    drive_delay_s: float = Field(ge=0, le=1)
    tracker_delay_s: float = Field(ge=0, le=2)
    marker_hold_s: float = Field(default=0.5, ge=0, le=5)


class Torque(_Frozen):
    """Motor-torque constraint -t_max <= theta1 (theta2 u - theta3 v) <= t_max."""

    theta1: float = Field(gt=0)
    theta2: float = Field(gt=0)
    theta3: float = Field(ge=0)
    t_max: float = Field(gt=0)


class Compensator(_Frozen):
    """Dead-zone inverse, paper section 2.6.

    ``velocity_curve_v`` / ``velocity_curve_mm_s``: the couch's measured steady velocity
    (mm/s, either direction) for a request that many volts beyond the dead-zone edge (step
    tests, paper 2.3.6). When given, the gains beyond the edges follow it instead of the
    constant ``f_pos``, ``f_neg`` (the paper's "functions of the PSS velocity"); empty: the
    constant gains.
    """

    small_offset_v: float = Field(ge=0, le=0.5)
    pos_offset_v: float = Field(ge=0)
    neg_offset_v: float = Field(ge=0)
    f_pos: float = Field(gt=0)
    f_neg: float = Field(gt=0)
    velocity_curve_v: tuple[float, ...] = ()
    velocity_curve_mm_s: tuple[float, ...] = ()

    @model_validator(mode="after")
    def _check(self) -> Compensator:
        if self.velocity_curve_v or self.velocity_curve_mm_s:
            _check_curve(
                "velocity_curve_v",
                self.velocity_curve_v,
                "velocity_curve_mm_s",
                self.velocity_curve_mm_s,
                invertible=True,
            )
        return self


class Observer(_Frozen):
    """Couch position/velocity observer noise model (steady-state Kalman)."""

    measurement_noise_mm: float = Field(gt=0)
    velocity_noise_mm_s: float = Field(gt=0)


class CvKalman(_Frozen):
    """Constant-velocity Kalman predictor (paper 2.5)."""

    accel_noise_mm_s2: float = Field(gt=0)
    measurement_noise_mm: float = Field(gt=0)


class Pid(_Frozen):
    """Gains of the PID baselines, on error in mm, output in V."""

    kp: float = Field(ge=0)
    ki: float = Field(ge=0)
    kd: float = Field(ge=0)
    derivative_filter_s: float = Field(gt=0)


class AxisTuning(_Frozen):
    q: float = Field(ge=0, le=1e6)
    r: float = Field(ge=1e-6, le=1e6)


class Gating(_Frozen):
    method: Literal["current", "predictive"]
    threshold_mm: float = Field(ge=0.1, le=5)
    min_on_s: float = Field(ge=0, le=10)
    min_off_s: float = Field(ge=0, le=10)
    order: int = Field(ge=1, le=3)
    n_past: int = Field(ge=4, le=100)
    n_future: int = Field(ge=1, le=50)
    short_period_s: float = Field(gt=0, le=10)

    @model_validator(mode="after")
    def _fit(self) -> Gating:
        if self.n_past <= self.order:
            raise ValueError("n_past must exceed the polynomial order")
        return self


PredictorName = Literal[
    "none", "cv-kalman", "ridge", "ridge-3d", "nlms", "wlms", "harmonic", "auto"
]
"""The predictors a tuning may name (``control_core.predictors.PREDICTORS``)."""


class Tuning(_Frozen):
    """What a physicist tunes; one frozen object swapped in at a tick boundary."""

    latency_s: Annotated[float, Field(ge=0, le=1.5)] | Literal["auto"]
    horizon_s: float = Field(ge=0.04, le=1.0)
    predictor: PredictorName = "cv-kalman"
    controller: Literal["mpc", "pid", "pid-ff", "smith-pid", "none"] = "mpc"
    axes: dict[Literal["lat", "long", "vert"], AxisTuning]
    gating: Gating

    @model_validator(mode="after")
    def _all_axes(self) -> Tuning:
        missing = [a for a in AXES if a not in self.axes]
        if missing:
            raise ValueError(f"axes.{missing[0]} is missing")
        return self


class DriveMap(_Frozen):
    """The couch drive's analog I/O front end on Modbus TCP (DESIGN.md's default map).

    Velocity requests are int16 in ``velocity_counts_per_v`` (mV); potentiometer voltages
    int32 in ``position_counts_per_v`` (µV), high word first, in two input registers from
    the address given.
    """

    unit_id: int = Field(1, ge=0, le=247)
    coil_enable: int = Field(0, ge=0)
    coil_beam_permit: int = Field(1, ge=0)
    holding_velocity: tuple[int, int, int] = (0, 1, 2)
    holding_heartbeat: int = Field(3, ge=0)
    input_fine: tuple[int, int, int] = (0, 2, 4)
    input_coarse: tuple[int, int, int] = (6, 8, 10)
    input_status: int = Field(12, ge=0)
    input_counter: int = Field(13, ge=0)
    velocity_counts_per_v: float = Field(1000.0, gt=0)
    position_counts_per_v: float = Field(1e6, gt=0)
    timeout_s: float = Field(0.008, gt=0, le=0.02)
    """Longest wait for one Modbus exchange (s): well inside one tick."""
    max_failures: int = Field(3, ge=1, le=50)
    """Failed exchanges in a row that make ``drive_comm_lost``."""
    watchdog_s: float = Field(0.1, gt=0, le=1)
    """The drive's own watchdog: velocity zeroed when the heartbeat stops changing this long."""
    coarse_tolerance_mm: float = Field(2.0, gt=0)
    """Largest disagreement between the fine and the coarse potentiometer (mm)."""


class Tracker(_Frozen):
    """The tracking system's OpenIGTLink stream."""

    device_name: str = Field("TargetToCouch", min_length=1, max_length=20)
    max_speed_mm_s: float = Field(200.0, gt=0, le=5000)
    """A sample implying a faster target motion than this is rejected as a jump (mm/s)."""
    silence_s: float = Field(0.2, gt=0, le=5)
    """No sample for this long is marker loss (s)."""


class Table(_Frozen):
    """The couch table top as the 3D view draws it (mm)."""

    width_mm: float = Field(530.0, gt=0, le=2000)
    """Across the couch (lat)."""
    length_mm: float = Field(2000.0, gt=0, le=4000)
    """Along the couch (long)."""
    thickness_mm: float = Field(50.0, gt=0, le=500)
    """Top to bottom (vert)."""
    top_below_isocentre_mm: float = Field(100.0, ge=0, le=1000)
    """Height of the isocentre above the top surface at zero couch displacement."""


class Solver(_Frozen):
    """OSQP settings of the MPC."""

    max_iter: int = Field(4000, ge=1, le=100_000)
    """Iteration limit; a solve that reaches it counts as failed (then the shifted plan is
    used for a few ticks, then ``solver_failure`` latches)."""


class Profile(_Frozen):
    name: str
    description: str = ""
    ts_s: float = Field(gt=0.001, le=0.1)
    interface: Interface
    axes: dict[Literal["lat", "long", "vert"], Axis]
    potentiometer: Potentiometer
    plant: Plant
    simulation: Simulation
    model: Model
    torque: Torque
    compensator: Compensator
    observer: Observer
    cv_kalman: CvKalman
    pid: Pid
    predictors: dict[str, dict[str, float | int | bool | str | list[str]]] = {}
    solver: Solver = Solver()
    drive: DriveMap = DriveMap()
    tracker: Tracker = Tracker()
    table: Table = Table()
    tuning: Tuning

    @model_validator(mode="after")
    def _consistent(self) -> Profile:
        missing = [a for a in AXES if a not in self.axes]
        if missing:
            raise ValueError(f"axes.{missing[0]} is missing")
        c, i = self.compensator, self.interface
        lo, hi = self.plant.dead_zone_v
        if not (i.rel_min < lo and hi < i.rel_max):
            raise ValueError("plant.dead_zone_v must lie inside the interface range")
        if c.f_pos * i.rel_max + c.pos_offset_v > i.rel_max + 1e-9:
            raise ValueError("compensator: f_pos * v_max + pos_offset_v exceeds the interface")
        if c.f_neg * -i.rel_min + c.neg_offset_v > -i.rel_min + 1e-9:
            raise ValueError("compensator: f_neg * |v_min| + neg_offset_v exceeds the interface")
        if c.velocity_curve_v:
            _check_curve_fits(c, self.model.gain_mm_s_per_v * i.rel_max, i.rel_max)
        return self

    def samples(self, seconds: float) -> int:
        """Whole samples in a duration (rounded to nearest), >= 0."""
        return max(0, round(seconds / self.ts_s))


def _location(error: dict[str, Any]) -> str:
    return ".".join(str(p) for p in error["loc"]) or "(top level)"


def parse_profile(data: Mapping[str, Any], source: str) -> Profile:
    """Validate a parsed profile mapping.

    Parameters
    ----------
    data : mapping
        The parsed TOML document.
    source : str
        Where it came from (a path), used in error messages.

    Raises
    ------
    ProfileError
        Naming the source and the first offending key.
    """
    try:
        return Profile.model_validate(dict(data))
    except ValidationError as exc:
        first = exc.errors()[0]
        msg = first["msg"].removeprefix("Value error, ")
        raise ProfileError(f"{source}: {_location(first)}: {msg}") from None


def with_changes(obj: M, source: str, **changes: Any) -> M:
    """A validated copy of a profile part with some fields changed.

    ``model_copy(update=...)`` skips validation; this does not.

    Raises
    ------
    ProfileError
        Naming ``source`` and the offending field.
    """
    try:
        return type(obj).model_validate({**obj.model_dump(), **changes})
    except ValidationError as exc:
        first = exc.errors()[0]
        msg = first["msg"].removeprefix("Value error, ")
        raise ProfileError(f"{source}: {_location(first)}: {msg}") from None
