"""The virtual LPRF is the test oracle: its ground truth is checked against independent references
(OpenCV's projection and chessboard detector, the analytic geometry of the scenes, other renders)."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import ndimage

from lprf_sim import PinholeCamera, Renderer, Rig, SimParameterError, scene as scenes


def quiet_rig(scale=0.5, **overrides):
    """Noise-free photometry with no ambient light, so the line alone carries the signal."""
    rig = Rig().scaled(scale).with_overrides({"sensor.ambient_dn": 0, "sensor.black_level_dn": 0, **overrides})
    return rig


def row_centroids(image, truth, half_window=6.0):
    """Brightness-weighted centre of the line in each truth row, over +-half_window sigmas."""
    line = truth["line"]
    out = []
    for u, v, sigma in zip(line["u"], line["v"], line["sigma_px"]):
        half = int(np.ceil(half_window * sigma)) + 1
        lo, hi = max(int(round(u)) - half, 0), min(int(round(u)) + half + 1, image.shape[1])
        seg = image[int(v), lo:hi].astype(np.float64)
        out.append((seg * np.arange(lo, hi)).sum() / seg.sum())
    return np.array(out)


@settings(max_examples=60, deadline=None)
@given(
    fx=st.floats(300, 8000),
    aspect=st.floats(0.9, 1.1),
    k1=st.floats(-0.3, 0.3),
    k2=st.floats(-0.2, 0.2),
    p1=st.floats(-0.005, 0.005),
    p2=st.floats(-0.005, 0.005),
    k3=st.floats(-0.05, 0.05),
    seed=st.integers(0, 1000),
)
def test_projection_matches_opencv(fx, aspect, k1, k2, p1, p2, k3, seed):
    try:
        cam = PinholeCamera(640, 480, fx, fx * aspect, 319.5 + seed % 7, 239.5 - seed % 5, k1, k2, p1, p2, k3)
    except SimParameterError:
        return  # a folding distortion is refused, which is tested on its own
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-0.2, 0.2, 50), rng.uniform(-0.15, 0.15, 50), rng.uniform(0.3, 2.0, 50)])
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.matrix, cam.distortion)
    assert np.max(np.abs(cam.project(pts) - ref[:, 0])) < 1e-6


@settings(max_examples=40, deadline=None)
@given(k1=st.floats(-0.25, 0.25), k2=st.floats(-0.1, 0.1), p=st.floats(-0.003, 0.003))
def test_pixel_rays_invert_projection(k1, k2, p):
    try:
        cam = PinholeCamera(2592, 1944, 5454.5, 5454.5, 1295.5, 971.5, k1, k2, p, -p, 0.0)
    except SimParameterError:
        return
    uv = np.column_stack([np.linspace(0, 2591, 97), np.linspace(1943, 0, 97)])
    assert np.max(np.abs(cam.project(cam.pixel_rays(uv)) - uv)) < 1e-9


def test_default_rig_is_the_thesis_rig():
    rig = Rig()
    cam = rig.camera()
    assert (cam.width, cam.height) == (2592, 1944)
    assert cam.fx == pytest.approx(5454.5, rel=1e-3)
    centre = np.linalg.inv(rig.camera_from_rig())[:3, 3]
    assert np.hypot(*centre[:2]) == pytest.approx(0.630 * np.cos(np.radians(20)), rel=1e-6)
    # Triangulation angle between the optical axis and the laser plane within 25-35 degrees.
    renderer = Renderer(rig)
    angle = np.degrees(np.arcsin(abs(renderer.laser_normal[2])))
    assert 25 <= angle <= 35


@pytest.mark.slow
@pytest.mark.parametrize("scene_name", ["table", "board_laser"])
def test_noise_free_line_centre_matches_truth(scene_name):
    rig = quiet_rig(0.5)
    renderer = Renderer(rig)
    if scene_name == "table":
        scene = scenes.table_scene()
    else:
        pose = scenes.pose_matrix(scenes.rot_y(np.radians(-25)), [-0.1, -0.08, 0.62])
        scene = scenes.board_scene(pose)
    frame = renderer.render(scene, 0.0, noise=False)
    line = frame.truth["line"]
    assert len(line["u"]) > 200
    centres = row_centroids(frame.radiance, frame.truth)
    # Where the line ends (the table's edge, the image border) the lens blur and the pixel rows cut the
    # profile; compare rows at least 4 rows inside a run of consecutive rows.
    v = np.array(line["v"])
    inner = np.array([np.all(np.isin(np.arange(r - 4, r + 5), v)) for r in v])
    # Where the albedo changes inside the window (a square edge of the board), the centre moves, physically
    # so; compare the rows whose window has one albedo, as a laser-off render under ambient light shows.
    albedo = (
        Renderer(rig.with_overrides({"sensor.ambient_dn": 100}))
        .render(scene, 0.0, laser_on=False, noise=False)
        .radiance
    )
    keep = []
    for u, v, sigma in zip(line["u"], line["v"], line["sigma_px"]):
        half = int(np.ceil(6 * sigma)) + 1
        patch = albedo[max(int(v) - 3, 0) : int(v) + 4, max(int(round(u)) - half, 0) : int(round(u)) + half + 1]
        keep.append(np.ptp(patch) < 0.01 * patch.max())
    keep = np.array(keep) & inner
    assert keep.sum() > 150
    err = centres[keep] - np.array(line["u"])[keep]
    assert np.max(np.abs(err)) < 0.01, np.max(np.abs(err))


def test_truth_points_lie_on_the_laser_plane_and_the_cube():
    renderer = Renderer(quiet_rig(0.25))
    angle = np.radians(33)
    frame = renderer.render(scenes.cube_scene(), angle, noise=False)
    line = frame.truth["line"]
    xyz = np.array(line["xyz"])
    plane = frame.truth["laser_plane"]
    assert np.max(np.abs(xyz @ np.array(plane["normal"]) + plane["d"])) < 1e-9
    # In the cube's own frame every point on the cube lies on the face it was reported on.
    pose = np.array(frame.truth["objects"]["cube"])
    local = (xyz - pose[:3, 3]) @ pose[:3, :3]
    cube = scenes.frustum_cube()
    on_cube = np.array(line["object"]) == "cube"
    assert on_cube.sum() > 50
    faces = np.array(line["face"])[on_cube]
    resid = np.einsum("ij,ij->i", local[on_cube], cube.normals[faces]) - cube.offsets[faces]
    assert np.max(np.abs(resid)) < 1e-9
    assert np.all(local[on_cube] @ cube.normals.T <= cube.offsets + 1e-9)
    # Points on the table lie in the table-top plane through the axis point, normal to the axis.
    on_table = np.array(line["object"]) == "table"
    axis = frame.truth["table_axis"]
    h = (xyz[on_table] - axis["point"]) @ np.array(axis["direction"])
    assert on_table.sum() > 20 and np.max(np.abs(h)) < 1e-9


@pytest.mark.slow
def test_truth_pixels_match_opencv_projection_of_truth_points():
    renderer = Renderer(Rig().scaled(0.15))
    frame = renderer.render(scenes.cloth_scene(), np.radians(10))
    line = frame.truth["line"]
    cam = frame.truth["camera"]
    uv, _ = cv2.projectPoints(
        np.array(line["xyz"]),
        np.zeros(3),
        np.zeros(3),
        np.array(cam["camera_matrix"]),
        np.array(cam["distortion_coefficients"]),
    )
    assert np.max(np.abs(uv[:, 0] - np.column_stack([line["u"], line["v"]]))) < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("tilt", [(0, 0), (20, -25)])
def test_chessboard_corners_found_at_true_positions(tilt):
    renderer = Renderer(Rig().scaled(0.5).with_overrides({"sensor.ambient_dn": 200}))
    rot = scenes.rot_x(np.radians(tilt[0])) @ scenes.rot_y(np.radians(tilt[1]))
    pose = scenes.pose_matrix(rot, np.array([0, 0, 0.65]) - rot @ np.array([0.105, 0.0875, 0]))
    frame = renderer.render(scenes.board_scene(pose), 0.0, laser_on=False, noise=False)
    found, corners = cv2.findChessboardCorners(frame.image, (7, 6))
    assert found
    corners = cv2.cornerSubPix(
        frame.image, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    )[:, 0]
    truth = np.array(frame.truth["board"]["image_points"])
    # OpenCV may start from either end of the board; compare with the nearer ordering.
    err = min(np.max(np.linalg.norm(corners - truth, axis=1)), np.max(np.linalg.norm(corners[::-1] - truth, axis=1)))
    assert err < 0.1, err


def test_table_rotation_equals_turning_the_object():
    """An independent render of the same geometry: the cube turned by the table, or placed turned."""
    renderer = Renderer(quiet_rig(0.25))
    a = renderer.render(scenes.cube_scene(yaw=0.0), np.radians(40), noise=False)
    b = renderer.render(scenes.cube_scene(yaw=np.radians(40)), 0.0, noise=False)
    assert np.max(np.abs(a.radiance - b.radiance)) < 1e-6
    assert np.allclose(a.truth["line"]["u"], b.truth["line"]["u"], atol=1e-9)


def test_supersampling_converges():
    """Pixel integration: finer sampling of each pixel changes the line centre by far less than 0.01 px."""
    centres = []
    for ss in (4, 8):
        renderer = Renderer(quiet_rig(0.25, **{"sensor.supersampling": ss}))
        frame = renderer.render(scenes.table_scene(), 0.0, noise=False)
        centres.append(row_centroids(frame.radiance, frame.truth))
    assert np.max(np.abs(centres[0] - centres[1])) < 0.005


@pytest.mark.slow
def test_noise_speckle_saturation_and_formats():
    rig = Rig().scaled(0.25).with_overrides({"laser.peak_dn": 400, "laser.speckle_contrast": 0.8})
    frame = Renderer(rig).render(scenes.table_scene(), 0.0, seed=3)
    assert frame.image.dtype == np.uint8 and frame.image.max() == 255  # saturates
    again = Renderer(rig).render(scenes.table_scene(), 0.0, seed=3)
    assert np.array_equal(frame.image, again.image)  # seeded: reproducible
    other = Renderer(rig).render(scenes.table_scene(), 0.0, seed=4)
    assert not np.array_equal(frame.image, other.image)
    rgb = Renderer(rig.with_overrides({"sensor.pixel_format": "rgb8"})).render(scenes.table_scene(), 0.0)
    assert rgb.image.shape == (486, 648, 3)
    line = rgb.truth["line"]
    r = rgb.image[np.array(line["v"], int), np.rint(line["u"]).astype(int)].astype(int)
    assert np.mean(r[:, 0]) > np.mean(r[:, 1]) + 20  # the laser is red
    bayer = Renderer(rig.with_overrides({"sensor.pixel_format": "bayer_rggb8"})).render(scenes.table_scene(), 0.0)
    assert bayer.image.shape == (486, 648)


@pytest.mark.slow
def test_other_geometry_any_rig():
    """Another LPRF: a small camera close to the object, tilted axis, laser from the other side."""
    rig = Rig(width=1280, height=960, focal_length_mm=6.0, pixel_pitch_um=3.75, k1=0.02, k2=0.0).with_overrides(
        {
            "camera_placement.distance": 0.35,
            "laser.azimuth_deg": -28,
            "axis.tilt_x_deg": 1.5,
            "axis.offset_y": 0.01,
            "table_radius": 0.1,
        }
    )
    frame = Renderer(rig).render(scenes.ballbar_scene(distance=0.06, radius=0.01, table_radius=0.1), 0.5)
    xyz = np.array(frame.truth["line"]["xyz"])
    pose = frame.truth["objects"]
    on_a = np.array(frame.truth["line"]["object"]) == "ball_a"
    centre = np.array(pose["ball_a"])[:3, 3] + np.array(pose["ball_a"])[:3, :3] @ np.array([-0.03, 0, 0.06])
    if on_a.any():
        assert np.allclose(np.linalg.norm(xyz[on_a] - centre, axis=1), 0.01, atol=1e-9)
    assert len(xyz) > 50


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"focal_length_mm": -12}, "focal length"),
        ({"laser.azimuth_deg": 0}, "camera centre"),
        ({"laser.sigma": 0}, "sheet width"),
        ({"sensor.pixel_format": "yuv"}, "pixel_format"),
        ({"k1": -3.0}, "folds"),
    ],
)
def test_bad_parameters_are_refused(overrides, message):
    with pytest.raises(SimParameterError, match=message):
        Renderer(Rig().with_overrides(overrides))


def test_unknown_parameter_and_object_outside_view():
    with pytest.raises(SimParameterError, match="unknown parameter"):
        Rig().with_overrides({"laser.wavelength": 650})
    with pytest.raises(SimParameterError, match="outside the camera's view"):
        Renderer(Rig().scaled(0.1)).render(scenes.cube_scene(x=2.0), 0.0)


def test_axis_pose_in_truth_follows_the_rig():
    """The axis reported in the truth is where the rendered table turns: table points at two angles are
    the same points rotated about that axis (Rodrigues, independent of the renderer's frames)."""
    rig = (
        Rig()
        .scaled(0.1)
        .with_overrides(
            {"axis.offset_x": 0.02, "axis.offset_y": -0.015, "axis.tilt_x_deg": 2.0, "axis.tilt_y_deg": -1.0}
        )
    )
    renderer = Renderer(rig)
    a, b = (renderer.render(scenes.cube_scene(), ang, noise=False).truth for ang in (0.0, 0.7))
    point, direction = np.array(a["table_axis"]["point"]), np.array(a["table_axis"]["direction"])
    pose_a, pose_b = np.array(a["objects"]["cube"]), np.array(b["objects"]["cube"])
    corner = np.array([0.075, 0.075, 0.05, 1.0])
    pa, pb = (pose_a @ corner)[:3], (pose_b @ corner)[:3]
    rotated = scenes.rodrigues(direction, 0.7) @ (pa - point) + point
    assert np.allclose(rotated, pb, atol=1e-12)
    assert np.degrees(np.arccos(direction @ np.array(Renderer(Rig().scaled(0.1)).axis_in_camera[1]))) == pytest.approx(
        np.degrees(np.arccos(np.cos(np.radians(2.0)) * np.cos(np.radians(1.0)))), abs=1e-9
    )


def test_edge_clearance_is_the_distance_to_the_table_rim():
    """The truth's edge_clearance_px: for the table scene, the distance from the line point to where the
    table's projected rim (or the image border) is, checked against the rim found in a laser-off render."""
    rig = quiet_rig(0.25)
    renderer = Renderer(rig.with_overrides({"sensor.ambient_dn": 100}))
    scene = scenes.table_scene()
    line = renderer.render(scene, 0.0, noise=False).truth["line"]
    lit = renderer.render(scene, 0.0, laser_on=False, noise=False).radiance > 50
    rim = np.argwhere(lit ^ ndimage.binary_erosion(lit, border_value=0))
    for u, v, clearance in zip(line["u"], line["v"], line["edge_clearance_px"]):
        nearest = np.min(np.hypot(rim[:, 1] - u, rim[:, 0] - v))
        assert abs(clearance - nearest) < 1.5, (u, v, clearance, nearest)
    assert min(line["edge_clearance_px"]) < 3 < max(line["edge_clearance_px"])
