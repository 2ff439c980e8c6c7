#!/usr/bin/env python3
"""A capture session driven over the lightstage HTTP API.

Creates a Group-5 session, starts it, marks the performance's segments
(expressions, sentence-12, range-of-motion, conversation) as the take
progresses while following the Server-Sent Events stream, waits for the take
to end, and prints its summary as JSON on stdout. Exits 0 only if the take
is `complete`.

Python 3 standard library only. Environment:
  LIGHTSTAGE_URL      the daemon (default http://127.0.0.1:8460)
  LIGHTSTAGE_TOKEN    the bearer token, sent with every request: an operator
                      token of `lightstage token add NAME --scope operator`,
                      or the daemon's single token (its LIGHTSTAGE_TOKEN, or
                      the contents of <data>/token; the daemon logs where)
  LIGHTSTAGE_SECONDS  take length in seconds (default 4)
  LIGHTSTAGE_CAMERAS  comma-separated camera ids (default: every camera)
"""

import http.client
import json
import os
import queue
import sys
import threading
import urllib.error
import urllib.parse
import urllib.request

URL = os.environ.get("LIGHTSTAGE_URL", "http://127.0.0.1:8460").rstrip("/")
TOKEN = os.environ.get("LIGHTSTAGE_TOKEN", "")
SECONDS = float(os.environ.get("LIGHTSTAGE_SECONDS", "4"))
CAMERAS = os.environ.get("LIGHTSTAGE_CAMERAS", "")

# (name, start, end) as fractions of the take's frames. Each segment is
# marked when the take's progress first reaches its start and its end.
# Progress comes every 250 ms, so the last mark must leave at least that
# much of the take after it (0.9 of a 4 s take leaves 0.4 s); a mark due
# later than the last progress event of a capturing take is never sent.
SEGMENTS = [
    ("expressions", 0.0, 0.22),
    ("sentence-12", 0.25, 0.47),
    ("range-of-motion", 0.5, 0.72),
    ("conversation", 0.75, 0.9),
]
FINAL_STATES = {"complete", "aborted", "interrupted", "failed"}
# With no event for this long, ask for the take's status instead (the
# daemon's keep-alive comments are 15 s apart).
QUIET_S = 20.0


class ApiFailure(Exception):
    def __init__(self, status, body):
        self.status = status
        self.body = body
        super().__init__(f"HTTP {status}: {json.dumps(body)}")


def log(*parts):
    print("session:", *parts, file=sys.stderr, flush=True)


def call(method, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(URL + path, data=data, method=method)
    if data is not None:
        request.add_header("Content-Type", "application/json")
    # Every call needs the token, reads too (docs/security.md).
    request.add_header("Authorization", "Bearer " + TOKEN)
    try:
        with urllib.request.urlopen(request, timeout=120) as response:
            text = response.read()
            return json.loads(text) if text else None
    except urllib.error.HTTPError as err:
        text = err.read()
        try:
            parsed = json.loads(text)
        except ValueError:
            parsed = {"message": text.decode(errors="replace")}
        raise ApiFailure(err.code, parsed) from None


def follow_events(out, ready):
    """Puts (kind, data) for every SSE message on `out`; ("closed", reason)
    when the stream ends."""
    try:
        parts = urllib.parse.urlsplit(URL)
        connection = http.client.HTTPConnection(parts.hostname, parts.port or 80, timeout=60)
        connection.request("GET", "/api/v1/events", headers={
            "Accept": "text/event-stream",
            "Authorization": "Bearer " + TOKEN,
        })
        response = connection.getresponse()
        if response.status != 200:
            out.put(("closed", f"HTTP {response.status}"))
            return
        ready.set()
        kind, data = "message", []
        while True:
            line = response.readline()
            if not line:
                out.put(("closed", "the stream ended"))
                return
            line = line.decode().rstrip("\r\n")
            if line == "":
                if data:
                    out.put((kind, json.loads("\n".join(data))))
                kind, data = "message", []
            elif line.startswith(":"):
                continue  # keep-alive comment
            elif line.startswith("event:"):
                kind = line[len("event:"):].strip()
            elif line.startswith("data:"):
                data.append(line[len("data:"):].lstrip())
    except (OSError, ValueError, http.client.HTTPException) as err:
        out.put(("closed", str(err)))
    finally:
        ready.set()


class Marker:
    """Marks each segment's start and end once progress reaches them, while
    the take is capturing."""

    def __init__(self, take_id, frames):
        self.take_id = take_id
        self.frames = max(frames, 1)
        self.pending = [(name, edge, at) for name, start, end in SEGMENTS
                        for edge, at in (("start", start), ("end", end))]

    def at(self, frames_triggered):
        while self.pending and frames_triggered / self.frames >= self.pending[0][2]:
            name, edge, _ = self.pending[0]
            try:
                call("POST", f"/api/v1/takes/{self.take_id}/segments", {"name": name, "edge": edge})
                log(f"{edge} {name} at frame {frames_triggered}")
            except ApiFailure as err:
                if err.status == 409:
                    # Not capturing (yet, or any more): try again at the
                    # next event; the loop ends when the take does.
                    log(f"not marking {edge} {name} yet: {err.body.get('message')}")
                    return
                log(f"could not mark {edge} {name}: {err}")
            self.pending.pop(0)


def main():
    if not TOKEN:
        log("set LIGHTSTAGE_TOKEN to the daemon's token (it logs where its token file is)")
        return 2
    health = call("GET", "/api/v1/health")
    log(f"dome {health['dome']}: {health['lights']} lights, {health['cameras']} cameras")

    config = {
        "pattern": {"kind": "group", "k": 5},
        "duration": {"seconds": SECONDS},
        # Fully-lit frames every third frame at 90 fps flash at 30 Hz.
        "photosensitivity_acknowledged": True,
    }
    if CAMERAS:
        config["cameras"] = [int(c) for c in CAMERAS.split(",")]
    created = call("POST", "/api/v1/sessions", config)
    take_id = created["take_id"]
    log(f"take {take_id}: {created['frames_planned']} frames, "
        f"{created['bytes_planned'] / 1e9:.2f} GB, peak {created['peak_power_w']:.0f} W")
    for warning in created["warnings"]:
        log("warning:", warning)

    # Subscribe before starting, so no event of the take is missed.
    events, ready = queue.Queue(), threading.Event()
    threading.Thread(target=follow_events, args=(events, ready), daemon=True).start()
    ready.wait(60)

    marker = Marker(take_id, created["frames_planned"])
    try:
        status = call("POST", f"/api/v1/takes/{take_id}/start")
        log(f"started: {status['state']}")
        state, frames = status["state"], status["frames_triggered"]
        quiet_s = QUIET_S
        while state not in FINAL_STATES:
            if state == "capturing":
                marker.at(frames)
            try:
                kind, data = events.get(timeout=quiet_s)
            except queue.Empty:
                kind, data = "poll", None
            if kind == "closed":
                log(f"event stream closed ({data}); polling every second")
                kind, quiet_s = "poll", 1.0
            if kind in ("poll", "lagged"):
                status = call("GET", f"/api/v1/takes/{take_id}")
                state, frames = status["state"], status["frames_triggered"]
            elif data.get("take_id") != take_id:
                continue
            elif kind == "progress":
                frames = data["frames_triggered"]
            elif kind == "state":
                state = data["state"]
                log(f"state {state}" + (f" ({data['reason']})" if data.get("reason") else ""))
            elif kind == "fault":
                log(f"fault on {data['device']}: {data['code']}: {data['message']}")
            elif kind == "segment":
                pass
    except KeyboardInterrupt:
        log("interrupted: stopping the take")
        call("POST", f"/api/v1/takes/{take_id}/stop")

    summary = call("GET", f"/api/v1/takes/{take_id}")
    print(json.dumps(summary, indent=2))
    if summary["state"] != "complete":
        log(f"take {take_id} ended {summary['state']}: {summary.get('reason')}")
        return 1
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except ApiFailure as err:
        log(str(err))
        sys.exit(1)
    except OSError as err:
        log(f"cannot reach {URL}: {err}")
        sys.exit(1)
