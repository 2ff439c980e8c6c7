// Status: disk free and write rate, nodes, recent events, the takes list.

import { get } from "./api.js";
import { bytes } from "./format.js";
import { on, FINAL } from "./state.js";

const $ = (id) => document.getElementById(id);

/** The events list keeps this many, newest first. */
export const EVENTS_KEPT = 50;
const STORAGE_POLL_MS = 2000;
const DEVICES_POLL_MS = 2000;
/** The devices table lists at most this many of those not present. */
export const DEVICES_SHOWN = 40;

function describe(m) {
  switch (m.event) {
    case "state":
      return `${m.take_id}: ${m.state}${m.reason ? ` (${m.reason})` : ""}`;
    case "segment":
      return `${m.take_id}: segment ${m.name} ${m.edge}${m.frame == null ? "" : ` at frame ${m.frame}`}`;
    case "fault":
      return `FAULT ${m.take_id}: ${m.device} ${m.code}: ${m.message}`;
    case "lagged":
      return `the console fell behind and missed ${m.missed} messages; refetched`;
    default:
      return JSON.stringify(m);
  }
}

function addEvent(m) {
  const li = document.createElement("li");
  li.className = m.event === "fault" ? "event fault" : "event";
  li.dataset.kind = m.event;
  const time = document.createElement("time");
  time.textContent = new Date().toLocaleTimeString("en-GB");
  li.append(time, ` ${describe(m)}`);
  const list = $("events");
  list.prepend(li);
  while (list.children.length > EVENTS_KEPT) list.lastElementChild.remove();
}

function cell(text) {
  const td = document.createElement("td");
  td.textContent = text;
  return td;
}

async function refreshTakes() {
  const answer = await get("/api/v1/takes");
  if (!answer.ok) return;
  const body = $("takes-body");
  body.replaceChildren();
  for (const t of answer.json) {
    const tr = document.createElement("tr");
    tr.dataset.take = t.take_id;
    const state = cell(t.state);
    state.className = `state state-${t.state}`;
    tr.append(
      cell(t.take_id),
      state,
      cell(t.reason || ""),
      cell(`${t.frames_triggered} / ${t.frames_planned}`),
      cell(bytes(t.bytes_written)),
    );
    body.append(tr);
  }
}

async function refreshStorage() {
  const answer = await get("/api/v1/storage");
  if (answer.ok) {
    const s = answer.json;
    $("disk-free").textContent = `${bytes(s.free_bytes)} of ${bytes(s.total_bytes)} (${s.data_dir})`;
    $("write-rate").textContent = `${bytes(s.write_bytes_per_s)}/s`;
  }
  setTimeout(refreshStorage, STORAGE_POLL_MS);
}

function deviceName(d) {
  const where = d.node ? ` on ${d.node}` : "";
  return `${d.kind.replace("_", " ")} ${d.id}${where}`;
}

/** `GET /api/v1/devices`: the counts, then the devices that are not present. */
async function refreshDevices() {
  const answer = await get("/api/v1/devices");
  if (answer.ok) {
    const list = answer.json;
    $("devices-summary").textContent =
      `${list.present} present, ${list.missing} missing, ${list.error} error`;
    const rank = { missing: 0, error: 1 };
    const devices = list.devices
      .filter((d) => d.state !== "present")
      .sort((a, b) => (rank[a.state] ?? 2) - (rank[b.state] ?? 2));
    $("devices-table").hidden = devices.length === 0;
    const body = $("devices-body");
    body.replaceChildren();
    for (const d of devices.slice(0, DEVICES_SHOWN)) {
      const tr = document.createElement("tr");
      tr.dataset.device = `${d.kind}-${d.id}`;
      const state = cell(d.state);
      state.className = `state device-${d.state}`;
      const since = d.since ? new Date(d.since).toLocaleTimeString("en-GB") : "";
      tr.append(cell(deviceName(d)), state, cell(since), cell(d.ok ? "" : d.detail));
      tr.title = d.uri;
      body.append(tr);
    }
  }
  setTimeout(refreshDevices, DEVICES_POLL_MS);
}

/** A progress event's counts in the takes list, between refetches. */
function updateTakeRow(status) {
  const row = document.querySelector(`#takes-body tr[data-take="${CSS.escape(status.take_id)}"]`);
  if (!row) return;
  row.cells[3].textContent = `${status.frames_triggered} / ${status.frames_planned}`;
  row.cells[4].textContent = bytes(status.bytes_written);
}

function showNodes(status) {
  if (!status.nodes || status.nodes.length === 0) return;
  const list = $("nodes");
  list.replaceChildren();
  for (const n of status.nodes) {
    const li = document.createElement("li");
    li.textContent = `${n.name}: ${n.state}, ${n.cameras.length} cameras, ` +
      `${n.frames_captured} frames, ${n.frames_missing} missing`;
    list.append(li);
  }
}

export function setupStatus() {
  on("event", addEvent);
  on("event", (m) => {
    if (m.event === "state") refreshTakes();
  });
  on("take", (take) => {
    if (take.state === "planned" || FINAL.has(take.state)) refreshTakes();
  });
  on("status", (status) => {
    showNodes(status);
    updateTakeRow(status);
    if (status.write_bytes_per_s !== undefined) {
      $("write-rate").textContent = `${bytes(status.write_bytes_per_s)}/s`;
    }
  });
  refreshTakes();
  refreshStorage();
  refreshDevices();
}
