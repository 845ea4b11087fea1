"""Make drives and sources from their configuration spec (``--drive``, ``--source``).

Drive specs: ``sim`` (the profile's simulated plant), ``sim:PLANT``, ``modbus://HOST:PORT``.
Source specs: ``builtin:NAME``, ``file:PATH.csv``, ``igtl://HOST:PORT``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import TypeVar

from control_core.profile import PLANT_MODELS, Profile
from server.hardware.base import Drive, HardwareError, Source
from server.hardware.igtl_source import IgtlSource
from server.hardware.modbus_drive import ModbusDrive
from server.hardware.sim_drive import SimDrive
from server.hardware.sources import builtin_source, file_source

DEFAULT_SOURCE = "builtin:paper-sinusoid"

DRIVE_FORMS = f"sim, sim:PLANT (PLANT one of {', '.join(PLANT_MODELS)}), modbus://HOST:PORT"
SOURCE_FORMS = "builtin:NAME, file:PATH.csv, igtl://HOST:PORT"

_BARE = frozenset({"sim"})  # schemes that form a whole spec on their own
T = TypeVar("T")


def _sim_drive(rest: str, profile: Profile, seed: int) -> Drive:
    return SimDrive(profile, rest or None, seed)


def _host_port(what: str, scheme: str, rest: str) -> tuple[str, int]:
    """HOST and PORT of ``SCHEME://HOST:PORT`` (``rest`` is what follows the scheme)."""
    match = re.fullmatch(r"//([^:/\s]+):([0-9]{1,5})", rest)
    if match is None or not 0 < int(match[2]) < 65536:
        raise HardwareError(
            f"{what} '{scheme}:{rest}': expected {scheme}://HOST:PORT, PORT 1-65535"
        )
    return match[1], int(match[2])


def _modbus_drive(rest: str, profile: Profile, seed: int) -> Drive:
    return ModbusDrive(profile, *_host_port("drive", "modbus", rest))


def _igtl_source(rest: str, profile: Profile, seed: int) -> Source:
    return IgtlSource(profile, *_host_port("source", "igtl", rest))


_DRIVES: dict[str, Callable[[str, Profile, int], Drive]] = {
    "sim": _sim_drive,
    "modbus": _modbus_drive,
}
_SOURCES: dict[str, Callable[[str, Profile, int], Source]] = {
    "builtin": builtin_source,
    "file": file_source,
    "igtl": _igtl_source,
}


def make_drive(spec: str, profile: Profile, seed: int = 0) -> Drive:
    """The couch drive a spec names, not yet configured.

    Parameters
    ----------
    spec : str
        ``sim``, ``sim:PLANT`` or ``modbus://HOST:PORT``.
    profile : Profile
    seed : int >= 0
        Seeds a simulated drive's noise.

    Raises
    ------
    HardwareError
        Unknown form (the message lists the accepted ones), unknown plant, or a drive that
        cannot be made.
    """
    return _make(_DRIVES, "drive", DRIVE_FORMS, spec, profile, seed)


def make_source(spec: str, profile: Profile, seed: int = 0) -> Source:
    """The surrogate source a spec names, not yet started.

    Parameters
    ----------
    spec : str
        ``builtin:NAME``, ``file:PATH.csv`` or ``igtl://HOST:PORT``.
    profile : Profile
    seed : int >= 0
        Seeds a simulated source's scenario and tracker noise.

    Raises
    ------
    HardwareError
        Unknown form (the message lists the accepted ones), unknown scenario, unreadable file.
    TrajectoryError
        A CSV file that is not a valid trajectory.
    """
    return _make(_SOURCES, "source", SOURCE_FORMS, spec, profile, seed)


def _make(
    makers: dict[str, Callable[[str, Profile, int], T]],
    kind: str,
    forms: str,
    spec: str,
    profile: Profile,
    seed: int,
) -> T:
    """Split ``scheme:rest`` and call the scheme's maker (rest "" for a bare ``sim``)."""
    scheme, colon, rest = spec.partition(":")
    maker = makers.get(scheme)
    if maker is None or (colon and not rest) or (not colon and scheme not in _BARE):
        raise HardwareError(f"unknown {kind} {spec!r}; accepted forms: {forms}")
    return maker(rest, profile, seed)
