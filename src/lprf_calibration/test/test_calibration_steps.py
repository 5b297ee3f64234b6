"""The three calibration steps and `lprf calibrate` on a rendered calibration session, against the
virtual LPRF's ground truth; and every kind of bad input: a clear error, a non-zero exit, nothing written."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from lprf import geometry as geo
from lprf.camera_model import CameraModel
from lprf.cli import main as lprf_main
from lprf.fileio import read_image
from lprf_calibration import board, board as boards, board_views, camera_step, laser_plane, table_step
from lprf_calibration.calibration_file import read_calibration
from lprf_sim import Rig
from lprf_sim.calibration_set import render_calibration_set

# Rendered sessions and scans, or subprocesses: make test-fast leaves the module out.
pytestmark = pytest.mark.slow


def truth(folder):
    return json.loads(sorted(folder.glob("*.truth.json"))[0].read_text())


@pytest.fixture(scope="session")
def calibrated(session):
    cam = camera_step.calibrate_camera(board_views.load_views(session / "camera"))
    laser = laser_plane.calibrate_laser_plane(
        board_views.load_views(session / "laser"), cam.camera_matrix, cam.distortion
    )
    axis = table_step.calibrate_table_axis(
        board_views.load_views(session / "table", need_angles=True), cam.camera_matrix, cam.distortion
    )
    return cam, laser, axis


def test_corners_are_found_in_the_canonical_order(session):
    import cv2

    from lprf_calibration.board import Board, find_corners

    for folder in ("camera", "table"):
        for path in sorted((session / folder).glob("*_00[0-3].png")):
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            t = json.loads(path.with_suffix(".truth.json").read_text())["board"]
            detection = find_corners(image, Board(t["cols"], t["rows"], t["square_m"] * 1000))
            if detection is not None:
                corners = detection[0]
                assert np.max(np.linalg.norm(corners - np.array(t["image_points"]), axis=1)) < 0.25, path.name


# A random rig's table views that cv2 misses at their own size: a 13x8 board of 11.8 mm squares lying on the
# table, 8-9 px a square, dim (28 DN) and blurred (1.7 px), seen at 843x474.
SMALL_DIM_BOARD = {
    "width": 1997,
    "height": 1123,
    "camera_distance_m": 0.675,
    "elevation_deg": 34.0,
    "scene_fill": 0.52,
    "focal_length_u": 0.68,
    "k1": -0.084,
    "board_cols": 13,
    "board_rows": 8,
    "square_mm": 11.84,
    "optics_blur_px": 1.66,
    "ambient_dn": 28.0,
    "electrons_per_dn": 16.3,
    "read_noise_dn": 0.65,
    "black_level_dn": 2.7,
}


def test_a_small_dim_board_is_found_at_twice_the_size_and_noise_is_not_a_board():
    """Where the search at the image's own size misses the board, the search at twice the size finds it and
    its corners agree with the truth; grids that the detector returns on noise, or scrambled, are refused."""
    from lprf_sim import Renderer, scene as scenes
    from lprf_sim.random_rigs import BASE_PARAMETERS, build_rig

    drawn = build_rig({**BASE_PARAMETERS, **SMALL_DIM_BOARD}, 400_000, "small_dim_board")
    renderer = Renderer(drawn.rig)
    board = boards.Board(13, 8, 11.84)
    scene = scenes.centred_board_on_table_scene(13, 8, 0.01184, drawn.rig.table_radius)
    for degrees in (0, 90, 180):
        frame = renderer.render(scene, table_angle=np.radians(degrees), laser_on=False, seed=degrees)
        gray = boards.to_gray(frame.image)
        assert boards._search_chessboard(gray, board.inner, boards.detection_scale(gray)) is None  # the hard case
        corners, ids = boards.find_corners(frame.image, board)
        true_corners = np.array(frame.truth["board"]["image_points"])[ids]
        assert np.sqrt(np.mean(np.sum((corners - true_corners) ** 2, axis=1))) < 1.5, degrees
        assert boards._squares_alternate(gray, true_corners, board) and boards._grid_is_regular(true_corners, board)
        noise = np.random.default_rng(degrees).normal(gray.mean(), 3.0, gray.shape).clip(0, 255).astype(np.uint8)
        assert not boards._squares_alternate(noise, true_corners, board)
        scrambled = true_corners[np.random.default_rng(degrees).permutation(len(true_corners))]
        assert not boards._grid_is_regular(scrambled, board)


# Campaign rigs of seed 0 whose boards are dim and noisy (white squares ~16 DN, ~3 DN of noise): rig_104, a
# chessboard, whose views were refused at random by the squares' contrast judged against a pixel's noise and
# whose corners lay 1.5 px from the truth; rig_094, a ChArUco board found in none of its 22 views.
DIM_NOISY_CHESSBOARD = {
    "width": 1495,
    "height": 1246,
    "camera_distance_m": 0.895,
    "elevation_deg": 28.7,
    "scene_fill": 0.585,
    "focal_length_u": 0.223,
    "k1": -0.268,
    "k2_share": -0.030,
    "board_cols": 7,
    "board_rows": 6,
    "square_mm": 39.25,
    "optics_blur_px": 0.90,
    "ambient_dn": 11.5,
    "electrons_per_dn": 66.3,
    "read_noise_dn": 2.67,
    "black_level_dn": 5.8,
}
DIM_CHARUCO = {
    "width": 2048,
    "height": 1152,
    "camera_distance_m": 1.046,
    "elevation_deg": 40.3,
    "scene_fill": 0.485,
    "focal_length_u": 0.838,
    "k1": -0.151,
    "k2_share": 0.132,
    "board_cols": 9,
    "board_rows": 6,
    "square_mm": 32.15,
    "charuco": True,
    "optics_blur_px": 0.70,
    "ambient_dn": 9.9,
    "electrons_per_dn": 8.3,
    "read_noise_dn": 0.50,
    "black_level_dn": 6.5,
}


def _board_views(parameters: dict, name: str, board: boards.Board, angles=(0, 120, 240)):
    """Laser-off frames of the board lying on the table of a drawn rig, at three table angles."""
    from lprf_sim import Renderer, scene as scenes
    from lprf_sim.random_rigs import BASE_PARAMETERS, build_rig

    drawn = build_rig({**BASE_PARAMETERS, **parameters}, 400_000, name)
    renderer = Renderer(drawn.rig)
    marker = board.marker_mm / 1000.0
    scene = scenes.centred_board_on_table_scene(
        board.cols, board.rows, board.square_mm / 1000.0, drawn.rig.table_radius, marker
    )
    return [renderer.render(scene, table_angle=np.radians(a), laser_on=False, seed=a) for a in angles]


def test_a_dim_noisy_chessboard_is_found_in_every_view_and_its_corners_are_refined_denoised():
    board = boards.Board(7, 6, 39.25)
    for frame in _board_views(DIM_NOISY_CHESSBOARD, "dim_noisy_chessboard", board):
        found = boards.find_corners(frame.image, board)
        assert found is not None
        corners, ids = found
        true_corners = np.array(frame.truth["board"]["image_points"])[ids]
        error = np.sqrt(np.mean(np.sum((corners - true_corners) ** 2, axis=1)))
        # The same search's corners refined on the noisy image itself, against the truth.
        gray = boards.to_gray(frame.image)
        coarse = boards._search_chessboard(gray, board.inner, boards.detection_scale(gray))
        unblurred = boards._canonical(gray, boards._subpixel_by_spacing(gray, coarse, board), board)
        unblurred_error = np.sqrt(np.mean(np.sum((unblurred - true_corners) ** 2, axis=1)))
        assert error < 0.7 and error < 0.6 * unblurred_error, (error, unblurred_error)


def test_a_dim_charuco_board_is_found_at_full_contrast():
    import cv2

    board = boards.Board(9, 6, 32.15, "charuco", 0.75 * 32.15)
    for frame in _board_views(DIM_CHARUCO, "dim_charuco", board):
        _, as_is, _, _ = cv2.aruco.CharucoDetector(board.charuco_board()).detectBoard(boards.to_gray(frame.image))
        assert as_is is None or len(as_is) < boards.MIN_CHARUCO_CORNERS  # the hard case
        found = boards.find_corners(frame.image, board)
        assert found is not None
        corners, ids = found
        true_corners = np.array(frame.truth["board"]["image_points"])[ids]
        assert np.sqrt(np.mean(np.sum((corners - true_corners) ** 2, axis=1))) < 1.5


# A campaign rig (rig_034 of seed 0) whose laser boards, small and lit in a dark scene, neither cv2 detector
# found on the whole image: every laser pose was lost.
DARK_SURROUND_BOARD = {
    "width": 1175,
    "height": 881,
    "camera_distance_m": 1.268,
    "elevation_deg": 63.7,
    "axis_tilt_side_deg": -1.83,
    "look_height_m": 0.054,
    "scene_fill": 0.49,
    "focal_length_u": 0.827,
    "k1": -0.274,
    "k2_share": -0.132,
    "board_cols": 14,
    "board_rows": 5,
    "square_mm": 9.764,
    "laser_azimuth_deg": -18.77,
    "sigma_px": 3.47,
    "optics_blur_px": 1.81,
    "speckle_contrast": 0.32,
    "ambient_dn": 38.4,
    "peak_dn": 311.8,
    "electrons_per_dn": 7.77,
    "read_noise_dn": 0.67,
    "black_level_dn": 2.7,
    "laser_mode": "plain",
    "laser_poses": 2,
    "laser_tilt_range_deg": 39.5,
    "laser_rolls": [15.76, -27.10],
    "laser_crossings": [0.63, 0.08],
    "laser_heights": [1.0, -1.0],
    "seed": 1188625907,
}


def test_a_small_board_in_a_dark_scene_is_found_on_a_crop_with_accurate_corners(tmp_path):
    """Where neither detector finds the board on the whole image, the crop around the bright board does, and
    the sub-pixel window chosen for its blurred 9 px squares puts the corners near the truth (1 px RMS off
    with the window of 0.6 of the spacing alone)."""
    from lprf_sim.random_rigs import BASE_PARAMETERS, build_rig

    drawn = build_rig({**BASE_PARAMETERS, **DARK_SURROUND_BOARD}, 400_000, "dark_surround")
    render_calibration_set(
        drawn.rig, tmp_path, log=lambda m: None, steps=("laser",), **drawn.plan.calibration_set_kwargs()
    )
    board = boards.Board(14, 5, 9.764)
    for off in sorted((tmp_path / "laser").glob("*_off.png")):
        gray = boards.to_gray(read_image(off))
        assert boards._search_chessboard(gray, board.inner, boards.detection_scale(gray)) is None  # the hard case
        corners, ids = boards.find_corners(gray, board)
        truth_points = np.array(
            json.loads(Path(str(off).replace("_off.png", ".truth.json")).read_text())["board"]["image_points"]
        )
        assert np.sqrt(np.mean(np.sum((corners - truth_points[ids]) ** 2, axis=1))) < 0.6, off.name


def test_images_too_small_for_a_board_have_none():
    """A few-pixel image (a malformed frame on the topic) has no board, rather than an OpenCV assertion from
    the search at twice the size."""
    from lprf_calibration.board import Board, find_corners

    rng = np.random.default_rng(0)
    for shape in ((1, 1), (3, 5), (6, 8), (12, 16), (24, 30)):
        assert find_corners(rng.integers(0, 255, shape, dtype=np.uint8), Board(12, 9, 15.0)) is None, shape


def test_a_board_poses_covariance_matches_its_scatter_over_noisy_corners():
    """pose_covariance, from one view's corner residuals, agrees with the scatter of the pose solved again
    over many draws of the corners' noise (0.2 px), on every axis of rotation and translation."""
    import cv2

    from lprf_calibration.board import Board, pose_covariance

    board = Board(9, 7, 20.0)
    k = np.array([[1400.0, 0, 640], [0, 1400.0, 480], [0, 0, 1]])
    dist = np.array([-0.1, 0.02, 0, 0, 0])
    rvec, tvec = np.array([0.3, -0.4, 0.1]), np.array([-0.05, -0.04, 0.6])
    obj = board.object_points()
    clean = cv2.projectPoints(obj, rvec, tvec, k, dist)[0].reshape(-1, 2)
    rng = np.random.default_rng(3)
    poses, covariances = [], []
    for _ in range(300):
        view = board_views.View("v", None, corners=clean + rng.normal(0, 0.2, clean.shape), ids=np.arange(len(obj)))
        board_views.solve_pose(view, board, k, dist)
        poses.append(np.concatenate([cv2.Rodrigues(view.rotation)[0].ravel(), view.translation]))
        covariances.append(pose_covariance(view, board, k, dist))
    scatter = np.var(np.array(poses), axis=0)
    stated = np.mean([np.diag(c) for c in covariances], axis=0)
    assert np.all(np.abs(np.sqrt(stated / scatter) - 1) < 0.15), np.sqrt(stated / scatter)


def test_the_camera_models_covariance_matches_its_scatter_over_noisy_corners():
    """intrinsic_covariance, against 60 calibrations of the same 12 views with fresh corner noise (0.15 px),
    under barrel distortion: its diagonal is OpenCV's; the intrinsics' errors against the truth have the
    Mahalanobis distance of a 9-dimensional normal (mean 9), so the correlations are right too; and what
    intrinsic_spread propagates to a ray near the image corner, where the distortion terms compensate each
    other, matches that ray's scatter."""
    import cv2

    from lprf_calibration.board import Board

    board, size = Board(9, 7, 20.0), (660, 490)
    k_true = np.array([[900.0, 0, 335], [0, 905.0, 240], [0, 0, 1]])
    d_true = np.array([-0.28, 0.12, 0.0008, -0.0005, -0.02])
    rng = np.random.default_rng(5)
    obj = board.object_points()
    clean = []
    while len(clean) < 12:  # the board tilted up to 35 deg, anywhere in the image, wholly in view
        rvec = np.radians(rng.uniform(-35, 35, 3)) * np.array([1, 1, 0.3])
        tvec = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.09, 0.09), rng.uniform(0.35, 0.6)])
        uv = cv2.projectPoints(obj, rvec, tvec - cv2.Rodrigues(rvec)[0] @ obj.mean(0), k_true, d_true)[0].reshape(-1, 2)
        if (uv.min(0) > 5).all() and (uv < np.array(size) - 5).all():
            clean.append(uv)

    def corner_ray(k, dist):
        return geo.rays(np.array([[15.0, 12.0]]), k, dist)[0][:2]

    distances, rays, spreads = [], [], []
    for _ in range(60):
        views = [
            board_views.View(f"v{i}", None, corners=uv + rng.normal(0, 0.15, uv.shape), ids=np.arange(len(obj)))
            for i, uv in enumerate(clean)
        ]
        fit = cv2.calibrateCameraExtended(
            [obj.astype(np.float32)] * len(views),
            [v.corners.astype(np.float32) for v in views],
            size,
            None,
            None,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
        )
        k, dist, opencv_std = fit[1], fit[2].ravel()[:5], fit[5].ravel()[:9]
        for view, rvec, tvec in zip(views, fit[3], fit[4]):
            view.rotation, view.translation = cv2.Rodrigues(rvec)[0], tvec.ravel()
        cov = camera_step.intrinsic_covariance(views, board, k, dist)
        assert np.array_equal(cov, cov.T) and np.allclose(np.sqrt(np.diag(cov)), opencv_std, rtol=0.01)
        error = np.concatenate([[k[0, 0] - 900, k[1, 1] - 905, k[0, 2] - 335, k[1, 2] - 240], dist - d_true])
        distances.append(error @ np.linalg.solve(cov, error))
        rays.append(corner_ray(k, dist))
        spreads.append(camera_step.intrinsic_spread(corner_ray, k, dist, cov))
    assert 7.0 < np.mean(distances) < 11.5, np.mean(distances)  # chi-square, 9 degrees: 9 +- 0.55
    ratio = np.mean(spreads, axis=0) / np.std(rays, axis=0)
    assert np.all(np.abs(ratio - 1) < 0.25), ratio


def test_intrinsics_within_the_targets(session, calibrated):
    cam, _, _ = calibrated
    k_true = np.array(truth(session / "camera")["camera"]["camera_matrix"])
    k = cam.camera_matrix
    assert abs(k[0, 0] / k_true[0, 0] - 1) < 0.001 and abs(k[1, 1] / k_true[1, 1] - 1) < 0.001
    assert np.all(np.abs(k[:2, 2] - k_true[:2, 2]) < 1.0)
    assert cam.rms_px < 0.15
    assert len(cam.views) >= 15 and all(0 <= c <= 1 for c in cam.coverage)
    region = cam.region
    assert 0 <= region["rows"][0] < region["rows"][1] <= 972 and region["image_fraction"] > 0.5


def test_an_image_fitting_far_worse_is_left_out_and_named(session, tmp_path):
    """One camera image warped by a 1 px ripple (a bent board, a rolling shutter's wobble: its corners an
    order worse than the others'): left out of the camera model, named with its RMS, and the intrinsics
    stay within the targets."""
    import cv2

    shutil.copytree(session / "camera", tmp_path / "camera")
    path = tmp_path / "camera" / "camera_004.png"
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    y, x = np.mgrid[0 : image.shape[0], 0 : image.shape[1]].astype(np.float32)
    rippled = cv2.remap(image, x + np.sin(2 * np.pi * y / 120.0).astype(np.float32), y, cv2.INTER_CUBIC)
    cv2.imwrite(str(path), rippled)
    cam = camera_step.calibrate_camera(board_views.load_views(tmp_path / "camera"))
    assert "camera_004.png" in cam.left_out and "camera_004.png" not in cam.per_image_px
    assert any("left out" in w and "camera_004.png" in w for w in cam.warnings)
    k_true = np.array(truth(session / "camera")["camera"]["camera_matrix"])
    assert abs(cam.camera_matrix[0, 0] / k_true[0, 0] - 1) < 0.001
    assert np.all(np.abs(cam.camera_matrix[:2, 2] - k_true[:2, 2]) < 1.0)


def test_a_table_angle_far_from_the_boards_turn_is_refused(session, tmp_path, calibrated):
    """One table view's recorded angle 20 deg off (a wrong manifest entry, a slipped board): the axis step
    refuses, naming the view, instead of an axis bent by it."""
    from lprf.manifest import read_manifest
    from lprf_calibration.board import CalibrationError

    cam = calibrated[0]
    shutil.copytree(session / "table", tmp_path / "table")
    manifest = read_manifest(tmp_path / "table")
    manifest.frames[3].table_angle_deg += 20.0
    manifest.write(tmp_path / "table")
    with pytest.raises(
        CalibrationError, match=f"disagrees .* by (1[5-9]|2[0-5])\\.[0-9] deg at {manifest.frames[3].image}"
    ):
        table_step.calibrate_table_axis(
            board_views.load_views(tmp_path / "table", need_angles=True), cam.camera_matrix, cam.distortion
        )


def test_laser_plane_within_the_targets(session, calibrated):
    _, laser, _ = calibrated
    plane = truth(session / "laser")["laser_plane"]
    n_true, d_true = np.array(plane["normal"]), plane["d"]
    assert geo.angle_between_deg(n_true, laser.normal) < 0.05
    # The 5 MP target is 0.1 mm; this half-resolution rig has twice the pixel footprint (the benchmark
    # checks the default rig).
    assert abs(abs(laser.d) - abs(d_true)) * 1000 < 0.2
    assert laser.fit_rms_mm < 0.1 and laser.normal_std_deg < 0.05 and len(laser.pose_points) == 4


def test_table_axis_within_the_targets(session, calibrated):
    _, _, axis = calibrated
    t = truth(session / "table")["table_axis"]
    p_true, a_true = np.array(t["point"]), np.array(t["direction"])
    assert geo.angle_between_deg(a_true, axis.direction) < 0.05
    assert a_true @ axis.direction > 0  # pointing up out of the table, as the truth does
    assert geo.point_line_distance(axis.point, p_true, a_true)[0] * 1000 < 0.2  # (see the laser test)
    assert np.max(np.abs(axis.recovered_deg - axis.commanded_deg)) < 0.05
    assert axis.circle["centre_to_axis_mm"] < 0.2 and axis.residual_mm < 0.1
    # The table frame's x axis (the board's x at table angle 0) is the simulated table's x axis.
    x_true = np.array(truth(session / "table")["camera_from_table"])[:3, 0]
    assert geo.angle_between_deg(x_true, axis.x_axis) < 0.05 and x_true @ axis.x_axis > 0


def test_joint_refinement_within_the_targets_with_consistent_uncertainties(session, calibrated):
    from lprf_calibration.refine import refine

    cam, laser, axis = calibrated
    joint = refine(cam, laser, axis)
    k_true = np.array(truth(session / "camera")["camera"]["camera_matrix"])
    plane = truth(session / "laser")["laser_plane"]
    t = truth(session / "table")["table_axis"]
    p_true, a_true = np.array(t["point"]), np.array(t["direction"])
    k = joint.camera_matrix
    errors = {
        "fx": k[0, 0] - k_true[0, 0],
        "fy": k[1, 1] - k_true[1, 1],
        "cx": k[0, 2] - k_true[0, 2],
        "cy": k[1, 2] - k_true[1, 2],
    }
    assert abs(errors["fx"] / k_true[0, 0]) < 0.001 and abs(errors["fy"] / k_true[1, 1]) < 0.001
    assert abs(errors["cx"]) < 1.0 and abs(errors["cy"]) < 1.0
    assert geo.angle_between_deg(np.array(plane["normal"]), joint.plane_normal) < 0.05
    assert abs(abs(joint.plane_d) - abs(plane["d"])) * 1000 < 0.2  # half resolution: see the laser test
    assert geo.angle_between_deg(a_true, joint.axis_direction) < 0.05
    assert geo.point_line_distance(joint.axis_point, p_true, a_true)[0] * 1000 < 0.2
    assert geo.angle_between_deg(np.array(truth(session / "table")["camera_from_table"])[:3, 0], joint.x_axis) < 0.05
    # The reported standard deviations are honest: the true errors are within four of them.
    for name, err in errors.items():
        assert abs(err) < 4 * joint.std[name] + 1e-6, (name, err, joint.std[name])
    assert joint.rms_corner_px < 0.1 and joint.rms_laser_px < 0.5


def test_the_joint_refinement_reaches_the_truth_from_a_camera_off_by_half_a_percent(session):
    """The intrinsics move as far as all views say: from a camera 0.5 % off in focal length and 3-4 px in its
    principal point (the board poses, plane and axis solved with it, as a weak camera step leaves them), the
    joint refinement comes back to the truth. (With scipy's Huber loss and sparse solver it stalled there.)"""
    import dataclasses

    from lprf_calibration.refine import refine

    camera = camera_step.calibrate_camera(board_views.load_views(session / "camera"))
    k = camera.camera_matrix * np.array([[1.005, 1, 1], [1, 1.005, 1], [1, 1, 1]]) + [
        [0, 0, 4.0],
        [0, 0, -3.0],
        [0, 0, 0],
    ]
    for view in camera.views:
        board_views.solve_pose(view, camera.board, k, camera.distortion)
    camera = dataclasses.replace(camera, camera_matrix=k)
    laser = laser_plane.calibrate_laser_plane(board_views.load_views(session / "laser"), k, camera.distortion)
    table = table_step.calibrate_table_axis(
        board_views.load_views(session / "table", need_angles=True), k, camera.distortion
    )
    joint = refine(camera, laser, table)
    k_true = np.array(truth(session / "camera")["camera"]["camera_matrix"])
    assert joint.kept == "joint" and joint.converged, joint.reason
    assert abs(joint.camera_matrix[0, 0] / k_true[0, 0] - 1) < 0.0005
    assert abs(joint.camera_matrix[1, 1] / k_true[1, 1] - 1) < 0.0005
    assert np.max(np.abs(joint.camera_matrix[:2, 2] - k_true[:2, 2])) < 1.0
    assert geo.angle_between_deg(np.array(truth(session / "laser")["laser_plane"]["normal"]), joint.plane_normal) < 0.05


def test_cli_all_steps_and_the_joint_refinement(session, tmp_path, capsys):
    out = tmp_path / "all.yaml"
    assert (
        lprf_main(
            [
                "calibrate",
                "all",
                str(session / "camera"),
                str(session / "laser"),
                str(session / "table"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "joint refinement" in capsys.readouterr().out
    cal = read_calibration(out, need=("laser_plane", "table_axis"))
    assert set(cal.lprf["joint_refinement"]["std"]) >= {"fx", "plane_normal_deg", "axis_position_mm"}
    assert "stepwise" in cal.lprf["joint_refinement"]
    a_true = np.array(truth(session / "table")["table_axis"]["direction"])
    assert geo.angle_between_deg(a_true, cal.table_axis[1]) < 0.05
    for step in ("camera", "laser", "table"):
        assert (tmp_path / f"all.{step}.png").exists()
    cov = np.array(cal.lprf["camera"]["intrinsic_covariance"])  # the correlations, at the stated sigmas
    stated = np.array(
        [cal.lprf["camera"]["intrinsic_std"][n] for n in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")]
    )
    assert cov.shape == (9, 9) and np.allclose(np.sqrt(np.diag(cov)), stated)
    assert not cal.superseded
    # The laser step again on that file: the joint refinement no longer covers the plane, and says so.
    again = tmp_path / "again.yaml"
    assert (
        lprf_main(["calibrate", "laser", str(session / "laser"), "--calibration", str(out), "--out", str(again)]) == 0
    )
    assert "warning: the joint refinement in" in capsys.readouterr().out
    assert "laser_plane calibrated again" in read_calibration(again).superseded


def test_cli_writes_a_ros_readable_file_and_reports(session, tmp_path, capsys):
    out = tmp_path / "calib.yaml"
    assert lprf_main(["calibrate", "camera", str(session / "camera"), "--out", str(out)]) == 0
    assert lprf_main(["calibrate", "laser", str(session / "laser"), "--calibration", str(out), "--out", str(out)]) == 0
    assert lprf_main(["calibrate", "table", str(session / "table"), "--calibration", str(out), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "reprojection RMS" in text and "fit RMS" in text and "circle check" in text
    camera, _ = CameraModel.read_yaml(out)  # the camera_calibration_parsers part
    assert camera.width == 1296 and camera.distortion_model == "plumb_bob"
    assert set(yaml.safe_load(out.read_text())) >= {
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
        "lprf",
    }
    cal = read_calibration(out, need=("laser_plane", "table_axis"))
    assert cal.laser_plane is not None and cal.table_axis is not None
    assert set(cal.lprf["dates"]) >= {"camera", "laser_plane", "table_axis"} and "calibrated_region" in cal.lprf
    for step in ("camera", "laser", "table"):
        png = out.with_suffix(f".{step}.png")
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def copy_folder(src, dst, frames=None, edit=None):
    shutil.copytree(src, dst)
    manifest = yaml.safe_load((dst / "manifest.yaml").read_text())
    if frames is not None:
        manifest["frames"] = [manifest["frames"][i] for i in frames]
    if edit:
        edit(manifest)
    (dst / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    return dst


def run_cli(args):
    return subprocess.run(
        [sys.executable, "-m", "lprf.cli", *map(str, args)], capture_output=True, text=True, timeout=120
    )


def expect_error(args, out, *words):
    result = run_cli(args)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    for word in words:
        assert word in result.stderr, result.stderr
    assert not out.exists()
    return result.stderr


def test_bad_camera_data(session, tmp_path):
    out = tmp_path / "c.yaml"
    few = copy_folder(session / "camera", tmp_path / "few", frames=[0, 1, 2])
    expect_error(["calibrate", "camera", few, "--out", out], out, "needs at least 6")
    missing = copy_folder(session / "camera", tmp_path / "missing")
    (missing / "camera_004.png").unlink()
    expect_error(["calibrate", "camera", missing, "--out", out], out, "camera_004.png")
    mixed = copy_folder(session / "camera", tmp_path / "mixed")
    shutil.copy(session / "table" / "table_000.png", mixed / "camera_005.png")
    import cv2

    small = cv2.resize(cv2.imread(str(mixed / "camera_005.png")), (640, 480))
    cv2.imwrite(str(mixed / "camera_005.png"), small)
    expect_error(["calibrate", "camera", mixed, "--out", out], out, "640x480", "one camera mode")
    expect_error(["calibrate", "camera", tmp_path / "nowhere", "--out", out], out, "not a folder")
    expect_error(
        ["calibrate", "camera", session / "camera", "--out", out, "--board", "8x7"], out, "COLSxROWSxSQUARE_MM"
    )


def test_views_without_a_board_are_skipped_and_named(session, tmp_path):
    import cv2

    folder = copy_folder(session / "camera", tmp_path / "blank")
    cv2.imwrite(str(folder / "camera_003.png"), np.full((972, 1296), 128, np.uint8))
    cal = camera_step.calibrate_camera(board_views.load_views(folder))
    assert "camera_003.png" in cal.skipped and any("camera_003.png" in w for w in cal.warnings)


def test_coverage_collected_view_by_view_is_that_of_the_whole_folder(session, tmp_path):
    """The calibration node's coverage (CameraCoverage: each stored view measured once, from the corners
    found when it was stored) against the whole folder searched again; a blank view counts for nothing."""
    import cv2

    source = board_views.load_views(session / "camera")
    board, size = source.board, source.image_size
    folder = copy_folder(session / "camera", tmp_path / "growing", frames=[0, 1])
    tally = camera_step.CameraCoverage()
    assert tally.add(folder, board, None, size)[1] == 2  # a folder met first: searched whole
    manifest = yaml.safe_load((folder / "manifest.yaml").read_text())
    every = yaml.safe_load((session / "camera" / "manifest.yaml").read_text())["frames"]
    for k, frame in enumerate(every[2:8], start=2):
        image = read_image(folder / frame["image"])
        if k == 5:  # no board in this one
            image = np.full_like(image, 128)
            cv2.imwrite(str(folder / frame["image"]), image)
        manifest["frames"].append(frame)
        (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
        counted = tally.add(folder, board, boards.find_corners(image, board), size)
    whole = board_views.detect_boards(board_views.load_views(folder, board), [])
    assert counted[1] == len(whole) == 7
    assert counted[0] == pytest.approx(camera_step.coverage(whole, board, size))
    manifest["frames"] = manifest["frames"][:3]  # frames removed behind its back: counted anew
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    assert tally.add(folder, board, None, size)[1] == 3


def test_bad_laser_data(session, camera_file, tmp_path):
    out = tmp_path / "l.yaml"
    one = copy_folder(session / "laser", tmp_path / "one", frames=[0])
    expect_error(["calibrate", "laser", one, "--calibration", camera_file, "--out", out], out, "at least 2")
    same = copy_folder(session / "laser", tmp_path / "same", frames=[1, 1, 1])
    expect_error(["calibrate", "laser", same, "--calibration", camera_file, "--out", out], out, "parallel")
    expect_error(
        ["calibrate", "laser", session / "laser", "--calibration", tmp_path / "none.yaml", "--out", out],
        out,
        "does not exist",
    )


def test_bad_table_data(session, camera_file, tmp_path):
    out = tmp_path / "t.yaml"

    def drop_angle(manifest):
        del manifest["frames"][2]["table_angle_deg"]

    no_angle = copy_folder(session / "table", tmp_path / "noangle", edit=drop_angle)
    expect_error(["calibrate", "table", no_angle, "--calibration", camera_file, "--out", out], out, "table_angle_deg")

    def same_angle(manifest):
        for frame in manifest["frames"]:
            frame["table_angle_deg"] = 10.0

    still = copy_folder(session / "table", tmp_path / "still", frames=[0, 1, 2], edit=same_angle)
    expect_error(["calibrate", "table", still, "--calibration", camera_file, "--out", out], out, "rotate the table")

    def symmetric(manifest):
        manifest["board"] = {"cols": 12, "rows": 8, "square_mm": 15}

    sym = copy_folder(session / "table", tmp_path / "sym", edit=symmetric)
    expect_error(["calibrate", "table", sym, "--calibration", camera_file, "--out", out], out, "180 degrees")
    expect_error(
        ["calibrate", "table", session / "table", "--calibration", camera_file, "--out", out, "--board", "12x9xfoo"],
        out,
        "COLSxROWSxSQUARE_MM",
    )


def test_a_failed_step_leaves_the_existing_file_untouched(session, camera_file, tmp_path):
    target = tmp_path / "calib.yaml"
    shutil.copy(camera_file, target)
    before = target.read_bytes()
    one = copy_folder(session / "laser", tmp_path / "one", frames=[0])
    result = run_cli(["calibrate", "laser", one, "--calibration", target, "--out", target])
    assert result.returncode == 2 and target.read_bytes() == before


def test_charuco_boards_partly_in_view(charuco_session):
    """ChArUco corners are found in views where the board is cut by the image border and agree with the
    truth; the camera and axis steps use such views; the laser step refuses ChArUco with the reason."""
    import cv2

    from lprf_calibration.board import Board, find_corners

    board = Board(12, 9, 15, "charuco", 11)
    errors, partial = [], 0
    for path in sorted((charuco_session / "camera").glob("camera_*.png")):
        t = json.loads(path.with_suffix(".truth.json").read_text())["board"]
        detection = find_corners(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), board)
        if detection is None:
            continue
        corners, ids = detection
        partial += len(ids) < board.corner_count
        errors.append(np.linalg.norm(corners - np.array(t["image_points"])[ids], axis=1))
    errors = np.concatenate(errors)
    assert partial >= 3 and np.sqrt(np.mean(errors**2)) < 0.2 and np.percentile(errors, 99) < 0.6
    cam = camera_step.calibrate_camera(board_views.load_views(charuco_session / "camera"))
    assert cam.coverage[0] == 1.0 and cam.coverage[1] == 1.0
    assert sum(len(v.ids) < board.corner_count for v in cam.views) >= 3  # partial views are used
    k_true = np.array(truth(charuco_session / "camera")["camera"]["camera_matrix"])
    assert abs(cam.camera_matrix[0, 0] / k_true[0, 0] - 1) < 0.001
    axis = table_step.calibrate_table_axis(
        board_views.load_views(charuco_session / "table", need_angles=True), cam.camera_matrix, cam.distortion
    )
    a_true = np.array(truth(charuco_session / "table")["table_axis"]["direction"])
    assert geo.angle_between_deg(a_true, axis.direction) < 0.1
    with pytest.raises(Exception, match="plain chessboard"):
        laser_plane.calibrate_laser_plane(
            board_views.load_views(charuco_session / "table"), cam.camera_matrix, cam.distortion
        )


def test_a_small_piece_of_a_charuco_board_is_found(charuco_session):
    """A view that shows only a piece of the board (as at the image's edge): a 3x3 block of its corners
    with the squares around them is found, at the true positions."""
    import cv2

    from lprf_calibration.board import Board, find_corners

    board = Board(12, 9, 15, "charuco", 11)
    for path in sorted((charuco_session / "camera").glob("camera_*.png")):  # the first view of the whole board
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        truth_px = np.array(json.loads(path.with_suffix(".truth.json").read_text())["board"]["image_points"])
        if np.all((truth_px > 0) & (truth_px < image.shape[::-1])):
            break
    columns = board.inner[0]

    def piece(ids):
        """The image cropped to the corners `ids` and a square around them; the truth moved with it."""
        square_px = np.median(np.linalg.norm(np.diff(truth_px[:columns], axis=0), axis=1))
        low = np.floor(truth_px[ids].min(axis=0) - 1.2 * square_px).astype(int).clip(0)
        high = np.ceil(truth_px[ids].max(axis=0) + 1.2 * square_px).astype(int)
        return np.ascontiguousarray(image[low[1] : high[1], low[0] : high[0]]), truth_px - low

    block = [r * columns + c for r in range(3, 6) for c in range(4, 7)]
    crop, moved = piece(block)
    corners, ids = find_corners(crop, board)
    assert set(block) <= set(ids) and len(ids) < board.corner_count
    assert np.max(np.linalg.norm(corners - moved[ids], axis=1)) < 0.6


def test_board_definitions_are_checked():
    from lprf_calibration.board import Board, CalibrationError

    for kwargs, words in (
        (dict(cols=2, rows=7), "at least 3x3"),
        (dict(square_mm=0), "positive"),
        (dict(pattern="circles"), "chessboard, charuco"),
        (dict(pattern="charuco", marker_mm=40), "smaller than the square"),
        (dict(pattern="charuco", marker_mm=20, dictionary="DICT_NOPE"), "unknown"),
        (dict(cols=30, rows=30, pattern="charuco", marker_mm=20, dictionary="DICT_4X4_50"), "markers"),
    ):
        with pytest.raises(CalibrationError, match=words):
            Board(**{"cols": 8, "rows": 7, "square_mm": 35, **kwargs})
    assert Board.from_dict({"cols": 8, "rows": 7, "square_mm": 35, "pattern": "charuco", "marker_mm": 26}).unambiguous
    with pytest.raises(CalibrationError, match="marker_mm"):
        Board.from_dict({"cols": 8, "rows": 7, "square_mm": 35, "pattern": "charuco"})


def test_colour_laser_frames_use_the_red_channel(session, calibrated, tmp_path):
    """An RGB camera (laser red, some green crosstalk): the laser step traces the red channel of the colour
    PNGs, which OpenCV stores as BGR, and finds the plane as well as from mono frames."""
    cam = calibrated[0]
    rig = Rig().scaled(0.5).with_overrides({"sensor.pixel_format": "rgb8"})
    render_calibration_set(
        rig, tmp_path, camera_views=0, laser_poses_count=3, table_angles=(), seed=11, log=lambda m: None
    )
    views = board_views.load_views(tmp_path / "laser")
    assert views.views[0].image.ndim == 3
    laser = laser_plane.calibrate_laser_plane(views, cam.camera_matrix, cam.distortion)
    plane = truth(tmp_path / "laser")["laser_plane"]
    assert geo.angle_between_deg(np.array(plane["normal"]), laser.normal) < 0.05
    assert abs(abs(laser.d) - abs(plane["d"])) * 1000 < 0.2


def test_a_hand_edited_calibration_is_refused_with_the_reason(camera_file, session, tmp_path):
    data = yaml.safe_load(camera_file.read_text())
    data["lprf"]["laser_plane"] = {"normal": "up", "d_m": -0.3}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    out = tmp_path / "t.yaml"
    expect_error(
        ["calibrate", "table", session / "table", "--calibration", bad, "--out", out], out, "lprf.laser_plane.normal"
    )
    expect_error(
        ["calibrate", "table", session / "table", "--calibration", tmp_path, "--out", out], out, "cannot be read"
    )
    data = yaml.safe_load(camera_file.read_text())
    not_positive = np.diag(np.arange(1.0, 10.0))
    not_positive[0, 1] = not_positive[1, 0] = 10.0  # symmetric, with a negative variance along (1, -1, 0 ...)
    shape, meaning = "intrinsic_covariance needs 9 x 9 finite numbers", "intrinsic_covariance is not a covariance"
    for cov, message in (
        ([[1.0] * 9] * 8, shape),
        ([["x"] * 9] * 9, shape),
        ([[float("nan")] * 9] * 9, shape),
        ("diagonal", shape),
        (not_positive.tolist(), meaning),
        (np.triu(np.ones((9, 9))).tolist(), meaning),
    ):
        data["lprf"]["camera"]["intrinsic_covariance"] = cov
        bad.write_text(yaml.safe_dump(data))
        expect_error(
            ["calibrate", "laser", session / "laser", "--calibration", bad, "--out", out], out, "lprf.camera." + message
        )


def test_in_calibrated_region_against_the_hull_of_the_corners():
    """The region made from corner sets holds exactly the points inside their convex hull, whichever way
    OpenCV orders the hull: checked on a disc's corners against the disc (a point well inside or well
    outside its inscribed polygon)."""
    rng = np.random.default_rng(5)
    theta = rng.uniform(0, 2 * np.pi, 400)
    corners = np.column_stack([320 + 100 * np.cos(theta), 240 + 100 * np.sin(theta)])
    region = camera_step.calibrated_region([corners], (640, 480))
    probes = rng.uniform(0, 640, (5000, 2))
    radius = np.linalg.norm(probes - [320, 240], axis=1)
    inside = camera_step.in_calibrated_region(probes, region)
    assert inside[radius < 98].all() and not inside[radius > 100.01].any()
    assert camera_step.in_calibrated_region(np.array([[320.0, 240.0]]), {"hull": region["hull"][::-1]}).all()
    with pytest.raises(board.CalibrationError, match="fewer than 3"):
        camera_step.in_calibrated_region(probes, {"hull": [[0, 0], [1, 1]]})


def test_with_laser_plane_scales_and_tilts_a_copy():
    from lprf_calibration.calibration_file import Calibration

    n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    camera = CameraModel(640, 480, np.diag([500.0, 500.0, 1.0]), np.zeros(5))
    original = Calibration(camera, {"laser_plane": {"normal": n.tolist(), "d_m": -0.25}})
    changed = original.with_laser_plane(scale=1.005, tilt_deg=0.2)
    new_n, new_d = changed.laser_plane
    assert new_d == pytest.approx(-0.25 * 1.005) and np.linalg.norm(new_n) == pytest.approx(1.0)
    assert geo.angle_between_deg(n, new_n) == pytest.approx(0.2, abs=1e-9)
    assert original.laser_plane[1] == -0.25 and np.allclose(original.laser_plane[0], n)


def test_the_camera_fit_converges_under_strong_barrel():
    """The strong_barrel preset's lens (k1 -0.5) with half the views touching the image's edges: corners
    projected by the simulator's camera model with 0.05 px of noise. OpenCV's solver, started once from
    its distortion-free guess, stopped 3-16 % off in fx (stating 0.5-1.4 %) on four of these six sessions;
    started again from its own result it reaches the noise, and the truth within its stated sigma."""
    from types import SimpleNamespace

    import cv2

    from lprf_calibration.board import Board
    from lprf_sim import Renderer, scene as scenes
    from lprf_sim.calibration_set import session_poses
    from lprf_sim.random_rigs import preset

    drawn = preset("strong_barrel", 400_000, 12)
    plan, renderer = drawn.plan.calibration_set_kwargs(), Renderer(drawn.rig)
    camera = renderer.camera
    k_true, dist_true = np.array(camera.matrix), np.array(camera.distortion, float)
    cols, rows, square = plan["board"]
    board = Board(int(cols), int(rows), square * 1000)
    size = (camera.width, camera.height)
    for seed in range(6):
        rng = np.random.default_rng(seed)
        poses, _ = session_poses(
            renderer,
            scenes.BoardSpec("board", int(cols), int(rows), float(square)),
            32,
            2,
            rng,
            False,
            plan["camera_distance"],
            None,
            plan["camera_max_tilt_deg"],
            20.0,
            plan["laser_plan"],
            0.5,
        )
        views = []
        for pose in poses:
            corners = cv2.projectPoints(
                board.object_points(), cv2.Rodrigues(pose[:3, :3])[0], pose[:3, 3], k_true, dist_true
            )[0].reshape(-1, 2)
            if np.all((corners > 0) & (corners < np.array(size) - 1)):  # a chessboard is found whole
                views.append(
                    SimpleNamespace(
                        ids=np.arange(board.corner_count), corners=corners + rng.normal(0, 0.05, corners.shape)
                    )
                )
        rms, k, dist, rvecs, tvecs, _ = camera_step._opencv_calibration(
            views, SimpleNamespace(board=board, image_size=size)
        )
        for view, rvec, tvec in zip(views, rvecs, tvecs):
            view.rotation, view.translation = cv2.Rodrigues(rvec)[0], tvec.ravel()
        std = np.sqrt(np.diag(camera_step.intrinsic_covariance(views, board, k, dist.ravel()[:5])))
        fx_error = k[0, 0] - k_true[0, 0]
        assert rms < 0.08 and abs(fx_error) < 3 * std[0] and abs(fx_error) / k_true[0, 0] < 0.0015, (
            seed,
            rms,
            fx_error / k_true[0, 0],
            std[0] / k_true[0, 0],
        )
