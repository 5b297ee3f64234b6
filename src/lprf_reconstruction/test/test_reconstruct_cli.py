"""`lprf reconstruct` and `lprf view` on a rendered 360-degree cube scan, against the true surface."""

import json
import subprocess
import sys

import numpy as np
import pytest

from lprf.cli import main as lprf_main
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.ply import read_ply
from lprf_sim import scene as scenes

# Rendered sessions and scans, or subprocesses: make test-fast leaves the module out.
pytestmark = pytest.mark.slow


YAW, X, Y = 0.3, 0.01, -0.02


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """12 cuts of the thesis cube at 648x486 with noise (no speckle), laser-off/on pairs, and the simulator's
    exact calibration (this tests the reconstruction, not the calibration)."""
    out = tmp_path_factory.mktemp("cube")
    assert (
        lprf_main(
            [
                "sim",
                "render",
                "cube",
                "--out",
                str(out),
                "--angles",
                "0:360:30",
                "--scale",
                "0.25",
                "--place",
                f"{X},{Y},{np.degrees(YAW)}",
                "--laser",
                "pair",
            ]
        )
        == 0
    )
    Calibration.from_sim_truth(json.loads((out / "frame_0000.truth.json").read_text())).write(out / "calib.yaml")
    return out


SCENE = scenes.cube_scene(YAW, X, Y)


def test_reconstructed_scan_lies_on_the_true_surface(scan, tmp_path, capsys):
    out = tmp_path / "scan.ply"
    assert lprf_main(["reconstruct", str(scan), "--calibration", str(scan / "calib.yaml"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "12 cut(s)" in printed and "warning" not in printed
    cloud = read_ply(out)
    points = np.column_stack([cloud["x"], cloud["y"], cloud["z"]])
    assert len(points) > 3000 and set(cloud) == {"x", "y", "z", "intensity", "angle"}
    distance = SCENE.surface_distance(points) * 1000
    assert np.sqrt(np.mean(distance**2)) < 0.1, np.sqrt(np.mean(distance**2))
    assert np.mean(distance > 0.5) < 0.01  # edges and the line's ends
    meta = json.loads(out.with_suffix(".ply.json").read_text())
    assert meta["frame_id"] == "lprf_table" and meta["cuts"] == 12 and meta["points"] == len(points)
    png = tmp_path / "scan.png"
    assert lprf_main(["view", str(out), "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_a_calibrations_warnings_are_repeated_by_the_scan_made_with_it(scan, tmp_path, capsys):
    from lprf_calibration.calibration_file import read_calibration

    calibration = read_calibration(scan / "calib.yaml")
    calibration.lprf["laser_plane"]["warnings"] = ["the laser plane is uncertain: normal +- 0.4 deg"]
    calibration.update("table_axis", {**calibration.lprf["table_axis"], "warnings": []})
    calibration.lprf["joint_refinement"] = {"superseded": "table_axis calibrated again"}
    calibration.write(tmp_path / "warned.yaml")
    out = tmp_path / "scan.ply"
    assert lprf_main(["reconstruct", str(scan), "--calibration", str(tmp_path / "warned.yaml"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "warning: the calibration says laser_plane: the laser plane is uncertain: normal +- 0.4 deg" in printed
    assert "warning: the calibration says joint_refinement: table_axis calibrated again" in printed
    assert printed.count("warning:") == 2


def test_scan_volume_and_table_top_filters(scan, tmp_path):
    out = tmp_path / "cube.ply"
    assert (
        lprf_main(
            [
                "reconstruct",
                str(scan),
                "--calibration",
                str(scan / "calib.yaml"),
                "--out",
                str(out),
                "--volume",
                "90,100",
                "--remove-table",
                "1.0",
            ]
        )
        == 0
    )
    cloud = read_ply(out)
    points = np.column_stack([cloud["x"], cloud["y"], cloud["z"]])
    assert len(points) > 1000
    assert np.all(np.hypot(points[:, 0], points[:, 1]) <= 0.090) and np.all(points[:, 2] > 0.001)
    # What is left is the cube: within 0.5 mm of its faces.
    cube = scenes.Scene([obj for obj in SCENE.objects if obj.name == "cube"])
    assert np.mean(cube.surface_distance(points) < 0.0005) > 0.99


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "lprf.cli", *map(str, args)], capture_output=True, text=True, timeout=120
    )


def test_bad_reconstruction_input(scan, tmp_path):
    out = tmp_path / "scan.ply"
    from lprf_calibration.calibration_file import read_calibration

    camera_only = tmp_path / "camera.yaml"
    full = read_calibration(scan / "calib.yaml")
    Calibration(full.camera, {}).write(camera_only)
    cases = [
        (["reconstruct", scan, "--calibration", camera_only, "--out", out], "laser"),
        (["reconstruct", scan, "--calibration", tmp_path / "none.yaml", "--out", out], "does not exist"),
        (["reconstruct", tmp_path, "--calibration", scan / "calib.yaml", "--out", out], "manifest.yaml"),
        (["reconstruct", scan, "--calibration", scan / "calib.yaml", "--out", out, "--crop"], "calibrated region"),
        (["reconstruct", scan, "--calibration", scan / "calib.yaml", "--out", out, "--window", "4"], "odd"),
        (["reconstruct", scan, "--calibration", scan / "calib.yaml", "--out", out, "--volume", "90"], "RADIUS_MM"),
        (
            [
                "reconstruct",
                scan,
                "--calibration",
                scan / "calib.yaml",
                "--out",
                out,
                "--volume",
                "90,100",
                "--frame",
                "camera",
            ],
            "table frame",
        ),
        (["view", tmp_path / "none.ply", "--out", tmp_path / "x.png"], "cannot be read"),
    ]
    for args, words in cases:
        result = run(*args)
        assert result.returncode == 2 and words in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert not out.exists()


def test_angles_out_of_order_warn_and_missing_angles_are_refused(scan, tmp_path):
    import shutil

    import yaml

    folder = tmp_path / "shuffled"
    shutil.copytree(scan, folder)
    manifest = yaml.safe_load((folder / "manifest.yaml").read_text())
    manifest["frames"] = manifest["frames"][::-1]
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    result = run("reconstruct", folder, "--calibration", folder / "calib.yaml", "--out", tmp_path / "s.ply")
    # Each cut keeps its own angle: the scan is still right.
    assert result.returncode == 0 and "not in increasing order" in result.stdout, result.stderr
    cloud = read_ply(tmp_path / "s.ply")
    distance = SCENE.surface_distance(np.column_stack([cloud["x"], cloud["y"], cloud["z"]])) * 1000
    assert np.sqrt(np.mean(distance**2)) < 0.1
    del manifest["frames"][3]["table_angle_deg"]
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    result = run("reconstruct", folder, "--calibration", folder / "calib.yaml", "--out", tmp_path / "t.ply")
    assert result.returncode == 2 and "no table_angle_deg" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "t.ply").exists()
    # The camera frame needs no angles.
    result = run(
        "reconstruct", folder, "--calibration", folder / "calib.yaml", "--out", tmp_path / "c.ply", "--frame", "camera"
    )
    assert result.returncode == 0, result.stderr
