"""What every per-axis controller (MPC or baseline) takes and returns each tick.

Timing convention (samples of Ts): at tick k the couch position y(k) is measured and the
command u(k) is computed. A command acts on the couch ``d`` ticks later (the modelled drive
delay): the couch moves during [k+d, k+d+1) under u(k). The commands u(k-d) ... u(k-1) have
been sent but have not all acted yet; they are ``pending_v``.

Voltages are in the controller's linear domain (before the dead-zone inverse), relative to
the interface's zero-motion voltage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True, slots=True)
class ControlInput:
    """One axis, one tick.

    Attributes
    ----------
    position_mm : float
        Observer estimate of the couch position y(k).
    velocity_mm_s : float
        Observer estimate of the couch velocity at k.
    measured_mm : float
        The raw potentiometer reading y(k).
    pending_v : ndarray, shape (d,)
        Commands sent but not yet acting, oldest first: u(k-d) ... u(k-1). Empty if d = 0.
    u_prev_v : float
        u(k-1), the last command sent.
    reference_mm : ndarray, shape (N,)
        Couch reference for y(k+d+1) ... y(k+d+N): the negated predicted target.
    reference_measured_mm : float
        Negated latest valid tracker sample, without prediction (what a plain feedback
        controller sees).
    """

    position_mm: float
    velocity_mm_s: float
    measured_mm: float
    pending_v: np.ndarray
    u_prev_v: float
    reference_mm: np.ndarray
    reference_measured_mm: float


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Result of one controller step.

    Attributes
    ----------
    u_v : float
        Command u(k) in the controller's linear domain (V), within the controller's bounds.
    solver_ok : bool
        False when this tick's optimisation failed (MPC only).
    fallback : bool
        True when u_v comes from the shifted previous plan instead of this tick's solution.
    exhausted : bool
        True when the solver has failed for more ticks than the fallback may cover; u_v is
        then 0 and the chain must stop compensating.
    """

    u_v: float
    solver_ok: bool = True
    fallback: bool = False
    exhausted: bool = False


class Controller(Protocol):
    """A per-axis controller. Parameters are fixed at construction (frozen)."""

    def step(self, inp: ControlInput) -> ControlOutput:
        """Compute u(k)."""
        ...

    def reset(self) -> None:
        """Forget internal state (integrators, plans), e.g. when compensation restarts."""
        ...
