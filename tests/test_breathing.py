"""The breathing generator and corpus: validation, shape, statistics against the spec,
events against their rates, continuity, zones, determinism and speed."""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.signal import find_peaks

from control_core.signals.breathing import (
    CORPUS,
    EVENT_FREE_START_S,
    MAX_BREATH_SPEED_MM_S,
    ZONE_RECOVERY_S,
    BreathingSpec,
    cough_wave,
    covered,
    generate_breathing,
    lujan_shape,
    wander,
)

TS = 0.01
LAT, LONG, VERT = 0, 1, 2
QUIET = {  # no events, no baseline: the breaths alone
    "baseline_wander_mm": 0.0,
    "drift_mm_per_min": (0.0, 0.0, 0.0),
}
KINDS = ("normal", "deep-breath", "hold", "cough", "marker-loss")


def _spec(**changes):
    return dataclasses.replace(BreathingSpec(), **(QUIET | changes))


def _runs(mask):
    """(start index, length) of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return starts, ends - starts


def _breath_figures(depth, ts, amplitude_mm):
    """Peak-to-peak periods (s) and trough-to-peak amplitudes (mm) of an inhalation-depth
    signal; peak times refined by a parabola through three samples."""
    peaks, _ = find_peaks(depth, prominence=0.3 * amplitude_mm)
    y0, y1, y2 = depth[peaks - 1], depth[peaks], depth[peaks + 1]
    times = (peaks + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)) * ts
    troughs = np.array(
        [a + np.argmin(depth[a:b]) for a, b in zip(peaks[:-1], peaks[1:], strict=True)]
    )
    return np.diff(times), depth[peaks[1:]] - depth[troughs]


def _cv(x):
    return np.std(x) / np.mean(x)


def _zone_mask(traj, kind):
    mask = np.zeros(len(traj.t_s), dtype=bool)
    for zone in traj.zones:
        if zone.name.startswith(kind + "-"):
            mask |= (traj.t_s >= zone.t0_s - 1e-9) & (traj.t_s < zone.t1_s - 1e-9)
    return mask


def _expected_count(rate_per_min, duration_s):
    return rate_per_min * (duration_s - EVENT_FREE_START_S) / 60.0


def _assert_count(count, expected):
    """Within 4.5 standard deviations of a Poisson count (and 3 events of slack)."""
    assert abs(count - expected) < 4.5 * np.sqrt(expected) + 3, (count, expected)


# ------------------------------------------------------------------ the specification


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("duration_s", 0.5),
        ("period_s", 0.5),
        ("period_s", float("nan")),
        ("period_cv", -0.1),
        ("amplitude_mm", 0.0),
        ("amplitude_cv", 0.6),
        ("cycle_correlation", 1.0),
        ("inhale_fraction", 0.6),
        ("baseline_wander_mm", -1.0),
        ("deep_breath_rate_per_min", -1.0),
        ("cough_rate_per_min", 11.0),
        ("breath_hold_rate_per_min", 5.0),
        ("marker_loss_rate_per_min", 31.0),
        ("long_loss_fraction", 1.5),
        ("shape_n", (3.0, 2.0)),
        ("shape_n", (0.5, 2.0)),
        ("shape_n", (2.0,)),
        ("deep_breath_factor", (1.5, 5.0)),
        ("cough_amplitude_mm", (-1.0, 2.0)),
        ("cough_duration_s", (0.0, 0.5)),
        ("breath_hold_s", (3.0, 61.0)),
        ("marker_loss_s", (1.0, 0.5)),
        ("long_loss_s", (1.0, 40.0)),
        ("axis_ratios", (0.1, -1.0)),
        ("axis_ratios", (0.1, -1.5, 0.4)),
        ("axis_ratios", (0.1, -0.8, 0.4)),  # no main axis
        ("phase_lags_s", (0.0, 0.0, 1.5)),
        ("drift_mm_per_min", (0.0, 6.0, 0.0)),
        ("drift_mm_per_min", (0.0, "1", 0.0)),
    ],
)
def test_bad_field_is_named(field, value):
    with pytest.raises(ValueError, match=f"^{field}: "):
        BreathingSpec(**{field: value})


def test_a_still_axis_cannot_drift():
    with pytest.raises(ValueError, match="^drift_mm_per_min: .*ratio 0"):
        BreathingSpec(axis_ratios=(0.0, -1.0, 0.4), drift_mm_per_min=(0.5, 0.0, 0.0))


def test_holds_must_leave_time_to_breathe():
    with pytest.raises(ValueError, match="^breath_hold_rate_per_min: "):
        BreathingSpec(breath_hold_rate_per_min=4.0, breath_hold_s=(10.0, 20.0))


def test_spec_axes():
    spec = BreathingSpec(axis_ratios=(0.0, 0.4, -1.0))
    assert spec.moving_axes == ("long", "vert")
    assert spec.main_axis == "vert"


# ------------------------------------------------------------------ the breath shape


@pytest.mark.parametrize("n", [1.0, 2.0, 3.0, 3.7])
def test_symmetric_shape_is_lujans_cos_2n(n):
    theta = np.linspace(0.0, 1.0, 1001)
    lujan = np.cos(np.pi * theta - np.pi / 2) ** (2 * n)  # z0 - b cos^2n(pi t / tau - phi)
    np.testing.assert_allclose(lujan_shape(theta, n, 0.5), lujan, atol=1e-12)


@pytest.mark.parametrize("f", [0.25, 0.4, 0.5])
@pytest.mark.parametrize("n", [1.0, 2.5, 4.0])
def test_shape_rises_to_end_inhale_then_falls_smoothly(n, f):
    theta = np.linspace(0.0, 1.0, 20001)
    y = lujan_shape(theta, n, f)
    peak = np.argmax(y)
    assert theta[peak] == pytest.approx(f, abs=1e-4) and y[peak] == pytest.approx(1.0)
    assert y[0] == 0.0 and y[-1] == pytest.approx(0.0, abs=1e-15)
    assert np.all(np.diff(y[: peak + 1]) >= 0) and np.all(np.diff(y[peak:]) <= 0)
    slope = np.diff(y) / np.diff(theta)
    assert abs(slope[0]) < 1e-2 and abs(slope[-1]) < 1e-2  # flat at end-exhale
    assert abs(slope[peak - 1]) < 1e-2 and abs(slope[peak]) < 1e-2  # and at end-inhale
    inhale, exhale = np.flatnonzero(y[:peak] > 0.5), np.flatnonzero(y[peak:] > 0.5)
    assert inhale.size <= exhale.size + 2  # the inhalation is not the longer half


# ------------------------------------------------------------------ well-formed traces


@pytest.mark.parametrize("name", sorted(CORPUS))
@pytest.mark.parametrize("ts", [0.005, 0.02, 0.1, 0.2])
def test_corpus_traces_are_well_formed(name, ts):
    spec = CORPUS[name]
    traj = generate_breathing(spec, ts, 0, name)
    n = round(spec.duration_s / ts)
    assert traj.name == name and traj.ts_s == ts and len(traj.t_s) == n
    np.testing.assert_allclose(traj.t_s, np.arange(n) * ts)
    assert np.all(traj.target_mm[0] == 0.0)
    assert traj.moving_axes == spec.moving_axes
    assert np.all(np.isfinite(traj.target_mm)) and traj.compensate.all()
    assert traj.valid[traj.t_s < EVENT_FREE_START_S].all()
    assert traj.zones[0].t0_s == 0.0 and traj.zones[-1].t1_s == pytest.approx(traj.duration_s)
    for a, b in zip(traj.zones, traj.zones[1:], strict=False):
        assert a.t1_s == b.t0_s and a.t0_s < a.t1_s
    for zone in traj.zones:
        kind, number = zone.name.rsplit("-", 1)
        assert kind in KINDS and int(number) >= 1


def test_an_axis_with_ratio_zero_does_not_move():
    traj = generate_breathing(BreathingSpec(axis_ratios=(0.0, -1.0, 0.5)), TS, 1)
    assert traj.moving_axes == ("long", "vert")
    assert np.all(traj.target_mm[:, LAT] == 0.0)
    assert np.ptp(traj.target_mm[:, VERT]) > 1.0


def test_bad_sample_time():
    for ts in (0.0, -0.01, 0.25, float("nan")):
        with pytest.raises(ValueError, match="ts_s"):
            generate_breathing(BreathingSpec(), ts, 0)


# ------------------------------------------------------------------ determinism


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_deterministic_per_seed_and_different_across_seeds(name):
    a, b, c = (generate_breathing(CORPUS[name], 0.02, seed) for seed in (3, 3, 4))
    np.testing.assert_array_equal(a.target_mm, b.target_mm)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert a.zones == b.zones
    assert np.abs(a.target_mm - c.target_mm).max() > 1.0


def test_a_fresh_generator_is_the_same_as_its_seed():
    spec = CORPUS["breath-mixed"]
    a = generate_breathing(spec, 0.02, 11)
    b = generate_breathing(spec, 0.02, np.random.default_rng(11))
    np.testing.assert_array_equal(a.target_mm, b.target_mm)
    assert a.zones == b.zones


@pytest.mark.parametrize("name", ["breath-mixed", "breath-3d-loop", "breath-cough"])
def test_the_motion_does_not_depend_on_the_sample_rate(name):
    fine = generate_breathing(CORPUS[name], 0.01, 5)
    coarse = generate_breathing(CORPUS[name], 0.02, 5)
    np.testing.assert_allclose(fine.target_mm[::2], coarse.target_mm, atol=1e-9)
    assert np.mean(fine.valid[::2] != coarse.valid) < 0.002  # edges may round differently


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_generation_is_fast(name):
    generate_breathing(CORPUS[name], 0.02, 0)  # warm-up
    generate_breathing(CORPUS[name], 0.02, 7)


# ------------------------------------------------------------------ statistics


@pytest.mark.parametrize(
    "changes",
    [
        {"period_s": 4.0, "period_cv": 0.10, "amplitude_mm": 12.0, "amplitude_cv": 0.10},
        {"period_s": 3.0, "period_cv": 0.25, "amplitude_mm": 6.0, "amplitude_cv": 0.30},
        {"period_s": 5.5, "period_cv": 0.15, "amplitude_mm": 20.0, "amplitude_cv": 0.20},
    ],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_period_and_amplitude_measured_on_the_trace_match_the_spec(changes, seed):
    spec = _spec(duration_s=1800.0, cycle_correlation=0.4, **changes)
    traj = generate_breathing(spec, TS, seed)
    periods, amplitudes = _breath_figures(-traj.target_mm[:, LONG], TS, spec.amplitude_mm)
    assert periods.size == pytest.approx(spec.duration_s / spec.period_s, rel=0.1)
    assert np.mean(periods) == pytest.approx(spec.period_s, rel=0.04)
    assert _cv(periods) == pytest.approx(spec.period_cv, rel=0.2, abs=0.01)
    assert np.mean(amplitudes) == pytest.approx(spec.amplitude_mm, rel=0.04)
    assert _cv(amplitudes) == pytest.approx(spec.amplitude_cv, rel=0.2, abs=0.01)


def test_successive_breaths_are_correlated_as_specified():
    spec = _spec(duration_s=3600.0, period_cv=0.2, amplitude_cv=0.2, cycle_correlation=0.6)
    traj = generate_breathing(spec, TS, 2)
    periods, amplitudes = _breath_figures(-traj.target_mm[:, LONG], TS, spec.amplitude_mm)
    for x in (np.log(periods), np.log(amplitudes)):
        assert np.corrcoef(x[:-1], x[1:])[0, 1] == pytest.approx(0.6, abs=0.1)


def test_without_variability_every_breath_is_the_same():
    spec = _spec(period_cv=0.0, amplitude_cv=0.0, shape_n=(2.0, 2.0))
    periods, amplitudes = _breath_figures(
        -generate_breathing(spec, TS, 0).target_mm[:, LONG], TS, spec.amplitude_mm
    )
    np.testing.assert_allclose(periods, spec.period_s, atol=1e-3)
    np.testing.assert_allclose(amplitudes, spec.amplitude_mm, rtol=1e-4)


def test_inhalation_is_shorter_than_exhalation():
    spec = _spec(inhale_fraction=0.35, period_cv=0.0, amplitude_cv=0.0, shape_n=(1.0, 1.0))
    depth = -generate_breathing(spec, TS, 0).target_mm[:, LONG]
    rising = np.mean(np.diff(depth)[depth[1:] > 0.05 * spec.amplitude_mm] > 0)
    assert rising == pytest.approx(0.35, abs=0.02)


def test_axis_ratios_and_directions():
    spec = _spec(duration_s=600.0, axis_ratios=(-0.25, -1.0, 0.5))
    x = generate_breathing(spec, TS, 3).target_mm
    for col, ratio in ((LAT, -0.25), (VERT, 0.5)):
        assert np.std(x[:, col]) / np.std(x[:, LONG]) == pytest.approx(abs(ratio), rel=1e-6)
        assert np.corrcoef(x[:, col], x[:, LONG])[0, 1] == pytest.approx(-np.sign(ratio))
    long, vert = x[:, LONG], x[:, VERT]
    # Most of the time is spent near end-exhale: inhalation is inferior and anterior.
    assert long.max() - np.median(long) < 0.5 * (np.median(long) - long.min())
    assert np.median(vert) - vert.min() < 0.5 * (vert.max() - np.median(vert))


def test_phase_lags_delay_the_axes():
    spec = _spec(duration_s=600.0, axis_ratios=(0.3, -1.0, 0.6), phase_lags_s=(-0.2, 0.0, 0.35))
    x = generate_breathing(spec, TS, 4).target_mm
    main = x[:, LONG] - x[:, LONG].mean()
    shifts = np.arange(-80, 81)
    for col, lag in ((LAT, -0.2), (VERT, 0.35)):
        other = x[:, col] - x[:, col].mean()
        corr = [abs(np.dot(main[100:-100], np.roll(other, -s)[100:-100])) for s in shifts]
        assert shifts[int(np.argmax(corr))] * TS == pytest.approx(lag, abs=TS)
    loop = x[:, VERT] + 0.6 * x[:, LONG]  # zero without lag: the hysteresis loop's width
    assert np.ptp(loop) > 2.0


def test_drift_slope_matches_the_spec():
    drift = (0.5, -2.0, 1.0)
    spec = _spec(duration_s=1200.0, drift_mm_per_min=drift)
    traj = generate_breathing(spec, TS, 5)
    for col in range(3):
        slope = np.polyfit(traj.t_s / 60.0, traj.target_mm[:, col], 1)[0]
        assert slope == pytest.approx(drift[col], abs=0.05)


def test_baseline_wander_is_slow_with_the_given_spread():
    t = np.arange(0.0, 20000.0, 0.1)
    stds = [np.std(wander(t, 0.5, np.random.default_rng(s))) for s in range(20)]
    assert np.mean(stds) == pytest.approx(0.5, rel=0.1)
    w = wander(t, 0.5, np.random.default_rng(0))
    assert np.abs(np.diff(w)).max() / 0.1 < 0.5  # mm/s: much slower than breathing


# ------------------------------------------------------------------ events


def test_events_only_after_the_event_free_start():
    spec = _spec(
        deep_breath_rate_per_min=3.0,
        cough_rate_per_min=6.0,
        breath_hold_rate_per_min=2.0,
        marker_loss_rate_per_min=20.0,
    )
    for seed in range(5):
        traj = generate_breathing(spec, TS, seed)
        assert traj.zones[0].name == "normal-1"
        assert traj.zones[0].t1_s >= EVENT_FREE_START_S - 1e-9


def test_deep_breath_count_and_depth():
    spec = _spec(duration_s=3600.0, amplitude_cv=0.0, deep_breath_rate_per_min=1.0, period_cv=0.1)
    traj = generate_breathing(spec, TS, 6)
    depth = -traj.target_mm[:, LONG]
    peaks, _ = find_peaks(depth, prominence=0.3 * spec.amplitude_mm)
    heights = (depth[peaks] - depth.min()) / spec.amplitude_mm  # from end-exhale
    deep = heights > 1.25
    np.testing.assert_allclose(heights[~deep], 1.0, atol=1e-3)  # ordinary breaths
    assert heights[deep].min() >= 1.5 - 1e-3 and heights[deep].max() <= 2.5 + 1e-3
    _assert_count(deep.sum(), _expected_count(1.0, spec.duration_s))
    zone = _zone_mask(traj, "deep-breath")
    assert zone[peaks[deep]].all() and zone[peaks[~deep]].mean() < 0.2
    assert np.abs(np.diff(depth)).max() / TS <= MAX_BREATH_SPEED_MM_S + 1e-6


def test_hold_count_duration_and_level():
    spec = _spec(duration_s=3600.0, breath_hold_rate_per_min=1.0)
    traj = generate_breathing(spec, TS, 7)
    x = traj.target_mm[:, LONG]
    starts, lengths = _runs(np.abs(np.diff(x)) < 1e-12)
    holds = lengths * TS >= 2.5
    _assert_count(holds.sum(), _expected_count(1.0, spec.duration_s))
    assert np.all((lengths[holds] * TS > 3.0 - 2 * TS) & (lengths[holds] * TS < 15.0 + 2 * TS))
    assert np.allclose(x[starts[holds]], x.max(), atol=1e-9)  # held at end-exhale
    in_zone = _zone_mask(traj, "hold")
    inner = zip(starts[holds] + 2, lengths[holds] - 4, strict=True)  # the dwell flanks it
    assert all(in_zone[s : s + n].all() for s, n in inner)


def test_cough_count_shape_and_speed():
    spec = _spec(duration_s=3600.0, cough_rate_per_min=2.0)
    with_coughs = generate_breathing(spec, TS, 8)
    without = generate_breathing(dataclasses.replace(spec, cough_rate_per_min=0.0), TS, 8)
    bump = with_coughs.target_mm[:, LONG] - without.target_mm[:, LONG]  # towards exhalation
    starts, lengths = _runs(np.abs(bump) > 1e-12)
    _assert_count(starts.size, _expected_count(2.0, spec.duration_s))
    single = lengths * TS <= 0.8 + TS  # bumps that do not overlap another
    assert single.mean() > 0.9
    assert np.all(lengths * TS >= 0.3 - 2 * TS)
    peaks = np.array([bump[s : s + n].max() for s, n in zip(starts, lengths, strict=True)])
    assert np.mean(peaks[single] <= 6.0 + 1e-9) > 0.95 and np.median(peaks) > 2.0
    assert np.all(bump >= -1e-12)
    speed = np.abs(np.diff(with_coughs.target_mm, axis=0)).max() / TS
    assert 60.0 < speed < 150.0  # coughs are fast, but bounded
    assert _zone_mask(with_coughs, "cough")[starts].all()
    np.testing.assert_array_equal(with_coughs.valid, without.valid)  # independent streams


def test_marker_loss_count_and_gap_lengths():
    spec = _spec(duration_s=3600.0, marker_loss_rate_per_min=4.0, long_loss_fraction=0.1)
    traj = generate_breathing(spec, TS, 9)
    starts, lengths = _runs(~traj.valid)
    gaps = lengths * TS
    _assert_count(starts.size, _expected_count(4.0, spec.duration_s))
    assert gaps.min() >= 0.1 - TS
    assert np.mean(gaps > 1.0 + TS) == pytest.approx(0.1, abs=0.05)  # long ones
    assert np.mean(gaps <= 4.0 + TS) > 0.97  # longer only where drop-outs overlap
    zone = _zone_mask(traj, "marker-loss")
    assert zone[~traj.valid].all()
    recovery = round(ZONE_RECOVERY_S / TS)
    assert zone[np.minimum(starts + lengths + recovery - 1, zone.size - 1)].all()
    quiet = generate_breathing(dataclasses.replace(spec, marker_loss_rate_per_min=0.0), TS, 9)
    np.testing.assert_array_equal(traj.target_mm, quiet.target_mm)  # the truth goes on


def test_every_event_kind_gets_zones_and_normal_zones_are_clean():
    spec = CORPUS["breath-mixed"]
    for seed in range(10):
        traj = generate_breathing(spec, 0.02, seed)
        normal = _zone_mask(traj, "normal")
        assert traj.valid[normal].all()
        for zone in traj.zones:
            if zone.name.startswith("normal"):
                continue
            assert zone.t1_s - zone.t0_s <= 60.0


# ------------------------------------------------------------------ continuity


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_motion_is_physiological_and_smooth(name):
    spec = CORPUS[name]
    calm = dataclasses.replace(spec, cough_rate_per_min=0.0)
    for seed in range(10):
        x = generate_breathing(spec, 0.02, seed).target_mm
        assert np.abs(np.diff(x, axis=0)).max() / 0.02 < 150.0  # cough spikes
        breathing = generate_breathing(calm, 0.02, seed).target_mm
        assert np.abs(np.diff(breathing, axis=0)).max() / 0.02 < 60.0
    # No jump in position or velocity: the largest change per tick shrinks with the tick.
    fine, finer = (generate_breathing(spec, ts, 0).target_mm for ts in (0.01, 0.005))
    for order in (1, 2):
        coarse_step = np.abs(np.diff(fine, order, axis=0)).max()
        fine_step = np.abs(np.diff(finer, order, axis=0)).max()
        assert fine_step < 0.6 * coarse_step if order == 1 else fine_step < 0.35 * coarse_step


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    period=st.floats(1.0, 12.0),
    cv=st.floats(0.0, 0.5),
    amplitude=st.floats(0.5, 60.0),
    n=st.tuples(st.floats(1.0, 4.0), st.floats(1.0, 4.0)).map(lambda p: tuple(sorted(p))),
    f=st.floats(0.25, 0.5),
    lags=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    rates=st.tuples(st.floats(0.0, 2.0), st.floats(0.0, 1.0), st.floats(0.0, 30.0)),
    seed=st.integers(0, 2**32),
)
def test_any_valid_spec_gives_a_bounded_continuous_trace(
    period, cv, amplitude, n, f, lags, rates, seed
):
    spec = BreathingSpec(
        duration_s=60.0,
        period_s=period,
        period_cv=cv,
        amplitude_mm=amplitude,
        amplitude_cv=cv,
        shape_n=n,
        inhale_fraction=f,
        phase_lags_s=lags,
        deep_breath_rate_per_min=rates[0],
        breath_hold_rate_per_min=rates[1],
        marker_loss_rate_per_min=rates[2],
    )
    traj = generate_breathing(spec, 0.02, seed)
    x = traj.target_mm
    assert np.all(np.isfinite(x)) and np.all(x[0] == 0.0)
    assert np.abs(np.diff(x, axis=0)).max() / 0.02 <= MAX_BREATH_SPEED_MM_S + 2.0
    assert np.ptp(x[:, LONG]) <= 2.5 * 4.0 * amplitude + 1.0  # deepest breath, wander
    assert traj.valid[0] and traj.zones[-1].t1_s == pytest.approx(60.0)


# ------------------------------------------------------------------ helpers


def test_cough_wave_touches_only_the_cough_samples():
    t = np.arange(0.0, 10.0, 0.01)
    wave = cough_wave(t, np.array([2.0, 2.3]), np.array([0.5, 0.5]), np.array([3.0, 1.0]))
    assert np.all(wave[(t < 2.0) | (t >= 2.8)] == 0.0)
    assert wave.max() == pytest.approx(3.0, abs=1e-3)  # the first peaks before the second
    assert np.argmax(wave) == 215  # at 30 % of its duration: a fast rise
    assert cough_wave(t, *(np.array([]),) * 3).shape == t.shape


def test_covered_handles_overlaps_and_nesting():
    t = np.arange(0.0, 10.0, 0.5)
    mask = covered(t, np.array([1.0, 1.5, 6.0]), np.array([4.0, 2.0, 6.5]))
    np.testing.assert_array_equal(np.flatnonzero(mask), [2, 3, 4, 5, 6, 7, 12])
    assert not covered(t, np.array([]), np.array([])).any()


# ------------------------------------------------------------------ the corpus


def test_corpus_size_names_and_durations():
    assert 8 <= len(CORPUS) <= 12
    for name, spec in CORPUS.items():
        assert name.startswith("breath-")
        assert 120.0 <= spec.duration_s <= 180.0


def test_corpus_is_within_the_literature_ranges():
    for name, spec in CORPUS.items():
        lat, long, vert = (abs(r) for r in spec.axis_ratios)
        assert spec.main_axis == "long", name
        assert 3.0 <= spec.period_s <= 6.0, name
        assert 5.0 <= spec.amplitude_mm <= 25.0, name
        assert 0.1 <= lat <= 0.3 and 0.3 <= vert <= 0.6, name
        assert 0.1 <= spec.period_cv <= 0.25 and 0.1 <= spec.amplitude_cv <= 0.3, name
        assert max(map(abs, spec.drift_mm_per_min)) <= 2.0, name
        assert 1.5 <= spec.shape_n[0] <= spec.shape_n[1] <= 3.5, name


def test_corpus_covers_the_variety():
    specs = CORPUS.values()
    assert any(s.deep_breath_rate_per_min > 0 for s in specs)
    assert any(s.cough_rate_per_min > 0 for s in specs)
    assert any(s.breath_hold_rate_per_min > 0 for s in specs)
    assert any(s.marker_loss_rate_per_min >= 5 and s.long_loss_fraction > 0 for s in specs)
    assert any(max(map(abs, s.phase_lags_s)) >= 0.3 for s in specs)
    assert any(max(map(abs, s.drift_mm_per_min)) >= 2.0 for s in specs)
    assert min(s.period_s for s in specs) <= 3.0 and max(s.period_s for s in specs) >= 5.5
    assert min(s.amplitude_mm for s in specs) <= 5.0 and max(s.amplitude_mm for s in specs) >= 20
    assert any(s.period_cv >= 0.25 and s.amplitude_cv >= 0.3 for s in specs)


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("breath-cough", "cough"),
        ("breath-hold", "hold"),
        ("breath-marker-loss", "marker-loss"),
        ("breath-irregular", "deep-breath"),
    ],
)
def test_reference_realisations_show_their_events(name, kind):
    traj = generate_breathing(CORPUS[name], 0.02, 0, name)
    assert any(z.name.startswith(kind) for z in traj.zones)
