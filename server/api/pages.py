"""The static pages: the operator page (``web/``) at ``/`` and viser's prebuilt 3D client at
``/viser/`` (so the 3D view loads from the API's origin; its websocket stays on viser's own
port, opened with ``/viser/?websocket=ws://HOST:PORT``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path, PurePosixPath

import viser
from fastapi import FastAPI, HTTPException, status
from starlette.responses import Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

WEB_DIR = Path(str(resources.files("web")))
"""The operator page's files (installed with the wheel as package data of ``web``)."""
VISER_CLIENT_DIR = Path(viser.__file__).parent / "client" / "build"
"""viser's browser client, bundled in its wheel (one self-contained index.html)."""
PAGE_SUFFIXES = frozenset({".html", ".css", ".js", ".svg"})
"""What the page is made of; anything else in ``web/`` (its ``__init__.py``) is not served."""


class PageFiles(StaticFiles):
    """``StaticFiles`` serving only the page's own kinds of file (``PAGE_SUFFIXES``)."""

    async def get_response(self, path: str, scope: Scope) -> Response:
        suffix = PurePosixPath(path).suffix
        if suffix and suffix not in PAGE_SUFFIXES:
            raise HTTPException(status.HTTP_404_NOT_FOUND)
        return await super().get_response(path, scope)


def mount_pages(app: FastAPI) -> None:
    """Mount both; call after the API routers, so ``/api`` and ``/ws`` match first."""
    app.mount("/viser", StaticFiles(directory=VISER_CLIENT_DIR, html=True), name="viser")
    app.mount("/", PageFiles(directory=WEB_DIR, html=True), name="web")
