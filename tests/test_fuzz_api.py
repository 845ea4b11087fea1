"""Property-based fuzzing of the REST API (schemathesis) against the real app in-process.

The ``live`` fixture (tests/conftest.py) owns the app's lifespan through its ``TestClient``:
the control loop really runs while schemathesis fires generated requests at every operation
of the OpenAPI schema. Schemathesis reaches the app through its own in-process ASGI transport,
which would also start (and, at each test's teardown, stop) the lifespan of the app it is
given; it is given a view of the same app that declines the lifespan scope, so the one
runtime is started once, by ``live``, and stays up across the tests of this module.

The schema is loaded at import (``@schema.parametrize()`` needs it then; the document
depends on the routes only, not on the runtime, so an app built around no runtime serves
it). ``schemathesis.pytest.from_fixture`` would load it from the fixture instead, but fails
with this pytest (9.2: schemathesis 4.32 reads the removed ``Node._nodeid``).

The check is ``not_a_server_error``: whatever is generated, no operation answers 5xx (or
raises). Authenticated as the physicist (every role check passes, the real handlers run,
including PUT /api/tuning, POST /api/compensation and POST /api/sessions acting on the live
loop), then a smaller unauthenticated run. Afterwards the server must still be healthy.
"""

from __future__ import annotations

import time

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from server.api.app import create_app

PUBLIC = ("/api/health", "/api/token")
"""The operations that need no token; every other one must never succeed without one."""

FUZZ_SETTINGS = {
    "deadline": None,
    "suppress_health_check": [
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.data_too_large,
    ],
    "database": None,
    "derandomize": True,
}


def without_lifespan(app):
    """``app`` for every scope but ``lifespan``, which it declines (returns before receiving
    a message: the ASGI way of saying "no lifespan support"), so that a second runner of
    the same app does not start or stop the runtime the ``live`` fixture already runs."""

    async def asgi(scope, receive, send):
        if scope["type"] == "lifespan":
            return
        await app(scope, receive, send)

    return asgi


schema = schemathesis.openapi.from_dict(create_app(None).openapi())  # never started


@pytest.fixture(scope="module")
def app(live):
    return without_lifespan(live.client.app)


@settings(max_examples=25, **FUZZ_SETTINGS)
@schema.parametrize()
def test_no_server_error_as_physicist(case, app, live):
    case.call_and_validate(app=app, headers=live.headers("physicist"), checks=[not_a_server_error])


@settings(max_examples=8, **FUZZ_SETTINGS)
@schema.parametrize()
def test_no_server_error_unauthenticated(case, app):
    response = case.call_and_validate(app=app, checks=[not_a_server_error])
    if case.operation.path not in PUBLIC:
        assert not 200 <= response.status_code < 300, (case.method, case.path, response.text)


def test_server_still_healthy_after_fuzzing(live):
    client = live.client
    assert client.get("/api/health").json() == {"status": "ok"}
    assert live.runtime.loop.running
    ticks = live.runtime.loop.stats.ticks
    time.sleep(0.2)
    assert live.runtime.loop.stats.ticks > ticks  # still ticking, not only alive
    response = client.get("/api/status", headers=live.headers("viewer"))
    assert response.status_code == 200, response.text
    assert response.json()["drive"]["state"]
    assert client.get("/api/tuning", headers=live.headers("viewer")).status_code == 200
