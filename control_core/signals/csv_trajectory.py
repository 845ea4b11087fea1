"""Parse the trajectory CSV contract (DESIGN.md, "Trajectory CSV") into a Trajectory.

The caller reads the file; this module only checks the text and resamples it::

    # lines starting with '#' are comments; blank lines are ignored
    t,lat,long,vert,valid
    0.00,0.0,-5.36,2.18,1

Columns may come in any order. ``t`` (s) is required, at least one of ``lat``, ``long``,
``vert`` (mm) too; ``valid`` (0 or 1) is optional. An axis without a column does not move.

Checks run in this order and the first failure is raised as a :class:`TrajectoryError`:
empty file; header (unknown, empty or duplicate column, missing ``t``, no axis column);
each data line's field count and numbers; finite values; ``valid`` flags; ``t`` strictly
increasing; no gap above 0.2 s (5 Hz); at least two samples spanning at least 1 s; at
least one valid sample.

Invalid samples (``valid`` = 0): their positions are never used. The output positions
across an invalid stretch are linearly interpolated between the valid samples around it
(held at the first or last valid sample at the ends), and those output samples are marked
invalid.
"""

from __future__ import annotations

import numpy as np

from control_core.profile import AXES
from control_core.signals.trajectory import Trajectory, Zone

MIN_RATE_HZ = 5.0
"""Lowest accepted sample rate (Hz): no gap between samples may exceed 1 / MIN_RATE_HZ."""
MIN_DURATION_S = 1.0
"""Shortest accepted file (s), from the first to the last sample."""

COLUMNS: tuple[str, ...] = ("t", *AXES, "valid")
_MAX_GAP_S = 1.0 / MIN_RATE_HZ
_GAP_TOLERANCE_S = 1e-6  # timestamps written at exactly 5 Hz must not fail on rounding
_WEIGHT_EPS = 1e-9  # an interpolation weight this small counts as zero


class TrajectoryError(ValueError):
    """Bad trajectory input.

    ``str(err)`` is ``"{source}:{line}: {field}: {message}"``, leaving out the parts that
    are None.

    Attributes
    ----------
    source : str
        Where the text came from (a path), as given by the caller.
    line : int or None
        1-based physical line of the problem; None when the whole file is at fault (empty,
        or every sample invalid).
    field : str or None
        Column concerned; None when the whole line is at fault (wrong field count, header
        without an axis column) or for the empty file.
    message : str
        What is wrong, without the location.
    """

    def __init__(
        self, message: str, source: str, line: int | None = None, field: str | None = None
    ) -> None:
        self.message = message
        self.source = source
        self.line = line
        self.field = field
        location = source if line is None else f"{source}:{line}"
        super().__init__(": ".join(p for p in (location, field, message) if p is not None))


def parse_trajectory_csv(text: str, source: str, ts_s: float) -> Trajectory:
    """Check a trajectory CSV text and resample it to the loop's sample time.

    Parameters
    ----------
    text : str
        The whole file content.
    source : str
        Where it came from (a path); used in error messages and as the trajectory name.
    ts_s : float > 0
        Output sample time (s).

    Returns
    -------
    Trajectory
        Starting at t = 0 (the file's first ``t`` is subtracted), sampled every ``ts_s``
        up to the last file sample; ``compensate`` all True; one zone ``normal``.

    Raises
    ------
    TrajectoryError
        For the first problem found, naming the source, line and column.
    ValueError
        If ``ts_s`` is not a finite positive number.
    """
    if not (np.isfinite(ts_s) and ts_s > 0):
        raise ValueError(f"ts_s must be a finite positive number of seconds, not {ts_s!r}")
    header_line, names, lines, values = _read_table(text, source)
    _check_finite(values, names, lines, source)
    t_s = values[:, names.index("t")]
    valid = _valid_flags(values, names, lines, source)
    _check_time(t_s, lines, header_line, source)
    if not valid.any():
        raise TrajectoryError("every sample is marked invalid (valid = 0)", source, field="valid")
    positions = {a: values[:, names.index(a)] for a in AXES if a in names}
    return _resample(t_s - t_s[0], positions, valid, source, float(ts_s))


def _read_table(text: str, source: str) -> tuple[int, list[str], np.ndarray, np.ndarray]:
    """Split the text into header and numbers, checking line by line.

    Returns
    -------
    header_line : int
        1-based line of the header.
    names : list of str
        Column names in file order.
    lines : ndarray of int, shape (m,)
        1-based line of each data row.
    values : ndarray, shape (m, len(names))
        The numbers, not yet checked for finiteness.
    """
    header_line = 0
    names: list[str] = []
    lines: list[int] = []
    rows: list[list[float]] = []
    for number, raw in enumerate(text.removeprefix("\ufeff").split("\n"), start=1):
        stripped = raw.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if not names:
            header_line, names = number, _parse_header(stripped, number, source)
            continue
        rows.append(_parse_row(stripped, names, number, source))
        lines.append(number)
    if not names:
        raise TrajectoryError("empty file: no header line such as 't,lat,long,vert,valid'", source)
    values = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return header_line, names, np.array(lines, dtype=int), values


def _parse_header(line: str, number: int, source: str) -> list[str]:
    """Column names of the header line, checked against the contract."""
    names = [name.strip() for name in line.split(",")]
    for position, name in enumerate(names, start=1):
        if not name:
            raise TrajectoryError(f"column {position} has no name", source, number)
        if name not in COLUMNS:
            raise TrajectoryError(
                f"unknown column '{name}' (known: {', '.join(COLUMNS)})", source, number, name
            )
        if names.index(name) != position - 1:
            raise TrajectoryError(f"duplicate column '{name}'", source, number, name)
    if "t" not in names:
        raise TrajectoryError("missing column 't' (time in seconds)", source, number, "t")
    if not any(axis in names for axis in AXES):
        raise TrajectoryError(
            f"no axis column: need at least one of {', '.join(AXES)}", source, number
        )
    return names


def _parse_row(line: str, names: list[str], number: int, source: str) -> list[float]:
    """The numbers of one data line, in column order."""
    fields = line.split(",")
    if len(fields) != len(names):
        raise TrajectoryError(
            f"{len(fields)} fields, expected {len(names)} ({','.join(names)})", source, number
        )
    numbers = []
    for name, field in zip(names, fields, strict=True):
        try:
            numbers.append(float(field))
        except ValueError:
            expected = "0 or 1" if name == "valid" else "a number"
            raise TrajectoryError(
                f"'{field.strip()}' is not {expected}", source, number, name
            ) from None
    return numbers


def _check_finite(values: np.ndarray, names: list[str], lines: np.ndarray, source: str) -> None:
    """Raise at the first NaN or infinite value."""
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        col = int(np.argmax(bad[row]))
        raise TrajectoryError(
            f"{values[row, col]} is not a finite number", source, int(lines[row]), names[col]
        )


def _valid_flags(
    values: np.ndarray, names: list[str], lines: np.ndarray, source: str
) -> np.ndarray:
    """The ``valid`` column as booleans (all True without the column)."""
    if "valid" not in names:
        return np.ones(len(values), dtype=bool)
    flags = values[:, names.index("valid")]
    bad = np.flatnonzero((flags != 0) & (flags != 1))
    if bad.size:
        row = int(bad[0])
        raise TrajectoryError(f"{flags[row]:g} is not 0 or 1", source, int(lines[row]), "valid")
    return flags == 1


def _check_time(t_s: np.ndarray, lines: np.ndarray, header_line: int, source: str) -> None:
    """Strictly increasing, at least MIN_RATE_HZ, at least two samples over MIN_DURATION_S."""
    dt = np.diff(t_s)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        j = int(back[0])
        raise TrajectoryError(
            f"t = {t_s[j + 1]:g} s does not increase (previous {t_s[j]:g} s)",
            source,
            int(lines[j + 1]),
            "t",
        )
    slow = np.flatnonzero(dt > _MAX_GAP_S + _GAP_TOLERANCE_S)
    if slow.size:
        j = int(slow[0])
        raise TrajectoryError(
            f"gap of {dt[j]:.6g} s after t = {t_s[j]:g} s is a rate of {1 / dt[j]:.3g} Hz "
            f"(the file's median rate is {1 / np.median(dt):.3g} Hz); the minimum is "
            f"{MIN_RATE_HZ:g} Hz, gaps of at most {_MAX_GAP_S:g} s",
            source,
            int(lines[j + 1]),
            "t",
        )
    span = float(t_s[-1] - t_s[0]) if t_s.size else 0.0
    if t_s.size < 2 or span < MIN_DURATION_S:
        last = int(lines[-1]) if lines.size else header_line
        raise TrajectoryError(
            f"too short: {t_s.size} sample(s) over {span:g} s; need at least 2 samples "
            f"spanning at least {MIN_DURATION_S:g} s",
            source,
            last,
            "t",
        )


def _resample(
    t_s: np.ndarray, positions: dict[str, np.ndarray], valid: np.ndarray, source: str, ts_s: float
) -> Trajectory:
    """Linear interpolation onto ``k * ts_s`` for k * ts_s <= t_s[-1].

    Parameters
    ----------
    t_s : ndarray, shape (m,)
        Sample times starting at 0 (s), strictly increasing, m >= 2.
    positions : dict of str to ndarray, shape (m,)
        Positions of the axes in the file (mm).
    valid : ndarray of bool, shape (m,)
        Marker visibility of the file samples; at least one True.
    source : str
        Trajectory name.
    ts_s : float > 0
        Output sample time (s).
    """
    n = int(np.floor(t_s[-1] / ts_s + _WEIGHT_EPS)) + 1
    t_out = np.arange(n) * ts_s
    left = np.clip(np.searchsorted(t_s, t_out, side="right") - 1, 0, len(t_s) - 2)
    weight = (t_out - t_s[left]) / (t_s[left + 1] - t_s[left])
    valid_out = (valid[left] | (weight >= 1 - _WEIGHT_EPS)) & (
        valid[left + 1] | (weight <= _WEIGHT_EPS)
    )
    target = np.zeros((n, len(AXES)))
    for col, axis in enumerate(AXES):
        if axis in positions:
            target[:, col] = np.interp(t_out, t_s[valid], positions[axis][valid])
    return Trajectory(
        name=source,
        ts_s=ts_s,
        t_s=t_out,
        target_mm=target,
        valid=valid_out,
        compensate=np.ones(n, dtype=bool),
        moving_axes=tuple(axis for axis in AXES if axis in positions),
        zones=(Zone("normal", 0.0, n * ts_s),),
    )
