#!/usr/bin/env bash
# The main job on the virtual LPRF (`lprf demo`): starts the sim node set, calibrates camera, laser plane
# and table axis through its services, scans the thesis cube with the Scan action (recorded to a bag),
# evaluates it, and prints the accuracy against the simulator's ground truth. Output: out/demo/.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
source "$root/tools/env.sh"
out="$root/out/demo"
rm -rf "$out"
# A DDS domain of its own, so that other graphs on this machine are not heard.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( 101 + $$ % 100 ))}"
cd "$root"
python -m lprf.cli demo --out "$out"
