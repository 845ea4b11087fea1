// The big readouts: residual per axis, beam state, compensation, predictors (from telemetry
// frames) and the latency per axis (from /api/status).

import { AXES } from "./axes.js";
import { setText } from "./dom.js";
import { DASH, fixed, signed } from "./format.js";

const STATUS_FRESH_MS = 2500; // a status poll older than this no longer vouches for the state

const $ = (id) => document.getElementById(id);

/** What the reliability rule says of an axis it holds, most serious first ("still" axes
 * have nothing to compensate and are not named). */
export const HOLD_TEXT = {
  residual: "residual worse than standing still",
  prediction: "prediction worse than standing still",
  learning: "learning the breathing",
};

/** The axes the reliability rule holds, grouped by reason ("lat, vert: learning the
 * breathing"), or "" when it holds none. */
function heldAxes(frame) {
  const groups = [];
  for (const [reason, text] of Object.entries(HOLD_TEXT)) {
    const axes = AXES.filter((axis) => frame.hold_reasons?.[axis] === reason);
    if (axes.length) groups.push(`${axes.join(", ")}: ${text}`);
  }
  return groups.join("; ");
}

/** Why the loop is not compensating (or what it is doing), from one telemetry frame. */
export function compensationDetail(frame) {
  if (frame.faults && frame.faults.length) return "held: fault latched";
  const held = heldAxes(frame);
  if (frame.compensating) {
    const doing = frame.target_seen ? "tracking the target" : "marker lost: holding";
    return held ? `${doing} (held: ${held})` : doing;
  }
  if (!frame.enabled) return "disabled";
  if (!frame.target_seen) return "waiting for the target";
  if (held) return `held: ${held}`;
  return frame.prediction_ok ? "starting" : "waiting for the prediction";
}

export class Readouts {
  constructor() {
    this.root = $("readouts");
    this.beam = $("beam-state");
    this.compensating = $("compensating-state");
    this.detail = $("compensating-detail");
    this.stale = true;
    this.unknown = true;
    this.statusAt = -Infinity; // performance.now() ms of the last status
  }

  setBeam(on) {
    const state = on ? "on" : "off";
    this.beam.dataset.beam = state;
    setText(this.beam, on ? "ON" : "OFF");
    document.body.dataset.beam = state;
  }

  setCompensating(on, detail) {
    this.compensating.dataset.compensating = String(on);
    setText(this.compensating, on ? "ACTIVE" : "OFF");
    setText(this.detail, detail);
  }

  /** The newest telemetry frame (called once per animation frame at most). */
  showFrame(frame) {
    for (const axis of AXES) {
      setText($(`residual-${axis}`), signed(frame[`${axis}_error_mm`]));
      setText($(`predictor-${axis}`), frame.predictors?.[axis] ?? DASH);
      setText($(`predictor-error-${axis}`), fixed(frame.predictor_error_mm?.[axis]));
    }
    this.setBeam(Boolean(frame.beam_on));
    this.setCompensating(Boolean(frame.compensating), compensationDetail(frame));
  }

  /** Latency per axis from /api/status; while telemetry is stale, beam and compensation too. */
  showStatus(status) {
    for (const axis of AXES) {
      const figures = status.axes?.[axis] ?? {};
      const estimate = fixed(figures.latency_estimate_s, 3);
      const configured = fixed(figures.latency_s, 3);
      setText($("latency-estimate").querySelector(`[data-axis="${axis}"]`), estimate === DASH ? DASH : `${estimate} s`);
      setText($("latency-configured").querySelector(`[data-axis="${axis}"]`), configured === DASH ? DASH : `${configured} s`);
    }
    this.statusAt = performance.now();
    if (this.stale) {
      this.setBeam(status.beam === "on");
      this.setCompensating(Boolean(status.compensating), "from the 1 s status");
    }
  }

  /** Stale: no telemetry frame for a while (the readouts are greyed and marked); unknown:
   * no recent status either (beam and compensation are dimmed too). */
  setStale(stale) {
    const unknown = stale && performance.now() - this.statusAt > STATUS_FRESH_MS;
    if (stale !== this.stale) this.root.dataset.stale = String(stale);
    if (unknown !== this.unknown) this.root.dataset.unknown = String(unknown);
    this.stale = stale;
    this.unknown = unknown;
  }

  reset() {
    for (const axis of AXES) {
      for (const id of [`residual-${axis}`, `predictor-${axis}`, `predictor-error-${axis}`]) setText($(id), DASH);
    }
    for (const row of [$("latency-estimate"), $("latency-configured")]) {
      for (const cell of row.querySelectorAll("[data-axis]")) setText(cell, DASH);
    }
    this.setBeam(false);
    this.setCompensating(false, "");
    this.statusAt = -Infinity;
    this.stale = true;
    this.unknown = true;
    this.root.dataset.stale = "true";
    this.root.dataset.unknown = "true";
  }
}
