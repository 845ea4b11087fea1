"""The controller's discretisation against scipy's zero-order hold."""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from control_core.linear_model import discretize


@pytest.mark.parametrize(
    ("k", "t", "ts"), [(20.0, 0.1108, 0.02), (5.0, 0.5, 0.01), (64.0, 0.05, 0.04)]
)
def test_zoh_matches_scipy(k, t, ts):
    ac = np.array([[0.0, 1.0], [0.0, -1.0 / t]])
    bc = np.array([[0.0], [k / t]])
    ad, bd, *_ = cont2discrete((ac, bc, np.eye(2), np.zeros((2, 1))), ts, method="zoh")
    m = discretize(k, t, ts)
    np.testing.assert_allclose(m.a, ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(m.b, bd[:, 0], rtol=1e-12, atol=1e-14)


def test_steady_velocity_is_gain_times_input():
    m = discretize(20.0, 0.1108, 0.02)
    x = np.zeros(2)
    for _ in range(500):
        x = m.a @ x + m.b * 0.5
    assert x[1] == pytest.approx(10.0, rel=1e-9)
