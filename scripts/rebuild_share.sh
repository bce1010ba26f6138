#!/usr/bin/env bash
# What a rebuild costs against a fresh build: SURVEY is copied, built, built again
# unchanged, its first anchor moved by 2 mm and rebuilt into the same folder (which
# takes every registration from registrations.bin), and the moved survey built fresh
# into another folder; the two reference_poses.csv must be the same bytes.
# Usage: scripts/rebuild_share.sh SURVEY   (after `cargo build --release`)
set -euo pipefail
T="$(cd "$(dirname "$0")/.." && pwd)/target/release/timtam"
W="$(mktemp -d)"
trap 'rm -rf "$W"' EXIT
cp -r "$1" "$W/s"
timed() {
    local s e
    s=$(date +%s.%N)
    "$@" 2>"$W/last.err" >/dev/null
    e=$(date +%s.%N)
    echo "$e - $s" | bc
}
fresh=$(timed "$T" build "$W/s" --out "$W/m")
grep -o "poses: .*" "$W/last.err"
unchanged=$(timed "$T" build "$W/s" --out "$W/m")
grep -o "poses: .*" "$W/last.err"
python3 - "$W/s/anchors.csv" <<'PY'
import sys
path = sys.argv[1]
lines = open(path).read().splitlines()
cells = lines[1].split(",")
cells[1] = repr(float(cells[1]) + 0.002)
lines[1] = ",".join(cells)
open(path, "w").write("\n".join(lines) + "\n")
PY
moved=$(timed "$T" build "$W/s" --out "$W/m")
grep -o "poses: .*" "$W/last.err"
fresh_moved=$(timed "$T" build "$W/s" --out "$W/fresh")
cmp "$W/m/reference_poses.csv" "$W/fresh/reference_poses.csv" &&
    echo "the rebuild's reference poses are the fresh build's, byte for byte"
echo "fresh ${fresh} s, unchanged rebuild ${unchanged} s, rebuild with the anchor moved ${moved} s, fresh build of the moved survey ${fresh_moved} s: share $(echo "scale=3; $moved / $fresh_moved" | bc)"
