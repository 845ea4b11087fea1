"""Packaging: a non-editable install (the Docker image) contains every package."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_in_pyproject():
    listed = set(
        tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(init.parent.relative_to(REPO).parts)
        for top in ("control_core", "server", "profiles", "web")
        for init in (REPO / top).rglob("__init__.py")
    }
    assert found == listed


def test_dockerfile_copies_what_exists_and_runs_serve():
    text = (REPO / "Dockerfile").read_text()
    copied = re.findall(r"^COPY (?!--from)(\S+)", text, flags=re.MULTILINE)
    assert copied and all((REPO / path).exists() for path in copied), copied
    assert 'CMD ["couchtrack", "serve"]' in text
    assert "COUCHTRACK_HOST=0.0.0.0" in text  # the bind address comes from the environment
