"""Benchmark: what the couch loop leaves with a perfect prediction (the control floor).

Every corpus trace (seeds 0 and 1) runs in closed loop as in ``bench/closed_loop.py``
(default profile, plant and simulated delays), but each axis' predictor forecasts the true
target (no tracker noise, no error). The residual left is the controller's, the
reliability rule's learning at the start, the blend into compensation and the stops while
the marker is lost for longer than ``model.marker_hold_s``: the part of the corpus goal
(residual <= 0.4 x uncompensated) that no predictor can win back. Columns: the residual
RMSE of the whole run and of the part after its first 20 s (learning, engaging and
settling), both over the whole run's uncompensated RMSE, worst axis.
Run: .venv/bin/python bench/control_floor.py [--seeds 0 1]
"""

from __future__ import annotations

import argparse

import numpy as np

from control_core.predictors import PredictorBank
from control_core.profile import AXES
from control_core.signals.breathing import CORPUS
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_metrics, run_simulation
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


def floor_ratios(trace: str, seed: int) -> tuple[float, float]:
    """Worst-axis residual RMSE of the whole run and of the part after SETTLED_S, each over
    the whole run's uncompensated RMSE."""
    profile = load_profile()
    trajectory = builtin_scenario(trace, profile.ts_s, seed=seed)
    delay = profile.samples(profile.simulation.tracker_delay_s)
    truths = [trajectory.target_mm[:, AXES.index(a)] for a in trajectory.moving_axes]
    bank = PredictorBank(tuple(TrueFuture(truth, delay) for truth in truths))
    run = run_simulation(trajectory, profile, profile.tuning, profile.simulation, seed, bank)
    whole = run_metrics(run)
    settled = run_metrics(run, trajectory.t_s >= SETTLED_S)
    return tuple(
        max(m[a]["rmse_mm"] / whole[a]["uncompensated_rmse_mm"] for a in m)
        for m in (whole, settled)
    )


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


if __name__ == "__main__":
    main()
