"""The calibration node in its own process over DDS: the three services on a rendered session folder
(checked against ground truth), save / load, bad requests answered with a reason, and frames collected
from the camera node's Capture into a session folder with the coverage indicator."""
import json

import numpy as np
import yaml
from lprf_interfaces.srv import CalibrateCamera, CalibrateLaserPlane, CalibrateTableAxis, LoadCalibration, SaveCalibration
from std_srvs.srv import Trigger

from lprf.testing import call
from lprf_calibration import geometry as geo
from lprf_calibration.calibration_file import read_calibration


def truth(folder):
    return json.loads(sorted(folder.glob("*.truth.json"))[0].read_text())


def test_services_calibrate_save_and_load(session, processes, ros_node, tmp_path):
    processes.start("-m", "lprf_calibration.node", "--ros-args", "-p", "board_cols:=12", "-p", "board_rows:=9",
                    "-p", "square_mm:=15.0")
    early = call(ros_node, CalibrateLaserPlane, "/lprf/calibration/calibrate_laser_plane",
                 CalibrateLaserPlane.Request(source_dir=str(session / "laser")))
    assert not early.success and "calibrate_camera" in early.message
    cam = call(ros_node, CalibrateCamera, "/lprf/calibration/calibrate_camera",
               CalibrateCamera.Request(source_dir=str(session / "camera")), timeout=120)
    assert cam.success, cam.message
    k_true = np.array(truth(session / "camera")["camera"]["camera_matrix"])
    assert abs(cam.camera_info.k[0] / k_true[0, 0] - 1) < 0.001 and cam.camera_info.width == 1296
    assert len(cam.per_image_error_px) == len(cam.images_used) >= 15 and all(0 <= c <= 1 for c in cam.coverage)
    laser = call(ros_node, CalibrateLaserPlane, "/lprf/calibration/calibrate_laser_plane",
                 CalibrateLaserPlane.Request(source_dir=str(session / "laser")), timeout=120)
    assert laser.success, laser.message
    assert geo.angle_between_deg(np.array(laser.plane[:3]), np.array(truth(session / "laser")["laser_plane"]["normal"])) < 0.05
    axis = call(ros_node, CalibrateTableAxis, "/lprf/calibration/calibrate_table_axis",
                CalibrateTableAxis.Request(source_dir=str(session / "table")), timeout=120)
    assert axis.success, axis.message
    assert "joint refinement" in axis.message    # this node ran all three steps on one board
    a = np.array([axis.axis_direction.x, axis.axis_direction.y, axis.axis_direction.z])
    assert geo.angle_between_deg(a, np.array(truth(session / "table")["table_axis"]["direction"])) < 0.05
    from rcl_interfaces.srv import GetParameters
    params = call(ros_node, GetParameters, "/lprf_calibration/get_parameters",
                  GetParameters.Request(names=["result.fx", "result.axis_direction"])).values
    assert abs(params[0].double_value / k_true[0, 0] - 1) < 0.001
    assert geo.angle_between_deg(np.array(params[1].double_array_value),
                                 np.array(truth(session / "table")["table_axis"]["direction"])) < 0.05
    out = tmp_path / "calib.yaml"
    saved = call(ros_node, SaveCalibration, "/lprf/calibration/save", SaveCalibration.Request(path=str(out)))
    assert saved.success and read_calibration(out, need=("laser_plane", "table_axis")).laser_plane is not None
    bad = call(ros_node, LoadCalibration, "/lprf/calibration/load", LoadCalibration.Request(path=str(tmp_path / "no.yaml")))
    assert not bad.success and "does not exist" in bad.message
    assert call(ros_node, LoadCalibration, "/lprf/calibration/load", LoadCalibration.Request(path=str(out))).success
    nothing = call(ros_node, CalibrateCamera, "/lprf/calibration/calibrate_camera",
                   CalibrateCamera.Request(source_dir=str(tmp_path / "empty")))
    assert not nothing.success and "not a folder" in nothing.message


def test_collecting_frames_from_the_camera_node(session, processes, ros_node, tmp_path):
    processes.start("-m", "lprf_camera.node", "--ros-args", "-p", "backend:=folder", "-p",
                    f"folder:={session / 'camera'}", "-p", "frame_rate:=5.0")
    processes.start("-m", "lprf_calibration.node", "--ros-args", "-p", "board_cols:=12", "-p", "board_rows:=9",
                    "-p", "square_mm:=15.0", "-p", f"session_dir:={tmp_path / 'session'}")
    replies = [call(ros_node, Trigger, "/lprf/calibration/collect_camera", Trigger.Request(), timeout=60) for _ in range(3)]
    assert all(r.success for r in replies), [r.message for r in replies]
    assert "coverage x" in replies[-1].message
    manifest = yaml.safe_load((tmp_path / "session" / "camera" / "manifest.yaml").read_text())
    assert len(manifest["frames"]) == 3 and manifest["board"]["cols"] == 12
    table = call(ros_node, Trigger, "/lprf/calibration/collect_table", Trigger.Request(), timeout=60)
    assert not table.success and "table angle" in table.message   # no table node running
