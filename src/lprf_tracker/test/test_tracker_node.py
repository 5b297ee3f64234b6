"""The tracker node in the graph: the committed bag replayed into it over DDS, checked against the bag's
ground truth; live parameters; bad frames."""

import json
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from lprf_interfaces.msg import LaserLine
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from lprf.bag import BagReader
from lprf.client import Watch

ROOT = Path(__file__).resolve().parents[3]
BAG = ROOT / "bags" / "sim_cube_scan"


def truths():
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    return {
        json.loads(deserialize_message(m.data, String).data)["table_angle_rad"]: json.loads(
            deserialize_message(m.data, String).data
        )
        for m in BagReader(BAG).messages(["/lprf/sim/truth"])
    }


@pytest.mark.parametrize("undistort", [False, True])
def test_replayed_bag_lines_match_the_ground_truth(processes, ros_node, undistort):
    processes.start("-m", "lprf_tracker.node", "--ros-args", "-p", f"undistort:={str(undistort).lower()}")
    lines = Watch(ros_node, LaserLine, "/lprf/laser_line", keep=True)
    # Best effort, as from a camera: start only once the tracker's lines reach this test's subscription.
    deadline = time.monotonic() + 60
    while ros_node.count_publishers("/lprf/laser_line") == 0:
        assert time.monotonic() < deadline, "the tracker never came up"
        time.sleep(0.05)  # graph discovery offers no event to wait on in rclpy
    player = processes.lprf(
        "bag", "play", str(BAG), "--topics", "/lprf/camera_info", "/lprf/image_raw", "--wait-for-subscribers", "1"
    )
    assert player.wait(120) == 0, processes.log(player)
    # Of 12: images travel best effort (sensor-data QoS), as from a camera.
    msgs = lines.wait_for_all(lambda m: len(m) >= 8, 60)
    truth = list(truths().values())
    errors = []
    if undistort:  # the frames before camera_info arrived (another topic: no order) stay distorted; none after
        flags = [m.undistorted for m in sorted(msgs, key=lambda m: m.frame_sequence) if len(m.u)]  # empty: no flag
        assert flags[-1] and flags == sorted(flags), flags
    for msg in msgs:
        assert msg.image_width == 648 and msg.image_height == 486 and msg.scan_direction == LaserLine.SCAN_ROWS
        u, v = np.array(msg.u), np.array(msg.v)
        if len(u) == 0:
            continue
        best = None
        for t in truth:  # the frame whose truth this line belongs to
            tu, tv = np.array(t["line"]["u"]), np.array(t["line"]["v"])
            if msg.undistorted:
                cam = t["camera"]
                und = cv2.undistortPoints(
                    np.stack([tu, tv], 1).reshape(-1, 1, 2),
                    np.array(cam["camera_matrix"]),
                    np.array(cam["distortion_coefficients"]),
                    P=np.array(cam["camera_matrix"]),
                )[:, 0]
                tu, tv = und[:, 0], und[:, 1]
            rows = np.rint(v).astype(int) if not msg.undistorted else None
            if rows is None:
                # undistorted rows are no longer integers: match each truth point to the nearest tracked one
                d = np.abs(tv[:, None] - v[None, :])
                nearest = np.argmin(d, axis=1)
                err = np.abs(u[nearest] - tu)[d[np.arange(len(tv)), nearest] < 0.6]
            else:
                lookup = dict(zip(np.rint(tv).astype(int), tu))
                err = np.array([abs(uu - lookup[r]) for uu, r in zip(u, rows) if r in lookup])
            if len(err) and (best is None or np.median(err) < np.median(best)):
                best = err
        errors.append(np.median(best))
    assert len(errors) >= 8
    assert np.median(errors) < 0.15, errors


def test_live_parameters_are_checked(processes, ros_node):
    processes.start("-m", "lprf_tracker.node")
    client = ros_node.create_client(SetParameters, "/lprf/lprf_tracker/set_parameters")
    assert client.wait_for_service(timeout_sec=30)

    def set_parameter(name, value):
        integer = isinstance(value, int)
        parameter_value = (
            ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
            if integer
            else ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        )
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=parameter_value)]))
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        assert done.wait(20)
        return future.result().results[0]

    assert not set_parameter("window", 4).successful  # even: refused by the tracker's check
    assert set_parameter("window", 11).successful
    assert set_parameter("window", 0).successful  # auto: about 6 line sigmas
    refused = set_parameter("shot_noise", -0.5)
    assert not refused.successful and "shot_noise -0.5" in refused.reason
    assert not set_parameter("shot_noise", -2.0).successful  # below the descriptor's range
    assert set_parameter("shot_noise", 0.025).successful and set_parameter("shot_noise", -1.0).successful
    assert not set_parameter("read_noise", -1.0).successful and set_parameter("read_noise", 1.5).successful


def test_tuning_on_diagnostics(processes, ros_node):
    """What the fit chose for the last frame is on /diagnostics: measured on the frame by default."""
    from diagnostic_msgs.msg import DiagnosticArray

    from lprf_tracker.synthetic import line_frame

    processes.start("-m", "lprf_tracker.node")
    diagnostics = Watch(ros_node, DiagnosticArray, "/diagnostics", keep=True)
    lines = Watch(ros_node, LaserLine, "/lprf/laser_line", keep=True)
    pub = ros_node.create_publisher(Image, "/lprf/image_raw", qos_profile_sensor_data)
    img = line_frame(120, 200, np.full(120, 100.4), 3.0, 150.0, background=10.0, noise=2.0, electrons_per_dn=8.0)
    msg = Image(width=200, height=120, encoding="mono8", step=200, data=img.tobytes())
    for _ in range(100):
        pub.publish(msg)
        if lines.wait_for(lambda m: True, 0.1):
            break
    report = diagnostics.wait_for(
        lambda m: any(
            s.name == "/lprf/lprf_tracker: tracker" and any(v.key == "window px" for v in s.values) for s in m.status
        ),
        30,
    )
    values = {v.key: v.value for s in report.status if s.name == "/lprf/lprf_tracker: tracker" for v in s.values}
    assert int(values["window px"]) in (17, 19, 21) and values["window from"].startswith("6 x line sigma")
    assert float(values["line sigma px"]) == pytest.approx(3.0, rel=0.05)
    assert values["read noise from"].startswith("measured") and values["shot noise from"].startswith("estimated")
    assert int(values["frames"]) >= 1


def test_black_and_malformed_frames(processes, ros_node):
    proc = processes.start("-m", "lprf_tracker.node")
    lines = Watch(ros_node, LaserLine, "/lprf/laser_line", keep=True)
    pub = ros_node.create_publisher(Image, "/lprf/image_raw", qos_profile_sensor_data)
    bad = Image(width=64, height=48, encoding="mono8", step=10, data=bytes(480))  # step shorter than a row
    black = Image(width=64, height=48, encoding="mono8", step=64, data=bytes(64 * 48))
    for _ in range(200):
        pub.publish(bad)
        pub.publish(black)
        if lines.wait_for(lambda m: True, 0.1):
            break
    msg = lines.wait_for_all(lambda m: len(m) >= 1, 60)[0]
    assert len(msg.u) == 0 and msg.image_width == 64
    assert proc.poll() is None


def test_debug_image_only_for_subscribers(processes, ros_node):
    from lprf_tracker.synthetic import line_frame

    processes.start("-m", "lprf_tracker.node")
    frames = []
    got = threading.Event()
    lines = Watch(ros_node, LaserLine, "/lprf/laser_line", keep=True)
    pub = ros_node.create_publisher(Image, "/lprf/image_raw", qos_profile_sensor_data)
    img = line_frame(48, 64, np.full(48, 30.4), 1.5, 150.0)
    msg = Image(width=64, height=48, encoding="mono8", step=64, data=img.tobytes())
    for _ in range(100):  # no debug subscriber yet: lines only
        pub.publish(msg)
        if lines.wait_for(lambda m: True, 0.1):
            break
    assert abs(np.median(lines.wait_for_all(lambda m: len(m) >= 1, 60)[0].u) - 30.4) < 0.05
    ros_node.create_subscription(
        Image, "/lprf/tracker/debug_image", lambda m: (frames.append(m), got.set()), qos_profile_sensor_data
    )
    for _ in range(200):
        pub.publish(msg)
        if got.wait(0.1):
            break
    overlay = frames[0]
    assert overlay.encoding == "bgr8" and overlay.width == 64
    pixels = np.frombuffer(bytes(overlay.data), np.uint8).reshape(48, 64, 3)
    assert np.all(pixels[:, 30] == (0, 255, 0))  # the tracked points drawn in green


def test_cropping_to_the_calibrated_region(processes, ros_node, tmp_path):
    """With a calibration file and crop_to_calibrated_region, only the rows its corners covered are searched."""
    from lprf.camera_model import CameraModel
    from lprf_tracker.synthetic import line_frame

    calib = tmp_path / "calib.yaml"
    k = [[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]
    CameraModel(64, 48, k, [0.0] * 5).write_yaml(
        calib, {"lprf": {"calibrated_region": {"rows": [10.4, 30.6], "columns": [5.0, 60.0]}}}
    )
    processes.start(
        "-m",
        "lprf_tracker.node",
        "--ros-args",
        "-p",
        f"calibration_file:={calib}",
        "-p",
        "crop_to_calibrated_region:=true",
        "-p",
        "undistort:=false",
    )
    lines = Watch(ros_node, LaserLine, "/lprf/laser_line", keep=True)
    pub = ros_node.create_publisher(Image, "/lprf/image_raw", qos_profile_sensor_data)
    img = line_frame(48, 64, np.full(48, 30.4), 1.5, 150.0)
    msg = Image(width=64, height=48, encoding="mono8", step=64, data=img.tobytes())
    for _ in range(100):
        pub.publish(msg)
        if lines.wait_for(lambda m: True, 0.1):
            break
    v = np.array(lines.wait_for_all(lambda m: len(m) >= 1, 60)[0].v)
    assert v.min() == 11 and v.max() == 30 and len(v) == 20


def test_composed_camera_and_tracker_keep_images_off_the_wire(processes, ros_node):
    """Camera and tracker in one process: lines come out on the true line of the virtual camera's frame,
    while /lprf/image_raw has no subscriber and carries no image."""
    from diagnostic_msgs.msg import DiagnosticArray

    from lprf_sim import Renderer, Rig, scene as scenes

    watch = Watch(ros_node, LaserLine, "/lprf/laser_line", keep=True)
    processes.start(
        "-m",
        "lprf_tracker.composed",
        "--ros-args",
        "-p",
        "backend:=sim",
        "-p",
        "sim_scale:=0.25",
        "-p",
        "sim_noise:=false",
        "-p",
        "frame_rate:=20.0",
        "-p",
        "undistort:=false",
    )
    lines = watch.wait_for_all(lambda m: len(m) >= 10, 60)
    truth = Renderer(Rig().scaled(0.25)).render(scenes.cube_scene(), 0.0, noise=False).truth["line"]
    true_u = dict(zip(np.round(truth["v"]).astype(int), truth["u"]))
    errors = [u - true_u[int(round(v))] for u, v in zip(lines[-1].u, lines[-1].v) if int(round(v)) in true_u]
    assert len(errors) > 100 and np.median(np.abs(errors)) < 0.15
    # Every frame tracked, none dropped: consecutive sequence numbers. Those published before discovery
    # matched this subscriber are lost to it (volatile durability; a fresh CI clone saw the first at 42).
    first = lines[0].frame_sequence
    assert [m.frame_sequence for m in lines[:5]] == list(range(first, first + 5))
    diagnostics = Watch(ros_node, DiagnosticArray, "/diagnostics")
    camera = diagnostics.wait_for(lambda m: any(s.name.startswith("/lprf/lprf_camera") for s in m.status), 10)
    values = {v.key: int(v.value) for s in camera.status for v in s.values if v.key in ("frames", "published")}
    assert values["frames"] >= 10 and values["published"] == 0
    assert ros_node.count_subscribers("/lprf/image_raw") == 0
