#!/usr/bin/env bash
# Checks that a `.ci/run` stopped part-way leaves no process behind: for
# each step named (default: every start step), runs `CI_FAIL_AFTER=STEP
# bash .ci/run`, expects it to stop there with status 3, and compares the
# machine's process list and listening ports before and after. A process
# that is new afterwards, or a port of a service still bound, fails the
# check; a process that is gone afterwards is reported (on a busy machine
# something else may have ended meanwhile). Run it on an otherwise idle
# machine, with none of the services running (docs/ci.md).
#
#   tests/ci/check-teardown.sh [STEP...]
set -euo pipefail
cd "$(dirname "$0")/../.."
steps=("$@")
[ ${#steps[@]} -gt 0 ] || steps=(start-fake-camera start-garage start-slurm)
# The services' ports: Aravis's fake camera, Garage (S3, RPC, admin), Slurm.
PORTS='3956|3900|3901|3903|6817|6818'

# "PID ARGS" of every process but kernel threads and this script's own
# descendants (the ps of the snapshot itself). A process left behind by the
# run has been reparented away from this script, so it is never excluded.
snapshot() {
    ps -e -o pid=,ppid=,args= | awk -v self=$$ '
        { pid[NR] = $1; parent[$1] = $2; line[NR] = $0 }
        END {
            for (i = 1; i <= NR; i++) {
                p = pid[i]; mine = 0
                if (p == 2 || parent[p] == 2) continue
                for (q = p; q > 1; q = parent[q]) if (q == self) { mine = 1; break }
                if (mine) continue
                l = line[i]; sub(/^ *[0-9]+ +[0-9]+ +/, "", l)
                print p, l
            }
        }' | sort
}
listeners() {
    ss -Htlnup 2>/dev/null | awk '{print $5, $7}' | grep -E ":($PORTS)( |$)" || true
}

failed=0
for name in "${steps[@]}"; do
    busy=$(listeners)
    if [ -n "$busy" ]; then
        echo "check-teardown: a service port is taken before the run; stop it first:" >&2
        echo "$busy" >&2
        exit 1
    fi
    before=$(snapshot)
    log=$(mktemp)
    status=0
    env -u CI_TIMES CI_FAIL_AFTER="$name" bash .ci/run >"$log" 2>&1 || status=$?
    after=$(snapshot)
    new=$(comm -13 <(echo "$before") <(echo "$after"))
    gone=$(comm -23 <(echo "$before") <(echo "$after"))
    bound=$(listeners)
    if [ "$status" -ne 3 ] || ! grep -q "stopping after \[$name\]" "$log"; then
        echo "check-teardown: [$name] the run did not stop there (status $status); its log:" >&2
        tail -n 40 "$log" >&2
        failed=1
    elif [ -n "$new" ] || [ -n "$bound" ]; then
        echo "check-teardown: [$name] the stopped run left processes or ports behind:" >&2
        [ -z "$new" ] || echo "$new" | sed 's/^/  process: /' >&2
        [ -z "$bound" ] || echo "$bound" | sed 's/^/  listening: /' >&2
        failed=1
    else
        echo "check-teardown: [$name] stopped with status 3; no process or port left behind" \
            "($(echo "$before" | grep -c .) processes before and after)"
    fi
    [ -z "$gone" ] || echo "$gone" | sed "s/^/check-teardown: [$name] gone meanwhile: /" >&2
    rm -f "$log"
done
exit "$failed"
