// Downloads that need the bearer header: fetch → Blob → object URL → a temporary
// <a download> click.

import { requestBlob } from "./api.js";
import { h } from "./dom.js";

const REVOKE_AFTER_MS = 60000; // keep the object URL until the browser has read it

/** Fetch `path` with the token and save it as `filename`. Rejects with an ApiError. */
export async function download(path, filename) {
  const blob = await requestBlob(path);
  const url = URL.createObjectURL(blob);
  const link = h("a", { href: url, download: filename, hidden: true });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), REVOKE_AFTER_MS);
}
