"""The calibration node in its own process over DDS: the three services on a rendered session folder
(checked against ground truth), save / load, bad requests answered with a reason, and frames collected
from the camera node's Capture into a session folder with the coverage indicator."""

import json

import numpy as np
import yaml
from lprf_interfaces.srv import (
    CalibrateCamera,
    CalibrateLaserPlane,
    CalibrateTableAxis,
    LoadCalibration,
    SaveCalibration,
)
from std_srvs.srv import Trigger

from lprf import geometry as geo
from lprf.client import call
from lprf_calibration.calibration_file import read_calibration


def truth(folder):
    return json.loads(sorted(folder.glob("*.truth.json"))[0].read_text())


def test_services_calibrate_save_and_load(session, processes, ros_node, tmp_path):
    processes.start(
        "-m",
        "lprf_calibration.node",
        "--ros-args",
        "-p",
        "board_cols:=12",
        "-p",
        "board_rows:=9",
        "-p",
        "square_mm:=15.0",
        "-p",
        f"allowed_roots:={json.dumps([str(session), str(tmp_path)])}",
    )
    early = call(
        ros_node,
        CalibrateLaserPlane,
        "/lprf/calibration/calibrate_laser_plane",
        CalibrateLaserPlane.Request(source_dir=str(session / "laser")),
    )
    assert not early.success and "calibrate_camera" in early.message
    cam = call(
        ros_node,
        CalibrateCamera,
        "/lprf/calibration/calibrate_camera",
        CalibrateCamera.Request(source_dir=str(session / "camera")),
        timeout=120,
    )
    assert cam.success, cam.message
    k_true = np.array(truth(session / "camera")["camera"]["camera_matrix"])
    assert abs(cam.camera_info.k[0] / k_true[0, 0] - 1) < 0.001 and cam.camera_info.width == 1296
    assert len(cam.per_image_error_px) == len(cam.images_used) >= 15 and all(0 <= c <= 1 for c in cam.coverage)
    laser = call(
        ros_node,
        CalibrateLaserPlane,
        "/lprf/calibration/calibrate_laser_plane",
        CalibrateLaserPlane.Request(source_dir=str(session / "laser")),
        timeout=120,
    )
    assert laser.success, laser.message
    assert (
        geo.angle_between_deg(np.array(laser.plane[:3]), np.array(truth(session / "laser")["laser_plane"]["normal"]))
        < 0.05
    )
    axis = call(
        ros_node,
        CalibrateTableAxis,
        "/lprf/calibration/calibrate_table_axis",
        CalibrateTableAxis.Request(source_dir=str(session / "table")),
        timeout=120,
    )
    assert axis.success, axis.message
    assert "joint refinement" in axis.message  # this node ran all three steps on one board
    a = np.array([axis.axis_direction.x, axis.axis_direction.y, axis.axis_direction.z])
    assert geo.angle_between_deg(a, np.array(truth(session / "table")["table_axis"]["direction"])) < 0.05
    from rcl_interfaces.srv import GetParameters

    params = call(
        ros_node,
        GetParameters,
        "/lprf/lprf_calibration/get_parameters",
        GetParameters.Request(names=["result.fx", "result.axis_direction"]),
    ).values
    assert abs(params[0].double_value / k_true[0, 0] - 1) < 0.001
    assert (
        geo.angle_between_deg(
            np.array(params[1].double_array_value), np.array(truth(session / "table")["table_axis"]["direction"])
        )
        < 0.05
    )
    out = tmp_path / "calib.yaml"
    saved = call(ros_node, SaveCalibration, "/lprf/calibration/save", SaveCalibration.Request(path=str(out)))
    assert saved.success and read_calibration(out, need=("laser_plane", "table_axis")).laser_plane is not None
    bad = call(
        ros_node, LoadCalibration, "/lprf/calibration/load", LoadCalibration.Request(path=str(tmp_path / "no.yaml"))
    )
    assert not bad.success and "does not exist" in bad.message
    assert call(ros_node, LoadCalibration, "/lprf/calibration/load", LoadCalibration.Request(path=str(out))).success
    nothing = call(
        ros_node,
        CalibrateCamera,
        "/lprf/calibration/calibrate_camera",
        CalibrateCamera.Request(source_dir=str(tmp_path / "empty")),
    )
    assert not nothing.success and "not a folder" in nothing.message


def test_paths_outside_the_allowed_roots_are_refused(processes, ros_node, tmp_path):
    """Save, load and source_dir keep to session_dir and allowed_roots: a path outside, one that climbs out
    by `..`, and one through a symlink in the allowed folder that leads out are refused with the reason, and
    nothing is written; inside, the same calibration is saved and loaded."""
    from lprf_sim import Renderer, Rig

    allowed, outside = tmp_path / "allowed", tmp_path / "outside"
    allowed.mkdir()
    outside.mkdir()
    (allowed / "link").symlink_to(outside)
    Renderer(Rig().scaled(0.25)).camera.model().write_yaml(allowed / "camera.yaml")
    processes.start("-m", "lprf_calibration.node", "--ros-args", "-p", f"allowed_roots:=[{allowed}]")
    load = LoadCalibration.Request(path=str(allowed / "camera.yaml"))
    assert call(ros_node, LoadCalibration, "/lprf/calibration/load", load, timeout=60).success
    for path in (outside / "c.yaml", allowed / ".." / "c.yaml", allowed / "link" / "c.yaml"):
        saved = call(ros_node, SaveCalibration, "/lprf/calibration/save", SaveCalibration.Request(path=str(path)))
        assert not saved.success and "outside the folders this node may read and write" in saved.message, saved.message
        assert "allowed_roots" in saved.message
    assert f"leads to {outside / 'c.yaml'}" in saved.message  # the symlink's target is named
    inside = call(
        ros_node, SaveCalibration, "/lprf/calibration/save", SaveCalibration.Request(path=str(allowed / "c.yaml"))
    )
    assert inside.success and (allowed / "c.yaml").is_file(), inside.message
    assert not list(outside.iterdir()) and not (tmp_path / "c.yaml").exists()
    (outside / "c.yaml").write_text((allowed / "c.yaml").read_text())
    for path in (outside / "c.yaml", allowed / "link" / "c.yaml"):
        loaded = call(ros_node, LoadCalibration, "/lprf/calibration/load", LoadCalibration.Request(path=str(path)))
        assert not loaded.success and "outside the folders" in loaded.message, loaded.message
    # Inside, a folder is refused for its own reason; through the symlink, for where it leads.
    for folder, words in ((allowed / "nothing", "not a folder"), (allowed / "link", "source_dir '")):
        request = CalibrateCamera.Request(source_dir=str(folder))
        camera = call(ros_node, CalibrateCamera, "/lprf/calibration/calibrate_camera", request)
        assert not camera.success and words in camera.message, camera.message
    assert "outside the folders" in camera.message


def test_collecting_frames_from_the_camera_node(session, processes, ros_node, tmp_path):
    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=folder",
        "-p",
        f"folder:={session / 'camera'}",
        "-p",
        "frame_rate:=5.0",
    )
    processes.start(
        "-m",
        "lprf_calibration.node",
        "--ros-args",
        "-p",
        "board_cols:=12",
        "-p",
        "board_rows:=9",
        "-p",
        "square_mm:=15.0",
        "-p",
        f"session_dir:={tmp_path / 'session'}",
    )
    replies = [
        call(ros_node, Trigger, "/lprf/calibration/collect_camera", Trigger.Request(), timeout=60) for _ in range(3)
    ]
    assert all(r.success for r in replies), [r.message for r in replies]
    assert "coverage x" in replies[-1].message
    manifest = yaml.safe_load((tmp_path / "session" / "camera" / "manifest.yaml").read_text())
    assert len(manifest["frames"]) == 3 and manifest["board"]["cols"] == 12
    table = call(ros_node, Trigger, "/lprf/calibration/collect_table", Trigger.Request(), timeout=60)
    assert not table.success and "table angle" in table.message  # no table node running


def test_table_axis_collected_by_turning_the_table(processes, ros_node, tmp_path):
    """The whole live path: the calibration node turns the table node (MARS 8 simulator on a pty) through
    the angles, captures from the camera node (virtual LPRF, board lying on the table) at each, calibrates
    the axis; loading a calibration pushes the camera model to the camera node's CameraInfo."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo

    from lprf_sim import Renderer, Rig

    renderer = Renderer(Rig().scaled(0.25))
    camera = renderer.camera
    # The camera step is tested above; here the camera model is the simulator's own.
    calib = tmp_path / "camera.yaml"
    camera.model().write_yaml(calib)
    processes.start(
        "-m",
        "lprf_table.node",
        "--ros-args",
        "-p",
        "port:=sim",
        "-p",
        "speed_deg_s:=360.0",
        "-p",
        "acceleration_deg_s2:=1440.0",
    )
    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=sim",
        "-p",
        "sim_scene:=board_on_table",
        "-p",
        "sim_scale:=0.25",
        "-p",
        "frame_rate:=4.0",
    )
    processes.start(
        "-m",
        "lprf_calibration.node",
        "--ros-args",
        "-p",
        "board_cols:=12",
        "-p",
        "board_rows:=9",
        "-p",
        "square_mm:=15.0",
        "-p",
        f"session_dir:={tmp_path / 'session'}",
        "-p",
        f"allowed_roots:=[{tmp_path}]",
    )
    infos = []
    ros_node.create_subscription(CameraInfo, "/lprf/camera_info", infos.append, qos_profile_sensor_data)
    loaded = call(
        ros_node, LoadCalibration, "/lprf/calibration/load", LoadCalibration.Request(path=str(calib)), timeout=60
    )
    assert loaded.success and "CameraInfo of the camera node updated" in loaded.message, loaded.message
    few = call(
        ros_node,
        CalibrateTableAxis,
        "/lprf/calibration/calibrate_table_axis",
        CalibrateTableAxis.Request(capture_angles_deg=[0.0, 90.0]),
        timeout=60,
    )
    assert not few.success and "at least 3" in few.message
    angles = [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
    axis = call(
        ros_node,
        CalibrateTableAxis,
        "/lprf/calibration/calibrate_table_axis",
        CalibrateTableAxis.Request(capture_angles_deg=angles),
        timeout=240,
    )
    assert axis.success, axis.message
    point_true, direction_true = renderer.axis_in_camera
    a = np.array([axis.axis_direction.x, axis.axis_direction.y, axis.axis_direction.z])
    p = np.array([axis.axis_point.x, axis.axis_point.y, axis.axis_point.z])
    # A quarter-resolution camera (648x486): four times the 5 MP pixel footprint.
    assert geo.angle_between_deg(a, direction_true) < 0.1
    assert geo.point_line_distance(p, point_true, direction_true)[0] * 1000 < 0.4
    # Commanded = what the table's encoder reported at each capture (within its resolution of the request).
    wrapped = (np.array(axis.commanded_angles_deg) - angles + 180) % 360 - 180
    assert np.max(np.abs(wrapped)) < 0.05
    assert np.max(np.abs(np.array(axis.recovered_angles_deg) - axis.commanded_angles_deg)) < 0.1
    folders = list((tmp_path / "session").glob("table_*"))
    assert len(folders) == 1 and len(yaml.safe_load((folders[0] / "manifest.yaml").read_text())["frames"]) == 6
    calibrated = [m for m in list(infos) if m.k[0] > 0]
    assert calibrated and abs(calibrated[-1].k[0] - camera.matrix[0, 0]) < 1e-6
