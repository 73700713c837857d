#!/usr/bin/env bash
# Headless Chromium for the web-viewer test (tests/viz/test_viewer_web.py): Debian's 'chromium' package.
# Usage: bash scripts/setup_viewer.sh   (does nothing when chromium is already on PATH)
set -euo pipefail
if command -v chromium >/dev/null || command -v chromium-browser >/dev/null; then
    exit 0
fi
if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq chromium
elif command -v sudo >/dev/null; then
    sudo apt-get update -qq && sudo apt-get install -y -qq chromium
else
    echo "setup_viewer: chromium is missing and this user cannot install it; the web-viewer test will skip" >&2
fi
