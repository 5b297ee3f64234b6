"""Soak: the sim node set under `lprf up` at 30 fps for ten minutes (not part of `make test`).

The table stands still, so the virtual camera serves its cached frame at the full rate and the run
measures the graph, not the renderer: camera -> tracker -> reconstruction -> this subscriber. Counted:
images the camera published (its diagnostics), LaserLines received (reliable; a gap in frame_sequence is
a lost line), clouds received (one per line), the latency from an image's stamp to its cloud here, and
each process's RSS after a warm-up and at the end.

    source tools/env.sh && python bench/soak.py [--minutes 10] [--fps 30]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
WARM_UP_S = 30.0


def rss_mib(pid) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def profile_at(fps: float, folder: Path) -> Path:
    """The sim profile with the camera at `fps`, no laser-off strobe (every frame a line)."""
    from lprf.bringup import PROFILES
    params = yaml.safe_load((PROFILES / "sim.params.yaml").read_text())
    params["lprf_camera"]["ros__parameters"].update(frame_rate=float(fps), laser_off_every=0)
    (folder / "soak.params.yaml").write_text(yaml.safe_dump(params))
    profile = yaml.safe_load((PROFILES / "sim.yaml").read_text())
    profile["parameters"] = "soak.params.yaml"
    (folder / "soak.yaml").write_text(yaml.safe_dump(profile))
    return folder / "soak.yaml"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--fps", type=float, default=30.0)
    args = parser.parse_args()

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from lprf_interfaces.msg import LaserLine
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    from lprf.client import set_string_parameter
    from lprf_calibration.calibration_file import Calibration
    from lprf_camera.sim import Renderer, Rig, scene as scenes

    work = Path(tempfile.mkdtemp(prefix="lprf-soak-"))
    calibration = work / "calib.yaml"
    Calibration.from_sim_truth(Renderer(Rig().scaled(0.25)).render(scenes.cube_scene(), 0.0, noise=False).truth).write(
        calibration)
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(150 + os.getpid() % 50)))
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    up = subprocess.Popen([sys.executable, "-m", "lprf.cli", "up", str(profile_at(args.fps, work)), "--run-dir",
                           str(work / "run"), "--output-dir", str(work / "out")], env=env, stdout=subprocess.PIPE,
                          text=True)
    for line in up.stdout:
        if "status:" in line and "reconstruction up" in line:
            break
    threading.Thread(target=lambda: [None for _ in up.stdout], daemon=True).start()
    rclpy.init()
    node = rclpy.create_node("lprf_soak")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    assert set_string_parameter(node, "lprf_reconstruction", "calibration_file", str(calibration)).successful
    counts = {"lines": 0, "gaps": 0, "clouds": 0, "published": 0}
    last = {"sequence": None}

    def on_line(msg):
        counts["lines"] += 1
        if last["sequence"] is not None and msg.frame_sequence != last["sequence"] + 1:
            counts["gaps"] += msg.frame_sequence - last["sequence"] - 1
        last["sequence"] = msg.frame_sequence

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name.startswith("lprf_camera"):
                counts["published"] = int(next(v.value for v in status.values if v.key == "published"))

    node.create_subscription(LaserLine, "/lprf/laser_line", on_line, 100)
    latencies = []

    def on_cloud(msg):
        counts["clouds"] += 1
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        latencies.append(time.time() - stamp)     # the image's exposure (system clock) to this process

    node.create_subscription(PointCloud2, "/lprf/cloud", on_cloud, qos_profile_sensor_data)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    status = json.loads((work / "run" / "status.json").read_text())
    pids = {name: s["pid"] for name, s in status.items()}
    time.sleep(WARM_UP_S)     # a benchmark's warm-up, not a wait for an event
    start_rss = {name: rss_mib(pid) for name, pid in pids.items()}
    start = dict(counts)
    latencies.clear()
    started = time.monotonic()
    while time.monotonic() - started < args.minutes * 60:
        time.sleep(10)
        elapsed = time.monotonic() - started
        print(f"  {elapsed:5.0f} s: {(counts['lines'] - start['lines']) / elapsed:5.1f} lines/s, "
              f"{counts['gaps']} lost lines", flush=True)
    end_rss = {name: rss_mib(pid) for name, pid in pids.items()}
    elapsed = time.monotonic() - started
    published = counts["published"] - start["published"]
    lines, clouds = counts["lines"] - start["lines"], counts["clouds"] - start["clouds"]
    up.terminate()
    up.wait(30)
    print(f"\nSoak: {elapsed / 60:.1f} min at {args.fps:g} fps (sim profile, 648x486, table at rest)")
    print(f"{'':22s} {'count':>8s} {'per s':>7s}")
    for name, value in (("images published", published), ("lines received", lines), ("clouds received", clouds)):
        print(f"{name:22s} {value:8d} {value / elapsed:7.1f}")
    print(f"lost lines (sequence gaps): {counts['gaps']}; images without a line: {published - lines}; "
          f"lines without a cloud: {lines - clouds}")
    import numpy as np
    ms = np.array(latencies) * 1000
    print(f"latency, image stamp -> /lprf/cloud here: p50 {np.percentile(ms, 50):.1f} ms, p99 "
          f"{np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms")
    print(f"\n{'process':16s} {'RSS start MiB':>14s} {'RSS end MiB':>12s}")
    for name in pids:
        print(f"{name:16s} {start_rss[name]:14.1f} {end_rss[name]:12.1f}")


if __name__ == "__main__":
    main()
