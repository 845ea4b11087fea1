"""The drive's register encodings and layout (server.hardware.register_map)."""

import numpy as np
import pytest

from control_core.profile import DriveMap
from server.hardware.register_map import (
    STATUS_BITS,
    InputImage,
    RegisterMap,
    status_flags,
    status_word,
    volts_to_word,
    volts_to_words,
    word_to_volts,
    words_to_volts,
)

MV, UV = 1000.0, 1e6


@pytest.mark.parametrize("volts", [0.0, 1.234, -1.234, 2.0, -2.0, 7.0, 32.767, -32.768])
def test_velocity_round_trips_to_the_millivolt(volts):
    word = volts_to_word(volts, MV)
    assert 0 <= word <= 0xFFFF
    assert word_to_volts(word, MV) == pytest.approx(volts, abs=0.5e-3)


def test_velocity_is_twos_complement_rounded_and_clipped():
    assert volts_to_word(-1.2346, MV) == 0x10000 - 1235  # 0xFB2D
    assert volts_to_word(0.0004, MV) == 0
    assert volts_to_word(40.0, MV) == 0x7FFF
    assert volts_to_word(-40.0, MV) == 0x8000
    assert volts_to_word(float("inf"), MV) == 0x7FFF
    assert word_to_volts(0x8000, MV) == -32.768
    with pytest.raises(ValueError, match="NaN"):
        volts_to_word(float("nan"), MV)


@pytest.mark.parametrize("volts", [0.0, 1e-6, -1e-6, 9.999999, -10.0, 1.25, -0.8])
def test_potentiometer_round_trips_to_the_microvolt(volts):
    high, low = volts_to_words(volts, UV)
    assert 0 <= high <= 0xFFFF and 0 <= low <= 0xFFFF
    assert words_to_volts(high, low, UV) == pytest.approx(volts, abs=0.5e-6)


def test_potentiometer_is_high_word_first_twos_complement():
    # -1.5 V = -1 500 000 µV = 0xFFE91CA0; 2.5 V = 2 500 000 µV = 0x002625A0
    assert volts_to_words(-1.5, UV) == (0xFFE9, 0x1CA0)
    assert volts_to_words(2.5, UV) == (0x0026, 0x25A0)
    assert words_to_volts(0xFFE9, 0x1CA0, UV) == -1.5
    assert volts_to_words(1e4, UV) == (0x7FFF, 0xFFFF)  # clipped to int32
    assert volts_to_words(-1e4, UV) == (0x8000, 0x0000)


def test_status_bits_round_trip():
    assert status_word(()) == 0
    assert status_word(("watchdog", "estop")) == 10
    assert status_flags(10) == ("watchdog", "estop")
    assert status_flags(15) == tuple(STATUS_BITS)
    assert status_word(status_flags(0b0101)) == 0b0101


def test_default_map_is_the_design_layout():
    m = RegisterMap(DriveMap())
    assert (m.input_start, m.input_count) == (0, 14)
    assert (m.holding_start, m.holding_count, m.coil_start) == (0, 4, 0)
    image = InputImage(np.array([1.5, -2.5, 0.25]), np.array([0.1, -0.2, 0.3]), 0b1001, 65535)
    words = m.encode_inputs(image)
    assert words[0:2] == list(volts_to_words(1.5, UV))
    assert words[2:4] == list(volts_to_words(-2.5, UV))
    assert words[6:8] == list(volts_to_words(0.1, UV))
    assert words[12:14] == [0b1001, 65535]
    decoded = m.decode_inputs(words)
    np.testing.assert_allclose(decoded.fine_v, image.fine_v)
    np.testing.assert_allclose(decoded.coarse_v, image.coarse_v)
    assert (decoded.status, decoded.counter) == (0b1001, 65535)
    assert m.encode_holding([2.0, -0.5, 0.0], 70000) == [2000, 0x10000 - 500, 0, 70000 & 0xFFFF]
    assert m.encode_coils(enable=True, beam_permit=False) == [True, False]


def test_a_profile_map_sets_addresses_with_gaps_and_any_order():
    drive = DriveMap(
        input_fine=(100, 104, 108),
        input_coarse=(102, 106, 110),
        input_status=120,
        input_counter=113,
        holding_velocity=(11, 12, 13),
        holding_heartbeat=10,
        coil_enable=6,
        coil_beam_permit=5,
    )
    m = RegisterMap(drive)
    assert (m.input_start, m.input_count, m.holding_start, m.coil_start) == (100, 21, 10, 5)
    image = InputImage(np.array([1.0, 2.0, 3.0]), np.array([-1.0, -2.0, -3.0]), 4, 7)
    words = m.encode_inputs(image)
    assert words[4:6] == list(volts_to_words(2.0, UV))  # fine long at 104
    assert words[2:4] == list(volts_to_words(-1.0, UV))  # coarse lat at 102
    assert (words[20], words[13], words[12]) == (4, 7, 0)  # status, counter, a gap
    decoded = m.decode_inputs(words)
    np.testing.assert_allclose(decoded.coarse_v, image.coarse_v)
    assert m.encode_holding([0.1, 0.2, 0.3], 9) == [9, 100, 200, 300]
    velocity, heartbeat = m.decode_holding([9, 100, 200, 300])
    np.testing.assert_allclose(velocity, [0.1, 0.2, 0.3])
    assert heartbeat == 9
    assert m.encode_coils(enable=True, beam_permit=False) == [False, True]


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"input_coarse": (5, 8, 10)}, "input registers overlap"),
        ({"input_counter": 12}, "input registers overlap"),
        ({"holding_heartbeat": 4}, "4 consecutive"),
        ({"holding_velocity": (0, 0, 2)}, "4 consecutive"),
        ({"coil_beam_permit": 2}, "adjacent"),
    ],
)
def test_maps_that_cannot_be_read_or_written_in_one_request_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        RegisterMap(DriveMap(**changes))
