#!/usr/bin/env bash
# Returns this machine to the never-installed state for what `.ci/run`
# adds, so that its first run on a new machine can be tried on the machine
# one has (docs/ci.md). Run as root, with no `.ci/run` in progress.
#
#   tests/fresh-machine.sh [--dry-run] [--caches] [--image-list FILE]
#
#   --dry-run          say what would be removed; change nothing
#   --caches           also remove the declared build caches (Garage and
#                      cargo-deb under $LIGHTSTAGE_CACHE) and cargo's
#                      download cache (~/.cargo/registry), so the next run
#                      fetches and builds them again
#   --image-list FILE  the packages a new machine of this kind comes with
#                      (default: the env skill's installed-rust.txt; lines
#                      "apt<TAB>NAME<TAB>VERSION" and "pip 3.X<TAB>NAME<TAB>VERSION")
#
# What it undoes:
#   - apt: the packages of .ci/apt-packages the image does not ship, and
#     whatever they pulled in; never a package the image ships (the purge
#     is simulated first and refused if it would remove one);
#   - pip: schemathesis and its dependencies that the image does not ship,
#     from the `python3` on PATH;
#   - the configuration and state the start scripts write: slurm.conf,
#     munge's key and directories, Garage's and Slurm's state directories,
#     the fake camera's pid and log;
#   - rustup components: none. The image ships rustfmt and clippy, and
#     adding one again needs rustup's server, which this machine may not
#     reach; the script only checks they are there.
# It also lists what neither the image nor .ci/run accounts for (apt
# packages marked as installed by hand, pip packages outside schemathesis's
# dependencies): a test that needs one passes here and fails on a new machine.
set -euo pipefail
cd "$(dirname "$0")/.."

dry=
caches=
image=${LIGHTSTAGE_IMAGE_LIST:-/work/.library/env/packages/installed-rust.txt}
while [ $# -gt 0 ]; do
    case $1 in
        --dry-run) dry=1 ;;
        --caches) caches=1 ;;
        --image-list) image=$2; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) echo "fresh-machine: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
    shift
done
[ -r "$image" ] || { echo "fresh-machine: no image package list at $image (--image-list FILE)" >&2; exit 2; }
[ "$(id -u)" -eq 0 ] || [ -n "$dry" ] || { echo "fresh-machine: run as root" >&2; exit 2; }
run() { if [ -n "$dry" ]; then echo "  would run: $*"; else "$@"; fi; }
say() { echo "fresh-machine: $*"; }

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# --- services ---------------------------------------------------------
# Stopped first, so no daemon holds a file that is about to be removed.
if [ -z "$dry" ]; then
    tests/aravis/stop-fake-camera.sh || true
    tests/garage/stop-garage.sh || true
    tests/slurm/stop-slurm.sh >/dev/null 2>&1 || true
fi
# (By full command line: a process name is cut at 15 characters.)
for daemon in olad munged slurmctld slurmd arv-fake-gv-camera-0.8; do
    pattern="^(\\S*/)?$daemon( |$)"
    if pgrep -f "$pattern" >/dev/null; then
        say "$daemon still runs (pids $(pgrep -f "$pattern" | tr '\n' ' ')); stopping it"
        run pkill -f "$pattern" || true
    fi
done

# --- apt --------------------------------------------------------------
awk -F'\t' '$1 == "apt" { sub(/:.*/, "", $2); print $2 }' "$image" | sort -u >"$work/image-apt"
dpkg-query -W -f '${db:Status-Abbrev}\t${Package}\n' | awk -F'\t' '$1 ~ /^ii/ { print $2 }' |
    sort -u >"$work/now-apt"
comm -13 "$work/image-apt" "$work/now-apt" >"$work/extra-apt"
sed -e 's/#.*//' .ci/apt-packages | tr -s ' \t' '\n' | grep . | sort -u >"$work/ci-apt"
# What .ci/run's packages need, recursively (Depends and Pre-Depends: they
# are installed without recommends), among what is installed.
installed_ci=$(comm -12 "$work/ci-apt" "$work/now-apt")
: >"$work/ci-closure"
if [ -n "$installed_ci" ]; then
    # shellcheck disable=SC2086
    apt-cache depends --installed --recurse --no-recommends --no-suggests --no-conflicts \
        --no-breaks --no-replaces --no-enhances $installed_ci 2>/dev/null |
        sed -n -e 's/^\([^ <][^ ]*\)$/\1/p' -e 's/^ *\(Pre\)\{0,1\}Depends: \([^<][^ ]*\)$/\2/p' |
        sed 's/:.*//' | sort -u >"$work/ci-closure"
fi
comm -12 "$work/extra-apt" "$work/ci-closure" >"$work/purge-apt"
comm -23 "$work/extra-apt" "$work/ci-closure" >"$work/other-apt"
# Of the others, those marked as installed by hand; the rest were pulled in
# by something (a hand-installed package, or an image package's upgrade).
apt-mark showmanual | sed 's/:.*//' | sort -u >"$work/manual"
comm -12 "$work/other-apt" "$work/manual" >"$work/hand-apt"

if [ -s "$work/purge-apt" ]; then
    say "apt: $(wc -l <"$work/purge-apt") packages .ci/run added (of ${installed_ci//$'\n'/ })"
    # The purge is simulated first: if apt would take an image package with
    # it, nothing is removed.
    # shellcheck disable=SC2046
    apt-get -s purge $(cat "$work/purge-apt") 2>/dev/null | sed -n 's/^Purg \([^ ]*\).*/\1/p' |
        sed 's/:.*//' | sort -u >"$work/would-purge"
    taken=$(comm -12 "$work/would-purge" "$work/image-apt")
    if [ -n "$taken" ]; then
        say "apt: purging them would also remove packages the image ships, so nothing is purged:" >&2
        echo "$taken" | sed 's/^/  /' >&2
        exit 1
    fi
    # shellcheck disable=SC2046
    run env DEBIAN_FRONTEND=noninteractive apt-get purge -y -q $(cat "$work/purge-apt") >/dev/null
else
    say "apt: nothing of .ci/run's is installed beyond the image"
fi

# Image packages whose version changed (an install upgraded them): listed,
# not downgraded.
awk -F'\t' '$1 == "apt" { sub(/:.*/, "", $2); print $2 "\t" $3 }' "$image" | sort -u >"$work/image-apt-versions"
dpkg-query -W -f '${db:Status-Abbrev}\t${Package}\t${Version}\n' | awk -F'\t' '$1 ~ /^ii/ { print $2 "\t" $3 }' |
    sort -u >"$work/now-apt-versions"
changed=$(comm -13 "$work/image-apt-versions" "$work/now-apt-versions" | cut -f1 |
    comm -12 - "$work/image-apt" || true)
[ -z "$changed" ] || say "apt: image packages at another version than the image's: ${changed//$'\n'/ }"

# --- pip --------------------------------------------------------------
# The `python3` on PATH (pyenv's here), where tests/api/install-schemathesis.sh
# installs. Names are compared normalised (PEP 503).
norm() { tr 'A-Z_.' 'a-z--'; }
awk -F'\t' '$1 ~ /^pip / { print $2 }' "$image" | norm | sort -u >"$work/image-pip"
python3 - "$work" <<'PY'
import importlib.metadata as md, re, sys
work = sys.argv[1]
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
dists = {norm(d.metadata["Name"]): d for d in md.distributions()}
with open(f"{work}/now-pip", "w") as f:
    f.writelines(n + "\n" for n in sorted(dists))
# schemathesis's dependency closure, markers evaluated for this interpreter.
closure, todo = set(), ["schemathesis"]
while todo:
    name = todo.pop()
    if name in closure or name not in dists:
        continue
    closure.add(name)
    for req in dists[name].requires or []:
        if ";" in req:
            spec, marker = req.split(";", 1)
            if "extra" in marker:
                continue
            try:
                from packaging.markers import Marker
                if not Marker(marker).evaluate():
                    continue
            except Exception:
                pass
        else:
            spec = req
        todo.append(norm(re.split(r"[ <>=!~\[(;]", spec.strip(), 1)[0]))
with open(f"{work}/ci-pip", "w") as f:
    f.writelines(n + "\n" for n in sorted(closure))
PY
comm -13 "$work/image-pip" "$work/now-pip" >"$work/extra-pip"
comm -12 "$work/extra-pip" "$work/ci-pip" >"$work/remove-pip"
comm -23 "$work/extra-pip" "$work/ci-pip" >"$work/hand-pip"
if [ -s "$work/remove-pip" ]; then
    say "pip: $(wc -l <"$work/remove-pip") packages schemathesis brought ($(python3 --version))"
    # shellcheck disable=SC2046
    run python3 -m pip uninstall -y -q --disable-pip-version-check $(cat "$work/remove-pip")
else
    say "pip: nothing of .ci/run's is installed beyond the image"
fi

# --- rustup -----------------------------------------------------------
for component in rustfmt clippy; do
    rustup component list --installed 2>/dev/null | grep -q "^$component" ||
        say "rustup: $component is missing; the image ships it, and .ci/run adds it through rustup's server"
done

# --- configuration and state -------------------------------------------
state=(/etc/slurm/slurm.conf /etc/munge /var/lib/munge /var/log/munge /run/munge
    /var/lib/slurm /var/log/slurm /var/spool/slurmctld /var/spool/slurmd /etc/ola
    "${SLURM_DIR:-/tmp/lightstage-slurm}" "${GARAGE_DIR:-/tmp/lightstage-garage}"
    "${ARAVIS_PID_FILE:-/tmp/lightstage-arv-fake.pid}" "${ARAVIS_LOG:-/tmp/lightstage-arv-fake.log}")
for path in "${state[@]}"; do
    if [ -e "$path" ]; then
        say "state: $path"
        run rm -rf "$path"
    fi
done
rmdir /etc/slurm 2>/dev/null || true

# --- build caches ------------------------------------------------------
cache=${LIGHTSTAGE_CACHE:-$HOME/.cache/lightstage}
# cargo's download cache too: a new machine's first build fetches every
# crate (the workspace's and Garage's).
for dir in "$cache"/garage-* "$cache"/cargo-deb-* "${CARGO_HOME:-$HOME/.cargo}"/registry; do
    [ -e "$dir" ] || continue
    if [ -n "$caches" ]; then
        say "cache: $dir ($(du -sh "$dir" | cut -f1))"
        run rm -rf "$dir"
    else
        say "cache kept: $dir (--caches removes it)"
    fi
done

# --- what nothing accounts for ------------------------------------------
if [ -s "$work/hand-apt" ]; then
    say "apt packages installed by hand, neither in the image nor in .ci/apt-packages:"
    sed 's/^/  /' "$work/hand-apt"
fi
pulled=$(comm -23 "$work/other-apt" "$work/hand-apt" || true)
[ -z "$pulled" ] || say "apt packages pulled in by those or by an upgrade: ${pulled//$'\n'/ }"
if [ -s "$work/hand-pip" ]; then
    say "pip packages neither in the image nor needed by schemathesis:"
    sed 's/^/  /' "$work/hand-pip"
fi

# --- check ---------------------------------------------------------------
if [ -z "$dry" ]; then
    dpkg-query -W -f '${db:Status-Abbrev}\t${Package}\n' | awk -F'\t' '$1 ~ /^ii/ { print $2 }' |
        sort -u | comm -13 "$work/image-apt" - | comm -23 - "$work/other-apt" >"$work/left"
    if [ -s "$work/left" ]; then
        say "apt: still installed beyond the image: $(tr '\n' ' ' <"$work/left")" >&2
        exit 1
    fi
    say "done: the machine is as new for what .ci/run adds$([ -n "$caches" ] && echo ', build caches removed')"
fi
