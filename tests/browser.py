"""Helpers for the operator page's browser tests: Debian's Chromium through Playwright, a
``couchtrack serve`` subprocess with one user per role, a watcher of console errors and
outside requests, and pixel counts of canvases and screenshots.

No test lives here; ``tests/test_dashboard.py`` uses it.
"""

from __future__ import annotations

import io
import json
import os
import re
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from server.auth import UserStore
from server.database import database_path
from tests.conftest import PASSWORD, ROLES
from tests.serve_process import REPO, ServeProcess

CHROMIUM = Path(os.environ.get("COUCHTRACK_CHROMIUM", "/usr/bin/chromium"))
"""Debian's Chromium (``scripts/setup-browser``); Playwright's own browsers are never used."""
LAUNCH_ARGS = [
    "--no-sandbox",
    "--disable-gpu",  # WebGL still works: ANGLE on SwiftShader, in software
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
LOCAL_HOSTS = frozenset({"127.0.0.1", "localhost", "[::1]", "::1"})
LOCAL_SCHEMES = frozenset({"data", "blob", "about"})


def artifacts_dir() -> Path:
    """Where screenshots go: ``$COUCHTRACK_ARTIFACTS_DIR`` or ``<repo>/.artifacts/dashboard``."""
    path = Path(os.environ.get("COUCHTRACK_ARTIFACTS_DIR") or REPO / ".artifacts" / "dashboard")
    path.mkdir(parents=True, exist_ok=True)
    return path


def launch_chromium(playwright):
    """Headless Debian Chromium."""
    return playwright.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS
    )


# ---- the server -------------------------------------------------------------------------


def add_users(data_dir: Path) -> None:
    """One user per role (name = role, password ``PASSWORD``), before the server starts."""
    store = UserStore(database_path(data_dir))
    try:
        for name, role in ROLES.items():
            store.add(name, role, PASSWORD)
    finally:
        store.close()


@dataclass
class Dashboard:
    """A running server, its users' tokens, and REST calls that return (status, body)."""

    process: ServeProcess
    tokens: dict[str, str] = field(default_factory=dict)

    @property
    def base_url(self) -> str:
        return self.process.url("")

    def url(self, path: str) -> str:
        return self.process.url(path)

    def call(self, method: str, path: str, role: str | None = "physicist", body=None):
        """(HTTP status, decoded JSON body or text) of one call as the user ``role``."""
        token = None if role is None else self.tokens[role]
        return self.call_with_token(method, path, token, body)

    def call_with_token(self, method: str, path: str, token: str | None, body=None):
        """(HTTP status, decoded JSON body or text) of one call with a bearer ``token``."""
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url(path), data=data, method=method)
        req.add_header("Content-Type", "application/json")
        if token is not None:
            req.add_header("Authorization", f"Bearer {token}")
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                status, raw = r.status, r.read()
        except urllib.error.HTTPError as exc:
            status, raw = exc.code, exc.read()
        try:
            return status, json.loads(raw)
        except ValueError:
            return status, raw.decode(errors="replace")

    def try_login(self, name: str, password: str) -> int:
        """The HTTP status of a login attempt through the REST form."""
        form = urllib.parse.urlencode({"username": name, "password": password}).encode()
        try:
            with urllib.request.urlopen(self.url("/api/token"), data=form, timeout=10) as r:
                return r.status
        except urllib.error.HTTPError as exc:
            return exc.code

    def raw(self, path: str, role: str = "viewer") -> bytes:
        """The body of a GET, as bytes (asserting 200)."""
        req = urllib.request.Request(self.url(path))
        req.add_header("Authorization", f"Bearer {self.tokens[role]}")
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.read()

    def get(self, path: str, role: str = "physicist"):
        status, body = self.call("GET", path, role)
        assert status == 200, f"GET {path} as {role}: {status} {body}"
        return body

    def status(self) -> dict:
        return self.get("/api/status", "viewer")

    def tuning(self) -> dict:
        return self.get("/api/tuning", "viewer")

    def audit(self, limit: int = 50) -> list[dict]:
        return self.get(f"/api/audit?limit={limit}", "operator")

    def compensate(self) -> None:
        """Compensation on, re-arming whatever this machine's stalls latched."""
        self.process.compensate(self.tokens["operator"])


def start_dashboard(data_dir: Path) -> Dashboard:
    add_users(data_dir)
    process = ServeProcess(data_dir)
    try:
        process.wait_healthy()
        tokens = {name: process.login(name, PASSWORD) for name in ROLES}
    except BaseException:
        process.close()
        raise
    return Dashboard(process, tokens)


# ---- what the page did ------------------------------------------------------------------

_LOAD_FAILED = re.compile(r"Failed to load resource: the server responded with a status of (\d+)")


@dataclass
class PageWatch:
    """Console errors, uncaught page errors, requests and websockets of a browser context.

    A browser logs every 4xx answer to ``fetch`` as a console error ("Failed to load
    resource"); a test that provokes one on purpose says so with ``expect_http_error``.
    """

    errors: list[str] = field(default_factory=list)
    external: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    websockets: list = field(default_factory=list)
    frames: dict[str, int] = field(default_factory=dict)
    """Frames received per websocket URL."""
    expected: set[tuple[int, str]] = field(default_factory=set)
    _pages: list = field(default_factory=list)

    def attach(self, context) -> None:
        context.on("console", self._console)
        context.on("weberror", lambda e: self.errors.append(f"pageerror: {e.error}"))
        context.on("request", self._request)
        context.on("page", self.attach_page)

    def attach_page(self, page) -> None:
        if page in self._pages:
            return
        self._pages.append(page)
        page.on("websocket", self._websocket)

    def expect_http_error(self, status: int, path: str) -> None:
        """Allow the console error of a ``status`` answer from ``path`` (e.g. 401, /api/token)."""
        self.expected.add((status, path))

    def _console(self, message) -> None:
        if message.type != "error":
            return
        match = _LOAD_FAILED.search(message.text)
        url = message.location.get("url", "") if message.location else ""
        if match and (int(match.group(1)), urllib.parse.urlsplit(url).path) in self.expected:
            return
        self.errors.append(f"console.error: {message.text} (at {url})")

    def _request(self, request) -> None:
        self.requests.append(request.url)
        if not is_local(request.url):
            self.external.append(request.url)

    def _websocket(self, ws) -> None:
        self.websockets.append(ws)
        self.frames.setdefault(ws.url, 0)
        ws.on("framereceived", lambda _: self._frame(ws.url))
        if not is_local(ws.url):
            self.external.append(ws.url)

    def _frame(self, url: str) -> None:
        self.frames[url] = self.frames.get(url, 0) + 1

    def problems(self) -> list[str]:
        return [*self.errors, *(f"outside request: {url}" for url in self.external)]


def is_local(url: str) -> bool:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme in LOCAL_SCHEMES:
        return True
    return parts.hostname in LOCAL_HOSTS


# ---- numbers and pixels ----------------------------------------------------------------

_NUMBER = re.compile(r"[+\-\u2212]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+\-]?\d+)?")


def number_in(text: str) -> float:
    """The first number in ``text`` ("+0.12 mm" → 0.12; a Unicode minus is a minus)."""
    match = _NUMBER.search(text)
    assert match, f"no number in {text!r}"
    return float(match.group(0).replace("\u2212", "-"))


_CANVAS_PIXELS = """
(selector) => {
  const canvas = document.querySelector(selector);
  if (!canvas) return null;
  const ctx = canvas.getContext('2d');
  if (!ctx || !canvas.width || !canvas.height)
    return {width: canvas.width, height: canvas.height, ink: 0, colours: 0, hash: 0};
  const data = new Uint32Array(ctx.getImageData(0, 0, canvas.width, canvas.height).data.buffer);
  const counts = new Map();
  let hash = 2166136261;
  for (let i = 0; i < data.length; i++) {
    counts.set(data[i], (counts.get(data[i]) || 0) + 1);
    hash = Math.imul(hash ^ data[i], 16777619) >>> 0;
  }
  const background = Math.max(...counts.values());
  return {width: canvas.width, height: canvas.height, ink: data.length - background,
          colours: counts.size, hash};
}
"""


def canvas_pixels(page, selector: str) -> dict | None:
    """A 2D canvas's size, ``ink`` (pixels not of its most common colour), number of colours
    and a hash of its pixels; None if there is no such canvas."""
    return page.evaluate(_CANVAS_PIXELS, selector)


def png_colours(png: bytes) -> int:
    """Distinct RGB colours of a PNG (Pillow comes with matplotlib, a dependency)."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as image:
        return len(image.convert("RGB").getcolors(maxcolors=1 << 24))


def number_pattern(value: float) -> str:
    """A regex for ``value`` as a page may print it: 1 → "1", "1.0"; 2.5 → "2.5", "2.50"."""
    text = f"{value:g}"
    if "e" in text:
        return re.escape(text)
    if "." in text:
        return re.escape(text) + "0*"
    return re.escape(text) + r"(?:\.0*)?"


# ---- driving the page --------------------------------------------------------------------


def wait_until(page, predicate, timeout_s: float = 15.0, what: str = "condition"):
    """Poll ``predicate`` (a Python callable) until truthy; returns its value. Waits with
    ``page.wait_for_timeout`` so that Playwright keeps delivering events meanwhile."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        page.wait_for_timeout(200)


def log_in(page, dashboard: Dashboard, name: str, password: str = PASSWORD) -> None:
    """Open the page and log in through its form; returns once ``#app`` is visible."""
    from playwright.sync_api import expect

    page.goto(dashboard.url("/"))
    expect(page.locator("#login-form")).to_be_visible()
    page.fill("#login-username", name)
    page.fill("#login-password", password)
    page.click("#login-submit")
    expect(page.locator("#app")).to_be_visible()
