"""Per-axis constrained model predictive controller (paper 2.6), solved with OSQP each tick.

Timing follows :mod:`control_core.controller`: at tick k the state x(k) = [y, v] is known,
the pending commands u(k-d) ... u(k-1) act during [k, k+d), and u(k) acts during
[k+d, k+d+1). The controller propagates x(k) through the pending commands to x(k+d) and
solves a condensed quadratic programme in z = [Δu(k), ..., Δu(k+N-1), ε] (H_u = H_p = N)::

    minimise   Σ_{i=0}^{N-1} q (y(k+d+1+i) - ref[i])^2 + r Δu(k+i)^2  +  w (ε^2 + ε)
    subject to u_min <= u(k+i) <= u_max                                        (hard)
               -t_max (1 + ε) <= θ1 (θ2 u(k+i) - θ3 v(k+d+i)) <= t_max (1 + ε)  (soft)
               ε >= 0

with u(k+i) = u(k-1) + Σ_{j<=i} Δu(k+j) and v(k+d+i) the predicted velocity when u(k+i)
starts acting. The torque limit is soft because it can be infeasible when the couch already
moves fast; the linear term makes the penalty exact when w exceeds the sum of the torque
rows' multipliers.

The slack ε is measured in units of t_max (dimensionless); :class:`MpcOutput` reports the
torque excess t_max ε. With the excess e = t_max ε this is the problem with
``-t_max - e <= T <= t_max + e`` and the penalty w (e^2 / t_max^2 + e / t_max). Penalising
e itself by w (e^2 + e) makes an active slack (e ~ 100 mm/s^2) cost ~1e8 against tracking
costs ~1e2; OSQP then failed every such problem.

Two OSQP instances solve this problem exactly, both set up once:

- the *hard* QP (no ε, torque rows hard), whenever the torque limit can be met from the
  predicted v(k+d) (an exact interval test, :class:`TorqueReach`) and its solution's torque
  multipliers sum to at most w, which are the conditions under which ε = 0 is optimal;
- the *soft* QP above otherwise.

The split matters: the slack's multiplier (w = 1e4 when ε = 0) is four orders above the
others, and in one QP it distorts OSQP's step-size adaptation and its relative stopping
criteria. Over 6000 closed-loop ticks with random q, r, t_max and references (eps = 1e-6),
the soft QP alone needed 1830 iterations at the 99th percentile and 12 solves failed at the
4000 limit; with the split: 175 at the 99th percentile, 1275 at most, no failure.

Every quantity that does not change between ticks is built once (:func:`build_qp`); a tick
is one interval test, one matrix-vector product, an OSQP ``update(q=, l=, u=)`` and a
warm-started solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import osqp
import scipy.sparse as sparse

from control_core.controller import ControlInput, ControlOutput
from control_core.linear_model import DiscreteAxisModel
from control_core.profile import Profile, Tuning

# An ε at or below this many times OSQP's eps is solver noise and reported as 0.
SLACK_NOISE_FACTOR = 10.0
# The hard QP is used only if the torque limit can be met with this fraction to spare, so
# that its feasible set never degenerates to a point.
TORQUE_MARGIN = 1e-3

_INTEGER_FIELDS = frozenset({"horizon", "delay_samples", "max_fallback_ticks", "max_iter"})


class MpcParamsError(ValueError):
    """An MPC parameter is out of range or inconsistent with the model."""


@dataclass(frozen=True)
class MpcParams:
    """Frozen, validated parameters of one axis' MPC.

    Attributes
    ----------
    ts_s : float > 0
        Sample time (s).
    horizon : int >= 2
        N, the control and prediction horizon in samples (H_u = H_p = N).
    q : float >= 0
        Weight on the squared tracking error (1/mm^2).
    r : float > 0
        Weight on the squared input increment (1/V^2).
    u_min, u_max : float
        Hard input bounds in the controller's domain (V), u_min < 0 < u_max.
    delay_samples : int >= 0
        d, the modelled drive delay (samples).
    theta1 : float > 0
        Torque constant (1/s).
    theta2 : float > 0
        Torque constant (mm/s per V).
    theta3 : float >= 0
        Torque constant (dimensionless, on velocity in mm/s).
    t_max : float > 0
        Torque limit, in the units of θ1 θ2 u (mm/s^2 for the shipped profiles).
    slack_weight : float > 0
        w, quadratic and linear penalty w (ε^2 + ε) on the torque-constraint slack ε, which
        is measured in units of t_max (see the module docstring).
    max_fallback_ticks : int >= 0
        Consecutive failed solves covered by the shifted previous plan.
    eps : float > 0
        OSQP ``eps_abs`` = ``eps_rel``. 1e-6: the first move then stays within 5e-6 V of
        the exact QP solution (DAQP) in the worst of 400 random constrained problems (median
        4e-9 V) and within 1e-8 V of the closed-form unconstrained optimum, 20 times inside
        the 1e-4 V and 1e-6 V of the cross-checks and 200 times below the drive's 1 mV
        command resolution. 1e-7 doubles the worst closed-loop iteration count (2750
        against 1275) for no physical gain.
    max_iter : int >= 1
        OSQP iteration limit; a solve that reaches it counts as failed.
    """

    ts_s: float
    horizon: int
    q: float
    r: float
    u_min: float
    u_max: float
    delay_samples: int
    theta1: float
    theta2: float
    theta3: float
    t_max: float
    slack_weight: float = 1e4
    max_fallback_ticks: int = 5
    eps: float = 1e-6
    max_iter: int = 4000

    def __post_init__(self) -> None:
        checks = (
            ("ts_s", self.ts_s > 0),
            ("horizon", self.horizon >= 2),
            ("q", self.q >= 0),
            ("r", self.r > 0),
            ("u_min", self.u_min < 0),
            ("u_max", self.u_max > 0),
            ("delay_samples", self.delay_samples >= 0),
            ("theta1", self.theta1 > 0),
            ("theta2", self.theta2 > 0),
            ("theta3", self.theta3 >= 0),
            ("t_max", self.t_max > 0),
            ("slack_weight", self.slack_weight > 0),
            ("max_fallback_ticks", self.max_fallback_ticks >= 0),
            ("eps", self.eps > 0),
            ("max_iter", self.max_iter >= 1),
        )
        for name, ok in checks:
            value = getattr(self, name)
            if name in _INTEGER_FIELDS and not isinstance(value, int):
                raise MpcParamsError(f"MpcParams.{name} = {value!r} must be an integer")
            if not (ok and math.isfinite(value)):
                raise MpcParamsError(f"MpcParams.{name} = {value!r} is out of range")

    @classmethod
    def from_profile(cls, profile: Profile, axis: str, tuning: Tuning) -> MpcParams:
        """Parameters of one axis from a profile and a tuning.

        Parameters
        ----------
        profile : Profile
            Supplies the sample time, input bounds, drive delay and torque constants.
        axis : {"lat", "long", "vert"}
        tuning : Tuning
            Supplies the horizon (s) and the axis' q and r.
        """
        ts = profile.ts_s
        weights = tuning.axes[axis]
        torque = profile.torque
        return cls(
            ts_s=ts,
            horizon=round(tuning.horizon_s / ts),
            q=weights.q,
            r=weights.r,
            u_min=profile.interface.rel_min,
            u_max=profile.interface.rel_max,
            delay_samples=round(profile.model.drive_delay_s / ts),
            theta1=torque.theta1,
            theta2=torque.theta2,
            theta3=torque.theta3,
            t_max=torque.t_max,
            max_iter=profile.solver.max_iter,
        )


@dataclass(frozen=True, slots=True)
class MpcOutput(ControlOutput):
    """A :class:`ControlOutput` with the MPC's diagnostics.

    Attributes
    ----------
    slack : float >= 0
        The torque-limit excess t_max ε of this tick's plan (units of t_max, mm/s^2 for the
        shipped profiles); 0 when the solve failed or ε is solver noise.
    soft : bool
        True when the soft QP was solved (the hard torque limit could not be met, or its
        multipliers exceeded w).
    iterations : int >= 0
        OSQP iterations of this tick (both QPs when both were solved); 0 without a solve.
    """

    slack: float = 0.0
    soft: bool = False
    iterations: int = 0


@dataclass(frozen=True)
class CondensedQp:
    """The tick-invariant data of one condensed QP, in OSQP's form.

    Per tick, with the tick vector p = [y(k), v(k), pending (d), u(k-1), ref (N)]
    (see :func:`tick_vector`) and t = ``maps @ p``::

        minimise 1/2 z' P z + (q_base + t[:n])' z   s.t.   l_base - t[n:] <= A z <= u_base - t[n:]

    Rows of A: input bounds (N), then torque / t_max: hard QP one two-sided row per step
    (N); soft QP upper rows (N), lower rows (N) and ε >= 0 (1).

    Attributes
    ----------
    hessian : ndarray, shape (n, n)
        P, symmetric positive definite; n = N (hard) or N + 1 (soft).
    constraints : ndarray, shape (m, n)
        A; m = 2 N (hard) or 3 N + 1 (soft).
    maps : ndarray, shape (n + m, d + N + 3)
        Tick vector to the linear cost term (first n rows) and to the bound offsets.
    q_base : ndarray, shape (n,)
    l_base, u_base : ndarray, shape (m,)
        Bounds for a zero tick vector; ±inf for one-sided rows.
    """

    hessian: np.ndarray
    constraints: np.ndarray
    maps: np.ndarray
    q_base: np.ndarray
    l_base: np.ndarray
    u_base: np.ndarray

    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.hessian.shape[0]

    def vectors(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tick's (q, l, u) for the tick vector p (new arrays)."""
        t = self.maps @ p
        n = self.n
        return self.q_base + t[:n], self.l_base - t[n:], self.u_base - t[n:]


def tick_vector(inp: ControlInput) -> np.ndarray:
    """p = [y (mm), v (mm/s), pending (V, oldest first), u(k-1) (V), reference (mm)]."""
    return np.concatenate(
        ([inp.position_mm, inp.velocity_mm_s], inp.pending_v, [inp.u_prev_v], inp.reference_mm)
    )


@dataclass(frozen=True)
class _Prediction:
    """Affine predictions in s = [y(k), v(k), pending (d), u(k-1)] and Δu, i = 0..N-1.

    y(k+d+1+i) = f_y s + g_y Δu, u(k+i) = f_u s + L Δu (L = ``lower``), the torque
    T(k+i) = f_t s + g_t Δu, and the free velocity response f_v s (v(k+d) = f_v[0] s).
    """

    f_y: np.ndarray
    g_y: np.ndarray
    f_v: np.ndarray
    f_u: np.ndarray
    lower: np.ndarray
    f_t: np.ndarray
    g_t: np.ndarray


def _state_prediction(
    a: np.ndarray, b: np.ndarray, n: int, d: int
) -> tuple[np.ndarray, np.ndarray]:
    """x(k+d+i) = ex[i] @ [x(k), pending] + eu[i] @ [u(k), ..., u(k+N-1)], i = 0..N.

    Returns
    -------
    ex : ndarray, shape (N + 1, 2, 2 + d)
    eu : ndarray, shape (N + 1, 2, N)
    """
    powers = [np.eye(2)]
    for _ in range(n + d):
        powers.append(a @ powers[-1])
    x_d = np.hstack([powers[d]] + [(powers[d - 1 - j] @ b)[:, None] for j in range(d)])
    ex = np.stack([powers[i] @ x_d for i in range(n + 1)])
    eu = np.zeros((n + 1, 2, n))
    for i in range(1, n + 1):
        for j in range(i):
            eu[i, :, j] = powers[i - 1 - j] @ b
    return ex, eu


def _predict(params: MpcParams, model: DiscreteAxisModel) -> _Prediction:
    """The condensed prediction matrices of the model over the horizon."""
    n, d = params.horizon, params.delay_samples
    ex, eu = _state_prediction(np.asarray(model.a), np.asarray(model.b), n, d)
    ones = np.ones((n, 1))
    lower = np.tril(np.ones((n, n)))
    ex_s = np.concatenate([ex, eu @ ones], axis=2)  # u_seq = 1 u(k-1) + L Δu
    eu_du = eu @ lower
    f_v, g_v = ex_s[:-1, 1, :], eu_du[:-1, 1, :]
    f_u = np.hstack([np.zeros((n, d + 2)), ones])
    th1, th2, th3 = params.theta1, params.theta2, params.theta3
    return _Prediction(
        f_y=ex_s[1:, 0, :],
        g_y=eu_du[1:, 0, :],
        f_v=f_v,
        f_u=f_u,
        lower=lower,
        f_t=th1 * (th2 * f_u - th3 * f_v),
        g_t=th1 * (th2 * lower - th3 * g_v),
    )


def build_qp(params: MpcParams, model: DiscreteAxisModel, soft: bool = True) -> CondensedQp:
    """Build a condensed QP's tick-invariant matrices.

    Parameters
    ----------
    params : MpcParams
    model : DiscreteAxisModel
        The ZOH model at ``params.ts_s``.
    soft : bool
        The soft QP (with ε, the problem of the module docstring) or the hard QP (without).
    """
    pr = _predict(params, model)
    n, ns, t_max = params.horizon, params.delay_samples + 3, params.t_max
    grad = 2.0 * params.q * pr.g_y.T
    hessian = 2.0 * (params.q * pr.g_y.T @ pr.g_y + params.r * np.eye(n))
    cost_map = np.hstack([grad @ pr.f_y, -grad])
    torque_rows, torque_map = pr.g_t / t_max, pr.f_t / t_max
    inf, one = np.full(n, np.inf), np.ones(n)
    u_min, u_max = np.full(n, params.u_min), np.full(n, params.u_max)
    if not soft:
        bound_map = np.vstack([pr.f_u, torque_map])
        return CondensedQp(
            hessian=hessian,
            constraints=np.vstack([pr.lower, torque_rows]),
            maps=np.vstack([cost_map, np.hstack([bound_map, np.zeros((2 * n, n))])]),
            q_base=np.zeros(n),
            l_base=np.concatenate([u_min, -one]),
            u_base=np.concatenate([u_max, one]),
        )
    w, col, zero = params.slack_weight, np.ones((n, 1)), np.zeros((n, 1))
    bound_map = np.vstack([pr.f_u, torque_map, torque_map, np.zeros((1, ns))])
    return CondensedQp(
        hessian=np.block([[hessian, zero], [zero.T, np.full((1, 1), 2.0 * w)]]),
        constraints=np.block(
            [
                [pr.lower, zero],
                [torque_rows, -col],
                [torque_rows, col],
                [zero.T, np.ones((1, 1))],
            ]
        ),
        maps=np.vstack(
            [
                np.vstack([cost_map, np.zeros((1, ns + n))]),
                np.hstack([bound_map, np.zeros((3 * n + 1, n))]),
            ]
        ),
        q_base=np.concatenate([np.zeros(n), [w]]),
        l_base=np.concatenate([u_min, -inf, -one, [0.0]]),
        u_base=np.concatenate([u_max, one, inf, [np.inf]]),
    )


@dataclass(frozen=True)
class TorqueReach:
    """Exact test whether u_min <= u <= u_max and |T| <= t_max can hold over the horizon.

    The velocity obeys v(j+1) = a22 v(j) + b2 u(j) (a22, b2 > 0). From a known v(k+d), the
    velocities reachable within the limits form an interval at every step; the limits can
    be met iff none of these intervals, cut to the velocities from which some admissible u
    meets the torque limit, is empty.

    Attributes
    ----------
    a22 : float > 0
    b2 : float > 0
        Velocity dynamics (mm/s per V per sample for b2).
    c : float > 0
        Allowed |θ2 u - θ3 v| (mm/s), t_max (1 - margin) / θ1.
    theta2, theta3 : float
    u_min, u_max : float
        Input bounds (V).
    horizon : int
    """

    a22: float
    b2: float
    c: float
    theta2: float
    theta3: float
    u_min: float
    u_max: float
    horizon: int

    @classmethod
    def from_params(
        cls, params: MpcParams, model: DiscreteAxisModel, margin: float = TORQUE_MARGIN
    ) -> TorqueReach:
        """Build the test for a model whose velocity does not depend on position."""
        a, b = np.asarray(model.a), np.asarray(model.b)
        if a[1, 0] != 0.0 or not (a[1, 1] > 0.0 and b[1] > 0.0):
            raise MpcParamsError("the model's velocity must follow v+ = a22 v + b2 u")
        return cls(
            a22=float(a[1, 1]),
            b2=float(b[1]),
            c=params.t_max * (1.0 - margin) / params.theta1,
            theta2=params.theta2,
            theta3=params.theta3,
            u_min=params.u_min,
            u_max=params.u_max,
            horizon=params.horizon,
        )

    def feasible(self, v_start_mm_s: float) -> bool:
        """Whether the limits can be met from v(k+d) = v_start_mm_s for N steps."""
        if self.theta3 == 0.0:
            return True  # u = 0 meets the torque limit whatever the velocity
        th2, th3, c = self.theta2, self.theta3, self.c
        v_min, v_max = (th2 * self.u_min - c) / th3, (th2 * self.u_max + c) / th3
        lo = hi = v_start_mm_s
        for _ in range(self.horizon):
            lo, hi = max(lo, v_min), min(hi, v_max)
            if lo > hi:
                return False
            u_lo = max(self.u_min, (th3 * lo - c) / th2)
            u_hi = min(self.u_max, (th3 * hi + c) / th2)
            lo, hi = self.a22 * lo + self.b2 * u_lo, self.a22 * hi + self.b2 * u_hi
        return True


class _OsqpQp:
    """One condensed QP, its OSQP instance (set up once) and its per-tick buffers."""

    def __init__(self, qp: CondensedQp, params: MpcParams) -> None:
        self.qp = qp
        m = qp.constraints.shape[0]
        self._t = np.zeros(qp.n + m)
        self._q = qp.q_base.copy()
        self._l = qp.l_base.copy()
        self._u = qp.u_base.copy()
        self._zero_x = np.zeros(qp.n)
        self._zero_y = np.zeros(m)
        self._solver = osqp.OSQP()
        self._solver.setup(
            sparse.triu(qp.hessian, format="csc"),
            qp.q_base,
            sparse.csc_matrix(qp.constraints),
            qp.l_base,
            qp.u_base,
            eps_abs=params.eps,
            eps_rel=params.eps,
            max_iter=params.max_iter,
            warm_starting=True,
            polishing=False,
            verbose=False,
        )
        self._rho0 = self._solver.settings.rho

    def solve(self, p: np.ndarray) -> SimpleNamespace:
        """Update the vectors for tick vector p, solve warm-started, return OSQP's result."""
        qp, n = self.qp, self.qp.n
        np.matmul(qp.maps, p, out=self._t)
        np.add(qp.q_base, self._t[:n], out=self._q)
        np.subtract(qp.l_base, self._t[n:], out=self._l)
        np.subtract(qp.u_base, self._t[n:], out=self._u)
        self._solver.update(q=self._q, l=self._l, u=self._u)
        return self._solver.solve(raise_error=False)

    def cold_start(self) -> None:
        """Zero the iterate and restore the initial step size (one small refactorisation)."""
        self._solver.warm_start(x=self._zero_x, y=self._zero_y)
        self._solver.update_settings(rho=self._rho0)


def _solved(result: SimpleNamespace) -> bool:
    return result.info.status_val == osqp.SolverStatus.OSQP_SOLVED


class MpcController:
    """Constrained MPC for one axis; implements :class:`control_core.controller.Controller`.

    Parameters
    ----------
    params : MpcParams
    model : DiscreteAxisModel
        The controller's ZOH model, sampled at ``params.ts_s``.

    Raises
    ------
    MpcParamsError
        If the model's sample time differs from ``params.ts_s``, or its velocity does not
        follow v+ = a22 v + b2 u with a22, b2 > 0 (the torque reachability test needs it).

    Notes
    -----
    Only ``OSQP_SOLVED`` is accepted. OSQP reports ``OSQP_SOLVED_INACCURATE`` only when it
    has used up ``max_iter`` and the residuals meet merely ten times the tolerance: the
    accuracy the tests establish would not hold, and running out of iterations is a sign of
    trouble, so it counts as a failure and the shifted plan covers the tick. After any
    failure both QPs start cold, so a bad iterate never seeds the next tick.
    """

    def __init__(self, params: MpcParams, model: DiscreteAxisModel) -> None:
        if not math.isclose(model.ts_s, params.ts_s, rel_tol=1e-9):
            raise MpcParamsError(
                f"model ts_s = {model.ts_s} differs from MpcParams.ts_s = {params.ts_s}"
            )
        self._params = params
        self._reach = TorqueReach.from_params(params, model)
        self._v_start = _predict(params, model).f_v[0]  # v(k+d) = f_v[0] @ s
        self._hard = _OsqpQp(build_qp(params, model, soft=False), params)
        self._soft = _OsqpQp(build_qp(params, model, soft=True), params)
        self._p = np.zeros(self._soft.qp.maps.shape[1])
        self._plan = np.full(params.horizon, np.nan)
        self._slack_noise = SLACK_NOISE_FACTOR * params.eps
        self._has_plan = False
        self._failures = 0

    @property
    def params(self) -> MpcParams:
        """The frozen parameters."""
        return self._params

    @property
    def plan(self) -> np.ndarray:
        """Last optimal inputs u(k) ... u(k+N-1) (V), a read-only copy; NaN before any.

        During a fallback it stays the plan of the last successful tick.
        """
        plan = self._plan.copy()
        plan.setflags(write=False)
        return plan

    def reset(self) -> None:
        """Forget the plan, the warm starts, OSQP's adapted step sizes and the failures."""
        self._plan.fill(np.nan)
        self._has_plan = False
        self._failures = 0
        self._hard.cold_start()
        self._soft.cold_start()

    def step(self, inp: ControlInput) -> MpcOutput:
        """Compute u(k) for one tick.

        Parameters
        ----------
        inp : ControlInput
            ``pending_v`` must have d entries and ``reference_mm`` N entries. A non-finite
            entry makes the tick a failed solve.

        Returns
        -------
        MpcOutput
            u(k) within [u_min, u_max] (V), the failure flags, the torque excess, which QP
            was solved and the iteration count.

        Raises
        ------
        ValueError
            If ``pending_v`` or ``reference_mm`` has the wrong length.
        """
        p = self._fill_tick_vector(inp)
        if not np.isfinite(p).all():
            return self._fail(iterations=0)
        iterations = 0
        n = self._params.horizon
        if self._reach.feasible(float(self._v_start @ p[: self._v_start.size])):
            result = self._hard.solve(p)
            iterations = result.info.iter
            if not _solved(result):
                return self._fail(iterations)
            if np.abs(result.y[n:]).sum() <= self._params.slack_weight:
                return self._accept(result.x, inp.u_prev_v, 0.0, False, iterations)
        result = self._soft.solve(p)
        iterations += result.info.iter
        if not _solved(result):
            return self._fail(iterations)
        return self._accept(result.x, inp.u_prev_v, float(result.x[n]), True, iterations)

    def _fill_tick_vector(self, inp: ControlInput) -> np.ndarray:
        d, n = self._params.delay_samples, self._params.horizon
        if len(inp.pending_v) != d or len(inp.reference_mm) != n:
            raise ValueError(
                f"need {d} pending commands and {n} reference samples, got "
                f"{len(inp.pending_v)} and {len(inp.reference_mm)}"
            )
        p = self._p
        p[0] = inp.position_mm
        p[1] = inp.velocity_mm_s
        p[2 : 2 + d] = inp.pending_v
        p[2 + d] = inp.u_prev_v
        p[3 + d :] = inp.reference_mm
        return p

    def _accept(
        self, z: np.ndarray, u_prev_v: float, eps: float, soft: bool, iterations: int
    ) -> MpcOutput:
        prm, plan = self._params, self._plan
        np.cumsum(z[: prm.horizon], out=plan)
        plan += u_prev_v
        np.clip(plan, prm.u_min, prm.u_max, out=plan)
        self._has_plan = True
        self._failures = 0
        slack = eps * prm.t_max if eps > self._slack_noise else 0.0
        return MpcOutput(u_v=float(plan[0]), slack=slack, soft=soft, iterations=iterations)

    def _fail(self, iterations: int) -> MpcOutput:
        self._hard.cold_start()
        self._soft.cold_start()
        self._failures += 1
        if not self._has_plan or self._failures > self._params.max_fallback_ticks:
            return MpcOutput(u_v=0.0, solver_ok=False, exhausted=True, iterations=iterations)
        shifted = self._plan[min(self._failures, self._params.horizon - 1)]
        return MpcOutput(u_v=float(shifted), solver_ok=False, fallback=True, iterations=iterations)
