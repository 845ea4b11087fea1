"""Benchmark: what the couch loop leaves with a perfect prediction (the control floor).

Every corpus trace (seeds 0 and 1) runs in closed loop as in ``bench/closed_loop.py``
(default profile, plant and simulated delays), but each axis' predictor forecasts the true
target (no tracker noise, no error). The residual left is the controller's, the
reliability rule's learning at the start, the blend into compensation and the stops while
the marker is lost for longer than ``model.marker_hold_s``: the part of the corpus goal
(residual <= 0.4 x uncompensated) that no predictor can win back. Columns: the residual
RMSE of the whole run and of the part after its first 20 s (learning, engaging and
settling), both over the whole run's uncompensated RMSE, worst axis. Then paper-sinusoid
per normal zone, the same perfect prediction beside a lower bound that holds for any
prediction and controller in the zones that start with the couch at rest.
Run: .venv/bin/python bench/control_floor.py [--seeds 0 1]
"""

from __future__ import annotations

import argparse

import numpy as np

from control_core.chain import timing
from control_core.predictors import PredictorBank
from control_core.profile import AXES, Profile
from control_core.signals.breathing import CORPUS
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import SimulationRun, run_metrics, run_simulation, zone_metrics
from server.profiles import load_profile

SETTLED_S = 20.0
"""Start (s) of the second column: after learning, engaging and the predictors' warm-up."""


class TrueFuture:
    """A predictor that knows the target: the sample it is fed is ``truth[k - delay]``
    at its k-th update, and it forecasts ``truth`` itself (mm), leads after that sample."""

    def __init__(self, truth_mm: np.ndarray, tracker_delay: int) -> None:
        self._truth = truth_mm
        self._delay = tracker_delay
        self.reset()

    def reset(self) -> None:
        """Back to before the first sample."""
        self._updates = 0

    def update(self, z_mm: float | None) -> None:
        """Count the tick; the sample itself is not needed."""
        self._updates += 1

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """The true target (mm) ``leads`` samples after the latest sample."""
        index = self._updates - 1 - self._delay + np.asarray(leads)
        return self._truth[np.clip(index, 0, len(self._truth) - 1)]

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples)."""
        return float(self.forecast(np.array([lead]))[0])

    @property
    def ready(self) -> bool:
        """True after the first update."""
        return self._updates > 0


def perfect_run(trace: str, seed: int) -> SimulationRun:
    """``trace`` in closed loop as in ``bench/closed_loop.py``, each axis predicted by
    :class:`TrueFuture`."""
    profile = load_profile()
    trajectory = builtin_scenario(trace, profile.ts_s, seed=seed)
    delay = profile.samples(profile.simulation.tracker_delay_s)
    truths = [trajectory.target_mm[:, AXES.index(a)] for a in trajectory.moving_axes]
    bank = PredictorBank(tuple(TrueFuture(truth, delay) for truth in truths))
    return run_simulation(trajectory, profile, profile.tuning, profile.simulation, seed, bank)


def floor_ratios(trace: str, seed: int) -> tuple[float, float]:
    """Worst-axis residual RMSE of the whole run and of the part after SETTLED_S, each over
    the whole run's uncompensated RMSE."""
    run = perfect_run(trace, seed)
    whole = run_metrics(run)
    settled = run_metrics(run, run.trajectory.t_s >= SETTLED_S)
    return tuple(
        max(m[a]["rmse_mm"] / whole[a]["uncompensated_rmse_mm"] for a in m)
        for m in (whole, settled)
    )


def reach_mm(after_s: np.ndarray, v_max_mm_s: float, tau_s: float) -> np.ndarray:
    """Farthest a couch at rest can travel in ``after_s`` (s) once it may move: at full
    speed ``v_max_mm_s`` through its first-order velocity lag ``tau_s`` (mm)."""
    s = np.maximum(after_s, 0.0)
    return v_max_mm_s * (s - tau_s * (1.0 - np.exp(-s / tau_s)))


def bound_mm(
    run: SimulationRun, axis: int, inside: np.ndarray, move_s: float, profile: Profile
) -> float:
    """A lower bound on the residual RMSE (mm) over the ticks ``inside`` a zone for any
    prediction and any controller, when the couch rests where it was at the zone's start and
    cannot move before ``move_s`` (s): from then on it closes the gap at most as fast as full
    speed through its velocity lag allows (the torque limits would only slow it more)."""
    start = int(np.argmax(inside))
    gap = np.abs(run.target_mm[inside, axis] + run.couch_mm[max(start - 1, 0), axis])
    reach = reach_mm(
        run.trajectory.t_s[inside] - move_s,
        profile.interface.max_velocity_mm_s,
        profile.plant.time_constant_s,
    )
    return float(np.sqrt(np.mean(np.maximum(gap - reach, 0.0) ** 2)))


def sinusoid_floor() -> None:
    """paper-sinusoid per normal zone: the residual with a perfect prediction, and the
    bound of :func:`bound_mm` where the zone starts with the couch at rest. In normal-1 the
    couch cannot move before a first forecast has been checked against a sample (first
    sample + the compensated lead) and the command has passed the drive (+ the simulated
    drive delay and extra lag); in normal-3 compensation is switched on with the couch
    where it stopped in the ``off`` zone, and it cannot move before the drive delay."""
    profile = load_profile()
    run = perfect_run("paper-sinusoid", 0)
    sim = profile.simulation
    drive_s = sim.drive_delay_s + sim.extra_lag_s
    checked_s = sim.tracker_delay_s + sum(timing(profile, profile.tuning)) * profile.ts_s
    t = run.trajectory.t_s
    print("\npaper-sinusoid (seed 0), RMSE over the zone (mm): a perfect prediction, and the")
    print("lower bound for any chain where the zone starts with the couch at rest")
    print("| zone | axis | perfect prediction | couch at rest until (s into the zone) | bound |")
    print("| --- | --- | --- | --- | --- |")
    for zone in zone_metrics(run):
        if not zone["name"].startswith("normal"):
            continue
        inside = (t >= zone["t0"]) & (t < zone["t1"])
        start = int(np.argmax(inside))
        at_rest = start == 0 or not run.compensating[start - 1]
        move_s = checked_s + drive_s if start == 0 else zone["t0"] + drive_s
        for i, axis in enumerate(run.axes):
            perfect = zone["axes"][axis]["rmse_mm"]
            if at_rest:
                bound = bound_mm(run, i, inside, move_s, profile)
                cells = f"{move_s - zone['t0']:.2f} | {bound:.3f}"
            else:
                cells = "compensating already | —"
            print(f"| {zone['name']} | {axis} | {perfect:.3f} | {cells} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = parser.parse_args()
    print(f"| trace | seed | perfect prediction: whole run | after {SETTLED_S:.0f} s |")
    print("| --- | --- | --- | --- |")
    rows = []
    for trace in CORPUS:
        for seed in args.seeds:
            whole, settled = floor_ratios(trace, seed)
            rows.append((whole, settled))
            print(f"| {trace} | {seed} | {whole:.3f} | {settled:.3f} |", flush=True)
    whole, settled = np.array(rows).T
    print(
        f"\nmedian {np.median(whole):.3f} (whole), {np.median(settled):.3f} (after "
        f"{SETTLED_S:.0f} s); worst {whole.max():.3f}, {settled.max():.3f}"
    )
    sinusoid_floor()


if __name__ == "__main__":
    main()
