"""Timing figures of the real-time loop: wake-up jitter, step time, deadline misses, rate."""

from __future__ import annotations

import threading

import numpy as np

WINDOW_TICKS = 3000
"""Ticks (60 s at 50 Hz) over which the percentiles in ``snapshot()`` are taken."""


class LoopStats:
    """Ring buffers of per-tick timings, written by the loop thread, read by the API.

    Parameters
    ----------
    ts_s : float > 0
        Tick period (s).
    window : int >= 1
        Ticks kept for the percentiles.
    """

    def __init__(self, ts_s: float, window: int = WINDOW_TICKS) -> None:
        self.ts_s = ts_s
        self._jitter_ms = np.zeros(window)
        self._step_ms = np.zeros(window)
        self._lock = threading.Lock()
        self.ticks = 0
        self.realtime = False
        self.blas_threads = 0
        self.gc_frozen_objects = 0  # counted once: gc.get_freeze_count() walks them all
        self.drive_errors = 0
        self.samples_rejected = 0
        self.deadline_misses = 0
        self.consecutive_misses = 0
        self.jitter_max_ms = 0.0
        self.step_max_ms = 0.0
        self._started = 0.0
        self._last = 0.0

    def start(self, t_s: float) -> None:
        """Mark the loop start at perf-counter time ``t_s``."""
        self._started = self._last = t_s

    def missed(self, count: int) -> None:
        """``count`` ticks were skipped because the loop woke too late."""
        self.deadline_misses += count
        self.consecutive_misses = self.consecutive_misses + count if count else 0

    def tick(self, jitter_s: float, step_s: float, now_s: float) -> None:
        """One tick ran: woke ``jitter_s`` after its deadline, computed for ``step_s``."""
        i = self.ticks % len(self._jitter_ms)
        jitter_ms, step_ms = jitter_s * 1e3, step_s * 1e3
        with self._lock:
            self._jitter_ms[i] = jitter_ms
            self._step_ms[i] = step_ms
            self.ticks += 1
        self.jitter_max_ms = max(self.jitter_max_ms, jitter_ms)
        self.step_max_ms = max(self.step_max_ms, step_ms)
        self._last = now_s

    def snapshot(self) -> dict[str, float | int]:
        """The contract's ``loop`` figures plus maxima since start (ms, Hz) and whether the
        loop thread runs at real-time priority, the BLAS threads it may use and the objects
        left out of garbage collection (``server.realtime``)."""
        with self._lock:
            n = min(self.ticks, len(self._jitter_ms))
            jitter = self._jitter_ms[:n].copy()
            step = self._step_ms[:n].copy()
        elapsed = self._last - self._started
        return {
            "rate_hz": (self.ticks - 1) / elapsed if self.ticks > 1 and elapsed > 0 else 0.0,
            "ticks": self.ticks,
            "deadline_misses": self.deadline_misses,
            "jitter_p99_ms": float(np.percentile(jitter, 99)) if n else 0.0,
            "jitter_max_ms": self.jitter_max_ms,
            "step_p99_ms": float(np.percentile(step, 99)) if n else 0.0,
            "step_max_ms": self.step_max_ms,
            "window_ticks": n,
            "realtime": self.realtime,
            "blas_threads": self.blas_threads,
            "gc_frozen_objects": self.gc_frozen_objects,
            "drive_errors": self.drive_errors,
            "samples_rejected": self.samples_rejected,
        }
