#!/usr/bin/env bash
# Starts the studio on the bundled sample in a virtual X display (Xvfb), reports how
# soon the map is on screen, and writes a screenshot of the real window.
#   needs: apt-get install xvfb imagemagick
#   usage: scripts/window-screenshot.sh [OUT.png]   (default screenshots/window.png)
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-screenshots/window.png}"
cargo build --release -p timtam-studio
display=":97"
Xvfb "$display" -screen 0 1400x860x24 >/dev/null 2>&1 &
xvfb=$!
trap 'kill $app $xvfb 2>/dev/null || true' EXIT
sleep 1
export DISPLAY="$display"
TIMTAM_STUDIO_DIR="$(mktemp -d)" ./target/release/timtam 2>/tmp/timtam-window.log &
app=$!
sleep 4
import -window root "$out"
grep "on screen" /tmp/timtam-window.log || echo "the map was not reported on screen"
echo "wrote $out"
