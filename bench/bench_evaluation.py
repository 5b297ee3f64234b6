"""Speed of the precision evaluation on a 2-million-point cube scan (points sampled on the thesis cube's
faces and the table around it, 0.05 mm noise). Baseline in the same run: one least-squares plane through
all the points (the least any evaluation must do: read every point once)."""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "lprf_inspection" / "test"))
from test_evaluation import sample_artifact  # noqa: E402

from lprf_inspection.evaluation import Artifact, evaluate_artifact, least_squares_plane  # noqa: E402


def main():
    artifact = Artifact.frustum()
    rng = np.random.default_rng(0)
    points = sample_artifact(artifact, 0.3, (0.01, -0.02), 5e-5, rng, per_face=222_000)
    t = time.perf_counter()
    least_squares_plane(points)
    baseline = time.perf_counter() - t
    t = time.perf_counter()
    result = evaluate_artifact(points, artifact)
    seconds = time.perf_counter() - t
    worst = max(abs(e["error_mm"]) for e in result["edges"] if "error_mm" in e)
    print(f"{'step':58s} {'s':>7s}")
    name = f"cube evaluation, {len(points) / 1e6:.2f} M points ({result['faces_assigned']} faces)"
    print(f"{name:58s} {seconds:7.2f}")
    print(f"{'baseline: one least-squares plane through all points':58s} {baseline:7.2f}")
    print(
        f"largest edge error {worst:.4f} mm; peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} "
        "MiB"
    )


if __name__ == "__main__":
    main()
