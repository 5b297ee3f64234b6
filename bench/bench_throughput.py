"""The graph's throughput: camera -> tracker -> reconstruction -> a subscriber in this process, over DDS.

For each resolution and arrangement (camera and tracker as separate processes, the image crossing DDS;
or composed in one process, `lprf_tracker.composed`, only the line crossing), the virtual camera streams
at a set rate with the table at rest (it serves its cached frame, so the renderer costs nothing and the
graph is what is measured). Reported per run: clouds received per second, lines lost (gaps in the
tracker's sequence), images the tracker never saw (camera published - lines), and the latency from the
image's stamp to the LaserLine and to the cloud arriving here, p50/p99. Baseline in the same run: the
tracker's core on the same frame in this process.

    source tools/env.sh && python bench/bench_throughput.py [--seconds 10]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNS = [  # (label, sim_scale, frame rates)
    ("2592x1944", 1.0, (14.0, 30.0)),
    ("648x486", 0.25, (100.0, 200.0, 300.0)),
]


class Probe:
    """Counts and latencies of the lines and clouds arriving in this process."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from lprf_interfaces.msg import LaserLine
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import PointCloud2
        self.lock = threading.Lock()
        self.reset()
        self.published = 0
        node.create_subscription(LaserLine, "/lprf/laser_line", self._line, 200)
        node.create_subscription(PointCloud2, "/lprf/cloud", self._cloud, qos_profile_sensor_data)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._diagnostics, 10)

    def reset(self):
        with self.lock:
            self.lines, self.clouds, self.gaps, self.sequence = [], [], 0, None

    def _line(self, msg):
        now = time.time()
        with self.lock:
            if self.sequence is not None and msg.frame_sequence > self.sequence + 1:
                self.gaps += msg.frame_sequence - self.sequence - 1
            self.sequence = msg.frame_sequence
            self.lines.append(now - msg.header.stamp.sec - msg.header.stamp.nanosec * 1e-9)

    def _cloud(self, msg):
        now = time.time()
        with self.lock:
            self.clouds.append(now - msg.header.stamp.sec - msg.header.stamp.nanosec * 1e-9)

    def _diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith("lprf_camera"):
                self.published = int(next(v.value for v in status.values if v.key == "frames"))


def start(env, *args):
    return subprocess.Popen([sys.executable, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def run_one(domain, calibration, scale, fps, composed, seconds):
    """One run on a DDS domain of its own, so that nothing of an earlier run is heard."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("lprf_bench_throughput", context=context)
    probe = Probe(node)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        return _measure(probe, env, calibration, scale, fps, composed, seconds)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def _measure(probe, env, calibration, scale, fps, composed, seconds):
    camera = ["-p", "backend:=sim", "-p", f"sim_scale:={scale}", "-p", f"frame_rate:={fps}", "-p", "qos_depth:=10"]
    procs = [start(env, "-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={calibration}")]
    if composed:
        procs.append(start(env, "-m", "lprf_tracker.composed", "--ros-args", *camera))
    else:
        procs.append(start(env, "-m", "lprf_tracker.node", "--ros-args"))
        procs.append(start(env, "-m", "lprf_camera.node", "--ros-args", *camera))
    try:
        deadline = time.monotonic() + 120
        while len(probe.clouds) < 20:             # the first frame (a 5 MP render) and discovery
            if time.monotonic() > deadline:
                return None
            time.sleep(0.2)
        time.sleep(2.0)       # settling: the frames queued during start-up drain first
        probe.reset()
        published = probe.published
        time.sleep(seconds)   # the measurement window
        with probe.lock:
            lines, clouds, gaps = np.array(probe.lines) * 1000, np.array(probe.clouds) * 1000, probe.gaps
        images = probe.published - published     # diagnostics come once a second: within a second
        def percentile(values, q):
            return float(np.percentile(values, q)) if len(values) else float("nan")
        return {"rate": len(clouds) / seconds, "gaps": gaps, "unseen": max(images - len(lines), 0), "images": images,
                "line_p50": percentile(lines, 50), "line_p99": percentile(lines, 99),
                "cloud_p50": percentile(clouds, 50), "cloud_p99": percentile(clouds, 99)}
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(20)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window per run")
    parser.add_argument("--only", nargs=3, metavar=("IMAGE", "ARRANGEMENT", "FPS"),
                        help="one run, e.g. 2592x1944 composed 30")
    args = parser.parse_args()
    from lprf_calibration.calibration_file import Calibration
    from lprf_camera.sim import Renderer, Rig, scene as scenes
    from lprf_tracker import TrackerConfig, detect

    domains = iter(range(150 + os.getpid() % 30 * 2, 232))
    work = Path(tempfile.mkdtemp(prefix="lprf-throughput-"))
    rows = []
    for label, scale, rates in RUNS:
        if args.only and args.only[0] != label:
            continue
        rendered = Renderer(Rig().scaled(scale)).render(scenes.cube_scene(), 0.0, seed=1)
        calibration = work / f"{label}.yaml"
        Calibration.from_sim_truth(rendered.truth).write(calibration)
        times = []
        for _ in range(30):
            t = time.perf_counter()
            detect(rendered.image, TrackerConfig())
            times.append(time.perf_counter() - t)
        core_ms = float(np.median(times) * 1000)
        for composed in (False, True):
            for fps in rates:
                if args.only and (args.only[0] != label or args.only[1] != ("composed" if composed else "separate")
                                  or float(args.only[2]) != fps):
                    continue
                result = run_one(next(domains), calibration, scale, fps, composed, args.seconds)
                rows.append((label, "composed" if composed else "separate", fps, core_ms, result))
                rate = "no clouds" if result is None else f"{result['rate']:.1f} clouds/s"
                print(f"  {label} {'composed' if composed else 'separate'} {fps:g} fps: {rate}", flush=True)
    print(f"\nThroughput over DDS, {args.seconds:g} s per run; latency from the image's stamp, ms")
    print(f"{'image':10s} {'camera+tracker':15s} {'fps':>5s} {'clouds/s':>9s} {'lost':>5s} {'unseen':>7s} "
          f"{'line p50':>9s} {'line p99':>9s} {'cloud p50':>10s} {'cloud p99':>10s} {'tracker core':>13s}")
    for label, arrangement, fps, core_ms, r in rows:
        if r is None:
            print(f"{label:10s} {arrangement:15s} {fps:5g}   no clouds within 120 s")
            continue
        print(f"{label:10s} {arrangement:15s} {fps:5g} {r['rate']:9.1f} {r['gaps']:5d} {r['unseen']:7d} "
              f"{r['line_p50']:9.1f} {r['line_p99']:9.1f} {r['cloud_p50']:10.1f} {r['cloud_p99']:10.1f} {core_ms:11.2f} ms")
    print("\n'lost': lines missing from the tracker's sequence (published but not received here); 'unseen': images "
          "the camera published that no line came from (dropped between camera and tracker).")


if __name__ == "__main__":
    main()
