"""Latched faults: once raised, a fault keeps the couch stopped and the beam held until an
operator re-arms (DESIGN.md, ``GET /api/status`` → ``faults``)."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from datetime import UTC, datetime

FAULT_CODES = (
    "drive_watchdog",
    "drive_comm_lost",
    "marker_lost",
    "deadline_miss",
    "solver_failure",
    "range_limit",
    "estop",
    "drive_error",
    "loop_unstable",
)
"""Known fault codes (DESIGN.md's, plus ``drive_error``: a drive read or write failed, and
``loop_unstable``: an axis' measured residual was worse than standing still too many times
in a row, see ``control_core.reliability``)."""


@dataclass(frozen=True, slots=True)
class Fault:
    """One latched fault: code (one of ``FAULT_CODES``), what happened, since when (ISO UTC)."""

    code: str
    message: str
    since: str

    def to_json(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message, "since": self.since}


class FaultLatch:
    """The set of latched faults, one per code (the first occurrence is kept).

    Raised from the loop thread, read and cleared from the API thread.
    """

    def __init__(self) -> None:
        self._faults: dict[str, Fault] = {}
        self._lock = threading.Lock()

    def raise_fault(self, code: str, message: str) -> Fault | None:
        """Latch a fault; returns it when it is new, None when that code is already latched.

        Raises
        ------
        ValueError
            For an unknown code.
        """
        if code not in FAULT_CODES:
            raise ValueError(f"unknown fault code {code!r}")
        with self._lock:
            if code in self._faults:
                return None
            fault = Fault(code, message, datetime.now(UTC).isoformat(timespec="milliseconds"))
            self._faults[code] = fault
            return fault

    @property
    def active(self) -> bool:
        return bool(self._faults)

    def faults(self) -> list[Fault]:
        """The latched faults, oldest first."""
        with self._lock:
            return list(self._faults.values())

    def codes(self) -> tuple[str, ...]:
        """Codes of the latched faults, oldest first."""
        with self._lock:
            return tuple(self._faults)

    def clear(self) -> list[Fault]:
        """Re-arm: clear every fault; returns what was cleared."""
        with self._lock:
            cleared = list(self._faults.values())
            self._faults.clear()
            return cleared
