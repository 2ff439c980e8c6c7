// Pure helpers: units for people, and the camera list syntax.

const UNITS = ["B", "KB", "MB", "GB", "TB", "PB"];

/** 1234567 -> "1.23 MB" (SI units, as disks are sold). */
export function bytes(n) {
  if (!Number.isFinite(n) || n < 0) return "–";
  let unit = 0;
  while (n >= 1000 && unit < UNITS.length - 1) {
    n /= 1000;
    unit += 1;
  }
  const digits = unit === 0 ? 0 : n >= 100 ? 0 : n >= 10 ? 1 : 2;
  return `${n.toFixed(digits)} ${UNITS[unit]}`;
}

/** 75 -> "1:15"; 3725 -> "1:02:05". */
export function clock(seconds) {
  if (!Number.isFinite(seconds) || seconds < 0) return "–";
  const s = Math.floor(seconds);
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  const rest = String(s % 60).padStart(2, "0");
  return h > 0 ? `${h}:${String(m).padStart(2, "0")}:${rest}` : `${m}:${rest}`;
}

export function watts(w) {
  return Number.isFinite(w) ? `${w.toFixed(1)} W` : "–";
}

/** The largest camera list a form accepts; the dome has a few hundred. */
const MAX_CAMERAS = 4096;

/**
 * "all" or "" -> null (every camera); "0-9,12" -> [0..9, 12].
 * Throws an Error saying what is wrong, for the cameras field.
 */
export function parseCameras(text) {
  const t = text.trim().toLowerCase();
  if (t === "" || t === "all") return null;
  const ids = [];
  for (const part of t.split(",").map((p) => p.trim())) {
    const m = /^(\d+)(?:\s*-\s*(\d+))?$/.exec(part);
    if (!m) throw new Error(`"${part}" is not a camera id or a range like 0-9`);
    const lo = Number(m[1]);
    const hi = m[2] === undefined ? lo : Number(m[2]);
    if (hi < lo) throw new Error(`the range "${part}" runs backwards`);
    if (ids.length + hi - lo + 1 > MAX_CAMERAS) {
      throw new Error(`more than ${MAX_CAMERAS} cameras`);
    }
    for (let id = lo; id <= hi; id += 1) ids.push(id);
  }
  return ids;
}
