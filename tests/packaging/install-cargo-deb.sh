#!/usr/bin/env bash
# Installs cargo-deb (builds the Debian package, packaging/build-deb.sh) into
# a stable cache directory that later runs reuse, and prints the binary's
# path. The first build takes a few minutes on 2 cores; after that this
# returns at once. Without its default features: no xz (the package is
# gzip-compressed) and no debug-id (no separate debug symbols are shipped),
# so no C library is compiled.
set -euo pipefail
VERSION=${CARGO_DEB_VERSION:-3.8.0}
CACHE=${LIGHTSTAGE_CACHE:-$HOME/.cache/lightstage}
ROOT=$CACHE/cargo-deb-$VERSION
BIN=$ROOT/bin/cargo-deb
if [ ! -x "$BIN" ] || ! "$BIN" --version 2>/dev/null | grep -q "$VERSION"; then
    mkdir -p "$CACHE"
    CARGO_TARGET_DIR=$CACHE/cargo-deb-build cargo install cargo-deb --version "$VERSION" --locked \
        --no-default-features --features gzip --root "$ROOT" >&2
    # The build tree is not needed once the binary is installed.
    rm -rf "$CACHE/cargo-deb-build"
fi
echo "$BIN"
