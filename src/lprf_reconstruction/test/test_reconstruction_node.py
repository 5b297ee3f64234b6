"""The reconstruction node in its own process over DDS: LaserLines of rendered frames in, PointCloud2 cuts
out, checked against the frames' true surface points in the camera, table and a custom output frame."""

import threading

import numpy as np
import pytest
from lprf_interfaces.msg import LaserLine
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import CLOUD_DTYPE, quaternion_matrix
from lprf_sim import Renderer, Rig, scene as scenes


@pytest.fixture(scope="module")
def frame_and_calibration(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    truth = Renderer(Rig().scaled(0.25)).render(scenes.cube_scene(0.3), np.radians(40), noise=False).truth
    Calibration.from_sim_truth(truth).write(out / "calib.yaml")
    return truth, out / "calib.yaml"


class Clouds:
    def __init__(self, node):
        self.msgs, self.cond = [], threading.Condition()
        node.create_subscription(PointCloud2, "/lprf/cloud", self._on, qos_profile_sensor_data)

    def _on(self, msg):
        with self.cond:
            self.msgs.append(msg)
            self.cond.notify_all()


def exchange(ros_node, line, timeout=30):
    """Publishes the line until a cloud comes back (the node's subscription may not be matched yet)."""
    clouds = Clouds(ros_node)
    pub = ros_node.create_publisher(LaserLine, "/lprf/laser_line", 50)
    for _ in range(int(timeout / 0.1)):
        pub.publish(line)
        with clouds.cond:
            if clouds.cond.wait_for(lambda: clouds.msgs, 0.1):
                return clouds.msgs[0]
    raise AssertionError("no cloud from the reconstruction node")


def points_of(msg):
    assert [f.name for f in msg.fields] == list(CLOUD_DTYPE.names) and msg.point_step == CLOUD_DTYPE.itemsize
    records = np.frombuffer(bytes(msg.data), CLOUD_DTYPE)
    return np.column_stack([records["x"], records["y"], records["z"]]).astype(float), records


def laser_line(truth, angle=None):
    line = truth["line"]
    msg = LaserLine(
        image_width=truth["camera"]["width"],
        image_height=truth["camera"]["height"],
        u=list(map(float, line["u"])),
        v=list(map(float, line["v"])),
        peak_intensity=list(map(float, line["laser_dn"])),
    )
    msg.header.stamp.sec, msg.header.frame_id = 1234, "lprf_camera_optical_frame"
    if angle is not None:
        msg.table_angle_valid, msg.table_angle = True, angle
    return msg


@pytest.mark.parametrize("frame", ["camera", "table", "custom"])
def test_cuts_in_each_output_frame(frame, frame_and_calibration, processes, ros_node):
    truth, calib = frame_and_calibration
    q = [0.1, -0.2, 0.3, 0.9]
    t = [0.5, -0.1, 0.8]
    processes.start(
        "-m",
        "lprf_reconstruction.node",
        "--ros-args",
        "-p",
        f"calibration_file:={calib}",
        "-p",
        f"frame:={frame}",
        "-p",
        "output_frame_id:=robot_base",
        "-p",
        f"output_rotation:={q}",
        "-p",
        f"output_translation:={t}",
    )
    msg = exchange(ros_node, laser_line(truth, angle=truth["table_angle_rad"]))
    points, records = points_of(msg)
    xyz = np.array(truth["line"]["xyz"])
    if frame == "table":
        # In the (turned) table's frame, then the table's turn about its z axis undone: the object at angle 0.
        c, s = np.cos(-truth["table_angle_rad"]), np.sin(-truth["table_angle_rad"])
        in_table = np.linalg.inv(np.array(truth["camera_from_table"])) @ np.column_stack([xyz, np.ones(len(xyz))]).T
        expected = (np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ in_table[:3]).T
    elif frame == "custom":
        expected = xyz @ quaternion_matrix(q).T + t
    else:
        expected = xyz
    assert (
        msg.header.frame_id
        == {"camera": "lprf_camera_optical_frame", "table": "lprf_table", "custom": "robot_base"}[frame]
    )
    assert msg.header.stamp.sec == 1234 and len(points) == len(xyz)
    assert np.max(np.abs(points - expected)) < 1e-5  # float32 in metres
    assert np.allclose(records["angle"], truth["table_angle_rad"], atol=1e-6)


def test_lines_of_another_size_are_dropped(frame_and_calibration, processes, ros_node):
    """A line from a camera mode the calibration was not made for gives no cloud; the node stays up and
    goes on with good lines (told apart by their point count)."""
    truth, calib = frame_and_calibration
    proc = processes.start("-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={calib}")
    clouds = Clouds(ros_node)
    pub = ros_node.create_publisher(LaserLine, "/lprf/laser_line", 50)
    good = laser_line(truth)
    wrong = laser_line(truth)
    wrong.image_width, wrong.u, wrong.v = 1296, good.u[:10], good.v[:10]
    for _ in range(300):
        pub.publish(wrong)
        pub.publish(good)
        with clouds.cond:
            if clouds.cond.wait_for(lambda: clouds.msgs, 0.1):
                break
    assert clouds.msgs and all(m.width == len(good.u) for m in clouds.msgs)
    assert proc.poll() is None


def test_bad_configuration_exits_with_the_reason(frame_and_calibration, processes):
    _, calib = frame_and_calibration
    proc = processes.start("-m", "lprf_reconstruction.node", "--ros-args", "-p", "calibration_file:=/nonexistent.yaml")
    assert proc.wait(60) == 2 and "does not exist" in processes.log(proc)
    proc = processes.start(
        "-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={calib}", "-p", "frame:=robot"
    )
    assert proc.wait(60) == 2 and "use one of camera, table, custom" in processes.log(proc)
