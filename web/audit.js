// The audit trail: the recording session's entries (GET /api/sessions/{id} → audit) or, when
// none records, the newest entries of GET /api/audit?limit=50. Entries are
// {id, at, user, action, target, old, new, session_id}; a tuning entry's old/new map dotted
// field paths to values.

import { request } from "./api.js";
import { h, setText } from "./dom.js";
import { brief, localTime } from "./format.js";
import { every } from "./poller.js";

const LIMIT = 50;
const PERIOD_MS = 10000;

const $ = (id) => document.getElementById(id);

/** One "field: old → new" line per changed field (or one for the entry's target). */
function changes(entry) {
  const isMap = (v) => v !== null && typeof v === "object" && !Array.isArray(v);
  if (entry.action === "tuning" && isMap(entry.new)) {
    const old = isMap(entry.old) ? entry.old : {};
    return Object.keys(entry.new).map((field) => `${field}: ${brief(old[field])} → ${brief(entry.new[field])}`);
  }
  return [`${entry.target}: ${brief(entry.old)} → ${brief(entry.new)}`];
}

function item(entry) {
  return h(
    "li",
    { dataset: { action: entry.action } },
    h("time", { dateTime: entry.at }, localTime(entry.at)),
    " ",
    h("span", { className: "who" }, entry.user),
    " ",
    h("span", { className: "action" }, entry.action),
    // spans, not a nested list: #audit-list has exactly one li per entry
    h("span", { className: "changes" }, ...changes(entry).map((line) => h("span", { className: "change" }, line))),
  );
}

export class AuditList {
  constructor() {
    this.running = false;
    this.sessionId = null;
    this.list = $("audit-list");
    this.source = $("audit-source");
  }

  start() {
    this.running = true;
    this.stopPolling = every(PERIOD_MS, () => this.refresh());
  }

  stop() {
    this.running = false;
    this.stopPolling?.();
    this.sessionId = null;
    this.list.replaceChildren();
    setText(this.source, "");
  }

  /** The recording session (null: none); a change refreshes the list. */
  setSession(id) {
    if ((id ?? null) === this.sessionId) return;
    this.sessionId = id ?? null;
    this.refresh();
  }

  async refresh() {
    const sessionId = this.sessionId;
    let entries;
    try {
      entries =
        sessionId === null
          ? await request("GET", `/api/audit?limit=${LIMIT}`)
          : [...(await request("GET", `/api/sessions/${sessionId}`)).audit].reverse(); // newest first
    } catch (error) {
      if (this.running && error.status !== 401) setText(this.source, `Audit trail unavailable: ${error.message}`);
      return;
    }
    if (!this.running || sessionId !== this.sessionId) return;
    setText(
      this.source,
      sessionId === null
        ? `No session is recording: the newest ${LIMIT} entries of the whole trail, newest first.`
        : `Changes during session ${sessionId}, newest first.`,
    );
    this.list.replaceChildren(...entries.map(item));
  }
}
