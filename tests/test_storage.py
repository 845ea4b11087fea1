"""Session recording and the audit trail on real SQLite files (``server.storage``)."""

from __future__ import annotations

import csv
import io
import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from server.log_format import TICK_FIELDS, log_header
from server.storage import Recorder, SessionActive, SessionNotFound

HEADER = log_header()
WIDTH = len(HEADER)
FLAGS = len(TICK_FIELDS)  # t and the 0/1 columns
REPO = Path(__file__).resolve().parents[1]


def tick(t: float, value: float = 0.0, beam_on: int = 1) -> tuple[float, ...]:
    """A log row at loop time ``t`` (s): flags beam_on, 1, 1, 1, 0 and every other column
    ``value``."""
    return (t, beam_on, 1, 1, 1, 0, *([value] * (WIDTH - FLAGS)))


def start(recorder: Recorder, label: str = "test") -> int:
    return recorder.start_session(
        label=label,
        user="alice",
        profile_name="elekta_precise",
        profile_json='{"name": "elekta_precise"}',
        tuning_json='{"latency_s": 0.36}',
        drive="sim",
        source="builtin:sinusoid",
    )


def log_rows(recorder: Recorder, session_id: int) -> list[list[str]]:
    """The session's log parsed with ``csv``, header first."""
    return list(csv.reader(io.StringIO("".join(recorder.iter_log_csv(session_id)))))


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return tmp_path / "couchtrack.sqlite3"


@pytest.fixture
def recorder(db: Path):
    rec = Recorder(db)
    assert rec.open() == []
    yield rec
    rec.close()


def test_round_trip_header_values_and_relative_time(recorder: Recorder):
    session_id = start(recorder)
    assert recorder.active_session_id == session_id
    row = [100.0, 1, 0, 1, 0, 1, *(1.23456 + i for i in range(WIDTH - FLAGS))]
    row[HEADER.index("long_predicted_mm")] = math.nan
    recorder.record(row)
    recorder.record(tick(100.02, -0.5, beam_on=0))
    recorder.record(tick(100.04, 2.0))
    info = recorder.stop_session("alice")
    recorder.record(tick(100.06))  # after the stop: belongs to no session

    assert recorder.active_session_id is None
    assert (info.status, info.rows, info.rows_lost) == ("clean", 3, 0)
    assert info.stopped_at is not None and info.duration_s >= 0.0
    rows = log_rows(recorder, session_id)
    assert rows[0] == HEADER
    assert len(rows) == 4
    first = rows[1]
    assert first[:FLAGS] == ["0.000", "1", "0", "1", "0", "1"]
    assert first[FLAGS] == "1.2346"
    assert first[FLAGS + 1] == "2.2346"
    assert first[HEADER.index("long_predicted_mm")] == ""
    assert rows[2][: FLAGS + 1] == ["0.020", "0", "1", "1", "1", "0", "-0.5000"]
    assert rows[3][0] == "0.040"
    assert [r[0] for r in rows[1:]] == ["0.000", "0.020", "0.040"]

    second = start(recorder, "second")  # its time origin is its own first row
    recorder.record(tick(250.5))
    recorder.record(tick(250.52))
    assert recorder.stop_session("bob").rows == 2
    assert [r[0] for r in log_rows(recorder, second)[1:]] == ["0.000", "0.020"]
    assert recorder.session(session_id).rows == 3


def test_fifty_hertz_from_a_thread_keeps_every_row(db: Path):
    rec = Recorder(db, queue_rows=200)  # smaller than the run: the writer must keep draining
    rec.open()
    session_id = start(rec)

    def loop() -> None:
        deadline = time.perf_counter()
        for k in range(1000):  # 20 s at 50 Hz of loop time, paced 5x faster than real time
            rec.record(tick(k * 0.02, float(k)))
            deadline += 0.004
            time.sleep(max(0.0, deadline - time.perf_counter()))

    thread = threading.Thread(target=loop)
    thread.start()
    thread.join()
    info = rec.stop_session("alice")
    rows = log_rows(rec, session_id)
    rec.close()

    assert (info.rows, info.rows_lost, rec.rows_lost) == (1000, 0, 0)
    assert len(rows) == 1001
    assert rows[-1][0] == "19.980"
    assert [float(r[FLAGS]) for r in rows[1:]] == [float(k) for k in range(1000)]


def test_full_queue_counts_lost_rows_without_blocking(db: Path):
    rec = Recorder(db, queue_rows=10, commit_interval_s=60.0)  # the writer sleeps meanwhile
    rec.open()
    start(rec)
    for k in range(10_000):
        rec.record(tick(k * 0.02))
    assert rec.rows_lost == 9_990  # record() returned every time; only the queue's 10 were kept
    info = rec.stop_session("alice")
    rec.close()
    assert (info.rows, info.rows_lost) == (10, 9_990)


def test_stats_match_numpy(recorder: Recorder):
    rng = np.random.default_rng(7)
    n = 500
    errors = rng.normal(0.0, [0.5, 1.0, 2.0], size=(n, 3))
    errors[rng.random((n, 3)) < 0.1] = np.nan
    beam = (rng.random(n) < 0.4).astype(int)
    columns = [HEADER.index(f"{axis}_error_mm") for axis in ("lat", "long", "vert")]
    session_id = start(recorder)
    for k in range(n):
        row = list(tick(k * 0.02, 0.0, beam_on=int(beam[k])))
        for column, error in zip(columns, errors[k], strict=True):
            row[column] = float(error)
        recorder.record(row)
    info = recorder.stop_session("alice")

    assert info == recorder.session(session_id)
    for i, axis in enumerate(("lat", "long", "vert")):
        stats = info.stats["axes"][axis]
        finite = errors[~np.isnan(errors[:, i]), i]
        assert stats["n"] == len(finite)
        assert stats["rmse_mm"] == pytest.approx(np.sqrt(np.mean(finite**2)), rel=1e-12)
        assert stats["max_abs_mm"] == pytest.approx(np.max(np.abs(finite)), rel=1e-12)
    assert info.stats["beam_on_fraction"] == pytest.approx(beam.mean(), rel=1e-12)
    assert json.loads(json.dumps(info.to_json()))["stats"] == info.stats


def test_hold_codes_are_whole_numbers_in_the_log_and_fractions_in_the_stats(recorder):
    codes = np.repeat([1, 0, 3, 4, 2, 0], [50, 200, 30, 20, 10, 190])  # 500 rows on long
    column = HEADER.index("long_hold")
    session_id = start(recorder)
    for k, code in enumerate(codes):
        row = list(tick(k * 0.02))
        row[column] = float(code)
        recorder.record(row)
    info = recorder.stop_session("alice")

    logged = [r[column] for r in log_rows(recorder, session_id)[1:]]
    assert logged == [str(c) for c in codes]
    held = info.stats["axes"]["long"]["held_fraction"]
    assert held == {"learning": 0.1, "still": 0.02, "prediction": 0.06, "residual": 0.04}
    assert set(info.stats["axes"]["lat"]["held_fraction"].values()) == {0.0}


def test_second_start_and_unknown_ids_raise(recorder: Recorder):
    session_id = start(recorder)
    with pytest.raises(SessionActive):
        start(recorder)
    assert recorder.active_session_id == session_id
    recorder.stop_session("alice")
    with pytest.raises(SessionNotFound):
        recorder.stop_session("alice")
    with pytest.raises(SessionNotFound):
        recorder.session(session_id + 1)
    with pytest.raises(SessionNotFound):
        recorder.session_audit(session_id + 1)
    with pytest.raises(SessionNotFound):
        recorder.iter_log_csv(session_id + 1)  # at call time, before iteration


KILLED_WRITER = """
import json, os, signal, sys, time
from pathlib import Path
from server.log_format import TICK_FIELDS, log_header
from server.storage import Recorder

rec = Recorder(Path(sys.argv[1]), commit_interval_s=0.25)
rec.open()
session_id = rec.start_session("killed", "alice", "p", "{}", "{}", "sim", "builtin:x")
width = len(log_header())
times = []
start = time.perf_counter()
while time.perf_counter() - start < 1.5:
    k = len(times)
    rec.record((k * 0.02, 1, 1, 1, 1, 0, *([float(k)] * (width - len(TICK_FIELDS)))))
    times.append(time.perf_counter())
    time.sleep(0.02)
now = time.perf_counter()
old = sum(1 for t in times if t < now - 0.75)  # older than 0.5 s + the commit interval
print(json.dumps({"id": session_id, "rows": len(times), "old": old}), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_sigkill_leaves_an_interrupted_session_with_its_committed_rows(db: Path):
    proc = subprocess.run(
        [sys.executable, "-c", KILLED_WRITER, str(db)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    killed = json.loads(proc.stdout)
    assert killed["rows"] >= 50

    rec = Recorder(db)
    assert rec.open() == [killed["id"]]
    try:
        info = rec.session(killed["id"])
        rows = log_rows(rec, killed["id"])
        audit = rec.session_audit(killed["id"])
    finally:
        rec.close()
    assert info.status == "interrupted"
    assert info.stopped_at is not None
    assert killed["old"] <= info.rows <= killed["rows"]
    assert len(rows) - 1 == info.rows
    assert [float(r[FLAGS]) for r in rows[1:]] == [float(k) for k in range(info.rows)]
    assert info.stats["axes"]["lat"]["n"] == info.rows
    assert info.duration_s == pytest.approx(float(rows[-1][0]), abs=0.002)
    assert [a["action"] for a in audit] == ["session.start", "session.interrupted"]
    again = Recorder(db)
    assert again.open() == []  # marked once
    again.close()


def test_audit_entries_per_session_and_in_the_trail(recorder: Recorder):
    recorder.audit("carol", "user.add", "users/dave", None, {"role": "viewer"})
    session_id = start(recorder)
    recorder.audit(
        "carol", "tuning.update", "tuning", {"latency_s": 0.36}, {"latency_s": 0.4, "q": [1, 2]}
    )
    recorder.stop_session("bob")

    entries = recorder.session_audit(session_id)
    assert [(e["user"], e["action"]) for e in entries] == [
        ("alice", "session.start"),
        ("carol", "tuning.update"),
        ("bob", "session.stop"),
    ]
    tuning = entries[1]
    assert tuning["old"] == {"latency_s": 0.36}
    assert tuning["new"] == {"latency_s": 0.4, "q": [1, 2]}
    assert tuning["target"] == "tuning" and tuning["at"].endswith("+00:00")
    assert entries[0]["old"] is None and entries[0]["new"]["label"] == "test"
    assert entries[2]["new"] == {"status": "clean", "rows": 0, "rows_lost": 0}

    trail = recorder.audit_trail()
    assert [e["action"] for e in trail] == [
        "session.stop",
        "tuning.update",
        "session.start",
        "user.add",
    ]
    assert trail[-1]["session_id"] is None and trail[-1]["new"] == {"role": "viewer"}
    assert [e["action"] for e in recorder.audit_trail(limit=2)] == ["session.stop", "tuning.update"]


def test_log_streams_in_chunks(recorder: Recorder):
    session_id = start(recorder)
    for k in range(25):
        recorder.record(tick(k * 0.02, float(k)))
    recorder.stop_session("alice")

    chunks = list(recorder.iter_log_csv(session_id, chunk_rows=10))
    assert len(chunks) == 4  # header, then 10 + 10 + 5 rows
    assert all(chunk.endswith("\n") for chunk in chunks)
    rows = list(csv.reader(io.StringIO("".join(chunks))))
    assert rows[0] == HEADER
    assert [float(r[FLAGS]) for r in rows[1:]] == [float(k) for k in range(25)]


def test_sessions_newest_first_with_rows_so_far(recorder: Recorder):
    first = start(recorder, "first")
    recorder.stop_session("alice")
    second = start(recorder, "second")
    for k in range(5):
        recorder.record(tick(k * 0.02))
    deadline = time.monotonic() + 5.0
    while recorder.session(second).rows < 5 and time.monotonic() < deadline:
        time.sleep(0.05)  # the writer commits at least every commit interval
    listed = recorder.sessions()
    assert [(s.id, s.label, s.status, s.rows) for s in listed] == [
        (second, "second", "recording", 5),
        (first, "first", "clean", 0),
    ]
    assert listed[0].stopped_at is None and listed[0].duration_s is None


def test_close_is_idempotent_and_stops_cleanly(db: Path):
    rec = Recorder(db)
    rec.open()
    session_id = start(rec)
    for k in range(7):
        rec.record(tick(k * 0.02))
    rec.close()
    rec.close()
    rec.record(tick(1.0))  # after close: dropped, no error

    again = Recorder(db)
    assert again.open() == []
    info = again.session(session_id)
    audit = again.session_audit(session_id)
    again.close()
    assert (info.status, info.rows, info.rows_lost) == ("clean", 7, 0)
    assert audit[-1]["user"] == "system" and audit[-1]["action"] == "session.stop"
