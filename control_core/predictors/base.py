"""What every target-motion predictor implements, and how its parameters are read.

A predictor is fed one tracker sample per tick (or ``None`` when the tracker lost the
marker) and forecasts the target position a number of samples after the latest tick. The
chain negates and shifts these forecasts into the controller's reference. Units: mm, s;
leads are whole samples of the loop's sample time.

Parameters of a predictor live in a frozen dataclass with defaults in its own module; a
profile may override them in a ``[predictors.<name>]`` table, read by
:func:`params_from_profile`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np

from control_core.profile import Profile, ProfileError

P = TypeVar("P")


@runtime_checkable
class Predictor(Protocol):
    """One axis of target-motion prediction, stepped once per tick."""

    def update(self, z_mm: float | None) -> None:
        """Take this tick's tracker sample (mm), or ``None`` when there is none.

        ``None`` (marker loss) predicts through: the state advances by the motion model and
        is never pulled toward zero.
        """
        ...

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """Predicted target (mm) ``leads`` samples after the latest tick.

        ``leads`` is an int array, every element >= 0; lead 0 is the current estimate. The
        result has the shape of ``leads``; it is all zeros before the first valid sample.
        """
        ...

    def forecast_at(self, lead: int) -> float:
        """Predicted target (mm) ``lead >= 0`` samples after the latest tick: the same as
        ``forecast(np.array([lead]))[0]``, without an array's cost (the running scores of
        ``auto`` ask every candidate for one lead each tick)."""
        return float(self.forecast(np.array([lead]))[0])

    @property
    def ready(self) -> bool:
        """True once at least one valid sample has been taken since construction or reset."""
        ...

    def reset(self) -> None:
        """Forget every sample, as if newly built."""
        ...


class JointModel(Protocol):
    """A model shared by the predictors of several axes, fed each tick's whole frame."""

    def take(self, frame: np.ndarray | None) -> None:
        """Take one tick's tracker frame (mm, one value per axis of the bank), or None."""
        ...


@dataclasses.dataclass(frozen=True)
class PredictorBank:
    """One predictor per axis of a chain, built together.

    The predictors of a joint predictor (``ridge-3d``) share a model that must see each
    tick's whole tracker frame before any axis' predictor updates: call :meth:`take`, then
    update every axis' predictor with its own sample.
    """

    predictors: tuple[Predictor, ...]
    joint: tuple[JointModel, ...] = ()

    def take(self, frame: np.ndarray | None) -> None:
        """Give the joint models this tick's frame (mm per axis, None when the marker is
        lost); nothing to do for predictors of one axis each."""
        for model in self.joint:
            model.take(frame)


class SelfFedPredictor:
    """The predictor of a one-axis bank with joint models, feeding them its own samples: a
    joint predictor (or ``auto`` with one among its candidates) used on one axis alone.
    Its other attributes are the inner predictor's."""

    def __init__(self, bank: PredictorBank) -> None:
        (self.inner,) = bank.predictors
        self._bank = bank

    def update(self, z_mm: float | None) -> None:
        """Take this tick's sample (mm), or ``None``."""
        self._bank.take(None if z_mm is None else np.array([z_mm], dtype=float))
        self.inner.update(z_mm)

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """Predicted target (mm) ``leads`` samples after the latest tick."""
        return self.inner.forecast(leads)

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples, >= 0)."""
        return self.inner.forecast_at(lead)

    @property
    def ready(self) -> bool:
        """True once a valid sample has been taken since construction or reset."""
        return self.inner.ready

    def reset(self) -> None:
        """Forget every sample, as if newly built."""
        self.inner.reset()

    def __getattr__(self, name: str) -> Any:
        """Everything else the inner predictor shows (``trained``, ``auto``'s ``active``)."""
        return getattr(self.inner, name)


def valid_sample(z_mm: float | None) -> bool:
    """A usable tracker sample: present and finite."""
    return z_mm is not None and math.isfinite(z_mm)


def params_from_profile(cls: type[P], profile: Profile, name: str) -> P:
    """Build the parameter dataclass ``cls`` of predictor ``name`` from its defaults and the
    profile's ``[predictors.<name>]`` overrides.

    The dataclass checks its own ranges in ``__post_init__`` (raising ValueError).

    Raises
    ------
    ProfileError
        Naming ``predictors.<name>.<key>`` for an unknown key, a value of the wrong type or
        one out of range.
    """
    overrides: dict[str, Any] = dict(profile.predictors.get(name, {}))
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    where = f"profile {profile.name}: predictors.{name}"
    for key, value in overrides.items():
        if key not in fields:
            raise ProfileError(f"{where}.{key}: unknown parameter (known: {', '.join(fields)})")
        default = fields[key].default
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            overrides[key] = float(value)
        elif isinstance(default, tuple) and isinstance(value, list):
            overrides[key] = tuple(value)  # TOML arrays arrive as lists
        elif default is not dataclasses.MISSING and type(value) is not type(default):
            raise ProfileError(f"{where}.{key}: expected {type(default).__name__}, got {value!r}")
    try:
        return cls(**overrides)
    except ValueError as exc:
        raise ProfileError(f"{where}: {exc}") from None
