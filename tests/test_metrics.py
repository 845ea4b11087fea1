"""Metrics against hand-computed values and against a second computation."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control_core.metrics import METRIC_KEYS, axis_metrics, control_effort

# Small run, values chosen for hand computation.
ERROR = np.array([1.0, -2.0, 3.0, -4.0])
TARGET = np.array([2.0, 0.0, -2.0, 0.0])
U = np.array([0.5, 0.5, -0.5, 1.0])  # |du| from u(-1) = 0: 0.5, 0, 1.0, 1.5
VELOCITY = np.array([1.0, -7.0, 3.0, 2.0])
VIOLATIONS = np.array([False, True, True, False])


def _metrics(mask=None):
    return axis_metrics(ERROR, TARGET, U, VELOCITY, VIOLATIONS, mask)


def test_whole_run_by_hand():
    m = _metrics()
    assert list(m) == list(METRIC_KEYS)
    assert m["rmse_mm"] == pytest.approx(math.sqrt(30.0 / 4.0), rel=1e-15)
    assert m["mean_mm"] == pytest.approx(-0.5, rel=1e-15)
    assert m["std_mm"] == pytest.approx(math.sqrt(30.0 / 4.0 - 0.25), rel=1e-14)
    # |e| sorted 1, 2, 3, 4; rank 0.95 * 3 = 2.85 -> 3 + 0.85 * (4 - 3)
    assert m["p95_mm"] == pytest.approx(3.85, rel=1e-14)
    assert m["max_mm"] == 4.0
    assert m["c_ctrl"] == pytest.approx(3.0 / 4.0, rel=1e-15)
    assert m["uncompensated_rmse_mm"] == pytest.approx(math.sqrt(2.0), rel=1e-15)
    assert m["max_velocity_mm_s"] == 7.0
    assert m["constraint_violations"] == 2


def test_zone_by_hand_uses_tick_before_zone_for_c_ctrl():
    m = _metrics(np.array([False, False, True, True]))
    assert m["rmse_mm"] == pytest.approx(math.sqrt(25.0 / 2.0), rel=1e-15)
    assert m["mean_mm"] == pytest.approx(-0.5, rel=1e-15)
    assert m["p95_mm"] == pytest.approx(3.95, rel=1e-14)  # 3 + 0.95 * (4 - 3)
    assert m["max_mm"] == 4.0
    # |u(2) - u(1)| = 1.0 (u(1) is outside the zone), |u(3) - u(2)| = 1.5
    assert m["c_ctrl"] == pytest.approx(2.5 / 2.0, rel=1e-15)
    assert m["uncompensated_rmse_mm"] == pytest.approx(math.sqrt(2.0), rel=1e-15)
    assert m["max_velocity_mm_s"] == 3.0
    assert m["constraint_violations"] == 1


def test_first_tick_is_differenced_against_zero():
    assert control_effort(np.array([2.0])) == 2.0
    assert control_effort(np.array([2.0, 2.0]), np.array([False, True])) == 0.0


def test_plain_json_types():
    m = _metrics()
    for key in METRIC_KEYS:
        expected = int if key == "constraint_violations" else float
        assert type(m[key]) is expected, key
    assert json.loads(json.dumps(m)) == m


@pytest.mark.parametrize(
    "mask",
    [
        np.zeros(4, dtype=bool),  # empty zone
        np.array([1, 0, 1, 0]),  # not bool
        np.array([True, False, True]),  # wrong length
    ],
)
def test_bad_mask_is_rejected(mask):
    with pytest.raises(ValueError):
        _metrics(mask)


def test_mismatched_or_empty_arrays_are_rejected():
    with pytest.raises(ValueError):
        axis_metrics(ERROR, TARGET[:3], U, VELOCITY, VIOLATIONS)
    with pytest.raises(ValueError):
        axis_metrics(*(np.array([]) for _ in range(5)))
    with pytest.raises(ValueError):
        axis_metrics(ERROR[None, :], TARGET, U, VELOCITY, VIOLATIONS)


def _p95_sorted(x):
    """95th percentile by interpolating the sorted array (Hyndman-Fan type 7)."""
    s = sorted(x)
    rank = 0.95 * (len(s) - 1)
    lo = math.floor(rank)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (rank - lo) * (s[hi] - s[lo])


def _c_ctrl_loop(u, ticks):
    total = 0.0
    for k in ticks:
        total += abs(u[k] - (u[k - 1] if k > 0 else 0.0))
    return total / len(ticks)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 200), data=st.data())
def test_random_runs_and_zones_against_second_computation(seed, n, data):
    rng = np.random.default_rng(seed)
    error, target, u, velocity = (rng.normal(0.0, 2.0, n) for _ in range(4))
    violations = rng.random(n) < 0.1
    i0 = data.draw(st.integers(0, n - 1))
    i1 = data.draw(st.integers(i0 + 1, n))
    mask = np.zeros(n, dtype=bool)
    mask[i0:i1] = True
    m = axis_metrics(error, target, u, velocity, violations, mask)
    e, ticks = error[i0:i1], range(i0, i1)
    assert m["rmse_mm"] == pytest.approx(np.linalg.norm(e) / math.sqrt(e.size), rel=1e-12)
    assert m["mean_mm"] == pytest.approx(math.fsum(e) / e.size, rel=1e-9, abs=1e-12)
    assert m["p95_mm"] == pytest.approx(_p95_sorted(np.abs(e).tolist()), rel=1e-12)
    assert m["max_mm"] == max(abs(x) for x in e)
    assert m["c_ctrl"] == pytest.approx(_c_ctrl_loop(u.tolist(), ticks), rel=1e-12)
    t = target[i0:i1]
    assert m["uncompensated_rmse_mm"] == pytest.approx(math.sqrt(np.dot(t, t) / t.size), rel=1e-12)
    assert m["max_velocity_mm_s"] == max(abs(x) for x in velocity[i0:i1])
    assert m["constraint_violations"] == sum(bool(v) for v in violations[i0:i1])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 200), data=st.data())
def test_zones_partition_the_run(seed, n, data):
    """Squared RMSE, C_ctrl and violations are tick-weighted sums over a split into zones."""
    rng = np.random.default_rng(seed)
    error, target, u, velocity = (rng.normal(0.0, 2.0, n) for _ in range(4))
    violations = rng.random(n) < 0.2
    cut = data.draw(st.integers(1, n - 1))
    first = np.arange(n) < cut
    whole = axis_metrics(error, target, u, velocity, violations)
    zones = [axis_metrics(error, target, u, velocity, violations, m) for m in (first, ~first)]
    sizes = (cut, n - cut)
    for key in ("rmse_mm", "uncompensated_rmse_mm"):
        combined = sum(k * z[key] ** 2 for k, z in zip(sizes, zones, strict=True)) / n
        assert math.sqrt(combined) == pytest.approx(whole[key], rel=1e-10)
    combined_c = sum(k * z["c_ctrl"] for k, z in zip(sizes, zones, strict=True)) / n
    assert combined_c == pytest.approx(whole["c_ctrl"], rel=1e-10)
    assert sum(z["constraint_violations"] for z in zones) == whole["constraint_violations"]
    assert max(z["max_mm"] for z in zones) == whole["max_mm"]
