#!/usr/bin/env bash
# Stops the Garage that start-garage.sh started and waits for it to exit.
set -euo pipefail
DIR=${GARAGE_DIR:-/tmp/lightstage-garage}
[ -f "$DIR/pid" ] || exit 0
PID=$(cat "$DIR/pid")
kill "$PID" 2>/dev/null || true
for _ in $(seq 1 100); do
    kill -0 "$PID" 2>/dev/null || { rm -f "$DIR/pid"; exit 0; }
    sleep 0.1
done
kill -9 "$PID" 2>/dev/null || true
rm -f "$DIR/pid"
