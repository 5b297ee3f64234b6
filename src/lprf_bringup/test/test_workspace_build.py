"""The whole workspace: every Python package builds with plain colcon, and the repository's `lprf` wrapper
runs the command with every package's subcommands."""

import subprocess
from pathlib import Path

import pytest

# Rendered sessions and scans, or subprocesses: make test-fast leaves the module out.
pytestmark = pytest.mark.slow


ROOT = Path(__file__).resolve().parents[3]


def test_python_packages_build_with_plain_colcon(tmp_path):
    """`colcon build` (no symlinks) installs every Python package with its marker and the lprf script."""
    result = subprocess.run(
        [
            "colcon",
            "--log-base",
            str(tmp_path / "log"),
            "build",
            "--base-paths",
            str(ROOT / "src"),
            "--packages-skip",
            "lprf_interfaces",
            "--build-base",
            str(tmp_path / "build"),
            "--install-base",
            str(tmp_path / "install"),
            "--event-handlers",
            "console_direct-",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    install = tmp_path / "install"
    for pkg in (
        "lprf",
        "lprf_sim",
        "lprf_bringup",
        "lprf_camera",
        "lprf_table",
        "lprf_tracker",
        "lprf_calibration",
        "lprf_reconstruction",
        "lprf_inspection",
    ):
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
    listed = {line.split()[0] for line in result.stdout.splitlines() if line.startswith("    ") and line[4] != " "}
    assert (
        result.returncode == 0
        and {"bag", "up", "demo", "calibrate", "reconstruct", "evaluate", "sim", "table"} <= listed
    ), result.stdout
