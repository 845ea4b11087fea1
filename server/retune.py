"""Tuning changes without a cold start: a new chain is built off the loop thread and warmed
up on the inputs the running chain has seen, then swapped in at a tick boundary.

A fresh chain would have to learn the breathing again (``control_core.reliability``: about
1.5 s without compensation) after every Q/R change; replaying the last ``HISTORY_S`` seconds
of couch readings and tracker samples gives the new chain the predictor history, the
reliability scores and the gating state the old one had.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from control_core.chain import CouchChain
from control_core.profile import Profile, Tuning

HISTORY_S = 10.0
"""Seconds of loop inputs kept for warming up a new chain."""

CATCH_UP_ROUNDS = 4
"""Replay rounds off the loop thread; the loop replays whatever arrived after the last."""


@dataclass(frozen=True, slots=True)
class ChainInput:
    """What the chain was given in one tick."""

    seq: int
    couch_mm: np.ndarray
    target_mm: np.ndarray | None
    enabled: bool


class InputHistory:
    """The last ``HISTORY_S`` seconds of chain inputs; appended by the loop thread."""

    def __init__(self, ts_s: float) -> None:
        self._items: deque[ChainInput] = deque(maxlen=max(1, round(HISTORY_S / ts_s)))
        self._lock = threading.Lock()

    def append(self, item: ChainInput) -> None:
        with self._lock:
            self._items.append(item)

    def since(self, seq: int) -> list[ChainInput]:
        """Inputs with a sequence number above ``seq``, oldest first."""
        with self._lock:
            return [item for item in self._items if item.seq > seq]


def replay(chain: CouchChain, inputs: list[ChainInput]) -> int:
    """Step ``chain`` through ``inputs``; returns the last sequence number replayed (-1 if
    none). Yields the interpreter every few steps so the loop thread is not held up."""
    last = -1
    for i, item in enumerate(inputs):
        chain.step(item.couch_mm, item.target_mm, item.enabled)
        last = item.seq
        if i % 16 == 15:
            time.sleep(0)
    return last


def warm_chain(profile: Profile, tuning: Tuning, history: InputHistory) -> tuple[CouchChain, int]:
    """A new chain for ``tuning``, replayed on the recorded inputs.

    Returns
    -------
    chain : CouchChain
    last_seq : int
        The last input replayed; the loop replays later ones before it swaps.
    """
    chain = CouchChain(profile, tuning)
    last = -1
    for _ in range(CATCH_UP_ROUNDS):
        pending = history.since(last)
        if not pending:
            break
        last = replay(chain, pending)
    return chain, last
