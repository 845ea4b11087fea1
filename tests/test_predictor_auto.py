"""Automatic predictor choice: switching rule and timing, crossfade without steps, accuracy
against the single candidates, parameters, build from a profile, cost."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter
from test_predictor_harmonic import (
    LEAD,
    PROFILE,
    TS,
    forecasts,
    lujan_breathing,
    noisy,
    predictor_rmse,
    relative_rmse,
    times,
)

import control_core.predictors.auto as auto_module
from control_core.predictors import Predictor, make_predictor
from control_core.predictors.auto import (
    AUTO_LATENCY_SCORE_LEAD_S,
    AutoParams,
    AutoPredictor,
    score_lead,
)
from control_core.profile import ProfileError

CHAIN_LEADS = np.arange(19, 29)


def _importable(name: str) -> bool:
    try:
        make_predictor(name, PROFILE)
    except ImportError:
        return False
    return True


OPTIONAL = tuple(n for n in ("ridge", "nlms", "wlms") if _importable(n))
"""Candidates written by others, used when they exist."""


class Scripted(Predictor):
    """Forecasts the known truth plus an error of size ``before_mm`` (mm) for forecasts
    made before ``change_tick`` and ``after_mm`` from then on.

    The error alternates in sign from tick to tick, so its RMS over any run of ticks with
    one size is that size.
    """

    def __init__(
        self, truth: np.ndarray, before_mm: float, after_mm: float, change_tick: int
    ) -> None:
        self.truth, self.before_mm, self.after_mm = truth, before_mm, after_mm
        self.change_tick = change_tick
        self.reset()

    def reset(self) -> None:
        self._tick = -1

    def update(self, z_mm: float | None) -> None:
        self._tick += 1

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        size = self.before_mm if self._tick < self.change_tick else self.after_mm
        return self.truth[self._tick + np.asarray(leads)] + size * (-1) ** self._tick

    @property
    def ready(self) -> bool:
        return self._tick >= 0


def _run(auto: AutoPredictor, samples, leads=CHAIN_LEADS):
    """Forecasts (one row per tick) and the active candidate's name after every tick."""
    out = np.empty((len(samples), len(leads)))
    active = []
    for k, z in enumerate(samples):
        auto.update(z)
        out[k] = auto.forecast(leads)
        active.append(auto.active)
    return out, active


def _switch_ticks(active: list[str]) -> list[int]:
    return [k for k in range(1, len(active)) if active[k] != active[k - 1]]


def _wander_then_breathing(seed: int, half_s: float = 60.0) -> np.ndarray:
    """Smooth non-periodic motion (max 6 mm/s) for ``half_s``, then a regular sinusoid."""
    rng = np.random.default_rng(seed)
    velocity = lfilter(
        [0.05], [1, -0.95], lfilter([0.02], [1, -0.98], rng.normal(0, 1, round(half_s / TS)))
    )
    wander = np.cumsum(velocity)
    wander *= 6.0 * TS / np.max(np.abs(np.diff(wander)))
    breathing = wander[-1] + 6.0 * np.sin(2 * np.pi * times(half_s) / 4.0)
    return np.concatenate((wander, breathing))


# --- switching rule -----------------------------------------------------------------------


def test_switches_once_at_the_predicted_tick():
    n, change, tau, dwell = 6000, 3000, 5.0, 1.0
    truth = np.sin(2 * np.pi * TS * np.arange(n + 100) / 4.0)
    candidates = {"a": Scripted(truth, 0.2, 1.0, change), "b": Scripted(truth, 1.0, 0.2, change)}
    params = AutoParams(switch_margin=0.1, dwell_s=dwell, error_time_constant_s=tau)
    auto = AutoPredictor(candidates, params, TS, LEAD)
    _, active = _run(auto, list(truth[:n]))
    assert _switch_ticks(active) == [pytest.approx(_expected_switch(change, tau, dwell), abs=1)]
    assert active[-1] == "b" and auto.switches == 1
    assert auto.errors["b"] == pytest.approx(0.2, rel=1e-3)
    assert auto.error_mm == auto.errors["b"]


def _expected_switch(change: int, tau: float, dwell: float) -> int:
    """Tick at which b takes over: the errors cross the 10 % margin ``m`` scored ticks after
    the change (the first new-regime forecast is scored at ``change + LEAD``), then the
    dwell runs."""
    alpha = TS / tau
    # mean squares after m scored ticks: a = 1 - 0.96 x, b = 0.04 + 0.96 x, x = (1-alpha)^m
    x = (0.81 - 0.04) / (0.96 + 0.81 * 0.96)
    m = math.ceil(math.log(x) / math.log(1 - alpha))
    return change + LEAD + m + round(dwell / TS) - 1


class Learner(Scripted):
    """A scripted candidate that reports ``trained`` from ``change_tick`` on, as ridge does
    from its first fit."""

    @property
    def trained(self) -> bool:
        return self._tick >= self.change_tick


@pytest.mark.parametrize(
    ("reports_trained", "within_s"), [(True, (1.5, 3.0)), (False, (12.0, 30.0))]
)
def test_a_candidate_is_scored_afresh_once_trained(reports_trained, within_s):
    """Held-sample errors (2 mm) before training must not delay the switch to a candidate
    that then forecasts at 0.1 mm against the active one's 0.5 mm; without ``trained`` the
    5 s memory holds them for about 15 s (measured: 2.0 s against 16.6 s)."""
    n, change = 3000, 500
    truth = np.sin(2 * np.pi * TS * np.arange(n + 100) / 4.0)
    learner_class = Learner if reports_trained else Scripted
    auto = AutoPredictor(
        {
            "steady": Scripted(truth, 0.5, 0.5, 0),
            "learner": learner_class(truth, 2.0, 0.1, change),
        },
        AutoParams(error_time_constant_s=5.0),
        TS,
        score_lead=25,
    )
    _, active = _run(auto, truth[:n])
    (switch,) = _switch_ticks(active)
    assert active[switch] == "learner"
    assert within_s[0] <= (switch - change) * TS <= within_s[1], (switch - change) * TS


def test_no_switch_within_the_margin():
    n, truth = 4000, np.zeros(4100)
    candidates = {"a": Scripted(truth, 1.0, 1.0, n), "b": Scripted(truth, 0.92, 0.92, n)}
    auto = AutoPredictor(candidates, AutoParams(switch_margin=0.1), TS, LEAD)
    _, active = _run(auto, list(truth[:n]))
    assert set(active) == {"a"}
    assert auto.errors == {"a": pytest.approx(1.0), "b": pytest.approx(0.92)}


def test_no_switch_before_the_errors_settle():
    n, truth = 2000, np.zeros(2100)
    candidates = {"a": Scripted(truth, 1.0, 1.0, n), "b": Scripted(truth, 0.1, 0.1, n)}
    params = AutoParams(dwell_s=0.0, error_time_constant_s=10.0)
    _, active = _run(AutoPredictor(candidates, params, TS, 5), list(truth[:n]))
    settle = round(0.5 / TS)  # ScoredPredictor does not score its first half second
    assert active.index("b") == settle + round(10.0 / TS) + 5 - 1


def test_first_candidate_starts_active_and_reset_restores_it():
    truth = np.zeros(1200)
    candidates = {"a": Scripted(truth, 1.0, 1.0, 10**6), "b": Scripted(truth, 0.1, 0.1, 10**6)}
    auto = AutoPredictor(candidates, AutoParams(error_time_constant_s=1.0), TS, 3)
    assert auto.active == "a" and not auto.ready
    assert all(math.isnan(e) for e in auto.errors.values())
    _run(auto, list(truth[:1000]))
    assert auto.active == "b" and auto.ready
    auto.reset()
    assert auto.active == "a" and auto.switches == 0 and not auto.ready
    assert math.isnan(auto.error_mm)


# --- on breathing, with real candidates ---------------------------------------------------


def test_switches_once_to_harmonic_when_breathing_starts():
    truth = _wander_then_breathing(seed=1)
    samples = list(noisy(truth, 2))
    candidates = {name: make_predictor(name, PROFILE) for name in ("cv-kalman", "harmonic")}
    auto = AutoPredictor(candidates, AutoParams(), TS, LEAD)
    _, active = _run(auto, samples)
    switches = _switch_ticks(active)
    assert len(switches) == 1 and active[-1] == "harmonic"
    change = len(truth) // 2
    assert change < switches[0] < change + round(15.0 / TS)


def test_crossfade_leaves_no_step_at_the_switch():
    truth = _wander_then_breathing(seed=1)
    samples = list(noisy(truth, 2))
    largest = {}
    for crossfade_s in (0.5, 0.0):
        step, own_step, gap = _steps_around_the_switch(samples, crossfade_s)
        largest[crossfade_s] = step
        if crossfade_s:
            # no larger than a step the candidates make themselves, plus one ramp step
            # (1/25) of the gap between them
            assert step <= own_step + gap * TS / crossfade_s + 1e-9
    assert largest[0.0] > 2 * largest[0.5]  # without the crossfade the gap shows


def _steps_around_the_switch(samples, crossfade_s):
    """Largest tick-to-tick change (mm) of auto's forecast within 1 s of its only switch;
    the same for the candidates' own forecasts; the largest gap between them (mm)."""
    candidates = {name: make_predictor(name, PROFILE) for name in ("cv-kalman", "harmonic")}
    auto = AutoPredictor(candidates, AutoParams(crossfade_s=crossfade_s), TS, LEAD)
    own = {name: np.empty((len(samples), len(CHAIN_LEADS))) for name in candidates}
    out = np.empty_like(own["harmonic"])
    active = []
    for k, z in enumerate(samples):
        auto.update(z)
        out[k] = auto.forecast(CHAIN_LEADS)
        active.append(auto.active)
        for name, candidate in candidates.items():
            own[name][k] = candidate.forecast(CHAIN_LEADS)
    (switch,) = _switch_ticks(active)
    window = slice(switch - 50, switch + 50)
    own_step = max(np.max(np.abs(np.diff(f[window], axis=0))) for f in own.values())
    gap = np.max(np.abs(own["harmonic"][window] - own["cv-kalman"][window]))
    return np.max(np.abs(np.diff(out[window], axis=0))), own_step, gap


def test_crossfade_is_linear_between_the_two_forecasts():
    n, change = 3000, 1000
    truth = np.sin(2 * np.pi * TS * np.arange(n + 100) / 4.0)
    candidates = {"a": Scripted(truth, 0.1, 2.0, change), "b": Scripted(truth, 2.0, 0.1, change)}
    params = AutoParams(crossfade_s=0.5, error_time_constant_s=1.0, dwell_s=0.2)
    auto = AutoPredictor(candidates, params, TS, 5)
    leads = np.array([0, 7])
    weights, active = [], []
    for z in truth[:n]:
        auto.update(z)
        active.append(auto.active)
        a, b = (c.forecast(leads) for c in candidates.values())
        w = auto.crossfade_weight
        np.testing.assert_allclose(
            auto.forecast(leads), (1 - w) * a + w * b if auto.active == "b" else a, atol=1e-12
        )
        weights.append(w)
    (switch,) = _switch_ticks(active)
    fade = round(0.5 / TS)
    np.testing.assert_allclose(
        weights[switch : switch + fade + 2],
        np.minimum(1.0, np.arange(1, fade + 3) / fade),
        atol=1e-12,
    )
    assert set(weights[:switch]) == {1.0} and set(weights[switch + fade :]) == {1.0}


@pytest.mark.parametrize(("n", "seed"), [(2, 21), (3, 22)])
def test_close_to_the_best_single_candidate(n, seed):
    truth = lujan_breathing(150.0, seed=seed, n=n)
    samples = list(noisy(truth, seed + 1))
    names = ("none", "cv-kalman", "harmonic") + OPTIONAL
    singles = {
        name: predictor_rmse(make_predictor(name, PROFILE), samples, truth) for name in names
    }
    auto = AutoPredictor(
        {name: make_predictor(name, PROFILE) for name in names}, AutoParams(), TS, LEAD
    )
    assert predictor_rmse(auto, samples, truth) <= 1.1 * min(singles.values())


def test_better_than_either_candidate_when_the_best_changes():
    truth = _wander_then_breathing(seed=3)
    samples = list(noisy(truth, 4))
    names = ("cv-kalman", "harmonic")

    def score(predictor):
        return relative_rmse(
            forecasts(predictor, samples, np.array([LEAD]))[:, 0], truth, warmup_s=10.0
        )

    auto = AutoPredictor({n: make_predictor(n, PROFILE) for n in names}, AutoParams(), TS, LEAD)
    assert score(auto) < min(score(make_predictor(n, PROFILE)) for n in names)


def test_marker_loss_reaches_every_candidate():
    truth = 6.0 * np.sin(2 * np.pi * times(40.0) / 4.0)
    samples = [None if 1500 <= k < 1550 else float(z) for k, z in enumerate(truth)]
    auto = AutoPredictor(
        {n: make_predictor(n, PROFILE) for n in ("none", "harmonic")}, AutoParams(), TS, LEAD
    )
    out, _ = _run(auto, samples, np.array([0]))
    assert np.isfinite(out).all()
    assert auto.active == "harmonic"
    np.testing.assert_allclose(out[1500:1550, 0], truth[1500:1550], atol=0.05)


# --- parameters and build -----------------------------------------------------------------


def _with(overrides: dict) -> object:
    return PROFILE.model_copy(update={"predictors": {"auto": overrides}})


def test_build_from_profile_scores_at_the_end_of_the_reference():
    auto = make_predictor("auto", _with({"candidates": ["none", "harmonic"]}))
    assert isinstance(auto, AutoPredictor)
    assert list(auto.errors) == ["none", "harmonic"]
    fixed = PROFILE.model_copy(
        update={"tuning": PROFILE.tuning.model_copy(update={"latency_s": 0.36})}
    )
    end = fixed.tuning.latency_s + fixed.tuning.horizon_s  # 0.36 + 0.2 s
    assert score_lead(auto.params, fixed) == round(end / PROFILE.ts_s) == 28


def test_score_lead_override_and_online_latency():
    assert score_lead(AutoParams(score_lead_s=0.44), PROFILE) == 22
    online = PROFILE.model_copy(
        update={"tuning": PROFILE.tuning.model_copy(update={"latency_s": "auto"})}
    )
    horizon = PROFILE.tuning.horizon_s
    assert score_lead(AutoParams(), online) == round((AUTO_LATENCY_SCORE_LEAD_S + horizon) / TS)
    zero = PROFILE.model_copy(
        update={"tuning": PROFILE.tuning.model_copy(update={"latency_s": 0.0, "horizon_s": 0.0})}
    )
    assert score_lead(AutoParams(), zero) == 1


def test_default_candidates_are_all_built():
    auto = make_predictor("auto", PROFILE)
    assert list(auto.errors) == list(AutoParams().candidates)


def test_candidates_from_a_toml_list():
    auto = make_predictor("auto", _with({"candidates": ["ridge", "harmonic"]}))
    assert list(auto.errors) == ["ridge", "harmonic"]


def test_with_auto_params_keeps_the_other_auto_parameters():
    tuned = auto_module.with_auto_params(
        _with({"switch_margin": 0.3}), candidates=["cv-kalman", "ridge"]
    )
    auto = make_predictor("auto", tuned)
    assert list(auto.errors) == ["cv-kalman", "ridge"]
    assert auto.params.switch_margin == 0.3
    bad = auto_module.with_auto_params(PROFILE, candidates=["ridge", "kalman"])
    with pytest.raises(ProfileError, match="predictors.auto: candidates"):
        make_predictor("auto", bad)


@pytest.mark.parametrize("names", [["ridge", "crystal-ball"], ["auto"]])
def test_bad_candidates_are_profile_errors(names):
    with pytest.raises(ProfileError, match="predictors.auto: candidates"):
        make_predictor("auto", _with({"candidates": names}))


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"bad": 1}, "predictors.auto.bad"),
        ({"candidates": []}, "candidates"),
        ({"candidates": ["harmonic", "auto"]}, "candidates"),
        ({"candidates": ["harmonic", "harmonic"]}, "candidates"),
        ({"candidates": ["kalman"]}, "candidates"),
        ({"candidates": "harmonic"}, "predictors.auto.candidates"),
        ({"switch_margin": 1.0}, "switch_margin"),
        ({"dwell_s": -1.0}, "dwell_s"),
        ({"crossfade_s": 11}, "crossfade_s"),
        ({"error_time_constant_s": 0.0}, "error_time_constant_s"),
        ({"score_lead_s": 3.0}, "score_lead_s"),
    ],
)
def test_bad_overrides_name_the_field(overrides, field):
    with pytest.raises(ProfileError, match=field):
        make_predictor("auto", _with(overrides))


def test_rejects_bad_construction():
    with pytest.raises(ValueError, match="candidate"):
        AutoPredictor({}, AutoParams(), TS, LEAD)
    with pytest.raises(ValueError, match="ts_s"):
        AutoPredictor({"none": make_predictor("none", PROFILE)}, AutoParams(), 0.0, LEAD)
    with pytest.raises(ValueError, match="score_lead"):
        AutoPredictor({"none": make_predictor("none", PROFILE)}, AutoParams(), TS, 0)
