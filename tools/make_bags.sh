#!/usr/bin/env bash
# Regenerates the committed bags in bags/ from the virtual LPRF (deterministic: fixed seeds).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
# A 360-degree scan of the thesis cube, 12 cuts, frames binned to 648x486, realistic noise and speckle.
"$root/lprf" sim render cube --out "$tmp/cube" --angles 0:360:30 --scale 0.25 --set laser.speckle_contrast=0.3
rm -rf "$root/bags/sim_cube_scan"
"$root/lprf" bag from-folder "$tmp/cube" --out "$root/bags/sim_cube_scan" --compression zstd
# The lines of a 360-degree scan of the cube (36 cuts, laser-off/on pairs, 648x486): what the tracker
# publishes, with the table's state at each cut; replayed into the reconstruction node in CI.
"$root/lprf" sim render cube --out "$tmp/lines" --angles 0:360:10 --scale 0.25 --laser pair --set laser.speckle_contrast=0.3
rm -rf "$root/bags/sim_cube_lines"
"$root/lprf" bag lines-from-folder "$tmp/lines" --out "$root/bags/sim_cube_lines"
# A calibration session (648x486, noise and speckle) as `make demo` takes one: 20 camera views, 4 laser-off/on
# pairs, the board on the table at 12 angles; the frames as the calibration node publishes those it stores,
# replayed into it in CI. (12 views and 8 angles leave the axis 0.59 mm off: too weak for the 0.4 mm limit.)
"$root/lprf" sim calibration-set --out "$tmp/calibration" --scale 0.25 --camera-views 20 --laser-poses 4 \
  --angles 0:360:30 --seed 5 --set laser.speckle_contrast=0.3
rm -rf "$root/bags/sim_calibration"
"$root/lprf" bag calibration-from-folders "$tmp/calibration/camera" "$tmp/calibration/laser" \
  "$tmp/calibration/table" --out "$root/bags/sim_calibration"
