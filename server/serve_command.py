"""``couchtrack serve``: the real-time server (the product's main job).

With no options: the ``elekta-precise-clinical`` profile, the simulated couch, the built-in
paper-sinusoid breathing trace, the API on http://127.0.0.1:8000/ and the 3D view on port
8080. On the first start with no users it creates ``admin`` (physicist) with a random
password, printed once.

SIGTERM or Ctrl-C: the couch ramps to rest, the drive is disabled, the log is flushed and the
open session is closed cleanly.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

from pydantic import ValidationError

from server.data_dir import default_data_dir
from server.hardware.factory import DEFAULT_SOURCE
from server.options import BadOption
from server.profiles import DEFAULT_PROFILE
from server.settings import ServeSettings

ENVIRONMENT = {
    "host": "COUCHTRACK_HOST",
    "port": "COUCHTRACK_PORT",
    "viser_port": "COUCHTRACK_VISER_PORT",
    "data_dir": "COUCHTRACK_DATA_DIR",
    "tls_certfile": "COUCHTRACK_TLS_CERTFILE",
    "tls_keyfile": "COUCHTRACK_TLS_KEYFILE",
    "insecure_http": "COUCHTRACK_INSECURE_HTTP",
}
"""Environment variables that give an option's default (for containers); options win."""


def _env(option: str, default: object) -> object:
    return os.environ.get(ENVIRONMENT[option], default)


def add_serve_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the real-time server (API, loop, 3D view)")
    p.add_argument("--profile", default=DEFAULT_PROFILE, help="profile name or TOML path")
    p.add_argument("--drive", default="sim", help="sim[:PLANT] or modbus://HOST:PORT")
    p.add_argument("--source", default=DEFAULT_SOURCE, help="builtin:NAME, file:PATH.csv, …")
    p.add_argument("--host", default=_env("host", "127.0.0.1"), help="bind address")
    p.add_argument("--port", type=int, default=_env("port", 8000), help="API port")
    p.add_argument("--viser-port", type=int, default=_env("viser_port", 8080), help="3D view port")
    p.add_argument("--data-dir", type=Path, default=_env("data_dir", None), help="users, logs")
    p.add_argument("--tls-certfile", type=Path, default=_env("tls_certfile", None), help="PEM")
    p.add_argument("--tls-keyfile", type=Path, default=_env("tls_keyfile", None), help="PEM")
    p.add_argument(
        "--insecure-http",
        action="store_true",
        default=_env("insecure_http", "") not in ("", "0"),
        help="allow plain HTTP on a non-loopback address",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    p.epilog = "Defaults from the environment: " + ", ".join(ENVIRONMENT.values())


def settings_from_args(args: argparse.Namespace) -> ServeSettings:
    """The validated settings; ``BadOption`` names the option at fault."""
    try:
        return ServeSettings(
            profile=args.profile,
            drive=args.drive,
            source=args.source,
            host=args.host,
            port=args.port,
            viser_port=args.viser_port,
            data_dir=args.data_dir or default_data_dir(),
            tls_certfile=args.tls_certfile,
            tls_keyfile=args.tls_keyfile,
            insecure_http=args.insecure_http,
            seed=args.seed,
        )
    except ValidationError as exc:
        first = exc.errors()[0]
        where = "--" + "-".join(str(p) for p in first["loc"]).replace("_", "-")
        message = first["msg"].removeprefix("Value error, ")
        raise BadOption(message if not first["loc"] else f"{where}: {message}") from None


def banner(settings: ServeSettings, viser_port: int, admin_password: str | None) -> str:
    """What the operator reads at start: where to open it and how to log in."""
    scheme = "https" if settings.tls else "http"
    lines = [
        f"couchtrack: serving on {scheme}://{settings.host}:{settings.port}/ "
        f"(API docs at /docs, 3D view on port {viser_port})",
        f"couchtrack: profile {settings.profile}, drive {settings.drive}, "
        f"source {settings.source}, data in {settings.data_dir}",
    ]
    if admin_password is not None:
        lines += [
            "couchtrack: first start: created user 'admin' (physicist) with the password",
            f"    {admin_password}",
            "couchtrack: it is shown only this once. Add users with",
            "    couchtrack users add NAME --role viewer|operator|physicist"
            f" --data-dir {settings.data_dir}",
        ]
    else:
        lines.append("couchtrack: log in with your user name and password")
    return "\n".join(lines)


def run_serve_command(args: argparse.Namespace) -> int:
    import uvicorn  # the web stack is imported only by the command that needs it

    class _CleanExitServer(uvicorn.Server):
        """uvicorn's server, but a SIGTERM/SIGINT that led to a clean shutdown ends with
        status 0 instead of being raised again once the server has stopped."""

        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:
            stops = (signal.SIGINT, signal.SIGTERM)
            previous = {sig: signal.signal(sig, self.handle_exit) for sig in stops}
            try:
                yield
            finally:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)

    from server.api.app import create_app
    from server.auth import create_first_admin
    from server.realtime import freeze_startup_heap
    from server.runtime import Runtime

    settings = settings_from_args(args)
    runtime = Runtime(settings)
    password = create_first_admin(runtime.users)

    def announce() -> None:
        # the server is up: its start-up objects, out of the collector's reach
        runtime.loop.stats.gc_frozen_objects = freeze_startup_heap()
        print(banner(settings, runtime.scene.port, password), flush=True)

    app = create_app(runtime, on_started=announce)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        loop="auto",
        log_level="warning",
        ssl_certfile=str(settings.tls_certfile) if settings.tls_certfile else None,
        ssl_keyfile=str(settings.tls_keyfile) if settings.tls_keyfile else None,
    )
    server = _CleanExitServer(config)
    server.run()
    print("couchtrack: stopped; couch at rest, drive disabled, log flushed", file=sys.stderr)
    return 0 if server.started else 1
