"""What the benchmarks count at the end of the graph, in their own process: the lines and clouds that
arrive (image stamp and latency of each), lines lost (gaps in the tracker's sequence), and the camera's
frame count from its diagnostics (with their stamps, so frames and lines are counted over one interval)."""

from __future__ import annotations

import threading
import time

from lprf import names


class Probe:
    """Subscribes the node to the lines, the clouds and the diagnostics, and counts them."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from lprf_interfaces.msg import LaserLine
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        self.lock = threading.Lock()
        self.reset()
        node.create_subscription(LaserLine, names.absolute(names.LASER_LINE), self._line, 500)
        # Best effort as published, but deep: this process is a consumer, not the thing measured.
        node.create_subscription(
            PointCloud2,
            names.absolute(names.CLOUD),
            self._cloud,
            QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT),
        )
        node.create_subscription(DiagnosticArray, "/diagnostics", self._diagnostics, 10)

    def reset(self):
        with self.lock:
            self.lines, self.clouds, self.gaps, self.sequence = [], [], 0, None  # (image stamp, latency s)
            self.frame_counts = []  # (diagnostics stamp s, frames grabbed so far)

    def _line(self, msg):
        now = time.time()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self.lock:
            if self.sequence is not None and msg.frame_sequence > self.sequence + 1:
                self.gaps += msg.frame_sequence - self.sequence - 1
            self.sequence = msg.frame_sequence
            self.lines.append((stamp, now - stamp))

    def _cloud(self, msg):
        now = time.time()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self.lock:
            self.clouds.append((stamp, now - stamp))

    def _diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith(names.absolute("lprf_camera:")):
                frames = int(next(v.value for v in status.values if v.key == "frames"))
                with self.lock:
                    self.frame_counts.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, frames))

    def frames_without_line(self, end: float) -> tuple:
        """(frames grabbed, of them without a line) between the first diagnostics received and the last one
        stamped by `end` (system clock; wait a latency after it, so that those frames' lines are in)."""
        with self.lock:
            counts = [c for c in self.frame_counts if c[0] <= end]
            if len(counts) < 2:
                return 0, 0
            (t0, f0), (t1, f1) = counts[0], counts[-1]
            lines = sum(1 for t, _ in self.lines if t0 < t <= t1)
        return f1 - f0, max(f1 - f0 - lines, 0)

    def between(self, start: float, end: float) -> tuple:
        """(line latencies, cloud latencies) in s of the frames exposed in [start, end) (system clock)."""
        with self.lock:
            return (
                [latency for t, latency in self.lines if start <= t < end],
                [latency for t, latency in self.clouds if start <= t < end],
            )
