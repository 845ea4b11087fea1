"""Where the server keeps its state (the SQLite database) unless ``--data-dir`` says."""

from __future__ import annotations

from pathlib import Path

import platformdirs


def default_data_dir() -> Path:
    """The user's data directory for couchtrack (``~/.local/share/couchtrack`` on Linux)."""
    return Path(platformdirs.user_data_dir("couchtrack"))
