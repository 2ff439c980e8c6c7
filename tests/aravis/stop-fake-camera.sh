#!/usr/bin/env bash
# Stops the fake camera started by start-fake-camera.sh.
set -euo pipefail
PID_FILE=${ARAVIS_PID_FILE:-/tmp/lightstage-arv-fake.pid}
[ -f "$PID_FILE" ] && kill "$(cat "$PID_FILE")" 2>/dev/null || true
rm -f "$PID_FILE"
