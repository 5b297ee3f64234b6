#!/usr/bin/env bash
# The main job at this stage, on the virtual LPRF: render a short 360-degree scan of the thesis cube,
# publish it on a live ROS 2 graph and record it to a bag, replay the recording into a second recorder,
# and print what was rendered, recorded and replayed. Output: out/demo/.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
source "$root/tools/env.sh"
out="$root/out/demo"
rm -rf "$out"
mkdir -p "$out"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( 101 + $$ % 100 ))}"
lprf() { python -m lprf.cli "$@"; }
pids=()
trap 'for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done' EXIT

echo "== 1. render a 360-degree scan of the cube with the virtual LPRF (24 cuts, 1296x972, noise and speckle)"
lprf sim render cube --out "$out/frames" --angles 0:360:15 --scale 0.5 --set laser.speckle_contrast=0.3 | tail -n 1
lprf bag from-folder "$out/frames" --out "$out/rendered" --compression none
frames=$(grep -c '^- image:' "$out/frames/manifest.yaml")
messages=$(( frames * 3 ))

echo "== 2. publish it at the camera's 14 fps and record it from the graph (separate processes, DDS)"
lprf bag record -o "$out/recorded" --max-messages "$messages" /lprf/image_raw /lprf/camera_info /lprf/sim/truth > "$out/record.log" 2>&1 &
pids+=($!)
lprf bag play "$out/rendered" --wait-for-subscribers 1 > "$out/play.log"
wait "${pids[-1]}"

echo "== 3. replay the recording as fast as the subscriber drains it, into a second recorder"
lprf bag record -o "$out/replayed" --max-messages "$messages" /lprf/image_raw /lprf/camera_info /lprf/sim/truth > "$out/record2.log" 2>&1 &
pids+=($!)
lprf bag play "$out/recorded" --drain --wait-for-subscribers 1 > "$out/play2.log"
wait "${pids[-1]}"

echo "== summary"
lprf bag info "$out/recorded"
echo "-- rendered vs recorded"
lprf bag compare "$out/rendered" "$out/recorded"
echo "-- recorded vs replayed"
lprf bag compare "$out/recorded" "$out/replayed"
echo "frames, ground truth and bags are in $out"
