"""The calibration on rigs unlike the default (the random-rig campaign's named hard cases, fixed seeds,
rendered small), against the simulator's truth: every estimate lies within a few of its own stated
standard deviations, and every goal it misses is flagged by a warning of that step (a silent wrong
answer is the defect these tests exist to catch)."""

import json

import numpy as np
import pytest

from lprf import geometry as geo
from lprf_calibration import board_views, camera_step, laser_plane, refine, table_step
from lprf_calibration.board import CalibrationError
from lprf_sim.calibration_set import render_calibration_set
from lprf_sim.random_rigs import preset

# Rendered sessions and scans, or subprocesses: make test-fast leaves the module out.
pytestmark = pytest.mark.slow


MAX_PIXELS = 330_000  # about 640x512: small, so the hard cases render in seconds
HONEST_SIGMAS = 4.0  # a true error beyond this many stated sigmas is a dishonest uncertainty
GOALS = {"normal_deg": 0.1, "distance_mm": 0.1, "axis_deg": 0.05, "axis_mm": 0.1}


@pytest.fixture(scope="module")
def render_preset(tmp_path_factory):
    """Renders a named hard case once per module: name -> its session folder."""
    done = {}

    def render(name):
        if name not in done:
            drawn = preset(name, max_pixels=MAX_PIXELS)
            done[name] = tmp_path_factory.mktemp(name)
            render_calibration_set(drawn.rig, done[name], log=lambda m: None, **drawn.plan.calibration_set_kwargs())
        return done[name]

    return render


@pytest.fixture(params=["diagonal_laser", "wide_line", "speckled_wide_line", "axis_toward_camera"])
def hard_rig(request, render_preset):
    return request.param, render_preset(request.param)


def truth(folder):
    return json.loads(sorted(folder.glob("*.truth.json"))[0].read_text())


def calibrate(out):
    camera = camera_step.calibrate_camera(board_views.load_views(out / "camera"))
    k, dist = camera.camera_matrix, camera.distortion
    laser = laser_plane.calibrate_laser_plane(
        board_views.load_views(out / "laser"), k, dist, intrinsic_cov=camera.intrinsic_cov
    )
    table = table_step.calibrate_table_axis(
        board_views.load_views(out / "table", need_angles=True), k, dist, camera.intrinsic_cov
    )
    return camera, laser, table, refine.refine(camera, laser, table)


def test_estimates_are_within_their_stated_uncertainty_and_misses_are_flagged(hard_rig):
    name, out = hard_rig
    _, laser, table, joint = calibrate(out)
    plane, axis = truth(out / "laser")["laser_plane"], truth(out / "table")["table_axis"]
    n_true, d_true = np.array(plane["normal"]), plane["d"]
    if n_true @ laser.normal < 0:
        n_true, d_true = -n_true, -d_true
    p_true, a_true = np.array(axis["point"]), np.array(axis["direction"])
    errors = {
        "normal_deg": geo.angle_between_deg(n_true, laser.normal),
        "distance_mm": abs(laser.d - d_true) * 1000,
        "axis_deg": geo.angle_between_deg(a_true, table.direction),
        "axis_mm": float(geo.point_line_distance(table.point, p_true, a_true)[0] * 1000),
    }
    stated = {
        "normal_deg": laser.normal_std_deg,
        "distance_mm": laser.distance_std_mm,
        "axis_deg": table.std["direction_deg"],
        "axis_mm": table.std["position_mm"],
    }
    for key, error in errors.items():
        assert error <= HONEST_SIGMAS * stated[key], (name, key, error, stated[key])
    warned = {
        "normal_deg": laser.warnings,
        "distance_mm": laser.warnings,
        "axis_deg": table.warnings,
        "axis_mm": table.warnings,
    }
    for key, error in errors.items():
        if error > GOALS[key]:
            assert any("is uncertain" in w for w in warned[key]), (name, key, error, warned[key])
    # The joint result is kept only when it fits as well as its start, and says so.
    assert joint.kept in ("joint", "stepwise") and joint.reason
    if joint.kept == "joint":
        assert joint.rms_laser_px <= refine.WORSE_BY * joint.start_rms_laser_px
        assert joint.rms_corner_px <= refine.WORSE_BY * joint.start_rms_corner_px


def test_a_diagonal_line_uses_the_black_squares_and_keeps_every_pose(render_preset):
    """The line along the board's diagonal crosses squares of one colour only: the laser-off-normalised
    image gives it on the black squares too, so no pose is dropped for lack of white-square points."""
    out = render_preset("diagonal_laser")
    _, laser, _, _ = calibrate(out)
    assert len(laser.pose_points) == 4, laser.warnings
    # Most of the line lies on black squares: a test for faint points that dropped good ones shows here.
    assert sum(p["surfaces"].get("black", 0) for p in laser.poses) > 230
    # At 640x512 the camera model leaves this plane uncertain by about 0.14 deg (stated, and warned).
    error = geo.angle_between_deg(np.array(truth(out / "laser")["laser_plane"]["normal"]), laser.normal)
    assert error <= HONEST_SIGMAS * laser.normal_std_deg
    if error > GOALS["normal_deg"]:
        assert any("is uncertain" in w for w in laser.warnings)


def test_a_small_board_is_refused_or_flagged_with_what_to_do(tmp_path):
    """A 5x4 board of 10 mm squares at the working distance of a 640x512 camera: the laser plane cannot be
    trusted from it, and the step must say so (refuse with the remedy, or warn) instead of a silent plane."""
    drawn = preset("small_board", max_pixels=MAX_PIXELS)
    render_calibration_set(drawn.rig, tmp_path, log=lambda m: None, **drawn.plan.calibration_set_kwargs())
    camera = camera_step.calibrate_camera(board_views.load_views(tmp_path / "camera"))
    assert any("small" in w for w in camera.warnings)
    try:
        laser = laser_plane.calibrate_laser_plane(
            board_views.load_views(tmp_path / "laser"),
            camera.camera_matrix,
            camera.distortion,
            intrinsic_cov=camera.intrinsic_cov,
        )
    except CalibrationError as exc:
        assert "poses" in str(exc) or "board" in str(exc)
        return
    n_true = np.array(truth(tmp_path / "laser")["laser_plane"]["normal"])
    if geo.angle_between_deg(n_true, laser.normal) > GOALS["normal_deg"]:
        assert any("is uncertain" in w for w in laser.warnings)


def test_a_dark_board_is_flagged_with_the_remedy(tmp_path):
    """White squares at 6 DN in the laser-off frames, too dark to divide the board's albedo out: the step
    says so and what to do (light the board, expose longer), and its plane lies within its stated
    uncertainty of the truth (measured on the exact camera, so the figure is the laser step's own)."""
    from lprf_calibration.calibration_file import Calibration
    from lprf_sim.random_rigs import BASE_PARAMETERS, build_rig

    drawn = build_rig({**BASE_PARAMETERS, "ambient_dn": 5.0}, MAX_PIXELS, "dark_board")
    render_calibration_set(
        drawn.rig,
        tmp_path,
        log=lambda m: None,
        **{**drawn.plan.calibration_set_kwargs(), "camera_views": 3, "table_angles": (0.0,)},
    )
    exact = Calibration.from_sim_truth(truth(tmp_path / "laser"))
    try:
        laser = laser_plane.calibrate_laser_plane(
            board_views.load_views(tmp_path / "laser"), exact.camera_matrix, exact.distortion
        )
    except CalibrationError as exc:
        assert "light the board more" in str(exc)
        return
    assert any("light the board more" in w for w in laser.warnings), laser.warnings
    n_true = np.array(truth(tmp_path / "laser")["laser_plane"]["normal"])
    assert geo.angle_between_deg(n_true, laser.normal) <= HONEST_SIGMAS * laser.normal_std_deg


def test_a_faint_line_on_black_squares_is_left_out_not_fitted(render_preset):
    """A faint, speckled line on a brightly lit board: on the black squares the albedo's division lifts the
    noise twentyfold and the line is lost in it. Those rows are left out, with the reason, instead of
    giving points scattered over the search band that made the fit RMS millimetres and the step refuse
    (campaign rig_097). Measured on the exact camera, so the figure is the laser step's own."""
    from lprf_calibration.calibration_file import Calibration

    out = render_preset("faint_line")
    exact = Calibration.from_sim_truth(truth(out / "laser"))
    laser = laser_plane.calibrate_laser_plane(
        board_views.load_views(out / "laser"), exact.camera_matrix, exact.distortion
    )
    assert laser.rejected.get(laser_plane.FAINT_ON_DARK, 0) > 50, laser.rejected
    plane = truth(out / "laser")["laser_plane"]
    n_true, d_true = np.array(plane["normal"]), plane["d"]
    if n_true @ laser.normal < 0:
        n_true, d_true = -n_true, -d_true
    # Every point kept lies within a few of its stated sigmas of the true plane.
    off = np.abs(laser.points @ n_true + d_true) * 1000.0 / laser.point_std_mm
    assert np.percentile(off, 95) < HONEST_SIGMAS, np.percentile(off, 95)
    assert geo.angle_between_deg(n_true, laser.normal) <= HONEST_SIGMAS * laser.normal_std_deg
    assert abs(laser.d - d_true) * 1000 <= HONEST_SIGMAS * laser.distance_std_mm


def test_the_joint_layout_starts_at_the_stepwise_values_and_its_sparsity_misses_no_dependency(render_preset):
    """The start vector unpacks to the step-wise estimates, and every residual that moves when one unknown
    is perturbed is declared to depend on it (an undeclared dependency would give a wrong Jacobian)."""
    from lprf_calibration.joint_model import JointLayout, JointResiduals, jacobian_sparsity

    out = render_preset("diagonal_laser")
    camera, laser, table, _ = calibrate(out)
    free = camera.views + laser.views
    layout = JointLayout(len(free), len(table.views), laser, table)
    x0 = layout.pack(camera, laser, table, free, table.views)
    state = layout.unpack(x0)
    assert np.allclose(state.camera_matrix, camera.camera_matrix) and np.allclose(state.distortion, camera.distortion)
    assert np.allclose(state.plane[0], laser.normal) and state.plane[1] == laser.d
    assert np.allclose(state.axis[0], table.direction) and np.allclose(state.axis[1], table.point)
    assert all(np.allclose(r, v.rotation, atol=1e-9) for (r, _), v in zip(state.poses, free))
    residuals = JointResiduals(
        layout, x0, camera.views, laser.views, table.views, (camera.board, laser.board, table.board)
    )
    pattern = jacobian_sparsity(layout, residuals).toarray() > 0
    base = residuals(x0)
    assert pattern.shape == (len(base), len(x0))
    for j in range(len(x0)):
        step = np.zeros(len(x0))
        step[j] = 1e-6 * max(abs(x0[j]), 1.0)
        moved = np.abs(residuals(x0 + step) - base) > 1e-12
        assert not np.any(moved & ~pattern[:, j]), f"unknown {j}: {np.sum(moved & ~pattern[:, j])} undeclared rows"


def test_the_stated_sigma_after_a_kept_joint_is_never_below_the_stepwise_one():
    """The joint covariance alone understated its errors on random rigs: the file states the larger."""
    stepwise = {
        "intrinsic_std": {"fx": 2.0, "cx": 0.1},
        "laser_plane": {"normal_std_deg": 0.05, "distance_std_mm": 0.2},
        "table_axis": {"std": {"direction_deg": 0.01, "position_mm": 0.3}},
    }
    joint = {
        "fx": 1.0,
        "cx": 0.4,
        "plane_normal_deg": 0.02,
        "plane_d_mm": 0.5,
        "axis_direction_deg": 0.03,
        "axis_position_mm": 0.1,
    }
    assert refine.stated_std(joint, stepwise) == {
        "fx": 2.0,
        "cx": 0.4,
        "plane_normal_deg": 0.05,
        "plane_d_mm": 0.5,
        "axis_direction_deg": 0.03,
        "axis_position_mm": 0.3,
    }
