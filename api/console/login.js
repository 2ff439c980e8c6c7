// Login: the pasted token is checked with POST /api/v1/auth, which names
// its token and scope and sets the session cookie that the event stream
// (EventSource sends no header) uses. Only then is the token kept.

import { call, setToken, token } from "./api.js";
import { setWho } from "./state.js";

const $ = (id) => document.getElementById(id);

/** Logs in with `bearer`: the answer's status, and who it is on 200. */
async function authenticate(bearer) {
  const answer = await call("POST", "/api/v1/auth", { bearer });
  if (answer.status === 200 && answer.json) {
    setWho(answer.json.token, answer.json.scope);
  }
  return answer.status;
}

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
    setWho(null, null);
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
    const status = await authenticate(pasted);
    if (status === 200) {
      setToken(pasted);
      $("token").value = "";
      enter();
    } else if (status === 401) {
      $("login-error").textContent = "Wrong token: the daemon refused it.";
      $("token").select();
    } else if (status === 429) {
      $("login-error").textContent =
        "Too many wrong tokens from this computer: the daemon refuses it for a minute.";
    } else {
      $("login-error").textContent = `The daemon answered HTTP ${status}.`;
    }
  });
  // Logging out ends the cookie's session on the daemon too, so the
  // browser keeps nothing that still reads.
  $("logout").addEventListener("click", async () => {
    await call("POST", "/api/v1/logout");
    leave("Logged out.");
  });
  window.addEventListener("lightstage-unauthorized", () =>
    leave("The daemon no longer accepts the token; paste it again."),
  );

  // A reload keeps the tab's token: log in with it again for a fresh
  // cookie and the scope.
  const kept = token();
  if (kept) {
    authenticate(kept).then((status) =>
      status === 200 ? enter() : leave("The daemon no longer accepts the token; paste it again."),
    );
  } else {
    $("token").focus();
  }
}
