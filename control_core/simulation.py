"""The offline closed loop: a trajectory, a simulated tracker and couch, and the chain.

The simulated loop adds what the real system has (paper 3.3.3): the tracker reports the
target ``tracker_delay_s`` late and with noise; a command reaches the couch
``drive_delay_s + extra_lag_s`` late, of which only the profile's ``model.drive_delay_s`` is
known to the controller. The couch is one of the plant models of ``control_core.plants``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from control_core.chain import CouchChain
from control_core.gating import GatingSummary, summarize_gating
from control_core.latency import LatencyEstimate
from control_core.metrics import axis_metrics
from control_core.plants import make_couch_model
from control_core.predictors import PredictorBank
from control_core.profile import AXES, Profile, Simulation, Tuning
from control_core.reliability import hold_code
from control_core.signals.trajectory import Trajectory


@dataclass(frozen=True)
class SimulationRun:
    """Everything recorded in one offline run, one row per tick, one column per axis.

    Attributes
    ----------
    trajectory : Trajectory
    axes : tuple of str
        The simulated (moving) axes, the columns of the 2-D arrays.
    setup : Simulation
        The simulated delays, noise and plant actually used.
    target_mm, couch_mm, measured_mm, predicted_mm, reference_mm, error_mm : ndarray (n, m)
        True target, true couch position, potentiometer reading, predicted target, couch
        reference, residual error (target + couch), all mm.
    u_v, drive_v : ndarray (n, m)
        Controller output (linear domain, V) and the drive voltage sent (absolute V).
    velocity_mm_s : ndarray (n, m)
        True couch velocity.
    violation : ndarray of bool (n, m)
    hold : ndarray of int (n, m)
        Why the reliability rule held each axis, as ``control_core.reliability.hold_code``
        (0 not held).
    beam_on, compensating, target_seen, prediction_ok, fault : ndarray of bool (n,)
        ``fault``: the chain latched a fault (a controller out of fallback, or an axis whose
        closed loop kept failing: ``CouchChain.unstable_axes``); compensation stays off.
    latency : dict
        Per axis at the end of the run: (latency compensated, s; online estimate).
    """

    trajectory: Trajectory
    axes: tuple[str, ...]
    setup: Simulation
    target_mm: np.ndarray
    couch_mm: np.ndarray
    measured_mm: np.ndarray
    predicted_mm: np.ndarray
    reference_mm: np.ndarray
    error_mm: np.ndarray
    u_v: np.ndarray
    drive_v: np.ndarray
    velocity_mm_s: np.ndarray
    violation: np.ndarray
    hold: np.ndarray
    beam_on: np.ndarray
    compensating: np.ndarray
    target_seen: np.ndarray
    prediction_ok: np.ndarray
    fault: np.ndarray
    latency: dict[str, tuple[float, LatencyEstimate]] = field(default_factory=dict)
    solver_failures: int = field(default=0)


def run_simulation(
    trajectory: Trajectory,
    profile: Profile,
    tuning: Tuning,
    setup: Simulation,
    seed: int = 0,
    bank: PredictorBank | None = None,
) -> SimulationRun:
    """Run the chain in closed loop over a whole trajectory.

    Parameters
    ----------
    trajectory : Trajectory
        Sampled at ``profile.ts_s``.
    profile, tuning
        The couch and the controller settings.
    setup : Simulation
        Plant model, delays and tracker noise of the simulated system.
    seed : int
        Seeds the tracker and potentiometer noise.
    bank : PredictorBank, optional
        The predictors of the moving axes, instead of ``tuning.predictor``'s.
    """
    if abs(trajectory.ts_s - profile.ts_s) > 1e-12:
        raise ValueError(f"trajectory sampled at {trajectory.ts_s} s, profile at {profile.ts_s} s")
    axes = trajectory.moving_axes or ("long",)
    columns = [AXES.index(a) for a in axes]
    target = trajectory.target_mm[:, columns]
    n, m = target.shape
    rng = np.random.default_rng(seed)
    plants = [make_couch_model(setup.plant, profile, axis, rng) for axis in axes]
    chain = CouchChain(profile, tuning, axes, bank)
    tracker_delay = profile.samples(setup.tracker_delay_s)
    drive_delay = profile.samples(setup.drive_delay_s + setup.extra_lag_s)
    tracker_noise = rng.normal(0.0, setup.tracker_noise_mm, size=(n, m))
    v_zero = profile.interface.v_zero
    in_flight = [np.full(m, v_zero)] * drive_delay

    rec = {
        name: np.zeros((n, m))
        for name in ("couch", "measured", "predicted", "reference", "u", "drive", "velocity")
    }
    violation = np.zeros((n, m), dtype=bool)
    hold = np.zeros((n, m), dtype=int)
    beam_on = np.zeros(n, dtype=bool)
    compensating = np.zeros(n, dtype=bool)
    seen = np.zeros(n, dtype=bool)
    prediction_ok = np.zeros(n, dtype=bool)
    fault = np.zeros(n, dtype=bool)
    failures = 0
    measured = np.array([p.read() for p in plants])
    for k in range(n):
        j = k - tracker_delay
        visible = j >= 0 and bool(trajectory.valid[j])
        sample = target[j] + tracker_noise[j] if visible else None
        out = chain.step(measured, sample, bool(trajectory.compensate[k]))
        drive = np.array([out.axes[a].drive_v for a in axes])
        rec["measured"][k] = measured
        rec["couch"][k] = [p.position_mm for p in plants]
        rec["velocity"][k] = [p.velocity_mm_s for p in plants]
        for i, axis in enumerate(axes):
            tick = out.axes[axis]
            rec["predicted"][k, i] = tick.predicted_mm
            rec["reference"][k, i] = tick.reference_mm
            rec["u"][k, i] = tick.u_v
            violation[k, i] = tick.violation
            hold[k, i] = hold_code(tick.hold_reason)
            failures += not tick.solver_ok
        rec["drive"][k] = drive
        beam_on[k], compensating[k], seen[k] = out.beam_on, out.compensating, visible
        prediction_ok[k] = out.prediction_ok
        fault[k] = chain.faulted or bool(chain.unstable_axes)
        in_flight.append(drive)
        acting = in_flight.pop(0)
        measured = np.array([p.step(float(v)) for p, v in zip(plants, acting, strict=True)])

    return SimulationRun(
        trajectory=trajectory,
        axes=axes,
        setup=setup,
        target_mm=target,
        couch_mm=rec["couch"],
        measured_mm=rec["measured"],
        predicted_mm=rec["predicted"],
        reference_mm=rec["reference"],
        error_mm=target + rec["couch"],
        u_v=rec["u"],
        drive_v=rec["drive"],
        velocity_mm_s=rec["velocity"],
        violation=violation,
        hold=hold,
        beam_on=beam_on,
        compensating=compensating,
        target_seen=seen,
        prediction_ok=prediction_ok,
        fault=fault,
        latency=chain.latency(),
        solver_failures=failures,
    )


def run_metrics(run: SimulationRun, mask: np.ndarray | None = None) -> dict[str, dict]:
    """Contract metrics per simulated axis, optionally restricted to a tick mask."""
    return {
        axis: axis_metrics(
            run.error_mm[:, i],
            run.target_mm[:, i],
            run.u_v[:, i],
            run.velocity_mm_s[:, i],
            run.violation[:, i],
            mask,
        )
        for i, axis in enumerate(run.axes)
    }


def zone_metrics(run: SimulationRun) -> list[dict]:
    """Per-zone metrics: ``[{"name", "t0", "t1", "axes": {...}}]``."""
    t = run.trajectory.t_s
    zones = []
    for zone in run.trajectory.zones:
        mask = (t >= zone.t0_s - 1e-9) & (t < zone.t1_s - 1e-9)
        if mask.any():
            zones.append(
                {
                    "name": zone.name,
                    "t0": zone.t0_s,
                    "t1": zone.t1_s,
                    "axes": run_metrics(run, mask),
                }
            )
    return zones


def gating_of(run: SimulationRun, tuning: Tuning) -> GatingSummary:
    """Beam statistics of the run."""
    return summarize_gating(run.beam_on, run.trajectory.ts_s, tuning.gating.short_period_s)
