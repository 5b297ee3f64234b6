"""The Scan action through the running graph: the MARS 8 simulator on a pty, the table node, the virtual
LPRF camera (the thesis cube at 648x486), the tracker and the reconstruction node, each its own process,
over DDS. Scans are checked against the simulator's true surface; cancel, a table fault mid-scan and bad
goals keep what was captured and say why."""

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest
from lprf_interfaces.action import Scan
from lprf_interfaces.msg import LaserLine
from lprf_interfaces.srv import SaveScan
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from lprf.client import Actions, Watch, call, set_string_parameter
from lprf.testing import start_virtual_lprf
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import CLOUD_DTYPE
from lprf_reconstruction.ply import read_ply
from lprf_sim import Renderer, Rig, scene as scenes

CUBE = scenes.cube_scene()  # what the sim camera's `cube` scene shows
VOLUME = ["-p", "scan.volume_radius_mm:=130.0", "-p", "scan.volume_height_mm:=120.0"]


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """The simulator's exact calibration: these tests check the scanning, not the calibration."""
    truth = Renderer(Rig().scaled(0.25)).render(CUBE, 0.0, noise=False).truth
    path = tmp_path_factory.mktemp("scan") / "calib.yaml"
    Calibration.from_sim_truth(truth).write(path)
    return path


def xyz(cloud):
    return np.column_stack([cloud["x"], cloud["y"], cloud["z"]])


def step_goal(end_deg=330.0, step_deg=30.0, output_path=""):
    return Scan.Goal(
        mode=Scan.Goal.STEP,
        start_angle=0.0,
        end_angle=math.radians(end_deg),
        step=math.radians(step_deg),
        output_path=output_path,
    )


def test_step_scan_lies_on_the_true_cube(calibration, processes, ros_node, tmp_path):
    start_virtual_lprf(processes, tmp_path, calibration, VOLUME)
    scans = Actions(ros_node, Scan, "/lprf/scan")
    handle = scans.send(step_goal(output_path=str(tmp_path / "cube.ply")))
    result = scans.result(handle, timeout=120)
    assert result.success and not result.partial, result.message
    assert result.cut_count == 12 and result.path == str(tmp_path / "cube.ply")
    cloud = read_ply(result.path)
    points = xyz(cloud)
    assert len(points) == result.point_count > 1500
    distance = CUBE.surface_distance(points) * 1000
    # The exact calibration: what is left is the tracker's noise on the cube and the table top.
    assert np.sqrt(np.mean(distance**2)) < 0.1 and np.mean(distance > 0.5) < 0.01, (
        np.sqrt(np.mean(distance**2)),
        np.mean(distance > 0.5),
    )
    assert np.all(np.hypot(points[:, 0], points[:, 1]) <= 0.130)
    meta = json.loads(Path(result.path + ".json").read_text())
    assert meta["partial"] is False and meta["cuts"] == 12 and meta["points"] == result.point_count
    assert np.allclose(meta["angles_deg"], np.arange(0, 331, 30), atol=0.05)  # the encoder's angles at rest
    assert meta["calibration"] == str(calibration) and meta["mode"] == "step"
    percents = [f.percent for f in scans.feedback]
    assert percents == sorted(percents) and percents[-1] == pytest.approx(100.0)
    assert scans.feedback[-1].cuts == 12
    # A subscriber that comes late still gets the scan (transient-local).
    received = threading.Event()
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
    msgs = []
    ros_node.create_subscription(PointCloud2, "/lprf/scan", lambda m: (msgs.append(m), received.set()), latched)
    assert received.wait(20), "no latched /lprf/scan"
    assert msgs[0].width == result.point_count and msgs[0].header.frame_id == "lprf_table"
    records = np.frombuffer(bytes(msgs[0].data), CLOUD_DTYPE)
    assert np.allclose(records["x"], cloud["x"])
    # SaveScan writes it again where asked.
    saved = call(ros_node, SaveScan, "/lprf/save_scan", SaveScan.Request(path=str(tmp_path / "again.ply")))
    assert saved.success and saved.point_count == result.point_count and not saved.partial
    assert (tmp_path / "again.ply").read_bytes() == Path(result.path).read_bytes()


def test_step_scan_with_the_laser_off_strobe(calibration, processes, ros_node, tmp_path):
    """With a laser-off frame every third frame, subtracted by the tracker while the table stands still,
    the ambient-lit surfaces do not bias the cuts: at the default min_peak (20, which lets ambient edges
    through without the subtraction) the scan still lies on the true cube and table top, the top face
    included; every cut came from a subtracted line."""
    start_virtual_lprf(
        processes,
        tmp_path,
        calibration,
        [*VOLUME, "-p", "scan.laser_off:=true"],
        camera=["-p", "laser_off_every:=3"],
        min_peak=20.0,
    )
    flagged = []
    lines = Watch(ros_node, LaserLine, "/lprf/laser_line")
    lines.on_message = lambda m: flagged.append(m.laser_off_subtracted)
    scans = Actions(ros_node, Scan, "/lprf/scan")
    result = scans.result(scans.send(step_goal(output_path=str(tmp_path / "strobe.ply"))), timeout=180)
    assert result.success and result.cut_count == 12, result.message
    assert any(flagged) and not all(flagged)  # frames taken while the table turned are not subtracted
    points = xyz(read_ply(result.path))
    distance = CUBE.surface_distance(points) * 1000
    assert np.sqrt(np.mean(distance**2)) < 0.1 and np.mean(distance > 0.5) < 0.01, (
        np.sqrt(np.mean(distance**2)),
        np.mean(distance > 0.5),
    )
    assert np.sum(points[:, 2] > 0.0895) > 20  # the top face (90 mm), lost to ambient light otherwise


def test_continuous_scan_uses_every_frame_at_its_interpolated_angle(calibration, processes, ros_node, tmp_path):
    start_virtual_lprf(processes, tmp_path, calibration, VOLUME)
    line_stamps, flowing = [], threading.Event()

    def on_line(msg):
        line_stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
        flowing.set()

    ros_node.create_subscription(LaserLine, "/lprf/laser_line", on_line, 50)
    assert flowing.wait(60), "no laser lines from the tracker"  # counted from before the scan begins
    scans = Actions(ros_node, Scan, "/lprf/scan")
    handle = scans.send(
        Scan.Goal(mode=Scan.Goal.CONTINUOUS, start_angle=0.0, end_angle=2 * math.pi, speed=math.radians(20.0))
    )
    result = scans.result(handle, timeout=120)
    assert result.success, result.message
    assert Path(result.path).parent == tmp_path / "scans"
    meta = json.loads(Path(result.path + ".json").read_text())
    start, end = meta["motion_window_s"]
    assert result.cut_count == sum(start <= t <= end for t in line_stamps) >= 6, (result.cut_count, len(line_stamps))
    angles = np.radians(meta["angles_deg"])
    assert np.all(np.diff(angles) > 0) and angles[-1] - angles[0] > math.radians(270)
    # Each frame at its own angle, interpolated from the table states at the image's stamp: an angle wrong
    # by the state period (10 ms) at 20 deg/s would put the cube's sides 0.26 mm off; right, they lie about
    # 0.05 mm RMS from the truth. 20 deg/s: the sim camera renders a frame of a turning table in about
    # 0.75 s on 2 cores, so a loaded machine still gets its 6 cuts in a turn.
    distance = CUBE.surface_distance(xyz(read_ply(result.path))) * 1000
    assert np.sqrt(np.mean(distance**2)) < 0.1 and np.mean(distance > 0.5) < 0.02, (
        np.sqrt(np.mean(distance**2)),
        np.mean(distance > 0.5),
    )


def test_cancel_and_table_fault_keep_the_partial_scan(calibration, processes, ros_node, tmp_path):
    sim = start_virtual_lprf(processes, tmp_path, calibration)
    scans = Actions(ros_node, Scan, "/lprf/scan")
    handle = scans.send(step_goal(end_deg=350.0, step_deg=10.0))
    assert scans.spin_until(lambda: scans.feedback and scans.feedback[-1].cuts >= 2, 60)
    scans.cancel(handle)
    result = scans.result(handle, timeout=60)
    assert not result.success and result.partial and "cancelled" in result.message
    assert 2 <= result.cut_count < 36 and result.path.endswith("_partial.ply")
    assert json.loads(Path(result.path + ".json").read_text())["partial"] is True
    assert len(read_ply(result.path)["x"]) == result.point_count > 0

    scans.feedback.clear()
    handle = scans.send(step_goal(end_deg=350.0, step_deg=10.0, output_path=str(tmp_path / "fault.ply")))
    assert scans.spin_until(lambda: scans.feedback and scans.feedback[-1].cuts >= 2, 60)
    sim.inject("stall")
    result = scans.result(handle, timeout=60)
    assert not result.success and result.partial and "the table failed" in result.message, result.message
    meta = json.loads((tmp_path / "fault.ply.json").read_text())
    assert meta["partial"] is True and meta["cuts"] == result.cut_count >= 2


def test_scans_without_calibration_or_with_bad_goals_are_refused(calibration, processes, ros_node, tmp_path):
    """Also paths outside the allowed roots (tmp_path here): by `..`, or by a symlink that leads out; and a
    link named .ply that leads to another kind of file. A link to a PLY is saved where it leads."""
    outside = tmp_path.parent / f"{tmp_path.name}_outside"
    outside.mkdir()
    (tmp_path / "link").symlink_to(outside)
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    (tmp_path / "notes.ply").symlink_to(notes)
    (tmp_path / "alias.ply").symlink_to(tmp_path / "real.ply")
    start_virtual_lprf(processes, tmp_path)
    saved = call(ros_node, SaveScan, "/lprf/save_scan", SaveScan.Request(path=str(tmp_path / "x.ply")))
    assert not saved.success and "no scan yet" in saved.message
    scans = Actions(ros_node, Scan, "/lprf/scan")
    result = scans.result(scans.send(step_goal()))
    assert not result.success and "no calibration" in result.message and "calibration_file" in result.message
    # A bad calibration path is refused with the reason; a good one is taken while running.
    bad = set_string_parameter(ros_node, "lprf_reconstruction", "calibration_file", str(tmp_path / "none.yaml"))
    assert not bad.successful and "does not exist" in bad.reason, bad.reason
    assert set_string_parameter(ros_node, "lprf_reconstruction", "calibration_file", str(calibration)).successful
    for goal, words in (
        (step_goal(step_deg=0.0), "positive step"),
        (Scan.Goal(mode=Scan.Goal.STEP, start_angle=1.0, end_angle=1.0, step=0.1), "nothing to scan"),
        (Scan.Goal(mode=Scan.Goal.CONTINUOUS, end_angle=1.0, speed=0.0), "positive speed"),
        (Scan.Goal(mode=7, end_angle=1.0, step=0.1), "STEP (0) or CONTINUOUS (1)"),
        (step_goal(output_path=str(tmp_path / "scan.txt")), "must end in .ply"),
        (step_goal(output_path=str(tmp_path / ".." / "out.ply")), "outside the folders"),
        (step_goal(output_path=str(tmp_path / "link" / "out.ply")), "leads to"),
        (step_goal(output_path=str(tmp_path / "notes.ply")), "not a .ply file"),
    ):
        result = scans.result(scans.send(goal))
        assert not result.success and words in result.message, result.message
    result = scans.result(scans.send(step_goal(end_deg=60.0)), timeout=60)
    assert result.success and result.cut_count == 3, result.message
    saved = call(ros_node, SaveScan, "/lprf/save_scan", SaveScan.Request(path=str(tmp_path / "link" / "x.ply")))
    assert not saved.success and "allowed_roots" in saved.message, saved.message
    saved = call(ros_node, SaveScan, "/lprf/save_scan", SaveScan.Request(path=str(tmp_path / "notes.ply")))
    assert not saved.success and "not a .ply file" in saved.message and notes.read_text() == "mine", saved.message
    saved = call(ros_node, SaveScan, "/lprf/save_scan", SaveScan.Request(path=str(tmp_path / "alias.ply")))
    assert saved.success and saved.path == str(tmp_path / "real.ply"), saved.message
    assert (tmp_path / "alias.ply").is_symlink() and (tmp_path / "real.ply").is_file()  # the link is kept
    assert list(tmp_path.glob("*.txt")) == [notes]
    assert not list(outside.iterdir()) and not (tmp_path.parent / "out.ply").exists()
