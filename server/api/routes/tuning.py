"""``GET /api/tuning`` (viewer), ``PUT /api/tuning`` (physicist)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError

from server.api.deps import Physicist, RuntimeDep, Viewer
from server.tuning_api import TuningPatch, TuningRejected, TuningView, view_of

router = APIRouter()


@router.get("/api/tuning")
def get_tuning(runtime: RuntimeDep, _: Viewer) -> TuningView:
    return view_of(runtime.loop.tuning)


@router.put("/api/tuning")
def put_tuning(runtime: RuntimeDep, user: Physicist, patch: TuningPatch) -> TuningView:
    """Partial update, validated whole, swapped in at a tick boundary, audited. 422 names the
    field at fault."""
    try:
        runtime.update_tuning(patch, user)
    except TuningRejected as exc:
        raise RequestValidationError(
            [{"loc": ("body", *exc.field.split(".")), "msg": exc.message, "type": "value_error"}]
        ) from None
    return view_of(runtime.loop.tuning)
