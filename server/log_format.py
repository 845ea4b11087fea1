"""The per-tick log's columns (DESIGN.md contract), shared by every writer of session logs."""

from __future__ import annotations

from control_core.profile import AXES

TICK_FIELDS: tuple[str, ...] = (
    "t",
    "beam_on",
    "compensating",
    "target_seen",
    "prediction_ok",
    "fault",
)
"""Per-tick columns: time (s), beam permit (0/1), compensating (0/1), marker seen (0/1),
prediction reliable on every moving axis (0/1; see ``control_core.reliability``), a fault
latched (0/1; which one is in the audit trail and ``/api/status``)."""

AXIS_FIELDS: tuple[str, ...] = (
    "target_mm",
    "couch_mm",
    "predicted_mm",
    "error_mm",
    "u_v",
    "drive_v",
    "applied_v",
    "measured_mm",
    "reference_mm",
    "hold",
)
"""Per-axis columns, each prefixed ``<axis>_``: target, couch position, predicted target,
residual error = target + couch, controller output (linear domain), drive voltage requested
(absolute), drive voltage applied after the drive's own limiting, potentiometer reading, couch
reference when the command acts, and why the reliability rule holds the axis as a code
(``control_core.reliability.hold_code``: 0 not held, 1 learning, 2 still, 3 prediction,
4 residual)."""

CODE_FIELDS: tuple[str, ...] = ("hold",)
"""Per-axis columns that hold whole-number codes, not measurements."""


def log_header() -> list[str]:
    """All column names in order: tick fields, then every axis (lat, long, vert)."""
    return [*TICK_FIELDS, *(f"{axis}_{field}" for axis in AXES for field in AXIS_FIELDS)]
