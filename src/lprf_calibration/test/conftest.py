"""A rendered calibration session shared by the calibration tests (rendered once per test run)."""

import pytest

from lprf.cli import main as lprf_main
from lprf_sim import Rig
from lprf_sim.calibration_set import render_calibration_set


@pytest.fixture(scope="session")
def session(tmp_path_factory):
    """Half-resolution default rig (1296x972), noise and speckle: 20 camera views, 4 laser pairs, 8 angles."""
    out = tmp_path_factory.mktemp("calset")
    rig = Rig().scaled(0.5).with_overrides({"laser.speckle_contrast": 0.3})
    render_calibration_set(rig, out, table_angles=range(0, 360, 45), seed=7, log=lambda m: None)
    return out


@pytest.fixture(scope="session")
def camera_file(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("cam") / "camera.yaml"
    assert lprf_main(["calibrate", "camera", str(session / "camera"), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def charuco_session(tmp_path_factory):
    """The same rig with ChArUco camera and table boards (11 mm markers), camera views partly out of the
    image so the corners reach its edges; 12 camera views, 6 table angles, 2 laser poses (chessboard)."""
    out = tmp_path_factory.mktemp("charuco")
    rig = Rig().scaled(0.5).with_overrides({"laser.speckle_contrast": 0.3})
    render_calibration_set(
        rig,
        out,
        camera_views=12,
        laser_poses_count=2,
        table_angles=range(0, 360, 60),
        seed=3,
        log=lambda m: None,
        charuco_marker=0.011,
    )
    return out
