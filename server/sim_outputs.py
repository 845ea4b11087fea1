"""Files written by ``simulate --out DIR``: the per-tick log, the result, and plots like the
paper's figures 8 and 10 (reference, prediction, couch position, residual; control action)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from control_core.profile import AXES, Tuning  # noqa: E402
from control_core.simulation import SimulationRun  # noqa: E402
from server.log_format import AXIS_FIELDS, log_header  # noqa: E402


def log_table(run: SimulationRun) -> np.ndarray:
    """The run as rows of the log's columns; axes that were not simulated are zeros."""
    n = len(run.trajectory.t_s)
    per_axis = {
        "target_mm": run.target_mm,
        "couch_mm": run.couch_mm,
        "predicted_mm": run.predicted_mm,
        "error_mm": run.error_mm,
        "u_v": run.u_v,
        "drive_v": run.drive_v,
        "applied_v": run.drive_v,  # the simulated couch applies what it is sent
        "measured_mm": run.measured_mm,
        "reference_mm": run.reference_mm,
        "hold": run.hold,
    }
    columns = [
        run.trajectory.t_s,
        run.beam_on,
        run.compensating,
        run.target_seen,
        run.prediction_ok,
        run.fault,
    ]
    for axis in AXES:
        for field in AXIS_FIELDS:
            if axis in run.axes:
                columns.append(per_axis[field][:, run.axes.index(axis)])
            else:
                columns.append(np.zeros(n))
    return np.column_stack(columns).astype(float)


def write_log_csv(path: Path, run: SimulationRun) -> None:
    """One row per tick, the contract's columns."""
    header = ",".join(log_header())
    np.savetxt(path, log_table(run), delimiter=",", header=header, comments="", fmt="%.6g")


def _shade(ax: plt.Axes, t: np.ndarray, mask: np.ndarray, colour: str, label: str) -> None:
    """Shade the time spans where ``mask`` is true."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(
            t[a],
            t[min(b, len(t) - 1)],
            color=colour,
            alpha=0.15,
            lw=0,
            label=label if i == 0 else None,
        )


def plot_tracking(path: Path, run: SimulationRun, threshold_mm: float) -> None:
    """Per axis: reference (-target), prediction (negated), couch position, and residual error
    with the gating band and beam-on periods (negated as the paper's figure 11, so perfect
    compensation overlays the reference)."""
    t = run.trajectory.t_s
    fig, axes = plt.subplots(
        2 * len(run.axes), 1, figsize=(12, 3.2 * len(run.axes)), sharex=True, squeeze=False
    )
    for i, axis in enumerate(run.axes):
        top, bottom = axes[2 * i, 0], axes[2 * i + 1, 0]
        top.plot(t, -run.target_mm[:, i], "k", lw=1.0, label="reference (-target)")
        top.plot(
            t,
            -run.predicted_mm[:, i],
            ":",
            color="tab:orange",
            lw=1.0,
            label="prediction (negated)",
        )
        top.plot(t, run.couch_mm[:, i], "--", color="tab:blue", lw=1.0, label="couch position")
        _shade(top, t, ~run.target_seen, "tab:red", "marker lost")
        _shade(top, t, ~run.compensating, "grey", "not compensating")
        top.set_ylabel(f"{axis} [mm]")
        top.legend(loc="upper right", fontsize=7, ncol=5)
        bottom.plot(t, run.error_mm[:, i], color="tab:red", lw=0.8, label="residual error")
        bottom.axhspan(
            -threshold_mm,
            threshold_mm,
            color="tab:green",
            alpha=0.1,
            label=f"gating band +/-{threshold_mm:g} mm",
        )
        _shade(bottom, t, run.beam_on, "gold", "beam on")
        bottom.set_ylabel(f"{axis} error [mm]")
        bottom.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{run.trajectory.name}: tracking (plant {run.setup.plant})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_control(path: Path, run: SimulationRun) -> None:
    """Per axis: controller output u (linear domain) and the drive voltage sent."""
    t = run.trajectory.t_s
    fig, axes = plt.subplots(
        len(run.axes), 1, figsize=(12, 2.6 * len(run.axes)), sharex=True, squeeze=False
    )
    for i, axis in enumerate(run.axes):
        ax = axes[i, 0]
        ax.plot(t, run.drive_v[:, i], color="tab:grey", lw=0.6, label="drive voltage")
        ax.plot(t, run.u_v[:, i], color="tab:blue", lw=0.9, label="controller output u")
        ax.set_ylabel(f"{axis} [V]")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{run.trajectory.name}: control action")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_outputs(out_dir: Path, run: SimulationRun, result: dict, tuning: Tuning) -> None:
    """log.csv, result.json, tracking.png and control.png in ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_log_csv(out_dir / "log.csv", run)
    (out_dir / "result.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    plot_tracking(out_dir / "tracking.png", run, tuning.gating.threshold_mm)
    plot_control(out_dir / "control.png", run)
