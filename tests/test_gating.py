"""Beam gating: exact switching on synthetic traces, the rules on random traces, the fit
against numpy.polyfit, a per-tick reference implementation, and the run summary."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.gating import (
    BeamGate,
    GatingSummary,
    gate_trace,
    on_period_lengths,
    poly_projection,
    summarize_gating,
)
from control_core.profile import Gating

TS = 0.02
NAN = math.nan


def _gating(method="predictive", **kw):
    values = dict(
        threshold_mm=1.0,
        min_on_s=0.5,
        min_off_s=0.5,
        order=2,
        n_past=20,
        n_future=10,
        short_period_s=1.0,
    )
    values.update(kw)
    return Gating(method=method, **values)


def _run(gate, trace):
    """Beam and predicted max per tick."""
    beam, predicted = [], []
    for e in trace:
        beam.append(gate.step(e))
        predicted.append(gate.predicted_max_mm)
    return np.array(beam), np.array(predicted)


def _ticks_on(beam):
    return np.flatnonzero(beam).tolist()


# ----------------------------------------------------------------------------- current


def test_current_exact_ticks():
    trace = np.array(
        [[0.5, 0.2], [1.0, 0.0], [0.99, -0.99], [NAN, 0.0], [0.1, -1.5], [0.0, 0.0], [-1.0, 0.3]]
    )
    beam, predicted = _run(BeamGate(_gating("current"), TS), trace)
    assert beam.tolist() == [True, False, True, False, False, True, False]
    assert np.isnan(predicted).all()


def test_current_has_no_minimum_times():
    trace = np.array([[0.0], [2.0], [0.0], [2.0], [0.0]])
    beam = gate_trace(trace, _gating("current", min_on_s=5.0, min_off_s=5.0), TS)
    assert beam.tolist() == [True, False, True, False, True]


# ------------------------------------------------------------------- fit and prediction


@pytest.mark.parametrize(
    ("order", "n_past", "n_future"),
    [(1, 10, 10), (2, 20, 10), (3, 40, 20), (3, 4, 1), (2, 100, 50)],
)
def test_projection_equals_polyfit(order, n_past, n_future):
    rng = np.random.default_rng(order * 1000 + n_past)
    proj = poly_projection(order, n_past, n_future)
    x_past, x_future = np.arange(n_past), np.arange(n_past, n_past + n_future)
    for _ in range(20):
        y = rng.normal(0.0, 2.0, n_past) + rng.normal(0.0, 5.0)
        expected = np.polyval(np.polyfit(x_past, y, order), x_future)
        np.testing.assert_allclose(proj @ y, expected, rtol=0, atol=1e-9)


def test_projection_is_exact_on_polynomials_of_its_order():
    x = np.arange(30.0)
    y = 0.3 - 0.02 * x + 0.001 * x**2
    np.testing.assert_allclose(poly_projection(2, 20, 10) @ y[:20], y[20:], rtol=0, atol=1e-12)


def test_gate_prediction_equals_polyfit_over_the_last_samples():
    rng = np.random.default_rng(7)
    params = _gating(order=3, n_past=12, n_future=7, threshold_mm=5.0)
    trace = rng.normal(0.0, 0.5, (60, 2))
    _, predicted = _run(BeamGate(params, TS), trace)
    assert np.isnan(predicted[:11]).all()  # rule (d): no prediction before n_past samples
    x_past, x_future = np.arange(12), np.arange(12, 19)
    for k in range(11, 60):
        window = trace[k - 11 : k + 1]
        fits = [np.polyval(np.polyfit(x_past, window[:, j], 3), x_future) for j in range(2)]
        assert predicted[k] == pytest.approx(np.max(np.abs(fits)), abs=1e-9)


# --------------------------------------------------------- predictive, exact sequences


def test_line_anticipated_off_and_min_on():
    """error(k) = -1.505 + 0.01 k: below 1 mm for k = 51..250."""
    k = np.arange(400)
    trace = (-1.505 + 0.01 * k)[:, None]
    current = gate_trace(trace, _gating("current"), TS)
    assert _ticks_on(current) == list(range(51, 251))
    # order 1 predicts the line exactly: e(k + 10) >= 1 from k = 241 on -> off 10 ticks early
    predictive = gate_trace(trace, _gating(order=1), TS)
    assert _ticks_on(predictive) == list(range(51, 241))
    # min_on longer than the window: no anticipation, rule (a) ends it as for "current"
    held = gate_trace(trace, _gating(order=1, min_on_s=10.0), TS)
    assert _ticks_on(held) == list(range(51, 251))


def test_short_dip_is_not_switched_on():
    """error(k) = 0.905 + 0.001 (k - 100)^2: below 1 mm for 19 ticks (0.38 s) only."""
    k = np.arange(200)
    trace = (0.905 + 0.001 * (k - 100.0) ** 2)[:, None]
    assert _ticks_on(gate_trace(trace, _gating("current"), TS)) == list(range(91, 110))
    # the fit sees e(k + 20) >= 1 at every tick of the dip: the beam stays off (rule b)
    assert _ticks_on(gate_trace(trace, _gating(n_future=20), TS)) == []


def test_spike_then_min_off_and_warm_up():
    trace = np.zeros((200, 1))
    trace[100] = 1.5
    beam = gate_trace(trace, _gating(order=1), TS)
    # rule (d): no beam before min_off (25 ticks) from the start; rule (a) at the spike;
    # min_off again: off for ticks 100..124
    assert _ticks_on(beam) == list(range(25, 100)) + list(range(125, 200))


def test_nan_switches_off_and_restarts_warm_up():
    params = _gating(order=1, n_past=30, min_off_s=0.1)  # min_off 5 ticks
    trace = np.zeros((120, 2))
    trace[50, 1] = NAN
    beam, predicted = _run(BeamGate(params, TS), trace)
    assert _ticks_on(beam) == list(range(5, 50)) + list(range(55, 120))
    assert not np.isnan(predicted[29:50]).any()
    assert np.isnan(predicted[50:80]).all()  # history cleared; 30 valid samples by tick 80
    assert predicted[80] == pytest.approx(0.0, abs=1e-12)


def test_infinite_error_is_unknown():
    trace = np.zeros((40, 2))
    trace[30, 0] = math.inf
    beam, predicted = _run(BeamGate(_gating(n_past=4, min_off_s=0.0), TS), trace)
    assert _ticks_on(beam) == [*range(30), *range(31, 40)]
    assert np.isnan(predicted[30:34]).all() and predicted[34] == pytest.approx(0.0, abs=1e-12)


def test_reset_and_properties():
    gate = BeamGate(_gating(), TS)
    assert not gate.beam_on and math.isnan(gate.predicted_max_mm)
    trace = np.zeros((60, 2))
    first, _ = _run(gate, trace)
    assert gate.beam_on and gate.predicted_max_mm == pytest.approx(0.0, abs=1e-12)
    gate.reset()
    assert not gate.beam_on and math.isnan(gate.predicted_max_mm)
    again, _ = _run(gate, trace)
    np.testing.assert_array_equal(first, again)
    gate.reset()
    gate.step(np.zeros(3))  # after reset the number of axes may change


def test_bad_inputs():
    gate = BeamGate(_gating(), TS)
    gate.step(np.zeros(2))
    with pytest.raises(ValueError):
        gate.step(np.zeros(3))
    with pytest.raises(ValueError):
        gate.step(np.zeros((2, 1)))
    with pytest.raises(ValueError):
        BeamGate(_gating(), 0.0)
    with pytest.raises(ValueError):
        gate_trace(np.zeros(5), _gating(), TS)


# ------------------------------------------------------------ rules on random traces


@st.composite
def gating_params(draw, method=None):
    order = draw(st.integers(1, 3))
    return Gating(
        method=method or draw(st.sampled_from(["current", "predictive"])),
        threshold_mm=draw(st.floats(0.1, 3.0)),
        min_on_s=draw(st.floats(0.0, 1.0)),
        min_off_s=draw(st.floats(0.0, 1.0)),
        order=order,
        n_past=draw(st.integers(max(4, order + 1), 40)),
        n_future=draw(st.integers(1, 20)),
        short_period_s=1.0,
    )


@st.composite
def error_traces(draw):
    """Noisy sinusoids per axis, some samples unknown (NaN)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n, n_axes = draw(st.integers(1, 400)), draw(st.integers(1, 3))
    t = np.arange(n) * TS
    amplitude = draw(st.floats(0.0, 4.0))
    period = draw(st.floats(0.5, 8.0))
    trace = amplitude * np.sin(2 * np.pi * t[:, None] / period + rng.uniform(0, 6, n_axes))
    trace += rng.normal(0.0, draw(st.floats(0.0, 0.5)), trace.shape)
    trace[rng.random(trace.shape) < draw(st.sampled_from([0.0, 0.005, 0.05]))] = NAN
    return trace


def _runs(beam):
    """(state, start tick, length) of each maximal run."""
    out, start = [], 0
    for state, group in itertools.groupby(beam.tolist()):
        length = len(list(group))
        out.append((state, start, length))
        start += length
    return out


@settings(max_examples=200, deadline=None)
@given(params=gating_params(), trace=error_traces())
def test_rule_a_never_on_at_or_above_threshold(params, trace):
    beam = gate_trace(trace, params, TS)
    too_large = ~(np.abs(trace) < params.threshold_mm).all(axis=1)  # includes NaN
    assert not (beam & too_large).any()


@settings(max_examples=200, deadline=None)
@given(params=gating_params("predictive"), trace=error_traces())
def test_minimum_off_and_on_times(params, trace):
    beam = gate_trace(trace, params, TS)
    below = (np.abs(trace) < params.threshold_mm).all(axis=1)
    runs = _runs(beam)
    for (state, _start, length), nxt in zip(runs, runs[1:], strict=False):
        if not state:  # an off period that ends in beam on (the first one starts at tick 0)
            assert length * TS >= params.min_off_s - 1e-9
        elif below[nxt[1]]:  # on period ended by anticipation (rule c), not by rule (a)
            assert length * TS >= params.min_on_s - 1e-9


def _reference_gate(trace, params):
    """Per-tick np.polyfit and elapsed times in seconds: an independent implementation."""
    thr, beam, on, since, valid = params.threshold_mm, [], False, 0, []
    x_past = np.arange(params.n_past)
    x_future = np.arange(params.n_past, params.n_past + params.n_future)
    for k, e in enumerate(trace):
        known = not np.isnan(e).any()
        valid = [*valid, e] if known else []
        predicted_below = True
        if params.method == "predictive" and len(valid) >= params.n_past:
            window = np.array(valid[-params.n_past :])
            fits = [
                np.polyval(np.polyfit(x_past, window[:, j], params.order), x_future)
                for j in range(window.shape[1])
            ]
            predicted_below = bool(np.max(np.abs(fits)) < thr)
        elapsed = (k - since) * TS
        if not (known and (np.abs(e) < thr).all()):
            new = False
        elif params.method == "current":
            new = True
        elif on:
            new = predicted_below or elapsed < params.min_on_s - 1e-9
        else:
            new = predicted_below and elapsed >= params.min_off_s - 1e-9
        if new != on:
            on, since = new, k
        beam.append(on)
    return np.array(beam, dtype=bool)


@settings(max_examples=100, deadline=None)
@given(params=gating_params(), trace=error_traces())
def test_matches_reference_implementation(params, trace):
    np.testing.assert_array_equal(gate_trace(trace, params, TS), _reference_gate(trace, params))


# ------------------------------------------------------------ current vs predictive


def _breathing_error(seed, duration_s=186.0, noise_mm=0.03):
    """Residual error like Table 1's normal zones: long 1.3 mm, vert 0.78 mm amplitude,
    period 6.2 s (RMSE about 0.9 mm), plus white tracker noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, TS)
    w = 2 * np.pi / 6.2
    long = 1.3 * np.sin(w * t)
    vert = 0.78 * np.sin(w * t + 0.5)
    return np.stack([long, vert], axis=1) + rng.normal(0.0, noise_mm, (t.size, 2))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predictive_has_fewer_short_periods_at_similar_duty_cycle(seed):
    trace = _breathing_error(seed)
    kw = dict(order=1, n_past=40, n_future=5)
    current = summarize_gating(gate_trace(trace, _gating("current", **kw), TS), TS, 1.0)
    predictive = summarize_gating(gate_trace(trace, _gating(**kw), TS), TS, 1.0)
    assert current.short_on_periods >= 50  # the noise makes "current" chatter
    assert predictive.short_on_periods <= current.short_on_periods / 10
    assert predictive.switch_count < current.switch_count / 2
    assert abs(current.duty_cycle - predictive.duty_cycle) < 0.10
    assert predictive.duty_cycle < current.duty_cycle  # anticipation costs some beam time


# ----------------------------------------------------------------------------- summary


def test_summary_by_hand():
    beam = np.array([0, 1, 1, 0, 1, 0, 0, 1, 1, 1], dtype=bool)
    s = summarize_gating(beam, ts_s=0.1, short_period_s=0.25)
    assert s == GatingSummary(
        duty_cycle=0.6,
        switch_count=5,
        beam_on_periods=3,
        short_on_periods=2,  # 0.2 s and 0.1 s; 0.3 s is not short
        mean_on_period_s=pytest.approx(0.2, rel=1e-12),
    )


def test_summary_edges():
    assert summarize_gating(np.ones(50, dtype=bool), TS, 1.0) == GatingSummary(
        1.0, 0, 1, 0, pytest.approx(1.0, rel=1e-12)
    )
    assert summarize_gating(np.zeros(7, dtype=bool), TS, 1.0) == GatingSummary(0.0, 0, 0, 0, 0.0)
    exactly = np.array([0] + [1] * 5 + [0] + [1] * 4, dtype=bool)  # 0.10 s and 0.08 s
    assert summarize_gating(exactly, TS, 0.1).short_on_periods == 1
    with pytest.raises(ValueError):
        summarize_gating(np.array([], dtype=bool), TS, 1.0)


@settings(max_examples=100, deadline=None)
@given(beam=st.lists(st.booleans(), min_size=1, max_size=100), short=st.integers(1, 10))
def test_summary_against_groupby(beam, short):
    s = summarize_gating(np.array(beam), 0.1, short * 0.1)
    on_lengths = [n for state, _, n in _runs(np.array(beam)) if state]
    assert on_period_lengths(np.array(beam)).tolist() == on_lengths
    assert s.duty_cycle == pytest.approx(sum(beam) / len(beam))
    assert s.switch_count == sum(a != b for a, b in itertools.pairwise(beam))
    assert s.beam_on_periods == len(on_lengths)
    assert s.short_on_periods == sum(n < short for n in on_lengths)
    expected_mean = 0.1 * sum(on_lengths) / len(on_lengths) if on_lengths else 0.0
    assert s.mean_on_period_s == pytest.approx(expected_mean, rel=1e-12)
