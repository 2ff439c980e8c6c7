#!/usr/bin/env bash
# GigE Vision discovery and FORCEIP against independent peers. Run it ONLY
# through tests/netns/run.sh: everything here broadcasts.
#
#   tests/netns/run.sh tests/gige/discovery-in-netns.sh LIGHTSTAGE WORKDIR
#
# On the namespace's veth pair (192.0.2.1 on veth0 is the host side):
# - Aravis's fake camera on 192.0.2.11;
# - our simulated camera on 198.51.100.5, a subnet the host is not on.
# Writes into WORKDIR: ours.json (`devices list --discover --json`),
# aravis-before.json and aravis-after.json (what Aravis's own discovery
# lists, through its GObject bindings), forceip.json (`camera force-ip`
# moving our camera to 192.0.2.21/24) and grab/ (two frames grabbed from
# it at the new address).
set -euo pipefail
if [ "${LIGHTSTAGE_IN_NETNS:-}" != 1 ]; then
    echo "$0: run me through tests/netns/run.sh" >&2
    exit 2
fi
lightstage=$1 work=$2
here=$(cd "$(dirname "$0")" && pwd)
ip addr add 192.0.2.11/24 dev veth1
ip addr add 192.0.2.21/24 dev veth1
ip addr add 198.51.100.5/24 dev veth1

pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
}
trap cleanup EXIT

arv-fake-gv-camera-0.8 -i 192.0.2.11 > "$work/aravis-fake.log" 2>&1 &
pids+=($!)
"$lightstage" sim gige-camera --address 198.51.100.5 > "$work/sim-camera.out" 2>&1 &
pids+=($!)
# Until both answer (the fake camera logs nothing when ready: poll with
# a unicast discovery from its own subnet).
for _ in $(seq 1 100); do
    grep -q '^ready' "$work/sim-camera.out" 2>/dev/null && break
    sleep 0.1
done
grep -q '^ready' "$work/sim-camera.out"
mac=$(awk '/^ready/ {print $3}' "$work/sim-camera.out")

aravis_list() {
    /usr/bin/python3 "$here/aravis-list.py" > "$1"
}
for _ in $(seq 1 50); do
    "$lightstage" devices list --discover --interface veth0 --discover-ms 500 --json > "$work/ours.json"
    grep -q '"manufacturer":"Aravis"' "$work/ours.json" && break
done
aravis_list "$work/aravis-before.json"
"$lightstage" camera force-ip "$mac" 192.0.2.21/24 --interface veth0 > "$work/forceip.json"
aravis_list "$work/aravis-after.json"
"$lightstage" camera grab gige://192.0.2.21 --frames 2 --out "$work/grab" > "$work/grab.json"
