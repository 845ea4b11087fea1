"""``GET /api/status`` (viewer) and ``GET /api/audit`` (operator)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from server.api.deps import Operator, RuntimeDep, Viewer

router = APIRouter()


@router.get("/api/status")
def get_status(runtime: RuntimeDep, _: Viewer) -> dict:
    """Loop figures, beam, compensation, drive, per-axis error, latched faults."""
    return runtime.status()


@router.get("/api/audit")
def get_audit(
    runtime: RuntimeDep, _: Operator, limit: Annotated[int, Query(ge=1, le=1000)] = 200
) -> list[dict]:
    """The audit trail, newest first."""
    return runtime.recorder.audit_trail(limit)
