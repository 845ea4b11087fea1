// Login (OAuth2 password flow), logout, token expiry, and what the role may see: elements
// with data-min-role="operator|physicist" are hidden below that role.

import { request, requestToken, setToken, setUnauthorizedHandler } from "./api.js";

const RANK = { viewer: 1, operator: 2, physicist: 3 };

const $ = (id) => document.getElementById(id);

/** True when `role` may do what `needed` may. */
export function atLeast(role, needed) {
  return (RANK[role] ?? 0) >= RANK[needed];
}

function applyRole(role) {
  document.body.dataset.role = role ?? "";
  for (const node of document.querySelectorAll("[data-min-role]")) {
    node.hidden = !role || !atLeast(role, node.dataset.minRole);
  }
}

export class Auth {
  /** `onLogin({name, role})` once the token is held; `onLogout()` before it is dropped. */
  constructor({ onLogin, onLogout }) {
    this.onLogin = onLogin;
    this.onLogout = onLogout;
    this.user = null;
    this.form = $("login-form");
    this.error = $("login-error");
    this.form.addEventListener("submit", (event) => {
      event.preventDefault();
      this.login();
    });
    $("logout").addEventListener("click", () => {
      // The server forgets the token (the request takes it before end() drops it); the page
      // logs out whether or not that call gets through.
      request("POST", "/api/logout").catch(() => {});
      this.end("");
    });
    setUnauthorizedHandler(() => this.end("Your login has expired: please log in again."));
  }

  async login() {
    const submit = $("login-submit");
    submit.disabled = true;
    this.error.textContent = "";
    try {
      const reply = await requestToken($("login-username").value, $("login-password").value);
      setToken(reply.access_token);
      const me = await request("GET", "/api/me");
      this.begin({ name: me.name, role: me.role });
    } catch (error) {
      setToken(null);
      this.error.textContent = error.status === 0 ? "Server unreachable: try again." : error.message;
    } finally {
      submit.disabled = false;
      $("login-password").value = "";
    }
  }

  begin(user) {
    this.user = user;
    $("user-name").textContent = user.name;
    $("user-role").textContent = user.role;
    applyRole(user.role);
    this.form.hidden = true;
    $("app").hidden = false;
    this.onLogin(user);
  }

  /** Log out (or out of an expired token), with `message` on the login form. */
  end(message) {
    if (this.user === null) return;
    this.user = null;
    this.onLogout();
    setToken(null);
    applyRole(null);
    $("app").hidden = true;
    $("user-name").textContent = "";
    $("user-role").textContent = "";
    this.error.textContent = message;
    this.form.hidden = false;
    $("login-username").focus();
  }
}
