"""The per-axis MPC against independent formulations, in closed loop and on solver failure.

References built here, independently of ``control_core.mpc``:

- a sparse state-space QP in cvxpy (states as variables, dynamics as equalities), solved by
  Clarabel;
- the unconstrained optimum in closed form from simulated step responses;
- DAQP (an exact active-set solver) on the controller's own condensed matrices, which
  isolates OSQP's inexactness from any formulation error.

The model matrices come from ``scipy.signal.cont2discrete``, not from the controller.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources

import cvxpy as cp
import numpy as np
import pytest
import qpsolvers
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.signal import cont2discrete

from control_core.controller import ControlInput
from control_core.linear_model import from_profile as model_from_profile
from control_core.mpc import (
    MpcController,
    MpcOutput,
    MpcParams,
    MpcParamsError,
    TorqueReach,
    build_qp,
    tick_vector,
)
from control_core.profile import Profile, parse_profile

FIRST_MOVE_TOL_CVXPY_V = 1e-4
FIRST_MOVE_TOL_CLOSED_FORM_V = 1e-6
FIRST_MOVE_TOL_DAQP_V = 1e-5
# Torque of an applied command when the slack is reported zero, as a fraction of t_max. The
# torque rows are solved in units of t_max to OSQP's primal tolerance, eps (1 + row values
# of about 2) = 3e-6 at eps = 1e-6; clipping u(k) to its bounds moves the torque by less.
# Measured worst case over 6000 closed-loop ticks: 2.2e-6.
TORQUE_TOL_FRACTION = 1e-5


@pytest.fixture(scope="module")
def profile() -> Profile:
    text = (resources.files("profiles") / "elekta-precise-clinical.toml").read_text()
    return parse_profile(tomllib.loads(text), "elekta-precise-clinical.toml")


@pytest.fixture(scope="module")
def base(profile) -> MpcParams:
    return MpcParams.from_profile(profile, "long", profile.tuning)


@pytest.fixture(scope="module")
def model(profile):
    return model_from_profile(profile.model, profile.ts_s)


@pytest.fixture(scope="module")
def zoh(profile) -> tuple[np.ndarray, np.ndarray]:
    """A, B of K / (s (T s + 1)) from scipy, independent of control_core.linear_model."""
    k, t = profile.model.gain_mm_s_per_v, profile.model.time_constant_s
    ac = np.array([[0.0, 1.0], [0.0, -1.0 / t]])
    bc = np.array([[0.0], [k / t]])
    ad, bd, *_ = cont2discrete((ac, bc, np.eye(2), np.zeros((2, 1))), profile.ts_s, method="zoh")
    return ad, bd[:, 0]


def _input(x, pending, u_prev, ref) -> ControlInput:
    return ControlInput(
        position_mm=float(x[0]),
        velocity_mm_s=float(x[1]),
        measured_mm=float(x[0]),
        pending_v=np.asarray(pending, dtype=float),
        u_prev_v=float(u_prev),
        reference_mm=np.asarray(ref, dtype=float),
        reference_measured_mm=0.0,
    )


def _random_inputs(rng: np.random.Generator, d: int, n: int, count: int) -> list[ControlInput]:
    """Cycle through: near tracking, large steps, fast couch, couch faster than feasible."""
    cases = []
    for k in range(count):
        kind = k % 4
        y = rng.uniform(-20, 20)
        if kind == 0:
            x, u_prev = (y, rng.uniform(-10, 10)), rng.uniform(-0.5, 0.5)
            pending, ref = rng.uniform(-0.5, 0.5, d), y + np.linspace(0, rng.uniform(-3, 3), n)
        elif kind == 1:
            x, u_prev = (y, rng.uniform(-10, 10)), rng.uniform(-1, 1)
            pending, ref = rng.uniform(-1, 1, d), y + rng.choice([-30.0, 30.0]) + np.zeros(n)
        elif kind == 2:
            sign = rng.choice([-1.0, 1.0])
            x, u_prev = (y, sign * rng.uniform(20, 40)), -sign * rng.uniform(0, 2)
            pending, ref = rng.uniform(-2, 2, d), y + rng.uniform(-10, 10, n)
        else:
            sign = rng.choice([-1.0, 1.0])
            x, u_prev = (y, sign * rng.uniform(90, 120)), sign * 2.0
            pending, ref = np.full(d, sign * 2.0), y + rng.uniform(-30, 30) + np.zeros(n)
        cases.append(_input(x, pending, u_prev, ref))
    return cases


class _SparseReference:
    """The MPC's QP written over the states x_0 .. x_{d+N}, solved by Clarabel."""

    def __init__(self, prm: MpcParams, ad: np.ndarray, bd: np.ndarray) -> None:
        n, d = prm.horizon, prm.delay_samples
        self.d = d
        x = cp.Variable((2, d + n + 1))
        self.u = cp.Variable(n)
        du = cp.Variable(n)
        self.eps = cp.Variable()
        self.x0, self.u_prev, self.ref = cp.Parameter(2), cp.Parameter(), cp.Parameter(n)
        self.pending = cp.Parameter(d) if d else None
        cons = [x[:, 0] == self.x0]
        cons += [x[:, j + 1] == ad @ x[:, j] + bd * self.pending[j] for j in range(d)]
        cons += [x[:, d + i + 1] == ad @ x[:, d + i] + bd * self.u[i] for i in range(n)]
        cons += [self.u[0] == self.u_prev + du[0], self.u[1:] == self.u[:-1] + du[1:]]
        cons += [self.u >= prm.u_min, self.u <= prm.u_max, self.eps >= 0]
        self.torque = prm.theta1 * (prm.theta2 * self.u - prm.theta3 * x[1, d : d + n])
        cons += [
            self.torque <= prm.t_max * (1 + self.eps),
            self.torque >= -prm.t_max * (1 + self.eps),
        ]
        cost = (
            prm.q * cp.sum_squares(x[0, d + 1 :] - self.ref)
            + prm.r * cp.sum_squares(du)
            + prm.slack_weight * (cp.square(self.eps) + self.eps)
        )
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def solve(self, inp: ControlInput) -> tuple[np.ndarray, float, np.ndarray]:
        """Optimal u sequence (V), ε (units of t_max) and predicted torques."""
        self.x0.value = np.array([inp.position_mm, inp.velocity_mm_s])
        if self.d:
            self.pending.value = np.asarray(inp.pending_v)
        self.u_prev.value = inp.u_prev_v
        self.ref.value = np.asarray(inp.reference_mm)
        self.problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        assert self.problem.status == cp.OPTIMAL
        return self.u.value, float(self.eps.value), self.torque.value


@pytest.mark.parametrize("d", [3, 0])
def test_first_move_matches_sparse_cvxpy_formulation(base, model, zoh, d):
    if d == 3:
        assert base.delay_samples == 3  # the profile's delay
    prm = dataclasses.replace(base, delay_samples=d)
    ref_qp = _SparseReference(prm, *zoh)
    ctrl = MpcController(prm, model)
    inputs = _random_inputs(np.random.default_rng(100 + d), d, prm.horizon, 24)
    diffs, bound_active, torque_active, slack_active = [], 0, 0, 0
    for inp in inputs:
        out = ctrl.step(inp)
        u, eps, torque = ref_qp.solve(inp)
        assert out.solver_ok
        diffs.append(abs(out.u_v - u[0]))
        assert out.slack == pytest.approx(eps * prm.t_max, rel=1e-5, abs=1e-3)
        assert out.soft or eps < 1e-6
        bound_active += bool(np.any(np.abs(np.abs(u) - prm.u_max) < 1e-6))
        torque_active += bool(np.any(np.abs(torque) > prm.t_max * (1 - 1e-6)))
        slack_active += eps > 1e-6
    assert max(diffs) < FIRST_MOVE_TOL_CVXPY_V
    assert bound_active >= 6 and torque_active >= 6 and slack_active >= 3


def _simulated_outputs(ad, bd, x, pending, u_seq) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    for u in pending:
        x = ad @ x + bd * u
    ys = []
    for u in u_seq:
        x = ad @ x + bd * u
        ys.append(x[0])
    return np.array(ys)


def _unconstrained_first_move(prm: MpcParams, ad, bd, inp: ControlInput) -> float:
    """Normal equations on step responses: min q |y_free + Θ Δu - ref|^2 + r |Δu|^2."""
    n, d = prm.horizon, prm.delay_samples
    x0 = [inp.position_mm, inp.velocity_mm_s]
    y_free = _simulated_outputs(ad, bd, x0, inp.pending_v, np.full(n, inp.u_prev_v))
    theta = np.column_stack(
        [
            _simulated_outputs(ad, bd, np.zeros(2), np.zeros(d), (np.arange(n) >= j) * 1.0)
            for j in range(n)
        ]
    )
    hess = prm.q * theta.T @ theta + prm.r * np.eye(n)
    du = np.linalg.solve(hess, prm.q * theta.T @ (inp.reference_mm - y_free))
    return inp.u_prev_v + du[0]


@pytest.mark.parametrize("d", [3, 0])
def test_unconstrained_first_move_matches_closed_form(base, model, zoh, d):
    prm = dataclasses.replace(base, delay_samples=d, u_min=-1e3, u_max=1e3, t_max=1e9)
    ctrl = MpcController(prm, model)
    rng = np.random.default_rng(200 + d)
    diffs = []
    for inp in _random_inputs(rng, d, prm.horizon, 24):
        out = ctrl.step(inp)
        assert out.solver_ok and out.slack == 0.0
        diffs.append(abs(out.u_v - _unconstrained_first_move(prm, *zoh, inp)))
    assert max(diffs) < FIRST_MOVE_TOL_CLOSED_FORM_V


def _daqp_solution(prm: MpcParams, model, inp: ControlInput) -> np.ndarray:
    """The soft QP (the specified problem) from build_qp, solved exactly by DAQP."""
    qp = build_qp(prm, model, soft=True)
    q, lo, hi = qp.vectors(tick_vector(inp))
    a = qp.constraints
    up, low = np.isfinite(hi), np.isfinite(lo)
    g = np.vstack([a[up], -a[low]])
    h = np.concatenate([hi[up], -lo[low]])
    z = qpsolvers.solve_qp(qp.hessian, q, g, h, solver="daqp", primal_tol=1e-12)
    assert z is not None
    return z


@pytest.mark.parametrize(("d", "slack_weight"), [(3, 1e4), (0, 1e4), (3, 1.0)])
def test_first_move_matches_daqp_on_condensed_matrices(base, model, d, slack_weight):
    # slack_weight = 1 makes the hard QP's torque multipliers exceed w: the soft QP decides.
    prm = dataclasses.replace(base, delay_samples=d, slack_weight=slack_weight)
    ctrl = MpcController(prm, model)
    diffs, soft = [], 0
    for inp in _random_inputs(np.random.default_rng(300 + d), d, prm.horizon, 40):
        out = ctrl.step(inp)
        z = _daqp_solution(prm, model, inp)
        diffs.append(abs(out.u_v - np.clip(inp.u_prev_v + z[0], prm.u_min, prm.u_max)))
        assert out.slack == pytest.approx(max(z[-1], 0.0) * prm.t_max, rel=1e-5, abs=1e-3)
        soft += out.soft
    assert max(diffs) < FIRST_MOVE_TOL_DAQP_V
    assert np.median(diffs) < 1e-7  # typical accuracy: DAQP resolves it to ~1e-12
    assert soft >= (20 if slack_weight < 10 else 5)


def _reference_signal(sines, step, n_ticks: int, ts: float) -> np.ndarray:
    t = np.arange(n_ticks) * ts
    ref = np.zeros(n_ticks)
    for amp, period, phase in sines:
        ref += amp * np.sin(2 * np.pi * t / period + phase)
    if step is not None:
        ref += np.where(np.arange(n_ticks) >= step[0], step[1], 0.0)
    peak = np.max(np.abs(ref))
    return ref * (30.0 / peak) if peak > 30.0 else ref


def _closed_loop(ctrl: MpcController, a, b, ref: np.ndarray, ticks: int):
    """Run the delayed linear plant; yield (output, torque of that command when it acts)."""
    prm = ctrl.params
    d, n = prm.delay_samples, prm.horizon
    x, pending, u_prev = np.zeros(2), [0.0] * d, 0.0
    issued: list[MpcOutput] = []
    for k in range(ticks):
        out = ctrl.step(_input(x, pending, u_prev, ref[k + d + 1 : k + d + 1 + n]))
        issued.append(out)
        pending.append(out.u_v)
        acting = pending.pop(0)  # u(k-d), acting during [k, k+1)
        if k >= d:
            torque = prm.theta1 * (prm.theta2 * acting - prm.theta3 * x[1])
            yield issued[k - d], torque, x[0] - ref[k]
        x = a @ x + b * acting
        u_prev = out.u_v


_sine = st.tuples(st.floats(0.0, 15.0), st.floats(1.0, 8.0), st.floats(0.0, 2 * math.pi))


@settings(max_examples=50, deadline=None)
@given(
    q=st.floats(0.01, 100.0),
    r=st.floats(0.01, 100.0),
    t_max=st.floats(50.0, 400.0),
    sines=st.lists(_sine, min_size=0, max_size=3),
    step=st.none() | st.tuples(st.integers(0, 150), st.floats(-30.0, 30.0)),
)
def test_closed_loop_respects_bounds_and_torque(base, model, q, r, t_max, sines, step):
    prm = dataclasses.replace(base, q=q, r=r, t_max=t_max)
    ctrl = MpcController(prm, model)
    ticks = 150
    ref = _reference_signal(sines, step, ticks + prm.delay_samples + prm.horizon + 1, prm.ts_s)
    tol = TORQUE_TOL_FRACTION * t_max
    for out, torque, _ in _closed_loop(ctrl, model.a, model.b, ref, ticks):
        assert out.solver_ok
        assert prm.u_min <= out.u_v <= prm.u_max
        if out.slack == 0.0:
            assert abs(torque) <= t_max + tol


def test_perfect_prediction_tracks_breathing_sinusoid(base, model):
    ctrl = MpcController(base, model)
    ticks = 1500  # 30 s
    t = np.arange(ticks + 20) * base.ts_s
    ref = 6.0 * np.sin(2 * np.pi * t / 6.2)  # 12 mm peak to peak, 6.2 s
    errors = [e for _, _, e in _closed_loop(ctrl, model.a, model.b, ref, ticks)]
    steady = np.array(errors[-620:])  # the last two periods
    assert np.sqrt(np.mean(steady**2)) < 0.05


# Problems for the failure tests: from a cold start (as after every failure) OSQP solves
# `easy` in 25 iterations and `hard` (the couch moving fast the wrong way) in 100.
def _easy(n: int, d: int) -> ControlInput:
    return _input((0.0, 0.0), np.zeros(d), 0.0, np.linspace(0.1, 1.0, n))


def _hard(n: int, d: int) -> ControlInput:
    return _input((0.0, 100.0), np.full(d, -2.0), -2.0, np.full(n, -30.0))


def test_solver_failure_uses_shifted_plan_then_exhausts_then_recovers(base, model):
    prm = dataclasses.replace(base, max_iter=50)
    n, d, cover = prm.horizon, prm.delay_samples, prm.max_fallback_ticks
    ctrl = MpcController(prm, model)
    first = ctrl.step(_easy(n, d))
    assert first.solver_ok and not first.fallback and first.iterations < prm.max_iter
    plan = ctrl.plan.copy()
    assert first.u_v == plan[0] and np.all(np.diff(plan[: cover + 2]) > 1e-2)  # distinct

    for j in range(1, cover + 1):
        out = ctrl.step(_hard(n, d))
        assert out.iterations == prm.max_iter  # OSQP really ran out of iterations
        assert (out.solver_ok, out.fallback, out.exhausted) == (False, True, False)
        assert out.u_v == plan[j]
    np.testing.assert_array_equal(ctrl.plan, plan)

    for _ in range(2):
        out = ctrl.step(_hard(n, d))
        assert (out.solver_ok, out.fallback, out.exhausted) == (False, False, True)
        assert out.u_v == 0.0

    again = ctrl.step(_easy(n, d))  # cold start after failure: same as the first tick
    assert again == first
    out = ctrl.step(_hard(n, d))
    assert (out.solver_ok, out.fallback, out.u_v) == (False, True, plan[1])


def test_fallback_holds_last_plan_entry_past_the_horizon(base, model):
    prm = dataclasses.replace(base, horizon=3)
    ctrl = MpcController(prm, model)
    assert ctrl.step(_easy(3, prm.delay_samples)).solver_ok
    plan = ctrl.plan.copy()
    bad = _input((0.0, 0.0), np.zeros(prm.delay_samples), 0.0, [0.0, np.nan, 0.0])
    used = [ctrl.step(bad).u_v for _ in range(5)]
    assert used == [plan[1], plan[2], plan[2], plan[2], plan[2]]


def test_failure_without_a_plan_exhausts_at_once(base, model):
    ctrl = MpcController(dataclasses.replace(base, max_iter=10), model)
    out = ctrl.step(_easy(base.horizon, base.delay_samples))
    assert (out.solver_ok, out.fallback, out.exhausted, out.u_v) == (False, False, True, 0.0)
    assert np.all(np.isnan(ctrl.plan))


def test_non_finite_input_is_a_failed_tick_without_a_solve(base, model):
    ctrl = MpcController(base, model)
    n, d = base.horizon, base.delay_samples
    ctrl.step(_easy(n, d))
    nan_velocity = _input((0.0, np.nan), np.zeros(d), 0.0, np.zeros(n))
    out = ctrl.step(nan_velocity)
    assert (out.solver_ok, out.fallback, out.iterations) == (False, True, 0)
    assert out.u_v == ctrl.plan[1]


def test_reset_reproduces_a_fresh_controller(base, model):
    n, d = base.horizon, base.delay_samples
    inputs = _random_inputs(np.random.default_rng(5), d, n, 8)
    fresh = MpcController(base, model)
    expected = [fresh.step(inp) for inp in inputs[:3]]
    used = MpcController(base, model)
    for inp in inputs:
        used.step(inp)
    used.reset()
    assert np.all(np.isnan(used.plan))
    assert [used.step(inp) for inp in inputs[:3]] == expected


def test_plan_is_read_only_and_starts_with_the_command(base, model):
    ctrl = MpcController(base, model)
    out = ctrl.step(_easy(base.horizon, base.delay_samples))
    assert ctrl.plan.shape == (base.horizon,) and ctrl.plan[0] == out.u_v
    with pytest.raises(ValueError):
        ctrl.plan[0] = 1.0


def _lp_feasible(prm: MpcParams, model, v_start: float) -> bool:
    """Whether some u in the bounds meets |T| <= t_max for N steps from v(k+d): an LP."""
    n, a22, b2 = prm.horizon, model.a[1, 1], model.b[1]
    # v(k+d+i) = a22^i v_start + Σ_{j<i} a22^(i-1-j) b2 u_j
    gv = np.array([[a22 ** (i - 1 - j) * b2 if j < i else 0.0 for j in range(n)] for i in range(n)])
    fv = a22 ** np.arange(n) * v_start
    torque = prm.theta1 * (prm.theta2 * np.eye(n) - prm.theta3 * gv)
    offset = -prm.theta1 * prm.theta3 * fv
    res = linprog(
        np.zeros(n),
        A_ub=np.vstack([torque, -torque]),
        b_ub=np.concatenate([prm.t_max - offset, prm.t_max + offset]),
        bounds=[(prm.u_min, prm.u_max)] * n,
        method="highs",
    )
    return res.status == 0


@pytest.mark.parametrize("t_max", [250.0, 40.0])
def test_torque_reach_agrees_with_linear_programme(base, model, t_max):
    prm = dataclasses.replace(base, t_max=t_max)
    reach = TorqueReach.from_params(prm, model, margin=0.0)
    verdicts = []
    for v in np.linspace(-150.0, 150.0, 121):
        verdicts.append(reach.feasible(v))
        assert verdicts[-1] == _lp_feasible(prm, model, v), v
    assert any(verdicts) and not all(verdicts)


def test_from_profile(profile, base):
    assert (base.horizon, base.delay_samples) == (10, 3)
    assert (base.u_min, base.u_max) == (-2.0, 2.0)
    assert (base.q, base.r, base.ts_s) == (1.0, 10.0, 0.02)
    assert (base.theta1, base.theta2, base.theta3, base.t_max) == (9.025, 20.0, 1.0, 250.0)


@pytest.mark.parametrize(
    "change",
    [
        {"horizon": 1},
        {"horizon": 10.0},
        {"q": -1.0},
        {"r": 0.0},
        {"u_min": 0.5},
        {"u_max": -0.5},
        {"delay_samples": -1},
        {"t_max": 0.0},
        {"eps": float("nan")},
        {"max_iter": 0},
    ],
)
def test_invalid_params_are_refused(base, change):
    with pytest.raises(MpcParamsError, match=next(iter(change))):
        dataclasses.replace(base, **change)


def test_wrong_lengths_and_sample_time_are_refused(base, model):
    ctrl = MpcController(base, model)
    with pytest.raises(ValueError, match="pending"):
        ctrl.step(_input((0.0, 0.0), np.zeros(2), 0.0, np.zeros(base.horizon)))
    with pytest.raises(MpcParamsError, match="ts_s"):
        MpcController(dataclasses.replace(base, ts_s=0.01), model)
