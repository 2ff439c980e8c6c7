#!/usr/bin/env bash
# Installs the pinned schemathesis into the `python3` on PATH unless that
# version is there already. Run as `python3 -m schemathesis.cli`, never as
# `st`: pip run as `python3 -m pip` under pyenv writes no shim for a new
# console script, so `st` is missing on the first run of a new machine.
set -euo pipefail
VERSION=${SCHEMATHESIS_VERSION:-4.32.5}
installed() {
    python3 -c 'import importlib.metadata as m; print(m.version("schemathesis"))' 2>/dev/null || true
}
if [ "$(installed)" != "$VERSION" ]; then
    python3 -m pip install --quiet --disable-pip-version-check "schemathesis==$VERSION" >&2
fi
[ "$(installed)" = "$VERSION" ] || { echo "schemathesis $VERSION did not install" >&2; exit 1; }
python3 -m schemathesis.cli --version >&2
