"""Sessions: start and stop recording (operator), list, metadata, CSV log (viewer)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import Operator, RuntimeDep, Viewer
from server.storage import SessionActive, SessionNotFound, StorageError

router = APIRouter()


class SessionRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    label: str = Field(min_length=1, max_length=200)


class SessionCreated(BaseModel):
    id: int


def _not_found(session_id: int) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no session {session_id}")


@router.post("/api/sessions", status_code=201, responses={409: {}})
def start_session(runtime: RuntimeDep, user: Operator, request: SessionRequest) -> SessionCreated:
    """Start recording every tick; 409 while another session records."""
    try:
        return SessionCreated(id=runtime.start_session(request.label, user))
    except SessionActive as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None


@router.post("/api/sessions/{session_id}/stop", responses={404: {}, 409: {}})
def stop_session(runtime: RuntimeDep, user: Operator, session_id: int) -> dict:
    """Stop recording (the log is flushed first) and measure the session's latency (in
    ``stats.latency``); 409 if that session is not recording."""
    if runtime.recorder.active_session_id != session_id:
        runtime_session(runtime, session_id)  # 404 if unknown
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail=f"session {session_id} is not recording"
        )
    try:
        return runtime.stop_session(user).to_json()
    except StorageError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None


@router.get("/api/sessions")
def list_sessions(runtime: RuntimeDep, _: Viewer) -> list[dict]:
    return [s.to_json() for s in runtime.recorder.sessions()]


def runtime_session(runtime, session_id: int) -> dict:
    try:
        return runtime.recorder.session(session_id).to_json()
    except SessionNotFound:
        raise _not_found(session_id) from None


@router.get("/api/sessions/{session_id}", responses={404: {}})
def get_session(runtime: RuntimeDep, _: Viewer, session_id: int) -> dict:
    """Metadata (start, stop, clean or interrupted, statistics), the profile and the tuning
    it started with, and the session's audit trail (tuning history and every other
    change)."""
    info = runtime_session(runtime, session_id)
    return {
        **info,
        **runtime.recorder.session_setup(session_id),
        "audit": runtime.recorder.session_audit(session_id),
    }


@router.get(
    "/api/sessions/{session_id}/log.csv",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/csv": {}}}, 404: {}},
)
def get_session_log(runtime: RuntimeDep, _: Viewer, session_id: int) -> StreamingResponse:
    """One row per tick, the contract's columns, streamed."""
    runtime_session(runtime, session_id)
    return StreamingResponse(
        runtime.recorder.iter_log_csv(session_id),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="session-{session_id}.csv"'},
    )
