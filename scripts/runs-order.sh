#!/usr/bin/env bash
# Builds one mine's first run and two later runs without anchors (days 2 and 3) in both
# orders of the later runs, and says how far apart the two maps put each run's
# reference poses, and what each build found (runs, anchors by source, changes).
#
#   cargo build --release -p timtam-studio
#   scripts/runs-order.sh [SEED] [WORK_DIR]
#
# The binary is target/release/timtam, or $TIMTAM.
set -euo pipefail
seed="${1:-3}"
work="${2:-/tmp/timtam-runs-order}"
bin="${TIMTAM:-$(cd "$(dirname "$0")/.." && pwd)/target/release/timtam}"
rm -rf "$work"
mkdir -p "$work"
cd "$work"
"$bin" simulate d1 --length-m 30 --seed "$seed" >/dev/null
"$bin" simulate d2 --length-m 30 --seed "$seed" --day 2 >/dev/null
"$bin" simulate d3 --length-m 30 --seed "$seed" --day 3 >/dev/null
"$bin" build d1 d2 d3 --out m123 >b123.txt 2>&1
"$bin" build d1 d3 d2 --out m132 >b132.txt 2>&1
python3 - <<'PY'
import csv, json, math

def poses(path):
    return {r["frame_id"]: (float(r["x"]), float(r["y"]), float(r["theta"]))
            for r in csv.DictReader(open(path))}

a, b = poses("m123/reference_poses.csv"), poses("m132/reference_poses.csv")
for day, prefix in [("day 1", "r"), ("day 2", "d2"), ("day 3", "d3")]:
    ids = [k for k in a if k.startswith(prefix) and k in b]
    if not ids:
        continue
    d = [math.hypot(a[k][0] - b[k][0], a[k][1] - b[k][1]) for k in ids]
    t = [abs(a[k][2] - b[k][2]) for k in ids]
    print(f"{day}: {len(ids)} frames, the two orders {1000 * math.sqrt(sum(x * x for x in d) / len(d)):.2f} mm RMS apart, "
          f"{1000 * max(d):.2f} mm max, headings {math.degrees(max(t)):.3f} deg max")
for m in ["m123", "m132"]:
    j = json.load(open(f"{m}/map.json"))
    print(m, "runs:", [(r["survey"], "registered" if r["registered"] else "anchored",
                       r["anchors"]["automatic"]) for r in j["runs"]])
    print(m, "changes:", [(c["run"], round(c["x_min"], 2), round(c["y_min"], 2),
                          round(c["x_max"], 2), round(c["y_max"], 2), round(c["area_m2"], 2))
                         for c in j["changes"]])
PY
echo "against the truth (each build's runs in its order):"
grep -h "reference poses against ground truth" b123.txt b132.txt
