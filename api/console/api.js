// fetch with the bearer token. The token lives in sessionStorage (this tab
// only, gone when it closes) and only ever travels in a header.

const KEY = "lightstage.token";

export function token() {
  return sessionStorage.getItem(KEY);
}

export function setToken(value) {
  if (value === null) sessionStorage.removeItem(KEY);
  else sessionStorage.setItem(KEY, value);
}

/** An answer: status, the parsed JSON body (or null) and the headers. */
export async function call(method, path, { body, bearer = token() } = {}) {
  const headers = {};
  if (bearer) headers.Authorization = `Bearer ${bearer}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
    cache: "no-store",
  });
  const type = response.headers.get("Content-Type") || "";
  const json = type.startsWith("application/json") ? await response.json() : null;
  // The login checks a pasted token itself; any other 401 means the kept
  // token stopped working.
  if (response.status === 401 && path !== "/api/v1/auth") {
    window.dispatchEvent(new CustomEvent("lightstage-unauthorized"));
  }
  return { status: response.status, ok: response.ok, json, headers: response.headers };
}

export const get = (path) => call("GET", path);
export const post = (path, body) => call("POST", path, { body });

/** The ApiError's message, or a fallback naming the status. */
export function message(answer) {
  return answer.json && answer.json.message ? answer.json.message : `HTTP ${answer.status}`;
}
