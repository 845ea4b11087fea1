"""Session recording and the audit trail, on the server's SQLite database (``server.database``).

The 50 Hz loop hands every tick to ``Recorder.record()``, which only puts the row on a bounded
queue; a writer thread formats the rows as log lines (``server.log_format``) and commits them in
batches, so the loop never waits on disk. A row lost to a full queue is counted. A session left
``recording`` by a killed process is marked ``interrupted`` at the next ``open()``, with every
row committed before the kill.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import sqlite3
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from control_core.profile import AXES
from control_core.reliability import HOLD_CODES, held_fractions
from server.database import connect, insert_audit, now_iso
from server.log_format import CODE_FIELDS, TICK_FIELDS, log_header

logger = logging.getLogger(__name__)

STOP_TIMEOUT_S = 2.0
"""Longest wait (s) in ``stop_session()`` for the writer to commit the session's rows."""

_COLUMNS: tuple[str, ...] = tuple(log_header())
_CODE_COLUMNS = {f"{axis}_{field}" for axis in AXES for field in CODE_FIELDS}
_SPECS: tuple[str | None, ...] = tuple(
    ".3f" if c == "t" else None if c in TICK_FIELDS else ".0f" if c in _CODE_COLUMNS else ".4f"
    for c in _COLUMNS
)
"""Format of each column: ``t`` 3 decimals, flags (``None``) as 0/1, codes as whole numbers,
the rest 4 decimals."""
_BEAM_ON = _COLUMNS.index("beam_on")
_ERROR_COLUMNS: tuple[int, ...] = tuple(_COLUMNS.index(f"{axis}_error_mm") for axis in AXES)
_HOLD_COLUMNS: tuple[int, ...] = tuple(_COLUMNS.index(f"{axis}_hold") for axis in AXES)


class StorageError(RuntimeError):
    """A recording or storage request that cannot be met."""


class SessionNotFound(StorageError):
    """No session with that id (or none recording, for ``stop_session``)."""


class SessionActive(StorageError):
    """A session is already recording."""


@dataclass(frozen=True)
class SessionInfo:
    """A session's metadata.

    Attributes
    ----------
    id, label, status, started_at, stopped_at, started_by, profile_name, drive, source
        As stored; ``status`` is ``'recording'``, ``'clean'`` or ``'interrupted'``; times are
        ISO 8601 UTC, ``stopped_at`` is ``None`` while recording.
    rows, rows_lost : int
        Log rows committed, and rows lost (full queue or malformed).
    duration_s : float or None
        ``stopped_at - started_at`` (s); ``None`` while recording.
    stats : dict
        ``{"axes": {axis: {"rmse_mm", "max_abs_mm", "n", "held_fraction"}},
        "beam_on_fraction"}`` over the committed rows; non-finite errors are skipped, ``None``
        where there is nothing to count. ``held_fraction`` is, per hold reason (learning,
        still, prediction, residual), the fraction of rows the reliability rule held the axis
        for it.
    """

    id: int
    label: str
    status: str
    started_at: str
    stopped_at: str | None
    started_by: str
    profile_name: str
    drive: str
    source: str
    rows: int
    rows_lost: int
    duration_s: float | None
    stats: dict

    def to_json(self) -> dict:
        """The fields as a JSON-serialisable dict."""
        return asdict(self)


@dataclass(eq=False)
class _Recording:
    """The active session as ``record()`` sees it; ``lost`` is written only by ``record()``."""

    session_id: int
    lost: int = 0


@dataclass(eq=False)
class _Close:
    """Queue marker: finalise a session once the rows queued before it are committed."""

    recording: _Recording
    status: str
    stopped_at: str
    done: threading.Event = field(default_factory=threading.Event)


_SHUTDOWN = object()
"""Queue marker: commit what is pending and end the writer thread."""


@dataclass(eq=False)
class _Tally:
    """The writer's running state for one session: row count, time origin and error sums."""

    recording: _Recording
    t0: float | None = None
    rows: int = 0
    malformed: int = 0
    beam_on: int = 0
    n: list[int] = field(default_factory=lambda: [0] * len(AXES))
    sum_sq: list[float] = field(default_factory=lambda: [0.0] * len(AXES))
    max_abs: list[float] = field(default_factory=lambda: [0.0] * len(AXES))
    holds: list[list[int]] = field(  # per axis, rows with each hold code
        default_factory=lambda: [[0] * HOLD_CODES for _ in AXES]
    )

    def add(self, row: Sequence[float]) -> tuple[int, int, str] | None:
        """Count one row; return its ``ticks`` record (session_id, seq, line), None if malformed."""
        try:
            t0 = row[0] if self.t0 is None else self.t0
            line = _format_line(row, t0)
        except (TypeError, ValueError, IndexError):
            self.malformed += 1
            return None
        self.t0 = t0
        self.rows += 1
        self.beam_on += bool(not math.isnan(row[_BEAM_ON]) and row[_BEAM_ON])
        for i, column in enumerate(_ERROR_COLUMNS):
            error = row[column]
            if math.isfinite(error):
                self.n[i] += 1
                self.sum_sq[i] += error * error
                self.max_abs[i] = max(self.max_abs[i], abs(error))
        for i, column in enumerate(_HOLD_COLUMNS):
            code = row[column]
            if math.isfinite(code) and 0 <= code < HOLD_CODES:
                self.holds[i][int(code)] += 1
        return self.recording.session_id, self.rows, line

    @property
    def lost(self) -> int:
        """Rows lost to a full queue or malformed."""
        return self.recording.lost + self.malformed

    def stats_json(self) -> str:
        """The session's stats (see ``SessionInfo.stats``) as JSON."""
        axes = {
            axis: {
                "rmse_mm": math.sqrt(self.sum_sq[i] / self.n[i]) if self.n[i] else None,
                "max_abs_mm": self.max_abs[i] if self.n[i] else None,
                "n": self.n[i],
                "held_fraction": held_fractions(self.holds[i], self.rows),
            }
            for i, axis in enumerate(AXES)
        }
        beam = self.beam_on / self.rows if self.rows else None
        return json.dumps({"axes": axes, "beam_on_fraction": beam})


def _format_value(value: float, spec: str | None) -> str:
    """One CSV field: empty for NaN, 0/1 for a flag (``spec`` None), else ``format(spec)``."""
    if math.isnan(value):
        return ""
    if spec is None:
        return "1" if value else "0"
    return format(value, spec)


def _format_line(row: Sequence[float], t0: float) -> str:
    """A row as one log line (no newline), its time relative to ``t0`` (s)."""
    if len(row) != len(_COLUMNS):
        raise ValueError(f"log row has {len(row)} values, expected {len(_COLUMNS)}")
    fields = [_format_value(row[0] - t0, _SPECS[0])]
    fields += [_format_value(v, s) for v, s in zip(row[1:], _SPECS[1:], strict=True)]
    return ",".join(fields)


@contextmanager
def _transaction(conn: sqlite3.Connection) -> Iterator[None]:
    """One write transaction on an autocommit connection; rolled back on any error."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise


def _audit_entry(row: sqlite3.Row) -> dict:
    """An audit row as a dict, ``old`` and ``new`` decoded."""
    entry = dict(row)
    entry["old"] = json.loads(entry["old"]) if entry["old"] is not None else None
    entry["new"] = json.loads(entry["new"]) if entry["new"] is not None else None
    return entry


def _session_info(row: sqlite3.Row) -> SessionInfo:
    """A ``sessions`` row as a ``SessionInfo``."""
    stopped = row["stopped_at"]
    duration = None
    if stopped is not None:
        elapsed = datetime.fromisoformat(stopped) - datetime.fromisoformat(row["started_at"])
        duration = elapsed.total_seconds()
    return SessionInfo(
        id=row["id"],
        label=row["label"],
        status=row["status"],
        started_at=row["started_at"],
        stopped_at=stopped,
        started_by=row["started_by"],
        profile_name=row["profile_name"],
        drive=row["drive"],
        source=row["source"],
        rows=row["rows"],
        rows_lost=row["rows_lost"],
        duration_s=duration,
        stats=json.loads(row["stats_json"]),
    )


def _last_row_time(conn: sqlite3.Connection, session_id: int, started_at: str) -> str | None:
    """Wall time of a session's last committed row (start + its log ``t``), ``None`` if unknown."""
    row = conn.execute(
        "SELECT line FROM ticks WHERE session_id = ? ORDER BY seq DESC LIMIT 1", (session_id,)
    ).fetchone()
    if row is None:
        return None
    t = row["line"].split(",", 1)[0]
    if not t:
        return None
    at = datetime.fromisoformat(started_at) + timedelta(seconds=float(t))
    return at.isoformat(timespec="milliseconds")


class Recorder:
    """Records sessions and the audit trail. Owns the writer thread; one per server process.

    Parameters
    ----------
    db_path : Path
        The SQLite database file (``server.database.database_path``).
    queue_rows : int
        Rows the queue holds before ``record()`` counts losses (3000 = 60 s at 50 Hz).
    commit_interval_s : float
        Longest time (s) between the writer's commits.
    """

    def __init__(self, db_path: Path, queue_rows: int = 3000, commit_interval_s: float = 0.25):
        self._db_path = db_path
        self._commit_interval_s = commit_interval_s
        self._queue: queue.Queue = queue.Queue(maxsize=queue_rows)
        self._wake = threading.Event()
        self._lock = threading.Lock()  # serialises start/stop/close
        self._db_lock = threading.Lock()  # guards the API-side connection
        self._conn: sqlite3.Connection | None = None
        self._writer: threading.Thread | None = None
        self._active: _Recording | None = None
        self._rows_lost = 0  # written only by record()
        # writer-thread state
        self._tally: _Tally | None = None
        self._last_closed = 0
        self._written: tuple[int, int] | None = None
        self._malformed = 0
        self._lines: list[tuple[int, int, str]] = []
        self._closes: list[tuple[_Close, tuple]] = []

    # ---- lifecycle -----------------------------------------------------------------------

    def open(self) -> list[int]:
        """Connect, mark sessions left ``recording`` as ``interrupted`` and start the writer.

        Returns
        -------
        list of int
            Ids of the sessions marked interrupted; their ``stopped_at`` is the time of their
            last committed row (or now if none), their rows are kept.
        """
        if self._conn is not None:
            raise StorageError("recorder is already open")
        self._conn = connect(self._db_path)
        try:
            interrupted = self._mark_interrupted()
            writer_conn = connect(self._db_path)
        except BaseException:
            self._conn.close()
            self._conn = None
            raise
        self._writer = threading.Thread(
            target=self._run, args=(writer_conn,), name="couchtrack-log-writer", daemon=True
        )
        self._writer.start()
        return interrupted

    def close(self) -> None:
        """Stop the active session cleanly (user ``system``), commit, end the writer. Idempotent."""
        with self._lock:
            if self._conn is None:
                return
            try:
                if self._active is not None:
                    self._stop_locked("system", clean=True)
            finally:
                self._wake.set()
                try:
                    self._queue.put(_SHUTDOWN, timeout=STOP_TIMEOUT_S)  # nothing records now
                except queue.Full:
                    logger.error("log writer is not draining; uncommitted rows are lost")
                self._wake.set()
                if self._writer is not None:
                    self._writer.join(timeout=2 * STOP_TIMEOUT_S)
                    if self._writer.is_alive():
                        logger.error("log writer did not finish; uncommitted rows are lost")
                self._writer = None
                with self._db_lock:
                    self._conn.close()
                    self._conn = None

    def _mark_interrupted(self) -> list[int]:
        """Mark every ``recording`` session ``interrupted`` (audited); return their ids."""
        conn = self._api_conn()
        ids = []
        with self._db_lock, _transaction(conn):
            rows = conn.execute(
                "SELECT id, started_at FROM sessions WHERE status = 'recording' ORDER BY id"
            ).fetchall()
            for row in rows:
                stopped = _last_row_time(conn, row["id"], row["started_at"]) or now_iso()
                conn.execute(
                    "UPDATE sessions SET status = 'interrupted', stopped_at = ? WHERE id = ?",
                    (stopped, row["id"]),
                )
                insert_audit(
                    conn,
                    "system",
                    "session.interrupted",
                    f"session/{row['id']}",
                    {"status": "recording"},
                    {"status": "interrupted"},
                    row["id"],
                )
                ids.append(row["id"])
        return ids

    # ---- recording -----------------------------------------------------------------------

    def start_session(
        self,
        label: str,
        user: str,
        profile_name: str,
        profile_json: str,
        tuning_json: str,
        drive: str,
        source: str,
    ) -> int:
        """Start recording a session; audited as ``session.start``.

        Returns
        -------
        int
            The new session's id.

        Raises
        ------
        SessionActive
            If a session is already recording.
        """
        with self._lock:
            if self._active is not None:
                raise SessionActive(f"session {self._active.session_id} is recording")
            conn = self._api_conn()
            with self._db_lock, _transaction(conn):
                session_id = conn.execute(
                    "INSERT INTO sessions (label, status, started_at, started_by, profile_name,"
                    " profile_json, tuning_json, drive, source, stats_json)"
                    " VALUES (?, 'recording', ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        label,
                        now_iso(),
                        user,
                        profile_name,
                        profile_json,
                        tuning_json,
                        drive,
                        source,
                        _Tally(_Recording(0)).stats_json(),
                    ),
                ).lastrowid
                new = {
                    "label": label,
                    "profile_name": profile_name,
                    "drive": drive,
                    "source": source,
                }
                insert_audit(
                    conn, user, "session.start", f"session/{session_id}", None, new, session_id
                )
            self._active = _Recording(session_id)
            return session_id

    def record(self, row: Sequence[float]) -> None:
        """Queue one tick for the active session; drop it if none. Never blocks, never raises.

        Call from the real-time thread only (one producer), once per tick.

        Parameters
        ----------
        row : sequence of float
            The tick in ``log_header()`` order; ``t`` is loop time (s). Kept by reference until
            the writer formats it: do not mutate it afterwards.
        """
        recording = self._active
        if recording is None:
            return
        try:
            self._queue.put_nowait((recording, row))
        except queue.Full:
            recording.lost += 1
            self._rows_lost += 1

    def stop_session(self, user: str, clean: bool = True) -> SessionInfo:
        """Stop the active session once every row queued before the call is committed.

        Parameters
        ----------
        user : str
            Who stops it (audited as ``session.stop``).
        clean : bool
            Status ``'clean'`` if true, else ``'interrupted'``.

        Returns
        -------
        SessionInfo
            The stopped session with its final rows, rows_lost and stats.

        Raises
        ------
        SessionNotFound
            If no session is recording.
        StorageError
            If the writer does not commit within ``STOP_TIMEOUT_S`` (it finalises the session
            when it catches up).
        """
        with self._lock:
            if self._active is None:
                raise SessionNotFound("no session is recording")
            return self._stop_locked(user, clean)

    def _stop_locked(self, user: str, clean: bool) -> SessionInfo:
        """``stop_session`` with ``self._lock`` held and a session active."""
        recording, self._active = self._active, None
        marker = _Close(recording, "clean" if clean else "interrupted", now_iso())
        self._wake.set()
        try:
            self._queue.put(marker, timeout=STOP_TIMEOUT_S)
        except queue.Full:
            raise StorageError("log writer is not draining; session left recording") from None
        self._wake.set()
        if not marker.done.wait(STOP_TIMEOUT_S):
            raise StorageError(f"session {recording.session_id}: rows not committed in time")
        info = self.session(recording.session_id)
        new = {"status": info.status, "rows": info.rows, "rows_lost": info.rows_lost}
        with self._db_lock:
            insert_audit(
                self._api_conn(),
                user,
                "session.stop",
                f"session/{info.id}",
                {"status": "recording"},
                new,
                info.id,
            )
        return info

    @property
    def active_session_id(self) -> int | None:
        """The recording session's id, ``None`` if none."""
        recording = self._active
        return None if recording is None else recording.session_id

    @property
    def rows_lost(self) -> int:
        """Rows lost since ``open()`` (full queue or malformed), over all sessions."""
        return self._rows_lost + self._malformed

    # ---- writer thread -------------------------------------------------------------------

    def _run(self, conn: sqlite3.Connection) -> None:
        """The writer: wake at least every commit interval, drain the queue, commit."""
        try:
            shutdown = False
            while not shutdown:
                self._wake.wait(self._commit_interval_s)
                self._wake.clear()
                shutdown = self._drain()
                self._commit(conn)
        finally:
            conn.close()

    def _drain(self) -> bool:
        """Move every queued item into the pending batch; true when shutdown was asked."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return False
            if item is _SHUTDOWN:
                return True
            if isinstance(item, _Close):
                self._close_tally(item)
            else:
                self._add_row(*item)

    def _add_row(self, recording: _Recording, row: Sequence[float]) -> None:
        """Format one row into the batch; rows of an already stopped session are dropped."""
        if recording.session_id <= self._last_closed:
            return
        record = self._tally_for(recording).add(row)
        if record is None:
            self._malformed += 1
        else:
            self._lines.append(record)

    def _tally_for(self, recording: _Recording) -> _Tally:
        """The writer's tally of a session, a new one at its first row."""
        if self._tally is None or self._tally.recording is not recording:
            self._tally = _Tally(recording)
            self._written = None
        return self._tally

    def _close_tally(self, marker: _Close) -> None:
        """Queue the final update of the marker's session (its rows are all in the batch)."""
        tally = self._tally_for(marker.recording)
        session_id = marker.recording.session_id
        final = (
            marker.status,
            marker.stopped_at,
            tally.rows,
            tally.lost,
            tally.stats_json(),
            session_id,
        )
        self._closes.append((marker, final))
        self._tally = None
        self._last_closed = session_id

    def _commit(self, conn: sqlite3.Connection) -> None:
        """Commit the pending rows, progress and final updates in one transaction.

        On a database error everything stays pending and is retried at the next wake.
        """
        tally = self._tally
        progress = None if tally is None else (tally.rows, tally.lost)
        if not self._lines and not self._closes and progress == self._written:
            return
        try:
            with _transaction(conn):
                conn.executemany(
                    "INSERT INTO ticks (session_id, seq, line) VALUES (?, ?, ?)", self._lines
                )
                conn.executemany(
                    "UPDATE sessions SET status = ?, stopped_at = ?, rows = ?, rows_lost = ?,"
                    " stats_json = ? WHERE id = ?",
                    [final for _, final in self._closes],
                )
                if tally is not None:
                    conn.execute(
                        "UPDATE sessions SET rows = ?, rows_lost = ?, stats_json = ? WHERE id = ?",
                        (*progress, tally.stats_json(), tally.recording.session_id),
                    )
        except sqlite3.Error:
            logger.exception("log commit failed; retrying at the next wake")
            return
        self._lines.clear()
        for marker, _ in self._closes:
            marker.done.set()
        self._closes.clear()
        self._written = progress

    # ---- reading and audit ---------------------------------------------------------------

    def _api_conn(self) -> sqlite3.Connection:
        """The API-side connection (use under ``self._db_lock``)."""
        if self._conn is None:
            raise StorageError("recorder is not open")
        return self._conn

    def sessions(self) -> list[SessionInfo]:
        """Every session, newest first; the recording one with the rows committed so far."""
        with self._db_lock:
            rows = self._api_conn().execute("SELECT * FROM sessions ORDER BY id DESC").fetchall()
        return [_session_info(row) for row in rows]

    def session(self, session_id: int) -> SessionInfo:
        """One session's metadata; raises ``SessionNotFound`` if unknown."""
        with self._db_lock:
            row = (
                self._api_conn()
                .execute("SELECT * FROM sessions WHERE id = ?", (session_id,))
                .fetchone()
            )
        if row is None:
            raise SessionNotFound(f"no session {session_id}")
        return _session_info(row)

    def add_session_stats(self, session_id: int, key: str, value: Any) -> SessionInfo:
        """Store one more figure (JSON-serialisable) under ``stats[key]`` of a finished
        session; raises ``SessionNotFound``."""
        info = self.session(session_id)
        stats = {**info.stats, key: value}
        with self._db_lock:
            self._api_conn().execute(
                "UPDATE sessions SET stats_json = ? WHERE id = ?", (json.dumps(stats), session_id)
            )
        return self.session(session_id)

    def session_setup(self, session_id: int) -> dict:
        """The profile and the tuning a session started with, decoded:
        ``{"profile": {...}, "tuning_at_start": {...}}``; raises ``SessionNotFound``."""
        with self._db_lock:
            row = (
                self._api_conn()
                .execute(
                    "SELECT profile_json, tuning_json FROM sessions WHERE id = ?", (session_id,)
                )
                .fetchone()
            )
        if row is None:
            raise SessionNotFound(f"no session {session_id}")
        return {
            "profile": json.loads(row["profile_json"]),
            "tuning_at_start": json.loads(row["tuning_json"]),
        }

    def session_audit(self, session_id: int) -> list[dict]:
        """The audit entries of one session, oldest first; raises ``SessionNotFound``.

        Each entry is ``{"id", "at", "user", "action", "target", "old", "new", "session_id"}``
        with ``old`` and ``new`` decoded from JSON.
        """
        self.session(session_id)
        with self._db_lock:
            rows = (
                self._api_conn()
                .execute("SELECT * FROM audit WHERE session_id = ? ORDER BY id", (session_id,))
                .fetchall()
            )
        return [_audit_entry(row) for row in rows]

    def audit_trail(self, limit: int = 200) -> list[dict]:
        """The latest ``limit`` audit entries of all sessions (and none), newest first."""
        with self._db_lock:
            rows = (
                self._api_conn()
                .execute("SELECT * FROM audit ORDER BY id DESC LIMIT ?", (limit,))
                .fetchall()
            )
        return [_audit_entry(row) for row in rows]

    def audit(self, user: str, action: str, target: str, old: Any, new: Any) -> None:
        """Append an audit entry (who, now, old, new), attached to the recording session if any.

        ``old`` and ``new`` must be JSON-serialisable. Thread-safe.
        """
        with self._db_lock:
            insert_audit(self._api_conn(), user, action, target, old, new, self.active_session_id)

    def iter_log_csv(self, session_id: int, chunk_rows: int = 2000) -> Iterator[str]:
        """Stream a session's log as CSV text: the header line, then chunks of rows.

        Reads ``chunk_rows`` rows per query on its own connection, so it neither loads the
        whole log nor blocks the writer.

        Raises
        ------
        SessionNotFound
            At call time, before anything is yielded, if the session is unknown.
        """
        self.session(session_id)
        return self._log_chunks(session_id, chunk_rows)

    def _log_chunks(self, session_id: int, chunk_rows: int) -> Iterator[str]:
        """The generator behind ``iter_log_csv`` (keyset pagination on ``seq``)."""
        yield ",".join(_COLUMNS) + "\n"
        conn = connect(self._db_path)
        try:
            last = 0
            while True:
                rows = conn.execute(
                    "SELECT seq, line FROM ticks WHERE session_id = ? AND seq > ?"
                    " ORDER BY seq LIMIT ?",
                    (session_id, last, chunk_rows),
                ).fetchall()
                if not rows:
                    return
                last = rows[-1]["seq"]
                yield "".join(row["line"] + "\n" for row in rows)
        finally:
            conn.close()
