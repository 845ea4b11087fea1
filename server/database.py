"""The server's SQLite database (one file in the data directory): users, sessions, tick logs
and the audit trail.

WAL mode, so the log writer commits while the API reads. Every connection is opened through
``connect()``; each thread uses its own connection.
"""

from __future__ import annotations

import json
import sqlite3
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

DATABASE_FILE = "couchtrack.sqlite3"

SCHEMA = """
CREATE TABLE IF NOT EXISTS users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('viewer', 'operator', 'physicist')),
    password_hash TEXT NOT NULL,
    created_at TEXT NOT NULL,
    failed_logins INTEGER NOT NULL DEFAULT 0,
    locked_until REAL NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS sessions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    label TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('recording', 'clean', 'interrupted')),
    started_at TEXT NOT NULL,
    stopped_at TEXT,
    started_by TEXT NOT NULL,
    profile_name TEXT NOT NULL,
    profile_json TEXT NOT NULL,
    tuning_json TEXT NOT NULL,
    drive TEXT NOT NULL,
    source TEXT NOT NULL,
    rows INTEGER NOT NULL DEFAULT 0,
    rows_lost INTEGER NOT NULL DEFAULT 0,
    stats_json TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS ticks (
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    seq INTEGER NOT NULL,
    line TEXT NOT NULL,
    PRIMARY KEY (session_id, seq)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at TEXT NOT NULL,
    user TEXT NOT NULL,
    action TEXT NOT NULL,
    target TEXT NOT NULL,
    old TEXT,
    new TEXT,
    session_id INTEGER REFERENCES sessions(id)
);
"""
"""Tables. ``ticks.line`` is one CSV row of the session log (``server.log_format``);
``audit.old`` / ``audit.new`` are JSON; times are ISO 8601 UTC."""


def database_path(data_dir: Path) -> Path:
    """The database file inside a data directory."""
    return data_dir / DATABASE_FILE


def connect(path: Path) -> sqlite3.Connection:
    """Open (creating if needed) the database with WAL and the schema.

    ``check_same_thread=False`` lets the API's worker threads share one connection guarded
    by the caller; the log writer opens its own.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(path, timeout=10.0, check_same_thread=False, isolation_level=None)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    conn.execute("PRAGMA foreign_keys=ON")
    conn.executescript(SCHEMA)
    return conn


def now_iso() -> str:
    """The current time, ISO 8601 UTC with milliseconds (the database's time format)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def insert_audit(
    conn: sqlite3.Connection,
    user: str,
    action: str,
    target: str,
    old: Any,
    new: Any,
    session_id: int | None = None,
) -> None:
    """Append one audit entry (who, now, what, old, new); ``old`` and ``new`` JSON-encoded."""
    conn.execute(
        "INSERT INTO audit (at, user, action, target, old, new, session_id)"
        " VALUES (?, ?, ?, ?, ?, ?, ?)",
        (now_iso(), user, action, target, json.dumps(old), json.dumps(new), session_id),
    )
