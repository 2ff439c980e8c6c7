// The take's progress from the SSE stream: frames, bar, ETA, timer, and the
// state in the fixed bar with its Abort button.

import { get } from "./api.js";
import { clock } from "./format.js";
import { current, emit, on, advance, lightsMayBeOn, mayOperate, ACTIVE, FINAL } from "./state.js";

const $ = (id) => document.getElementById(id);

let capturingSince = null;
let timerHandle = null;

/** Seconds left: frames to go over the measured rate, else the planned. */
export function etaSeconds(status, plannedFps) {
  const left = Math.max(0, status.frames_planned - status.frames_triggered);
  const fps = status.fps_achieved > 0 ? status.fps_achieved : plannedFps;
  return fps > 0 ? left / fps : NaN;
}

function showStatus(status) {
  const planned = status.frames_planned;
  const done = status.frames_triggered;
  const fraction = planned > 0 ? done / planned : 0;
  $("progress-bar").value = fraction;
  $("progress-text").textContent =
    `${done.toLocaleString("en")} / ${planned.toLocaleString("en")} frames triggered ` +
    `(${(fraction * 100).toFixed(1)} %)`;
  $("eta").textContent = FINAL.has(status.state) ? "done" : clock(etaSeconds(status, current.fps));
  // A rate nothing measured is unknown, never the planned one.
  const fpsCell = $("fps-achieved");
  const measured = status.fps_source && status.fps_source !== "none" && status.fps_achieved > 0;
  fpsCell.textContent = measured ? status.fps_achieved.toFixed(2) : "unknown";
  fpsCell.title = measured ? `measured by ${status.fps_source}` : (status.fps_reason || "not measured yet");
  $("take-missing").textContent = String(status.frames_missing + status.frames_mismatched);
}

function tick() {
  if (capturingSince !== null) $("timer").textContent = clock((Date.now() - capturingSince) / 1000);
}

/** Keeps the bar, the timer and the Abort button in step with the take. */
function render() {
  const { takeId, state } = current;
  $("take-id").textContent = takeId === null ? "No take" : `${takeId}: ${state}`;
  const lit = lightsMayBeOn();
  $("bar-state").textContent =
    takeId === null
      ? "No take"
      : lit
        ? `LIGHTS MAY BE ON: ${takeId} ${current.starting && state === "planned" ? "arming" : state}`
        : `${takeId}: ${state}`;
  document.body.classList.toggle("live", lit);
  // A viewer sees that the lights may be on, but cannot abort (the bar's
  // note says why).
  $("abort").disabled = !lit || !mayOperate();
  if (state === "capturing" && capturingSince === null) {
    capturingSince = Date.now();
    timerHandle = setInterval(tick, 1000);
  }
  if (state !== "capturing" && timerHandle !== null) {
    clearInterval(timerHandle);
    timerHandle = null;
    tick();
    capturingSince = null;
  }
}

async function refetch() {
  if (current.takeId === null) return;
  const answer = await get(`/api/v1/takes/${encodeURIComponent(current.takeId)}`);
  if (answer.ok) onStatus(answer.json);
}

/**
 * Follows a running take the console did not start (a session script's, or
 * one from before a reload), so that its Abort is still one click away;
 * never while the console's own take has its lights on.
 */
function adopt(status) {
  if (lightsMayBeOn() || !ACTIVE.has(status.state)) return false;
  Object.assign(current, {
    takeId: status.take_id,
    state: status.state,
    framesPlanned: status.frames_planned,
    cameras: status.cameras,
    fps: status.fps_achieved,
    starting: false,
  });
  emit("take", { ...current });
  return true;
}

function onStatus(status) {
  if (status.take_id !== current.takeId && !adopt(status)) return;
  showStatus(status);
  if (advance(status.take_id, status.state)) emit("take", { ...current });
  emit("status", status);
}

function listen(source, kind, handler) {
  source.addEventListener(kind, (e) => handler(JSON.parse(e.data)));
}

/** A take already running when the console opens. */
async function adoptRunning() {
  const health = await get("/api/v1/health");
  const id = health.ok ? health.json.active_take : null;
  if (id == null) return;
  const answer = await get(`/api/v1/takes/${encodeURIComponent(id)}`);
  if (answer.ok) onStatus(answer.json);
}

export function setupProgress() {
  const source = new EventSource("/api/v1/events");
  listen(source, "progress", onStatus);
  listen(source, "state", (m) => {
    emit("event", m);
    if (advance(m.take_id, m.state)) emit("take", { ...current });
    if (FINAL.has(m.state)) refetch();
  });
  listen(source, "segment", (m) => emit("event", m));
  listen(source, "fault", (m) => emit("event", m));
  listen(source, "lagged", (m) => {
    emit("event", m);
    refetch();
  });
  on("take", (take) => {
    if (take.state === "planned") {
      showStatus({ frames_planned: take.framesPlanned, frames_triggered: 0, fps_achieved: 0,
        frames_missing: 0, frames_mismatched: 0, state: "planned" });
      $("timer").textContent = "0:00";
    }
    render();
  });
  on("who", render);
  render();
  adoptRunning();
}
