"""The couch drive's Modbus registers (DESIGN.md, "Couch drive over Modbus TCP"): where each
value sits and how it is encoded, shared by the client (``server.hardware.modbus_drive``) and
the emulator (``server.drive_emulator``). Pure: no I/O.

Encodings: a velocity request is an int16 count of ``velocity_counts_per_v`` (mV by default) in
one register; a potentiometer voltage an int32 count of ``position_counts_per_v`` (µV) in two
registers, high word first; both two's complement, rounded to the nearest count and clipped to
the integer range. Registers travel as uint16 words (0 … 65535).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from control_core.profile import DriveMap

STATUS_BITS: dict[str, int] = {"enabled": 1, "watchdog": 2, "range_limit": 4, "estop": 8}
"""Status register bits: drive enabled, watchdog tripped, range limit, e-stop pressed."""

_INT16 = (-(2**15), 2**15 - 1)
_INT32 = (-(2**31), 2**31 - 1)


def _counts(volts: float, counts_per_v: float, limits: tuple[int, int]) -> int:
    """Volts as the nearest integer count, clipped to ``limits``."""
    scaled = float(volts) * counts_per_v
    if math.isnan(scaled):
        raise ValueError("cannot encode NaN volts")
    return round(min(max(scaled, limits[0]), limits[1]))


def volts_to_word(volts: float, counts_per_v: float) -> int:
    """A velocity request (V) as one register: int16 counts, as a uint16 word.

    Raises
    ------
    ValueError
        ``volts`` is NaN.
    """
    return _counts(volts, counts_per_v, _INT16) & 0xFFFF


def word_to_volts(word: int, counts_per_v: float) -> float:
    """One register (uint16 word of an int16 count) as volts."""
    return (word - 0x10000 if word & 0x8000 else word) / counts_per_v


def volts_to_words(volts: float, counts_per_v: float) -> tuple[int, int]:
    """A potentiometer voltage (V) as two registers (high word, low word) of an int32 count.

    Raises
    ------
    ValueError
        ``volts`` is NaN.
    """
    counts = _counts(volts, counts_per_v, _INT32) & 0xFFFFFFFF
    return counts >> 16, counts & 0xFFFF


def words_to_volts(high: int, low: int, counts_per_v: float) -> float:
    """Two registers (high word first) of an int32 count as volts."""
    counts = (high << 16) | low
    return (counts - 0x100000000 if counts & 0x80000000 else counts) / counts_per_v


def status_word(flags: Iterable[str]) -> int:
    """The status register with the named bits set (names of ``STATUS_BITS``)."""
    return sum({STATUS_BITS[name] for name in flags})


def status_flags(word: int) -> tuple[str, ...]:
    """Names of the bits set in a status register, in bit order."""
    return tuple(name for name, bit in STATUS_BITS.items() if word & bit)


@dataclass(frozen=True, slots=True)
class InputImage:
    """The decoded input registers.

    Attributes
    ----------
    fine_v, coarse_v : ndarray, shape (3,)
        Absolute potentiometer voltages lat, long, vert (V).
    status : int
        Status register (bits of ``STATUS_BITS``).
    counter : int
        Drive sample counter (uint16, wraps).
    """

    fine_v: np.ndarray
    coarse_v: np.ndarray
    status: int
    counter: int


class RegisterMap:
    """Addresses and encodings of one drive map, checked once.

    The input registers are read as one block spanning the lowest to the highest input address;
    the three velocity requests and the heartbeat are written as one block, so they must be four
    consecutive holding registers (any order); the enable and beam-permit coils are written
    together, so they must be adjacent.

    Parameters
    ----------
    drive : DriveMap
        The profile's ``drive`` section.

    Raises
    ------
    ValueError
        Overlapping input registers, or holding registers or coils that are not consecutive.
    """

    def __init__(self, drive: DriveMap) -> None:
        self.drive = drive
        inputs = [a + i for a in (*drive.input_fine, *drive.input_coarse) for i in (0, 1)]
        inputs += [drive.input_status, drive.input_counter]
        if len(set(inputs)) != len(inputs):
            raise ValueError(f"drive map: input registers overlap ({sorted(inputs)})")
        holding = [*drive.holding_velocity, drive.holding_heartbeat]
        if len(set(holding)) != 4 or max(holding) - min(holding) != 3:
            raise ValueError(
                f"drive map: velocity and heartbeat registers {holding} must be 4 consecutive "
                "addresses (written in one request)"
            )
        coils = [drive.coil_enable, drive.coil_beam_permit]
        if abs(coils[0] - coils[1]) != 1:
            raise ValueError(f"drive map: coils {coils} must be adjacent (written in one request)")
        self.input_start = min(inputs)
        self.input_count = max(inputs) - self.input_start + 1
        self.holding_start = min(holding)
        self.holding_count = 4
        self.coil_start = min(coils)

    def decode_inputs(self, words: Sequence[int]) -> InputImage:
        """The input block (``input_count`` words from ``input_start``) decoded."""
        d, at = self.drive, self._input_offset

        def pots(addresses: tuple[int, int, int]) -> np.ndarray:
            return np.array(
                [
                    words_to_volts(words[at(a)], words[at(a) + 1], d.position_counts_per_v)
                    for a in addresses
                ]
            )

        return InputImage(
            pots(d.input_fine),
            pots(d.input_coarse),
            words[at(d.input_status)],
            words[at(d.input_counter)],
        )

    def encode_inputs(self, image: InputImage) -> list[int]:
        """The input block for an image (unmapped addresses in the span are 0)."""
        d, at = self.drive, self._input_offset
        words = [0] * self.input_count
        for addresses, volts in ((d.input_fine, image.fine_v), (d.input_coarse, image.coarse_v)):
            for a, v in zip(addresses, volts, strict=True):
                words[at(a)], words[at(a) + 1] = volts_to_words(v, d.position_counts_per_v)
        words[at(d.input_status)] = image.status & 0xFFFF
        words[at(d.input_counter)] = image.counter & 0xFFFF
        return words

    def encode_holding(self, velocity_v: Sequence[float], heartbeat: int) -> list[int]:
        """The holding block: velocity requests (V) and heartbeat, from ``holding_start``."""
        d = self.drive
        words = [0] * self.holding_count
        for a, v in zip(d.holding_velocity, velocity_v, strict=True):
            words[a - self.holding_start] = volts_to_word(v, d.velocity_counts_per_v)
        words[d.holding_heartbeat - self.holding_start] = heartbeat & 0xFFFF
        return words

    def decode_holding(self, words: Sequence[int]) -> tuple[np.ndarray, int]:
        """Velocity requests (V, shape (3,)) and heartbeat from the holding block."""
        d = self.drive
        velocity = [
            word_to_volts(words[a - self.holding_start], d.velocity_counts_per_v)
            for a in d.holding_velocity
        ]
        return np.array(velocity), words[d.holding_heartbeat - self.holding_start]

    def encode_coils(self, enable: bool, beam_permit: bool) -> list[bool]:
        """The two coils from ``coil_start``."""
        values = [False, False]
        values[self.drive.coil_enable - self.coil_start] = bool(enable)
        values[self.drive.coil_beam_permit - self.coil_start] = bool(beam_permit)
        return values

    def _input_offset(self, address: int) -> int:
        return address - self.input_start
