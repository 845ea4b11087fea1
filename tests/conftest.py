"""Shared fixtures: a running server (real loop, simulated couch, real SQLite) in-process."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from fastapi.testclient import TestClient

from server.api.app import create_app
from server.auth import Role
from server.runtime import Runtime
from server.settings import ServeSettings

PASSWORD = "correct-horse-battery"
ROLES = {"viewer": Role.VIEWER, "operator": Role.OPERATOR, "physicist": Role.PHYSICIST}


@dataclass
class LiveServer:
    client: TestClient
    runtime: Runtime
    tokens: dict[str, str]

    def headers(self, role: str | None) -> dict[str, str]:
        """Authorization header of a user with ``role`` (None: no header)."""
        return {} if role is None else {"Authorization": f"Bearer {self.tokens[role]}"}


def login(client: TestClient, name: str, password: str = PASSWORD) -> str:
    response = client.post("/api/token", data={"username": name, "password": password})
    assert response.status_code == 200, response.text
    return response.json()["access_token"]


@pytest.fixture(scope="module")
def live(tmp_path_factory) -> LiveServer:
    """One server per test module, with a user per role."""
    settings = ServeSettings(data_dir=tmp_path_factory.mktemp("data"), viser_port=0)
    runtime = Runtime(settings)
    for name, role in ROLES.items():
        runtime.users.add(name, role, PASSWORD)
    with TestClient(create_app(runtime)) as client:
        tokens = {name: login(client, name) for name in ROLES}
        yield LiveServer(client, runtime, tokens)
