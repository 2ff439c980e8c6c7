#!/usr/bin/env bash
# Installs the lightstage .deb into a throwaway root and checks what the
# installed package does there (driven by daemon/tests/packaging.rs, which
# then parses the installed udev, sysctl, modprobe and tmpfiles files).
#
#   tests/packaging/check-deb.sh DEB ROOT
#
# ROOT must be an empty directory. The package is installed with
# `dpkg --root=ROOT --force-script-chrootless`: its maintainer scripts run
# on this machine with DPKG_ROOT=ROOT and must change nothing outside it,
# never this machine's /etc (a config file there would change every later
# test). Prints one `ok: ...` line per check; exits non-zero on the first
# failure, naming it.
set -euo pipefail
deb=$(realpath "$1")
root=$(realpath "$2")
fail() {
    echo "FAIL: $*" >&2
    exit 1
}

# A minimal root: an empty dpkg database, and the account files a Debian
# base system has (root, and the dialout group the units name).
mkdir -p "$root"/var/lib/dpkg/{info,updates,triggers} "$root/etc"
touch "$root/var/lib/dpkg/status" "$root/var/lib/dpkg/available"
printf 'root:x:0:0:root:/root:/bin/sh\n' >"$root/etc/passwd"
printf 'root:x:0:\ndialout:x:20:\n' >"$root/etc/group"
printf 'root:*:19000:0:99999:7:::\n' >"$root/etc/shadow"
printf 'root:*::\ndialout:*::\n' >"$root/etc/gshadow"
chmod 0640 "$root/etc/shadow" "$root/etc/gshadow"
# useradd reads the root's login.defs for the system id range.
if [ -e /etc/login.defs ]; then cp /etc/login.defs "$root/etc/"; fi

# The host's own account files, to prove the scripts left them alone.
host_before=$(cat /etc/passwd /etc/group | sha256sum)

# libc6 and passwd are not in the throwaway database: their absence is
# expected, the rest must configure cleanly.
dpkg --root="$root" --force-script-chrootless --force-depends --log=/dev/null -i "$deb" \
    >"$root/dpkg.log" 2>&1 || {
    cat "$root/dpkg.log" >&2
    fail "dpkg --root=$root -i $deb"
}
status=$(dpkg --root="$root" -s lightstage | sed -n 's/^Status: //p')
[ "$status" = "install ok installed" ] || fail "package status is '$status', not installed"
echo "ok: installed into $root ($status)"

[ "$host_before" = "$(cat /etc/passwd /etc/group | sha256sum)" ] ||
    fail "the maintainer scripts changed this machine's /etc/passwd or /etc/group"

# The postinst's user, group and directories, in the root's own files.
grep -q '^lightstage:x:[0-9]*:[0-9]*:[^:]*:/var/lib/lightstage:/usr/sbin/nologin$' "$root/etc/passwd" ||
    fail "no lightstage system user in $root/etc/passwd"
gid=$(awk -F: '$1 == "lightstage" { print $3 }' "$root/etc/group")
uid=$(awk -F: '$1 == "lightstage" { print $3 }' "$root/etc/passwd")
[ -n "$gid" ] || fail "no lightstage group in $root/etc/group"
[ "$(stat -c '%u:%g %a' "$root/var/lib/lightstage")" = "$uid:$gid 750" ] ||
    fail "/var/lib/lightstage is $(stat -c '%u:%g %a' "$root/var/lib/lightstage"), not $uid:$gid 750"
[ "$(stat -c '%u:%g %a' "$root/etc/lightstage")" = "0:$gid 750" ] ||
    fail "/etc/lightstage is $(stat -c '%u:%g %a' "$root/etc/lightstage"), not 0:$gid 750"
echo "ok: lightstage user $uid, group $gid, /var/lib/lightstage and /etc/lightstage"

# Running the postinst again (a reconfigure) must change nothing.
before=$(sha256sum "$root/etc/passwd" "$root/etc/group")
DPKG_ROOT=$root DPKG_MAINTSCRIPT_NAME=postinst "$root/var/lib/dpkg/info/lightstage.postinst" configure 0.1.0-1
[ "$before" = "$(sha256sum "$root/etc/passwd" "$root/etc/group")" ] || fail "a second postinst changed the accounts"
echo "ok: postinst is idempotent"

# systemd-analyze verify needs the targets a unit's default dependencies
# name; the root stands for a host with systemd, so its own units are
# copied from this machine's systemd (never over the package's files).
units=$root/usr/lib/systemd/system
for f in /lib/systemd/system/*.target /lib/systemd/system/*.slice; do
    [ -e "$units/$(basename "$f")" ] || cp "$f" "$units/"
done
# So are the programs of the package's dependencies the units run:
# ExecReload's /bin/kill (procps, a Depends; dpkg ran with --force-depends).
dpkg-deb -f "$deb" Depends | grep -qw procps ||
    fail "the package does not depend on procps, whose /bin/kill the units' ExecReload runs"
mkdir -p "$root/bin"
[ -e "$root/bin/kill" ] || cp /bin/kill "$root/bin/kill"
# Any warning (an unknown key, a missing man page, a missing binary) fails.
verify=$(MANPATH=$root/usr/share/man systemd-analyze verify --root="$root" \
    lightstage.service lightstage-node@a.service 2>&1) || fail "systemd-analyze verify: $verify"
[ -z "$verify" ] || fail "systemd-analyze verify warned: $verify"
echo "ok: systemd-analyze verify lightstage.service lightstage-node@a.service"
# Both daemons speak sd_notify: a unit left Type=simple would never see
# READY=1, and without WatchdogSec a wedged supervision loop stays up.
for unit in lightstage.service lightstage-node@.service; do
    for line in Type=notify NotifyAccess=main WatchdogSec=30s Restart=on-failure; do
        grep -qx "$line" "$units/$unit" || fail "$unit lacks $line"
    done
done
echo "ok: both units are Type=notify with a 30 s watchdog"

# The installed binary runs from the root.
bin=$root/usr/bin/lightstage
version=$("$bin" --version) || fail "$bin --version"
[ "$version" = "lightstage $(dpkg-deb -f "$deb" Version | sed 's/-[^-]*$//')" ] ||
    fail "$bin --version printed '$version', not the package's version"
help=$("$bin" --help)
for sub in serve capture node nodes devices camera leds take; do
    grep -Eq "^  $sub +" <<<"$help" || fail "$bin --help lists no '$sub' subcommand"
done
grep -q generate-assets <<<"$help" && fail "$bin --help shows the hidden generate-assets"
echo "ok: $bin --version ($version), --help lists the subcommands"
# The shipped config parses, and says what the service would use.
shown=$("$bin" config show --config "$root/etc/lightstage/config.toml" --json) ||
    fail "config show of the shipped config: $shown"
grep -q '"/var/lib/lightstage"' <<<"$shown" || fail "the shipped config's data is not /var/lib/lightstage: $shown"
[ "$(stat -c '%u:%g %a' "$root/etc/lightstage/config.toml")" = "0:$gid 640" ] ||
    fail "/etc/lightstage/config.toml is $(stat -c '%u:%g %a' "$root/etc/lightstage/config.toml"), not 0:$gid 640"
echo "ok: the shipped /etc/lightstage/config.toml parses, readable by the service's group"
# The doctor runs from the installed path (on the simulated dome every
# device check passes; no write probe, so it is quick).
report=$("$bin" doctor --dome sim --json --write-test-mib 0 --data "$root/var/lib/lightstage") ||
    fail "$bin doctor: $report"
grep -q '"checks"' <<<"$report" || fail "$bin doctor printed no checks: $report"
echo "ok: $bin doctor runs from the installed path"

# Man pages: every page renders through groff without a warning.
man_dir=$root/usr/share/man/man1
[ -e "$man_dir/lightstage.1.gz" ] || fail "no lightstage.1.gz in $man_dir"
pages=0
for page in "$man_dir"/*.1.gz; do
    warnings=$(zcat "$page" | groff -man -Tutf8 -ww -z 2>&1) || fail "groff on $page: $warnings"
    [ -z "$warnings" ] || fail "groff warned on $page: $warnings"
    pages=$((pages + 1))
done
rendered=$(MANPAGER=cat MANWIDTH=80 man -l "$man_dir/lightstage-serve.1.gz" 2>&1) ||
    fail "man -l lightstage-serve.1.gz: $rendered"
grep -q -- '--dome' <<<"$rendered" || fail "man -l lightstage-serve.1.gz does not mention --dome"
echo "ok: $pages man pages render (groff -ww), man -l shows lightstage-serve(1)"

# Completions: bash parses and registers them; zsh and fish where installed.
bash_completion=$root/usr/share/bash-completion/completions/lightstage
bash -n "$bash_completion" || fail "bash -n $bash_completion"
registered=$(bash --norc --noprofile -c ". '$bash_completion' && complete -p lightstage") ||
    fail "sourcing $bash_completion registers no completion for lightstage"
echo "ok: bash completion loads ($registered)"
for shell in zsh fish; do
    case $shell in
    zsh) file=$root/usr/share/zsh/vendor-completions/_lightstage ;;
    fish) file=$root/usr/share/fish/vendor_completions.d/lightstage.fish ;;
    esac
    [ -s "$file" ] || fail "no $shell completion at $file"
    if command -v $shell >/dev/null; then
        $shell -n "$file" || fail "$shell -n $file"
        echo "ok: $shell -n $file"
    else
        echo "skip: $shell not installed; $file is present but not parsed"
    fi
done
