#!/usr/bin/env bash
# Sets up the project environment: the virtualenv with every pinned package, the two paths the ROS 2
# wheels' CMake exports name, and the colcon build of lprf_interfaces. Idempotent: each step is skipped
# when what it produces is up to date.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
venv="${LPRF_VENV:-$root/.venv}"
python="${LPRF_PYTHON:-python3.11}"

step() { printf '[setup] %s\n' "$*"; }

# 1. Virtualenv with the pinned packages (re-installed when requirements.txt changes).
req_hash="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$venv/.requirements.sha256" 2>/dev/null)" != "$req_hash" ]; then
  command -v "$python" >/dev/null || { echo "setup: $python not found; install Python 3.11 (the ROS 2 Jazzy wheels are built for it)" >&2; exit 1; }
  step "creating $venv and installing requirements.txt (first time: a few minutes)"
  [ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
  # pip itself runs without the ROS bootstrap re-exec.
  required="$(mktemp)"
  grep -v '# optional$' requirements.txt > "$required"
  _ROS_WHEELS_BOOTSTRAP_COMPLETE=1 "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$required"
  rm -f "$required"
  grep '# optional$' requirements.txt | sed 's/ *# optional$//' | while read -r extra; do
    _ROS_WHEELS_BOOTSTRAP_COMPLETE=1 "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$extra" \
      || step "warning: the optional $extra could not be installed; what needs it will say so"
  done
  echo "$req_hash" > "$venv/.requirements.sha256"
fi

# 2. The wheels' exported CMake targets name these two paths; make them exist.
link_once() {  # target link
  if [ ! -e "$2" ]; then mkdir -p "$(dirname "$2")"; ln -sfn "$1" "$2"; fi
}
py_include="$(_ROS_WHEELS_BOOTSTRAP_COMPLETE=1 "$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
link_once "$py_include" /opt/python/cp311-cp311/include/python3.11
link_once "$venv/lib/python3.11/site-packages/numpy/_core/include" \
  /opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include

# 3. The interfaces package, rebuilt when its sources change.
# shellcheck source=env.sh
source "$root/tools/env.sh"
stamp="$root/install/lprf_interfaces/.lprf-sources.sha256"
src_hash="$(find src/lprf_interfaces -type f | sort | xargs sha256sum | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$src_hash" ]; then
  step "building lprf_interfaces with colcon (first time: about a minute)"
  mkdir -p log
  colcon --log-base log build --packages-select lprf_interfaces \
    --event-handlers console_cohesion- summary+ \
    --cmake-args -DPython3_EXECUTABLE="$venv/bin/python" -DBUILD_TESTING=OFF > log/colcon-interfaces.txt 2>&1 \
    || { cat log/colcon-interfaces.txt >&2; echo "setup: colcon build of lprf_interfaces failed (log/colcon-interfaces.txt)" >&2; exit 1; }
  echo "$src_hash" > "$stamp"
fi
step "environment ready"
