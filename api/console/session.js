// The session form, the plan summary, Start/Stop and the segment marks.

import { message, post } from "./api.js";
import { bytes, parseCameras, watts } from "./format.js";
import { current, emit, on, advance, mayOperate, who, ACTIVE, FINAL, VIEWER_REASON } from "./state.js";

const $ = (id) => document.getElementById(id);

/** ApiError `field` -> the input the message goes beside. */
const FIELD_INPUTS = {
  "pattern.kind": "kind",
  "pattern.k": "k",
  duration: "duration",
  "duration.seconds": "duration",
  "duration.frames": "duration",
  cameras: "cameras",
  exposure_us: "exposure",
  gain_db: "gain",
  fps: "fps",
  photosensitivity_acknowledged: "ack",
};

/** The input named by an ApiError field (`cameras[3]` is `cameras`). */
export function inputFor(field) {
  if (!field) return null;
  const base = field.replace(/\[\d+\]$/, "");
  return FIELD_INPUTS[base] || null;
}

function clearErrors() {
  for (const el of document.querySelectorAll("#session-form .field-error")) {
    el.textContent = "";
  }
  for (const el of document.querySelectorAll("#session-form [aria-invalid]")) {
    el.removeAttribute("aria-invalid");
  }
  $("form-error").textContent = "";
}

/** `text` after its field, unless it already starts with it (as the
 * API's messages do): each error says its field once. */
export function nameOnce(field, text) {
  if (text.startsWith(`${field}: `) || text.startsWith(`\`${field}\`: `)) return text;
  return `${field}: ${text}`;
}

function showError(field, text) {
  const input = inputFor(field);
  if (input === null) {
    $("form-error").textContent = field ? nameOnce(field, text) : text;
    return;
  }
  $(`${input}-error`).textContent = text;
  $(input).setAttribute("aria-invalid", "true");
  $(input).focus();
}

function number(id) {
  const text = $(id).value.trim();
  return text === "" ? NaN : Number(text);
}

/** The SessionConfig the form describes; throws {field, message}. */
function config() {
  const body = {
    pattern: { kind: $("kind").value, k: number("k") },
    duration: { [$("duration-unit").value]: number("duration") },
    fps: number("fps"),
    exposure_us: number("exposure"),
    gain_db: number("gain"),
    photosensitivity_acknowledged: $("ack").checked,
  };
  try {
    const cameras = parseCameras($("cameras").value);
    if (cameras !== null) body.cameras = cameras;
  } catch (e) {
    throw { field: "cameras", message: e.message };
  }
  for (const [field, value] of [
    ["pattern.k", body.pattern.k],
    ["duration", Object.values(body.duration)[0]],
    ["fps", body.fps],
    ["exposure_us", body.exposure_us],
    ["gain_db", body.gain_db],
  ]) {
    if (!Number.isFinite(value)) throw { field, message: "enter a number" };
  }
  return body;
}

function showSummary(created) {
  const plan = created.plan || {};
  const rows = [
    ["Take", created.take_id],
    ["Pattern", plan.pattern],
    ["Frames", created.frames_planned.toLocaleString("en")],
    ["Length", `${(plan.duration_s || 0).toFixed(1)} s at ${plan.fps} fps`],
    ["Cameras", String(created.cameras.length)],
    ["On disk", bytes(created.bytes_planned)],
    ["Peak power", watts(created.peak_power_w)],
    ["Mean power", watts(created.mean_power_w)],
    ["Fully-lit flash", plan.flash_hz ? `${plan.flash_hz.toFixed(1)} Hz` : "none"],
  ];
  const list = $("summary-list");
  list.replaceChildren();
  for (const [name, value] of rows) {
    const dt = document.createElement("dt");
    dt.textContent = name;
    const dd = document.createElement("dd");
    dd.textContent = value;
    list.append(dt, dd);
  }
  const warnings = $("summary-warnings");
  warnings.replaceChildren();
  // The answer's warnings include the plan's; a set in case of overlap.
  const all = [...new Set([...created.warnings, ...(plan.warnings || [])])];
  for (const w of all.length ? all : ["no warnings"]) {
    const li = document.createElement("li");
    li.textContent = w;
    warnings.append(li);
  }
  $("summary").hidden = false;
}

async function plan(e) {
  e.preventDefault();
  clearErrors();
  let body;
  try {
    body = config();
  } catch (bad) {
    showError(bad.field, bad.message);
    return;
  }
  $("plan").disabled = true;
  try {
    const answer = await post("/api/v1/sessions", body);
    if (answer.status === 201) {
      Object.assign(current, {
        takeId: answer.json.take_id,
        state: "planned",
        framesPlanned: answer.json.frames_planned,
        cameras: answer.json.cameras,
        fps: body.fps,
        starting: false,
      });
      showSummary(answer.json);
      emit("take", { ...current });
    } else {
      $("summary").hidden = true;
      showError(answer.json && answer.json.field, message(answer));
    }
  } finally {
    $("plan").disabled = !mayOperate();
  }
}

/** Start, Stop and Abort: POST, then the SSE state events move the UI. */
async function control(action) {
  $("control-error").textContent = "";
  const id = current.takeId;
  if (id === null) return;
  if (action === "start") {
    current.starting = true;
    emit("take", { ...current });
  } else {
    emit("ending", id);
  }
  const answer = await post(`/api/v1/takes/${encodeURIComponent(id)}/${action}`);
  if (action === "start") current.starting = false;
  if (answer.ok && answer.json) {
    advance(answer.json.take_id, answer.json.state);
  } else if (!answer.ok) {
    $("control-error").textContent = `${action}: ${message(answer)}`;
  }
  emit("take", { ...current });
}

async function mark(edge) {
  const name = $("segment-name").value.trim();
  $("segment-error").textContent = "";
  if (current.takeId === null || current.state !== "capturing" || !mayOperate()) return;
  const answer = await post(`/api/v1/takes/${encodeURIComponent(current.takeId)}/segments`, {
    name,
    edge,
  });
  if (answer.status !== 204) $("segment-error").textContent = `mark ${edge}: ${message(answer)}`;
}

/** `[` and `]` mark a segment, unless the operator is typing. */
function shortcut(e) {
  if (e.ctrlKey || e.altKey || e.metaKey) return;
  const target = e.target;
  if (target instanceof HTMLElement && target.closest("input, textarea, select, [contenteditable]")) {
    return;
  }
  if (e.key === "[" || e.key === "]") {
    e.preventDefault();
    mark(e.key === "[" ? "start" : "end");
  }
}

/** The controls a viewer token may not use, and what each does. */
const OPERATOR_CONTROLS = {
  plan: "Planning a session",
  start: "Start",
  stop: "Stop",
  abort: "Abort",
  "mark-start": "Marking a segment",
  "mark-end": "Marking a segment",
};

/** A viewer's controls stay disabled, each saying why (its title, and the
 * note in the bar that never scrolls away). */
function renderScope() {
  const viewer = who.scope !== null && !mayOperate();
  for (const [id, what] of Object.entries(OPERATOR_CONTROLS)) {
    if (viewer) {
      $(id).disabled = true;
      $(id).title = `${what} ${VIEWER_REASON}.`;
    } else {
      $(id).removeAttribute("title");
    }
  }
  const note = $("scope-note");
  note.hidden = !viewer;
  note.textContent = viewer
    ? `${who.name} is a viewer token: it may only watch. Planning, Start, Stop, Abort and ` +
      "segment marks need an operator token."
    : "";
}

function render() {
  const { takeId, state } = current;
  const capturing = state === "capturing";
  const operate = mayOperate();
  $("start").disabled = !operate || takeId === null || state !== "planned" || current.starting;
  $("stop").disabled = !operate || takeId === null || !(state === "planned" || ACTIVE.has(state));
  $("mark-start").disabled = !operate || !capturing;
  $("mark-end").disabled = !operate || !capturing;
  // A new session may be planned while nothing is running.
  $("plan").disabled = !operate || ACTIVE.has(state) || current.starting;
  if (FINAL.has(state)) $("summary").hidden = true;
  renderScope();
}

export function setupSession() {
  $("session-form").addEventListener("submit", plan);
  $("start").addEventListener("click", () => control("start"));
  $("stop").addEventListener("click", () => control("stop"));
  $("abort").addEventListener("click", () => control("abort"));
  $("mark-start").addEventListener("click", () => mark("start"));
  $("mark-end").addEventListener("click", () => mark("end"));
  document.addEventListener("keydown", shortcut);
  on("take", render);
  on("who", render);
  render();
}
