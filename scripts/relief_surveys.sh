#!/usr/bin/env bash
# The back's relief on rendered photograph surveys: simulates 40 m mines over a
# photograph (`--texture`) with a rock back of 3 and 10 cm and a flat one, exact anchors,
# pinhole and fisheye, with and without wheel slip; builds each map on the plane and
# with `{"relief": {"estimate": true}}`, and evaluates the queries with the relief.
# Prints, a survey at a time: the reference poses against the truth and the build's
# time each way, the relief step's own time, and the queries' figures.
#
#   scripts/relief_surveys.sh OUT TEXTURE [--bin target/release/timtam]
set -euo pipefail
out=${1:?usage: relief_surveys.sh OUT TEXTURE [--bin BIN]}
texture=${2:?usage: relief_surveys.sh OUT TEXTURE [--bin BIN]}
bin=target/release/timtam
if [ "${3:-}" = "--bin" ]; then bin=${4:?--bin needs a path}; fi
bin=$(realpath "$bin")
texture=$(realpath "$texture")
mkdir -p "$out"
cd "$out"
echo '{"relief": {"estimate": true}}' > relief.json
while read -r name flags; do
    # shellcheck disable=SC2086
    [ -d "$name" ] || "$bin" simulate "$name" --length-m 40 --texture "$texture" --anchor-sigma-m 0 $flags >/dev/null 2>&1
    for kind in plane relief; do
        params=()
        [ "$kind" = relief ] && params=(--params relief.json)
        rm -rf "$name.$kind"
        start=$(date +%s.%N)
        "$bin" build "$name" --out "$name.$kind" "${params[@]}" >/dev/null 2>&1
        end=$(date +%s.%N)
        python3 - "$name" "$kind" "$start" "$end" <<'PY'
import json, sys
name, kind, start, end = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
build = json.load(open(f"{name}.{kind}/map.json"))["build"]
p, r = build["reference_pose_error_m"], build.get("relief")
line = f"{name} {kind}: poses {p['rms']*1e3:.1f} mm RMS, {p['max']*1e3:.1f} max; build {end-start:.1f} s"
if r:
    line += f"; relief step {r['seconds']:.1f} s, {r['cells']} cells, {r['plane_levels']} levels kept on the plane"
print(line, flush=True)
PY
    done
    "$bin" eval "$name" --json "$name.eval.json" --params relief.json >/dev/null 2>&1
    python3 - "$name" <<'PY'
import json, sys
name = sys.argv[1]
d = json.load(open(f"{name}.eval.json"))
f = d["final_error_m"]
print(f"{name} queries with the relief: reduction {d['mean_error_reduction']:.3f}, "
      f"{d['applied']} of {d['queries']} applied, {d['harmful']} harmful, "
      f"median {f['median']*1e3:.1f} mm, p95 {f['p95']*1e3:.1f} mm", flush=True)
PY
done <<'LIST'
rock3-pinhole --seed 1 --ceiling-rock-m 0.03
rock3-pinhole-slip --seed 5 --ceiling-rock-m 0.03 --slip
rock3-fisheye --seed 1 --ceiling-rock-m 0.03 --lens fisheye
rock10-pinhole --seed 1 --ceiling-rock-m 0.1
rock10-pinhole-5 --seed 5 --ceiling-rock-m 0.1
rock10-fisheye-slip --seed 5 --ceiling-rock-m 0.1 --lens fisheye --slip
flat-pinhole --seed 1 --ceiling-relief-m 0
LIST
