"""Target-motion predictors, one per axis, all behind :class:`base.Predictor`.

Each predictor lives in its own module with a ``build(profile)`` function for one axis, or,
when the axes' predictors share a model, ``build_bank(profile, n_axes)``; this package maps
the names used in tuning and on the command line to those modules.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from control_core.predictors.base import Predictor, PredictorBank, SelfFedPredictor
from control_core.profile import Profile

_MODULES: dict[str, str] = {
    "none": "hold",
    "cv-kalman": "cv_kalman",
    "ridge": "ridge",
    "ridge-3d": "ridge_3d",
    "nlms": "nlms",
    "wlms": "wlms",
    "harmonic": "harmonic",
    "auto": "auto",
}
PREDICTORS: tuple[str, ...] = tuple(_MODULES)


def _module(name: str) -> ModuleType:
    try:
        module = _MODULES[name]
    except KeyError:
        raise ValueError(f"unknown predictor {name!r}; known: {', '.join(PREDICTORS)}") from None
    return importlib.import_module(f"control_core.predictors.{module}")


def make_predictor(name: str, profile: Profile) -> Predictor:
    """Build the predictor called ``name`` (one of :data:`PREDICTORS`) for one axis alone;
    a joint one feeds its model itself.

    Raises
    ------
    ValueError
        Naming the unknown predictor and the known ones.
    ProfileError
        If the profile's ``[predictors.<name>]`` overrides are invalid.
    """
    bank = make_bank(name, profile, 1)
    return SelfFedPredictor(bank) if bank.joint else bank.predictors[0]


def make_bank(name: str, profile: Profile, n_axes: int) -> PredictorBank:
    """Build predictor ``name`` for the ``n_axes`` axes of one chain (see
    :class:`~control_core.predictors.base.PredictorBank`); raises as :func:`make_predictor`."""
    module = _module(name)
    if hasattr(module, "build_bank"):
        return module.build_bank(profile, n_axes)
    return PredictorBank(tuple(module.build(profile) for _ in range(n_axes)))


__all__ = ["PREDICTORS", "Predictor", "PredictorBank", "make_bank", "make_predictor"]
