#!/usr/bin/env bash
# Checks that a `.ci/run` stopped part-way leaves no process behind: for
# each step named (default: every start step), runs `CI_FAIL_AFTER=STEP
# bash .ci/run`, expects it to stop there with status 3, and compares the
# machine's process list and listening ports before and after. A process
# the run left behind (new afterwards, hanging off init), or a service's
# port still bound, fails the check; a process that is gone afterwards is
# reported (something else may have ended meanwhile). Each run starts
# without CI in its environment and must export CI=true itself. Run it
# with none of the services running (docs/ci.md).
#
#   tests/ci/check-teardown.sh [STEP...]
set -euo pipefail
cd "$(dirname "$0")/../.."
steps=("$@")
[ ${#steps[@]} -gt 0 ] || steps=(start-fake-camera start-garage start-slurm)
# The services' ports: Aravis's fake camera, Garage (S3, RPC, admin), Slurm.
PORTS='3956|3900|3901|3903|6817|6818'

# "PID PPID STAT ARGS" of every process but kernel threads.
snapshot() { ps -e -o pid=,ppid=,stat=,args= | awk -v self=$$ '$1 != 2 && $2 != 2 && $2 != self'; }
# The processes of AFTER that BEFORE lacks and that the run left behind:
# not zombies (they hold nothing, and this machine's init reaps them late),
# and not descendants of a process that was there before (another shell's
# `sleep`, this script's own `ps`). What a run leaves behind has lost its
# parents and hangs off init.
left_behind() {
    python3 - "$1" "$2" <<'PY'
import sys
def table(path):
    rows = {}
    for line in open(path):
        pid, ppid, stat, args = (line.split(None, 3) + [""])[:4]
        rows[pid] = (ppid, stat, args.rstrip("\n"))
    return rows
before, after = table(sys.argv[1]), table(sys.argv[2])
for pid, (ppid, stat, args) in sorted(after.items(), key=lambda r: int(r[0])):
    if pid in before and before[pid][2] == args or stat.startswith("Z"):
        continue
    ancestor, seen = ppid, set()
    while ancestor in after and ancestor != "1" and ancestor not in seen:
        seen.add(ancestor)
        if ancestor in before:
            break
        ancestor = after[ancestor][0]
    if ancestor == "1" or ancestor not in after and ancestor not in before:
        print(pid, args)
PY
}
listeners() {
    ss -Htlnup 2>/dev/null | awk '{print $5, $7}' | grep -E ":($PORTS)( |$)" || true
}

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
failed=0
for name in "${steps[@]}"; do
    busy=$(listeners)
    if [ -n "$busy" ]; then
        echo "check-teardown: a service port is taken before the run; stop it first:" >&2
        echo "$busy" >&2
        exit 1
    fi
    snapshot >"$work/before"
    status=0
    # Without CI in its environment: the run must set it itself.
    env -u CI -u CI_TIMES CI_FAIL_AFTER="$name" bash .ci/run >"$work/log" 2>&1 || status=$?
    snapshot >"$work/after"
    new=$(left_behind "$work/before" "$work/after")
    gone=$(comm -23 <(awk '$3 !~ /^Z/ { $2 = $3 = ""; print }' "$work/before" | sort) \
        <(awk '$3 !~ /^Z/ { $2 = $3 = ""; print }' "$work/after" | sort))
    bound=$(listeners)
    if [ "$status" -ne 3 ] || ! grep -q "stopping after \[$name\]" "$work/log"; then
        echo "check-teardown: [$name] the run did not stop there (status $status); its log:" >&2
        tail -n 40 "$work/log" >&2
        failed=1
    elif ! grep -qx "ci: CI=true for every step" "$work/log"; then
        echo "check-teardown: [$name] started without CI, the run did not export CI=true; its log:" >&2
        head -n 20 "$work/log" >&2
        failed=1
    elif [ -n "$new" ] || [ -n "$bound" ]; then
        echo "check-teardown: [$name] the stopped run left processes or ports behind:" >&2
        [ -z "$new" ] || echo "$new" | sed 's/^/  process: /' >&2
        [ -z "$bound" ] || echo "$bound" | sed 's/^/  listening: /' >&2
        failed=1
    else
        echo "check-teardown: [$name] stopped with status 3; no process or port left behind" \
            "($(grep -vc ' Z' "$work/after") processes after)"
    fi
    [ -z "$gone" ] || echo "$gone" | sed "s/^/check-teardown: [$name] gone meanwhile: /" >&2
done
exit "$failed"
