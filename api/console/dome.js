// The dome's lights on an equirectangular map (x = (lon + 180) / 360,
// y = (90 - lat) / 180, as `lightstage plan --preview`), lit as the
// current step says.
//
// Photosensitivity: a fully-lit step is never drawn (the map keeps the last
// pattern step and a steady badge says how often fully-lit frames come),
// and every pattern step lights the same number of lights, so the map's
// overall brightness does not follow the dome's flash.

import { get } from "./api.js";
import { current, on, lightsMayBeOn } from "./state.js";

const $ = (id) => document.getElementById(id);

const STEP_POLL_MS = 250;
const DOT_RADIUS_PX = 4.5;

let lights = [];
let handle = null;

function drawGrid(ctx, w, h) {
  ctx.fillStyle = "#101418";
  ctx.fillRect(0, 0, w, h);
  ctx.strokeStyle = "#2b3640";
  ctx.lineWidth = 1;
  for (let lon = -180; lon <= 180; lon += 30) {
    const x = ((lon + 180) / 360) * w;
    ctx.beginPath();
    ctx.moveTo(x, 0);
    ctx.lineTo(x, h);
    ctx.stroke();
  }
  for (let lat = -60; lat <= 60; lat += 30) {
    const y = ((90 - lat) / 180) * h;
    ctx.beginPath();
    ctx.moveTo(0, y);
    ctx.lineTo(w, y);
    ctx.stroke();
  }
  ctx.fillStyle = "#8a99a6";
  ctx.font = "12px sans-serif";
  ctx.fillText("equator", 4, h / 2 - 4);
  ctx.fillText("top of the dome", 4, 14);
}

/** Draws every light; `planned`/`latched` map light id -> level. */
function draw(planned, latched) {
  const canvas = $("dome-map");
  const ctx = canvas.getContext("2d");
  const { width: w, height: h } = canvas;
  drawGrid(ctx, w, h);
  for (const light of lights) {
    const x = light.x * w;
    const y = light.y * h;
    const level = planned.get(light.id) || 0;
    ctx.beginPath();
    ctx.arc(x, y, DOT_RADIUS_PX, 0, 2 * Math.PI);
    if (level > 0) {
      ctx.fillStyle = `rgba(255, 214, 90, ${0.35 + 0.65 * level})`;
      ctx.fill();
    } else {
      ctx.strokeStyle = "#55616b";
      ctx.lineWidth = 1;
      ctx.stroke();
    }
    const got = latched ? latched.get(light.id) || 0 : 0;
    if (got > 0) {
      ctx.beginPath();
      ctx.arc(x, y, DOT_RADIUS_PX + 2.5, 0, 2 * Math.PI);
      ctx.strokeStyle = "#4fd1ff";
      ctx.lineWidth = 1 + got;
      ctx.stroke();
    }
  }
}

const levels = (list) => new Map((list || []).map((l) => [l.light, l.level]));

function showStep(step) {
  const badge = $("dome-badge");
  if (step.take_id === null) {
    badge.textContent = "Idle: no lights on.";
    draw(new Map(), null);
    return;
  }
  const every = step.fully_lit_every;
  const flash = every ? `fully-lit frames every ${every} (not drawn)` : "no fully-lit frames";
  const latched = step.latched === null ? "; latched levels not reported" : "";
  badge.textContent = `Frame ${step.frame ?? "–"}, pattern ${step.pattern ?? "–"}; ${flash}${latched}`;
  if (step.kind === "fully_lit") return;
  draw(levels(step.planned), step.latched === null ? null : levels(step.latched));
}

async function poll() {
  handle = null;
  const answer = await get("/api/v1/dome/step");
  if (answer.ok) showStep(answer.json);
  // One more poll after the take ends shows the lights off.
  if (lightsMayBeOn()) handle = setTimeout(poll, STEP_POLL_MS);
}

export async function setupDome() {
  const answer = await get("/api/v1/dome");
  if (!answer.ok) {
    $("dome-badge").textContent = `The dome map is unavailable (HTTP ${answer.status}).`;
    return null;
  }
  lights = answer.json.lights;
  $("dome-title").textContent = `Dome ${answer.json.dome}: ${lights.length} lights`;
  draw(new Map(), null);
  poll();
  on("take", () => {
    if (handle === null && current.takeId !== null) poll();
  });
  return answer.json;
}
