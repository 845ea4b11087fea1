"""Closed-loop checks of the whole chain, including the honesty check that the simulator is
not too easy (the paper measured 0.81-1.03 mm in the normal zones on the real couch)."""

import numpy as np
import pytest
from variants import without_dead_zone_inverse

from control_core.predictors import make_bank
from control_core.profile import with_changes
from control_core.signals.scenarios import builtin_scenario
from control_core.simulation import run_simulation, zone_metrics
from server.profiles import load_profile


def simulate(
    controller="mpc",
    predictor="cv-kalman",
    scenario="paper-sinusoid",
    duration=None,
    profile=None,
    seed=0,
    **setup_changes,
):
    profile = profile or load_profile()
    tuning = with_changes(profile.tuning, "test", controller=controller, predictor=predictor)
    setup = with_changes(profile.simulation, "test", **setup_changes)
    trajectory = builtin_scenario(scenario, profile.ts_s, seed=seed)
    if duration:
        trajectory = trajectory.truncated(duration)
    return run_simulation(trajectory, profile, tuning, setup, seed=seed)


@pytest.fixture(scope="module")
def paper_mpc():
    run = simulate()
    return run, {z["name"]: z for z in zone_metrics(run)}


def test_normal_zones_are_as_hard_as_on_the_real_couch(paper_mpc):
    _, zones = paper_mpc
    normal = [z for name, z in zones.items() if name.startswith("normal")]
    assert len(normal) == 3
    for zone in normal:
        for axis in ("long", "vert"):
            assert 0.5 <= zone["axes"][axis]["rmse_mm"] <= 1.6, (zone["name"], axis)


def test_marker_loss_zone_is_worse_than_every_normal_zone(paper_mpc):
    _, zones = paper_mpc
    for axis in ("long", "vert"):
        worst_normal = max(
            z["axes"][axis]["rmse_mm"] for n, z in zones.items() if n.startswith("normal")
        )
        assert zones["marker-loss"]["axes"][axis]["rmse_mm"] > worst_normal


def test_off_zone_leaves_the_whole_motion(paper_mpc):
    run, zones = paper_mpc
    t = run.trajectory.t_s
    off = (t >= 105.0) & (t < 130)  # after the couch has come to rest (9 time constants)
    assert np.abs(run.velocity_mm_s[off]).max() < 0.05
    for i in range(len(run.axes)):
        err, tgt = run.error_mm[off, i], run.target_mm[off, i]
        assert np.std(err) == pytest.approx(np.std(tgt), rel=0.02)
    assert not run.compensating[off].any()


def test_no_controller_equals_uncompensated():
    run = simulate(controller="none", duration=60)
    for i in range(len(run.axes)):
        rmse = np.sqrt(np.mean(run.error_mm[:, i] ** 2))
        uncompensated = np.sqrt(np.mean(run.target_mm[:, i] ** 2))
        assert rmse == pytest.approx(uncompensated, rel=0.02)
    assert np.abs(run.couch_mm).max() == 0.0


def test_mpc_never_violates_a_constraint_on_the_paper_trace(paper_mpc):
    run, _ = paper_mpc
    assert not run.violation.any()
    assert (run.drive_v >= -2.0).all() and (run.drive_v <= 2.0).all()


@pytest.mark.parametrize("plant", ["linear", "linear-dz", "friction", "nonlinear", "bilinear"])
def test_every_plant_is_compensated(plant):
    profile = load_profile()
    if plant == "linear":
        profile = without_dead_zone_inverse(profile)
    run = simulate(plant=plant, duration=40, profile=profile)
    settled = run.trajectory.t_s > 10
    rmse = np.sqrt(np.mean(run.error_mm[settled] ** 2, axis=0))
    uncompensated = np.sqrt(np.mean(run.target_mm[settled] ** 2, axis=0))
    assert (rmse < 0.5 * uncompensated).all(), (plant, rmse, uncompensated)


def test_research_interface_runs_around_five_volts():
    run = simulate(profile=load_profile("elekta-precise-research"), duration=30)
    assert (run.drive_v >= 3.0).all() and (run.drive_v <= 7.0).all()
    assert abs(np.median(run.drive_v) - 5.0) < 0.5
    settled = run.trajectory.t_s > 10
    assert np.sqrt(np.mean(run.error_mm[settled] ** 2)) < 1.6


def test_same_seed_same_run_and_different_seed_different_noise():
    a, b, c = simulate(duration=10), simulate(duration=10), simulate(duration=10, seed=1)
    np.testing.assert_array_equal(a.error_mm, b.error_mm)
    assert np.abs(a.measured_mm - c.measured_mm).max() > 0.001


def test_joint_ridge_cuts_the_small_axis_residual_in_closed_loop():
    """The chain feeds ridge-3d's shared model every frame (no RuntimeError), and lat, the
    small axis, borrows long's shape: less residual than with the one-axis ridge."""
    ratios = {}
    for predictor in ("ridge", "ridge-3d"):
        run = simulate(predictor=predictor, scenario="breath-slow-deep", duration=90.0, seed=2)
        errors, targets = run.error_mm[2500:], run.target_mm[2500:]
        ratios[predictor] = np.sqrt(np.mean(errors**2, axis=0) / np.var(targets, axis=0))
    # lat is axis 0 of the three the corpus moves (measured: lat 0.47 -> 0.32, long 0.33 ->
    # 0.32, vert 0.37 -> 0.35 of the motion)
    assert ratios["ridge-3d"][0] < 0.9 * ratios["ridge"][0], ratios
    assert (ratios["ridge-3d"] < 1.1 * ratios["ridge"]).all(), ratios


def test_a_bank_given_to_the_simulation_is_the_one_the_chain_runs():
    """``run_simulation(bank=...)`` (bench/control_floor.py's true future) replaces the
    tuning's predictors: ridge's own bank gives the same run, another bank another run."""
    profile = load_profile()
    tuning = with_changes(profile.tuning, "test", predictor="ridge")
    tuned = profile.model_copy(update={"tuning": tuning})
    trajectory = builtin_scenario("breath-regular", profile.ts_s).truncated(20.0)
    n = len(trajectory.moving_axes)

    def run(bank=None):
        return run_simulation(trajectory, profile, tuning, profile.simulation, 0, bank)

    own, given = run(), run(make_bank("ridge", tuned, n))
    np.testing.assert_array_equal(given.error_mm, own.error_mm)
    other = run(make_bank("cv-kalman", tuned, n))
    assert np.abs(other.error_mm - own.error_mm).max() > 0.1
