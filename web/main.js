// Wiring: login starts the live view, the telemetry socket and the panels the role may use;
// logout (or an expired token) stops them all.

import { getToken, request } from "./api.js";
import { AuditList } from "./audit.js";
import { atLeast, Auth } from "./auth.js";
import { setText } from "./dom.js";
import { DASH } from "./format.js";
import { LiveView } from "./live.js";
import { every } from "./poller.js";
import { Readouts } from "./readouts.js";
import { SceneView } from "./scene.js";
import { SessionsPanel } from "./sessions.js";
import { StatusPanel } from "./status.js";
import { Telemetry } from "./telemetry.js";
import { TuningPanel } from "./tuning.js";

const TUNING_PERIOD_MS = 5000; // the gating threshold (and the physicist's current values)

const readouts = new Readouts();
const live = new LiveView(readouts);
const scene = new SceneView();
const sessions = new SessionsPanel();
const audit = new AuditList();
let role = null;

const tuning = new TuningPanel({
  onApplied: (view) => {
    showTuning(view);
    audit.refresh();
  },
});

function showTuning(view) {
  const threshold = view.gating?.threshold_mm;
  live.setThreshold(threshold);
  setText(document.getElementById("legend-threshold"), Number.isFinite(threshold) ? String(threshold) : DASH);
  if (atLeast(role, "physicist")) tuning.showCurrent(view);
}

const status = new StatusPanel({
  onStatus: (s) => {
    readouts.showStatus(s);
    scene.show(s.scene?.port ?? null);
    sessions.setRecording(s.session);
    if (atLeast(role, "physicist")) audit.setSession(s.session);
  },
});

const telemetry = new Telemetry({
  token: getToken,
  decimate: 2, // 25 Hz of the 50 Hz loop
  onFrame: (frame) => live.push(frame),
  onState: (state) => status.showTelemetry(state),
  // A refused socket may mean an expired token: a 401 here logs out (api.js).
  onRefused: () => request("GET", "/api/me").catch(() => {}),
});

let stopTuningPoll = null;

async function pollTuning() {
  try {
    const view = await request("GET", "/api/tuning");
    if (role !== null) showTuning(view);
  } catch (error) {
    if (role !== null && error.status !== 401) {
      setText(document.getElementById("legend-threshold"), `? (tuning unavailable: ${error.status || "no reply"})`);
    }
  }
}

new Auth({
  onLogin: (user) => {
    role = user.role;
    live.start();
    telemetry.start();
    status.start();
    sessions.start();
    if (atLeast(role, "physicist")) {
      tuning.start();
      audit.start();
    }
    stopTuningPoll = every(TUNING_PERIOD_MS, pollTuning);
  },
  onLogout: () => {
    role = null;
    stopTuningPoll?.();
    telemetry.stop();
    live.stop();
    status.stop();
    sessions.stop();
    tuning.stop();
    audit.stop();
    scene.reset();
  },
});
