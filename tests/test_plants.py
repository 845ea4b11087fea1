"""The simulated couch models against independent implementations (scipy, closed forms)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import dlsim, lsim

from control_core.plants import CouchModel, make_couch_model
from control_core.profile import PLANT_MODELS, ProfileError
from server.profiles import load_profile

CLINICAL = load_profile("elekta-precise-clinical")
RESEARCH = load_profile("elekta-precise-research")
DZ_MODELS = ("linear-dz", "friction", "nonlinear", "bilinear")
# not a real couch: exercises every profile number the models use
OTHER = CLINICAL.model_copy(
    update={
        "ts_s": 0.01,
        "interface": CLINICAL.interface.model_copy(
            update={"v_min": -3.0, "v_max": 2.5, "max_velocity_mm_s": 30.0}
        ),
        "plant": CLINICAL.plant.model_copy(update={"gain": 1.2, "time_constant_s": 0.3}),
    }
)
PROFILES = pytest.mark.parametrize(
    "profile", [CLINICAL, RESEARCH, OTHER], ids=["clinical", "research", "other"]
)


def variant(profile=CLINICAL, *, noise_v=0.0, range_mm=(-1000.0, 1000.0), **plant):
    """A copy of a profile: potentiometer noise, all axes' range, plant fields (bilinear=dict)."""
    if "bilinear" in plant:
        plant["bilinear"] = profile.plant.bilinear.model_copy(update=plant["bilinear"])
    return profile.model_copy(
        update={
            "potentiometer": profile.potentiometer.model_copy(update={"noise_v": noise_v}),
            "axes": {
                a: ax.model_copy(update={"range_mm": range_mm}) for a, ax in profile.axes.items()
            },
            "plant": profile.plant.model_copy(update=plant),
        }
    )


def couch(model, profile=CLINICAL, axis="long", seed=0):
    return make_couch_model(model, profile, axis, np.random.default_rng(seed))


def run(c, drives):
    """Step through absolute drives; positions, velocities and readings after each tick."""
    out = np.array([(c.step(d), c.position_mm, c.velocity_mm_s) for d in drives]).reshape(-1, 3)
    return out[:, 1], out[:, 2], out[:, 0]


def dead_zone(u, profile=CLINICAL):
    lo, hi = profile.plant.dead_zone_v
    u = np.asarray(u, dtype=float)
    return np.where(u > hi, u - hi, np.where(u < lo, u - lo, 0.0))


def commanded_velocity(model, u, profile=CLINICAL):
    """vc (mm/s) of the lag models for relative inputs u, from the profile's numbers."""
    i, p = profile.interface, profile.plant
    u = np.clip(u, i.rel_min, i.rel_max)
    if model == "linear":
        return i.max_velocity_mm_s / i.rel_max * u
    x = dead_zone(u, profile)
    if model == "linear-dz":
        return i.max_velocity_mm_s / (i.rel_max - p.dead_zone_v[1]) * x
    return p.gain * np.sign(x) * np.interp(np.abs(x), p.lut_v, p.lut_mm_s)


def lag_reference(vc, profile=CLINICAL, per_tick=10):
    """Position and velocity of 1/(s (T s + 1)) under vc held per tick, by scipy on a fine grid."""
    t = profile.plant.time_constant_s
    a = np.array([[0.0, 1.0], [0.0, -1.0 / t]])
    b = np.array([[0.0], [1.0 / t]])
    u = np.append(np.repeat(vc, per_tick), 0.0)
    grid = np.arange(len(u)) * profile.ts_s / per_tick
    _, _, x = lsim((a, b, np.eye(2), np.zeros((2, 1))), u, grid, interp=False)
    return x[per_tick::per_tick, 0], x[per_tick::per_tick, 1]


def steady_velocity(model, profile, drive_v, ticks=150):
    c = couch(model, profile)
    run(c, [drive_v] * ticks)
    return c.velocity_mm_s


def test_every_model_is_built_at_rest():
    for model in PLANT_MODELS:
        c = couch(model)
        assert isinstance(c, CouchModel)
        assert (c.position_mm, c.velocity_mm_s) == (0.0, 0.0)


def test_unknown_model_and_axis_are_refused():
    known = r"linear, linear-dz, friction, nonlinear, bilinear"
    with pytest.raises(ValueError, match=r"'warp'.*" + known):
        couch("warp")
    with pytest.raises(ValueError, match=r"'roll'.*lat, long, vert"):
        couch("linear", axis="roll")


def test_dead_zone_outside_the_interface_is_refused():
    with pytest.raises(ProfileError, match="dead_zone_v"):
        couch("linear-dz", variant(dead_zone_v=(-1.0, 2.0)))


def test_nan_drive_is_refused():
    c = couch("linear")
    c.step(1.0)
    y = c.position_mm
    with pytest.raises(ValueError, match="drive_v is NaN"):
        c.step(math.nan)
    assert c.position_mm == y
    assert c.step(1.0) > y


STEP = [1.8] * 30 + [-1.7] * 30 + [0.0] * 20
RAMP = list(np.linspace(-2.0, 2.0, 101))


@pytest.mark.parametrize("model", ["linear", "linear-dz", "nonlinear"])
@PROFILES
@pytest.mark.parametrize("u", [STEP, RAMP], ids=["step", "ramp"])
def test_lag_models_match_scipy(model, profile, u):
    prof = variant(profile)
    y, v, _ = run(couch(model, prof), [prof.interface.v_zero + x for x in u])
    y_ref, v_ref = lag_reference(commanded_velocity(model, np.array(u), prof), prof)
    assert np.max(np.abs(y)) > 1.0
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", DZ_MODELS)
@pytest.mark.parametrize("edge", [0, 1], ids=["lo", "hi"])
def test_dead_zone_edges(model, edge):
    prof = variant(bilinear={"eta01": 0.0})
    lo_hi = prof.plant.dead_zone_v
    sign = 1.0 if edge else -1.0
    inside = lo_hi[edge] - sign * 1e-9
    y, v, _ = run(couch(model, prof), [inside] * 100)
    assert np.all(y == 0.0)
    assert np.all(v == 0.0)
    y, _, _ = run(couch(model, prof), [lo_hi[edge] + sign * 1e-9] * 100)
    assert sign * y[-1] > 0.0
    delta = 0.05
    i, p = prof.interface, prof.plant
    k_friction = i.max_velocity_mm_s / (i.rel_max - p.coulomb_fraction * lo_hi[1])
    expected = {
        "linear-dz": i.max_velocity_mm_s / (i.rel_max - lo_hi[1]) * delta,
        "nonlinear": p.gain * 2.344,  # the table's entry at 0.05 V
        "bilinear": p.bilinear.b0 * delta / (1.0 + p.bilinear.a1) / prof.ts_s,
        # static friction: breakaway jumps to the velocity above the Coulomb threshold
        "friction": k_friction * ((1.0 - p.coulomb_fraction) * abs(lo_hi[edge]) + delta),
    }[model]
    v_out = steady_velocity(model, prof, lo_hi[edge] + sign * delta)
    assert v_out == pytest.approx(sign * expected, rel=1e-9)


@pytest.mark.parametrize("model", ["linear", *DZ_MODELS])
def test_asymmetric_dead_zone_drifts_under_a_symmetric_request(model):
    # paper figure 4: a +/-1.6 V request gives an upward drift because |lo| > hi
    prof = variant()
    periods, half = 4, 50
    u = ([1.6] * half + [-1.6] * half) * periods
    y, v, _ = run(couch(model, prof), u)
    first = 2 * half - 1  # end of the first period; from there on the motion is periodic
    drift = y[-1] - y[first]
    if model == "linear":
        assert abs(drift) < 1e-3
        return
    assert drift > 0.5 * (periods - 1)
    if model == "linear-dz":
        vc = commanded_velocity(model, np.array(u), prof)
        # exact for the lag: integral of v = integral of vc - T (v_end - v_start)
        assert drift == pytest.approx(
            np.sum(vc[first + 1 :]) * prof.ts_s - prof.plant.time_constant_s * (v[-1] - v[first]),
            abs=1e-9,
        )
        lo, hi = prof.plant.dead_zone_v
        k = prof.interface.max_velocity_mm_s / (prof.interface.rel_max - hi)
        assert drift == pytest.approx((periods - 1) * k * (-lo - hi) * half * prof.ts_s, abs=1e-3)


@pytest.mark.parametrize("rel_v", [1.4067, 1.6267, 1.9, 2.0, -1.4614, -1.86, -2.0, -5.0])
def test_nonlinear_steady_velocity_is_gain_times_lut(rel_v):
    prof = variant()
    x = dead_zone(max(rel_v, prof.interface.rel_min))
    expected = (
        prof.plant.gain * np.sign(x) * np.interp(abs(x), prof.plant.lut_v, prof.plant.lut_mm_s)
    )
    assert abs(expected) > 1.0
    assert steady_velocity("nonlinear", prof, rel_v) == pytest.approx(expected, rel=1e-9)


def test_nonlinear_lut_is_held_beyond_its_last_entry():
    prof = variant(lut_v=(0.0, 0.1, 0.3), lut_mm_s=(0.0, 5.0, 20.0))
    hi = prof.plant.dead_zone_v[1]
    assert steady_velocity("nonlinear", prof, hi + 0.5) == pytest.approx(
        prof.plant.gain * 20.0, rel=1e-9
    )
    assert steady_velocity("nonlinear", prof, hi + 0.2) == pytest.approx(
        prof.plant.gain * 12.5, rel=1e-9
    )


def negative_max_velocity(model, profile):
    """The steady velocity at interface.v_min that each model's definition implies."""
    i, p = profile.interface, profile.plant
    lo, hi = p.dead_zone_v
    cf = p.coulomb_fraction
    return {
        "linear": i.max_velocity_mm_s / i.rel_max * i.rel_min,
        "linear-dz": i.max_velocity_mm_s / (i.rel_max - hi) * (i.rel_min - lo),
        "nonlinear": -p.gain * np.interp(lo - i.rel_min, p.lut_v, p.lut_mm_s),
        "friction": i.max_velocity_mm_s / (i.rel_max - cf * hi) * (i.rel_min - cf * lo),
        "bilinear": p.bilinear.b0 * (i.rel_min - lo) / (1.0 + p.bilinear.a1) / profile.ts_s,
    }[model]


@pytest.mark.parametrize("model", PLANT_MODELS)
@pytest.mark.parametrize("profile", [CLINICAL, RESEARCH], ids=["clinical", "research"])
def test_velocity_at_the_interface_limits(model, profile):
    prof = variant(profile, bilinear={"eta01": 0.0})
    assert steady_velocity(model, prof, prof.interface.v_max) == pytest.approx(40.0, abs=0.01)
    v_neg = steady_velocity(model, prof, prof.interface.v_min)
    assert v_neg == pytest.approx(negative_max_velocity(model, prof), rel=1e-9)
    assert -40.0 - 1e-9 <= v_neg < -35.0


@pytest.mark.parametrize("profile", [CLINICAL, RESEARCH], ids=["clinical", "research"])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_bilinear_gain_depends_on_position(profile, direction):
    # quasi-static solution of the equation: y = b0 w / (1 + a1 - eta01 w), so the velocity
    # per volt is b0 (1 + a1) / (1 + a1 - eta01 w)^2 / Ts, w = integrated dead-zone output
    prof = variant(profile)
    bl = prof.plant.bilinear
    x = 0.1 * direction
    edge = prof.plant.dead_zone_v[1 if direction > 0 else 0]
    c = couch("bilinear", prof)
    ticks = 0
    while abs(c.position_mm) < 30.0:
        c.step(prof.interface.v_zero + edge + x)
        ticks += 1
    w = ticks * x
    den = 1.0 + bl.a1
    expected = bl.b0 * x * den / (den - bl.eta01 * w) ** 2 / prof.ts_s
    assert c.velocity_mm_s == pytest.approx(expected, rel=0.01)
    v_no_eta = bl.b0 * x / den / prof.ts_s
    assert abs(c.velocity_mm_s / v_no_eta - 1.0) > 0.03  # the product term is felt at 30 mm


@pytest.mark.parametrize("eta01", [0.0004, 0.003])
def test_bilinear_equation_term_by_term(eta01):
    prof = variant(bilinear={"eta01": eta01})
    a1, b0 = prof.plant.bilinear.a1, prof.plant.bilinear.b0
    drives = np.random.default_rng(7).uniform(-2.5, 2.5, 400)
    y_model, _, _ = run(couch("bilinear", prof), drives)
    y = np.concatenate([[0.0], y_model])  # y[k], k = 0 .. n
    u = dead_zone(np.clip(drives, -2.0, 2.0))  # u[k] acts from k to k + 1
    w = np.cumsum(u)
    x = y
    rhs = np.empty(len(drives))
    for k in range(1, len(drives) + 1):
        y2, w2, x2 = (y[k - 2], w[k - 2], x[k - 2]) if k >= 2 else (0.0, 0.0, 0.0)
        rhs[k - 1] = (
            -(a1 - 1.0) * y[k - 1]
            + a1 * y2
            + b0 * u[k - 1]
            + eta01 * w[k - 1] * x[k - 1]
            - eta01 * w2 * x2
        )
    np.testing.assert_allclose(y[1:], rhs, rtol=0, atol=1e-12)
    y_lin, _, _ = run(couch("bilinear", variant(bilinear={"eta01": 0.0})), drives)
    assert np.max(np.abs(y_model)) > 3.0
    assert np.max(np.abs(y_lin - y_model)) > 1e-3  # the bilinear terms matter


def test_bilinear_without_eta_is_dlsim_of_the_corrected_transfer_function():
    prof = variant(bilinear={"eta01": 0.0})
    a1, b0 = prof.plant.bilinear.a1, prof.plant.bilinear.b0
    drives = np.concatenate(
        [np.full(40, 1.9), np.full(40, -1.8), np.random.default_rng(3).uniform(-2, 2, 120)]
    )
    y, v, _ = run(couch("bilinear", prof), drives)
    # b0 z^-1 / ((1 - z^-1)(1 + a1 z^-1)) = b0 z / (z^2 + (a1 - 1) z - a1)
    _, y_ref = dlsim(
        ([b0, 0.0], [1.0, a1 - 1.0, -a1], prof.ts_s), np.append(dead_zone(drives), 0.0)
    )
    np.testing.assert_allclose(y, y_ref[1:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, np.diff(y_ref[:, 0]) / prof.ts_s, rtol=0, atol=1e-7)


def friction_reference(drives, profile, dt=1e-5):
    """Switched static/Coulomb friction by fine sub-steps, independent of the model's events."""
    i, p = profile.interface, profile.plant
    lo, hi = p.dead_zone_v
    cf, tau = p.coulomb_fraction, p.time_constant_s
    k = i.max_velocity_mm_s / (i.rel_max - cf * hi)
    n = round(profile.ts_s / dt)
    e = math.exp(-dt / tau)
    y = v = 0.0
    out = []
    for d in drives:
        u = min(max(d, i.v_min), i.v_max) - i.v_zero
        for _ in range(n):
            if v == 0.0 and lo <= u <= hi:
                continue
            forward = v > 0.0 or (v == 0.0 and u > hi)
            vc = k * (u - cf * (hi if forward else lo))
            v1 = vc + (v - vc) * e
            y += vc * dt + (v - vc) * tau * (1.0 - e)
            v = 0.0 if (v1 > 0.0) != forward else v1
        out.append(y)
    return np.array(out)


@PROFILES
def test_friction_matches_a_fine_sub_step_reference(profile):
    prof = variant(profile)
    lo, hi = prof.plant.dead_zone_v
    cf = prof.plant.coulomb_fraction
    # breakaway, coast above the Coulomb threshold, stop, reverse from rest, reverse while
    # moving (stop and restart within a tick), stop and stay inside the breakaway band
    rel = (
        [hi + 0.3] * 20
        + [cf * hi + 0.05] * 15
        + [0.5 * hi] * 15
        + [-2.0] * 15
        + [2.0] * 10
        + [0.9 * lo] * 15
    )
    drives = [prof.interface.v_zero + x for x in rel]
    y, v, _ = run(couch("friction", prof), drives)
    np.testing.assert_allclose(y, friction_reference(drives, prof), rtol=0, atol=5e-4)
    assert np.count_nonzero(v == 0.0) >= 15


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_friction_breaks_away_at_the_edge_and_sticks_at_coulomb(direction):
    prof = variant()
    p = prof.plant
    edge = p.dead_zone_v[1] if direction > 0 else p.dead_zone_v[0]
    coulomb = p.coulomb_fraction * edge
    k = prof.interface.max_velocity_mm_s / (
        prof.interface.rel_max - p.coulomb_fraction * p.dead_zone_v[1]
    )
    c = couch("friction", prof)
    y, v, _ = run(c, [edge] * 50)  # at the edge itself: static friction holds
    assert np.all(y == 0.0) and np.all(v == 0.0)
    run(c, [edge + direction * 0.1] * 150)
    assert c.velocity_mm_s == pytest.approx(k * (edge - coulomb + direction * 0.1), rel=1e-9)
    # hysteresis: below breakaway but beyond the Coulomb threshold it keeps moving
    y, v, _ = run(c, [coulomb + direction * 0.02] * 150)
    assert v[-1] == pytest.approx(direction * k * 0.02, rel=1e-9)
    assert direction * (y[-1] - y[-51]) == pytest.approx(k * 0.02 * 1.0, rel=1e-6)
    # just inside the Coulomb threshold it stops, with velocity exactly 0, and stays put
    y, v, _ = run(c, [coulomb - direction * 0.02] * 100)
    stopped = np.flatnonzero(v == 0.0)
    assert stopped.size > 0 and stopped[0] < 20
    assert np.all(v[stopped[0] :] == 0.0)
    assert np.all(direction * v >= 0.0)
    assert np.all(y[stopped[0] :] == y[stopped[0]])
    # the command that kept it moving does not start it again
    y_stop = c.position_mm
    y, v, _ = run(c, [coulomb + direction * 0.02] * 100 + [edge] * 50 + [0.0] * 50)
    assert np.all(y == y_stop) and np.all(v == 0.0)


@pytest.mark.parametrize("model", PLANT_MODELS)
def test_input_saturation(model):
    prof = variant(CLINICAL, noise_v=0.002)
    i = prof.interface
    y_lim, _, r_lim = run(couch(model, prof, seed=5), [i.v_max] * 40 + [i.v_min] * 40)
    for beyond in (i.v_max + 3.0, math.inf):
        y, _, r = run(couch(model, prof, seed=5), [beyond] * 40 + [-beyond] * 40)
        np.testing.assert_array_equal(y, y_lim)
        np.testing.assert_array_equal(r, r_lim)


@pytest.mark.parametrize("model", PLANT_MODELS)
def test_output_saturation_end_stops(model):
    prof = variant(range_mm=(-10.0, 15.0))
    i = prof.interface

    def push_then_return(drive, stop, extra_ticks):
        """Push until the couch reaches the stop, then extra_ticks more, then reverse."""
        c = couch(model, prof)
        readings = [c.step(drive)]
        while c.position_mm != stop:
            readings.append(c.step(drive))
        assert c.velocity_mm_s == 0.0
        pushed = run(c, [drive] * extra_ticks)
        return np.array(readings), pushed, run(c, [i.v_min if drive > 0 else i.v_max] * 15)[0]

    for drive, stop in ((i.v_max, 15.0), (i.v_min, -10.0)):
        r, (y, v, _), back = push_then_return(drive, stop, 100)
        assert 15 < len(r) < 60
        assert np.all(y == stop) and np.all(v == 0.0)
        assert r[-1] == pytest.approx(stop, abs=prof.axes["long"].fine_mm_per_v * 2e-4)
        assert abs(back[-1] - stop) > 2.0
        # at rest at the stop whatever came before (no wind-up): the return is the same
        # right after reaching it and after pushing for 30 s
        np.testing.assert_array_equal(back, push_then_return(drive, stop, 0)[2])
        np.testing.assert_array_equal(back, push_then_return(drive, stop, 1500)[2])
        # a push too small to move the position in floating point still leaves it at rest
        c = couch(model, prof)
        run(c, [drive] * 60 + [i.v_zero + math.copysign(1e-300, drive - i.v_zero)])
        assert (c.position_mm, c.velocity_mm_s) == (stop, 0.0)


@pytest.mark.parametrize("model", PLANT_MODELS)
def test_research_interface_zero_is_5_v(model):
    prof = variant(RESEARCH)
    lo, hi = prof.plant.dead_zone_v
    drives = [5.0] * 50 + ([] if model == "linear" else [5.0 + hi - 1e-6, 5.0 + lo + 1e-6] * 25)
    y, v, _ = run(couch(model, prof), drives)
    assert np.all(y == 0.0) and np.all(v == 0.0)
    assert steady_velocity(model, variant(RESEARCH, bilinear={"eta01": 0.0}), 7.0) == pytest.approx(
        40.0, abs=0.01
    )


def test_readings_are_quantised():
    prof = variant(CLINICAL, noise_v=0.002)
    lsb_mm = 2 * 10.0 / 2**16 * prof.axes["vert"].fine_mm_per_v
    c = couch("linear", prof, axis="vert")
    _, _, r = run(c, list(np.linspace(0.0, 2.0, 200)))
    codes = r / lsb_mm
    np.testing.assert_allclose(codes, np.round(codes), rtol=0, atol=1e-6)
    assert len(np.unique(codes)) > 100
    quiet = couch("linear", variant(CLINICAL), axis="vert")
    y, _, r = run(quiet, list(np.linspace(0.0, 2.0, 200)))
    np.testing.assert_allclose(r, np.round(y / lsb_mm) * lsb_mm, rtol=0, atol=1e-9)
    assert np.max(np.abs(r - y)) <= lsb_mm / 2


def test_noise_is_seeded_and_has_the_profile_std():
    prof = variant(CLINICAL, noise_v=0.002)

    def reads(seed):
        c = couch("nonlinear", prof, axis="lat", seed=seed)
        run(c, [1.8] * 30)
        return c.position_mm, np.array([c.read() for _ in range(20_000)])

    pos, a = reads(11)
    np.testing.assert_array_equal(a, reads(11)[1])
    assert not np.array_equal(a, reads(12)[1])
    sigma = 0.002 * prof.axes["lat"].fine_mm_per_v
    assert abs(np.std(a) / sigma - 1.0) < 0.1
    assert np.mean(a) == pytest.approx(pos, abs=4 * sigma / math.sqrt(a.size) + 1e-3)


@settings(max_examples=60, deadline=None)
@given(
    model=st.sampled_from(PLANT_MODELS),
    drives=st.lists(st.floats(-20.0, 20.0, allow_nan=False), min_size=1, max_size=120),
)
def test_position_stays_in_range_and_readings_on_the_adc_grid(model, drives):
    prof = variant(CLINICAL, noise_v=0.002, range_mm=(-3.0, 4.0))
    lsb_mm = 2 * 10.0 / 2**16 * prof.axes["long"].fine_mm_per_v
    y, v, r = run(couch(model, prof), [d for d in drives for _ in range(4)])
    assert np.all((y >= -3.0) & (y <= 4.0))
    assert np.all(v[(y == -3.0) | (y == 4.0)] == 0.0)
    np.testing.assert_allclose(r / lsb_mm, np.round(r / lsb_mm), rtol=0, atol=1e-6)
