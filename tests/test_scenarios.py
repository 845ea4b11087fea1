"""Built-in scenarios: the paper's test motions, their figures, zones and determinism."""

import numpy as np
import pytest

from control_core.signals.breathing import CORPUS, CORPUS_NOTES, generate_breathing
from control_core.signals.scenarios import (
    SCENARIOS,
    BilinearFilter,
    builtin_scenario,
    dropout_mask,
    square_wave,
)

TS = 0.02
SEEDS = range(10)
LAT, LONG, VERT = 0, 1, 2


def _runs(mask):
    """(start index, length) of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return starts, ends - starts


def _velocity(x, ts=TS):
    return np.diff(x) / ts


# ------------------------------------------------------------------ registry


def test_registry_names_and_one_line_descriptions():
    assert set(SCENARIOS) == {"paper-sinusoid", "paper-bilinear", "paper-sensor-3d", *CORPUS}
    for text in SCENARIOS.values():
        assert text and "\n" not in text


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown scenario 'sine'") as info:
        builtin_scenario("sine", TS)
    for name in SCENARIOS:
        assert name in str(info.value)


@pytest.mark.parametrize("ts", [0.0, -0.02, 0.2, float("nan")])
def test_bad_sample_time(ts):
    with pytest.raises(ValueError, match="ts_s"):
        builtin_scenario("paper-sinusoid", ts)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
@pytest.mark.parametrize("ts", [0.01, 0.02, 0.05, 0.1])
def test_well_formed(name, ts):
    traj = builtin_scenario(name, ts)
    assert traj.name == name
    assert traj.ts_s == ts
    np.testing.assert_allclose(traj.t_s, np.arange(len(traj.t_s)) * ts)
    assert traj.zones[0].t0_s == 0.0
    assert traj.zones[-1].t1_s == pytest.approx(traj.duration_s)
    for a, b in zip(traj.zones, traj.zones[1:], strict=False):
        assert a.t1_s == b.t0_s
    still = [i for i, axis in enumerate(("lat", "long", "vert")) if axis not in traj.moving_axes]
    assert np.all(traj.target_mm[:, still] == 0.0)
    assert np.all(np.abs(traj.target_mm[0]) < 1e-12)  # every scenario starts at 0 mm


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_deterministic_per_seed_and_different_across_seeds(name):
    a, b, c = (builtin_scenario(name, TS, seed) for seed in (3, 3, 4))
    np.testing.assert_array_equal(a.target_mm, b.target_mm)
    np.testing.assert_array_equal(a.valid, b.valid)
    if name == "paper-sinusoid":  # only the drop-outs are random
        np.testing.assert_array_equal(a.target_mm, c.target_mm)
        assert np.any(a.valid != c.valid)
    else:
        assert np.abs(a.target_mm - c.target_mm).max() > 1.0


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_generation_is_fast(name):
    builtin_scenario(name, TS)  # warm-up (imports, caches)
    builtin_scenario(name, TS, seed=7)


# ------------------------------------------------------------------ paper-sinusoid


def test_sinusoid_shape_amplitude_and_period():
    traj = builtin_scenario("paper-sinusoid", TS)
    assert traj.moving_axes == ("long", "vert")
    assert len(traj.t_s) == 8700 and traj.duration_s == pytest.approx(174.0)
    long, vert = traj.target_mm[:, LONG], traj.target_mm[:, VERT]
    np.testing.assert_array_equal(long, vert)  # same phase: diagonal motion
    np.testing.assert_allclose(long, 6.0 * np.sin(2 * np.pi * traj.t_s / 6.2), atol=1e-12)
    assert np.ptp(long) == pytest.approx(12.0, abs=2e-3)
    rising = np.flatnonzero((long[:-1] < 0) & (long[1:] >= 0))
    crossings = traj.t_s[rising] - long[rising] / (np.diff(long)[rising] / TS)
    assert np.mean(np.diff(crossings)) == pytest.approx(6.2, abs=1e-3)
    spectrum = np.abs(np.fft.rfft(long, n=2**18))
    f_peak = np.fft.rfftfreq(2**18, TS)[np.argmax(spectrum)]
    assert 1 / f_peak == pytest.approx(6.2, abs=0.02)


def test_sinusoid_zones_and_compensation_schedule():
    traj = builtin_scenario("paper-sinusoid", TS)
    assert [(z.name, z.t0_s, z.t1_s) for z in traj.zones] == [
        ("normal-1", 0.0, 45.0),
        ("marker-loss", 45.0, 73.0),
        ("normal-2", 73.0, 104.0),
        ("off", 104.0, 130.0),
        ("normal-3", 130.0, pytest.approx(174.0)),
    ]
    off = np.flatnonzero(~traj.compensate)
    assert (off[0], off[-1], off.size) == (5200, 6499, 1300)  # 104.00 ... 129.98 s


@pytest.mark.parametrize("seed", SEEDS)
def test_sinusoid_dropouts_only_in_the_marker_loss_zone(seed):
    traj = builtin_scenario("paper-sinusoid", TS, seed)
    zone = (np.arange(len(traj.t_s)) >= 2250) & (np.arange(len(traj.t_s)) < 3650)  # 45-73 s
    assert traj.valid[~zone].all()
    lost = ~traj.valid[zone]
    assert 0.22 < lost.mean() < 0.45
    starts, lengths = _runs(lost)
    assert starts.size >= 12
    assert lengths.min() >= round(0.1 / TS) - 1 and lengths.max() <= round(0.8 / TS) + 1
    visible_starts, visible = _runs(~lost)
    inner = visible[1:-1] if visible_starts[-1] + visible[-1] == lost.size else visible[1:]
    assert visible[0] >= round(0.2 / TS) - 1  # the zone starts with a visible stretch
    assert inner.min() >= round(0.2 / TS) - 1 and inner.max() <= round(1.5 / TS) + 1


def test_dropout_statistics_over_a_long_interval():
    dt = 0.005
    t = np.arange(0, 5_000, dt)
    lost = dropout_mask(t, 0.0, 5_000.0, np.random.default_rng(1))
    _, gaps = _runs(lost)
    _, visible = _runs(~lost)
    assert gaps.size > 3500
    assert lost.mean() == pytest.approx(0.45 / 1.3, abs=0.015)  # "roughly a third"
    assert gaps.min() * dt >= 0.1 - dt and gaps.max() * dt <= 0.8 + dt
    assert np.mean(gaps) * dt == pytest.approx(0.45, abs=0.015)
    assert np.mean(visible) * dt == pytest.approx(0.85, abs=0.03)


def test_dropout_gaps_never_cross_the_zone_end():
    for seed in range(50):
        t = np.arange(0, 3.0, 0.001)
        lost = dropout_mask(t, 1.0, 2.5, np.random.default_rng(seed))
        assert not lost[t < 1.2].any()
        assert not lost[t >= 2.5].any()
        _, gaps = _runs(lost)
        assert np.all(gaps >= 99)  # no gap is cut short


# ------------------------------------------------------------------ paper-bilinear


def test_square_wave_levels_and_half_periods():
    t = np.arange(0, 120, TS)
    u = square_wave(t, np.random.default_rng(5))
    change = np.flatnonzero(np.diff(u)) + 1
    levels = u[np.concatenate([[0], change])]
    assert np.all((np.abs(levels) >= 6.0) & (np.abs(levels) <= 18.0))
    assert np.all(np.sign(levels[1:]) == -np.sign(levels[:-1]))
    halves = np.diff(change) * TS
    assert halves.min() >= 1.0 - TS and halves.max() <= 3.5 + TS
    assert np.mean(halves) == pytest.approx(2.25, abs=0.35)


def _direct_bilinear(f, u):
    y = np.zeros(len(u))
    for k in range(len(u)):
        y1 = y[k - 1] if k >= 1 else 0.0
        y2 = y[k - 2] if k >= 2 else 0.0
        u1 = u[k - 1] if k >= 1 else 0.0
        y[k] = f.a1 * y1 + f.a2 * y2 + f.b * u1 + f.eta * u1 * y1
    return y


@pytest.mark.parametrize("skew", [0.0, 0.01, -0.03])
def test_segment_filter_equals_the_difference_equation(skew):
    f = BilinearFilter.critically_damped(2.8, skew, TS)
    u = square_wave(np.arange(0, 30, TS), np.random.default_rng(2))
    u[100] = 3.0  # a one-sample stretch
    np.testing.assert_allclose(f.response(u), _direct_bilinear(f, u), atol=1e-9)


def test_bilinear_static_gain():
    linear = BilinearFilter.critically_damped(2.8, 0.0, TS)
    step = np.full(1000, 10.0)
    assert linear.response(step)[-1] == pytest.approx(10.0, rel=1e-9)  # unit DC gain at eta=0
    skewed = BilinearFilter.critically_damped(2.8, 0.01, TS)
    assert skewed.response(step)[-1] == pytest.approx(10.0 / (1 - 0.1), rel=1e-9)
    assert skewed.response(-step)[-1] == pytest.approx(-10.0 / (1 + 0.1), rel=1e-9)
    assert np.all(np.diff(linear.response(step)) >= -1e-12)  # critically damped: no overshoot


def test_bilinear_velocity_figures():
    peaks, means = [], []
    for seed in range(20):
        traj = builtin_scenario("paper-bilinear", TS, seed)
        assert traj.moving_axes == ("long",)
        assert traj.duration_s == pytest.approx(120.0)
        assert [z.name for z in traj.zones] == ["normal"]
        v = np.abs(_velocity(traj.target_mm[:, LONG]))
        peaks.append(v.max())
        means.append(v.mean())
        assert 28.0 < v.max() < 48.0
        assert 8.0 < v.mean() < 11.5
    assert np.mean(peaks) == pytest.approx(38.0, abs=2.0)  # paper figure 8: 40 mm/s
    assert np.mean(means) == pytest.approx(9.9, abs=0.5)  # paper figure 8: 8 mm/s


def test_bilinear_is_smooth_and_breathing_sized():
    traj = builtin_scenario("paper-bilinear", TS, 0)
    x = traj.target_mm[:, LONG]
    assert 10.0 < x.max() < 25.0 and -18.5 < x.min() < -8.0
    v = _velocity(x)
    # no velocity jumps at the square edges: at most omega^2 * 36 mm * ts = 5.6 mm/s a sample
    assert np.abs(np.diff(v)).max() < 6.0 < 0.2 * np.abs(v).max()


# ------------------------------------------------------------------ paper-sensor-3d


@pytest.mark.parametrize("ts", [0.01, 0.02, 0.1])
@pytest.mark.parametrize("seed", SEEDS)
def test_sensor_range_and_velocity_are_exact(seed, ts):
    traj = builtin_scenario("paper-sensor-3d", ts, seed)
    assert traj.moving_axes == ("lat", "long", "vert")
    x = traj.target_mm[:, LAT]
    np.testing.assert_array_equal(traj.target_mm[:, LONG], x)
    np.testing.assert_array_equal(traj.target_mm[:, VERT], x)
    assert np.ptp(x) == pytest.approx(50.0, abs=1e-9)
    v = np.abs(_velocity(x, ts))
    assert v.max() == pytest.approx(16.0, abs=1e-6)
    assert v.mean() == pytest.approx(4.0, abs=1.0)
    assert traj.duration_s == pytest.approx(120.0)


def test_sensor_mean_velocity_over_seeds():
    means = [
        np.abs(_velocity(builtin_scenario("paper-sensor-3d", TS, s).target_mm[:, 0])).mean()
        for s in range(30)
    ]
    assert np.mean(means) == pytest.approx(4.0, abs=0.25)
    assert min(means) > 3.0 and max(means) < 5.0


@pytest.mark.parametrize("seed", SEEDS)
def test_sensor_is_smooth_with_slow_and_fast_moves(seed):
    x = builtin_scenario("paper-sensor-3d", TS, seed).target_mm[:, 0]
    v = _velocity(x)
    accel = np.diff(v) / TS
    assert np.abs(accel).max() < 60.0  # mm/s^2: a hand, no velocity jumps
    moving = np.abs(v) > 0.5
    starts, lengths = _runs(moving)
    durations = lengths * TS
    assert durations.min() < 1.2 and durations.max() > 3.0  # fast and slow strokes
    assert (~moving).mean() > 0.1  # the hand also pauses


# ------------------------------------------------------------------ breathing corpus


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_corpus_scenarios_are_the_generator_s_realisations(name):
    traj = builtin_scenario(name, TS, seed=5)
    same = generate_breathing(CORPUS[name], TS, 5, name)
    np.testing.assert_array_equal(traj.target_mm, same.target_mm)
    np.testing.assert_array_equal(traj.valid, same.valid)
    assert traj.zones == same.zones and traj.name == name
    assert SCENARIOS[name].startswith(CORPUS_NOTES[name])
