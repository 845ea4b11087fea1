"""``WS /ws/telemetry?token=…&decimate=N`` (viewer): one JSON frame per (N-th) tick."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket, WebSocketDisconnect, status

from server.auth import Role

router = APIRouter()

MAX_DECIMATE = 50


@router.websocket("/ws/telemetry")
async def telemetry(websocket: WebSocket, token: str = "", decimate: int = 1) -> None:
    """Closes with 1008 (policy violation) for a missing or invalid token or a bad
    ``decimate`` (1–50)."""
    runtime = websocket.app.state.runtime
    user = runtime.tokens.resolve(token) if token else None
    if user is None or user.role < Role.VIEWER:
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="invalid token")
        return
    if not 1 <= decimate <= MAX_DECIMATE:
        await websocket.close(
            code=status.WS_1008_POLICY_VIOLATION, reason=f"decimate must be 1–{MAX_DECIMATE}"
        )
        return
    await websocket.accept()
    async with runtime.telemetry.subscribe(decimate) as client:
        try:
            while True:
                await websocket.send_text(await client.queue.get())
        except (WebSocketDisconnect, RuntimeError):
            return
