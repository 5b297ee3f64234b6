"""Reconstruction speed: one LaserLine of 1,944 points -> PointCloud2 (triangulation, the table frame and the
message), and assembling a 1,000-cut scan into a PLY, with the peak RSS for a 2-million-point scan.
Baseline in the same run: packing already-computed points into a PointCloud2 (the message alone)."""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time

from lprf import names
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import Model, cloud_array, to_table, triangulate
from lprf_reconstruction.node import cloud_msg
from lprf_reconstruction.ply import write_scan
from lprf_reconstruction.scan import ScanCloud
from lprf_sim import Renderer, Rig


def model():
    renderer = Renderer(Rig())
    cam, table = renderer.camera, renderer.camera_from_table
    return Model.from_calibration(
        Calibration(
            cam.model(),
            {
                "laser_plane": {"normal": renderer.laser_normal.tolist(), "d_m": renderer.laser_d},
                "table_axis": {
                    "point_m": table[:3, 3].tolist(),
                    "direction": table[:3, 2].tolist(),
                    "x_axis_at_zero": table[:3, 0].tolist(),
                },
            },
        )
    )


def timed(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return np.min(times) * 1000, np.median(times) * 1000


def main():
    m = model()
    rows = 1944
    v = np.arange(rows, dtype=float)
    u = 1296 + 40 * np.sin(v / 300)
    peak = np.full(rows, 150.0, np.float32)
    points = to_table(m, triangulate(m, u, v), 0.5)

    stamp = Time()

    def full():
        p = to_table(m, triangulate(m, u, v), 0.5)
        cloud_msg(cloud_array(p, peak, 0.5), stamp, names.TABLE_FRAME)

    def baseline():
        cloud_msg(cloud_array(points, peak, 0.5), stamp, names.TABLE_FRAME)

    print(f"{'step':52s} {'min ms':>8s} {'median ms':>10s}")
    for name, fn in (
        ("LaserLine 1944 points -> PointCloud2 (distorted, table)", full),
        ("baseline: pack computed points into PointCloud2", baseline),
    ):
        lo, med = timed(fn, 300)
        print(f"{name:52s} {lo:8.3f} {med:10.3f}")

    for cuts in (1000,):
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            cloud = ScanCloud(names.TABLE_FRAME)
            for a in np.linspace(0, 2 * np.pi, cuts, endpoint=False):
                cloud.add(cloud_array(to_table(m, triangulate(m, u, v), a), peak, a), a)
            write_scan(Path(tmp) / "scan.ply", cloud.records(), cloud.metadata())
            seconds = time.perf_counter() - t
            size = (Path(tmp) / "scan.ply").stat().st_size
        print(
            f"{cuts} cuts x {rows} points ({cloud.points / 1e6:.2f} M) assembled + PLY written: {seconds:.2f} s, "
            f"{size / 1e6:.0f} MB; peak RSS so far {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB"
        )


if __name__ == "__main__":
    main()
