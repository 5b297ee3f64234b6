"""The graph's throughput: camera -> tracker -> reconstruction -> a subscriber in this process, over DDS.

For each resolution and arrangement (camera and tracker as separate processes, the image crossing DDS;
or composed in one process, `lprf_tracker.composed`, only the line crossing), the virtual camera streams
at a set rate with the table node (on its built-in MARS 8 simulator) at rest: the camera serves its cached
frame, so the renderer costs nothing and the graph is what is measured. Reported per run, over frames
exposed in the window: clouds received per second; frames no line came from (the camera's frame count in
its diagnostics against the lines, over the same interval); lines lost (gaps in the tracker's sequence);
lines without a cloud; the latency from the image's stamp to the LaserLine and to the cloud arriving here,
p50/p99. Then the highest rate sustained with zero drops, and where the time goes. Baseline in the same
run: the tracker's core on the same frame in this process.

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
from graph_probe import Probe

from lprf.testing import stop_processes

ROOT = Path(__file__).resolve().parents[1]
RUNS = [  # (label, sim_scale, frame rates)
    ("2592x1944", 1.0, (14.0, 30.0, 45.0)),
    ("648x486", 0.25, (100.0, 200.0, 300.0, 400.0)),
]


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
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        return _measure(probe, env, calibration, scale, fps, composed, seconds)
    finally:
        executor.shutdown()
        spinner.join(5.0)  # a spin thread left running as the interpreter exits aborts it
        node.destroy_node()
        rclpy.shutdown(context=context)


def _measure(probe, env, calibration, scale, fps, composed, seconds):
    camera = ["-p", "backend:=sim", "-p", f"sim_scale:={scale}", "-p", f"frame_rate:={fps}", "-p", "qos_depth:=10"]
    # The table node on its built-in MARS 8 simulator: its states (100 Hz) reach every node, as in the graph.
    procs = [
        start(env, "-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={calibration}"),
        start(env, "-m", "lprf_table.node", "--ros-args", "-p", "port:=sim"),
    ]
    if composed:
        procs.append(start(env, "-m", "lprf_tracker.composed", "--ros-args", *camera))
    else:
        procs.append(start(env, "-m", "lprf_tracker.node", "--ros-args"))
        procs.append(start(env, "-m", "lprf_camera.node", "--ros-args", *camera))
    try:
        deadline = time.monotonic() + 120
        while len(probe.clouds) < 20:  # the first frame (a 5 MP render) and discovery
            if time.monotonic() > deadline:
                return None
            time.sleep(0.2)
        time.sleep(2.0)  # settling: the frames queued during start-up drain first
        probe.reset()
        window_start = time.time()
        time.sleep(seconds)  # the measurement window: frames exposed in it
        window_end = time.time()
        time.sleep(0.5)  # the last lines and clouds of the window arrive
        images, unseen = probe.frames_without_line(window_end)
        lines, clouds = (np.array(v) * 1000 for v in probe.between(window_start, window_end))
        gaps = probe.gaps

        def percentile(values, q):
            return float(np.percentile(values, q)) if len(values) else float("nan")

        return {
            "rate": len(clouds) / seconds,
            "gaps": gaps,
            "unseen": unseen,
            "images": images,
            "lost_clouds": max(len(lines) - len(clouds), 0),
            "line_p50": percentile(lines, 50),
            "line_p99": percentile(lines, 99),
            "cloud_p50": percentile(clouds, 50),
            "cloud_p99": percentile(clouds, 99),
        }
    finally:
        stop_processes(procs, timeout=20)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window per run")
    parser.add_argument(
        "--only", nargs=3, metavar=("IMAGE", "ARRANGEMENT", "FPS"), help="one run, e.g. 2592x1944 composed 30"
    )
    args = parser.parse_args()
    from lprf_calibration.calibration_file import Calibration
    from lprf_sim import Renderer, Rig, scene as scenes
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
                if args.only and (
                    args.only[0] != label
                    or args.only[1] != ("composed" if composed else "separate")
                    or float(args.only[2]) != fps
                ):
                    continue
                result = run_one(next(domains), calibration, scale, fps, composed, args.seconds)
                rows.append((label, "composed" if composed else "separate", fps, core_ms, result))
                rate = "no clouds" if result is None else f"{result['rate']:.1f} clouds/s"
                print(f"  {label} {'composed' if composed else 'separate'} {fps:g} fps: {rate}", flush=True)
    print(f"\nThroughput over DDS, {args.seconds:g} s per run; latency from the image's stamp, ms")
    print(
        f"{'image':10s} {'camera+tracker':15s} {'fps':>5s} {'clouds/s':>9s} {'unseen':>7s} {'lost':>5s} "
        f"{'no cloud':>9s} {'line p50':>9s} {'line p99':>9s} {'cloud p50':>10s} {'cloud p99':>10s}"
    )
    for label, arrangement, fps, core_ms, r in rows:
        if r is None:
            print(f"{label:10s} {arrangement:15s} {fps:5g}   no clouds within 120 s")
            continue
        print(
            f"{label:10s} {arrangement:15s} {fps:5g} {r['rate']:9.1f} {r['unseen']:7d} {r['gaps']:5d} "
            f"{r['lost_clouds']:9d} {r['line_p50']:9.1f} {r['line_p99']:9.1f} {r['cloud_p50']:10.1f} "
            f"{r['cloud_p99']:10.1f}"
        )
    print(
        "\n'unseen': frames the camera grabbed that no line came from (dropped between camera and tracker); "
        "'lost': lines missing from the tracker's sequence; 'no cloud': lines of the window without a cloud here."
    )
    print("\nSustained with zero drops (the highest rate run with every frame a line and a cloud):")
    for label, arrangement in sorted({(row[0], row[1]) for row in rows}):
        clean = [
            fps
            for lab, arr, fps, _, r in rows
            if (lab, arr) == (label, arrangement)
            and r
            and not (r["unseen"] or r["gaps"] or r["lost_clouds"])
            and r["rate"] >= 0.98 * fps
        ]
        print(f"  {label:10s} {arrangement:9s} {max(clean) if clean else 0:g} cuts/s")
    print(
        "\nWhere the time goes, p50 at the lowest rate (ms): tracking (the core on one frame, this process; the "
        "baseline), the image over DDS (separate line - composed line), line to cloud (reconstruction and the "
        "second hop: composed cloud - composed line)"
    )
    for label, _, rates in RUNS:
        at = {arr: r for lab, arr, fps, _, r in rows if lab == label and fps == min(rates) and r}
        core = next((c for lab, _, _, c, _ in rows if lab == label), None)
        if core is None or len(at) < 2:
            continue
        print(
            f"  {label:10s} tracking {core:6.2f}   image over DDS "
            f"{at['separate']['line_p50'] - at['composed']['line_p50']:6.1f}"
            f"   line to cloud {at['composed']['cloud_p50'] - at['composed']['line_p50']:5.1f}"
        )


if __name__ == "__main__":
    main()
