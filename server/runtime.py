"""Everything a running server owns, put together once: profile, control loop, drive, source,
session recorder, users and tokens, telemetry. The API routes act on it; its ``start()`` and
``stop()`` are called by the app's lifespan.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass

from control_core.chain import ChainConfigError
from control_core.profile import AXES, Profile
from control_core.reliability import hold_reason_of
from server.auth import TokenStore, User, UserStore
from server.control_loop import ControlLoop
from server.database import database_path
from server.hardware.factory import make_drive, make_source
from server.log_format import log_header
from server.profiles import load_profile
from server.scene import CouchScene, Frame, frame_from_row
from server.session_report import read_log, session_latency
from server.settings import ServeSettings
from server.storage import Recorder, SessionInfo
from server.telemetry import TelemetryHub, finite_or_none
from server.tuning_api import TuningPatch, TuningRejected, apply_patch, changes, view_of

_HEADER = log_header()


@dataclass(frozen=True, slots=True)
class TuningChange:
    """What a tuning update changed: dotted path → value before / after."""

    old: dict
    new: dict


class Runtime:
    """The server's parts, built from its settings.

    Raises
    ------
    ProfileError, HardwareError, TrajectoryError
        From the profile, drive or source spec (bad input: the CLI exits 2).
    """

    def __init__(self, settings: ServeSettings) -> None:
        self.settings = settings
        self.profile: Profile = load_profile(settings.profile)
        db = database_path(settings.data_dir)
        self.users = UserStore(db)
        self.tokens = TokenStore(lifetime_s=settings.token_lifetime_s)
        self.recorder = Recorder(db)
        self.telemetry = TelemetryHub()
        drive = make_drive(settings.drive, self.profile, seed=settings.seed)
        source = make_source(settings.source, self.profile, seed=settings.seed)
        self.loop = ControlLoop(
            self.profile,
            self.profile.tuning,
            drive,
            source,
            sinks=(self._record, self.telemetry.publish),
        )
        self.loop.on_fault = self._audit_fault
        self.scene = CouchScene(self.profile, host=settings.host, port=settings.viser_port)
        self.interrupted_sessions: list[int] = []
        self.last_session_latency: dict | None = None

    def _record(self, record) -> None:
        self.recorder.record(record.row)

    def _scene_frame(self) -> Frame | None:
        latest = self.loop.latest
        return None if latest is None else frame_from_row(_HEADER, latest.row)

    def _audit_fault(self, code: str, message: str) -> None:
        self.recorder.audit("system", "fault", code, None, message)

    # --- lifecycle ------------------------------------------------------------------------

    def start(self, http_loop: asyncio.AbstractEventLoop) -> None:
        """Open the database (marking sessions a crash left open), start the loop and the 3D
        view."""
        self.telemetry.bind(http_loop)
        self.interrupted_sessions = self.recorder.open()
        self.loop.start()
        self.scene.start(self._scene_frame)

    def stop(self) -> None:
        """Ramp to rest, disable the drive, close the open session cleanly, flush the log."""
        self.scene.stop()
        self.loop.stop()
        self.recorder.close()

    # --- actions of the API ---------------------------------------------------------------

    def update_tuning(self, patch: TuningPatch, user: User) -> TuningChange:
        """Validate the patch, swap the new tuning in at a tick boundary, audit it.

        Raises
        ------
        TuningRejected
            Naming the field, when the result is not a valid runnable tuning.
        """
        old = self.loop.tuning
        new = apply_patch(old, patch)
        before, after = changes(old, new)
        if not after:
            return TuningChange({}, {})
        try:
            self.loop.retune(new)
        except ChainConfigError as exc:
            raise TuningRejected(str(exc).split(" ", 1)[0], str(exc)) from None
        self.recorder.audit(user.name, "tuning", "tuning", before, after)
        return TuningChange(before, after)

    def set_compensation(self, enabled: bool, rearm: bool, user: User) -> list[str]:
        """Operator enable/disable, optionally re-arming latched faults; returns the cleared
        fault codes."""
        cleared = self.loop.rearm() if rearm else []
        if cleared:
            self.recorder.audit(user.name, "rearm", "faults", cleared, [])
        was = self.loop.enabled
        self.loop.set_enabled(enabled)
        if was != enabled:
            self.recorder.audit(user.name, "compensation", "enabled", was, enabled)
        return cleared

    def stop_session(self, user: User) -> SessionInfo:
        """Stop recording, then measure the session's latency (``server.session_report``) and
        keep it in the session's statistics.

        Raises
        ------
        StorageError
            If no session is recording.
        """
        info = self.recorder.stop_session(user.name)
        header, values = read_log("".join(self.recorder.iter_log_csv(info.id)))
        report = session_latency(
            header, values, self.profile.ts_s, self.profile.model.tracker_delay_s
        )
        if report is None:
            return info
        self.last_session_latency = {"session": info.id, "axes": report}
        return self.recorder.add_session_stats(info.id, "latency", report)

    def start_session(self, label: str, user: User) -> int:
        profile = self.profile
        return self.recorder.start_session(
            label=label,
            user=user.name,
            profile_name=profile.name,
            profile_json=profile.model_dump_json(),
            tuning_json=json.dumps(view_of(self.loop.tuning).model_dump()),
            drive=self.settings.drive,
            source=self.settings.source,
        )

    # --- what the API shows ---------------------------------------------------------------

    def status(self) -> dict:
        """``GET /api/status``: loop figures, beam, compensation, drive, errors, faults."""
        latest = self.loop.latest
        frame = dict(zip(_HEADER, latest.row, strict=True)) if latest else {}
        latency = self.loop.chain.latency()
        return {
            "loop": self.loop.stats.snapshot(),
            "beam": "on" if frame.get("beam_on") else "off",
            "compensating": bool(frame.get("compensating")),
            "enabled": self.loop.enabled,
            "drive": {
                "spec": self.settings.drive,
                "state": self.loop.drive.state,
                **self.loop.drive.figures(),
            },
            "source": {"spec": self.settings.source, "target_seen": bool(frame.get("target_seen"))},
            "prediction_ok": bool(frame.get("prediction_ok")),
            "axes": {
                axis: {
                    "error_mm": finite_or_none(frame.get(f"{axis}_error_mm")),
                    "predictor": latest.predictors[axis] if latest else None,
                    "predictor_error_mm": finite_or_none(latest.predictor_error_mm[axis])
                    if latest
                    else None,
                    "hold_reason": hold_reason_of(frame[f"{axis}_hold"]) if latest else None,
                    "latency_s": latency[axis][0],
                    "latency_estimate_s": latency[axis][1].total_latency_s,
                }
                for axis in AXES
            },
            "faults": [f.to_json() for f in self.loop.faults.faults()],
            "profile": self.profile.name,
            "scene": {"port": self.scene.port if self.scene.running else None},
            "session": self.recorder.active_session_id,
            "session_latency": self.last_session_latency,
            "rows_lost": self.recorder.rows_lost,
            "telemetry": {
                "clients": self.telemetry.clients,
                "frames_dropped": self.telemetry.frames_dropped,
            },
        }
