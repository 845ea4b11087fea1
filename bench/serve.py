"""Benchmark: `couchtrack serve` under load, against the issue's goals.

Starts `couchtrack serve` (simulated couch, default profile) on a free port with a temporary
data folder, logs in as admin, starts a recording session, enables compensation, then for
``--warmup`` + ``--duration`` s keeps ``--clients`` telemetry websockets (decimate=1, each
reading as fast as it can), ``--rps`` REST requests/s (GET /api/status, /api/tuning,
/api/sessions in turn) and one throttled download of the session's log.csv always open.
A latched fault (e.g. deadline_miss) is re-armed at once and counted (``--no-rearm``: left
latched), so that the chain keeps doing MPC work. After the warm-up it samples the server's
resident memory and ``/api/status`` every 10 s.
At the end: stop the session, check its log against the ticks, SIGTERM, wait for exit 0.

Goals (issue): wake-up jitter p99 < 1 ms, 0 deadline misses, 0 rows lost, resident memory
growth < 10 MB (10^6 bytes) over the run.
Run: .venv/bin/python bench/serve.py [--duration S] [--clients N] [--rps R] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import io
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx
import numpy as np
import psutil
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the launcher lives in tests/

from server.profiles import load_profile  # noqa: E402
from tests.serve_process import ServeProcess  # noqa: E402

HOST = "127.0.0.1"
SAMPLE_INTERVAL_S = 10.0
REST_PATHS = ("/api/status", "/api/tuning", "/api/sessions")
MAX_IN_FLIGHT = 100
"""REST requests open at once beyond which the load skips (and counts) a request."""
MB = 1e6
LOAD_GRACE_S = 1.0
"""The load runs this long (s) past the last sample."""


# --- the server process -----------------------------------------------------------------------


class Server(ServeProcess):
    """``couchtrack serve`` as the tests start it, plus what the bench measures of it."""

    def __init__(self, data_dir: Path) -> None:
        super().__init__(data_dir)
        self.ps = psutil.Process(self.proc.pid)

    @property
    def base_url(self) -> str:
        return f"http://{HOST}:{self.port}"

    def wait_ready(self, timeout_s: float = 60.0) -> str:
        """Wait for /api/health and the banner; returns the first-start admin password."""
        self.wait_healthy(timeout_s)
        return self.admin_password()

    def rss_bytes(self) -> int:
        """Resident memory of the server process and any children."""
        total = self.ps.memory_info().rss
        for child in self.ps.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                total += child.memory_info().rss
        return total

    def cpu_s(self) -> float:
        t = self.ps.cpu_times()
        return t.user + t.system

    def terminate(self, timeout_s: float = 30.0) -> tuple[int | None, float]:
        """SIGTERM; returns (exit status or None on timeout, seconds to exit)."""
        start = time.monotonic()
        self.signal(signal.SIGTERM)
        try:
            rc = self.wait(timeout_s)
        except subprocess.TimeoutExpired:
            rc = None
        return rc, time.monotonic() - start


# --- the load ---------------------------------------------------------------------------------


@dataclass
class WsClient:
    """One telemetry client's counts; ``missing`` = ticks absent between consecutive frames."""

    index: int
    frames: int = 0
    missing: int = 0
    gap_events: int = 0
    out_of_order: int = 0
    last_tick: int | None = None
    compensating: int = 0
    error: str | None = None
    frames_at_start: int = 0
    frames_at_end: int = 0


async def ws_client(client: WsClient, url: str, end: float) -> None:
    try:
        async with websockets.connect(url, max_size=None) as ws:
            while (remaining := end - time.monotonic()) > 0:
                try:
                    message = await asyncio.wait_for(ws.recv(), timeout=remaining)
                except TimeoutError:
                    break
                frame = json.loads(message)
                tick = frame["tick"]
                client.frames += 1
                client.compensating += bool(frame["compensating"])
                if client.last_tick is not None:
                    gap = tick - client.last_tick - 1
                    if gap > 0:
                        client.missing += gap
                        client.gap_events += 1
                    elif gap < 0:
                        client.out_of_order += 1
                client.last_tick = tick
    except (OSError, websockets.WebSocketException) as exc:
        client.error = repr(exc)


@dataclass
class RestLoad:
    sent: int = 0
    skipped: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    latency_ms: dict[str, list[float]] = field(default_factory=dict)
    rearms: list[tuple[float, list[str]]] = field(default_factory=list)
    """(seconds since the load started, latched fault codes) of each re-arm."""
    rearming: bool = False


async def rest_load(
    http: httpx.AsyncClient, rps: float, load: RestLoad, end: float, rearm: bool
) -> None:
    """``rps`` requests/s on a fixed schedule, each in its own task (a slow answer does not
    slow the schedule down). With ``rearm``, a status answer that shows a latched fault is
    followed by an operator re-arm, so that the chain keeps compensating."""
    in_flight: set[asyncio.Task] = set()

    async def rearm_after(faults: list[dict]) -> None:
        load.rearming = True
        try:
            load.rearms.append((time.monotonic() - start, [f["code"] for f in faults]))
            r = await http.post("/api/compensation", json={"enabled": True, "rearm": True})
            if r.status_code != 200:
                key = f"POST /api/compensation HTTP {r.status_code}"
                load.errors[key] = load.errors.get(key, 0) + 1
        except httpx.HTTPError as exc:
            key = f"POST /api/compensation {type(exc).__name__}"
            load.errors[key] = load.errors.get(key, 0) + 1
        finally:
            load.rearming = False

    async def one(path: str) -> None:
        t0 = time.perf_counter()
        try:
            r = await http.get(path)
            ok = r.status_code == 200
            key = path if ok else f"{path} HTTP {r.status_code}"
        except httpx.HTTPError as exc:
            ok, key = False, f"{path} {type(exc).__name__}"
        if ok:
            load.latency_ms.setdefault(path, []).append((time.perf_counter() - t0) * 1e3)
            if rearm and path == "/api/status" and not load.rearming:
                faults = r.json()["faults"]
                if faults:
                    await rearm_after(faults)
        else:
            load.errors[key] = load.errors.get(key, 0) + 1

    start = time.monotonic()
    i = 0
    while (due := start + i / rps) < end:
        await asyncio.sleep(max(0.0, due - time.monotonic()))
        if len(in_flight) >= MAX_IN_FLIGHT:
            load.skipped += 1
        else:
            task = asyncio.create_task(one(REST_PATHS[i % len(REST_PATHS)]))
            in_flight.add(task)
            task.add_done_callback(in_flight.discard)
            load.sent += 1
        i += 1
    if in_flight:
        await asyncio.wait(in_flight, timeout=15)


@dataclass
class Downloads:
    completed: int = 0
    cut_at_end: int = 0
    errors: int = 0
    bytes: int = 0
    open_s: float = 0.0
    last_rows: int = 0


async def log_downloads(
    http: httpx.AsyncClient, path: str, rate_bps: float, dl: Downloads, end: float
) -> None:
    """One download of ``path`` open at all times, read at most ``rate_bps`` bytes/s."""
    while time.monotonic() < end:
        start = time.monotonic()
        size = newlines = 0
        try:
            async with http.stream("GET", path) as r:
                r.raise_for_status()
                async for chunk in r.aiter_bytes(16384):
                    size += len(chunk)
                    newlines += chunk.count(b"\n")
                    pause = start + size / rate_bps - time.monotonic()
                    if pause > 0:
                        await asyncio.sleep(min(pause, max(0.0, end - time.monotonic())))
                    if time.monotonic() >= end:
                        dl.cut_at_end += 1
                        break
                else:
                    dl.completed += 1
                    dl.last_rows = newlines - 1
        except httpx.HTTPError:
            dl.errors += 1
            await asyncio.sleep(0.5)
        dl.bytes += size
        dl.open_s += time.monotonic() - start


# --- sampling ---------------------------------------------------------------------------------


@dataclass
class Sample:
    t_s: float
    rss_mb: float
    cpu_s: float
    bench_cpu_s: float
    machine_busy_s: float
    machine_total_s: float
    status: dict


async def sampler(
    server: Server,
    http: httpx.AsyncClient,
    clients: list[WsClient],
    start: float,
    duration_s: float,
    samples: list[Sample],
) -> None:
    """RSS and /api/status at ``start`` and every 10 s until ``start + duration_s``."""
    times = list(np.arange(0.0, duration_s, SAMPLE_INTERVAL_S)) + [duration_s]
    for k, offset in enumerate(times):
        await asyncio.sleep(max(0.0, start + offset - time.monotonic()))
        if k == 0:
            for c in clients:
                c.frames_at_start = c.frames
        if k == len(times) - 1:
            for c in clients:
                c.frames_at_end = c.frames
        status = (await http.get("/api/status")).json()
        rss = await asyncio.to_thread(server.rss_bytes)
        own = psutil.Process().cpu_times()
        t = time.monotonic() - start
        machine = psutil.cpu_times()
        total = sum(machine)
        busy = total - machine.idle - getattr(machine, "iowait", 0.0)
        sample = Sample(t, rss / MB, server.cpu_s(), own.user + own.system, busy, total, status)
        samples.append(sample)
        loop = status["loop"]
        print(
            f"t={sample.t_s:6.1f} s  rss {sample.rss_mb:7.1f} MB  "
            f"jitter p99 {loop['jitter_p99_ms']:.3f} ms  step p99 {loop['step_p99_ms']:.3f} ms  "
            f"misses {loop['deadline_misses']}  dropped {status['telemetry']['frames_dropped']}"
            f"  rows lost {status['rows_lost']}  clients {status['telemetry']['clients']}",
            file=sys.stderr,
            flush=True,
        )


# --- the run ----------------------------------------------------------------------------------


def log_check(text: str, ts_s: float) -> dict:
    """Rows of a log.csv and the ticks its ``t`` column spans (first to last row)."""
    rows = list(csv.reader(io.StringIO(text)))
    t = np.array([float(r[0]) for r in rows[1:]])
    if len(t) == 0:
        return {"rows": 0, "tick_span": 0, "missing_ticks": 0, "gap_events": 0}
    ticks = np.rint(t / ts_s).astype(int)
    steps = np.diff(ticks)
    return {
        "rows": len(t),
        "tick_span": int(ticks[-1] - ticks[0] + 1),
        "missing_ticks": int(ticks[-1] - ticks[0] + 1 - len(t)),
        "gap_events": int(np.count_nonzero(steps > 1)),
        "non_increasing": int(np.count_nonzero(steps < 1)),
    }


async def run(args: argparse.Namespace, server: Server, password: str) -> dict:
    base = server.base_url
    async with httpx.AsyncClient(base_url=base, timeout=10) as anon:
        r = await anon.post("/api/token", data={"username": "admin", "password": password})
        r.raise_for_status()
        token = r.json()["access_token"]
    headers = {"Authorization": f"Bearer {token}"}
    limits = httpx.Limits(max_connections=MAX_IN_FLIGHT + 10)
    async with (
        httpx.AsyncClient(base_url=base, headers=headers, timeout=10, limits=limits) as http,
        httpx.AsyncClient(base_url=base, headers=headers, timeout=30) as http_dl,
    ):
        before_session = (await http.get("/api/status")).json()
        r = await http.post("/api/sessions", json={"label": "bench-serve"})
        r.raise_for_status()
        session_id = r.json()["id"]
        r = await http.post("/api/compensation", json={"enabled": True})
        r.raise_for_status()

        load_start = time.monotonic()
        measure_start = load_start + args.warmup
        end = measure_start + args.duration + LOAD_GRACE_S  # the last sample is under load
        ws_url = f"ws://{HOST}:{server.port}/ws/telemetry?token={token}&decimate=1"
        clients = [WsClient(i) for i in range(args.clients)]
        rest, dl, samples = RestLoad(), Downloads(), []
        print(
            f"serve pid {server.proc.pid} on {base}; session {session_id}; "
            f"warm-up {args.warmup:.0f} s, then {args.duration:.0f} s measured",
            file=sys.stderr,
            flush=True,
        )
        probe = await asyncio.create_subprocess_exec(
            sys.executable,
            str(Path(__file__).with_name("wakeup_probe.py")),
            "--duration",
            str(args.warmup + args.duration),
            stdout=asyncio.subprocess.PIPE,
        )
        await asyncio.gather(
            *(ws_client(c, ws_url, end) for c in clients),
            rest_load(http, args.rps, rest, end, not args.no_rearm),
            log_downloads(
                http_dl, f"/api/sessions/{session_id}/log.csv", args.download_rate, dl, end
            ),
            sampler(server, http, clients, measure_start, args.duration, samples),
        )
        load_s = time.monotonic() - load_start
        probe_out, _ = await probe.communicate()
        bare = json.loads(probe_out)

        before_stop = (await http.get("/api/status")).json()
        r = await http.post(f"/api/sessions/{session_id}/stop")
        r.raise_for_status()
        stopped = r.json()
        after_stop = (await http.get("/api/status")).json()
        r = await http.get(f"/api/sessions/{session_id}/log.csv")
        r.raise_for_status()
        check = log_check(r.text, load_profile().ts_s)
        meta = (await http.get(f"/api/sessions/{session_id}")).json()

    rc, exit_s = server.terminate()
    return {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "load_s": load_s,
        "session_id": session_id,
        "status_before_session": before_session,
        "status_before_stop": before_stop,
        "status_after_stop": after_stop,
        "session_stop": stopped,
        "session_meta": {k: v for k, v in meta.items() if k != "audit"},
        "log_check": check,
        "bare_probe": bare,
        "samples": [asdict(s) for s in samples],
        "clients": [asdict(c) for c in clients],
        "rest": asdict(rest),
        "downloads": asdict(dl),
        "exit": {
            "status": rc,
            "seconds": exit_s,
            "output_tail": [line for line in server.lines if password not in line][-5:],
        },
    }


# --- the report -------------------------------------------------------------------------------


def yes(ok: bool) -> str:
    return "yes" if ok else "not reached"


def summarise(result: dict) -> tuple[list[tuple[str, str, str, str]], list[str]]:
    """The table rows (figure, measured, goal, reached) and extra lines."""
    samples = result["samples"]
    loops = [s["status"]["loop"] for s in samples]
    first, last = samples[0], samples[-1]
    final = result["status_before_stop"]
    measured_s = last["t_s"] - first["t_s"]
    jitter = [lp["jitter_p99_ms"] for lp in loops]
    step = [lp["step_p99_ms"] for lp in loops]
    misses_total = final["loop"]["deadline_misses"]
    misses_measured = last["status"]["loop"]["deadline_misses"] - loops[0]["deadline_misses"]

    check = result["log_check"]
    session_misses = (
        result["status_after_stop"]["loop"]["deadline_misses"]
        - result["status_before_session"]["loop"]["deadline_misses"]
    )
    session_ticks_run = (
        result["status_after_stop"]["loop"]["ticks"]
        - result["status_before_session"]["loop"]["ticks"]
    )
    unexplained = max(0, check["missing_ticks"] - session_misses)
    rows_lost_status = result["status_after_stop"]["rows_lost"]
    rows_lost_session = result["session_stop"]["rows_lost"]
    rows_match = check["rows"] == result["session_meta"]["rows"]
    rows_ok = rows_lost_status == 0 and rows_lost_session == 0 and unexplained == 0 and rows_match

    clients = result["clients"]
    rates = [(c["frames_at_end"] - c["frames_at_start"]) / measured_s for c in clients]
    client_missing = sum(c["missing"] for c in clients)
    # every client sees the loop's own skipped ticks as gaps too
    client_dropped = max(0, client_missing - len(clients) * misses_total)
    dropped_server = final["telemetry"]["frames_dropped"]
    client_errors = [c["error"] for c in clients if c["error"]]

    codes: dict[str, int] = {}
    for _, latched in result["rest"]["rearms"]:
        for code in latched:
            codes[code] = codes.get(code, 0) + 1
    if result["args"]["no_rearm"]:
        codes = {f["code"]: 1 for f in final["faults"]}
    fault_text = ", ".join(f"{n} × {code}" for code, n in codes.items()) or "none"
    rss_start, rss_end = first["rss_mb"], last["rss_mb"]
    growth = rss_end - rss_start
    rc, exit_s = result["exit"]["status"], result["exit"]["seconds"]

    bare = result["bare_probe"]
    n = len(samples)
    rows = [
        (
            f"wake-up jitter p99 (60 s window), median of {n} samples",
            f"{statistics.median(jitter):.3f} ms",
            "< 1 ms",
            yes(statistics.median(jitter) < 1),
        ),
        (
            f"wake-up jitter p99 (60 s window), worst of {n} samples",
            f"{max(jitter):.3f} ms",
            "< 1 ms",
            yes(max(jitter) < 1),
        ),
        (
            "side by side: an empty loop's wake-up jitter p99 / max / misses (machine floor)",
            f"{bare['jitter_p99_ms']:.3f} / {bare['jitter_max_ms']:.3f} ms / "
            f"{bare['deadline_misses']}",
            "—",
            "—",
        ),
        (
            "wake-up jitter max since server start",
            f"{final['loop']['jitter_max_ms']:.3f} ms",
            "—",
            "—",
        ),
        (
            f"step time p99 (60 s window), median / worst of {n} samples",
            f"{statistics.median(step):.3f} / {max(step):.3f} ms",
            "—",
            "—",
        ),
        ("step time max since server start", f"{final['loop']['step_max_ms']:.3f} ms", "—", "—"),
        (
            "deadline misses since server start (in the measured window)",
            f"{misses_total} ({misses_measured})",
            "0",
            yes(misses_total == 0),
        ),
        (
            "rows lost: status / session / log.csv ticks unaccounted",
            f"{rows_lost_status} / {rows_lost_session} / {unexplained}"
            + ("" if rows_match else " (log.csv rows != session rows)"),
            "0",
            yes(rows_ok),
        ),
        ("telemetry frames dropped, server side", str(dropped_server), "—", "—"),
        (
            f"telemetry ticks missing at the {len(clients)} clients (less skipped ticks)",
            f"{client_missing} ({client_dropped})"
            + (f", {len(client_errors)} client errors" if client_errors else ""),
            "—",
            "—",
        ),
        (
            "faults latched during the load (each re-armed at once)"
            if not result["args"]["no_rearm"]
            else "faults latched at the end (not re-armed)",
            fault_text,
            "—",
            "—",
        ),
        ("frames/s per client", ", ".join(f"{r:.2f}" for r in rates) or "no clients", "—", "—"),
        ("resident memory start → end", f"{rss_start:.1f} → {rss_end:.1f} MB", "—", "—"),
        (
            f"resident memory growth over {measured_s:.0f} s",
            f"{growth:+.1f} MB",
            "< 10 MB",
            yes(growth < 10),
        ),
        (
            "exit after SIGTERM",
            f"status {rc} in {exit_s:.1f} s" if rc is not None else "no exit in 30 s",
            "status 0",
            yes(rc == 0),
        ),
    ]

    rest = result["rest"]
    lat = {p: np.array(v) for p, v in rest["latency_ms"].items()}
    dl = result["downloads"]
    cpu = (last["cpu_s"] - first["cpu_s"]) / measured_s * 100
    bench_cpu = (last["bench_cpu_s"] - first["bench_cpu_s"]) / measured_s * 100
    cores = psutil.cpu_count()
    machine_total = last["machine_total_s"] - first["machine_total_s"]
    machine_busy = last["machine_busy_s"] - first["machine_busy_s"]
    machine_cpu = machine_busy / machine_total * 100 * cores if machine_total > 0 else 0.0
    others = max(0.0, machine_cpu - cpu - bench_cpu)
    realtime = {"True": "yes", "False": "no"}.get(
        str(final["loop"].get("realtime")), "not reported"
    )
    frames = sum(c["frames"] for c in clients)
    compensating = (
        f"{sum(c['compensating'] for c in clients) / frames * 100:.0f} %" if frames else "? %"
    )
    lines = [
        "RSS (MB) every 10 s: " + " ".join(f"{s['rss_mb']:.1f}" for s in samples),
        "jitter p99 (ms) every 10 s: " + " ".join(f"{v:.3f}" for v in jitter),
        "step p99 (ms) every 10 s: " + " ".join(f"{v:.3f}" for v in step),
        f"loop: {final['loop']['rate_hz']:.3f} Hz, {final['loop']['ticks']} ticks; "
        f"compensating in {compensating} of the frames received; real-time priority: "
        f"{realtime}",
        f"CPU (% of one core, {cores} cores): server {cpu:.0f}, this bench {bench_cpu:.0f}, "
        f"whole machine {machine_cpu:.0f} (other processes {others:.0f})",
        f"session {result['session_id']}: {check['rows']} rows in log.csv "
        f"(session rows {result['session_meta']['rows']}), t spans {check['tick_span']} ticks, "
        f"{check['missing_ticks']} missing, {session_misses} deadline misses and "
        f"{session_ticks_run} ticks run from before start to after stop",
        f"REST: {rest['sent']} sent ({rest['sent'] / result['load_s']:.1f}/s), "
        f"{rest['skipped']} skipped, errors {rest['errors'] or 0}; latency p50/p99/max ms: "
        + "; ".join(
            f"{p} {np.median(v):.1f}/{np.percentile(v, 99):.1f}/{v.max():.1f}"
            for p, v in lat.items()
        ),
        f"log.csv downloads: {dl['completed']} completed, {dl['cut_at_end']} cut at the end, "
        f"{dl['errors']} errors, {dl['bytes'] / MB:.1f} MB read, open "
        f"{dl['open_s'] / result['load_s'] * 100:.0f} % of the time, last complete one "
        f"{dl['last_rows']} rows",
    ]
    if others > 10:
        lines.append(
            f"warning: the machine was not quiet ({others:.0f} % of a core used by others)"
        )
    if client_errors:
        lines.append("client errors: " + "; ".join(client_errors))
    return rows, lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=10.0, help="load before measuring (s)")
    parser.add_argument("--clients", type=int, default=5, help="telemetry websockets")
    parser.add_argument("--rps", type=float, default=20.0, help="REST requests per second")
    parser.add_argument(
        "--download-rate", type=float, default=200e3, help="log.csv read rate (bytes/s)"
    )
    parser.add_argument(
        "--no-rearm",
        action="store_true",
        help="leave a latched fault latched (default: re-arm, so that the chain keeps working)",
    )
    parser.add_argument("--out", type=Path, help="write every figure and sample as JSON")
    args = parser.parse_args()
    if args.duration <= 0 or args.rps <= 0 or args.clients < 0 or args.download_rate <= 0:
        parser.error("--duration, --rps and --download-rate must be > 0, --clients >= 0")

    with tempfile.TemporaryDirectory(prefix="couchtrack-bench-") as tmp:
        server = Server(Path(tmp) / "data")
        try:
            password = server.wait_ready()
            result = asyncio.run(run(args, server, password))
        finally:
            server.close()

    rows, lines = summarise(result)
    keys = ("figure", "measured", "goal", "reached")
    result["table"] = [dict(zip(keys, r, strict=True)) for r in rows]
    print(
        f"`couchtrack serve`, {args.duration:.0f} s measured after {args.warmup:.0f} s warm-up: "
        f"{args.clients} telemetry clients, {args.rps:g} REST requests/s, a log download open"
    )
    print()
    print("| figure | measured | goal | reached? |")
    print("| --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()
    for line in lines:
        print(line)
    if result["exit"]["status"] != 0:
        print("serve output (tail):\n" + "\n".join(result["exit"]["output_tail"]))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
        print(f"figures written to {args.out}")


if __name__ == "__main__":
    main()
