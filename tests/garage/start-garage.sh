#!/usr/bin/env bash
# Starts a single-node Garage on 127.0.0.1 (S3 on :3900, RPC on :3901, admin
# on :3903) in the background with its data under $GARAGE_DIR, waits until
# it answers, applies a one-node layout, creates the test bucket and a key
# with read, write and owner rights on it, and writes the AWS_* settings the
# tests read to $GARAGE_DIR/env (sourceable). Prints the server's pid.
# Stop it with tests/garage/stop-garage.sh.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
GARAGE=${GARAGE_BIN:-$("$HERE/install-garage.sh")}
DIR=${GARAGE_DIR:-/tmp/lightstage-garage}
BUCKET=${GARAGE_BUCKET:-lightstage-test}
mkdir -p "$DIR/meta" "$DIR/data"
# A fresh RPC secret per start: 32 random bytes as hex.
SECRET=$(od -An -tx1 -N32 /dev/urandom | tr -d ' \n')
sed -e "s|@DIR@|$DIR|g" -e "s|@SECRET@|$SECRET|g" "$HERE/garage.toml.in" >"$DIR/garage.toml"
chmod 600 "$DIR/garage.toml"
g() { "$GARAGE" -c "$DIR/garage.toml" "$@"; }
# Running: the recorded pid exists and is not a zombie (a server killed
# with SIGKILL stays one until its new parent reaps it).
if [ -f "$DIR/pid" ] && kill -0 "$(cat "$DIR/pid")" 2>/dev/null \
    && [ "$(ps -o stat= -p "$(cat "$DIR/pid")" | cut -c1)" != Z ]; then
    echo "garage is already running (pid $(cat "$DIR/pid")); stop it with tests/garage/stop-garage.sh" >&2
    exit 1
fi
# The binary itself in the background (not through a shell function, whose
# subshell would be the pid recorded and killed).
"$GARAGE" -c "$DIR/garage.toml" server >"$DIR/server.log" 2>&1 &
PID=$!
echo "$PID" >"$DIR/pid"
for _ in $(seq 1 100); do
    kill -0 "$PID" 2>/dev/null || { echo "garage exited:" >&2; cat "$DIR/server.log" >&2; exit 1; }
    g status >/dev/null 2>&1 && break
    sleep 0.1
done
g status >/dev/null
NODE=$(g node id -q | cut -d@ -f1)
if ! g layout show | grep -q "^ *${NODE:0:16}.*dc1"; then
    g layout assign -z dc1 -c 1G "$NODE" >/dev/null
    g layout apply --version "$(( $(g layout show | sed -n 's/.*Current cluster layout version: \([0-9]*\).*/\1/p') + 1 ))" >/dev/null
fi
g bucket info "$BUCKET" >/dev/null 2>&1 || g bucket create "$BUCKET" >/dev/null
if [ ! -s "$DIR/key.txt" ]; then
    g key create lightstage-test >"$DIR/key.txt"
fi
KEY_ID=$(sed -n 's/^Key ID: *//p' "$DIR/key.txt")
SECRET_KEY=$(sed -n 's/^Secret key: *//p' "$DIR/key.txt")
g bucket allow --read --write --owner "$BUCKET" --key "$KEY_ID" >/dev/null
cat >"$DIR/env" <<ENV
export AWS_ACCESS_KEY_ID=$KEY_ID
export AWS_SECRET_ACCESS_KEY=$SECRET_KEY
export AWS_REGION=garage
export AWS_ENDPOINT_URL=http://127.0.0.1:3900
export AWS_ALLOW_HTTP=true
export LIGHTSTAGE_S3_BUCKET=$BUCKET
ENV
echo "$PID"
