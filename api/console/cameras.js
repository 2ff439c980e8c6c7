// The camera grid: a tile per camera with a thumbnail, its counters and a
// condition badge (text and colour), and a larger preview on demand.
//
// Thumbnails cost the capture: each one copies a frame out of ingest. So
// they are fetched one at a time, round-robin, at most MAX_PREVIEWS_PER_S
// over all tiles, only while a take runs (and one round after it ends),
// and a 429 from the daemon pauses them for its Retry-After.

import { get } from "./api.js";
import { current, on, lightsMayBeOn, FINAL } from "./state.js";

const $ = (id) => document.getElementById(id);

export const MAX_PREVIEWS_PER_S = 10;
const THUMB_WIDTH_PX = 96;
const DIALOG_WIDTH_PX = 512;
const COUNTERS_POLL_MS = 1000;

const CONDITIONS = {
  ok: "ok",
  waiting: "waiting",
  behind: "behind",
  stalled: "stalled",
  incomplete: "incomplete",
  unknown: "unknown",
};

/** camera id -> {tile, img, counts, badge, url} */
const tiles = new Map();
let order = [];
/** Index into `order` of the next tile to refresh. */
let next = 0;
/** Requests made; every fourth goes to the open dialog. */
let slots = 0;
/** True while the pump's loop runs (fetching, or waiting for its slot). */
let pumping = false;
/** One more round once the take has ended and the daemon let it go. */
let finalRound = false;
/**
 * True once the take is being stopped (Stop or Abort was pressed, or every
 * planned frame is triggered): its cameras are closing and have no frame
 * to give until the daemon has let the take go.
 */
let ending = false;
let pausedUntil = 0;
let dialogCamera = null;
let countersHandle = null;

function tile(camera) {
  const el = document.createElement("div");
  el.className = "tile";
  el.tabIndex = 0;
  el.setAttribute("role", "button");
  el.dataset.camera = String(camera.id);
  const title = document.createElement("span");
  title.className = "tile-title";
  title.textContent = `cam ${camera.id}${camera.node ? ` (${camera.node})` : ""}`;
  const img = document.createElement("img");
  img.alt = `camera ${camera.id} thumbnail`;
  img.width = THUMB_WIDTH_PX;
  const counts = document.createElement("span");
  counts.className = "counts";
  counts.textContent = "no frames yet";
  const badge = document.createElement("span");
  badge.className = "condition cond-unknown";
  badge.textContent = "idle";
  el.append(title, img, counts, badge);
  el.setAttribute("aria-label", `camera ${camera.id}: idle; open a larger preview`);
  el.addEventListener("click", () => openDialog(camera.id));
  el.addEventListener("keydown", (e) => {
    if (e.key === "Enter" || e.key === " ") {
      e.preventDefault();
      openDialog(camera.id);
    }
  });
  return { el, img, counts, badge, url: null };
}

/** Replaces `img`'s object URL with one for `blob`, revoking the old one. */
function setImage(img, blob, holder) {
  const url = URL.createObjectURL(blob);
  img.src = url;
  if (holder.url) URL.revokeObjectURL(holder.url);
  holder.url = url;
}

/** One preview request; resolves to a Blob, or null when there is none. */
async function preview(id, width) {
  const response = await fetch(`/api/v1/cameras/${id}/preview.png?max_width=${width}`, {
    cache: "no-store",
  });
  if (response.status === 429) {
    const seconds = Number(response.headers.get("Retry-After")) || 1;
    pausedUntil = Date.now() + seconds * 1000;
    return null;
  }
  return response.ok ? response.blob() : null;
}

/** Thumbnails are wanted while lights may be on, and for a round after. */
function wanted() {
  return (current.state === "capturing" && !ending) || (finalRound && FINAL.has(current.state));
}

/** The pump's state on the page (`data-thumbnails`), for tests and styles. */
function setPumping(on) {
  pumping = on;
  document.body.dataset.thumbnails = on ? "running" : "idle";
}

async function pumpOnce() {
  if (!wanted() || order.length === 0) {
    setPumping(false);
    return;
  }
  const started = Date.now();
  const wait = pausedUntil - started;
  if (wait > 0) {
    setTimeout(pumpOnce, wait);
    return;
  }
  let id;
  let width = THUMB_WIDTH_PX;
  slots += 1;
  if (dialogCamera !== null && slots % 4 === 0) {
    // The open dialog gets every fourth slot of the same budget.
    id = dialogCamera;
    width = DIALOG_WIDTH_PX;
  } else {
    id = order[next % order.length];
    next += 1;
  }
  const blob = await preview(id, width).catch(() => null);
  if (blob) {
    if (width === DIALOG_WIDTH_PX) setImage($("dialog-image"), blob, dialogHolder);
    else setImage(tiles.get(id).img, blob, tiles.get(id));
  }
  if (next % order.length === 0 && FINAL.has(current.state) && finalRound) {
    finalRound = false;
    // Says on the page which take's thumbnails are final (for tests).
    document.body.dataset.finalThumbnails = current.takeId;
  }
  const spacing = 1000 / MAX_PREVIEWS_PER_S - (Date.now() - started);
  setTimeout(pumpOnce, Math.max(0, spacing));
}

/** One loop at most, so one request in flight at most. */
function startPump() {
  if (!pumping) {
    setPumping(true);
    pumpOnce();
  }
}

const dialogHolder = { url: null };

async function openDialog(id) {
  dialogCamera = id;
  const dialog = $("camera-dialog");
  $("dialog-title").textContent = `Camera ${id}`;
  $("dialog-text").textContent = tiles.get(id).counts.textContent;
  // Never show the previous camera's picture under this one's title.
  $("dialog-image").removeAttribute("src");
  if (dialogHolder.url) URL.revokeObjectURL(dialogHolder.url);
  dialogHolder.url = null;
  if (!dialog.open) dialog.showModal();
  // When nothing is running the pump is idle: fetch the larger one once.
  if (!pumping) {
    const blob = await preview(id, DIALOG_WIDTH_PX).catch(() => null);
    if (blob) setImage($("dialog-image"), blob, dialogHolder);
  }
}

function showCounters(report) {
  for (const c of report.cameras) {
    const t = tiles.get(c.camera);
    if (!t) continue;
    const condition = CONDITIONS[c.condition] || "unknown";
    t.counts.textContent =
      `${c.frames_captured} frames, ${c.frames_missing} missing, ${c.frames_mismatched} mismatched`;
    t.badge.textContent = condition;
    t.badge.className = `condition cond-${condition}`;
    t.el.classList.toggle("warn", condition === "behind");
    t.el.classList.toggle("alarm", condition === "stalled" || condition === "incomplete");
    t.el.setAttribute("aria-label", `camera ${c.camera}: ${condition}, ${t.counts.textContent}`);
    if (c.camera === dialogCamera) {
      $("dialog-text").textContent = `${condition}: ${t.counts.textContent}`;
    }
  }
}

async function pollCounters() {
  countersHandle = null;
  const id = current.takeId;
  if (id === null) return;
  const answer = await get(`/api/v1/takes/${encodeURIComponent(id)}/cameras`);
  if (answer.ok) showCounters(answer.json);
  if (lightsMayBeOn()) countersHandle = setTimeout(pollCounters, COUNTERS_POLL_MS);
}

/**
 * The final state is announced while the take's cameras are still being
 * closed, and previews of it answer 404 until the daemon has let the take
 * go (`active_take` null in its health); it says so again then.
 */
async function afterEnd(m) {
  if (m.event !== "state" || m.take_id !== current.takeId || !FINAL.has(m.state)) return;
  const health = await get("/api/v1/health");
  if (!health.ok || health.json.active_take != null) return;
  if (!finalRound) {
    finalRound = true;
    next = 0;
    startPump();
  }
}

export function setupCameras(cameras) {
  const grid = $("camera-grid");
  for (const camera of cameras) {
    const t = tile(camera);
    tiles.set(camera.id, t);
    grid.append(t.el);
  }
  order = cameras.map((c) => c.id);
  $("cameras-title").textContent = `Cameras (${cameras.length})`;
  $("camera-dialog").addEventListener("close", () => {
    dialogCamera = null;
  });
  on("event", afterEnd);
  on("ending", () => {
    ending = true;
  });
  on("status", (status) => {
    if (status.frames_triggered >= status.frames_planned) ending = true;
  });
  let shown = null;
  on("take", (take) => {
    if (take.takeId !== shown) {
      shown = take.takeId;
      // Only the take's cameras have frames to show.
      const inTake = new Set(take.cameras);
      order = cameras.map((c) => c.id).filter((id) => inTake.has(id));
      next = 0;
      finalRound = false;
      ending = false;
    }
    if (wanted()) startPump();
    if (FINAL.has(take.state)) {
      // The final counts, whatever poll was pending.
      clearTimeout(countersHandle);
      pollCounters();
    } else if (take.state === "capturing" && countersHandle === null) {
      pollCounters();
    }
  });
}
