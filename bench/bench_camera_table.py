"""Benchmark of the camera and table nodes (issue 3). Prints two tables; baselines measured in the same run.

    source tools/env.sh && python bench/bench_camera_table.py [--seconds 20]

1. The camera node (folder backend, 2592x1944 mono8 at 30 fps) to a subscriber in another process (this
   one): frames received against frames the node published, and the node's CPU time per frame. Baseline:
   a bare rclpy publisher sending a prebuilt 5 MP Image at the same rate.
2. Table state latency, encoder change to /lprf/table/state received here: the MARS 8 simulator runs in
   this process and logs when each encoder count appeared. Baseline: one APA? round trip on the serial line.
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

import cv2
import numpy as np

from lprf import names

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid):
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def make_folder(path, frames=8):
    from lprf.manifest import Manifest, ManifestFrame

    rng = np.random.default_rng(1)
    manifest = Manifest()
    for i in range(frames):
        cv2.imwrite(str(path / f"f{i}.png"), rng.integers(0, 255, (1944, 2592), dtype=np.uint8))
        manifest.frames.append(ManifestFrame(image=f"f{i}.png"))
    manifest.write(path)


BARE_PUBLISHER = """
import sys, time, numpy as np, rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
rclpy.init(); node = rclpy.create_node('bare_publisher')
pub = node.create_publisher(Image, "/lprf/image_raw", qos_profile_sensor_data)
msg = Image(width=2592, height=1944, encoding='mono8', step=2592)
msg.data = np.random.default_rng(1).integers(0, 255, 2592 * 1944, dtype=np.uint8).tobytes()
rate, seconds = float(sys.argv[1]), float(sys.argv[2])
while pub.get_subscription_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.05)
start = time.monotonic(); n = 0
while time.monotonic() - start < seconds:
    pub.publish(msg); n += 1
    time.sleep(max(0.0, start + n / rate - time.monotonic()))
print(n, flush=True)
"""


class Listener:
    """Images and the camera's diagnostics, received in this process."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import Image

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_listener", context=self.context)
        self.images = 0
        self.diag = []  # (monotonic time, {key: value}) of the camera node
        qos = QoSProfile(
            depth=10, reliability=qos_profile_sensor_data.reliability, history=qos_profile_sensor_data.history
        )
        self.node.create_subscription(Image, names.absolute(names.IMAGE_RAW), self._on_image, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_image(self, msg):
        self.images += 1

    def _on_diag(self, msg):
        if msg.status and msg.status[0].name.startswith(names.absolute("lprf_camera:")):
            self.diag.append((time.monotonic(), {v.key: v.value for v in msg.status[0].values}))

    def spin_for(self, seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def bench_camera(seconds, env):
    print(f"\nCamera: 2592x1944 mono8 at 30 fps to a subscriber in another process ({seconds:.0f} s)")
    print(f"{'publisher':34s} {'published':>9s} {'received':>9s} {'delivered':>9s} {'fps':>6s} {'CPU ms/frame':>12s}")
    listen = Listener()
    bare = subprocess.Popen(
        [sys.executable, "-c", BARE_PUBLISHER, "30", str(seconds)], env=env, stdout=subprocess.PIPE, text=True
    )
    listen.spin_for(seconds + 60, until=lambda: bare.poll() is not None)
    listen.spin_for(1.0)  # frames still in flight
    sent = int(bare.stdout.read())
    print(
        f"{'baseline: bare rclpy publisher':34s} {sent:9d} {listen.images:9d} {100 * listen.images / sent:8.2f}% "
        f"{sent / seconds:6.1f} {'':>12s}"
    )
    listen.images = 0
    with tempfile.TemporaryDirectory() as tmp:
        make_folder(Path(tmp))
        node = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "lprf_camera.node",
                "--ros-args",
                "-p",
                "backend:=folder",
                "-p",
                f"folder:={tmp}",
                "-p",
                "frame_rate:=30.0",
                "-p",
                "qos_depth:=10",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        listen.spin_for(120, until=lambda: any(d[1].get("published", "0") != "0" for d in listen.diag))
        first = (cpu_seconds(node.pid), len(listen.diag))
        listen.spin_for(seconds)
        last = (cpu_seconds(node.pid), len(listen.diag))
        node.terminate()
        listen.spin_for(2.0)
        summary = [line for line in node.communicate(timeout=20)[1].splitlines() if "summary:" in line][-1]
        counts = dict(item.rsplit(" ", 1) for item in summary.split("summary: ")[1].split(", "))
        sent = int(counts["published"])
        d0, d1 = listen.diag[first[1] - 1], listen.diag[last[1] - 1]
        frames = int(d1[1]["frames"]) - int(d0[1]["frames"])
        fps = frames / (d1[0] - d0[0])
        cpu_ms = (last[0] - first[0]) / frames * 1000
        print(
            f"{'lprf_camera node (folder backend)':34s} {sent:9d} {listen.images:9d} "
            f"{100 * listen.images / sent:8.2f}% {fps:6.1f} {cpu_ms:12.1f}"
        )
    listen.close()


def bench_table(env, samples=300):
    import rclpy
    from lprf_interfaces.msg import TableState

    from lprf_table.mars8 import Mars8Backend
    from lprf_table.mars8_sim import Mars8Simulator

    tmp = Path(tempfile.mkdtemp())
    sim = Mars8Simulator(tmp / "tty").start()
    appeared = {}
    original = sim._advance

    def advance(dt):
        original(dt)
        count = int(sim.axes["A"].position // 1)
        appeared.setdefault(count, time.monotonic())

    sim._advance = advance
    # Baseline: one query round trip on the line.
    b = Mars8Backend(str(sim.link))
    b.connect()
    trips = []
    for _ in range(100):
        t = time.perf_counter()
        b.position()
        trips.append((time.perf_counter() - t) * 1000)
    b.close()
    node = subprocess.Popen(
        [sys.executable, "-m", "lprf_table.node", "--ros-args", "-p", f"port:={sim.link}", "-p", "speed_deg_s:=20.0"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    sub_node = rclpy.create_node("bench_table", context=context)
    latencies = []
    connected = threading.Event()
    moving = threading.Event()

    last_count = [None]

    def on_state(msg):
        now = time.monotonic()
        if msg.fault_code == 0:
            connected.set()
        count = round(msg.angle * 10000 / (2 * np.pi))
        # The first state showing a new count, while the table turns: how old is that count?
        if moving.is_set() and count != last_count[0] and count in appeared:
            latencies.append((now - appeared[count]) * 1000)
        last_count[0] = count

    sub_node.create_subscription(TableState, names.absolute(names.TABLE_STATE), on_state, 50)
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=context)
    ex.add_node(sub_node)
    while not connected.is_set():
        ex.spin_once(timeout_sec=0.1)
    sim._lock.acquire()
    sim.axes["A"].target, sim.axes["A"].moving = 1e9, True  # turn on and on
    sim.axes["A"].max_speed = 20 / 360 * 10000
    appeared.clear()
    sim._lock.release()
    moving.set()
    while len(latencies) < samples:
        ex.spin_once(timeout_sec=0.1)
    node.terminate()
    node.wait(10)
    sim.close()
    rclpy.shutdown(context=context)
    print("\nTable state latency: encoder count change -> TableState received in another process")
    print(f"{'measure':36s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}")
    print(
        f"{'baseline: APA? round trip (19200 Bd)':36s} {np.percentile(trips, 50):8.1f} "
        f"{np.percentile(trips, 99):8.1f} {max(trips):8.1f}"
    )
    print(
        f"{'encoder -> /lprf/table/state':36s} {np.percentile(latencies, 50):8.1f} "
        f"{np.percentile(latencies, 99):8.1f} {max(latencies):8.1f}"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=str(150 + os.getpid() % 50), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ.update(env)
    bench_camera(args.seconds, env)
    bench_table(env)
