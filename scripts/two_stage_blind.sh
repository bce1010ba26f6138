#!/usr/bin/env bash
# The two-stage pipeline without the query run's odometry: simulates 40 m mines over
# scikit-image's photographs (queries every 0.5 m), empties the `odom_*` columns of
# their query rows, and runs `timtam eval S --coarse wifi` with the default gate on
# each, with and without the queries' odometry. Prints one line a survey: queries
# within 10 cm, harmful, and how many were placed from the queries beside them in time
# (`tracked`).
#
#   scripts/two_stage_blind.sh OUT [--speed-variation F] [--bin target/release/timtam]
#
# Needs python3 with numpy, scikit-image and opencv-python.
set -euo pipefail
out=${1:?usage: two_stage_blind.sh OUT [--speed-variation F] [--bin BIN]}
shift
variation=0
bin=target/release/timtam
while [ $# -gt 0 ]; do
    case $1 in
        --speed-variation) variation=$2; shift ;;
        --bin) bin=$2; shift ;;
        *) echo "unknown argument $1" >&2; exit 2 ;;
    esac
    shift
done
bin=$(realpath "$bin")
mkdir -p "$out"
python3 "$(dirname "$0")/photo_textures.py" "$out"
while read -r texture lens seed; do
    name="$texture-$lens-$seed-v$variation"
    dir="$out/$name"
    if [ ! -f "$dir/survey.json" ]; then
        "$bin" simulate "$dir.odometry" --seed "$seed" --length-m 40 --texture "$out/$texture.png" \
            --lens "$lens" --query-spacing-m 0.5 --query-speed-variation "$variation" >/dev/null 2>&1
        python3 - "$dir.odometry" "$dir" <<'PY'
import csv, shutil, sys
src, dst = sys.argv[1], sys.argv[2]
shutil.copytree(src, dst)
rows = list(csv.DictReader(open(f"{src}/frames.csv", newline="")))
for r in rows:
    if r["role"] == "query":
        for k in ("odom_x", "odom_y", "odom_theta"):
            r[k] = ""
with open(f"{dst}/frames.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
    w.writeheader()
    w.writerows(rows)
PY
    fi
    for kind in odometry blind; do
        survey=$dir
        [ "$kind" = odometry ] && survey=$dir.odometry
        "$bin" eval "$survey" --json "$dir.$kind.json" --coarse wifi >/dev/null 2>&1
    done
    python3 - "$name" "$dir" <<'PY'
import json, math, sys
name, dir = sys.argv[1], sys.argv[2]
def figures(kind):
    d = json.load(open(f"{dir}.{kind}.json"))
    res = d["results"]
    near = sum(1 for r in res if r["gt"] and math.hypot(r["final"][0] - r["gt"][0], r["final"][1] - r["gt"][1]) < 0.10)
    tracked = sum(1 for r in res if r.get("tracked") and r["applied"])
    return near, len(res), d["harmful"], tracked
n, q, h, t = figures("blind")
no, qo, ho, _ = figures("odometry")
print(f"{name}: without query odometry {n} of {q} within 10 cm ({100 * n / max(q, 1):.0f} %), "
      f"{h} harmful, {t} placed by the track; with it {no} of {qo}, {ho} harmful", flush=True)
PY
done <<'LIST'
gravel pinhole 11
mixed pinhole 11
moon fisheye 11
grass pinhole 12
brick fisheye 12
gravel fisheye 13
moon pinhole 13
LIST
