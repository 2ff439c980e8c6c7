// Login: the pasted token is checked with POST /api/v1/auth (204 or 401)
// before it is kept.

import { call, setToken, token } from "./api.js";

const $ = (id) => document.getElementById(id);

/** Shows the login until a right token is in; then calls `onLogin` once. */
export function setupLogin(onLogin) {
  let started = false;
  const enter = () => {
    $("login").hidden = true;
    $("app").hidden = false;
    $("logout").hidden = false;
    if (!started) {
      started = true;
      onLogin();
    }
  };
  const leave = (why) => {
    setToken(null);
    $("app").hidden = true;
    $("login").hidden = false;
    $("logout").hidden = true;
    $("login-error").textContent = why;
    $("token").focus();
  };

  $("login-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const pasted = $("token").value.trim();
    $("login-error").textContent = "";
    if (pasted === "") {
      $("login-error").textContent = "Paste the token first.";
      return;
    }
    const answer = await call("POST", "/api/v1/auth", { bearer: pasted });
    if (answer.status === 204) {
      setToken(pasted);
      $("token").value = "";
      enter();
    } else if (answer.status === 401) {
      $("login-error").textContent = "Wrong token: the daemon refused it.";
      $("token").select();
    } else {
      $("login-error").textContent = `The daemon answered HTTP ${answer.status}.`;
    }
  });
  $("logout").addEventListener("click", () => leave("Logged out."));
  window.addEventListener("lightstage-unauthorized", () =>
    leave("The daemon no longer accepts the token; paste it again."),
  );

  if (token()) enter();
  else $("token").focus();
}
