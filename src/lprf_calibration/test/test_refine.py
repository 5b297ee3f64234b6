"""The joint refinement's choice between its own result and the step-wise one (refine._choose), on fits
alone: which is kept, and when neither fits the data."""

import numpy as np
import pytest

from lprf_calibration import refine


def joint_fit(corner_px, laser_px, start_corner_px, start_laser_px, line_sigma_px=1.5):
    """A joint result that only carries its fit (what refine._choose judges)."""
    return refine.JointCalibration(
        np.eye(3), np.zeros(5), np.array([0, 0, 1.0]), -0.3, np.zeros(3), np.array([0, 0, 1.0]),
        (np.array([0, 0, 1.0]), 0.0), np.array([1.0, 0, 0]), np.zeros(3), corner_px, laser_px, {}, 12, True,
        start_corner_px, start_laser_px, {}, laser_limit_px=refine.laser_rms_limit_px(line_sigma_px),
    )  # fmt: skip


def test_the_joint_result_is_not_kept_when_it_fits_worse():
    joint = joint_fit(0.05, 0.30, 0.06, 0.20)
    refine._choose(joint)
    assert joint.kept == "stepwise" and "laser points 0.300 px against 0.200 px" in joint.reason
    assert any("not kept" in w for w in joint.warnings)
    with pytest.raises(refine.InconsistentCalibration, match="does not fit its own data"):
        refine._choose(joint_fit(2.0, 3.0, 2.5, 4.0))


def test_the_laser_points_limit_follows_the_lines_width():
    """The campaign's rig_007 at its drawn 2.2 MP (a line of sigma 4.39 px as drawn; speckle 0.51): laser
    points 1.24 px RMS after the joint refinement, 1.28 step-wise, with the plane within 0.09 deg and the axis
    within 0.016 deg of the truth; a fixed 1 px limit refused it. A quarter of its width is speckle; the
    width itself, the laser step's rule for its fit, a wrong model."""
    wide = joint_fit(0.09, 1.24, 0.15, 1.28, line_sigma_px=4.39)
    refine._choose(wide)
    assert wide.kept == "joint" and wide.laser_limit_px == pytest.approx(4.39)
    with pytest.raises(refine.InconsistentCalibration, match="laser points under 1.00 px"):
        refine._choose(joint_fit(0.09, 1.24, 0.15, 1.28, line_sigma_px=0.9))
    with pytest.raises(refine.InconsistentCalibration, match="laser points under 4.39 px"):
        refine._choose(joint_fit(0.09, 4.6, 0.15, 4.8, line_sigma_px=4.39))


def test_the_huber_solve_counts_every_evaluation_and_reaches_the_optimum():
    """A line fitted to points with one gross outlier: Huber's reweighting leaves the outlier's pull bounded,
    and the evaluations reported are every call of the residuals, the Jacobian's differences included (the
    solver's own count leaves them out)."""
    from lprf_calibration.joint_model import GroupedJacobian

    x = np.linspace(-1.0, 1.0, 41)
    y = 0.5 + 2.0 * x
    y[7] += 6.0  # 60 noise sigmas
    calls = []

    def residuals(p):
        calls.append(1)
        return (p[0] + p[1] * x - y) / 0.1

    start = residuals(np.zeros(2))
    calls.clear()
    jacobian = GroupedJacobian(np.ones((x.size, 2), bool))
    solution, last, evaluations, converged = refine._huber_solve(residuals, jacobian, np.zeros(2), start)
    assert converged and evaluations == len(calls) and evaluations > solution.nfev
    assert np.abs(solution.x - [0.5, 2.0]).max() < 0.02  # least squares: 0.15 off in the offset, 0.27 in the slope
    assert np.array_equal(last, residuals(solution.x))
