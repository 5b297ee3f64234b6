"""The committed scan bag (the tracker's lines of a 360-degree cube scan, with the table's states)
replayed at its recorded pace into the reconstruction node over DDS: one cloud per line, every point kept, and the
cuts in the
table frame on the simulator's true cube within the stored expectations."""

import json
import threading
from pathlib import Path

import numpy as np
import yaml
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from lprf.bag import BagReader
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import CLOUD_DTYPE
from lprf_sim import scene as scenes

ROOT = Path(__file__).resolve().parents[3]
BAG = ROOT / "bags" / "sim_cube_lines"
EXPECTED = yaml.safe_load((ROOT / "bags" / "expectations.yaml").read_text())["sim_cube_lines"]


def test_replayed_scan_lines_rebuild_the_cube(processes, ros_node, tmp_path):
    from lprf_interfaces.msg import LaserLine

    reader = BagReader(BAG)
    truth = json.loads(deserialize_message(next(m.data for m in reader.messages(["/lprf/sim/truth"])), String).data)
    line_points = sum(len(deserialize_message(m.data, LaserLine).u) for m in reader.messages(["/lprf/laser_line"]))
    calibration = tmp_path / "calib.yaml"
    Calibration.from_sim_truth(truth).write(calibration)
    clouds, arrived = [], threading.Condition()

    def on_cloud(msg):
        with arrived:
            clouds.append(np.frombuffer(bytes(msg.data), CLOUD_DTYPE).copy())
            arrived.notify_all()

    matched = threading.Event()
    # Best effort as the clouds are published, but deep: a drained bag comes faster than a camera.
    deep = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
    ros_node.create_subscription(
        PointCloud2,
        "/lprf/cloud",
        on_cloud,
        deep,
        event_callbacks=SubscriptionEventCallbacks(matched=lambda s: matched.set()),
    )
    processes.start(
        "-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={calibration}", "-p", "frame:=table"
    )
    assert matched.wait(60), "the reconstruction node's /lprf/cloud never matched this subscription"
    # At the recorded pace (14 frames/s, the table's states around each): a drained replay would outrun the
    # node's 50-deep queues, which a live table at 100 Hz never fills.
    played = processes.run_lprf(
        "bag",
        "play",
        str(BAG),
        "--topics",
        "/lprf/table/state",
        "/lprf/laser_line",
        "--wait-for-subscribers",
        "1",
        timeout=120,
    )
    assert played.returncode == 0, played.stderr
    with arrived:
        assert arrived.wait_for(lambda: len(clouds) >= EXPECTED["cuts"], 60), f"{len(clouds)} clouds"
    assert len(clouds) == EXPECTED["cuts"]
    records = np.concatenate(clouds)
    assert len(records) == line_points  # no point of any line lost
    points = np.column_stack([records["x"], records["y"], records["z"]]).astype(float)
    inside = np.hypot(points[:, 0], points[:, 1]) <= EXPECTED["volume_radius_mm"] / 1000
    distance = scenes.cube_scene().surface_distance(points[inside]) * 1000
    rms = float(np.sqrt(np.mean(distance**2)))
    assert rms <= EXPECTED["rms_to_true_surface_mm"], rms
    assert np.mean(distance > 0.5) <= EXPECTED["beyond_half_mm_fraction"]
    assert len(np.unique(records["angle"])) == EXPECTED["cuts"]  # each cut at its own table angle
