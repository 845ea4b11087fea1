"""The operator page in a real browser (headless Debian Chromium through Playwright) against a
real ``couchtrack serve`` subprocess: what each role sees, live readouts and charts, tuning
through the panel (applied, audited, and refused with the field's error), sessions with their
downloads, the embedded 3D view, layout and keyboard use. Every test fails on a console
error, an uncaught page error or a request that leaves this machine.

The tests know the page only by the ids and data attributes of its DOM contract
(``#residual-long``, ``[data-field="axes.long.q"]``, ``[data-error=…]``, …) and by the REST
calls it makes. Screenshots go to ``$COUCHTRACK_ARTIFACTS_DIR`` or ``.artifacts/dashboard/``.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import re
import signal
import statistics
import time
import urllib.parse

import pytest
from playwright import sync_api
from playwright.sync_api import expect

from tests.browser import (
    CHROMIUM,
    PASSWORD,
    ROLES,
    PageWatch,
    artifacts_dir,
    canvas_pixels,
    launch_chromium,
    log_in,
    number_in,
    number_pattern,
    png_colours,
    start_dashboard,
    wait_until,
)

if not CHROMIUM.exists():  # an error, not a skip: scripts/test installs it
    raise RuntimeError(f"no Chromium at {CHROMIUM}: run scripts/setup-browser (Debian's chromium)")

expect.set_options(timeout=15_000)  # a 2-core machine with scheduler stalls

AXES = ("lat", "long", "vert")
TUNING_FIELDS = (
    "latency_s",
    "horizon_s",
    "predictor.name",
    "gating.method",
    "gating.threshold_mm",
    "gating.min_on_s",
    "gating.min_off_s",
    *(f"axes.{axis}.{weight}" for axis in AXES for weight in ("q", "r")),
)
SELECTS = {
    "predictor.name": {
        "none",
        "cv-kalman",
        "ridge",
        "ridge-3d",
        "nlms",
        "wlms",
        "harmonic",
        "auto",
    },
    "gating.method": {"current", "predictive"},
}
OPERATOR_CONTROLS = (
    "#compensate-on",
    "#compensate-off",
    "#rearm",
    "#session-label",
    "#session-start",
    "#session-stop",
)
EVERYONE_SEES = (
    "#status-strip",
    "#loop-rate",
    "#loop-jitter",
    "#loop-misses",
    "#profile-name",
    "#beam-state",
    "#compensating-state",
    *(f"#residual-{axis}" for axis in AXES),
    *(f"#predictor-{axis}" for axis in AXES),
    *(f"canvas#chart-{axis}" for axis in AXES),
    "iframe#viewer",
    "section#sessions-panel",
    "table#sessions-table",
    "#user-name",
    "#user-role",
    "button#logout",
)
LOG_COLUMNS = (
    "t",
    "beam_on",
    "compensating",
    *(
        f"{axis}_{name}"
        for axis in AXES
        for name in ("target_mm", "couch_mm", "predicted_mm", "error_mm", "u_v", "drive_v")
    ),
)
READOUT = re.compile(r"\s*[+\-\u2212]?\d+(?:\.\d+)?\s*(?:mm)?\s*")
"""A residual readout: a signed number, optionally with its unit ("+0.12", "−1.30 mm")."""
DASH = "\u2013"
"""What a readout shows when the value is unknown (the marker lost): an en dash."""
KNOWN = re.compile(r"^\s*[^\s\u2013]")
"""A value shown, not empty nor a dash."""
HAS_NUMBER = re.compile(r"\d")
TICK_S = 0.02


# ---- fixtures ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory):
    """One server for the module, with a user per role (name = role)."""
    server = start_dashboard(tmp_path_factory.mktemp("dashboard"))
    yield server
    server.process.close()


@pytest.fixture(scope="module")
def browser():
    playwright = sync_api.sync_playwright().start()
    try:
        chromium = launch_chromium(playwright)
        yield chromium
        chromium.close()
    finally:
        playwright.stop()


@pytest.fixture
def watch() -> PageWatch:
    return PageWatch()


@pytest.fixture
def real_3d() -> None:
    """Asked for by the tests that need viser's real client in the 3D view."""


STUB_3D = "<!doctype html><title>3D view</title><p>3D view stubbed in this test"


def _stub_3d(route) -> None:
    route.fulfill(status=200, content_type="text/html", body=STUB_3D)


@pytest.fixture
def page(request, browser, watch):
    """A fresh context and page per test; at teardown, no console error, no page error and
    no request to any host but this one.

    viser's client renders WebGL in software, which takes most of a 2-core machine: tests
    that do not ask for the ``real_3d`` fixture get a blank page in its iframe instead."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    context.set_default_timeout(15_000)
    if "real_3d" not in request.fixturenames:
        context.route(lambda url: urllib.parse.urlsplit(url).path.startswith("/viser/"), _stub_3d)
    watch.attach(context)
    tab = context.new_page()
    watch.attach_page(tab)
    yield tab
    context.close()
    problems = watch.problems()
    assert not problems, "the page reported:\n" + "\n".join(problems)


def screenshot(page, name: str) -> None:
    page.screenshot(path=str(artifacts_dir() / f"{name}.png"), full_page=True)


def at_path(data: dict, path: str):
    for key in path.split("."):
        data = data[key]
    return data


def tuning_audit(dashboard) -> list[dict]:
    return [e for e in dashboard.audit(200) if e["action"] == "tuning"]


def wait_loaded(page) -> None:
    """Until the status strip shows the first poll's figures."""
    expect(page.locator("#loop-rate")).to_have_text(HAS_NUMBER)


def wait_tuning_loaded(page) -> None:
    """Until the tuning panel shows the server's values (before that, an edit is overwritten
    by the first GET /api/tuning)."""
    for path in TUNING_FIELDS:
        expect(page.locator(f'[data-current="{path}"]'), path).to_have_text(KNOWN)


def shown_faults(page) -> set[str]:
    return set(page.eval_on_selector_all("ul#faults li.fault", "ls => ls.map(l => l.dataset.code)"))


def field(page, path: str):
    return page.locator(f'[data-field="{path}"]')


def error_of(page, path: str):
    return page.locator(f'[data-error="{path}"]')


def is_audit_get(request) -> bool:
    return request.method == "GET" and urllib.parse.urlsplit(request.url).path == "/api/audit"


def is_tuning_put(request) -> bool:
    return request.method == "PUT" and urllib.parse.urlsplit(request.url).path == "/api/tuning"


# ---- login and roles ---------------------------------------------------------------------


@pytest.mark.parametrize("role", list(ROLES))
def test_each_role_sees_its_controls_and_no_others(page, dashboard, role):
    log_in(page, dashboard, role)
    wait_loaded(page)
    expect(page.locator("#login-form")).to_be_hidden()
    expect(page.locator("#user-role")).to_have_text(role)
    expect(page.locator("#user-name")).to_have_text(role)
    expect(page.locator("body")).to_have_attribute("data-role", role)
    for selector in EVERYONE_SEES:
        expect(page.locator(selector), selector).to_be_visible()
    for selector in OPERATOR_CONTROLS:
        control = expect(page.locator(selector), f"{selector} for {role}")
        control.to_be_hidden() if role == "viewer" else control.to_be_visible()
    panel = expect(page.locator("section#tuning-panel"), f"tuning panel for {role}")
    if role != "physicist":
        panel.to_be_hidden()
        screenshot(page, f"role-{role}-1280x800")
        return
    panel.to_be_visible()
    wait_tuning_loaded(page)
    tuning = dashboard.tuning()
    for path in TUNING_FIELDS:
        value = at_path(tuning, path)
        expect(field(page, path), path).to_be_visible()
        current = page.locator(f'[data-current="{path}"]')
        expect(current, path).to_have_text(re.compile(r"\S"))
        shown, entered = current.inner_text(), field(page, path).input_value()
        if isinstance(value, str):  # a name, or latency "auto"
            assert shown.strip() == value, (path, shown, value)
            assert entered.strip() == value, (path, entered, value)
        else:
            assert number_in(shown) == pytest.approx(value), (path, shown, value)
            assert number_in(entered) == pytest.approx(value), (path, entered, value)
        expect(error_of(page, path), path).to_have_count(1)
        expect(error_of(page, path), path).to_have_text("")
    for path, choices in SELECTS.items():
        assert field(page, path).evaluate("e => e.tagName") == "SELECT", path
        options = field(page, path).locator("option").evaluate_all("os => os.map(o => o.value)")
        assert set(options) == choices, (path, options)
    expect(page.locator("form#tuning-form")).to_have_attribute("novalidate", "")
    expect(page.locator("button#tuning-apply")).to_be_visible()
    expect(page.locator("ul#audit-list")).to_be_attached()
    screenshot(page, f"role-{role}-1280x800")


def test_wrong_password_shows_the_error_and_no_app(page, dashboard, watch):
    watch.expect_http_error(401, "/api/token")
    page.goto(dashboard.url("/"))
    page.fill("#login-username", "viewer")
    page.fill("#login-password", "not-the-password")
    page.click("#login-submit")
    expect(page.locator("#login-error")).to_be_visible()
    expect(page.locator("#login-error")).to_contain_text(re.compile("password", re.I))
    expect(page.locator("#app")).to_be_hidden()
    expect(page.locator("#login-form")).to_be_visible()
    assert page.locator("body").get_attribute("data-role") in (None, "")


def test_locked_out_login_says_how_long(page, dashboard, watch):
    """After five failures the name is locked (429); the page passes on how long."""
    statuses = [dashboard.try_login("nobody", "wrong-password") for _ in range(5)]
    assert set(statuses) <= {401, 429}, statuses
    watch.expect_http_error(429, "/api/token")
    page.goto(dashboard.url("/"))
    page.fill("#login-username", "nobody")
    page.fill("#login-password", "wrong-password")
    page.click("#login-submit")
    expect(page.locator("#login-error")).to_contain_text(re.compile(r"\d+\s*s"))
    expect(page.locator("#app")).to_be_hidden()


def test_keyboard_only_login_and_logout(page, dashboard):
    page.goto(dashboard.url("/"))
    page.locator("#login-username").focus()
    page.keyboard.type("operator")
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "login-password"
    page.keyboard.type(PASSWORD)
    page.keyboard.press("Enter")
    expect(page.locator("#app")).to_be_visible()
    expect(page.locator("#user-role")).to_have_text("operator")
    with page.expect_request(lambda r: urllib.parse.urlsplit(r.url).path == "/api/logout") as out:
        page.click("button#logout")
    expect(page.locator("#login-form")).to_be_visible()
    expect(page.locator("#app")).to_be_hidden()
    token = out.value.headers["authorization"].removeprefix("Bearer ")
    wait_until(
        page,
        lambda: dashboard.call_with_token("GET", "/api/me", token)[0] == 401,
        what="the page's token refused after logout",
    )
    page.reload()
    expect(page.locator("#login-form")).to_be_visible()
    expect(page.locator("#app")).to_be_hidden()


# ---- compensation and live readouts ------------------------------------------------------


def test_operator_switches_compensation_off_and_on(page, dashboard, watch):
    watch.expect_http_error(409, "/api/compensation")  # a stall may latch deadline_miss
    log_in(page, dashboard, "operator")
    wait_loaded(page)

    def is_compensation(response) -> bool:
        return urllib.parse.urlsplit(response.url).path == "/api/compensation"

    with page.expect_response(is_compensation) as answer:
        page.click("#compensate-off")
    assert answer.value.request.post_data_json["enabled"] is False
    assert answer.value.status == 200, answer.value.text()
    assert not dashboard.status()["enabled"]
    expect(page.locator("#compensating-state")).to_have_attribute("data-compensating", "false")
    dashboard.call("POST", "/api/compensation", "operator", {"enabled": False, "rearm": True})
    with page.expect_response(is_compensation) as answer:
        page.click("#compensate-on")
    body = answer.value.request.post_data_json
    assert body["enabled"] is True, body
    if answer.value.status == 409:  # latched in between: the page must offer the re-arm
        expect(page.locator("li.fault[data-code]").first).to_be_visible()
        expect(page.locator("#rearm")).to_be_enabled()
        with page.expect_response(is_compensation) as answer:
            page.click("#rearm")
        assert answer.value.request.post_data_json.get("rearm") is True
    assert answer.value.status == 200, answer.value.text()
    wait_until(page, lambda: dashboard.status()["enabled"], what="enabled true")

    def shows_state() -> bool:
        status = dashboard.status()
        if status["faults"]:  # compensation stopped by a latched fault: it must show
            codes = {f["code"] for f in status["faults"]}
            return codes <= shown_faults(page) and page.locator("#rearm").is_enabled()
        state = page.locator("#compensating-state").get_attribute("data-compensating")
        return state == ("true" if status["compensating"] else "false")

    wait_until(page, shows_state, what="the page's compensation state or faults")
    wait_until(
        page,
        lambda: page.locator("#rearm").is_enabled() == bool(dashboard.status()["faults"]),
        what="#rearm enabled exactly while faults are latched",
    )


def _is_red(rgb: str) -> bool:
    r, g, b = (int(float(x)) for x in re.findall(r"[\d.]+", rgb)[:3])
    return r >= 150 and r - g >= 60 and r - b >= 60


def test_latched_fault_is_listed_in_red_and_rearmed(page, dashboard):
    """Stopping the server's process for 0.6 s makes its loop miss 30 ticks in a row: a
    ``deadline_miss`` fault latches, shows in ``ul#faults``, and ``#rearm`` clears it."""
    log_in(page, dashboard, "operator")
    wait_loaded(page)
    dashboard.compensate()
    dashboard.process.signal(signal.SIGSTOP)
    try:
        page.wait_for_timeout(600)
    finally:
        dashboard.process.signal(signal.SIGCONT)
    codes = wait_until(
        page,
        lambda: {f["code"] for f in dashboard.status()["faults"]},
        what="a latched fault",
    )
    assert "deadline_miss" in codes, codes
    fault = page.locator('ul#faults li.fault[data-code="deadline_miss"]')
    expect(fault).to_be_visible()
    colours = page.evaluate(  # in one go: the list is redrawn at every status poll
        """sel => { const s = getComputedStyle(document.querySelector(sel));
                    return [s.color, s.backgroundColor]; }""",
        'ul#faults li.fault[data-code="deadline_miss"]',
    )
    assert any(_is_red(c) for c in colours), f"li.fault not red: {colours}"
    expect(page.locator("#rearm")).to_be_enabled()

    def is_compensation(response) -> bool:
        return urllib.parse.urlsplit(response.url).path == "/api/compensation"

    with page.expect_response(is_compensation) as answer:
        page.click("#rearm")
    assert answer.value.status == 200, answer.value.text()
    assert answer.value.request.post_data_json.get("rearm") is True
    assert "deadline_miss" in answer.value.json()["rearmed"]
    # this machine's own stalls may latch another; the list follows the server's
    wait_until(
        page,
        lambda: shown_faults(page) == {f["code"] for f in dashboard.status()["faults"]},
        what="ul#faults = the server's latched faults",
    )


_SAMPLE = """
async ([ids, canvas, seconds, atLeast]) => {
  const samples = [];
  const hashes = [];
  const end = performance.now() + seconds * 1000;
  const latest = end + 10000;
  while ((performance.now() < end || samples.length < atLeast) && performance.now() < latest) {
    samples.push(ids.map(id => document.getElementById(id).textContent));
    const c = document.getElementById(canvas);
    const data = new Uint32Array(
      c.getContext('2d').getImageData(0, 0, c.width, c.height).data.buffer);
    let h = 2166136261;
    for (let i = 0; i < data.length; i += 7) h = Math.imul(h ^ data[i], 16777619) >>> 0;
    hashes.push(h);
    await new Promise(r => setTimeout(r, 150));
  }
  return [samples, hashes];
}
"""


def _live_window(page) -> tuple[list[list[str]], list[str], list[int]]:
    """3 s (at least 8 samples) of the residual readouts, the loop rate and chart-long's
    pixel hash, sampled in the page every 150 ms."""
    ids = [*(f"residual-{axis}" for axis in AXES), "loop-rate"]
    samples, hashes = page.evaluate(_SAMPLE, [ids, "chart-long", 3.0, 8])
    columns = [list(c) for c in zip(*samples, strict=True)]
    return columns[:3], columns[3], hashes


def _changing(texts: list[str]) -> set[float]:
    return {number_in(t) for t in texts if t != DASH}


def test_live_readouts_charts_and_loop_rate(page, dashboard, watch):
    """The built-in sinusoid moves long and vert; its marker-loss zone blanks the residual
    ("–") for up to 0.8 s at a time, so a window may be taken again (three at most)."""
    dashboard.compensate()
    log_in(page, dashboard, "viewer")
    wait_loaded(page)
    for _attempt in range(3):
        residuals, rates, hashes = _live_window(page)
        for axis, texts in zip(AXES, residuals, strict=True):
            for text in texts:
                assert text == DASH or READOUT.fullmatch(text), f"#residual-{axis}: {text!r}"
            assert all(abs(v) < 100 for v in _changing(texts)), (axis, texts)
        if all(len(_changing(residuals[AXES.index(a)])) >= 3 for a in ("long", "vert")):
            break
    else:
        raise AssertionError(f"residuals long/vert barely changed in 3 windows: {residuals}")
    assert len(rates) >= 8, rates
    assert 40 <= statistics.median(number_in(t) for t in rates) <= 60, rates
    assert len(set(hashes)) >= 3, f"chart-long repainted {len(set(hashes))} times in 3 s"

    telemetry = [url for url in watch.frames if "/ws/telemetry" in url]
    assert telemetry, f"no telemetry websocket: {list(watch.frames)}"
    assert max(watch.frames[url] for url in telemetry) >= 25, watch.frames

    for axis in AXES:
        pixels = canvas_pixels(page, f"canvas#chart-{axis}")
        assert pixels is not None, axis
        area = pixels["width"] * pixels["height"]
        assert area >= 200 * 80, (axis, pixels)
        assert pixels["ink"] >= max(500, area // 200), f"chart-{axis} nearly blank: {pixels}"
        assert pixels["colours"] >= 3, (axis, pixels)

    status = dashboard.status()
    expect(page.locator("#profile-name")).to_have_text(status["profile"])
    beam = page.locator("#beam-state")
    expect(beam).to_have_text(re.compile(r"^\s*(ON|OFF)\s*$"))
    assert beam.get_attribute("data-beam") == beam.inner_text().strip().lower()
    assert page.locator("#compensating-state").get_attribute("data-compensating") in (
        "true",
        "false",
    )
    assert number_in(page.locator("#loop-jitter").inner_text()) >= 0
    misses = page.locator("#loop-misses").inner_text()
    assert re.fullmatch(r"\s*\d+\s*", misses), misses
    for axis in AXES:
        wait_until(
            page,
            lambda axis=axis: (
                page.locator(f"#predictor-{axis}").inner_text().strip()
                == dashboard.status()["axes"][axis]["predictor"]
            ),
            what=f"#predictor-{axis} = the server's",
        )
        expect(page.locator(f"#predictor-error-{axis}")).to_have_text(re.compile(r"\S"))
    expect(page.locator("#latency-estimate")).to_have_text(re.compile(r"\S"))


def _frame(**changes) -> dict:
    """A telemetry frame's fields that the compensation detail reads."""
    frame = {
        "faults": [],
        "enabled": True,
        "target_seen": True,
        "compensating": False,
        "prediction_ok": False,
        "hold_reasons": dict.fromkeys(AXES),
    }
    return {**frame, **changes}


DETAILS = [
    (
        _frame(hold_reasons={"lat": "still", "long": "learning", "vert": "learning"}),
        "held: long, vert: learning the breathing",
    ),
    (
        _frame(
            compensating=True, hold_reasons={"lat": "prediction", "long": None, "vert": "residual"}
        ),
        "tracking the target (held: vert: residual worse than standing still; "
        "lat: prediction worse than standing still)",
    ),
    (
        _frame(hold_reasons={"lat": "still", "long": None, "vert": None}),
        "waiting for the prediction",
    ),
    (_frame(prediction_ok=True), "starting"),
    (_frame(enabled=False, hold_reasons=dict.fromkeys(AXES, "residual")), "disabled"),
    (
        _frame(faults=["deadline_miss"], hold_reasons=dict.fromkeys(AXES, "residual")),
        "held: fault latched",
    ),
]


def test_compensation_detail_names_the_held_axes_and_why(page, dashboard):
    """The page's own module, in the browser, words each reason the rule holds an axis."""
    log_in(page, dashboard, "viewer")
    wait_loaded(page)
    texts = page.evaluate(
        "async (frames) => {"
        " const { compensationDetail } = await import('/readouts.js');"
        " return frames.map((frame) => compensationDetail(frame)); }",
        [frame for frame, _ in DETAILS],
    )
    assert texts == [text for _, text in DETAILS]


# ---- tuning ------------------------------------------------------------------------------


def test_physicist_changes_q_applied_audited_and_shown(page, dashboard):
    before = dashboard.tuning()
    old = before["axes"]["long"]["q"]
    new = 2.5 if old != 2.5 else 3.5
    log_in(page, dashboard, "physicist")
    wait_tuning_loaded(page)
    field(page, "axes.long.q").fill(f"{new:g}")
    events = []  # ("audit" | "put", monotonic s), in the order Playwright delivers them

    def on_request(request) -> None:
        if is_audit_get(request):
            events.append(("audit", time.monotonic()))

    def on_response(response) -> None:
        if is_tuning_put(response.request):
            events.append(("put", time.monotonic()))

    page.on("request", on_request)
    page.on("response", on_response)
    # the apply answers once the new chain has warmed up on 10 s of inputs: seconds, under load
    with page.expect_response(lambda r: is_tuning_put(r.request)) as sent:
        page.click("#tuning-apply")
    assert sent.value.request.post_data_json == {"axes": {"long": {"q": new}}}, "only the field"

    def audit_refreshed_after_the_answer() -> bool:
        answered = next(t for what, t in events if what == "put")
        return any(what == "audit" and 0 <= t - answered < 5.0 for what, t in events)

    # then the audit list refreshes at once, not at its next 10 s poll
    wait_until(page, audit_refreshed_after_the_answer, timeout_s=5.0, what="the audit refresh")
    expect(page.locator("#tuning-message")).to_contain_text("applied")

    expected = copy.deepcopy(before)
    expected["axes"]["long"]["q"] = new
    assert dashboard.tuning() == expected

    entries = [e for e in tuning_audit(dashboard) if e["new"] == {"axes.long.q": new}]
    assert len(entries) == 1, entries
    assert entries[0]["user"] == "physicist"
    assert entries[0]["old"] == {"axes.long.q": old}

    change = rf"{number_pattern(old)}\s*(?:→|->)\s*{number_pattern(new)}"
    item = page.locator("ul#audit-list li").filter(has_text="axes.long.q")
    item = item.filter(has_text=re.compile(change)).filter(has_text="physicist")
    expect(item.first).to_be_visible()
    current = page.locator('[data-current="axes.long.q"]')
    expect(current).to_have_text(re.compile(number_pattern(new)))
    assert number_in(current.inner_text()) == pytest.approx(new)
    expect(error_of(page, "axes.long.q")).to_have_text("")


def test_invalid_tuning_shows_the_field_error_and_changes_nothing(page, dashboard, watch):
    watch.expect_http_error(422, "/api/tuning")
    before, audit_before = dashboard.tuning(), tuning_audit(dashboard)
    log_in(page, dashboard, "physicist")
    wait_tuning_loaded(page)
    threshold = field(page, "gating.threshold_mm")
    original = f"{before['gating']['threshold_mm']:g}"
    assert number_in(threshold.input_value()) == pytest.approx(before["gating"]["threshold_mm"])
    threshold.fill("9")
    with page.expect_request(is_tuning_put) as sent:
        page.click("#tuning-apply")
    assert sent.value.post_data_json == {"gating": {"threshold_mm": 9}}
    error = error_of(page, "gating.threshold_mm")
    expect(error).to_have_text(re.compile(r"\b5(\.0+)?\b"))  # names the limit
    expect(threshold).to_have_attribute("aria-invalid", "true")
    message = page.locator("#tuning-message")
    expect(message).to_have_text(re.compile(r"\S"))
    assert "applied" not in message.inner_text().lower().replace("not applied", "")
    for path in TUNING_FIELDS:
        if path != "gating.threshold_mm":
            expect(error_of(page, path), path).to_have_text("")
    screenshot(page, "tuning-error")
    assert dashboard.tuning() == before
    assert tuning_audit(dashboard) == audit_before

    threshold.fill(original)
    for path, bad in (("axes.lat.r", "abc"), ("latency_s", "fast")):
        if field(page, path).get_attribute("type") == "number":
            continue  # a number input cannot hold text: nothing to send
        field(page, path).fill(bad)
        with page.expect_request(is_tuning_put) as sent:
            page.click("#tuning-apply")
        body = sent.value.post_data_json
        assert at_path(body, path) is not None, f"{path}={bad!r} was sent as {body}"
        expect(error_of(page, path), path).to_have_text(re.compile(r"\S"))
        expect(field(page, path), path).to_have_attribute("aria-invalid", "true")
        expect(error_of(page, "gating.threshold_mm")).to_have_text("")  # fixed: cleared
        assert threshold.get_attribute("aria-invalid") != "true"
        value = at_path(before, path)
        field(page, path).fill(value if isinstance(value, str) else f"{value:g}")
    assert dashboard.tuning() == before
    assert tuning_audit(dashboard) == audit_before


# ---- sessions ----------------------------------------------------------------------------


def test_session_start_stop_and_downloads(page, dashboard, tmp_path):
    label = "browser test session"
    log_in(page, dashboard, "operator")
    wait_loaded(page)
    status0 = dashboard.status()
    page.fill("#session-label", label)

    def is_sessions_post(response) -> bool:
        return (
            response.request.method == "POST"
            and urllib.parse.urlsplit(response.url).path == "/api/sessions"
        )

    with page.expect_response(is_sessions_post) as started:
        page.click("#session-start")
    assert started.value.status == 201, started.value.text()
    session_id = started.value.json()["id"]
    assert started.value.request.post_data_json == {"label": label}
    row = page.locator(f'table#sessions-table tbody tr[data-session-id="{session_id}"]')
    cells = row.locator("td")
    expect(row).to_be_visible()
    expect(cells.nth(0)).to_have_text(label)
    expect(cells.nth(3)).to_have_text(re.compile(r"recording"))
    wait_until(
        page,
        lambda: dashboard.status()["loop"]["ticks"] >= status0["loop"]["ticks"] + 125,
        timeout_s=30,
        what="2.5 s of ticks",
    )
    with page.expect_response(
        lambda r: r.url.endswith(f"/api/sessions/{session_id}/stop")
    ) as stopped:
        page.click("#session-stop")
    assert stopped.value.status == 200, stopped.value.text()
    expect(cells.nth(3)).to_have_text(re.compile(r"clean"))
    status1 = dashboard.status()
    info = next(s for s in dashboard.get("/api/sessions", "viewer") if s["id"] == session_id)
    assert info["status"] == "clean" and info["label"] == label
    duration = info["duration_s"]
    assert duration > 2.0, info
    assert number_in(cells.nth(2).inner_text()) == pytest.approx(duration, abs=0.51)
    for i, axis in enumerate(AXES):
        rmse = info["stats"]["axes"].get(axis, {}).get("rmse_mm")
        if rmse is not None:
            shown = cells.nth(4 + i).inner_text()
            assert number_in(shown) == pytest.approx(rmse, abs=0.011), (axis, shown, rmse)
        # held while moving; "still" only in the title
        held = info["stats"]["axes"][axis]["held_fraction"]
        cell = cells.nth(7 + i)
        moving = 100 * (held["learning"] + held["prediction"] + held["residual"])
        assert number_in(cell.inner_text()) == pytest.approx(moving, abs=0.051), (axis, held)
        title = cell.get_attribute("title")
        for reason, fraction in held.items():
            if fraction > 0:
                assert f"{100 * fraction:.1f} %" in title, (axis, reason, title)

    with page.expect_download() as download:
        row.locator("a.download-csv").click()
    assert download.value.suggested_filename == f"session-{session_id}.csv"
    path = tmp_path / "log.csv"
    download.value.save_as(path)
    text = path.read_bytes().decode()
    assert path.read_bytes() == dashboard.raw(f"/api/sessions/{session_id}/log.csv")
    reader = csv.reader(line for line in io.StringIO(text) if not line.startswith("#"))
    header, *rows = list(reader)
    assert set(LOG_COLUMNS) <= set(header), set(LOG_COLUMNS) - set(header)
    assert len(rows) == info["rows"], (len(rows), info)
    misses = status1["loop"]["deadline_misses"] - status0["loop"]["deadline_misses"]
    ticks = duration / TICK_S
    assert 0.9 * ticks - misses <= len(rows) <= 1.1 * ticks + 1, (len(rows), ticks, misses)
    t = [float(r[header.index("t")]) for r in rows]
    assert all(b > a for a, b in zip(t, t[1:], strict=False)), "t not strictly increasing"
    assert t[-1] - t[0] <= duration + 0.5

    with page.expect_download() as download:
        row.locator("a.download-json").click()
    assert download.value.suggested_filename == f"session-{session_id}.json"
    path = tmp_path / "session.json"
    download.value.save_as(path)
    meta = json.loads(path.read_text())
    assert meta["id"] == session_id and meta["label"] == label and meta["status"] == "clean"


# ---- the 3D view -------------------------------------------------------------------------


def test_3d_view_connects_and_renders(real_3d, page, dashboard, watch):
    log_in(page, dashboard, "viewer")
    port = dashboard.status()["scene"]["port"]
    viewer = page.locator("iframe#viewer")
    expect(viewer).to_have_attribute("title", re.compile(r"\S"))
    src = urllib.parse.urljoin(page.url, viewer.get_attribute("src"))
    assert src == dashboard.url(f"/viser/?websocket=ws://127.0.0.1:{port}")
    scene = f"ws://127.0.0.1:{port}"
    wait_until(
        page,
        lambda: any(url.startswith(scene) and n > 0 for url, n in watch.frames.items()),
        timeout_s=30,
        what=f"frames on a websocket to {scene}",
    )
    box = viewer.bounding_box()
    assert box["width"] >= 300 and box["height"] >= 200, box
    frame = viewer.element_handle().content_frame()
    frame.wait_for_selector("canvas")
    sizes = frame.evaluate(
        "Array.from(document.querySelectorAll('canvas')).map(c => [c.width, c.height])"
    )
    assert max(w * h for w, h in sizes) >= 300 * 200, sizes

    def rendered():
        png = viewer.screenshot()
        return png if png_colours(png) >= 50 else None

    png = wait_until(page, rendered, timeout_s=30, what="a rendered scene")
    (artifacts_dir() / "viewer-3d.png").write_bytes(png)
    screenshot(page, "page-with-3d-view-viewer-1280x800")


# ---- layout ------------------------------------------------------------------------------


@pytest.mark.parametrize("width,height", [(1280, 800), (768, 1024)])
def test_layout_has_no_horizontal_overflow(page, dashboard, width, height):
    page.set_viewport_size({"width": width, "height": height})
    log_in(page, dashboard, "physicist")
    wait_loaded(page)
    scroll, inner = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
    assert scroll <= inner, f"{scroll} px wide in a {inner} px window"
    for selector in (
        "#loop-rate",
        *(f"#residual-{axis}" for axis in AXES),
        *(f"canvas#chart-{axis}" for axis in AXES),
        "#beam-state",
    ):
        element = page.locator(selector)
        expect(element, selector).to_be_visible()
        box = element.bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= inner + 0.5, (selector, box)
    screenshot(page, f"layout-physicist-{width}x{height}")
