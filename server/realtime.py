"""What a thread with deadlines asks of the system and of its process (Linux): a SCHED_FIFO
priority, a short interpreter switch interval, single-threaded BLAS, and a frozen start-up
heap.

Single-threaded BLAS. OpenBLAS splits even a small solve (the joint ridge predictor's normal
equations, 96 unknowns) over worker threads, and the calling thread spins until they
are done. The workers run at normal priority, so any other busy process delays them, and the
loop thread, real-time priority or not, spins on: measured with two CPU-bound processes
beside the hardware-in-the-loop rig, that solve alone took 17-113 ms of CPU time in single
ticks; with one BLAS thread no chain step took more than 11 ms (README, "The loop on a busy
machine"). At these sizes the extra threads gain nothing.

Frozen start-up heap. A full (generation-2) garbage collection holds the interpreter, in
whichever thread it runs, for as long as it takes to traverse every tracked object; in the
serve process (web stack, 3D view, chain) that was 178-233 ms, 9-11 missed ticks and a
``deadline_miss``, about once a minute under ``bench/serve.py``'s load. Frozen once the
server is up, those objects are left out of every later collection: 9.5 ms, no miss, in the
same run length (README, "The loop on a busy machine"). A frozen object that is dropped
later is freed by reference counting only, so a reference cycle among them (the start-up
chain's, after a retune) is kept: once, not growing.
"""

from __future__ import annotations

import gc
import os
import sys

from threadpoolctl import threadpool_info, threadpool_limits

LOOP_PRIORITY = 10
"""SCHED_FIFO priority (1-99) of the control loop's thread: other processes cannot preempt
it for a time slice (tens of ms on a busy machine, measured). Where the system refuses, the
loop runs at normal priority and says so in ``/api/status`` (``loop.realtime``)."""

DEVICE_PRIORITY = 5
"""SCHED_FIFO priority of the drive emulator's threads: an emulated device answers like a
real one, whatever else the machine does, but never ahead of the control loop."""

SWITCH_INTERVAL_S = 0.0005
"""Interpreter thread switch interval (s) in a process with a deadline thread: a thread that
wakes must get the interpreter back from the others within a fraction of a millisecond, not
the default 5 ms."""


def request_realtime_priority(priority: int = LOOP_PRIORITY) -> bool:
    """Put the calling thread under SCHED_FIFO at ``priority``; False where the system does
    not allow it (it needs root or CAP_SYS_NICE), and the thread keeps its priority."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError):
        return False
    return True


def prepare_process_for_deadlines() -> None:
    """Shorten the switch interval (``SWITCH_INTERVAL_S``) and limit every BLAS library
    loaded so far to one thread, for the whole process; call it after numpy and scipy are
    imported, before the deadline thread starts."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    threadpool_limits(limits=1, user_api="blas")


def freeze_startup_heap() -> int:
    """Leave every object that exists now out of later garbage collections (``gc.freeze``)
    and return how many there are; call it once the process has built what it keeps for its
    life. No collection first: it would stall the running loop as long as the ones this
    avoids (the garbage of start-up, frozen with the rest, is kept once, for the process's
    life). The count walks every frozen object (4 ms for 140 000): ask for it once."""
    gc.freeze()
    return gc.get_freeze_count()


def blas_threads() -> int:
    """The most threads any loaded BLAS library may use (0 when none is loaded)."""
    counts = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
    return max(counts, default=0)
