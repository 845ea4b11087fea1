"""Benchmark: the loop's timing with the Modbus drive and the OpenIGTLink source against the
simulated drive and the built-in source, in one run (issue 5).

Phases, each ``--duration`` s of compensation after ``--warmup`` s, in turn: ``sim`` (serve
with ``--drive sim``) and ``hardware`` (serve with ``--drive modbus://…`` against
``couchtrack emulate-drive`` and ``--source igtl://…`` from a pyigtl tracker streaming
paper-sinusoid at 30 Hz; the rig of ``tests/rig.py``). A latched fault is re-armed and
counted, so the chain keeps working. Goal: 0 deadline misses. ``--hogs N`` runs N CPU-bound
processes at normal priority throughout: a busy machine, reproducibly.

Run: .venv/bin/python bench/hardware.py [--duration S] [--warmup S] [--rounds N] [--hogs N]
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the test rig lives in tests/

from bench.phases import SimRig, median_text, run_phase  # noqa: E402
from server.profiles import load_profile  # noqa: E402
from tests.rig import Rig  # noqa: E402


@contextlib.contextmanager
def cpu_hogs(n: int) -> Iterator[None]:
    """``n`` busy-looping processes at normal priority while the block runs."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="measured s per phase")
    parser.add_argument("--warmup", type=float, default=10.0, help="s of compensation first")
    parser.add_argument("--rounds", type=int, default=2, help="sim/hardware pairs")
    parser.add_argument("--hogs", type=int, default=0, help="CPU-bound processes beside")
    args = parser.parse_args()
    profile = load_profile()
    results: dict[str, list[dict]] = {"sim": [], "hardware": []}
    with tempfile.TemporaryDirectory(prefix="couchtrack-bench-") as tmp, cpu_hogs(args.hogs):
        for k in range(args.rounds):
            for name in results:
                data = Path(tmp) / f"{name}-{k}"
                rig = Rig(data, profile) if name == "hardware" else SimRig(data)
                try:
                    results[name].append(run_phase(rig, args.warmup, args.duration))
                finally:
                    rig.close()
                print(f"{name} round {k + 1}: {results[name][-1]}", flush=True)
    print(
        f"\n{args.rounds} rounds of {args.duration:.0f} s per configuration, medians over "
        f"rounds, {args.hogs} CPU-bound processes beside"
    )
    print("\n| figure | sim drive, built-in source | Modbus drive, OpenIGTLink source |")
    print("| --- | --- | --- |")
    rows = [
        ("wake-up jitter p99 (ms, last 60 s)", "jitter_p99_ms"),
        ("step time p99 (ms, incl. drive I/O)", "step_p99_ms"),
        ("Modbus exchange median (ms)", "exchange_p50_ms"),
        ("Modbus exchange p99 (ms)", "exchange_p99_ms"),
    ]
    for label, key in rows:
        sim = median_text([r[key] for r in results["sim"]])
        hw = median_text([r[key] for r in results["hardware"]])
        print(f"| {label} | {sim} | {hw} |")
    for label, key in (
        ("deadline misses (total)", "misses"),
        ("ticks run (total)", "ticks"),
        ("faults re-armed (total)", "rearms"),
        ("failed Modbus exchanges (total)", "failed_exchanges"),
    ):
        sim = sum(r[key] for r in results["sim"])
        hw = sum(r[key] for r in results["hardware"])
        print(f"| {label} | {sim} | {hw} |")
    verdict = "reached" if sum(r["misses"] for r in results["hardware"]) == 0 else "not reached"
    print(f"\ngoal 0 deadline misses with the hardware path: {verdict}")


if __name__ == "__main__":
    main()
