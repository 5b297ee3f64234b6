"""The committed calibration session (bags/sim_calibration: board views, laser-off/on pairs and the board on
the table at 12 angles, 648x486) replayed into a running calibration node over DDS, while `lprf bag record`
records what the node stored from the live graph: every frame stored, the recording equal to the bag, and
the three calibration steps on the stored session against the simulator's truth within the stored
expectations. The node's own board parameters name another board: each frame says which board it shows."""

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from lprf import geometry as geo
from lprf.bag import BagReader
from lprf.bag.ros import compare, start_recording
from lprf.client import call

ROOT = Path(__file__).resolve().parents[3]
BAG = ROOT / "bags" / "sim_calibration"
EXPECTED = yaml.safe_load((ROOT / "bags" / "expectations.yaml").read_text())["sim_calibration"]
FRAMES = "/lprf/calibration/collected"


def test_replayed_calibration_session_calibrates_within_expectations(processes, ros_node, tmp_path):
    from lprf_interfaces.msg import CalibrationFrame
    from lprf_interfaces.srv import CalibrateCamera, CalibrateLaserPlane, CalibrateTableAxis

    reader = BagReader(BAG)
    truth = json.loads(deserialize_message(next(m.data for m in reader.messages(["/lprf/sim/truth"])), String).data)
    played_steps = [deserialize_message(m.data, CalibrationFrame).step for m in reader.messages([FRAMES])]
    stored, arrived, matched = [], threading.Condition(), threading.Event()

    def on_stored(msg):
        with arrived:
            stored.append(msg.step)
            arrived.notify_all()

    ros_node.create_subscription(
        CalibrationFrame,
        FRAMES,
        on_stored,
        50,
        event_callbacks=SubscriptionEventCallbacks(matched=lambda s: matched.set()),
    )
    node = processes.start(
        "-m",
        "lprf_calibration.node",
        "--ros-args",
        "-p",
        f"session_dir:={tmp_path / 'session'}",
        "-p",
        "board_cols:=5",
        "-p",
        "board_rows:=4",
        "-p",
        "square_mm:=40.0",
    )
    assert matched.wait(60), "the calibration node's /lprf/calibration/collected never matched"
    recorded = tmp_path / "recorded"
    recorder = start_recording(recorded, [FRAMES], processes.env, timeout=60, max_messages=len(played_steps))
    processes.running.append(recorder)
    # The node's publisher must know the recorder before the first frame, or that frame misses it: the node
    # logs its matched subscribers (this test's and the recorder's).
    deadline = time.monotonic() + 60
    while "2 subscriber(s) matched" not in processes.log(node) and time.monotonic() < deadline:
        time.sleep(0.1)  # the node's log is the only view of its publisher's side
    assert "2 subscriber(s) matched" in processes.log(node), processes.log(node)

    played = processes.run_lprf(
        "bag",
        "play",
        str(BAG),
        "--topics",
        FRAMES,
        "--remap",
        f"{FRAMES}:=/lprf/calibration/frame",
        "--wait-for-subscribers",
        "1",
        timeout=120,
    )
    assert played.returncode == 0, played.stderr
    with arrived:
        assert arrived.wait_for(lambda: len(stored) >= len(played_steps), 60), f"{len(stored)} of {len(played_steps)}"
    assert stored == played_steps  # every frame stored, in order
    try:  # it ends by itself after the last frame: beside CPU hogs it lags this test's subscriber
        assert recorder.wait(120) == 0
    except subprocess.TimeoutExpired:
        pytest.fail(f"the recorder did not get all {len(played_steps)} frames within 120 s")
    assert compare(recorded, BAG) == {FRAMES: (len(played_steps), len(played_steps), True)}  # the live recording

    camera = call(ros_node, CalibrateCamera, "/lprf/calibration/calibrate_camera", CalibrateCamera.Request(), 300)
    assert camera.success, camera.message
    laser = call(
        ros_node, CalibrateLaserPlane, "/lprf/calibration/calibrate_laser_plane", CalibrateLaserPlane.Request(), 300
    )
    assert laser.success, laser.message
    axis = call(
        ros_node, CalibrateTableAxis, "/lprf/calibration/calibrate_table_axis", CalibrateTableAxis.Request(), 300
    )
    assert axis.success, axis.message
    assert len(camera.images_used) + len(camera.images_skipped) == played_steps.count("camera")
    assert len(camera.images_used) >= EXPECTED["camera_views_used"]
    assert laser.poses_used == played_steps.count("laser")
    assert len(axis.commanded_angles_deg) == played_steps.count("table")

    # The joint refinement after the table step changed the camera model: compare the node's final result.
    from rcl_interfaces.srv import GetParameters

    names = ["result.fx", "result.laser_plane", "result.axis_point", "result.axis_direction"]
    values = call(
        ros_node, GetParameters, "/lprf/lprf_calibration/get_parameters", GetParameters.Request(names=names)
    ).values
    fx = values[0].double_value
    normal, point, direction = (np.array(v.double_array_value) for v in values[1:])
    normal = normal[:3]
    pose = np.array(truth["camera_from_table"])
    errors = {
        "focal_length_error_percent": abs(fx / truth["camera"]["camera_matrix"][0][0] - 1) * 100,
        "laser_plane_normal_error_deg": geo.angle_between_deg(normal, np.array(truth["laser_plane"]["normal"])),
        "table_axis_direction_error_deg": geo.angle_between_deg(direction, pose[:3, 2]),
        "table_axis_position_error_mm": float(geo.point_line_distance(pose[:3, 3], point, direction)[0] * 1000),
    }
    print("calibration from the replayed session against the truth:", errors)
    for name, value in errors.items():
        assert value <= EXPECTED[name], (name, value, errors)


def test_bad_frames_on_the_topic_are_refused_with_the_reason(processes, ros_node, tmp_path):
    from lprf_interfaces.msg import CalibrationBoard, CalibrationFrame
    from rclpy.event_handler import PublisherEventCallbacks
    from sensor_msgs.msg import Image

    stored, arrived = [], threading.Condition()
    heard, listened = threading.Event(), threading.Event()

    def on_stored(msg):
        with arrived:
            stored.append(msg)
            arrived.notify_all()

    ros_node.create_subscription(
        CalibrationFrame,
        FRAMES,
        on_stored,
        50,
        event_callbacks=SubscriptionEventCallbacks(matched=lambda s: heard.set()),
    )
    publisher = ros_node.create_publisher(
        CalibrationFrame,
        "/lprf/calibration/frame",
        50,
        event_callbacks=PublisherEventCallbacks(matched=lambda s: listened.set()),
    )
    node = processes.start("-m", "lprf_calibration.node", "--ros-args", "-p", f"session_dir:={tmp_path / 'session'}")
    assert heard.wait(60) and listened.wait(60), "the calibration node's topics never matched"
    image = Image(width=8, height=6, encoding="mono8", step=8, data=bytes(48))
    for bad in (
        CalibrationFrame(step="nonsense", image=image),
        CalibrationFrame(step="laser", image=image),
        CalibrationFrame(step="table", image=image),
        CalibrationFrame(step="camera", image=Image(width=8, height=6, encoding="mono8", step=8, data=bytes(7))),
        CalibrationFrame(step="camera", image=Image(width=8, height=6, encoding="bayer_rggb8", step=8, data=bytes(48))),
    ):
        publisher.publish(bad)
    publisher.publish(CalibrationFrame(step="camera", image=image))  # in order after them, from this writer
    # The session's camera frames show the node's own board (8 x 7 squares): one of another board is refused.
    other = CalibrationBoard(pattern="chessboard", cols=5, rows=4, square_mm=40.0)
    publisher.publish(CalibrationFrame(step="camera", image=image, board=other))
    publisher.publish(CalibrationFrame(step="table", image=image, table_angle_valid=True, board=other))
    with arrived:
        assert arrived.wait_for(lambda: len(stored) >= 2, 60), "the good frames were not stored"
    assert [m.step for m in stored] == ["camera", "table"] and len(stored[0].image.data) == 48
    assert stored[0].board.cols == 8 and stored[1].board.cols == 5  # the session's board, each step's own
    # Each refusal is logged as it happens; the log is awaited rather than taken as written at once.
    deadline = time.monotonic() + 60
    while processes.log(node).count("not stored") < 6 and time.monotonic() < deadline:
        time.sleep(0.1)  # the log file is the only trace of a refusal
    node.terminate()
    node.wait(30)
    log = processes.log(node) + node.stdout.read()
    for reason in (
        "step 'nonsense' is none of camera, laser, table",
        "needs its laser-off frame",
        "needs its table angle",
        "the frame shows a board of 5x4 squares of 40 mm",
        "a bayer_rggb8 frame: the calibration reads mono8, rgb8, bgr8",
    ):
        assert reason in log, log
    assert log.count("not stored") == 6 and "Traceback" not in log, log
