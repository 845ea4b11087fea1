"""The tuning as the REST API shows and changes it (DESIGN.md ``GET/PUT /api/tuning``).

``TuningView`` is the whole tuning; ``TuningPatch`` a partial update with the same shape,
where every field is optional, unknown fields are refused and values are range-checked.
``apply_patch`` builds the new validated ``control_core`` ``Tuning``; the loop swaps it in
at a tick boundary.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError, WithJsonSchema

from control_core.profile import PredictorName, Tuning

ControllerName = Literal["mpc", "pid", "pid-ff", "smith-pid", "none"]
AxisName = Literal["lat", "long", "vert"]
LATENCY_RANGE_S = (0.02, 1.5)


def _latency(value: Any) -> float | Literal["auto"]:
    """``"auto"``, or a number of seconds within ``LATENCY_RANGE_S``; one error naming the
    field otherwise (not one per alternative of a union)."""
    lo, hi = LATENCY_RANGE_S
    if value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f'must be "auto" or a number of seconds ({lo}–{hi} s)')
    if not lo <= value <= hi:
        raise ValueError(f'must be between {lo} and {hi} s, or "auto"')
    return float(value)


Latency = Annotated[
    float | Literal["auto"],
    PlainValidator(_latency),
    WithJsonSchema(
        {
            "anyOf": [
                {"type": "number", "minimum": LATENCY_RANGE_S[0], "maximum": LATENCY_RANGE_S[1]},
                {"const": "auto"},
            ]
        }
    ),
]
"""Total latency compensated (s), or ``"auto"`` (estimated online)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class AxisPatch(_Strict):
    q: float | None = Field(None, ge=0, le=1e6, description="tracking weight Q (≥ 0)")
    r: float | None = Field(None, ge=1e-6, le=1e6, description="control weight R (≥ 1e-6)")


class PredictorPatch(_Strict):
    name: PredictorName | None = Field(None, description="motion predictor")


class GatingPatch(_Strict):
    method: Literal["current", "predictive"] | None = None
    threshold_mm: float | None = Field(None, ge=0.1, le=5.0, description="mm")
    min_on_s: float | None = Field(None, ge=0, le=10, description="s")
    min_off_s: float | None = Field(None, ge=0, le=10, description="s")
    order: int | None = Field(None, ge=1, le=3, description="predictive fit order")
    n_past: int | None = Field(None, ge=4, le=100, description="samples fitted")
    n_future: int | None = Field(None, ge=1, le=50, description="samples predicted")


class TuningPatch(_Strict):
    """A partial tuning change; absent fields keep their value."""

    latency_s: Latency | None = None
    horizon_s: float | None = Field(
        None, ge=0.04, le=1.0, description="MPC horizon (s); 1 s is 50 samples, ~2 ms a tick"
    )
    controller: ControllerName | None = None
    predictor: PredictorPatch | None = None
    axes: dict[AxisName, AxisPatch] | None = None
    gating: GatingPatch | None = None


class TuningView(BaseModel):
    """The whole tuning in the API's shape."""

    latency_s: float | Literal["auto"]
    horizon_s: float
    controller: str
    predictor: dict[str, str]
    axes: dict[str, dict[str, float]]
    gating: dict[str, Any]


class TuningRejected(ValueError):
    """A patch that makes no valid tuning; ``field`` is the dotted path at fault."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def view_of(tuning: Tuning) -> TuningView:
    data = tuning.model_dump()
    data["predictor"] = {"name": data["predictor"]}
    return TuningView.model_validate(data)


def _merge(base: dict[str, Any], patch: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in patch.items():
        merged[key] = _merge(base[key], value) if isinstance(value, dict) else value
    return merged


def apply_patch(tuning: Tuning, patch: TuningPatch) -> Tuning:
    """The tuning with the patch applied, validated as a whole.

    Raises
    ------
    TuningRejected
        When the combination is invalid (e.g. ``gating.n_past`` not above ``gating.order``).
    """
    changes = patch.model_dump(exclude_none=True)
    if "predictor" in changes:
        changes["predictor"] = changes["predictor"].get("name", tuning.predictor)
    try:
        return Tuning.model_validate(_merge(tuning.model_dump(), changes))
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "tuning"
        raise TuningRejected(field, first["msg"].removeprefix("Value error, ")) from None


def flatten(view: TuningView) -> dict[str, Any]:
    """Dotted paths to values: ``{"axes.long.q": 1.0, …}``."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for key, item in value.items():
                walk(f"{prefix}.{key}" if prefix else key, item)
        else:
            out[prefix] = value

    walk("", view.model_dump())
    return out


def changes(old: Tuning, new: Tuning) -> tuple[dict[str, Any], dict[str, Any]]:
    """The fields that differ, as (old values, new values) keyed by dotted path."""
    before, after = flatten(view_of(old)), flatten(view_of(new))
    keys = [k for k in after if before.get(k) != after[k]]
    return {k: before.get(k) for k in keys}, {k: after[k] for k in keys}
