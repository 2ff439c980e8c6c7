#!/usr/bin/env bash
# Property-based tests of the HTTP API generated from its own OpenAPI
# document (docs/api.md, "Property-based tests"). Starts `lightstage serve
# --sim` on a loopback port with a fresh token and data directory, runs
# schemathesis with every check, and fails on any finding. There is no
# switch to skip it.
#
#   tests/api/schemathesis.sh            # as .ci/run does
#   ST_MAX_EXAMPLES=200 tests/api/schemathesis.sh   # a longer local run
#   ST_SEED=N                  # replay a run's generation (it prints its seed)
#   ST_KEEP=1                  # keep the daemon's data, log and reports
#   ST_FILTER_LOG=FILE         # list the dynamic-limit refusals the hooks skipped
set -euo pipefail
cd "$(dirname "$0")/../.."

# Cases per operation and phase; 11 operations over the four phases make
# well over 1,000 cases at this setting (the run prints the total).
MAX_EXAMPLES=${ST_MAX_EXAMPLES:-60}
SEED=${ST_SEED:-}

tests/api/install-schemathesis.sh

cargo build --quiet -p lightstage-daemon --bin lightstage
bin="${CARGO_TARGET_DIR:-target}/debug/lightstage"

work=$(mktemp -d)
token=$(od -An -N24 -tx1 /dev/urandom | tr -d ' \n')
server_pid=
cleanup() {
    if [ -n "$server_pid" ]; then
        kill "$server_pid" 2>/dev/null || true
        wait "$server_pid" 2>/dev/null || true
    fi
    if [ -n "${ST_KEEP:-}" ]; then
        echo "kept the daemon's data, log and reports in $work" >&2
    else
        rm -rf "$work"
    fi
}
trap cleanup EXIT

# The token is the single token, an admin token: every operation is
# allowed. schemathesis's ignored_auth check probes each operation once
# without it and once with a made-up token (docs/security.md): one wrong
# token per operation from this address within seconds, 19 today, against
# the 20 a minute after which the daemon refuses the address for a minute
# (the back-off, tested in api/tests/contract.rs). One more operation would
# make the rest of the run 429, so the limit is raised for this run only.
cat >"$work/config.toml" <<'TOML'
[limits]
failed_logins_per_minute = 1000000
TOML
# The CI scale (1/64) keeps every simulated camera's frames small.
LIGHTSTAGE_TOKEN=$token "$bin" serve --sim --config "$work/config.toml" --bind 127.0.0.1:0 \
    --data "$work/data" 2>"$work/serve.log" &
server_pid=$!
addr=
for _ in $(seq 1 600); do
    addr=$(sed -n 's/^lightstage: listening on \([0-9.:]*\).*/\1/p' "$work/serve.log")
    [ -n "$addr" ] && break
    kill -0 "$server_pid" 2>/dev/null || { cat "$work/serve.log" >&2; exit 1; }
    sleep 0.1
done
[ -n "$addr" ] || { echo "the daemon did not start" >&2; cat "$work/serve.log" >&2; exit 1; }

# `events` is a Server-Sent Events stream that never ends, which a
# request/response tester cannot read; api/tests/contract.rs tests it.
# The document needs a viewer token like every read, so it is fetched with
# the token and schemathesis reads the served copy from a file.
curl -sSf -H "Authorization: Bearer $token" "http://$addr/api/v1/openapi.json" \
    -o "$work/openapi.json"
status=0
PYTHONPATH="$PWD/tests/api${PYTHONPATH:+:$PYTHONPATH}" SCHEMATHESIS_HOOKS=st_hooks \
    python3 -m schemathesis.cli run "$work/openapi.json" --url "http://$addr" \
    --header "Authorization: Bearer $token" \
    --checks all \
    --exclude-operation-id events \
    --max-examples "$MAX_EXAMPLES" \
    ${SEED:+--seed "$SEED"} \
    --request-timeout 30 \
    --workers 1 \
    --generation-database none \
    --no-color \
    --warnings off \
    --report junit --report-dir "$work/report" || status=$?
if [ "$status" -ne 0 ]; then
    echo "schemathesis found problems (exit $status); the daemon's log:" >&2
    tail -n 50 "$work/serve.log" >&2
fi
exit "$status"
