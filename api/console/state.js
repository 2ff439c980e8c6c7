// The console's one shared state: the current take, and a bus that
// modules subscribe to instead of calling each other.

export const bus = new EventTarget();

/** Take states in which lights can be on. */
export const ACTIVE = new Set(["armed", "capturing"]);
export const FINAL = new Set(["complete", "aborted", "interrupted", "failed"]);

export const current = {
  takeId: null,
  state: null,
  framesPlanned: 0,
  /** The take's camera ids. */
  cameras: [],
  fps: 0,
  /** True from the Start click until the take ends: Abort stays offered. */
  starting: false,
};

/** Who is logged in: the token's name and scope (POST /api/v1/auth). */
export const who = { name: null, scope: null };

/** Why a viewer's controls are disabled, shown beside them. */
export const VIEWER_REASON = "needs an operator token; a viewer token may only watch";

/** Whether the token may plan, start, stop, abort and mark (operator or admin). */
export function mayOperate() {
  return who.scope === "operator" || who.scope === "admin";
}

export function setWho(name, scope) {
  Object.assign(who, { name, scope });
  emit("who", { ...who });
}

export function emit(name, detail) {
  bus.dispatchEvent(new CustomEvent(name, { detail }));
}

export function on(name, handler) {
  bus.addEventListener(name, (e) => handler(e.detail));
}

/** Lights may be on: a take is armed or capturing, or being started. */
export function lightsMayBeOn() {
  return current.takeId !== null && (current.starting || ACTIVE.has(current.state));
}

const RANK = { planned: 0, armed: 1, capturing: 2 };
const rank = (state) => (state in RANK ? RANK[state] : FINAL.has(state) ? 3 : -1);

/**
 * Moves the current take to `state` unless that is a step back: a Start
 * answer ("armed") can arrive after the SSE event that said "capturing".
 */
export function advance(takeId, state) {
  if (takeId !== current.takeId || rank(state) < rank(current.state)) return false;
  const changed = state !== current.state;
  current.state = state;
  return changed;
}
