"""The interfaces import and carry their fields; the bag commands answer bad input with one clear line; the
project environment is what its processes need."""

import os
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


# What OpenBLAS itself says of its threads, in every OpenBLAS library that OpenCV, numpy and scipy load (each
# wheel carries its own; the symbols' prefixes differ by build). None: a library without a known symbol.
BLAS_THREADS_PROBE = """
import ctypes, json
import cv2, numpy, scipy.linalg
counts = {}
for line in open("/proc/self/maps"):
    fields = line.split(None, 5)
    path = fields[5].strip() if len(fields) == 6 else ""
    if "openblas" in path.rsplit("/", 1)[-1].lower() and ".so" in path and path not in counts:
        lib = ctypes.CDLL(path)
        symbols = ("openblas_get_num_threads", "scipy_openblas_get_num_threads", "scipy_openblas_get_num_threads64_")
        found = [getattr(lib, s) for s in symbols if hasattr(lib, s)]
        counts[path] = found[0]() if found else None
print(json.dumps(counts))
"""


def test_the_project_environment_gives_each_process_one_blas_thread_unless_the_user_chose():
    """OpenBLAS starts a thread a core; in the node set's many processes on few cores its threads wait for
    one another on every small matrix, tenfold slower beside busy processes. tools/env.sh sets one thread,
    and keeps a number the user set (which OpenBLAS caps at the cores the process may use). On one core the
    default is one thread anyway, and the first case cannot tell."""
    import json

    blas_variables = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")  # OpenBLAS reads all three
    env = {k: v for k, v in os.environ.items() if k not in blas_variables}
    for chosen, expected in ((None, 1), ("2", min(2, len(os.sched_getaffinity(0))))):
        if chosen:
            env["OPENBLAS_NUM_THREADS"] = chosen
        result = subprocess.run(
            ["bash", "-c", 'source tools/env.sh && python -c "$0"', BLAS_THREADS_PROBE],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 0, result.stderr
        counts = json.loads(result.stdout)
        assert len(counts) >= 3 and set(counts.values()) == {expected}, counts
