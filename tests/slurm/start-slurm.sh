#!/usr/bin/env bash
# Starts a single-node Slurm cluster without systemd, as root: munged, then
# `slurmctld -D` and `slurmd -D -N localhost` in the background, with every
# state and log file under $SLURM_DIR (default /tmp/lightstage-slurm). The
# configuration (slurm.conf.in) goes to /etc/slurm/slurm.conf, where sbatch,
# squeue and scancel look by default. Waits until `srun true` runs a job,
# records the pids in $SLURM_DIR/pids and prints the seconds it took.
# Stop it with tests/slurm/stop-slurm.sh.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
DIR=${SLURM_DIR:-/tmp/lightstage-slurm}
CONF=${SLURM_CONF:-/etc/slurm/slurm.conf}
started=$(date +%s.%N)
if [ -f "$DIR/pids" ]; then
    for pid in $(cat "$DIR/pids"); do
        if kill -0 "$pid" 2>/dev/null; then
            echo "slurm is already running (pids $(tr '\n' ' ' <"$DIR/pids")); stop it with tests/slurm/stop-slurm.sh" >&2
            exit 1
        fi
    done
fi
command -v slurmctld >/dev/null || "$HERE/install-slurm.sh"
mkdir -p "$DIR/ctld" "$DIR/spool" "$DIR/munge" "$(dirname "$CONF")"
: >"$DIR/pids"
sed -e "s|@DIR@|$DIR|g" -e "s|@CTLD_PORT@|${SLURM_CTLD_PORT:-6817}|g" \
    -e "s|@D_PORT@|${SLURM_D_PORT:-6818}|g" "$HERE/slurm.conf.in" >"$CONF"

# munge: a key of our own unless one is there; its socket and pid under $DIR.
KEY=/etc/munge/munge.key
if [ ! -s "$KEY" ]; then
    mkdir -p /etc/munge
    dd if=/dev/urandom of="$KEY" bs=1 count=1024 status=none
fi
chmod 400 "$KEY"
chown root:root "$KEY" /etc/munge
mkdir -p /run/munge /var/lib/munge /var/log/munge
chown root:root /run/munge /var/lib/munge /var/log/munge
if ! munge -n >/dev/null 2>&1; then
    # --force: munged refuses root and a shared /tmp otherwise.
    munged --force -F --key-file="$KEY" >"$DIR/munged.log" 2>&1 &
    echo $! >>"$DIR/pids"
    for _ in $(seq 1 100); do munge -n >/dev/null 2>&1 && break; sleep 0.1; done
    munge -n >/dev/null || { echo "munged did not start:" >&2; cat "$DIR/munged.log" >&2; exit 1; }
fi

slurmctld -D -f "$CONF" >"$DIR/slurmctld.out" 2>&1 &
echo $! >>"$DIR/pids"
slurmd -D -N localhost -f "$CONF" >"$DIR/slurmd.out" 2>&1 &
echo $! >>"$DIR/pids"
ready=
for _ in $(seq 1 300); do
    for pid in $(cat "$DIR/pids"); do
        kill -0 "$pid" 2>/dev/null || {
            echo "a slurm daemon exited (pid $pid):" >&2
            tail -n 20 "$DIR"/slurmctld.log "$DIR"/slurmd.log "$DIR"/*.out >&2 2>/dev/null || true
            exit 1
        }
    done
    if sinfo -h -o %T 2>/dev/null | grep -q -E '^(idle|mixed|allocated)'; then
        ready=1
        break
    fi
    sleep 0.1
done
[ -n "$ready" ] || { echo "slurm: the node never became idle:" >&2; sinfo >&2 || true; exit 1; }
timeout 60 srun -N1 -t 1 true
echo "SLURM_CONF=$CONF" >"$DIR/env"
awk -v s="$started" -v e="$(date +%s.%N)" 'BEGIN { printf "slurm ready in %.1f s\n", e - s }'
