"""Find and read couch profiles (TOML) by name or path."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from control_core.profile import Profile, ProfileError, parse_profile

DEFAULT_PROFILE = "elekta-precise-clinical"


def builtin_profile_names() -> list[str]:
    """Names of the profiles shipped in the ``profiles`` package."""
    return sorted(
        p.name.removesuffix(".toml")
        for p in resources.files("profiles").iterdir()
        if p.name.endswith(".toml")
    )


def load_profile(name_or_path: str = DEFAULT_PROFILE) -> Profile:
    """Load a shipped profile by name, or any TOML file by path.

    Raises
    ------
    ProfileError
        Unknown name, unreadable file, TOML syntax error (with line), or a bad value
        (naming the key).
    """
    if name_or_path.endswith(".toml") or "/" in name_or_path:
        path = Path(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ProfileError(f"{path}: cannot read profile: {exc.strerror}") from None
        source = str(path)
    else:
        entry = resources.files("profiles") / f"{name_or_path}.toml"
        if not entry.is_file():
            known = ", ".join(builtin_profile_names())
            raise ProfileError(f"unknown profile {name_or_path!r} (known: {known})")
        text = entry.read_text(encoding="utf-8")
        source = f"profiles/{name_or_path}.toml"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{source}: {exc}") from None
    return parse_profile(data, source)
