"""The robust laser-plane fit on points with a known plane: gross errors of a few per cent of the points
(tens of millimetres off, as a wrong peak gives) must neither pull the plane nor go unreported."""
import numpy as np
from hypothesis import given, settings, strategies as st

from lprf_calibration import geometry as geo
from lprf_calibration.laser_plane import fit_plane_weighted, plane_std_mm, robust_plane


def plane_points(rng, normal, d, poses=4, per_pose=150, noise_m=2e-5):
    """Lines on the plane n . X + d = 0, one per pose, in different directions, about 0.4 m from the origin."""
    e1, e2 = geo.perpendicular_basis(normal)
    centre = -d * normal
    points, pose_of_point = [], []
    for k in range(poses):
        angle = np.pi * k / poses + rng.uniform(0, 0.3)
        direction = np.cos(angle) * e1 + np.sin(angle) * e2
        offset = rng.uniform(-0.03, 0.03) * (np.cos(angle + 1.5) * e1 + np.sin(angle + 1.5) * e2)
        s = rng.uniform(-0.06, 0.06, per_pose)
        points.append(centre + offset + s[:, None] * direction + rng.normal(0, noise_m, per_pose)[:, None] * normal)
        pose_of_point += [k] * per_pose
    points = np.vstack(points)
    # Each point moves 0.2 mm along the normal per px across the line; 0.1 px of tracking noise.
    motion = np.tile(normal * 2e-4, (len(points), 1))
    return points, np.array(pose_of_point), np.full(len(points), 0.1), motion


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), fraction=st.floats(0.0, 0.08), tilt=st.floats(-60, 60))
def test_gross_errors_are_rejected_and_do_not_pull_the_plane(seed, fraction, tilt):
    rng = np.random.default_rng(seed)
    normal = np.array([np.sin(np.radians(tilt)), 0.2, np.cos(np.radians(tilt))])
    normal /= np.linalg.norm(normal)
    d = -0.4
    points, pose_of_point, std_px, motion = plane_points(rng, normal, d)
    bad = rng.random(len(points)) < fraction
    points[bad] += rng.uniform(0.025, 0.055, int(bad.sum()))[:, None] * rng.choice([-1, 1], int(bad.sum()))[:, None] * normal
    n, fitted_d, inliers = robust_plane(points, pose_of_point, std_px, motion, 3e-4, rng)
    if n @ normal < 0:
        n, fitted_d = -n, -fitted_d
    assert geo.angle_between_deg(n, normal) < 0.01
    assert abs(fitted_d - d) < 2e-5
    assert not np.any(inliers & bad)                  # every gross error is out
    assert np.mean(inliers[~bad]) > 0.98              # and nearly every good point is in


def test_the_plain_fit_is_pulled_by_the_same_errors():
    """The reason for the robust fit: 3 % of points 40 mm off tilt an unweighted TLS plane far past 0.1 deg."""
    rng = np.random.default_rng(1)
    normal = np.array([0.3, 0.2, 0.93])
    normal /= np.linalg.norm(normal)
    points, pose_of_point, std_px, motion = plane_points(rng, normal, -0.4)
    bad = np.zeros(len(points), bool)
    bad[pose_of_point == 0] = np.arange(np.sum(pose_of_point == 0)) < 18
    points[bad] += 0.04 * normal
    plain, _ = fit_plane_weighted(points, np.ones(len(points)))
    robust, _, inliers = robust_plane(points, pose_of_point, std_px, motion, 3e-4, rng)
    assert geo.angle_between_deg(plain, normal) > 0.1
    assert geo.angle_between_deg(robust, normal) < 0.01 and not np.any(inliers & bad)


def test_weights_follow_each_points_noise():
    """A point's standard deviation off the plane: its px noise times how far a px moves it along the normal."""
    normal = np.array([0.0, 0.0, 1.0])
    motion = np.array([[1e-4, 0.0, 2e-4], [0.0, 5e-4, 0.0]])
    assert np.allclose(plane_std_mm(normal, np.array([0.1, 0.3]), motion), [0.02, 1e-6], atol=1e-9)
