"""The readers' fuzzers (src/lprf_bringup/test/test_fuzz_readers.py) with a larger budget than the test's:

    source tools/env.sh && python bench/bench_fuzz.py [--examples 2000]

Runs each property with --examples cases (hypothesis, a fresh random seed each run) and prints, per reader,
the cases tried, how many read or were refused as they must, the failures and the time. The test's own
budget (40 a reader) in the same run is the baseline: what CI tries."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "src" / "lprf_bringup" / "test" / "test_fuzz_readers.py"
TEST_BUDGET = 40


def run(examples: int) -> tuple[dict, float, int]:
    """{test: (passing, failing)} of the generated cases from hypothesis's statistics, the wall time and
    pytest's exit code."""
    env = {**os.environ, "FUZZ_EXAMPLES": str(examples)}
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--tb=line", "-p", "no:cacheprovider", "--hypothesis-show-statistics"]
        + [str(TESTS)],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    elapsed = time.perf_counter() - start
    counts, test, phase = {}, None, ""
    for line in done.stdout.splitlines():
        header = re.match(r".*::(test_\w+):", line.strip())
        if header:
            test = header.group(1)
        during = re.search(r"during (\w+) phase", line)
        if during:
            phase = during.group(1)
        found = re.search(r"(\d+) passing, (\d+) failing", line)
        # The generated cases only: the reuse phase replays stored ones, the shrink phase one failure's.
        if found and test and phase == "generate":
            passing, failing = counts.get(test, (0, 0))
            counts[test] = (passing + int(found.group(1)), failing + int(found.group(2)))
    if done.returncode:
        print(done.stdout[-3000:])
    return counts, elapsed, done.returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=2000, help="cases per reader (default 2000)")
    args = parser.parse_args()
    table = {}
    for label, examples in (("test budget (baseline)", TEST_BUDGET), ("benchmark", args.examples)):
        counts, elapsed, code = run(examples)
        table[label] = (counts, elapsed, code)
    print(f"\n{'reader (property)':44s} {'budget':>22s} {'cases':>7s} {'failing':>8s}")
    for label, (counts, _, _) in table.items():
        for test, (passing, failing) in sorted(counts.items()):
            print(f"{test:44s} {label:>22s} {passing + failing:7d} {failing:8d}")
    for label, (counts, elapsed, code) in table.items():
        cases = sum(p + f for p, f in counts.values())
        print(f"{label}: {cases} cases in {elapsed:.0f} s, pytest exit {code}")
    return max(code for _, _, code in table.values())


if __name__ == "__main__":
    raise SystemExit(main())
