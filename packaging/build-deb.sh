#!/usr/bin/env bash
# Builds the Debian package (docs/packaging.md) and prints the .deb's path:
# builds the binary, writes the man pages and shell completions it
# generates from its clap definitions (`lightstage generate-assets`) into
# packaging/generated/, then runs cargo deb on them without a second build.
#
#   LIGHTSTAGE_DEB_PROFILE  cargo profile (default release, what a rig
#                           installs; CI packages the dev build its tests
#                           already made, so no second workspace build)
#   LIGHTSTAGE_DEB_OUT      directory for the .deb (default
#                           $CARGO_TARGET_DIR/debian)
#   LIGHTSTAGE_DEB_NO_BUILD package the binary already built, build nothing
#   CARGO_DEB               the cargo-deb binary (default: the cached one
#                           tests/packaging/install-cargo-deb.sh installs)
set -euo pipefail
cd "$(dirname "$0")/.."
profile=${LIGHTSTAGE_DEB_PROFILE:-release}
case "$profile" in
dev) profile_dir=debug ;;
*) profile_dir=$profile ;;
esac
target=${CARGO_TARGET_DIR:-$PWD/target}
out=${LIGHTSTAGE_DEB_OUT:-$target/debian}
cargo_deb=${CARGO_DEB:-$(tests/packaging/install-cargo-deb.sh)}

# LIGHTSTAGE_DEB_NO_BUILD=1: package the binary already in the target
# directory (the package test, over the binary its own build made).
if [ -z "${LIGHTSTAGE_DEB_NO_BUILD:-}" ]; then
    cargo build -p lightstage-daemon --bin lightstage --profile "$profile" >&2
fi

generated=packaging/generated
rm -rf "$generated"
"$target/$profile_dir/lightstage" generate-assets --out "$generated"
# Debian ships man pages compressed; -n keeps the package reproducible.
gzip -9n "$generated"/man/*.1

mkdir -p "$out"
# gzip: cargo-deb is built without xz (install-cargo-deb.sh). The dev
# build's package is for the test: compressed fast (4 s, not 3 min).
compression=(--compress-type gz)
if [ "$profile" = dev ]; then compression+=(--fast); fi
"$cargo_deb" -p lightstage-daemon --no-build --profile "$profile" "${compression[@]}" \
    --output "$out" --quiet >&2
ls -t "$out"/lightstage_*.deb | head -n 1
