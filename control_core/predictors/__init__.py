"""Target-motion predictors, one per axis, all behind :class:`base.Predictor`.

Each predictor lives in its own module with a ``build(profile)`` function; this package
maps the names used in tuning and on the command line to those modules.
"""

from __future__ import annotations

import importlib

from control_core.predictors.base import Predictor
from control_core.profile import Profile

_MODULES: dict[str, str] = {
    "none": "hold",
    "cv-kalman": "cv_kalman",
    "ridge": "ridge",
    "nlms": "nlms",
    "wlms": "wlms",
    "harmonic": "harmonic",
    "auto": "auto",
}
PREDICTORS: tuple[str, ...] = tuple(_MODULES)


def make_predictor(name: str, profile: Profile) -> Predictor:
    """Build the predictor called ``name`` (one of :data:`PREDICTORS`) for one axis.

    Raises
    ------
    ValueError
        Naming the unknown predictor and the known ones.
    ProfileError
        If the profile's ``[predictors.<name>]`` overrides are invalid.
    """
    try:
        module = _MODULES[name]
    except KeyError:
        raise ValueError(f"unknown predictor {name!r}; known: {', '.join(PREDICTORS)}") from None
    return importlib.import_module(f"control_core.predictors.{module}").build(profile)


__all__ = ["PREDICTORS", "Predictor", "make_predictor"]
