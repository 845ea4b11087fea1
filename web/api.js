// HTTP calls to the couchtrack API. Holds the bearer token in memory only (this module's
// variable; never in storage or cookies) and reports an expired token once.

let token = null;
let onUnauthorized = () => {};

/** A failed call: `status` is the HTTP status (0 when the server was not reached), `detail`
 * the server's `detail` (a string, or FastAPI's list of validation errors). */
export class ApiError extends Error {
  constructor(status, detail, message) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
  }
}

export function setToken(value) {
  token = value;
}

export function getToken() {
  return token;
}

/** `handler()` is called when a call made with the current token gets 401. */
export function setUnauthorizedHandler(handler) {
  onUnauthorized = handler;
}

function messageOf(status, detail, statusText) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail) && detail.length > 0) {
    return detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
  }
  return `HTTP ${status} ${statusText}`.trim();
}

async function send(path, init) {
  const sentWith = token;
  const headers = new Headers(init.headers || {});
  if (sentWith) headers.set("Authorization", `Bearer ${sentWith}`);
  let response;
  try {
    response = await fetch(path, { ...init, headers });
  } catch {
    throw new ApiError(0, null, "server unreachable");
  }
  if (response.ok) return response;
  let detail = null;
  try {
    detail = (await response.json()).detail ?? null;
  } catch {
    // not JSON: keep the status line
  }
  // Only a 401 for the token still held means "expired" (not a late reply to an old one).
  if (response.status === 401 && sentWith !== null && sentWith === token) onUnauthorized();
  throw new ApiError(response.status, detail, messageOf(response.status, detail, response.statusText));
}

/** A JSON call; `body` (if given) is sent as JSON. Resolves to the decoded reply (null for
 * an empty one). */
export async function request(method, path, body) {
  const init = { method, headers: { Accept: "application/json" } };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await send(path, init);
  const text = await response.text();
  return text ? JSON.parse(text) : null;
}

/** GET `path` as a Blob (for downloads that need the bearer header). */
export async function requestBlob(path) {
  const response = await send(path, { method: "GET" });
  return response.blob();
}

/** OAuth2 password flow: POST /api/token, form-encoded. Resolves to `{access_token, role,
 * expires_in, …}`; does not store the token. */
export async function requestToken(username, password) {
  const response = await send("/api/token", {
    method: "POST",
    headers: { "Content-Type": "application/x-www-form-urlencoded", Accept: "application/json" },
    body: new URLSearchParams({ username, password }),
  });
  return response.json();
}
