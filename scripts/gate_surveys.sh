#!/usr/bin/env bash
# The refinement's default gate on rendered photograph surveys it was not fitted on
# (the shipped model was fitted on seeds 7 and 8): simulates 40 m mines over
# scikit-image's photographs (gravel, moon, grass, brick and a 2 x 2 mosaic of the
# four), pinhole and fisheye, seed 11 (and 12 for the harder ones), makes one survey's
# queries blurred and lit as on another day (scripts/harsh_queries.py), then runs
# `timtam eval` with the default parameters on each, and, with --calibrate, again after
# `timtam calibrate` on the map eval built. Prints one table row a survey.
#
#   scripts/gate_surveys.sh OUT [--calibrate] [--bin target/release/timtam]
#
# Needs python3 with numpy, scikit-image and opencv-python.
set -euo pipefail
out=${1:?usage: gate_surveys.sh OUT [--calibrate] [--bin BIN]}
shift
calibrate=0
bin=target/release/timtam
while [ $# -gt 0 ]; do
    case $1 in
        --calibrate) calibrate=1 ;;
        --bin) bin=$2; shift ;;
        *) echo "unknown argument $1" >&2; exit 2 ;;
    esac
    shift
done
mkdir -p "$out"
python3 "$(dirname "$0")/photo_textures.py" "$out"
surveys=(
    "gravel pinhole 11"
    "gravel fisheye 11"
    "moon pinhole 11"
    "moon fisheye 11"
    "grass pinhole 11"
    "brick pinhole 11"
    "brick fisheye 12"
    "mixed pinhole 11"
    "mixed fisheye 12"
    "gravel pinhole 12 harsh"
    "mixed pinhole 12 harsh"
)
for s in "${surveys[@]}"; do
    read -r texture lens seed harsh <<<"$s"
    name="$texture-$lens-$seed${harsh:+-$harsh}"
    dir="$out/$name"
    if [ ! -f "$dir/survey.json" ]; then
        "$bin" simulate "$dir.raw" --seed "$seed" --length-m 40 --texture "$out/$texture.png" \
            --lens "$lens" --query-spacing-m 0.5 >/dev/null 2>&1
        if [ -n "${harsh:-}" ]; then
            python3 scripts/harsh_queries.py "$dir.raw" "$dir" --blur-m 0.025 --gain 1.3 \
                --lamp 0.3 --dust 0.002 --seed "$seed" >/dev/null
            rm -rf "$dir.raw"
        else
            mv "$dir.raw" "$dir"
        fi
    fi
    "$bin" eval "$dir" --json "$out/$name.json" >/dev/null 2>&1
    runs=("$out/$name.json")
    if [ "$calibrate" = 1 ]; then
        rm -rf "$out/$name.map"
        "$bin" build "$dir" --out "$out/$name.map" >/dev/null 2>&1
        "$bin" calibrate "$out/$name.map" "$dir" --json "$out/$name.gate.json" >/dev/null 2>&1
        "$bin" refine "$out/$name.map" "$dir" --json "$out/$name.refined.json" >/dev/null 2>&1
        runs+=("$out/$name.refined.json")
    fi
    python3 - "$name" "${runs[@]}" <<'EOF'
import json, math, sys
name = sys.argv[1]
for path in sys.argv[2:]:
    r = json.load(open(path))
    res = r["results"]
    def err(p, g):
        return math.hypot(p[0] - g[0], p[1] - g[1])
    coarse = [err(q["coarse"], q["gt"]) for q in res if q["gt"]]
    final = [err(q["final"], q["gt"]) for q in res if q["gt"]]
    refined = [err(q["refined"], q["gt"]) for q in res if q["gt"]]
    harmful = sum(1 for q, c, f in zip(res, coarse, final) if q["applied"] and f > c)
    close = [q for q, e in zip(res, refined) if e < 0.02]
    close_applied = sum(1 for q in close if q["applied"]) / max(1, len(close))
    final.sort()
    med = final[len(final) // 2]
    red = 1 - (sum(final) / len(final)) / (sum(coarse) / len(coarse))
    kind = "eval (default)" if path.endswith(f"{name}.json") else "refine, map calibrated"
    print(f"| {name} | {kind} | {len(res)} | {red:.3f} | {sum(q['applied'] for q in res)} | {harmful} | {100*close_applied:.1f} % | {1000*med:.1f} mm |")
EOF
done
