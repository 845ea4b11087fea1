"""``POST /api/compensation`` (operator): enable compensation, or ramp to rest; re-arm."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, ConfigDict

from server.api.deps import Operator, RuntimeDep

router = APIRouter()


class CompensationRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    enabled: bool
    rearm: bool = False
    """Clear the latched faults first (an operator's explicit re-arm)."""


class CompensationState(BaseModel):
    enabled: bool
    rearmed: list[str]
    faults: list[str]


@router.post("/api/compensation", responses={409: {}})
def post_compensation(
    runtime: RuntimeDep, user: Operator, request: CompensationRequest
) -> CompensationState:
    """Enable needs no latched fault, or ``rearm: true`` to clear them (409 otherwise)."""
    faults = runtime.loop.faults.codes()
    if request.enabled and faults and not request.rearm:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            detail=f'faults latched ({", ".join(faults)}): re-arm with "rearm": true',
        )
    cleared = runtime.set_compensation(request.enabled, request.rearm, user)
    remaining = list(runtime.loop.faults.codes())
    return CompensationState(enabled=request.enabled, rearmed=cleared, faults=remaining)
