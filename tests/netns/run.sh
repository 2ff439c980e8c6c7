#!/usr/bin/env bash
# Runs a command inside a network namespace of its own with no link to the
# outside: loopback up, and a veth pair whose two ends carry addresses from
# the documentation range, 192.0.2.1/24 (veth0) and 192.0.2.2/24 (veth1),
# both up. Everything that broadcasts or binds a non-loopback interface
# (olad, GigE discovery, a fake camera on a real address) runs through this
# script and nowhere else. Needs root (unshare -n); the namespace and its
# links vanish when the command ends.
#
#   tests/netns/run.sh COMMAND [ARGS...]
set -euo pipefail
if [ "$#" -eq 0 ]; then
    echo "usage: $0 COMMAND [ARGS...]" >&2
    exit 2
fi
if [ "${LIGHTSTAGE_IN_NETNS:-}" != 1 ]; then
    exec unshare -n env LIGHTSTAGE_IN_NETNS=1 "$0" "$@"
fi
ip link set lo up
ip link add veth0 type veth peer name veth1
ip addr add 192.0.2.1/24 dev veth0
ip addr add 192.0.2.2/24 dev veth1
ip link set veth0 up
ip link set veth1 up
exec "$@"
