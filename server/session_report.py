"""The physicist's latency check on a recorded session: how far the couch lags behind the
negated target, measured by cross-correlation on the session log.

With the latency compensated exactly, the couch follows the negated *true* target, which the
tracker reports ``tracker_delay_s`` late: the couch then leads the negated tracker samples by
that delay. What is left, ``lag + tracker_delay_s``, is the latency the loop does not
compensate (positive: the couch is late; the paper's un-modelled 0.08 s would show here).
"""

from __future__ import annotations

import io

import numpy as np

from control_core.latency import estimate_lag_s
from control_core.profile import AXES

MIN_COMPENSATED_S = 5.0
"""Compensated time (s) a session needs before its lag is reported."""

MAX_LAG_S = 1.0
"""Lags searched (s), either way."""

MIN_MOTION_MM = 0.5
"""RMS target motion (mm) an axis needs to be measured."""


def read_log(csv_text: str) -> tuple[list[str], np.ndarray]:
    """Header and values of a session log (empty fields → NaN)."""
    header_line, _, body = csv_text.partition("\n")
    header = header_line.split(",")
    if not body.strip():
        return header, np.zeros((0, len(header)))
    return header, np.genfromtxt(io.StringIO(body), delimiter=",", ndmin=2)


def session_latency(
    header: list[str], values: np.ndarray, ts_s: float, tracker_delay_s: float
) -> dict[str, dict[str, float]] | None:
    """Per moving axis: ``couch_lag_s`` (couch behind the negated tracker samples, s),
    ``correlation`` and ``uncompensated_s`` (``couch_lag_s + tracker_delay_s``). None when
    the session compensated for less than ``MIN_COMPENSATED_S``."""
    if values.size == 0:
        return None
    compensating = values[:, header.index("compensating")] == 1
    if compensating.sum() * ts_s < MIN_COMPENSATED_S:
        return None
    report = {}
    for axis in AXES:
        target = values[compensating, header.index(f"{axis}_target_mm")]
        couch = values[compensating, header.index(f"{axis}_couch_mm")]
        if not np.nanstd(target) >= MIN_MOTION_MM:
            continue
        lag, correlation = estimate_lag_s(-target, couch, ts_s, MAX_LAG_S)
        if np.isfinite(lag):
            report[axis] = {
                "couch_lag_s": round(lag, 4),
                "correlation": round(correlation, 3),
                "uncompensated_s": round(lag + tracker_delay_s, 4),
            }
    return report
