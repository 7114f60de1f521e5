#!/usr/bin/env bash
# Screenshot a report.html in headless Chromium (Debian's chromium; not installed by setup).
#   tools/screenshot_report.sh out/demo/report.html build/report.png
set -euo pipefail
html=$(realpath "$1"); png=${2:-build/report.png}
mkdir -p "$(dirname "$png")"
profile=$(mktemp -d)
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
  --disable-component-update --disable-sync --user-data-dir="$profile" --window-size=1280,2400 \
  --screenshot="$(realpath -m "$png")" "file://$html" 2>/dev/null
rm -rf "$profile"
echo "$png"
