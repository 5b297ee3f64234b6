"""Benchmark of the foundation (issue 2): bag recording of 5 MP mono8 streams over DDS, and the
virtual LPRF's render time. Prints tables; the baselines are measured in the same run.

    source tools/env.sh && python bench/bench_foundation.py [--frames 70]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lprf import names

ROOT = Path(__file__).resolve().parents[1]


def make_source(path, frames, fps, width=2592, height=1944):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from lprf.bag import BagWriter

    period = int(1e9 / fps)
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, width * height, dtype=np.uint8)
    with BagWriter(path) as bag:
        bag.add_topic(names.absolute(names.IMAGE_RAW), "sensor_msgs/msg/Image")
        for i in range(frames):
            img = Image(width=width, height=height, encoding="mono8", step=width)
            img.header.stamp.sec = i
            img.data = np.roll(base, i).tobytes()
            bag.write(names.absolute(names.IMAGE_RAW), serialize_message(img), 1_000_000_000 + i * period)
    return path


def record_run(source, frames, extra, env):
    out = Path(tempfile.mkdtemp()) / "rec"
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lprf.cli",
            "bag",
            "record",
            names.absolute(names.IMAGE_RAW),
            "-o",
            str(out),
            "--max-messages",
            str(frames),
            "--duration",
            "120",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    subprocess.run(
        [sys.executable, "-m", "lprf.cli", "bag", "play", str(source), "--wait-for-subscribers", "1", *extra],
        env=env,
        capture_output=True,
        text=True,
    )
    rec.wait(180)
    from lprf.bag import BagReader

    times = [m.publish_time for m in BagReader(out).messages()] if out.exists() else []
    size = sum(f.stat().st_size for f in out.glob("*.mcap")) if out.exists() else 0
    shutil.rmtree(out.parent, ignore_errors=True)
    # The rate the player actually offered, from the DDS source stamps of what was recorded.
    span = (times[-1] - times[0]) / 1e9 if len(times) > 1 else float("nan")
    return len(times), span, size


def disk_baseline(frames, size=2592 * 1944):
    """Plain sequential file writes of the same number of 5 MP buffers (what recording cannot beat)."""
    data = os.urandom(size)
    path = Path(tempfile.mkdtemp()) / "raw.bin"
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        for _ in range(frames):
            f.write(data)
        f.flush()
        os.fsync(f.fileno())
    dt = time.perf_counter() - t0
    shutil.rmtree(path.parent)
    return frames * size / dt / 1e6


def bench_bags(frames):
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 50), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = Path(tempfile.mkdtemp())
    print(f"\nBag recording over DDS (2592x1944 mono8, {frames} frames, player and recorder in separate processes)")
    print(f"{'mode':28s} {'sent':>6s} {'recorded':>9s} {'lost':>6s} {'fps':>8s} {'MB/s':>8s}   (rates: as published)")
    mb_s = disk_baseline(frames)
    print(f"{'baseline: plain file write':28s} {frames:6d} {frames:9d} {0:6d} {mb_s / 5.04:8.1f} {mb_s:8.1f}")
    for label, fps, extra in (
        ("14 fps (thesis camera)", 14, []),
        ("30 fps", 30, []),
        ("drain (as fast as acked)", 30, ["--drain"]),
    ):
        source = make_source(tmp / f"src_{label[:2]}", frames, fps)
        got, span, size = record_run(source, frames, extra, env)
        rate = (got - 1) / span
        print(f"{label:28s} {frames:6d} {got:9d} {frames - got:6d} {rate:8.1f} {rate * size / got / 1e6:8.1f}")
    shutil.rmtree(tmp)


def bench_render():
    from lprf_sim import Renderer, Rig, scene as scenes

    print("\nVirtual LPRF render time (cube scene, laser on, noise and speckle)")
    print(f"{'resolution':14s} {'baseline ms':>12s} {'render ms':>10s}")
    for scale in (1.0, 0.5, 0.25):
        rig = Rig().scaled(scale).with_overrides({"laser.speckle_contrast": 0.3})
        renderer = Renderer(rig)
        renderer.render(scenes.cube_scene(), 0.0)  # ray cache warm-up
        cam = renderer.camera
        # Baseline: intersecting every pixel's ray with one plane (the least a ray caster does per frame).
        rays = renderer._pixel_centre_rays()
        t0 = time.perf_counter()
        t = -0.5 / (rays @ np.array([0.0, 0.3, -1.0]))
        _ = rays * t[:, None]
        base = (time.perf_counter() - t0) * 1000
        times = []
        for angle in (0.3, 1.1, 2.0):
            t0 = time.perf_counter()
            renderer.render(scenes.cube_scene(), angle)
            times.append((time.perf_counter() - t0) * 1000)
        print(f"{cam.width}x{cam.height:<9d} {base:12.1f} {np.median(times):10.0f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=70)
    args = parser.parse_args()
    bench_bags(args.frames)
    bench_render()
