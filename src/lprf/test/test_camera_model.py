"""The one camera model: its YAML (the camera_calibration_parsers format), CameraInfo and dict forms hold
the same camera, and a broken file is refused with what it lacks."""

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from hypothesis import given, settings, strategies as st
from sensor_msgs.msg import CameraInfo

from lprf.camera_model import CameraModel
from lprf.errors import LprfError

finite = st.floats(-1e3, 1e3, allow_nan=False)
cameras = st.builds(
    lambda w, h, f, cx, cy, d: CameraModel(w, h, [[f, 0, cx], [0, f * 1.01, cy], [0, 0, 1]], d),
    st.integers(8, 8192),
    st.integers(8, 8192),
    st.floats(10.0, 1e5),
    finite,
    finite,
    st.lists(st.floats(-2.0, 2.0), min_size=5, max_size=5),
)


def same(a: CameraModel, b: CameraModel) -> bool:
    return (
        a.size == b.size
        and np.allclose(a.camera_matrix, b.camera_matrix)
        and np.allclose(a.distortion, b.distortion)
        and np.allclose(a.projection_matrix, b.projection_matrix)
        and a.distortion_model == b.distortion_model
    )


@settings(max_examples=40, deadline=None)
@given(cameras)
def test_every_form_holds_the_same_camera(tmp_path_factory, camera):
    path = tmp_path_factory.mktemp("camera") / "camera.yaml"
    camera.write_yaml(path, {"lprf": {"note": 1}})
    back, extra = CameraModel.read_yaml(path)
    assert same(back, camera) and extra == {"lprf": {"note": 1}}
    assert same(CameraModel.from_camera_info(camera.to_camera_info(Time())), camera)
    assert same(CameraModel.from_dict(camera.to_dict()), camera)
    # A monocular camera's P is K with a zero fourth column.
    assert np.array_equal(camera.projection_matrix[:, :3], camera.camera_matrix)
    assert not camera.projection_matrix[:, 3].any()


def test_the_file_is_the_ros_format(tmp_path):
    CameraModel(640, 480, [[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], [0.1, 0, 0, 0, 0]).write_yaml(
        tmp_path / "c.yaml"
    )
    data = yaml.safe_load((tmp_path / "c.yaml").read_text())
    assert data["image_width"] == 640 and data["camera_matrix"] == {
        "rows": 3,
        "cols": 3,
        "data": [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
    }
    assert data["projection_matrix"]["data"][3] == 0.0 and data["distortion_model"] == "plumb_bob"


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.sampled_from(["image_width", "image_height", "camera_matrix", "x"]), st.integers(-3, 3)))
def test_a_broken_file_is_refused_with_what_it_needs(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("camera") / "broken.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(LprfError, match="camera calibration"):
        CameraModel.read_yaml(path)


def test_an_uncalibrated_camera_info_holds_no_model():
    with pytest.raises(LprfError, match="not calibrated"):
        CameraModel.from_camera_info(CameraInfo(width=64, height=48))
    with pytest.raises(LprfError, match="positive"):
        CameraModel(0, 48, np.eye(3), np.zeros(5))


def test_a_files_own_r_and_p_reach_camera_info(tmp_path):
    """A file from ROS's camera_calibration carries a P that is not K | 0: CameraInfo carries it as
    camera_info_manager would, while lprf itself uses K and the distortion."""
    projection = [[490.0, 0, 318, 0], [0, 492.0, 241, 0], [0, 0, 1, 0]]
    rectification = [[1.0, 0, 0], [0, 0.999, -0.01], [0, 0.01, 0.999]]
    k = [[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]
    CameraModel(640, 480, k, [0.1, 0, 0, 0, 0], rectification=rectification, projection=projection).write_yaml(
        tmp_path / "c.yaml"
    )
    info = CameraModel.read_yaml(tmp_path / "c.yaml")[0].to_camera_info(Time())
    assert np.allclose(np.reshape(info.p, (3, 4)), projection) and np.allclose(
        np.reshape(info.r, (3, 3)), rectification
    )
    assert np.allclose(np.reshape(info.k, (3, 3)), k)
