"""The trajectory CSV contract: parsing, every error case, resampling and marker loss."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.signals.csv_trajectory import TrajectoryError, parse_trajectory_csv

TS = 0.02
SRC = "runs/breath.csv"


def _csv(t, columns, header=None, preamble=("# recorded by a test",)):
    """A CSV text: ``columns`` maps name -> values; integers written for ``valid``."""
    names = ["t", *columns]
    lines = [*preamble, header or ",".join(names)]
    for i, ti in enumerate(t):
        row = [f"{ti:.6f}"]
        for name, values in columns.items():
            row.append(str(int(values[i])) if name == "valid" else f"{values[i]:.6f}")
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def _wave(t):
    return {"lat": 2.0 * np.sin(t), "long": -5.0 * np.cos(0.9 * t), "vert": 3.0 * np.sin(1.7 * t)}


def _raises(text, line, field, fragment):
    with pytest.raises(TrajectoryError) as info:
        parse_trajectory_csv(text, SRC, TS)
    err = info.value
    assert (err.source, err.line, err.field) == (SRC, line, field)
    assert fragment in err.message
    location = SRC if line is None else f"{SRC}:{line}"
    assert str(err) == ": ".join(p for p in (location, field, err.message) if p is not None)
    return err


# ------------------------------------------------------------------ valid files


def test_round_trip_at_the_loop_rate():
    t = np.arange(200) * TS
    valid = np.ones(200, dtype=bool)
    valid[50:60] = False
    columns = {**_wave(t), "valid": valid}
    traj = parse_trajectory_csv(_csv(t, columns), SRC, TS)
    assert traj.name == SRC
    assert traj.ts_s == TS
    assert len(traj.t_s) == 200
    np.testing.assert_allclose(traj.t_s, t, atol=1e-12)
    assert traj.moving_axes == ("lat", "long", "vert")
    for col, axis in enumerate(("lat", "long", "vert")):
        keep = valid
        np.testing.assert_allclose(traj.target_mm[keep, col], columns[axis][keep], atol=1e-6)
    np.testing.assert_array_equal(traj.valid, valid)
    assert traj.compensate.all()
    assert [(z.name, z.t0_s, z.t1_s) for z in traj.zones] == [("normal", 0.0, 200 * TS)]
    assert traj.duration_s == pytest.approx(4.0)


@pytest.mark.parametrize("rate_hz", [10.0, 100.0])
def test_resampling_matches_numpy_interp(rate_hz):
    t = np.arange(int(12 * rate_hz) + 1) / rate_hz
    columns = _wave(t)
    traj = parse_trajectory_csv(_csv(t, columns), SRC, TS)
    expected_t = np.arange(601) * TS  # 0 ... 12 s inclusive
    np.testing.assert_allclose(traj.t_s, expected_t, atol=1e-12)
    t_written = np.round(t, 6)
    for col, axis in enumerate(("lat", "long", "vert")):
        expected = np.interp(expected_t, t_written, np.round(columns[axis], 6))
        np.testing.assert_allclose(traj.target_mm[:, col], expected, atol=1e-9)
    assert traj.valid.all()


def test_time_offset_is_removed():
    t = np.arange(0, 3.0, 0.05)
    plain = parse_trajectory_csv(_csv(t, _wave(t)), SRC, TS)
    shifted = parse_trajectory_csv(_csv(t + 1234.5, _wave(t)), SRC, TS)
    assert shifted.t_s[0] == 0.0
    np.testing.assert_allclose(shifted.t_s, plain.t_s)
    np.testing.assert_allclose(shifted.target_mm, plain.target_mm, atol=1e-6)


def test_missing_axis_columns_do_not_move():
    t = np.arange(0, 2.0, 0.1)
    traj = parse_trajectory_csv(_csv(t, {"long": 4.0 + t}), SRC, TS)
    assert traj.moving_axes == ("long",)
    assert np.all(traj.target_mm[:, [0, 2]] == 0.0)
    np.testing.assert_allclose(traj.target_mm[:, 1], 4.0 + traj.t_s, atol=1e-9)
    assert traj.valid.all()


def test_columns_in_any_order_and_axes_in_axes_order():
    rows = [f"{k + 1},1,{0.2 * k:.1f},{-k - 1}" for k in range(6)]
    traj = parse_trajectory_csv("vert,valid,t,lat\n" + "\n".join(rows), SRC, 0.2)
    assert traj.moving_axes == ("lat", "vert")
    k = np.arange(6)
    np.testing.assert_allclose(traj.target_mm, np.column_stack([-k - 1, 0 * k, k + 1]))


def test_comments_blank_lines_whitespace_crlf_and_bom():
    text = (
        "\ufeff# header comment\r\n\r\n   # indented comment\r\n t , long \r\n"
        "0.0, 1.5\r\n\r\n# a comment between samples\r\n0.2 ,2.5\r\n0.4,3.5\r\n"
        "\t0.6,4.5\r\n0.8,5.5\r\n1.0,6.5\r\n\r\n"
    )
    traj = parse_trajectory_csv(text, SRC, 0.2)
    np.testing.assert_allclose(traj.target_mm[:, 1], [1.5, 2.5, 3.5, 4.5, 5.5, 6.5])
    assert traj.moving_axes == ("long",)


def test_five_hz_exactly_is_accepted():
    t = np.arange(11) * 0.2
    traj = parse_trajectory_csv(_csv(t, {"vert": t}), SRC, TS)
    assert len(traj.t_s) == 101


def test_invalid_positions_are_never_used():
    """Garbage at invalid samples does not leak: positions come from valid samples only."""
    t = np.arange(0, 4.0, 0.1)
    long = np.sin(t)
    valid = np.ones(t.size, dtype=bool)
    valid[[10, 11, 12, 25]] = False
    poisoned = np.where(valid, long, 1e6)
    traj = parse_trajectory_csv(_csv(t, {"long": poisoned, "valid": valid}), SRC, TS)
    t_src = np.round(t, 6)
    expected = np.interp(traj.t_s, t_src[valid], np.round(long, 6)[valid])
    np.testing.assert_allclose(traj.target_mm[:, 1], expected, atol=1e-9)
    assert np.abs(traj.target_mm[:, 1]).max() <= 1.0


def test_resampled_valid_needs_both_bracketing_samples():
    t = np.arange(0, 2.0, 0.1)  # 10 Hz -> 50 Hz: 5 output samples per source interval
    valid = np.ones(t.size, dtype=bool)
    valid[5] = False  # t = 0.5 s
    traj = parse_trajectory_csv(_csv(t, {"lat": t, "valid": valid}), SRC, TS)
    lost = np.flatnonzero(~traj.valid)
    # outputs in (0.4, 0.6) touch sample 5; 0.4 and 0.6 coincide with valid samples
    np.testing.assert_array_equal(lost, np.arange(21, 30))
    assert traj.valid.sum() == len(traj.t_s) - 9


def test_invalid_stretch_at_the_start_holds_the_first_valid_position():
    t = np.arange(0, 2.0, 0.1)
    valid = t >= 0.45
    traj = parse_trajectory_csv(_csv(t, {"vert": 10 + t, "valid": valid}), SRC, TS)
    head = traj.t_s < 0.5
    np.testing.assert_allclose(traj.target_mm[head, 2], 10.5)
    assert not traj.valid[head].any()
    assert traj.valid[traj.t_s > 0.5 + 1e-9].all()


def test_ten_minutes_at_100_hz_parses_fast():
    t = np.arange(60_000) * 0.01
    text = _csv(t, {**_wave(t), "valid": np.ones(t.size)})
    traj = parse_trajectory_csv(text, SRC, TS)
    assert len(traj.t_s) == 30_000


@pytest.mark.parametrize("ts", [0.0, -0.02, float("nan"), float("inf")])
def test_bad_sample_time_is_a_caller_error(ts):
    with pytest.raises(ValueError, match="ts_s"):
        parse_trajectory_csv("t,lat\n0,0\n1,1\n", SRC, ts)


@settings(max_examples=40, deadline=None)
@given(
    gaps=st.lists(st.floats(0.005, 0.2), min_size=10, max_size=60),
    start=st.floats(-1e3, 1e3),
    seed=st.integers(0, 2**16),
)
def test_any_valid_file_resamples_like_numpy_interp(gaps, start, seed):
    t = start + np.concatenate([[0.0], np.cumsum(gaps)])
    t = np.round(t, 6)
    if np.any(np.diff(t) <= 0) or np.any(np.diff(t) > 0.2) or t[-1] - t[0] < 1.0:
        return
    x = np.random.default_rng(seed).normal(0, 5, t.size)
    traj = parse_trajectory_csv(_csv(t, {"long": x}), SRC, TS)
    t0 = t - t[0]
    assert traj.t_s[-1] <= t0[-1] + 1e-6  # the grid ends at the last sample or before it,
    assert t0[-1] < traj.t_s[-1] + TS  # less than one grid step before it
    np.testing.assert_allclose(
        traj.target_mm[:, 1], np.interp(traj.t_s, t0, np.round(x, 6)), atol=1e-6
    )


# ------------------------------------------------------------------ errors

GOOD = "t,lat,long,vert,valid\n0.0,0,0,0,1\n0.5,0,0,0,1\n1.0,0,0,0,1\n"


def test_error_is_a_value_error_with_attributes():
    err = _raises("# c\nt,lat,bogus\n", 2, "bogus", "unknown column 'bogus'")
    assert isinstance(err, ValueError)
    assert str(err).startswith("runs/breath.csv:2: bogus: unknown column 'bogus'")
    assert "t, lat, long, vert, valid" in err.message


@pytest.mark.parametrize(
    ("text", "line", "field", "fragment"),
    [
        ("t,lat,lat\n0,1,1\n", 1, "lat", "duplicate column 'lat'"),
        ("# x\n\nlat,long\n1,2\n", 3, "t", "missing column 't'"),
        ("t,valid\n0,1\n1,1\n", 1, None, "no axis column"),
        ("t,,lat\n0,0,0\n", 1, None, "column 2 has no name"),
        ("t,LAT\n0,0\n", 1, "LAT", "unknown column 'LAT'"),
    ],
)
def test_header_errors(text, line, field, fragment):
    _raises(text, line, field, fragment)


def test_wrong_number_of_fields_names_the_line():
    text = GOOD.replace("0.5,0,0,0,1", "0.5,0,0,0")
    _raises(text, 3, None, "4 fields, expected 5")
    _raises(GOOD + "1.5,0,0,0,1,7\n", 5, None, "6 fields, expected 5")


@pytest.mark.parametrize(
    ("replacement", "field", "fragment"),
    [
        ("0.5,0,abc,0,1", "long", "'abc' is not a number"),
        ("0.5,0,,0,1", "long", "'' is not a number"),
        ("x,0,0,0,1", "t", "'x' is not a number"),
        ("0.5,0,0,nan,1", "vert", "nan is not a finite number"),
        ("0.5,inf,0,0,1", "lat", "inf is not a finite number"),
        ("0.5,0,0,-Infinity,1", "vert", "-inf is not a finite number"),
        ("0.5,0,0,0,2", "valid", "2 is not 0 or 1"),
        ("0.5,0,0,0,0.5", "valid", "0.5 is not 0 or 1"),
        ("0.5,0,0,0,yes", "valid", "'yes' is not 0 or 1"),
        ("0.5,0,0,0,nan", "valid", "nan is not a finite number"),
    ],
)
def test_value_errors_name_line_and_field(replacement, field, fragment):
    _raises("# comment\n" + GOOD.replace("0.5,0,0,0,1", replacement), 4, field, fragment)


def test_first_bad_value_in_file_order_within_a_check():
    text = "t,lat\n0,0\n0.1,nan\n0.2,0\n0.3,inf\n"
    _raises(text, 3, "lat", "nan")


@pytest.mark.parametrize("t_bad", ["0.5", "0.4"])
def test_time_must_increase_strictly(t_bad):
    text = "t,long\n0.0,0\n0.1,0\n0.2,0\n0.3,0\n0.4,0\n0.5,0\n" + f"{t_bad},0\n" + "0.6,0\n"
    _raises(text, 8, "t", "does not increase")


def test_sample_rate_below_5_hz_names_the_line_and_the_rate():
    rows = [f"{0.1 * k:.1f},0" for k in range(11)] + ["1.5,0", "1.6,0"]  # 0.5 s gap
    err = _raises("t,vert\n" + "\n".join(rows) + "\n", 13, "t", "gap of 0.5 s")
    assert "2 Hz" in err.message
    assert "5 Hz" in err.message
    assert "median rate is 10 Hz" in err.message


def test_uniform_4_hz_file_is_rejected_at_its_first_gap():
    rows = [f"{0.25 * k},0" for k in range(9)]
    err = _raises("t,lat\n" + "\n".join(rows) + "\n", 3, "t", "4 Hz")
    assert "0.25 s" in err.message


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("t,lat\n", 1, "0 sample(s)"),
        ("t,lat\n# no data\n\n", 1, "0 sample(s)"),
        ("t,lat\n0,1\n", 2, "1 sample(s)"),
        ("t,lat,valid\n", 1, "0 sample(s)"),
        ("t,lat,valid\n0,1,0\n", 2, "1 sample(s)"),
        ("t,lat\n" + "\n".join(f"{0.1 * k:.1f},0" for k in range(10)) + "\n", 11, "over 0.9 s"),
    ],
)
def test_too_short(text, line, fragment):
    err = _raises(text, line, "t", fragment)
    assert "at least 2 samples spanning at least 1 s" in err.message


@pytest.mark.parametrize("text", ["", "\n\n", "# only\n# comments\n", "\ufeff  \n"])
def test_empty_file(text):
    err = _raises(text, None, None, "empty file")
    assert str(err) == f"{SRC}: {err.message}"


def test_every_sample_invalid():
    text = "t,lat,valid\n" + "\n".join(f"{0.1 * k:.1f},0,0" for k in range(11))
    err = _raises(text, None, "valid", "every sample is marked invalid")
    assert str(err) == f"{SRC}: valid: {err.message}"


def test_errors_count_physical_lines_with_crlf():
    text = "# a\r\n\r\nt,lat\r\n0,0\r\n0.1,zz\r\n"
    _raises(text, 5, "lat", "'zz'")
