#!/usr/bin/env bash
# make test with CPU hogs beside it: the suite must hold on a loaded machine (issue 17 asks for 3 runs in a
# row with two hogs on 2 cores). Usage: tools/load_test.sh [HOGS] [RUNS]  (defaults 2 and 3). Stops at the
# first failing run; prints each run's time and result. The hogs end with the script, even a killed one:
# each spins on a check that the script still runs.
set -uo pipefail
hogs="${1:-2}"
runs="${2:-3}"
root="$(cd "$(dirname "$0")/.." && pwd)"
pids=()
cleanup() { [ ${#pids[@]} -gt 0 ] && kill "${pids[@]}" 2>/dev/null; }
trap cleanup EXIT
trap 'exit 130' INT TERM
script=$$
for _ in $(seq "$hogs"); do
  ( while kill -0 "$script" 2>/dev/null; do :; done ) &
  pids+=($!)
done
mkdir -p "$root/log"
echo "load_test: $hogs CPU hog(s) on $(nproc) core(s); $runs run(s) of make test"
for run in $(seq "$runs"); do
  start=$(date +%s)
  make -C "$root" test > "$root/log/load_test_run$run.txt" 2>&1
  code=$?
  echo "load_test: run $run of $runs: exit $code in $(( $(date +%s) - start )) s (log/load_test_run$run.txt)"
  if [ "$code" -ne 0 ]; then
    tail -30 "$root/log/load_test_run$run.txt"
    exit "$code"
  fi
done
echo "load_test: passed $runs run(s) in a row with $hogs hog(s)"
