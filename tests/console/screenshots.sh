#!/usr/bin/env bash
# Regenerates the console's screenshots in docs/console/ (docs/console.md):
# builds the daemon and runs the browser test, which saves them at
# 1280x800 there instead of in a temporary directory. Commit the PNGs.
#
#   tests/console/screenshots.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
mkdir -p docs/console
LIGHTSTAGE_CONSOLE_SCREENSHOTS="$PWD/docs/console" \
    cargo test -p lightstage-daemon --test console_browser a_take_run_from_the_console_in_chromium \
    -- --exact --nocapture
rm -f docs/console/failure.png
ls -l docs/console/*.png
