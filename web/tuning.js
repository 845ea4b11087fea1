// The tuning panel (physicist): the current server value beside each new value; Apply sends a
// partial PUT /api/tuning of the changed fields only. Validation is the server's: a 422 is
// shown at the field it names, and nothing is changed.

import { request } from "./api.js";
import { AXES } from "./axes.js";
import { h, setText } from "./dom.js";
import { DASH } from "./format.js";

const PREDICTORS = ["none", "cv-kalman", "ridge", "ridge-3d", "nlms", "wlms", "harmonic", "auto"];
const GATING_METHODS = ["current", "predictive"];
const WEIGHT = "weight (dimensionless)";

/** The fields by dotted path (the API's shape), in groups; `auto`: "auto" is a value. */
const GROUPS = [
  {
    legend: "Timing",
    fields: [
      { path: "latency_s", label: "Latency (total)", unit: "s, or “auto”", auto: true },
      { path: "horizon_s", label: "Horizon", unit: "s" },
    ],
  },
  {
    legend: "Prediction and gating",
    fields: [
      { path: "predictor.name", label: "Predictor", options: PREDICTORS },
      { path: "gating.method", label: "Gating method", options: GATING_METHODS },
      { path: "gating.threshold_mm", label: "Gating threshold", unit: "mm" },
      { path: "gating.min_on_s", label: "Minimum beam-on time", unit: "s" },
      { path: "gating.min_off_s", label: "Minimum beam-off time", unit: "s" },
    ],
  },
  {
    legend: "Controller weights",
    fields: AXES.flatMap((axis) => [
      { path: `axes.${axis}.q`, label: `${axis}: Q (tracking)`, unit: WEIGHT },
      { path: `axes.${axis}.r`, label: `${axis}: R (control effort)`, unit: WEIGHT },
    ]),
  },
];
const FIELDS = GROUPS.flatMap((g) => g.fields);

function valueAt(object, path) {
  return path.split(".").reduce((node, key) => node?.[key], object);
}

function setAt(object, path, value) {
  const keys = path.split(".");
  const last = keys.pop();
  let node = object;
  for (const key of keys) node = node[key] ??= {};
  node[last] = value;
}

function display(value) {
  return value === null || value === undefined ? "" : String(value);
}

/** The value to send for what was typed: a number when it reads as one, "auto" where
 * allowed, else the text itself (for the server to reject, naming the field). */
function parse(field, text) {
  if (field.options) return text;
  const trimmed = text.trim();
  if (field.auto && trimmed.toLowerCase() === "auto") return "auto";
  return trimmed !== "" && Number.isFinite(Number(trimmed)) ? Number(trimmed) : trimmed;
}

/** The field a 422 location names ("axes.lat.q", or deeper, e.g. a union member of
 * latency_s), or null. */
function fieldOf(loc) {
  const path = (loc || []).slice(1).join(".");
  const matches = FIELDS.filter((f) => path === f.path || path.startsWith(`${f.path}.`));
  return matches.sort((a, b) => b.path.length - a.path.length)[0] ?? null;
}

function fieldRow(field) {
  const id = `tf-${field.path.replaceAll(".", "-")}`;
  const input = field.options
    ? h("select", { id }, ...field.options.map((o) => h("option", { value: o }, o)))
    : h("input", { id, type: "text", inputMode: "decimal", autocomplete: "off", spellcheck: false });
  input.dataset.field = field.path;
  input.setAttribute("aria-describedby", `${id}-current ${id}-unit ${id}-error`);
  return h(
    "div",
    { className: "field-row" },
    h("label", { htmlFor: id }, field.label),
    h("span", { className: "current", id: `${id}-current`, dataset: { current: field.path }, title: "current server value" }, DASH),
    input,
    h("span", { className: "unit", id: `${id}-unit` }, field.unit ?? ""),
    h("span", { className: "field-error", id: `${id}-error`, dataset: { error: field.path } }),
  );
}

export class TuningPanel {
  /** `onApplied(view)` after a successful change (the new tuning view). */
  constructor({ onApplied }) {
    this.onApplied = onApplied;
    this.running = false;
    this.current = {}; // path → the server's value
    this.form = document.getElementById("tuning-form");
    this.message = document.getElementById("tuning-message");
    this.apply = document.getElementById("tuning-apply");
    document.getElementById("tuning-fields").replaceChildren(
      ...GROUPS.map((g) => h("fieldset", {}, h("legend", {}, g.legend), ...g.fields.map(fieldRow))),
    );
    this.inputs = new Map(FIELDS.map((f) => [f.path, this.form.querySelector(`[data-field="${f.path}"]`)]));
    this.form.addEventListener("submit", (event) => {
      event.preventDefault();
      this.submit();
    });
    this.form.addEventListener("input", (event) => this.onEdit(event.target));
    document.getElementById("tuning-reset").addEventListener("click", () => this.discard());
    this.setLoaded(false);
  }

  /** Inputs and Apply stay disabled until the server's tuning has arrived: an edit typed
   * before would be overwritten, and Apply would send every (empty) field. */
  setLoaded(loaded) {
    for (const input of this.inputs.values()) input.disabled = !loaded;
    this.apply.disabled = !loaded;
  }

  start() {
    this.running = true;
  }

  stop() {
    this.running = false;
    this.current = {};
    for (const field of FIELDS) {
      this.showError(field.path, "");
      this.inputs.get(field.path).value = "";
      setText(this.form.querySelector(`[data-current="${field.path}"]`), DASH);
    }
    this.markEdited();
    this.say("");
    this.setLoaded(false);
  }

  /** Show the server's tuning view. An input the user has not edited follows the server;
   * with `overwrite`, every input does. */
  showCurrent(view, overwrite = false) {
    for (const field of FIELDS) {
      const input = this.inputs.get(field.path);
      const edited = field.path in this.current && this.isChanged(field);
      const value = valueAt(view, field.path);
      this.current[field.path] = value;
      setText(this.form.querySelector(`[data-current="${field.path}"]`), display(value) || DASH);
      if (overwrite || !edited) input.value = display(value);
    }
    this.markEdited();
    this.setLoaded(true);
  }

  isChanged(field) {
    const sent = parse(field, this.inputs.get(field.path).value);
    return sent !== this.current[field.path];
  }

  onEdit(input) {
    const path = input.dataset.field;
    if (path) this.showError(path, "");
    this.markEdited();
  }

  /** Rows whose new value differs from the current one are marked (data-edited). */
  markEdited() {
    for (const field of FIELDS) {
      const edited = field.path in this.current && this.isChanged(field);
      this.inputs.get(field.path).closest(".field-row").dataset.edited = String(edited);
    }
  }

  discard() {
    for (const field of FIELDS) {
      this.inputs.get(field.path).value = display(this.current[field.path]);
      this.showError(field.path, "");
    }
    this.markEdited();
    this.say("");
  }

  showError(path, text) {
    setText(this.form.querySelector(`[data-error="${path}"]`), text);
    const input = this.inputs.get(path);
    if (text) input.setAttribute("aria-invalid", "true");
    else input.removeAttribute("aria-invalid");
  }

  async submit() {
    const patch = {};
    const changed = FIELDS.filter((f) => this.isChanged(f));
    for (const field of changed) setAt(patch, field.path, parse(field, this.inputs.get(field.path).value));
    for (const field of FIELDS) this.showError(field.path, "");
    if (changed.length === 0) {
      this.say("no changes to apply");
      return;
    }
    this.apply.disabled = true;
    try {
      const view = await request("PUT", "/api/tuning", patch);
      if (!this.running) return;
      this.showCurrent(view, true);
      this.say("applied");
      this.onApplied(view);
    } catch (error) {
      if (this.running && error.status !== 401) this.showRejection(error);
    } finally {
      this.apply.disabled = false;
    }
  }

  /** A 422 goes to the fields it names; anything else (or an unnamed field) to the message. */
  showRejection(error) {
    if (error.status !== 422 || !Array.isArray(error.detail)) {
      this.say(`not applied: ${error.message}`, "error");
      return;
    }
    const byField = new Map();
    const general = [];
    for (const item of error.detail) {
      const field = fieldOf(item.loc);
      if (field) byField.set(field.path, [...(byField.get(field.path) ?? []), item.msg]);
      else general.push(`${(item.loc || []).slice(1).join(".") || "request"}: ${item.msg}`);
    }
    for (const [path, messages] of byField) this.showError(path, messages.join("; or "));
    const named = [...byField.keys()];
    const summary = [...named.map((p) => `${p}: ${byField.get(p).join("; or ")}`), ...general];
    this.say(`not applied (nothing changed): ${summary.join(" · ")}`, "error");
    if (named.length) this.inputs.get(named[0]).focus();
  }

  say(text, kind = "info") {
    this.message.dataset.kind = kind;
    setText(this.message, text);
  }
}
