"""Settings of ``couchtrack serve``: one validated object that refuses unsafe combinations."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.hardware.factory import DEFAULT_SOURCE
from server.profiles import DEFAULT_PROFILE

LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and addresses in 127.0.0.0/8 or ::1."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ServeSettings(BaseModel):
    """Everything ``serve`` is started with.

    Attributes
    ----------
    profile : str
        Profile name or TOML path.
    drive, source : str
        Drive and surrogate-source specs (``server.hardware.factory``).
    host : str
        Bind address of the API; a non-loopback address needs TLS or ``insecure_http``.
    port, viser_port : int
        API port and the 3D view's port (0: any free port).
    data_dir : Path
        Folder of the database (users, sessions, logs, audit trail).
    tls_certfile, tls_keyfile : Path or None
        Certificate and key for HTTPS.
    insecure_http : bool
        Allow plain HTTP on a non-loopback address (explicit opt-in).
    token_lifetime_s : float
        Lifetime of a bearer token (s).
    seed : int
        Seed of the simulated couch's and tracker's noise.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    profile: str = DEFAULT_PROFILE
    drive: str = "sim"
    source: str = DEFAULT_SOURCE
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_port: int = Field(8080, ge=0, le=65535)
    data_dir: Path
    tls_certfile: Path | None = None
    tls_keyfile: Path | None = None
    insecure_http: bool = False
    token_lifetime_s: float = Field(8 * 3600.0, gt=0)
    seed: int = 0

    @model_validator(mode="after")
    def _safe(self) -> ServeSettings:
        if (self.tls_certfile is None) != (self.tls_keyfile is None):
            raise ValueError("--tls-certfile and --tls-keyfile go together")
        if not is_loopback(self.host) and self.tls_certfile is None and not self.insecure_http:
            raise ValueError(
                f"--host {self.host} is not a loopback address: give --tls-certfile and "
                "--tls-keyfile, or --insecure-http to serve plain HTTP on purpose"
            )
        return self

    @property
    def tls(self) -> bool:
        return self.tls_certfile is not None
