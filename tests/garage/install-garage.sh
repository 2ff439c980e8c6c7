#!/usr/bin/env bash
# Installs Garage (the S3-compatible object store the storage tests run
# against; AGPL, a test peer only, never a dependency) into a stable cache
# directory that later runs reuse, and prints the binary's path. The first
# build takes about 15 minutes on 2 cores; after that this returns at once.
# Only the features a single test node needs: SQLite metadata, bundled C
# libraries (no -dev packages).
set -euo pipefail
VERSION=${GARAGE_VERSION:-2.5.0}
CACHE=${LIGHTSTAGE_CACHE:-$HOME/.cache/lightstage}
ROOT=$CACHE/garage-$VERSION
BIN=$ROOT/bin/garage
if [ ! -x "$BIN" ] || ! "$BIN" --version 2>/dev/null | grep -q "$VERSION"; then
    mkdir -p "$CACHE"
    CARGO_TARGET_DIR=$CACHE/garage-build cargo install garage --version "$VERSION" --locked \
        --no-default-features --features bundled-libs,sqlite --root "$ROOT" >&2
    # The build tree is not needed once the binary is installed.
    rm -rf "$CACHE/garage-build"
fi
echo "$BIN"
