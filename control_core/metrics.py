"""Per-axis performance figures of a run (paper 2.10, Table 1): the ``simulate --json`` keys.

All inputs are one axis, one entry per tick, over the same ticks. The error is the residual
target motion in the room, ``error = target + couch`` (mm); the target is what the motion
would be if the couch stood still. Returned values are plain Python ``float``/``int``
(JSON-serialisable, unrounded: formatting is the caller's job).
"""

from __future__ import annotations

import numpy as np

METRIC_KEYS: tuple[str, ...] = (
    "rmse_mm",
    "mean_mm",
    "std_mm",
    "p95_mm",
    "max_mm",
    "c_ctrl",
    "uncompensated_rmse_mm",
    "max_velocity_mm_s",
    "constraint_violations",
)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _check_mask(mask: np.ndarray, n_ticks: int) -> np.ndarray:
    m = np.asarray(mask)
    if m.dtype != bool or m.shape != (n_ticks,):
        raise ValueError(f"mask must be a bool array of shape ({n_ticks},)")
    if not m.any():
        raise ValueError("mask selects no ticks")
    return m


def control_effort(u_v: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Paper's C_ctrl = sum |u(k) - u(k-1)| / n over the selected ticks (V per tick).

    Differences are taken on the whole series with u(-1) = 0, then restricted to the mask,
    so a zone's first tick is differenced against the tick before the zone.

    Parameters
    ----------
    u_v : array_like, shape (n_ticks,)
        Controller output (V, before the dead-zone inverse).
    mask : array_like of bool, shape (n_ticks,), optional
        Ticks to include; all if None. Must select at least one tick.

    Returns
    -------
    float >= 0
    """
    u = np.asarray(u_v, dtype=float)
    steps = np.abs(np.diff(u, prepend=0.0))
    if mask is not None:
        steps = steps[_check_mask(mask, u.shape[0])]
    if steps.size == 0:
        raise ValueError("no ticks selected")
    return float(np.mean(steps))


def axis_metrics(
    error_mm: np.ndarray,
    target_mm: np.ndarray,
    u_v: np.ndarray,
    couch_velocity_mm_s: np.ndarray,
    violations: np.ndarray,
    mask: np.ndarray | None = None,
) -> dict[str, float | int]:
    """The contract figures of one axis over a run or a zone.

    Parameters
    ----------
    error_mm : array_like, shape (n_ticks,)
        Residual target motion, target + couch (mm).
    target_mm : array_like, shape (n_ticks,)
        Target position relative to the couch top (mm): the motion left uncompensated.
    u_v : array_like, shape (n_ticks,)
        Controller output (V, before the dead-zone inverse).
    couch_velocity_mm_s : array_like, shape (n_ticks,)
        Couch velocity (mm/s).
    violations : array_like of bool, shape (n_ticks,)
        True where a constraint was violated at that tick.
    mask : array_like of bool, shape (n_ticks,), optional
        Ticks of a zone; all ticks if None. An empty selection raises ValueError.

    Returns
    -------
    dict
        Keys :data:`METRIC_KEYS`, in that order:

        - ``rmse_mm`` (>= 0): sqrt(mean(error^2)).
        - ``mean_mm``: mean(error), signed.
        - ``std_mm`` (>= 0): standard deviation of the error, the residual motion about its
          mean (an extension of the contract: in an ``off`` zone it equals the target's
          motion while the couch rests wherever it stopped, which ``rmse_mm`` includes).
        - ``p95_mm`` (>= 0): 95th percentile of |error| (linear interpolation between
          order statistics, numpy's default).
        - ``max_mm`` (>= 0): max |error|.
        - ``c_ctrl`` (>= 0, V): see :func:`control_effort`.
        - ``uncompensated_rmse_mm`` (>= 0): sqrt(mean(target^2)).
        - ``max_velocity_mm_s`` (>= 0): max |couch velocity|.
        - ``constraint_violations`` (int >= 0): ticks with a violation.

    Raises
    ------
    ValueError
        If the arrays are not 1-D of one length, or no tick is selected.
    """
    error, target, velocity = (
        np.asarray(a, dtype=float) for a in (error_mm, target_mm, couch_velocity_mm_s)
    )
    violated = np.asarray(violations, dtype=bool)
    n_ticks = error.shape[0] if error.ndim == 1 else -1
    shapes = {a.shape for a in (error, target, velocity, violated, np.asarray(u_v))}
    if n_ticks < 1 or shapes != {(n_ticks,)}:
        raise ValueError("error, target, u, velocity and violations must be 1-D, same length >= 1")
    c_ctrl = control_effort(u_v, mask)
    if mask is not None:
        m = _check_mask(mask, n_ticks)
        error, target, velocity, violated = error[m], target[m], velocity[m], violated[m]
    abs_error = np.abs(error)
    return {
        "rmse_mm": _rms(error),
        "mean_mm": float(np.mean(error)),
        "std_mm": float(np.std(error)),
        "p95_mm": float(np.percentile(abs_error, 95.0)),
        "max_mm": float(np.max(abs_error)),
        "c_ctrl": c_ctrl,
        "uncompensated_rmse_mm": _rms(target),
        "max_velocity_mm_s": float(np.max(np.abs(velocity))),
        "constraint_violations": int(np.count_nonzero(violated)),
    }
