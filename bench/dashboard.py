"""Benchmark: the loop's timing with operator dashboards open against none, in one run
(issue 6).

One ``couchtrack serve`` (simulated drive, built-in source) compensates throughout. Phases
of ``--duration`` s after ``--warmup`` s alternate ``none`` (no browser) and ``dashboards``
(``--dashboards`` pages of the operator page, each in its own browser context of one headless
Debian Chromium, logged in as admin, live view and 3D view running); ``--rounds`` pairs.
Each phase also runs the empty wake-up probe (``bench/wakeup_probe.py``) alongside: the
machine's own misses and jitter at the same time. A latched fault is re-armed and counted.
Goal: no measurable degradation of the loop (within noise), 0 deadline misses.

Run: .venv/bin/python bench/dashboard.py [--duration S] [--warmup S] [--rounds N]
     [--dashboards N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import psutil
from playwright.sync_api import Browser, Page, sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the launcher lives in tests/

from bench.phases import SimRig, median_text, run_phase  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
VIEWPORT = {"width": 1280, "height": 800}
LIVE_TIMEOUT_MS = 30_000
"""Longest wait for a dashboard to log in and show a changing residual."""


def open_dashboard(browser: Browser, rig: SimRig) -> Page:
    """A logged-in dashboard whose residual readout has changed once (the live view runs)."""
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.goto(rig.serve.url("/"))
    page.fill("#login-username", "admin")
    page.fill("#login-password", rig.password)
    page.click("#login-submit")
    page.wait_for_selector("#app", state="visible", timeout=LIVE_TIMEOUT_MS)
    first = page.text_content("#residual-long")
    page.wait_for_function(
        "first => document.querySelector('#residual-long').textContent !== first",
        arg=first,
        timeout=LIVE_TIMEOUT_MS,
    )
    return page


def chromium_cpu_s() -> dict[int, float]:
    """CPU time (s) of each Chromium process this benchmark started, by pid (browser,
    renderers, GPU and utility processes; Playwright's driver is not counted)."""
    times = {}
    for proc in psutil.Process().children(recursive=True):
        try:
            if proc.name().startswith("chrom"):
                t = proc.cpu_times()
                times[proc.pid] = t.user + t.system
        except psutil.Error:
            continue
    return times


def cpu_used_s(before: dict[int, float], after: dict[int, float]) -> float:
    """CPU time (s) spent between two ``chromium_cpu_s()`` readings by the processes alive at
    the second (a process that ended in between is not counted: its time is gone)."""
    return sum(t - before.get(pid, 0.0) for pid, t in after.items())


def run(args: argparse.Namespace) -> dict[str, list[dict]]:
    results: dict[str, list[dict]] = {"none": [], "dashboards": []}
    with (
        tempfile.TemporaryDirectory(prefix="couchtrack-bench-") as tmp,
        sync_playwright() as playwright,
    ):
        rig = SimRig(Path(tmp))
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            for k in range(args.rounds):
                for name in results:
                    pages = []
                    if name == "dashboards":
                        pages = [open_dashboard(browser, rig) for _ in range(args.dashboards)]
                    cpu0, t0 = chromium_cpu_s(), time.monotonic()
                    result = run_phase(rig, args.warmup, args.duration, with_floor=True)
                    used_s = cpu_used_s(cpu0, chromium_cpu_s())
                    result["browser_cpu_pct"] = 100 * used_s / (time.monotonic() - t0)
                    for page in pages:
                        page.context.close()
                    results[name].append(result)
                    print(f"{name} round {k + 1}: {result}", file=sys.stderr, flush=True)
        finally:
            browser.close()
            rig.close()
    return results


def report(args: argparse.Namespace, results: dict[str, list[dict]]) -> None:
    print(
        f"\n{args.rounds} rounds of {args.duration:.0f} s per phase, "
        f"{args.dashboards} dashboards at 1280×800; medians over rounds, totals where marked"
    )
    print("\n| figure | no dashboard | dashboards open |")
    print("| --- | --- | --- |")
    for label, key in (
        ("loop wake-up jitter p99 (ms)", "jitter_p99_ms"),
        ("empty loop alongside: jitter p99 (ms)", "floor_jitter_p99_ms"),
        ("loop step time p99 (ms)", "step_p99_ms"),
        ("Chromium CPU (% of one core)", "browser_cpu_pct"),
    ):
        cells = [median_text([r[key] for r in results[name]]) for name in results]
        print(f"| {label} | " + " | ".join(cells) + " |")
    for label, key in (
        ("loop deadline misses (total)", "misses"),
        ("empty loop alongside: misses (total)", "floor_misses"),
        ("ticks run (total)", "ticks"),
        ("faults re-armed (total)", "rearms"),
    ):
        cells = [str(sum(r[key] for r in results[name])) for name in results]
        print(f"| {label} | " + " | ".join(cells) + " |")
    ratio = [
        d["jitter_p99_ms"] / n["jitter_p99_ms"]
        for n, d in zip(results["none"], results["dashboards"], strict=True)
        if n["jitter_p99_ms"]
    ]
    print(f"\njitter p99 ratio dashboards / none, median over rounds: {median_text(ratio)}")
    misses = sum(r["misses"] for r in results["dashboards"])
    verdict = "reached" if misses == 0 else "not reached"
    print(f"goal 0 deadline misses with dashboards open: {verdict}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="measured s per phase")
    parser.add_argument("--warmup", type=float, default=10.0, help="s before measuring")
    parser.add_argument("--rounds", type=int, default=3, help="none/dashboards pairs")
    parser.add_argument("--dashboards", type=int, default=3, help="pages open at once")
    args = parser.parse_args()
    report(args, run(args))


if __name__ == "__main__":
    main()
