"""The FastAPI application: routers, and a lifespan that owns the runtime's start and stop."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI

from server.api.pages import mount_pages
from server.api.routes import compensation, health, sessions, status, telemetry, token, tuning
from server.runtime import Runtime

ROUTERS = (health, token, status, tuning, compensation, sessions, telemetry)


def create_app(runtime: Runtime, on_started: Callable[[], None] | None = None) -> FastAPI:
    """The app serving ``runtime``; starting the app starts the loop (then calls
    ``on_started``), stopping it ramps the couch to rest and closes the session."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await asyncio.to_thread(runtime.start, asyncio.get_running_loop())
        if on_started is not None:
            on_started()
        try:
            yield
        finally:
            await asyncio.to_thread(runtime.stop)

    app = FastAPI(
        title="couchtrack",
        summary="Couch-based respiratory motion compensation",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.state.runtime = runtime
    for module in ROUTERS:
        app.include_router(module.router)
    mount_pages(app)
    return app
