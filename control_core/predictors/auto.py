"""Automatic predictor choice ("auto"): run several predictors, forecast with the best.

Every candidate predictor gets every sample and is scored online by
:class:`~control_core.predictors.scoring.ScoredPredictor` at one lead (the latency the
controller compensates). The forecast comes from the active candidate; another takes over
only when its running error has been lower by a relative margin for a dwell time, and the
forecast then crossfades from the old candidate to the new one so the reference does not
jump. Units: mm, s; leads in samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from control_core.predictors import PREDICTORS, make_bank
from control_core.predictors.base import Predictor, PredictorBank, params_from_profile
from control_core.predictors.scoring import ScoredPredictor
from control_core.profile import Profile

AUTO_LATENCY_SCORE_LEAD_S = 0.44
"""Score lead (s) used when the profile's latency is estimated online (``"auto"``): the
longest file/sensor latency of the paper (H_L + H_u up to 0.44 s)."""


MAX_SCORE_LEAD_S = 2.0
"""Longest score lead (s) ``AutoParams.score_lead_s`` accepts."""


@dataclass(frozen=True)
class AutoParams:
    """Parameters of the automatic predictor choice (profile table ``[predictors.auto]``).

    Parameters
    ----------
    candidates : tuple of str
        Names of the candidate predictors (from the registry, not ``"auto"``, no
        repeats), in order of preference: the first is active until another is better.
        Candidates whose module is not installed are left out when built from a profile.
        The default leaves out nlms and wlms: on the corpus they were never the best
        predictor, and in the closed loop they cost half of ``auto``'s time for a mean
        residual ratio 0.005 lower (README, "auto's candidates"). It keeps ridge beside
        ridge-3d: the largest axis often does better with its own history alone.
    switch_margin : float, 0 to 0.9
        A challenger must have a running error below ``(1 - switch_margin)`` times the
        active candidate's.
    dwell_s : float, 0 to 60
        How long (s) a challenger must stay better by the margin before it takes over.
    crossfade_s : float, 0 to 10
        Time (s) over which the forecast moves linearly from the old to the new candidate.
    error_time_constant_s : float, 0.1 to 600
        Memory (s) of the running errors.
    score_lead_s : float, 0 to 2
        Lead (s) at which the candidates are scored; 0 means the end of the controller's
        reference: ``tuning.latency_s`` (or :data:`AUTO_LATENCY_SCORE_LEAD_S` when that is
        ``"auto"``) plus ``tuning.horizon_s``.
    """

    candidates: tuple[str, ...] = ("cv-kalman", "ridge-3d", "ridge", "harmonic")
    switch_margin: float = 0.1
    dwell_s: float = 1.0
    crossfade_s: float = 0.5
    error_time_constant_s: float = 5.0
    score_lead_s: float = 0.0

    def __post_init__(self) -> None:
        _check_candidates(self.candidates)
        _check_range(self, "switch_margin", 0.0, 0.9)
        _check_range(self, "dwell_s", 0.0, 60.0)
        _check_range(self, "crossfade_s", 0.0, 10.0)
        _check_range(self, "error_time_constant_s", 0.1, 600.0)
        _check_range(self, "score_lead_s", 0.0, MAX_SCORE_LEAD_S)


def _check_range(params: AutoParams, name: str, low: float, high: float) -> None:
    value = getattr(params, name)
    if not low <= value <= high:
        raise ValueError(f"{name} must be {low} to {high}, got {value!r}")


def _check_candidates(names: tuple[str, ...]) -> None:
    if not isinstance(names, tuple) or not names:
        raise ValueError(f"candidates must be a non-empty tuple of names, got {names!r}")
    known = [n for n in PREDICTORS if n != "auto"]
    for name in names:
        if name not in known:
            raise ValueError(f"candidates: {name!r} is not a candidate (known: {', '.join(known)})")
    if len(set(names)) != len(names):
        raise ValueError(f"candidates: names repeat in {names!r}")


class AutoPredictor:
    """Forecast with the best of several predictors, switching without jumps.

    Each tick every candidate takes the sample and its running error at ``score_lead``
    is updated. Once the errors have settled (the active candidate scored for
    ``error_time_constant_s``) and when no crossfade is running, the candidate with the
    lowest error is a challenger if that error is below ``(1 - switch_margin)`` times the
    active one's; a challenger that stays so for ``dwell_s`` becomes active. A candidate
    that reports ``trained`` starts its score afresh when it becomes trained (on
    paper-sinusoid ridge then takes over at 12 s instead of 23 s). The forecast is then
    ``(1 - w) * old + w * new`` with ``w`` rising linearly from 0 to 1 over
    ``crossfade_s``; no switch starts during a crossfade.

    Parameters
    ----------
    candidates : mapping of str to Predictor
        The candidate predictors by name, in order of preference (the first starts active).
    params : AutoParams
        Switching parameters (its ``candidates`` and ``score_lead_s`` are not used here).
    ts_s : float > 0
        Sample time (s).
    score_lead : int >= 1
        Lead (samples) at which the candidates are scored.

    Raises
    ------
    ValueError
        If there is no candidate, ``ts_s`` is not positive or ``score_lead < 1``.
    """

    def __init__(
        self, candidates: Mapping[str, Predictor], params: AutoParams, ts_s: float, score_lead: int
    ) -> None:
        if not candidates:
            raise ValueError("AutoPredictor needs at least one candidate")
        if not ts_s > 0:
            raise ValueError(f"ts_s must be > 0, got {ts_s}")
        self.params = params
        self.ts_s = float(ts_s)
        self._scored = {
            name: ScoredPredictor(p, score_lead, ts_s, params.error_time_constant_s)
            for name, p in candidates.items()
        }
        self._dwell_ticks = max(1, round(params.dwell_s / ts_s))
        self._settle_ticks = max(1, round(params.error_time_constant_s / ts_s))
        self._fade_ticks = max(1, round(params.crossfade_s / ts_s))
        self.reset()

    def reset(self) -> None:
        """Reset every candidate and its score; the first candidate is active again."""
        for scored in self._scored.values():
            scored.reset()
        self._active = next(iter(self._scored))
        self._old: str | None = None  # candidate faded out, while a crossfade runs
        self._fade_tick = 0  # ticks into the running crossfade
        self._challenger: str | None = None
        self._challenger_ticks = 0
        self._scored_ticks = 0  # ticks since the active candidate was first scored
        self._switches = 0

    def update(self, z_mm: float | None) -> None:
        """Feed ``z_mm`` (mm) or ``None`` to every candidate, then maybe switch."""
        for scored in self._scored.values():
            untrained = not _trained(scored.predictor)
            scored.update(z_mm)
            if untrained and _trained(scored.predictor):
                scored.reset_scores()  # its errors so far were those of a held sample
        if not math.isnan(self.error_mm):
            self._scored_ticks += 1
        if self._old is not None:
            self._advance_crossfade()
        elif self._scored_ticks >= self._settle_ticks:
            self._consider_switch()

    def _advance_crossfade(self) -> None:
        self._fade_tick += 1
        if self._fade_tick >= self._fade_ticks:
            self._old = None

    def _consider_switch(self) -> None:
        challenger = self._best_challenger()
        if challenger is None:
            self._challenger, self._challenger_ticks = None, 0
            return
        if challenger != self._challenger:
            self._challenger, self._challenger_ticks = challenger, 0
        self._challenger_ticks += 1
        if self._challenger_ticks >= self._dwell_ticks:
            self._switch_to(challenger)

    def _best_challenger(self) -> str | None:
        """The lowest-error candidate if it beats the active one by the margin, else None."""
        scored = [
            (s.error_mm, name)
            for name, s in self._scored.items()
            if name != self._active and not math.isnan(s.error_mm)
        ]
        if not scored:
            return None
        error, name = min(scored)
        if error < (1.0 - self.params.switch_margin) * self.error_mm:
            return name
        return None

    def _switch_to(self, name: str) -> None:
        self._old, self._active = self._active, name
        self._fade_tick = 0
        self._challenger, self._challenger_ticks = None, 0
        self._switches += 1
        self._advance_crossfade()

    def forecast(self, leads: np.ndarray) -> np.ndarray:
        """The active candidate's forecast (mm), crossfaded from the old one after a switch.

        Parameters
        ----------
        leads : ndarray of int >= 0
            Samples after the latest tick.
        """
        new = self._scored[self._active].forecast(leads)
        if self._old is None:
            return new
        old = self._scored[self._old].forecast(leads)
        return old + self.crossfade_weight * (new - old)

    def forecast_at(self, lead: int) -> float:
        """:meth:`forecast` at one lead (samples, >= 0)."""
        new = self._scored[self._active].forecast_at(lead)
        if self._old is None:
            return new
        old = self._scored[self._old].forecast_at(lead)
        return old + self.crossfade_weight * (new - old)

    @property
    def ready(self) -> bool:
        """True once the active candidate has taken a valid sample."""
        return self._scored[self._active].ready

    @property
    def active(self) -> str:
        """Name of the candidate in use (the new one during a crossfade)."""
        return self._active

    @property
    def switches(self) -> int:
        """Number of switches since construction or reset."""
        return self._switches

    @property
    def crossfade_weight(self) -> float:
        """Weight ``w`` (0 to 1) of the active candidate in the forecast; 1 outside a fade."""
        return 1.0 if self._old is None else self._fade_tick / self._fade_ticks

    @property
    def error_mm(self) -> float:
        """Running RMS error (mm) of the active candidate at the score lead; NaN until scored."""
        return self._scored[self._active].error_mm

    @property
    def errors(self) -> dict[str, float]:
        """Running RMS error (mm) at the score lead of every candidate, by name."""
        return {name: s.error_mm for name, s in self._scored.items()}

    @property
    def motion_mm(self) -> float:
        """Running RMS motion (mm) of the target about its running mean; NaN before a sample."""
        return self._scored[self._active].motion_mm


def _trained(predictor: Predictor) -> bool:
    """False while a predictor that learns before it forecasts (it has a ``trained``
    attribute, e.g. ridge before its first fit) still holds the sample."""
    return getattr(predictor, "trained", True)


def score_lead(params: AutoParams, profile: Profile) -> int:
    """Score lead (samples, >= 1): ``score_lead_s``, else the last lead of the controller's
    reference, the profile's latency plus ``tuning.horizon_s``.

    A latency that is not a number (``"auto"``, estimated online) counts as
    :data:`AUTO_LATENCY_SCORE_LEAD_S`. Scored at the horizon's end rather than at the
    latency, the choice moved the corpus' closed-loop residual ratios by -0.07 to +0.01
    (median -0.011, 22 runs; bench/closed_loop.py).
    """
    seconds = params.score_lead_s
    if seconds == 0:
        latency = profile.tuning.latency_s
        latency = latency if isinstance(latency, int | float) else AUTO_LATENCY_SCORE_LEAD_S
        seconds = latency + profile.tuning.horizon_s
    return max(1, profile.samples(seconds))


def with_auto_params(profile: Profile, **params: object) -> Profile:
    """The profile with ``params`` set in its ``[predictors.auto]`` table (checked when the
    predictor is built), its other ``auto`` parameters kept; e.g.
    ``with_auto_params(profile, candidates=["cv-kalman", "ridge"])``."""
    auto = {**profile.predictors.get("auto", {}), **params}
    return profile.model_copy(update={"predictors": {**profile.predictors, "auto": auto}})


def build_bank(profile: Profile, n_axes: int) -> PredictorBank:
    """The automatic predictor for ``n_axes`` axes, with the profile's ``[predictors.auto]``:
    each axis' candidates come from one bank per candidate, so that a joint candidate
    (ridge-3d) sees every axis."""
    params = params_from_profile(AutoParams, profile, "auto")
    banks = {name: make_bank(name, profile, n_axes) for name in params.candidates}
    lead = score_lead(params, profile)
    autos = tuple(
        AutoPredictor({n: b.predictors[i] for n, b in banks.items()}, params, profile.ts_s, lead)
        for i in range(n_axes)
    )
    return PredictorBank(autos, tuple(m for b in banks.values() for m in b.joint))
