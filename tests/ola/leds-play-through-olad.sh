#!/usr/bin/env bash
# OLA's olad as the independent sACN receiver of `lightstage leds play`.
# Run it ONLY through tests/netns/run.sh: olad binds to 192.0.2.2 (veth1),
# and with its default plugins it would broadcast on every interface.
#
#   tests/netns/run.sh tests/ola/leds-play-through-olad.sh LIGHTSTAGE WORKDIR PROTOCOL -- LEDS-PLAY-ARGS...
#
# PROTOCOL is sacn or artnet. Writes into WORKDIR (which must exist):
# dome.json (the default dome patched onto PROTOCOL://192.0.2.2), olad.log,
# show.txt (what ola_recorder recorded of OLA universes 1 and 2),
# play.json (leds play's report) and packets.jsonl (its --packet-log). Only
# that protocol's plugin is enabled (E1.31 or Art-Net); olad runs as
# `nobody`.
#
# With LIGHTSTAGE_DROP_UNIVERSE=U and LIGHTSTAGE_DROP_SEQUENCES=A-B (or A),
# an nftables rule in this namespace's input hook drops every data packet
# of universe U whose sequence number is in A..=B (the protocol's own
# port, universe and sequence fields; sync packets pass), and after the
# play its counter, the packets dropped, goes to WORKDIR/dropped.txt.
set -euo pipefail
if [ "${LIGHTSTAGE_IN_NETNS:-}" != 1 ]; then
    echo "$0: run me through tests/netns/run.sh" >&2
    exit 2
fi
lightstage=$1 work=$2 protocol=$3
shift 3
case "$protocol" in
sacn) plugin=e131 ;;
artnet) plugin=artnet ;;
*)
    echo "$0: PROTOCOL is sacn or artnet, not $protocol" >&2
    exit 2
    ;;
esac
[ "${1:-}" = "--" ] && shift

drop_universe=${LIGHTSTAGE_DROP_UNIVERSE:-}
drop_sequences=${LIGHTSTAGE_DROP_SEQUENCES:-}
if [ -n "$drop_universe$drop_sequences" ]; then
    if ! [[ "$drop_universe" =~ ^[0-9]{1,5}$ ]] || [ "$drop_universe" -lt 1 ] || [ "$drop_universe" -gt 63999 ]; then
        echo "$0: LIGHTSTAGE_DROP_UNIVERSE is a universe in 1..=63999, not '$drop_universe'" >&2
        exit 2
    fi
    if ! [[ "$drop_sequences" =~ ^([0-9]{1,3})(-([0-9]{1,3}))?$ ]] || [ "${BASH_REMATCH[1]}" -gt 255 ] ||
        [ "${BASH_REMATCH[3]:-0}" -gt 255 ]; then
        echo "$0: LIGHTSTAGE_DROP_SEQUENCES is A or A-B in 0..=255, not '$drop_sequences'" >&2
        exit 2
    fi
fi

# Offsets for nft's @th (bits from the UDP header; the payload starts at
# bit 64). E1.31 data packet: root vector 4 (VECTOR_ROOT_E131_DATA) at
# byte 18, sequence at 111, universe at 113 (big-endian). ArtDmx: OpCode
# 0x5000 little-endian at byte 8, sequence at 12, SubUni (Port-Address low
# byte) at 14 and Net (high) at 15, read here as one big-endian 16-bit
# field. The input hook, as the packets arrive over lo: dropped in the
# output hook, the sender's send() would fail (EPERM) instead of the
# packet being lost on the way. Rules in this namespace vanish with it.
install_drop_rule() {
    local match
    if [ "$protocol" = sacn ]; then
        match="udp dport 5568 @th,208,32 4 @th,968,16 $drop_universe @th,952,8 $drop_sequences"
    else
        local port_address=$((((drop_universe & 255) << 8) | (drop_universe >> 8)))
        match="udp dport 6454 @th,128,16 0x0050 @th,176,16 $port_address @th,160,8 $drop_sequences"
    fi
    nft add table inet lsdrop
    nft add counter inet lsdrop dropped
    nft add chain inet lsdrop in '{ type filter hook input priority 0; }'
    # shellcheck disable=SC2086 # $match is the rule's words
    nft add rule inet lsdrop in $match counter name dropped drop
}

conf=$(mktemp -d "$work/olad-conf.XXXXXX")
# Every plugin off but the one under test; olad writes defaults (mostly
# enabled) for a plugin whose file is missing, so each gets one.
for p in artnet dummy e131 espnet ftdidmx gpio karate kinet milinst opendmx openpixelcontrol \
    osc pathport renard sandnet shownet spi stageprofi uartdmx usbdmx usbserial dmx4linux; do
    echo "enabled = false" > "$conf/ola-$p.conf"
done
if [ "$plugin" = artnet ]; then
    # Port-Address = net:sub-net:universe, and an input port's universe
    # nibble is the OLA universe it is patched to: 0:0:1 and 0:0:2.
    cat > "$conf/ola-artnet.conf" <<CONF
enabled = true
ip = 192.0.2.2
net = 0
subnet = 0
output_ports = 0
always_broadcast = false
use_limited_broadcast = false
use_loopback = false
short_name = lightstage-test
long_name = lightstage test receiver
CONF
else
cat > "$conf/ola-e131.conf" <<CONF
enabled = true
ip = 192.0.2.2
input_ports = 2
output_ports = 0
ignore_preview = true
prepend_hostname = false
revision = 0.46
draft_discovery = false
dscp = 0
CONF
fi
chown -R nobody "$conf"
# setpriv execs the program, so `$!` is the program's own pid.
nobody=(setpriv --reuid=nobody --regid=nogroup --clear-groups --pdeathsig KILL)

"${nobody[@]}" olad -c "$conf" --no-register-with-dns-sd --no-http -l 3 > "$work/olad.log" 2>&1 &
olad=$!
recorder=
cleanup() {
    [ -n "$recorder" ] && kill "$recorder" 2>/dev/null || true
    # olad can hang in its shutdown: a grace of 2 s, then SIGKILL.
    kill "$olad" 2>/dev/null || true
    for _ in $(seq 1 20); do
        kill -0 "$olad" 2>/dev/null || break
        sleep 0.1
    done
    kill -KILL "$olad" 2>/dev/null || true
}
trap cleanup EXIT

# Until olad answers RPCs and the plugin's device exists.
if [ "$plugin" = artnet ]; then name=ArtNet; else name=E1.31; fi
device=
for _ in $(seq 1 100); do
    device=$(ola_dev_info 2>/dev/null | awk -v name="$name" '$1 == "Device" && index($3, name) == 1 {sub(":", "", $2); print $2; exit}') || true
    [ -n "$device" ] && break
    sleep 0.1
done
if [ -z "$device" ]; then
    echo "olad did not start its $name device; its log:" >&2
    cat "$work/olad.log" >&2
    exit 1
fi
# Input port p listens to the universe its OLA universe names.
ola_patch -d "$device" -p 0 -u 1 -i
ola_patch -d "$device" -p 1 -u 2 -i
if [ -n "$drop_universe" ]; then install_drop_rule; fi

"$lightstage" dome sim --led-output "$protocol://192.0.2.2" --out "$work/dome.json"
"${nobody[@]}" ola_recorder -r "$work/show.txt" -u 1,2 > "$work/recorder.log" 2>&1 &
recorder=$!
# Until the recorder has registered for both universes.
for _ in $(seq 1 100); do
    grep -q "Registered" "$work/recorder.log" 2>/dev/null && break
    [ -s "$work/show.txt" ] && break
    sleep 0.1
done
"$lightstage" leds play --dome "$work/dome.json" --packet-log "$work/packets.jsonl" "$@" > "$work/play.json"
if [ -n "$drop_universe" ]; then
    # `counter dropped { packets N bytes M }`: N.
    nft list counter inet lsdrop dropped | awk '$1 == "packets" {print $2; found = 1} END {exit !found}' \
        > "$work/dropped.txt"
fi
# The recorder writes a frame as it arrives; the last ones are the play's
# dark frame. Give the socket a moment to drain, then stop it cleanly.
sleep 1
kill -INT "$recorder"
wait "$recorder" || true
recorder=
