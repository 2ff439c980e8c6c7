#!/usr/bin/env bash
# Stops what tests/slurm/start-slurm.sh started, by its recorded pids
# (slurmd, slurmctld, munged), and waits until they are gone.
set -euo pipefail
DIR=${SLURM_DIR:-/tmp/lightstage-slurm}
[ -f "$DIR/pids" ] || { echo "slurm: nothing recorded in $DIR/pids" >&2; exit 0; }
pids=$(tac "$DIR/pids")
for pid in $pids; do kill "$pid" 2>/dev/null || true; done
for _ in $(seq 1 100); do
    alive=
    for pid in $pids; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ -z "$alive" ] && break
    sleep 0.1
done
for pid in $pids; do kill -9 "$pid" 2>/dev/null || true; done
rm -f "$DIR/pids"
