"""The REST and websocket API in-process: auth matrix, tuning, validation, telemetry, sessions."""

from __future__ import annotations

import csv
import io
import time

import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect

from server.log_format import log_header
from tests.conftest import PASSWORD, login

ROLE_ORDER = ("viewer", "operator", "physicist")

CONTRACT_COLUMNS = ["t", "beam_on", "compensating"] + [
    f"{axis}_{field}"
    for axis in ("lat", "long", "vert")
    for field in ("target_mm", "couch_mm", "predicted_mm", "error_mm", "u_v", "drive_v")
]


def endpoints(session_id: int) -> list[tuple[str, str, str, dict | None]]:
    """Every endpoint with the lowest role allowed: (method, path, role, JSON body)."""
    return [
        ("GET", "/api/me", "viewer", None),
        ("GET", "/api/status", "viewer", None),
        ("GET", "/api/tuning", "viewer", None),
        ("PUT", "/api/tuning", "physicist", {}),
        ("POST", "/api/compensation", "operator", {"enabled": False}),
        ("GET", "/api/audit", "operator", None),
        ("GET", "/api/sessions", "viewer", None),
        ("GET", f"/api/sessions/{session_id}", "viewer", None),
        ("GET", f"/api/sessions/{session_id}/log.csv", "viewer", None),
        ("POST", f"/api/sessions/{session_id}/stop", "operator", None),
        ("POST", "/api/sessions", "operator", {"label": "matrix"}),
    ]


@pytest.fixture(scope="module")
def recorded_session(live) -> int:
    """A short finished session to read back."""
    client = live.client
    response = client.post(
        "/api/sessions", json={"label": "fixture"}, headers=live.headers("operator")
    )
    assert response.status_code == 201
    session_id = response.json()["id"]
    time.sleep(0.5)
    assert (
        client.post(
            f"/api/sessions/{session_id}/stop", headers=live.headers("operator")
        ).status_code
        == 200
    )
    return session_id


def test_health_needs_no_token(live):
    assert live.client.get("/api/health").json() == {"status": "ok"}


@pytest.mark.parametrize("role", [None, *ROLE_ORDER])
def test_auth_matrix(live, recorded_session, role):
    """401 without a token, 403 below the endpoint's role, allowed (not 401/403) otherwise."""
    for method, path, needed, body in endpoints(recorded_session):
        response = live.client.request(method, path, json=body, headers=live.headers(role))
        if role is None:
            expected = {401}
        elif ROLE_ORDER.index(role) < ROLE_ORDER.index(needed):
            expected = {403}
        else:
            expected = None
        if expected is None:
            assert response.status_code not in (401, 403), (method, path, role, response.text)
            assert response.status_code < 500, (method, path, role, response.text)
        else:
            assert response.status_code in expected, (method, path, role, response.status_code)
        if method == "POST" and path == "/api/sessions" and response.status_code == 201:
            stop = f"/api/sessions/{response.json()['id']}/stop"
            assert live.client.post(stop, headers=live.headers("operator")).status_code == 200


def test_invalid_token_is_401(live):
    response = live.client.get("/api/status", headers={"Authorization": "Bearer not-a-token"})
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"


def test_wrong_password_is_401(live):
    response = live.client.post("/api/token", data={"username": "viewer", "password": "wrong"})
    assert response.status_code == 401


def test_repeated_failures_lock_the_name_out(live):
    live.runtime.users.add("locked", live.runtime.users.list()[0].role, PASSWORD)
    codes = [
        live.client.post("/api/token", data={"username": "locked", "password": "nope"}).status_code
        for _ in range(5)
    ]
    assert codes == [401] * 5
    response = live.client.post("/api/token", data={"username": "locked", "password": PASSWORD})
    assert response.status_code == 429
    assert 50 <= int(response.headers["retry-after"]) <= 60


def test_status_has_the_loop_figures(live):
    body = live.client.get("/api/status", headers=live.headers("viewer")).json()
    loop = body["loop"]
    for key in ("rate_hz", "ticks", "deadline_misses", "jitter_p99_ms", "step_p99_ms"):
        assert key in loop
    assert loop["ticks"] > 0
    assert 40 < loop["rate_hz"] < 55
    assert loop["blas_threads"] == 1  # server.realtime: many would stall the loop
    assert body["beam"] in ("on", "off")
    assert set(body["axes"]) == {"lat", "long", "vert"}
    assert body["drive"]["state"] == "active"


HOLD_REASONS = {None, "learning", "still", "prediction", "residual"}


def test_status_and_telemetry_say_why_the_rule_holds_an_axis(live):
    """The built-in paper-sinusoid moves long and vert only: once its motion has been
    scored (about 2 s), lat is held as still, in the status and in every telemetry frame."""
    headers = live.headers("viewer")
    deadline = time.monotonic() + 30
    while live.client.get("/api/status", headers=headers).json()["loop"]["ticks"] < 150:
        assert time.monotonic() < deadline, "the loop did not run 150 ticks in 30 s"
        time.sleep(0.2)
    axes = live.client.get("/api/status", headers=headers).json()["axes"]
    assert axes["lat"]["hold_reason"] == "still"
    assert {axes[a]["hold_reason"] for a in ("long", "vert")} <= HOLD_REASONS
    with live.client.websocket_connect(f"/ws/telemetry?token={live.tokens['viewer']}") as ws:
        frames = [ws.receive_json() for _ in range(10)]
    for frame in frames:
        assert set(frame["hold_reasons"]) == {"lat", "long", "vert"}
        assert set(frame["hold_reasons"].values()) <= HOLD_REASONS
        assert frame["hold_reasons"]["lat"] == "still"


def test_tuning_round_trip_is_audited(live):
    headers = live.headers("physicist")
    before = live.client.get("/api/tuning", headers=headers).json()
    new_q = before["axes"]["long"]["q"] + 1.5
    response = live.client.put(
        "/api/tuning",
        json={"axes": {"long": {"q": new_q}}, "gating": {"threshold_mm": 1.5}},
        headers=headers,
    )
    assert response.status_code == 200, response.text
    after = live.client.get("/api/tuning", headers=headers).json()
    assert after["axes"]["long"]["q"] == new_q
    assert after["gating"]["threshold_mm"] == 1.5
    assert after["axes"]["lat"] == before["axes"]["lat"]
    assert live.runtime.loop.tuning.axes["long"].q == new_q  # the loop runs it
    entry = live.client.get("/api/audit", headers=headers).json()[0]
    assert entry["user"] == "physicist" and entry["action"] == "tuning"
    assert entry["old"] == {"axes.long.q": before["axes"]["long"]["q"], "gating.threshold_mm": 1.0}
    assert entry["new"] == {"axes.long.q": new_q, "gating.threshold_mm": 1.5}


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"axes": {"long": {"q": -1}}}, ["body", "axes", "long", "q"]),  # negative
        ({"axes": {"vert": {"r": 0}}}, ["body", "axes", "vert", "r"]),  # R must be > 0
        ({"gating": {"threshold_mm": 7.5}}, ["body", "gating", "threshold_mm"]),  # range
        ({"horizon_s": 2.0}, ["body", "horizon_s"]),
        ({"horizon_s": "long"}, ["body", "horizon_s"]),  # wrong type
        ({"gating": {"method": "psychic"}}, ["body", "gating", "method"]),
        ({"predictor": {"name": "oracle"}}, ["body", "predictor", "name"]),
        ({"colour": "red"}, ["body", "colour"]),  # unknown field
        ({"axes": {"long": {"q": 1, "gain": 2}}}, ["body", "axes", "long", "gain"]),
        ({"axes": {"roll": {"q": 1}}}, ["body", "axes", "roll"]),
        ({"gating": {"order": 4}}, ["body", "gating", "order"]),
        ({"latency_s": 0.04}, ["body", "latency_s"]),  # shorter than the drive delay
    ],
)
def test_invalid_tuning_is_422_naming_the_field(live, body, field):
    headers = live.headers("physicist")
    before = live.client.get("/api/tuning", headers=headers).json()
    response = live.client.put("/api/tuning", json=body, headers=headers)
    assert response.status_code == 422, response.text
    locations = [e["loc"][: len(field)] for e in response.json()["detail"]]
    assert field in locations, response.json()
    assert live.client.get("/api/tuning", headers=headers).json() == before


@pytest.mark.parametrize("value", [9.0, 0.001, "soon", True, [0.3]])
def test_invalid_latency_is_one_error_at_latency_s(live, value):
    """Not one error per alternative of "number or auto": the page shows it at the field."""
    response = live.client.put(
        "/api/tuning", json={"latency_s": value}, headers=live.headers("physicist")
    )
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert [e["loc"] for e in detail] == [["body", "latency_s"]], detail
    assert "auto" in detail[0]["msg"]


def test_compensation_enables_and_is_audited(live):
    headers = live.headers("operator")
    response = live.client.post("/api/compensation", json={"enabled": True}, headers=headers)
    assert response.status_code == 200 and response.json()["enabled"] is True
    time.sleep(0.1)
    assert live.runtime.loop.enabled
    live.client.post("/api/compensation", json={"enabled": False}, headers=headers)
    actions = [
        (e["action"], e["new"]) for e in live.client.get("/api/audit", headers=headers).json()
    ]
    assert ("compensation", False) in actions and ("compensation", True) in actions


def test_compensation_body_is_validated(live):
    response = live.client.post(
        "/api/compensation", json={"enabled": "yes"}, headers=live.headers("operator")
    )
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "enabled"]


def test_telemetry_streams_at_least_45_frames_a_second(live):
    with live.client.websocket_connect(f"/ws/telemetry?token={live.tokens['viewer']}") as ws:
        ws.receive_json()  # the first frame: the subscription is live
        start = time.perf_counter()
        frames = [ws.receive_json() for _ in range(100)]
        elapsed = time.perf_counter() - start
    assert 100 / elapsed >= 45
    ticks = [f["tick"] for f in frames]
    assert ticks == sorted(ticks) and len(set(ticks)) == 100
    assert set(CONTRACT_COLUMNS) <= set(frames[0])


def test_telemetry_decimates(live):
    with live.client.websocket_connect(
        f"/ws/telemetry?token={live.tokens['viewer']}&decimate=5"
    ) as ws:
        ticks = [ws.receive_json()["tick"] for _ in range(5)]
    assert all(t % 5 == 0 for t in ticks)
    # every 5th tick; a tick the loop itself skipped (deadline miss) leaves a longer gap
    assert all(b - a >= 5 for a, b in zip(ticks, ticks[1:], strict=False))


def test_telemetry_refuses_without_a_valid_token(live):
    for query in ("", "?token=bogus"):
        with (
            pytest.raises(WebSocketDisconnect) as excinfo,
            live.client.websocket_connect(f"/ws/telemetry{query}") as ws,
        ):
            ws.receive_json()
        assert excinfo.value.code == 1008


def test_session_of_20_s_keeps_98_percent_of_ticks(live):
    """Every tick the loop ran during the session is a row; ticks the loop skipped because
    the machine stalled it are deadline misses, counted apart (bench/serve.py reports them
    beside an empty loop's misses on the same machine)."""
    headers = live.headers("operator")
    stats = live.runtime.loop.stats
    ticks_before, misses_before = stats.ticks, stats.deadline_misses
    response = live.client.post("/api/sessions", json={"label": "20 s"}, headers=headers)
    session_id = response.json()["id"]
    time.sleep(20.0)
    stopped = live.client.post(f"/api/sessions/{session_id}/stop", headers=headers).json()
    ticks_run = stats.ticks - ticks_before
    misses = stats.deadline_misses - misses_before
    assert stopped["status"] == "clean" and stopped["rows_lost"] == 0
    response = live.client.get(f"/api/sessions/{session_id}/log.csv", headers=headers)
    assert response.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(response.text)))
    header, data = rows[0], rows[1:]
    assert header == log_header()
    assert set(CONTRACT_COLUMNS) <= set(header)
    assert len(data) >= 0.98 * ticks_run
    t = np.array([float(r[0]) for r in data])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    # The log's own clock (loop time): from the first row to the last, the 20 s slept plus
    # however late the stop request came on a loaded machine; every tick missing from it is
    # one the loop skipped and counted, not a row lost.
    span_ticks = round(t[-1] / 0.02) + 1
    assert 19.8 * 50 <= span_ticks <= 22.0 * 50, span_ticks
    skipped = int(np.sum(np.round(np.diff(t) / 0.02) - 1))
    assert skipped <= misses, (skipped, misses)
    meta = live.client.get(f"/api/sessions/{session_id}", headers=headers).json()
    assert meta["rows"] == len(data)
    assert [e["action"] for e in meta["audit"]][:1] == ["session.start"]


def test_session_metadata_records_profile_and_tuning_history(live):
    headers = live.headers("physicist")
    session_id = live.client.post("/api/sessions", json={"label": "tuned"}, headers=headers).json()[
        "id"
    ]
    live.client.put("/api/tuning", json={"axes": {"vert": {"r": 12.0}}}, headers=headers)
    live.client.post(f"/api/sessions/{session_id}/stop", headers=headers)
    current = live.client.get("/api/tuning", headers=headers).json()
    meta = live.client.get(f"/api/sessions/{session_id}", headers=headers).json()
    assert meta["profile_name"] == meta["profile"]["name"] == "elekta-precise-clinical"
    assert meta["tuning_at_start"]["axes"]["lat"] == current["axes"]["lat"]
    assert meta["tuning_at_start"]["axes"]["vert"]["r"] != 12.0
    tuning = [e for e in meta["audit"] if e["action"] == "tuning"]
    assert tuning and tuning[0]["new"] == {"axes.vert.r": 12.0}


def test_second_session_while_recording_is_409(live):
    headers = live.headers("operator")
    first = live.client.post("/api/sessions", json={"label": "a"}, headers=headers).json()["id"]
    try:
        assert (
            live.client.post("/api/sessions", json={"label": "b"}, headers=headers).status_code
            == 409
        )
    finally:
        live.client.post(f"/api/sessions/{first}/stop", headers=headers)


def test_unknown_session_is_404(live):
    headers = live.headers("viewer")
    assert live.client.get("/api/sessions/99999", headers=headers).status_code == 404
    assert live.client.get("/api/sessions/99999/log.csv", headers=headers).status_code == 404


def test_a_fresh_token_works_after_login(live):
    token = login(live.client, "viewer")
    me = live.client.get("/api/me", headers={"Authorization": f"Bearer {token}"}).json()
    assert me == {"name": "viewer", "role": "viewer"}


def test_logout_ends_only_that_token(live):
    token, other = login(live.client, "viewer"), login(live.client, "viewer")
    response = live.client.post("/api/logout", headers={"Authorization": f"Bearer {token}"})
    assert response.status_code == 204
    assert (
        live.client.get("/api/me", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    )
    assert (
        live.client.get("/api/me", headers={"Authorization": f"Bearer {other}"}).status_code == 200
    )
    assert live.client.post("/api/logout").status_code == 401
