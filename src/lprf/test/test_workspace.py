"""The interfaces import and carry their fields; the bag commands answer bad input with one clear line."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def test_interfaces_import_and_carry_their_fields():
    from lprf_interfaces.action import RotateTable, Scan
    from lprf_interfaces.msg import LaserLine, TableState
    from lprf_interfaces.srv import (
        CalibrateCamera,
        CalibrateLaserPlane,
        CalibrateTableAxis,
        Capture,
        Evaluate,
        LoadCalibration,
        SaveCalibration,
        SaveScan,
    )

    line = LaserLine(image_width=2592, image_height=1944, scan_direction=LaserLine.SCAN_ROWS)
    line.u = [1.5, 2.5]
    line.v = [0.0, 1.0]
    assert list(line.u) == [1.5, 2.5] and line.header.frame_id == ""
    for name in (
        "peak_intensity",
        "width",
        "quality",
        "undistorted",
        "table_angle",
        "table_angle_valid",
        "frame_sequence",
    ):
        assert hasattr(line, name)
    state = TableState(angle=1.0, moving=True, fault_code=TableState.FAULT_DISCONNECTED)
    assert state.fault_code == 1
    assert Capture.Request.LASER_OFF_ON_PAIR == 3
    assert hasattr(CalibrateCamera.Response(), "camera_info")
    assert len(CalibrateLaserPlane.Response().plane) == 4
    assert hasattr(CalibrateTableAxis.Response(), "axis_direction")
    assert hasattr(Scan.Feedback(), "eta_s") and hasattr(Scan.Result(), "partial")
    assert RotateTable.Goal.RELATIVE == 1
    for srv in (Evaluate, LoadCalibration, SaveCalibration, SaveScan):
        assert hasattr(srv.Response(), "success") and hasattr(srv.Response(), "message")


def test_bag_info_of_a_missing_bag_is_one_clear_line(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "lprf.cli", "bag", "info", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr and "does not exist" in result.stderr


def test_nothing_in_the_repository_refers_to_a_file_outside_it():
    """A user's clone has only the repository: no file may name the folder beside it that the project's
    reference material came from (../shared/), nor this machine's work folder."""
    tracked = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split("\0")
    outside = []
    for name in tracked:
        path = ROOT / name
        if path.suffix in {".png", ".mcap", ".db3", ".ply"} or not path.is_file() or path == Path(__file__).resolve():
            continue
        text = path.read_text(errors="replace")
        if "../shared" in text or "/work/" in text:
            outside.append(name)
    assert not outside, f"these files name paths outside the repository: {outside}"
