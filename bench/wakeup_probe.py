"""The machine's own floor for the loop's timing: an empty 50 Hz loop that waits exactly as
the server's loop does (same sleep function, same real-time priority), with no work, no
HTTP and no GIL contention. Run side by side with a benchmark to tell what the server adds
from what the machine does anyway.

    python bench/wakeup_probe.py --duration 60      # prints one JSON object
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from server.control_loop import ControlLoop, new_event_loop
from server.realtime import request_realtime_priority


async def probe(duration_s: float, ts_s: float) -> dict:
    """Lateness of each wake-up (ms) and ticks whose deadline had passed by a whole period."""
    t0 = time.perf_counter()
    late_ms, misses, k = [], 0, 1
    while k * ts_s <= duration_s:
        wake = await ControlLoop._sleep_until(t0 + k * ts_s)
        skipped = int((wake - t0) / ts_s) - k
        if skipped > 0:
            misses += skipped
            k += skipped
        late_ms.append((wake - (t0 + k * ts_s)) * 1e3)
        k += 1
    late = np.array(late_ms)
    return {
        "ticks": len(late),
        "jitter_median_ms": float(np.median(late)),
        "jitter_p99_ms": float(np.percentile(late, 99)),
        "jitter_max_ms": float(late.max()),
        "deadline_misses": misses,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds")
    parser.add_argument("--ts", type=float, default=0.02, help="tick period (s)")
    args = parser.parse_args()
    realtime = request_realtime_priority()
    loop = new_event_loop()
    try:
        result = loop.run_until_complete(probe(args.duration, args.ts))
    finally:
        loop.close()
    print(json.dumps({**result, "realtime": realtime}))


if __name__ == "__main__":
    main()
