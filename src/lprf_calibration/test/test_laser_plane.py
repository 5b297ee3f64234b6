"""The robust laser-plane fit on points with a known plane: gross errors of a few per cent of the points
(tens of millimetres off, as a wrong peak gives) must neither pull the plane nor go unreported."""

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from lprf import geometry as geo
from lprf.geometry import fit_plane_weighted
from lprf_calibration.board import CalibrationError
from lprf_calibration.laser_plane import (
    BAND_DETECTION_SIGMAS,
    FULL_SCALE_DN,
    LaserPlaneCalibration,
    _check_plane,
    _residual_split,
    _undetermined_advice,
    plane_std_mm,
    robust_plane,
    too_faint,
)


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


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), fraction=st.floats(0.0, 0.08), tilt=st.floats(-60, 60))
def test_gross_errors_are_rejected_and_do_not_pull_the_plane(seed, fraction, tilt):
    rng = np.random.default_rng(seed)
    normal = np.array([np.sin(np.radians(tilt)), 0.2, np.cos(np.radians(tilt))])
    normal /= np.linalg.norm(normal)
    d = -0.4
    points, pose_of_point, std_px, motion = plane_points(rng, normal, d)
    bad = rng.random(len(points)) < fraction
    points[bad] += (
        rng.uniform(0.025, 0.055, int(bad.sum()))[:, None] * rng.choice([-1, 1], int(bad.sum()))[:, None] * normal
    )
    n, fitted_d, inliers = robust_plane(points, pose_of_point, std_px, motion, 3e-4, rng)
    if n @ normal < 0:
        n, fitted_d = -n, -fitted_d
    assert geo.angle_between_deg(n, normal) < 0.01
    assert abs(fitted_d - d) < 2e-5
    assert not np.any(inliers & bad)  # every gross error is out
    assert np.mean(inliers[~bad]) > 0.98  # and nearly every good point is in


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


@pytest.mark.parametrize(
    "model_deg, total_deg, names",
    [
        (0.80, 0.80, ["camera"]),  # rig_037 of the campaign: the exact camera gives 0.013 deg there
        (0.20, 0.78, ["poses"]),
        (0.70, 0.95, ["camera", "poses"]),  # both out of line: both retaken
        (0.60, 1.00, ["camera", "poses"]),  # the poses' part larger, the camera's alone still over the limit
        (0.40, 0.55, ["camera"]),  # neither over the limit alone: the larger
    ],
)
def test_an_undetermined_plane_names_what_to_retake(model_deg, total_deg, names):
    cal = SimpleNamespace(normal_std_deg=total_deg, jackknife={"from_camera_model": {"normal_deg": model_deg}})
    advice = _undetermined_advice(cal)
    assert ("calibrate the camera better" in advice) == ("camera" in names)
    assert ("take 4 or more poses" in advice) == ("poses" in names)


@pytest.mark.parametrize("scatter_mm, tilt_deg", [(0.8, 0.0), (0.05, 0.6), (0.3, 0.3)])
def test_a_misfit_is_split_into_the_lines_own_scatter_and_the_poses_disagreement(scatter_mm, tilt_deg):
    """Five poses' lines on a plane: each line noisy across the plane by scatter_mm (the tracker), and
    each pose's board turned by tilt_deg about a point of its line (a wrong board pose), which lifts its
    line off the plane along its length."""
    rng = np.random.default_rng(3)
    normal, d = np.array([0.0, 0.0, 1.0]), -0.5
    poses, lifts = {}, []
    for k in range(5):
        direction = np.array([np.cos(k), np.sin(k), 0.0])
        along = np.linspace(-0.05, 0.05, 200)
        lift = np.tan(np.radians(tilt_deg)) * (along - rng.uniform(-0.03, 0.03)) * rng.choice([-1, 1])
        noise = rng.normal(0, scatter_mm / 1000, len(along))
        poses[f"pose{k}"] = along[:, None] * direction + np.array([0, 0, 0.5]) + (lift + noise)[:, None] * normal
        lifts.append(lift)
    scatter, trend = _residual_split(SimpleNamespace(pose_points=poses, normal=normal, d=d, point_std_mm=None))
    true_trend = np.sqrt(np.mean(np.concatenate(lifts) ** 2)) * 1000
    fitted_noise = scatter_mm * np.sqrt(3 / 200)  # what a quadratic fit to 200 noisy points takes up
    assert abs(scatter - scatter_mm) < 0.1 * scatter_mm
    assert abs(trend - true_trend) < 0.1 * true_trend + 2 * fitted_noise, (trend, true_trend)


def test_the_misfit_split_weighs_the_points_as_the_fit_does():
    """Every other point ten times noisier (the faint line on a black square) with its standard deviation
    known: weighted, the split gives the quiet points' scatter and no trend that the noisy ones fake
    (campaign rig_005 at its drawn 0.35 MP: 3.9 mm scatter and 0.56 mm trend unweighted, 0.84 and 0.32 mm weighted)."""
    rng = np.random.default_rng(5)
    normal, poses, std = np.array([0.0, 0.0, 1.0]), {}, []
    for k in range(5):
        along = np.linspace(-0.05, 0.05, 300)
        sigma_mm = np.where(np.arange(300) % 2, 3.0, 0.3)
        line = along[:, None] * np.array([np.cos(k), np.sin(k), 0.0]) + np.array([0, 0, 0.5])
        poses[f"pose{k}"] = line + (rng.normal(0, sigma_mm) / 1000)[:, None] * normal
        std.append(sigma_mm)
    cal = SimpleNamespace(
        pose_points=poses,
        normal=normal,
        d=-0.5,
        point_std_mm=np.concatenate(std),
        pose_of_point=np.repeat(np.arange(5), 300),
    )
    scatter, trend = _residual_split(cal)
    assert abs(scatter - 0.3 * np.sqrt(2)) < 0.05  # the weighted RMS of 0.3 and 3 mm points, weights 1/sigma^2
    assert trend < 0.1
    unweighted, unweighted_trend = _residual_split(
        SimpleNamespace(pose_points=poses, normal=normal, d=-0.5, point_std_mm=None)
    )
    assert unweighted > 2.0 and unweighted_trend > trend


def lines_on_a_plane(scatter_mm, tilt_deg, seed=4):
    """Five poses' lines on the plane z = 0.5 m: each scattered across the plane by scatter_mm (the
    tracker's noise on a wide, speckled line) and lifted off it by its board turned tilt_deg about a point
    of the line (a wrong board pose)."""
    rng = np.random.default_rng(seed)
    normal, poses = np.array([0.0, 0.0, 1.0]), {}
    for k in range(5):
        along = np.linspace(-0.05, 0.05, 200)
        lift = np.tan(np.radians(tilt_deg)) * (along - rng.uniform(-0.03, 0.03)) * rng.choice([-1, 1])
        noise = rng.normal(0, scatter_mm / 1000, len(along))
        line = along[:, None] * np.array([np.cos(k), np.sin(k), 0.0]) + np.array([0, 0, 0.5])
        poses[f"pose{k}"] = line + (lift + noise)[:, None] * normal
    points = np.vstack(list(poses.values()))
    residual_mm = (points @ normal - 0.5) * 1000
    return LaserPlaneCalibration(
        normal, -0.5, float(np.sqrt(np.mean(residual_mm**2))), 0.02, 0.02, points,
        np.repeat(np.arange(5), 200), [], poses, [], [], line_sigma_mm=2.9,
    )  # fmt: skip


LINE_ADVICE, POSES_ADVICE = "the line's centre is found poorly", "the board poses or the camera model are wrong"


@pytest.mark.parametrize(
    "scatter_mm, tilt_deg, refused, advice",
    [
        (0.7, 0.0, None, LINE_ADVICE),  # a wide speckled line's noise, 0.7 mm RMS: warned, the points average it
        (0.2, 0.75, None, POSES_ADVICE),  # 0.52 mm, mostly the poses' 0.48 mm trends: warned, the poses named
        (0.3, 1.1, "poses' lines over 0.5 mm off one plane", POSES_ADVICE),  # 0.7 mm trends: wrong board poses
        (0.75, 0.85, "poses' lines over 0.5 mm off one plane", POSES_ADVICE),  # 0.54 mm trends under more scatter
        (1.3, 0.0, "limit 1.000 mm", LINE_ADVICE),  # millimetres, whatever the line's width
    ],
)
def test_a_fit_over_half_a_millimetre_is_refused_unless_the_lines_own_scatter_explains_it(
    scatter_mm, tilt_deg, refused, advice
):
    cal = lines_on_a_plane(scatter_mm, tilt_deg)
    viewset = SimpleNamespace(board=SimpleNamespace(cols=10, rows=7, square_mm=20.0))
    assert cal.fit_rms_mm > 0.5
    if refused:
        with pytest.raises(CalibrationError, match=refused) as exc:
            _check_plane(cal, viewset, 0, len(cal.points))
        assert advice in str(exc.value)
        return
    _check_plane(cal, viewset, 0, len(cal.points))
    assert any("over 0.5 mm" in w and advice in w for w in cal.warnings), cal.warnings


@pytest.mark.slow
def test_each_kind_of_surface_gets_its_own_shared_noise():
    """Half the points (the black squares') scatter 1 mm off the plane, ten times the 0.1 mm of the others
    (0.02 mm their tracker's figure): each kind's shared sigma is found, and weighted by them the plane is
    nearer the truth than with one figure for all."""
    from lprf_calibration.laser_plane import shared_sigma

    errors = {"per kind": [], "one for all": []}
    for seed in range(20):
        rng = np.random.default_rng(seed)
        normal = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
        points, pose_of_point, std_px, motion = plane_points(rng, normal, -0.4, noise_m=1e-4)
        surface = np.where(rng.random(len(points)) < 0.5, "black", "white")
        black = surface == "black"
        points[black] += rng.normal(0, 1e-3, int(black.sum()))[:, None] * normal
        residual = points @ normal - 0.4
        point_sigma = plane_std_mm(normal, std_px, motion) / 1000.0
        shared = shared_sigma(residual, point_sigma, surface, np.ones(len(points), bool))
        assert 0.8e-3 < np.median(shared[black]) < 1.25e-3 and 0.8e-4 < np.median(shared[~black]) < 1.25e-4
        n, _, _ = robust_plane(points, pose_of_point, std_px, motion, 3e-4, rng, surface)
        alike, _, _ = robust_plane(points, pose_of_point, std_px, motion, 3e-4, rng)
        errors["per kind"].append(
            geo.angle_between_deg(n, normal) if n @ normal > 0 else geo.angle_between_deg(-n, normal)
        )
        errors["one for all"].append(
            geo.angle_between_deg(alike, normal) if alike @ normal > 0 else geo.angle_between_deg(-alike, normal)
        )
    assert np.sqrt(np.mean(np.square(errors["per kind"]))) < 0.7 * np.sqrt(np.mean(np.square(errors["one for all"]))), (
        errors
    )


def test_a_point_clipped_by_the_gain_alone_is_judged_by_its_raw_difference():
    """On a black square the albedo's gain (20) lifts a noise peak of 2.6 sigmas to full scale: that peak is
    no line. A real line clipped by the gain, and a pixel saturated in the laser-on frame, are kept; an
    unclipped point is judged by its peak over the gain."""
    noise = 5.0
    gain = np.array([20.0, 20.0, 20.0, 10.0, 10.0])
    difference = np.array([13.0, 100.0, 3.0, 25.0, 15.0])
    normalised = np.minimum(difference * gain, FULL_SCALE_DN)
    peak = normalised.copy()
    saturated = np.array([False, False, True, False, False])
    faint = too_faint(peak, gain, normalised, difference, saturated, np.full(5, noise))
    assert 13.0 < BAND_DETECTION_SIGMAS * noise < 100.0
    assert faint.tolist() == [True, False, False, False, True]
