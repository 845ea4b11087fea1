// Text formatting of measured values for the page (units are added by the markup).

export const DASH = "–";

function finite(value) {
  return typeof value === "number" && Number.isFinite(value);
}

/** Signed fixed-point ("+0.12", "-1.05"); a value that rounds to zero is "+0.00". */
export function signed(value, digits = 2) {
  if (!finite(value)) return DASH;
  const text = Math.abs(value).toFixed(digits);
  return (value < 0 && Number(text) !== 0 ? "-" : "+") + text;
}

/** Unsigned fixed-point, or "–" for null / non-finite. */
export function fixed(value, digits = 2) {
  return finite(value) ? value.toFixed(digits) : DASH;
}

/** An ISO timestamp as local "YYYY-MM-DD HH:MM:SS" (or "HH:MM:SS" with `timeOnly`). */
export function localTime(iso, timeOnly = false) {
  if (!iso) return DASH;
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  const p = (n) => String(n).padStart(2, "0");
  const time = `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
  return timeOnly ? time : `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${time}`;
}

/** Any JSON value as short text: objects as "key=value, …". */
export function brief(value) {
  if (value === null || value === undefined) return DASH;
  if (Array.isArray(value)) return value.length ? value.map(brief).join(", ") : "none";
  if (typeof value === "object") {
    return Object.entries(value).map(([k, v]) => `${k}=${brief(v)}`).join(", ");
  }
  return String(value);
}
