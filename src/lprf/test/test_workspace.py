"""The workspace itself: the interfaces import, the Python packages build with plain colcon, and the
command line answers bad input with a clear message rather than a traceback."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def test_interfaces_import_and_carry_their_fields():
    from lprf_interfaces.action import RotateTable, Scan
    from lprf_interfaces.msg import LaserLine, TableState
    from lprf_interfaces.srv import (CalibrateCamera, CalibrateLaserPlane, CalibrateTableAxis, Capture, Evaluate,
                                     LoadCalibration, SaveCalibration, SaveScan)

    line = LaserLine(image_width=2592, image_height=1944, scan_direction=LaserLine.SCAN_ROWS)
    line.u = [1.5, 2.5]
    line.v = [0.0, 1.0]
    assert list(line.u) == [1.5, 2.5] and line.header.frame_id == ""
    for name in ("peak_intensity", "width", "quality", "undistorted", "table_angle", "table_angle_valid", "frame_sequence"):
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


def test_python_packages_build_with_plain_colcon(tmp_path):
    """`colcon build` (no symlinks) installs every Python package with its marker and the lprf script."""
    result = subprocess.run(
        ["colcon", "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(ROOT / "src"),
         "--packages-skip", "lprf_interfaces", "--build-base", str(tmp_path / "build"),
         "--install-base", str(tmp_path / "install"), "--event-handlers", "console_direct-"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    install = tmp_path / "install"
    for pkg in ("lprf", "lprf_sim", "lprf_bringup", "lprf_camera", "lprf_table", "lprf_tracker", "lprf_calibration",
                "lprf_reconstruction"):
        assert (install / pkg / "share/ament_index/resource_index/packages" / pkg).is_file()
    assert (install / "lprf/lib/lprf/lprf").is_file()
    assert (install / "lprf_sim/lib/python3.11/site-packages/lprf_sim/render.py").is_file()
    bringup = install / "lprf_bringup"
    assert (bringup / "lib/python3.11/site-packages/lprf_bringup/profiles/sim.yaml").is_file()
    assert (bringup / "share/lprf_bringup/launch/lprf.launch.py").is_file()
    assert (bringup / "share/lprf_bringup/config/lprf.rviz").is_file()
    assert (bringup / "lib/lprf_bringup/lprf_live_view").is_file()
    assert (install / "lprf/lib/python3.11/site-packages/lprf/fastdds_profiles.xml").is_file()


def test_repository_wrapper_runs_the_cli():
    result = subprocess.run([str(ROOT / "lprf"), "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "sim" in result.stdout and "bag" in result.stdout


@pytest.mark.parametrize("args, message", [
    (["sim", "render", "cube", "--out", "{tmp}/a", "--set", "focal_length_mm=-12"], "focal length"),
    (["sim", "render", "cube", "--out", "{tmp}/a", "--set", "laser.azimuth_deg=0"], "camera centre"),
    (["sim", "render", "cube", "--out", "{tmp}/a", "--place", "2,0,0", "--scale", "0.1"], "outside the camera's view"),
    (["sim", "render", "cube", "--out", "{tmp}/a", "--set", "nonsense"], "NAME=VALUE"),
    (["sim", "render", "cube", "--out", "{tmp}/a", "--angles", "0:10:-1"], "--angles"),
    (["bag", "info", "{tmp}/missing"], "does not exist"),
    (["bag", "from-folder", "{tmp}", "--out", "{tmp}/b"], "manifest.yaml"),
])
def test_cli_bad_input_gets_a_clear_error(tmp_path, args, message):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    result = subprocess.run([sys.executable, "-m", "lprf.cli", *args], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert message in result.stderr


def test_manifest_naming_missing_files(tmp_path):
    (tmp_path / "manifest.yaml").write_text("frames:\n  - {image: a.png}\n  - {image: b.png, laser_off: c.png}\n")
    result = subprocess.run([sys.executable, "-m", "lprf.cli", "bag", "from-folder", str(tmp_path), "--out",
                             str(tmp_path / "bag")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "3 missing file(s): a.png, b.png, c.png" in result.stderr
    assert not (tmp_path / "bag").exists()


def test_sim_render_writes_frames_truth_and_manifest(tmp_path):
    result = subprocess.run([sys.executable, "-m", "lprf.cli", "sim", "render", "board", "--out", str(tmp_path),
                             "--scale", "0.2", "--laser", "pair", "--angles", "0,10"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    from lprf.manifest import read_manifest
    manifest = read_manifest(tmp_path)
    assert manifest.board == {"cols": 8, "rows": 7, "square_mm": 35.0}
    assert [f.table_angle_deg for f in manifest.frames] == [0.0, 10.0]
    assert all(f.laser_off and f.truth for f in manifest.frames)
    assert not list(tmp_path.glob("*.part"))
