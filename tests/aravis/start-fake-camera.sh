#!/usr/bin/env bash
# Starts Aravis's fake GigE Vision camera on 127.0.0.1:3956 in the
# background, waits until it answers a GVCP discovery, and prints its pid.
# Extra arguments go to the camera, e.g. `--gvsp-lost-ratio=30` (per mille).
# Stop it with: kill "$(cat "${ARAVIS_PID_FILE:-/tmp/lightstage-arv-fake.pid}")"
set -euo pipefail
CAMERA=${ARV_FAKE_CAMERA:-arv-fake-gv-camera-0.8}
PID_FILE=${ARAVIS_PID_FILE:-/tmp/lightstage-arv-fake.pid}
LOG=${ARAVIS_LOG:-/tmp/lightstage-arv-fake.log}
command -v "$CAMERA" >/dev/null || { echo "$CAMERA not installed (apt-get install aravis-tools)" >&2; exit 1; }
"$CAMERA" -i 127.0.0.1 "$@" >"$LOG" 2>&1 &
PID=$!
echo "$PID" >"$PID_FILE"
# A GVCP discovery command (key 0x42, ack required, DISCOVERY 0x0002,
# length 0, request id 1), resent until the camera acknowledges it.
for _ in $(seq 1 50); do
    if ! kill -0 "$PID" 2>/dev/null; then
        echo "fake camera exited:" >&2; cat "$LOG" >&2; exit 1
    fi
    # bash's /dev/udp gives a connected UDP socket; the answer's bytes
    # 2..4 must be DISCOVERY_ACK (0x0003).
    if answer=$(exec 3<>/dev/udp/127.0.0.1/3956 &&
        printf '\x42\x01\x00\x02\x00\x00\x00\x01' >&3 &&
        timeout 0.3 head -c 8 <&3 | od -An -tx1 | tr -d ' \n') &&
        [ "${answer:4:4}" = "0003" ]
    then
        echo "$PID"
        exit 0
    fi
    # Not up yet (port unreachable answers at once): retry shortly.
    sleep 0.1
done
echo "fake camera (pid $PID) did not answer GVCP discovery" >&2
kill "$PID" || true
exit 1
