"""Soak: the sim node set under `lprf up` at 30 fps for ten minutes (not part of `make test`).

The table stands still, so the virtual camera serves its cached frame at the full rate and the run
measures the graph, not the renderer: camera -> tracker -> reconstruction -> this subscriber. Counted:
frames the camera grabbed (its diagnostics) and those no line came from, LaserLines received (reliable; a gap in
frame_sequence is
a lost line), clouds received (one per line), the latency from an image's stamp to its cloud here, and
each process's RSS after a warm-up and at the end.

    source tools/env.sh && python bench/soak.py [--minutes 10] [--fps 30] [--composed]
"""

from __future__ import annotations

import argparse
import os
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


def profile_at(fps: float, folder: Path, composed: bool) -> Path:
    """The sim profile with the camera at `fps`, no laser-off strobe (every frame a line); `composed`:
    camera and tracker in one process (lprf_tracker.composed), the images off the wire."""
    from lprf_bringup.bringup import PROFILES

    params = yaml.safe_load((PROFILES / "sim.params.yaml").read_text())
    params["/**/lprf_camera"]["ros__parameters"].update(frame_rate=float(fps), laser_off_every=0)
    (folder / "soak.params.yaml").write_text(yaml.safe_dump(params))
    profile = yaml.safe_load((PROFILES / "sim.yaml").read_text())
    profile["parameters"] = "soak.params.yaml"
    if composed:
        del profile["nodes"]["tracker"]
        profile["nodes"]["camera"]["module"] = "lprf_tracker.composed"
    (folder / "soak.yaml").write_text(yaml.safe_dump(profile))
    return folder / "soak.yaml"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--composed", action="store_true", help="camera and tracker in one process")
    args = parser.parse_args()

    import rclpy
    from graph_probe import Probe
    from rclpy.executors import SingleThreadedExecutor

    from lprf.client import set_string_parameter
    from lprf_calibration.calibration_file import Calibration
    from lprf_sim import Renderer, Rig, scene as scenes

    work = Path(tempfile.mkdtemp(prefix="lprf-soak-"))
    calibration = work / "calib.yaml"
    Calibration.from_sim_truth(Renderer(Rig().scaled(0.25)).render(scenes.cube_scene(), 0.0, noise=False).truth).write(
        calibration
    )
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(150 + os.getpid() % 50)))
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    from lprf_bringup.bringup import UpProcess

    up = UpProcess(profile_at(args.fps, work, args.composed), work / "run", work / "out", env)
    try:  # the node set stops however this ends
        up.wait_up()
        rclpy.init()
        node = rclpy.create_node("lprf_soak")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
        assert set_string_parameter(node, "lprf_reconstruction", "calibration_file", str(calibration)).successful
        probe = Probe(node)
        pids = {name: s["pid"] for name, s in up.status().items()}
        time.sleep(WARM_UP_S)  # a benchmark's warm-up, not a wait for an event
        start_rss = {name: rss_mib(pid) for name, pid in pids.items()}
        probe.reset()
        window_start = time.time()
        while time.time() - window_start < args.minutes * 60:
            time.sleep(10)
            elapsed = time.time() - window_start
            print(f"  {elapsed:5.0f} s: {len(probe.lines) / elapsed:5.1f} lines/s, {probe.gaps} lost lines", flush=True)
        window_end = time.time()
        end_rss = {name: rss_mib(pid) for name, pid in pids.items()}
        time.sleep(0.5)  # the last lines and clouds of the window arrive
        elapsed = window_end - window_start
        frames, unseen = probe.frames_without_line(window_end)
        line_latencies, cloud_latencies = probe.between(window_start, window_end)
        lines, clouds = len(line_latencies), len(cloud_latencies)
    finally:
        up.stop()
    arrangement = "camera and tracker composed" if args.composed else "separate processes"
    print(f"\nSoak: {elapsed / 60:.1f} min at {args.fps:g} fps (sim profile, {arrangement}, 648x486, table at rest)")
    print(f"{'':22s} {'count':>8s} {'per s':>7s}")
    print(f"{'frames grabbed':22s} {frames:8d}")
    for name, value in (("lines received", lines), ("clouds received", clouds)):
        print(f"{name:22s} {value:8d} {value / elapsed:7.1f}")
    print(
        f"lost lines (sequence gaps): {probe.gaps}; frames without a line: {unseen}; "
        f"lines without a cloud: {lines - clouds}"
    )
    import numpy as np

    ms = np.array(cloud_latencies) * 1000
    print(
        f"latency, image stamp -> /lprf/cloud here: p50 {np.percentile(ms, 50):.1f} ms, p99 "
        f"{np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms"
    )
    print(f"\n{'process':16s} {'RSS start MiB':>14s} {'RSS end MiB':>12s}")
    for name in pids:
        print(f"{name:16s} {start_rss[name]:14.1f} {end_rss[name]:12.1f}")


if __name__ == "__main__":
    main()
