#!/usr/bin/env bash
# Installs the pinned schemathesis into the `python3` on PATH unless that
# version is there already. tests/api/schemathesis.sh runs it as `python3
# -m schemathesis.cli`, so the interpreter pip installed into is the one
# that runs it, whatever `st` PATH finds first.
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
