"""The thesis's calibration geometry on exact synthetic data: every estimate must come back to the
construction it was made from (hypothesis draws the planes, axes, poses and cameras)."""

import cv2
import numpy as np
from hypothesis import given, settings, strategies as st

from lprf import geometry as geo
from lprf_calibration.table_step import camera_frame_motion

unit = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
    .filter(lambda v: np.linalg.norm(v) > 0.2)
    .map(lambda v: np.array(v) / np.linalg.norm(v))
)


def rotation(rvec):
    return cv2.Rodrigues(np.asarray(rvec, float))[0]


@settings(max_examples=80, deadline=None)
@given(normal=unit, d=st.floats(-1.0, -0.2), seed=st.integers(0, 10_000))
def test_rays_through_projected_plane_points_meet_the_plane_at_those_points(normal, d, seed):
    rng = np.random.default_rng(seed)
    # Points on the plane n.X + d = 0 in front of the camera.
    centre = -d * normal
    e1 = np.cross(normal, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    points = centre + rng.uniform(-0.1, 0.1, (30, 1)) * e1 + rng.uniform(-0.1, 0.1, (30, 1)) * e2
    points = points[points[:, 2] > 0.05]
    if len(points) < 3 or abs(normal[2]) < 0.05:
        return
    k = np.array([[900.0, 0, 320], [0, 905.0, 240], [0, 0, 1]])
    dist = np.array([-0.1, 0.05, 0.001, -0.001, 0.0])
    uv = cv2.projectPoints(points, np.zeros(3), np.zeros(3), k, dist)[0].reshape(-1, 2)
    inside = np.all((uv >= 0) & (uv < [640, 480]), axis=1)  # the distortion model holds over the image
    points, uv = points[inside], uv[inside]
    back = geo.intersect_rays_with_plane(geo.rays(uv, k, dist), normal, d)
    ok = np.isfinite(back[:, 0])
    assert np.allclose(back[ok], points[ok], atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(normal=unit, offset=st.floats(0.1, 2.0), noise=st.floats(0, 1e-3), seed=st.integers(0, 10_000))
def test_fit_plane_recovers_the_plane(normal, offset, noise, seed):
    rng = np.random.default_rng(seed)
    basis = np.linalg.svd(normal[None, :])[2][1:]
    pts = offset * normal + rng.uniform(-0.2, 0.2, (200, 2)) @ basis + rng.normal(0, noise, (200, 1)) * normal
    n, d, _, _ = geo.fit_plane(pts)
    # Five standard deviations of the TLS estimate: noise / (RMS spread * sqrt(N)) for the normal.
    normal_std = noise / (0.4 / np.sqrt(12) * np.sqrt(len(pts)))
    assert geo.angle_between_deg(n, normal) < 1e-6 + 5 * np.degrees(normal_std)
    assert abs(abs(d) - offset) < 1e-9 + 5 * noise / np.sqrt(len(pts))


@settings(max_examples=60, deadline=None)
@given(
    direction=unit,
    px=st.floats(-0.2, 0.2),
    py=st.floats(-0.2, 0.2),
    pz=st.floats(0.4, 1.0),
    board_rvec=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    angles=st.lists(st.floats(-170, 170), min_size=2, max_size=6, unique=True),
    seed=st.integers(0, 1000),
)
def test_axis_from_board_poses_turned_about_it(direction, px, py, pz, board_rvec, angles, seed):
    """Board poses made by turning one pose about a known axis give back that axis and those angles, for one
    pair (the thesis's eigenvector and pseudo-inverse) and for all pairs at once."""
    angles = [0.0] + [a for a in angles if abs(a) > 5]
    if len(angles) < 2:
        return
    point = np.array([px, py, pz])
    r0, t0 = rotation(board_rvec), point + np.array([0.05, -0.03, 0.02])
    poses = []
    for a in angles:
        rot, shift = geo.axis_rotation(direction, point, np.radians(a))
        poses.append((rot @ r0, rot @ t0 + shift))
    motions = [camera_frame_motion(*poses[0], *p) for p in poses[1:]]
    # One pair, in the thesis's board frame: R = R2^-1 R1, t = R2^-1 (t1 - t2).
    r_rel, t_rel = geo.relative_motion(*poses[1], *poses[0])
    a_board = geo.rotation_axis_direction([r_rel])
    y_board = geo.rotation_axis_point([r_rel], [t_rel], a_board)
    a_cam, y_cam = poses[0][0] @ a_board, poses[0][0] @ y_board + poses[0][1]
    assert geo.angle_between_deg(a_cam, direction) < 1e-6
    assert geo.point_line_distance(y_cam, point, direction)[0] < 1e-9
    # All pairs at once in the camera frame.
    a_all = geo.rotation_axis_direction([r for r, _ in motions])
    y_all = geo.rotation_axis_point([r for r, _ in motions], [t for _, t in motions], a_all)
    assert geo.angle_between_deg(a_all, direction) < 1e-6
    assert geo.point_line_distance(y_all, point, direction)[0] < 1e-9
    for (r, _), a in zip(motions, angles[1:]):
        assert abs(np.degrees(geo.rotation_angle_about(r, direction)) - a) < 1e-6


def test_board_plane_is_the_board_face():
    r, t = rotation([0.3, -0.2, 0.1]), np.array([0.01, 0.02, 0.6])
    n, d = geo.board_plane(r, t)
    corners = (r @ np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]).T).T + t
    assert np.allclose(corners @ n + d, 0, atol=1e-12)


def test_circle_fit_through_points_on_a_circle():
    rng = np.random.default_rng(3)
    centre, axis = np.array([0.1, 0.05, 0.6]), np.array([0.0, -0.94, -0.34])
    axis /= np.linalg.norm(axis)
    e1 = np.cross(axis, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    t = rng.uniform(0, 2 * np.pi, 12)
    pts = centre + 0.09 * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)
    c, n, radius, rms = geo.fit_circle_3d(pts)
    assert np.allclose(c, centre, atol=1e-9) and abs(radius - 0.09) < 1e-9 and rms < 1e-9
    assert geo.angle_between_deg(n, axis) < 1e-6
