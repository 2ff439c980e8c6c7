#!/usr/bin/env bash
# testssl.sh (Debian's package) against `lightstage serve --sim` over TLS
# on a loopback port (docs/security.md, "What testssl.sh checks"). Makes a
# certificate with `lightstage certs make`, trusts it through testssl's
# --add-ca, runs the checks below and fails on any finding rated HIGH or
# CRITICAL, except the allowed ones listed here with their reason.
#
#   tests/tls/testssl.sh                  # as .ci/run does
#   TESTSSL_CHECKS="" tests/tls/testssl.sh   # every check (about 100 s)
#   TESTSSL_KEEP=1                        # keep the certificate, log and JSON
set -euo pipefail
cd "$(dirname "$0")/../.."

# Protocols, the standard cipher categories, forward secrecy, the
# server's preferences, its defaults (the certificate) and the
# vulnerabilities: about 75 s here. Left out: each cipher one by one (-e,
# 20 s; -s and -f cover what it would rate), the client simulations and
# the HTTP headers (HSTS is LOW: the API is no browser site of its own).
CHECKS=${TESTSSL_CHECKS-"-p -s -f -P -S -U"}
# A self-signed certificate pinned by its fingerprint (docs/security.md)
# has no CRL or OCSP URI: nothing a CA could publish about it exists, and
# it is revoked by replacing the pin or the CA file that trusts it.
# testssl.sh 3.0 rates that HIGH unconditionally.
ALLOWED='^(cert_revocation)$'

command -v testssl >/dev/null || {
    echo "testssl.sh is not installed (it is in .ci/apt-packages)" >&2
    exit 1
}

cargo build --quiet -p lightstage-daemon --bin lightstage
bin="${CARGO_TARGET_DIR:-target}/debug/lightstage"

work=$(mktemp -d)
server_pid=
cleanup() {
    if [ -n "$server_pid" ]; then
        kill "$server_pid" 2>/dev/null || true
        wait "$server_pid" 2>/dev/null || true
    fi
    if [ -n "${TESTSSL_KEEP:-}" ]; then
        echo "kept the certificate, the daemon's log and testssl's JSON in $work" >&2
    else
        rm -rf "$work"
    fi
}
trap cleanup EXIT

"$bin" certs make --out "$work/certs" --name localhost --ip 127.0.0.1 >"$work/certs.txt"
token=$(od -An -N24 -tx1 /dev/urandom | tr -d ' \n')
LIGHTSTAGE_TOKEN=$token "$bin" serve --sim --bind 127.0.0.1:0 --data "$work/data" \
    --tls-cert "$work/certs/cert.pem" --tls-key "$work/certs/key.pem" \
    2>"$work/serve.log" &
server_pid=$!
addr=
for _ in $(seq 1 600); do
    addr=$(sed -n 's/^lightstage: listening on \([0-9.:]*\).*/\1/p' "$work/serve.log")
    [ -n "$addr" ] && break
    kill -0 "$server_pid" 2>/dev/null || { cat "$work/serve.log" >&2; exit 1; }
    sleep 0.1
done
[ -n "$addr" ] || { echo "the daemon did not start" >&2; cat "$work/serve.log" >&2; exit 1; }

# The address itself (the certificate names 127.0.0.1) and --nodns none:
# testssl.sh would otherwise ask the resolver for CAA and PTR records, and
# nothing of this step may leave loopback.
status=0
t0=$(date +%s)
# shellcheck disable=SC2086 # CHECKS is a list of flags
timeout 600 testssl $CHECKS --add-ca "$work/certs/cert.pem" --nodns none \
    --jsonfile "$work/testssl.json" --warnings off --color 0 --quiet \
    "$addr" >"$work/testssl.txt" 2>&1 || status=$?
echo "testssl: ran ${CHECKS:-every check} against $addr in $(($(date +%s) - t0)) s"
# testssl's exit status counts findings loosely; the JSON is the verdict.
if [ ! -s "$work/testssl.json" ]; then
    echo "testssl.sh wrote no findings (exit $status):" >&2
    tail -n 40 "$work/testssl.txt" >&2
    exit 1
fi
python3 - "$work/testssl.json" "$ALLOWED" <<'EOF'
import json, re, sys
findings = json.load(open(sys.argv[1]))
allowed = re.compile(sys.argv[2])
counts = {}
bad = []
for f in findings:
    sev = f.get("severity", "")
    counts[sev] = counts.get(sev, 0) + 1
    if sev in ("HIGH", "CRITICAL"):
        line = f"{sev} {f.get('id')}: {f.get('finding')}"
        if allowed.match(f.get("id", "")):
            print(f"testssl: allowed (docs/security.md): {line}")
        else:
            bad.append(line)
print("testssl: findings by severity:", ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
if not findings or counts.get("OK", 0) == 0:
    sys.exit("testssl: no check passed; did it reach the daemon?")
if bad:
    print("testssl: findings rated HIGH or CRITICAL:", *bad, sep="\n  ", file=sys.stderr)
    sys.exit(1)
EOF
