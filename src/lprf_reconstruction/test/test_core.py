"""Triangulation and the table frame against the virtual LPRF's ground truth (its true line points, its
cube's pose at each angle), and the rotation's properties."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from lprf import geometry as geo
from lprf.camera_model import CameraModel
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import (
    Model,
    ReconstructionError,
    check_image_size,
    table_to_camera,
    to_table,
    triangulate,
)
from lprf_sim import Renderer, Rig, scene as scenes


def truth_calibration(truth) -> Calibration:
    """The simulator's exact model (this tests the reconstruction, not the calibration)."""
    return Calibration.from_sim_truth(truth)


@pytest.fixture(scope="module")
def cube_frames():
    rig = Rig().scaled(0.25).with_overrides({"axis.tilt_x_deg": 1.5, "axis.offset_y": 0.01, "laser.tilt_deg": 2.0})
    renderer = Renderer(rig)
    scene = scenes.cube_scene(yaw=0.3, x=0.01, y=-0.02)
    return [(angle, renderer.render(scene, angle, noise=False).truth) for angle in np.radians([0, 50, 130, 250])]


@pytest.mark.slow
def test_triangulated_true_line_points_are_the_true_surface_points(cube_frames):
    for _, truth in cube_frames:
        model = Model.from_calibration(truth_calibration(truth))
        line = truth["line"]
        points = triangulate(model, line["u"], line["v"])
        assert np.max(np.linalg.norm(points - np.array(line["xyz"]), axis=1)) < 1e-7


def test_cuts_in_the_table_frame_are_the_object_at_angle_zero(cube_frames):
    """A point seen at table angle theta lands where that point of the cube is at angle 0 (table frame)."""
    camera_from_table = np.array(cube_frames[0][1]["camera_from_table"])
    pose_at_zero = np.array(cube_frames[0][1]["objects"]["cube"])
    for angle, truth in cube_frames:
        model = Model.from_calibration(truth_calibration(truth))
        xyz = np.array(truth["line"]["xyz"])
        pose = np.array(truth["objects"]["cube"])
        in_object = np.linalg.inv(pose) @ np.column_stack([xyz, np.ones(len(xyz))]).T
        expected = (np.linalg.inv(camera_from_table) @ pose_at_zero @ in_object).T[:, :3]
        assert np.max(np.linalg.norm(to_table(model, xyz, angle) - expected, axis=1)) < 1e-9


def test_board_thickness_moves_the_origin_down_the_axis(cube_frames):
    truth = cube_frames[0][1]
    xyz = np.array(truth["line"]["xyz"])
    plain = to_table(Model.from_calibration(truth_calibration(truth)), xyz, 0.0)
    thick = to_table(Model.from_calibration(truth_calibration(truth), board_thickness_mm=3.0), xyz, 0.0)
    assert np.allclose(thick[:, 2] - plain[:, 2], 0.003) and np.allclose(thick[:, :2], plain[:, :2])


@settings(max_examples=50, deadline=None)
@given(
    rvec=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    theta=st.floats(-6.3, 6.3),
    seed=st.integers(0, 1000),
)
def test_turning_a_cut_with_the_table_and_back_is_the_identity(rvec, theta, seed):
    import cv2

    rng = np.random.default_rng(seed)
    r = cv2.Rodrigues(np.array(rvec))[0]
    direction, x = r[:, 2], r[:, 0]
    model = Model(
        CameraModel(10, 10, np.eye(3), np.zeros(5)),
        np.array([1.0, 0, 0]),
        -0.1,
        rng.normal(0, 0.2, 3),
        direction,
        np.stack([x, np.cross(direction, x), direction]),
    )
    points = rng.normal(0, 0.1, (20, 3))
    rotation, shift = geo.axis_rotation(direction, model.axis_point, theta)
    assert np.allclose(to_table(model, points @ rotation.T + shift, theta), to_table(model, points, 0.0), atol=1e-9)


def test_bad_input_is_refused_with_the_reason(cube_frames):
    truth = cube_frames[0][1]
    calibration = truth_calibration(truth)
    model = Model.from_calibration(calibration)
    with pytest.raises(ReconstructionError, match="calibration made at 648x486"):
        check_image_size(model, 1296, 972)
    no_plane = Calibration(calibration.camera, {})
    with pytest.raises(ReconstructionError, match="laser step"):
        Model.from_calibration(no_plane)
    camera_only = Calibration(calibration.camera, {"laser_plane": calibration.lprf["laser_plane"]})
    with pytest.raises(ReconstructionError, match="table step"):
        to_table(Model.from_calibration(camera_only), np.zeros((1, 3)), 0.0)
    with pytest.raises(ReconstructionError, match="thickness"):
        Model.from_calibration(calibration, board_thickness_mm=-1)


def test_table_to_camera_undoes_to_table_at_angle_zero(cube_frames):
    _, truth = cube_frames[0]
    model = Model.from_calibration(truth_calibration(truth))
    points = np.random.default_rng(2).normal(0, 0.1, (50, 3)) + [0, 0, 0.6]
    assert np.allclose(table_to_camera(model, to_table(model, points, 0.0)), points, atol=1e-12)
