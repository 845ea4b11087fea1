"""The static pages: the operator page at ``/`` and viser's client at ``/viser/``, from the
API's origin; the status tells the page where viser's websocket listens."""

from __future__ import annotations

import pytest

from server.api.pages import PAGE_SUFFIXES, WEB_DIR


def test_the_operator_page_is_served_at_the_root(live):
    response = live.client.get("/")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    assert response.text == (WEB_DIR / "index.html").read_text()


def test_every_page_file_is_served(live):
    files = [p for p in WEB_DIR.iterdir() if p.suffix in PAGE_SUFFIXES]
    assert len(files) >= 1
    for path in files:
        response = live.client.get(f"/{path.name}")
        assert response.status_code == 200, path.name
        assert response.content == path.read_bytes(), path.name


@pytest.mark.parametrize(
    "path", ["/__init__.py", "/__pycache__/", "/missing.js", "/../pyproject.toml"]
)
def test_nothing_else_is_served(live, path):
    assert live.client.get(path).status_code == 404


def test_viser_client_is_served_under_viser(live):
    response = live.client.get("/viser/")
    assert response.status_code == 200
    assert "<html" in response.text.lower() and "viser" in response.text.lower()


def test_the_api_still_wins_over_the_page(live):
    assert live.client.get("/api/health").json() == {"status": "ok"}
    assert live.client.get("/api/status").status_code == 401


def test_status_names_the_viewer_port_and_the_profile(live):
    status = live.client.get("/api/status", headers=live.headers("viewer")).json()
    assert status["scene"]["port"] == live.runtime.scene.port > 0
    assert status["profile"] == live.runtime.profile.name == "elekta-precise-clinical"
