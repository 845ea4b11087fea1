// The sessions panel: the list (GET /api/sessions, refreshed every few seconds), start/stop
// recording (operator), and the CSV log / JSON metadata downloads (everyone).

import { request } from "./api.js";
import { AXES } from "./axes.js";
import { download } from "./download.js";
import { h, setText } from "./dom.js";
import { DASH, fixed, localTime } from "./format.js";
import { every } from "./poller.js";
import { HOLD_TEXT } from "./readouts.js";

const PERIOD_MS = 3000;

const $ = (id) => document.getElementById(id);

/** Every hold reason of the session stats, in words. */
const HOLD_WORDS = { ...HOLD_TEXT, still: "nothing to compensate" };

/** Percent of the session an axis was held while it moved (the reasons of HOLD_TEXT:
 * learning, prediction or residual; "still" has nothing to compensate), with every reason
 * in the title. */
function heldCell(heldFraction) {
  if (!heldFraction) return h("td", { className: "num" }, DASH);
  const moving = Object.keys(HOLD_TEXT).reduce((sum, r) => sum + (heldFraction[r] ?? 0), 0);
  const reasons = Object.entries(heldFraction)
    .filter(([, fraction]) => fraction > 0)
    .map(([reason, fraction]) => `${HOLD_WORDS[reason] ?? reason} ${fixed(100 * fraction, 1)} %`);
  const title = reasons.length ? `held: ${reasons.join(", ")}` : "never held";
  return h("td", { className: "num", title }, fixed(100 * moving, 1));
}

function row(session) {
  const id = session.id;
  const axes = AXES.map((axis) => session.stats?.axes?.[axis]);
  const rmse = axes.map((stats) => h("td", { className: "num" }, fixed(stats?.rmse_mm)));
  const held = axes.map((stats) => heldCell(stats?.held_fraction));
  return h(
    "tr",
    { dataset: { sessionId: String(id) } },
    h("td", { className: "label" }, session.label),
    h("td", {}, h("time", { dateTime: session.started_at }, localTime(session.started_at))),
    h("td", { className: "num" }, fixed(session.duration_s, 1)),
    h("td", {}, h("span", { className: "chip", dataset: { status: session.status } }, session.status)),
    ...rmse,
    ...held,
    h(
      "td",
      { className: "downloads" },
      h("a", {
        className: "download-csv",
        href: `/api/sessions/${id}/log.csv`,
        download: `session-${id}.csv`,
        ariaLabel: `Download the log of session ${id} (CSV)`,
      }, "CSV"),
      " ",
      h("a", {
        className: "download-json",
        href: `/api/sessions/${id}`,
        download: `session-${id}.json`,
        ariaLabel: `Download the metadata of session ${id} (JSON)`,
      }, "JSON"),
    ),
  );
}

export class SessionsPanel {
  constructor() {
    this.running = false;
    this.activeId = null; // the recording session, null when none
    this.busy = false;
    this.listFailed = false; // the last refresh failed (its message is shown)
    this.rowKeys = new Map(); // id → JSON of the row's session, to redraw only changed rows
    this.body = $("sessions-table").tBodies[0];
    this.message = $("session-message");
    $("session-form").addEventListener("submit", (event) => {
      event.preventDefault();
      this.startRecording();
    });
    $("session-stop").addEventListener("click", () => this.stopRecording());
    this.body.addEventListener("click", (event) => this.onDownloadClick(event));
  }

  start() {
    this.running = true;
    this.renderButtons();
    this.stopPolling = every(PERIOD_MS, () => this.refresh());
  }

  stop() {
    this.running = false;
    this.stopPolling?.();
    this.activeId = null;
    this.busy = false;
    this.listFailed = false;
    this.rowKeys.clear();
    this.body.replaceChildren();
    $("sessions-empty").hidden = true; // until the first list
    $("session-label").value = "";
    this.say("");
  }

  /** The recording session id from /api/status; a change refreshes the list at once. */
  setRecording(id) {
    if ((id ?? null) !== this.activeId) this.refresh();
  }

  async refresh() {
    let sessions;
    try {
      sessions = await request("GET", "/api/sessions");
    } catch (error) {
      if (this.running && error.status !== 401) {
        this.listFailed = true;
        this.say(`Sessions unavailable: ${error.message} (retrying)`, "error");
      }
      return;
    }
    if (!this.running) return;
    if (this.listFailed) {
      this.listFailed = false;
      this.say("");
    }
    this.render(sessions);
  }

  render(sessions) {
    const newestFirst = [...sessions].sort((a, b) => b.id - a.id);
    this.activeId = newestFirst.find((s) => s.status === "recording")?.id ?? null;
    const rows = newestFirst.map((session) => {
      const key = JSON.stringify(session);
      const existing = this.body.querySelector(`tr[data-session-id="${session.id}"]`);
      if (existing && this.rowKeys.get(session.id) === key) return existing; // keeps focus
      this.rowKeys.set(session.id, key);
      return row(session);
    });
    // Move only what is out of place, so a focused download link stays focused.
    rows.forEach((tr, i) => {
      if (this.body.children[i] !== tr) this.body.insertBefore(tr, this.body.children[i] ?? null);
    });
    while (this.body.children.length > rows.length) this.body.lastElementChild.remove();
    $("sessions-empty").hidden = rows.length > 0;
    this.renderButtons();
  }

  renderButtons() {
    $("session-start").disabled = this.busy || this.activeId !== null;
    $("session-stop").disabled = this.busy || this.activeId === null;
  }

  async startRecording() {
    const label = $("session-label").value.trim();
    await this.act(async () => {
      const { id } = await request("POST", "/api/sessions", { label });
      $("session-label").value = "";
      return `Recording session ${id}`;
    }, "Not started");
  }

  async stopRecording() {
    const id = this.activeId;
    if (id === null) return;
    await this.act(async () => {
      const info = await request("POST", `/api/sessions/${id}/stop`);
      return `Session ${id} stopped (${info.status})`;
    }, "Not stopped");
  }

  /** Run a start/stop `action` (resolving to a message), then refresh the list. */
  async act(action, failure) {
    this.busy = true;
    this.renderButtons();
    try {
      const text = await action();
      if (this.running) this.say(text);
    } catch (error) {
      if (this.running && error.status !== 401) this.say(`${failure}: ${error.message}`, "error");
    } finally {
      this.busy = false;
      if (this.running) await this.refresh();
    }
  }

  onDownloadClick(event) {
    const link = event.target.closest("a.download-csv, a.download-json");
    if (!link) return;
    event.preventDefault();
    const filename = link.getAttribute("download");
    download(link.getAttribute("href"), filename).then(
      () => this.running && this.say(`Downloaded ${filename}`),
      (error) => this.running && error.status !== 401 && this.say(`Download of ${filename} failed: ${error.message}`, "error"),
    );
  }

  say(text, kind = "info") {
    this.message.dataset.kind = kind;
    setText(this.message, text);
  }
}
