// The status strip: loop figures from /api/status (polled at 1 Hz), latched faults, and the
// operator's compensation on/off and re-arm (POST /api/compensation).

import { request } from "./api.js";
import { h, setText } from "./dom.js";
import { DASH, fixed, localTime } from "./format.js";
import { every } from "./poller.js";

const PERIOD_MS = 1000;
const TELEMETRY_TEXT = { connecting: "connecting", live: "live", reconnecting: "reconnecting…" };

const $ = (id) => document.getElementById(id);

export class StatusPanel {
  /** `onStatus(status)` is called with every successful poll. */
  constructor({ onStatus }) {
    this.onStatus = onStatus;
    this.running = false;
    this.busy = false; // a compensation request is in flight
    this.faultsKey = "";
    this.pollFailed = false;
    this.lastStatus = null;
    this.message = $("status-message");
    $("rearm").addEventListener("click", () => this.compensation({ enabled: true, rearm: true }));
    $("compensate-on").addEventListener("click", () => this.compensation({ enabled: true }));
    $("compensate-off").addEventListener("click", () => this.compensation({ enabled: false }));
  }

  start() {
    this.running = true;
    this.stopPolling = every(PERIOD_MS, () => this.poll());
  }

  stop() {
    this.running = false;
    this.stopPolling?.();
    this.reset();
  }

  /** Fetch and show the status now (also used after an action). */
  async poll() {
    let status;
    try {
      status = await request("GET", "/api/status");
    } catch (error) {
      if (this.running && error.status !== 401) {
        this.pollFailed = true;
        $("status-strip").dataset.stale = "true";
        this.say(`Status unavailable: ${error.message} (retrying); the figures shown are old`, "error");
      }
      return;
    }
    if (!this.running) return;
    if (this.pollFailed) {
      this.pollFailed = false;
      $("status-strip").dataset.stale = "false";
      this.say("");
    }
    this.render(status);
    this.onStatus(status);
  }

  render(status) {
    this.lastStatus = status;
    const loop = status.loop ?? {};
    setText($("loop-rate"), fixed(loop.rate_hz, 1));
    setText($("loop-jitter"), fixed(loop.jitter_p99_ms, 1));
    setText($("loop-misses"), Number.isFinite(loop.deadline_misses) ? String(loop.deadline_misses) : DASH);
    setText($("drive-state"), status.drive?.state ?? DASH);
    setText($("profile-name"), status.profile ?? DASH);
    const recording = status.session !== null && status.session !== undefined;
    $("recording-indicator").hidden = !recording;
    setText($("recording-id"), recording ? `session ${status.session}` : "");
    this.renderFaults(status.faults ?? []);
    this.renderControls();
  }

  renderFaults(faults) {
    const key = JSON.stringify(faults);
    if (key === this.faultsKey) return; // unchanged: keep the list (and screen readers) quiet
    this.faultsKey = key;
    $("faults").replaceChildren(
      ...faults.map((f) =>
        h(
          "li",
          { className: "fault", dataset: { code: f.code } },
          h("strong", {}, f.code),
          " ",
          h("span", { className: "fault-message" }, f.message),
          " ",
          h("time", { dateTime: f.since }, `since ${localTime(f.since, true)}`),
        ),
      ),
    );
    $("faults-none").hidden = faults.length > 0;
    $("status-strip").dataset.faults = String(faults.length > 0);
  }

  renderControls() {
    const status = this.lastStatus;
    const faulted = Boolean(status?.faults?.length);
    $("rearm").disabled = this.busy || !faulted;
    $("compensate-on").disabled = this.busy || status === null;
    $("compensate-off").disabled = this.busy || status === null;
    $("compensate-on").setAttribute("aria-pressed", String(Boolean(status?.enabled)));
    $("compensate-off").setAttribute("aria-pressed", String(status !== null && !status.enabled));
  }

  /** Telemetry connection state: "connecting" | "live" | "reconnecting". */
  showTelemetry(state) {
    const node = $("telemetry-state");
    node.dataset.state = state;
    setText(node, TELEMETRY_TEXT[state] ?? state);
  }

  async compensation(body) {
    this.busy = true;
    this.renderControls();
    try {
      const reply = await request("POST", "/api/compensation", body);
      if (!this.running) return;
      const cleared = reply.rearmed.length ? `; re-armed ${reply.rearmed.join(", ")}` : "";
      this.say(`Compensation ${reply.enabled ? "enabled" : "disabled"}${cleared}`);
    } catch (error) {
      if (this.running && error.status !== 401) this.say(`Compensation not changed: ${error.message}`, "error");
    } finally {
      this.busy = false;
      if (this.running) {
        this.renderControls();
        await this.poll();
      }
    }
  }

  say(text, kind = "info") {
    this.message.dataset.kind = kind;
    setText(this.message, text);
  }

  reset() {
    this.lastStatus = null;
    this.busy = false;
    this.pollFailed = false;
    $("status-strip").dataset.stale = "false";
    this.faultsKey = "";
    for (const id of ["loop-rate", "loop-jitter", "loop-misses", "drive-state", "profile-name"]) setText($(id), DASH);
    $("recording-indicator").hidden = true;
    this.renderFaults([]);
    this.renderControls();
    this.showTelemetry("connecting");
    this.say("");
  }
}
