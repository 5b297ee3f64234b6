"""Joint refinement (beyond the thesis): one least-squares adjustment of the intrinsics and distortion, every
board pose, the laser plane and the table axis over all observations at once, starting from the step-wise
estimates:

- the corners of every view (camera, laser and table sets) reprojected, px;
- every laser point (its ray through the current camera model, met with its board's current plane) off
  the laser plane, scaled to px by how far the plane distance moves per pixel of the line;
- the table views' boards tied together: view i is view 0's board turned about the axis by its angle
  (angles free: the encoder is not assumed perfect).

Each residual is normalised by its own noise (the corners by their robust spread, each laser point by the
tracker's standard deviation of its position) and the loss is Huber's, so that a few wrong observations
cannot pull the solution; those left far off are counted as outliers. Parameter standard deviations come
from the covariance s^2 (J^T W J)^-1 at the solution (W: Huber's weights).

The result is kept only where it is no worse than the step-wise one it started from: no kind of observation
may fit more than WORSE_BY worse than at the start, and all within what sub-pixel measurements allow (the
laser points: within the line's width, laser_rms_limit_px);
otherwise the step-wise values stand and the reason is given."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares

from lprf import geometry as geo

from .board import CalibrationError
from .joint_model import GroupedJacobian, JointLayout, JointResiduals, jacobian_sparsity
from .laser_plane import REFUSE_RMS_OF_LINE_SIGMA
from .table_step import axis_at_table_top, board_x_at_zero

if TYPE_CHECKING:
    from .calibration_file import Calibration
    from .camera_step import CameraCalibration
    from .laser_plane import LaserPlaneCalibration
    from .table_step import TableAxisCalibration


class InconsistentCalibration(CalibrationError):
    """Neither the step-wise nor the joint solution fits the data: the calibration must be refused."""


MAX_EVALUATIONS = 30  # a round's (dense trust-region steps reach the optimum in a few)
IRLS_ROUNDS = 5  # Huber's weights recomputed at most this many times ...
WEIGHTS_SETTLED = 0.02  # ... until none moves more than this
VERBOSE = 0
HUBER_SCALE = 2.0  # normalised residuals beyond this count linearly, not quadratically
OUTLIER_SCALES = 5.0  # normalised residuals beyond this are reported as outliers
WORSE_BY = 1.05  # a kind of observation fitting this much worse than at the start: not kept
MAX_CORNER_RMS_PX = 1.0  # sub-pixel corners and lines leave far less; more means a wrong model or data
MAX_LASER_RMS_PX = 1.0  # a laser point's likewise, or the line's sigma in the image if larger (the laser step's
# rule, REFUSE_RMS_OF_LINE_SIGMA; its millimetre cap it applied to the step-wise fit, which px across the line
# do not measure alike): speckle moves a wide line's centre by a fraction of its width (0.28 sigma on a rig of
# sigma 4.4 px and speckle 0.5, whose plane and axis were right); residuals of the width itself mean a wrong
# model
INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass
class JointCalibration:
    camera_matrix: np.ndarray
    distortion: np.ndarray
    plane_normal: np.ndarray
    plane_d: float
    axis_point: np.ndarray
    axis_direction: np.ndarray
    table_plane: tuple
    x_axis: np.ndarray  # the board's x axis at table angle 0 (camera frame)
    angles_deg: np.ndarray
    rms_corner_px: float
    rms_laser_px: float
    std: dict  # one-sigma uncertainties: fx..k3 (px / unitless), plane normal (deg), plane d (mm),
    # axis direction (deg), axis position (mm)
    evaluations: int  # of the residuals in all, the Jacobian's differences included
    converged: bool  # False: a round stopped at MAX_EVALUATIONS, or the weights still moved after IRLS_ROUNDS
    start_rms_corner_px: float = 0.0  # the same residuals at the step-wise start
    start_rms_laser_px: float = 0.0
    outliers: dict = None  # kind -> count of observations beyond OUTLIER_SCALES
    kept: str = "joint"  # joint | stepwise: which values the calibration takes
    reason: str = ""
    warnings: list = None
    laser_limit_px: float = MAX_LASER_RMS_PX  # the laser points' RMS that sub-pixel data stays within


def laser_rms_limit_px(line_sigma_px: float) -> float:
    """The laser points' RMS (px across the line) a calibration must fit within, for a line of this sigma in
    the image: the laser step's rule on its fit (the line's sigma), and at least MAX_LASER_RMS_PX."""
    return max(MAX_LASER_RMS_PX, REFUSE_RMS_OF_LINE_SIGMA * line_sigma_px)


def refine(camera: CameraCalibration, laser: LaserPlaneCalibration, table: TableAxisCalibration) -> JointCalibration:
    """`camera`, `laser`, `table`: the step-wise results (their views carry corners, ids and poses; each
    set may use its own board)."""
    cam_views, laser_views, table_views = camera.views, laser.views, table.views
    if not table_views or not laser_views:
        raise CalibrationError("the joint refinement needs the camera, laser and table steps' data")
    free_views = cam_views + laser_views
    layout = JointLayout(len(free_views), len(table_views), laser, table)
    x0 = layout.pack(camera, laser, table, free_views, table_views)
    residuals = JointResiduals(
        layout, x0, cam_views, laser_views, table_views, (camera.board, laser.board, table.board)
    )
    start = residuals(x0)
    jacobian = GroupedJacobian(jacobian_sparsity(layout, residuals).toarray())
    solution, res, evaluations, converged = _huber_solve(residuals, jacobian, x0, start)
    state = layout.unpack(solution.x)
    (n, d), (a, p), table_poses = state.plane, state.axis, state.table_poses
    inlier = np.abs(res) <= OUTLIER_SCALES
    dof = max(int(inlier.sum()) - len(x0), 1)
    sigma2 = float(res[inlier] @ res[inlier]) / dof
    jac = solution.jac.toarray() if hasattr(solution.jac, "toarray") else solution.jac
    try:
        cov = sigma2 * np.linalg.pinv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((len(x0), len(x0)), np.nan)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    std = {**dict(zip(INTRINSICS, sd[:9].tolist())), **layout.std(sd)}
    # The axis point where it meets the table-top plane (the boards' faces), as in the step-wise estimate.
    point, (plane_n, plane_d) = axis_at_table_top(table_poses, a, p)
    angles_deg = table.commanded_deg + geo.wrap_deg(np.degrees(state.angles) - table.commanded_deg)
    x_axis = board_x_at_zero(table_poses[0][0], a, table.first_angle_deg)
    fit = _fit_quality(
        res, start, residuals.n_corner_rows, residuals.sigma_corner, residuals.sigma_laser, residuals.laser_weights
    )
    joint = JointCalibration(
        state.camera_matrix,
        np.asarray(state.distortion),
        n,
        float(d),
        point,
        a,
        (plane_n, plane_d),
        x_axis,
        angles_deg,
        fit["corner"],
        fit["laser"],
        std,
        evaluations + 1,  # and the start's
        converged,
        fit["start_corner"],
        fit["start_laser"],
        fit["outliers"],
        laser_limit_px=laser_rms_limit_px(laser.line_sigma_px),
    )
    _choose(joint)
    return joint


def _huber_solve(residuals, jacobian: GroupedJacobian, x0: np.ndarray, start: np.ndarray):
    """(least_squares' result of the last round, its residuals, evaluations of the residuals after the start's
    (the Jacobian's differences included), converged): Huber's loss by
    iteratively reweighted least squares. Each round solves the residuals weighted by Huber's weights,
    min(1, HUBER_SCALE / |r|), of the round before's residuals (the first: the step-wise start's), by dense
    trust-region steps, until the weights settle (within WEIGHTS_SETTLED) or IRLS_ROUNDS are done. (scipy's own
    Huber loss and its sparse solver's inexact steps both left the intrinsics where they started, 4 digits
    unchanged, on campaign rigs whose step-wise focal length was 0.35 % off; this reaches the optimum in a few
    evaluations a round.)"""
    weights = _huber_weights(start)
    x, settled = x0, False
    last = {"x": x0, "residuals": start, "evaluations": 0}  # least_squares asks for the Jacobian where it has
    # just evaluated

    def counted(v: np.ndarray) -> np.ndarray:
        last["evaluations"] += 1
        return residuals(v)

    def evaluated(v: np.ndarray) -> np.ndarray:
        if not np.array_equal(v, last["x"]):
            last["x"], last["residuals"] = v.copy(), counted(v)
        return last["residuals"]

    for _ in range(IRLS_ROUNDS):
        root = np.sqrt(weights)
        solution = least_squares(
            lambda v, root=root: evaluated(v) * root,
            x,
            jac=lambda v, root=root: root[:, None] * jacobian(counted, v, evaluated(v)),
            method="trf",
            tr_solver="exact",
            x_scale="jac",
            max_nfev=MAX_EVALUATIONS,
            xtol=1e-10,
            ftol=1e-8,
            verbose=VERBOSE,
        )
        x, previous = solution.x, weights
        weights = _huber_weights(evaluated(x))
        settled = float(np.max(np.abs(weights - previous))) <= WEIGHTS_SETTLED
        if settled:
            break
    return solution, evaluated(x), last["evaluations"], settled and solution.status > 0


def _huber_weights(normalised: np.ndarray) -> np.ndarray:
    """Huber's IRLS weights: 1 within HUBER_SCALE, HUBER_SCALE / |r| beyond."""
    return np.minimum(1.0, HUBER_SCALE / np.maximum(np.abs(normalised), 1e-12))


def _fit_quality(res, start, n_corner_rows, sigma_corner, sigma_laser, laser_weights) -> dict:
    """RMS of the inlying corners (px per point, as OpenCV's) and laser points (px across the line, weighted
    by each point's inverse variance: the faint line on black squares is noisier), at the solution and at the
    start, over the observations that are inliers at the solution; outlier counts."""
    inlier = np.abs(res) <= OUTLIER_SCALES
    corner_in = inlier[:n_corner_rows].reshape(-1, 2).all(axis=1)
    laser_in = inlier[n_corner_rows:]

    def corner_rms(r):
        xy = r[:n_corner_rows].reshape(-1, 2)[corner_in] * sigma_corner
        return float(np.sqrt(np.mean(np.sum(xy**2, axis=1))))

    def laser_rms(r):
        # A normalised residual r is r * sigma_laser * std px: weighted by 1 / std^2, the std cancels.
        return float(sigma_laser * np.sqrt(np.sum(r[n_corner_rows:][laser_in] ** 2) / np.sum(laser_weights[laser_in])))

    outliers = {"corners": int(np.sum(~corner_in)), "laser points": int(np.sum(~laser_in))}
    return {
        "corner": corner_rms(res),
        "laser": laser_rms(res),
        "start_corner": corner_rms(start),
        "start_laser": laser_rms(start),
        "outliers": {k: v for k, v in outliers.items() if v},
    }


def _choose(joint: JointCalibration):
    """Keeps the joint result only where no kind of observation fits more than WORSE_BY worse than at the
    step-wise start, and within what sub-pixel measurement leaves; refuses when neither fits."""
    joint.warnings = []
    if joint.outliers:
        joint.warnings.append(
            "the joint refinement left out "
            + ", ".join(f"{v} {k}" for k, v in joint.outliers.items())
            + f" (more than {OUTLIER_SCALES:g} sigmas off)"
        )
    limit = joint.laser_limit_px
    start_ok = joint.start_rms_corner_px <= MAX_CORNER_RMS_PX and joint.start_rms_laser_px <= limit
    joint_ok = joint.rms_corner_px <= MAX_CORNER_RMS_PX and joint.rms_laser_px <= limit
    if not (start_ok or joint_ok):
        raise InconsistentCalibration(
            f"the calibration does not fit its own data: corners {joint.rms_corner_px:.2f} px, laser points "
            f"{joint.rms_laser_px:.2f} px RMS after the joint refinement ({joint.start_rms_corner_px:.2f} and "
            f"{joint.start_rms_laser_px:.2f} px step-wise; sub-pixel data leaves corners under "
            f"{MAX_CORNER_RMS_PX:g} px and laser points under {limit:.2f} px, for this line): a board "
            "moved during a laser pair, a wrong board definition, or a table that slipped; check the step reports"
        )
    worse = [
        f"{kind} {after:.3f} px against {before:.3f} px step-wise"
        for kind, after, before in (
            ("corners", joint.rms_corner_px, joint.start_rms_corner_px),
            ("laser points", joint.rms_laser_px, joint.start_rms_laser_px),
        )
        if after > WORSE_BY * before
    ]
    if not joint_ok:
        joint.kept, joint.reason = (
            "stepwise",
            (
                f"the joint solution leaves corners {joint.rms_corner_px:.2f} px and laser "
                f"points {joint.rms_laser_px:.2f} px RMS, more than sub-pixel data allows (corners "
                f"{MAX_CORNER_RMS_PX:g} px, laser points {limit:.2f} px for this line)"
            ),
        )
    elif worse:
        joint.kept, joint.reason = "stepwise", "the joint solution fits worse: " + "; ".join(worse)
    else:
        fits = (
            f"corners {joint.rms_corner_px:.3f} px against {joint.start_rms_corner_px:.3f}, laser points "
            f"{joint.rms_laser_px:.3f} px against {joint.start_rms_laser_px:.3f} step-wise: no kind more than "
            f"{WORSE_BY - 1:.0%} worse"
        )
        joint.kept, joint.reason = (
            "joint",
            (
                fits
                if joint.converged
                else f"stopped after {joint.evaluations} evaluations before its fit or Huber's weights settled; {fits}"
            ),
        )
    if joint.kept == "stepwise":
        joint.warnings.append(f"the joint refinement was not kept ({joint.reason}); the step-wise values stand")


def stated_std(joint_std: dict, stepwise: dict) -> dict:
    """Each joint standard deviation, or the step-wise one where that is larger (`stepwise` as apply_joint
    keeps it: intrinsic_std, laser_plane, table_axis.std)."""
    before = dict(stepwise.get("intrinsic_std") or {})
    laser, axis = stepwise.get("laser_plane") or {}, (stepwise.get("table_axis") or {}).get("std") or {}
    before.update(
        {
            "plane_normal_deg": laser.get("normal_std_deg"),
            "plane_d_mm": laser.get("distance_std_mm"),
            "axis_direction_deg": axis.get("direction_deg"),
            "axis_position_mm": axis.get("position_mm"),
        }
    )
    return {key: float(max(value, before.get(key) or 0.0)) for key, value in joint_std.items()}


def apply_joint(calibration: Calibration, joint: JointCalibration) -> None:
    """Replaces the step-wise camera model, plane and axis of a Calibration with the jointly refined ones,
    keeping the step-wise values and the uncertainties beside them; where the step-wise values were kept
    (joint.kept), only the refinement's record and its reason are added."""
    record = {
        "kept": joint.kept,
        "reason": joint.reason,
        "rms_corner_px": joint.rms_corner_px,
        "rms_laser_px": joint.rms_laser_px,
        "start_rms_corner_px": joint.start_rms_corner_px,
        "start_rms_laser_px": joint.start_rms_laser_px,
        "laser_limit_px": joint.laser_limit_px,
        "outliers": joint.outliers or {},
        "std": joint.std,
        "evaluations": joint.evaluations,
        "converged": joint.converged,
        "warnings": joint.warnings,
    }
    if joint.kept != "joint":
        calibration.update("joint_refinement", record)
        return
    stepwise = {
        "camera_matrix": calibration.camera.camera_matrix.tolist(),
        "distortion_coefficients": calibration.camera.distortion.tolist(),
        "intrinsic_std": calibration.lprf["camera"].get("intrinsic_std"),
        "laser_plane": {
            k: calibration.lprf["laser_plane"].get(k)
            for k in ("normal", "d_m", "normal_std_deg", "distance_std_mm", "uncertainty_sources")
        },
        "table_axis": {k: calibration.lprf["table_axis"].get(k) for k in ("point_m", "direction", "std")},
    }
    calibration.camera = calibration.camera.with_intrinsics(joint.camera_matrix, joint.distortion)
    # Stated: the larger of the joint covariance's sigma and the step-wise one. The covariance alone claimed
    # too much (errors over it: median 1.2-1.6, up to 3.1, on the random rigs; over the larger 0.5-0.8, up to 2.1).
    stated = stated_std(joint.std, stepwise)
    calibration.lprf["camera"]["intrinsic_std"] = {name: stated[name] for name in INTRINSICS}
    cov = calibration.lprf["camera"].get("intrinsic_covariance")
    if cov is not None:  # the camera step's correlations, at the stated sigmas
        cov = np.asarray(cov, float)
        before = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        after = np.array([stated[name] for name in INTRINSICS])
        scale = np.divide(after, before, out=np.ones(len(before)), where=before > 0)
        calibration.lprf["camera"]["intrinsic_covariance"] = (cov * np.outer(scale, scale)).tolist()
    calibration.lprf["laser_plane"].update(
        {
            "normal": joint.plane_normal.tolist(),
            "d_m": joint.plane_d,
            "normal_std_deg": stated["plane_normal_deg"],
            "distance_std_mm": stated["plane_d_mm"],
            "uncertainty_sources": {
                "joint_refinement": {
                    "normal_deg": joint.std["plane_normal_deg"],
                    "distance_mm": joint.std["plane_d_mm"],
                },
                "stepwise": stepwise["laser_plane"].get("uncertainty_sources"),
            },
        }
    )
    n, d = joint.table_plane
    calibration.lprf["table_axis"].update(
        {
            "point_m": joint.axis_point.tolist(),
            "direction": joint.axis_direction.tolist(),
            "x_axis_at_zero": joint.x_axis.tolist(),
            "table_plane": {"normal": n.tolist(), "d_m": d},
            "recovered_deg": joint.angles_deg.tolist(),
            "std": {
                "direction_deg": stated["axis_direction_deg"],
                "position_mm": stated["axis_position_mm"],
                "from_joint_refinement": {
                    "direction_deg": joint.std["axis_direction_deg"],
                    "position_mm": joint.std["axis_position_mm"],
                },
                "stepwise": stepwise["table_axis"].get("std"),
            },
        }
    )
    calibration.update("joint_refinement", {**record, "stepwise": stepwise})


def joint_summary(joint: JointCalibration) -> str:
    k, s = joint.camera_matrix, joint.std
    return "\n".join(
        [
            "joint refinement (intrinsics, poses, laser plane and table axis together):",
            f"  fx {k[0, 0]:.2f} +- {s['fx']:.2f}  fy {k[1, 1]:.2f} +- {s['fy']:.2f}  cx {k[0, 2]:.2f} +- "
            f"{s['cx']:.2f}  "
            f"cy {k[1, 2]:.2f} +- {s['cy']:.2f} px",
            f"  laser plane normal +- {s['plane_normal_deg']:.4f} deg, distance +- {s['plane_d_mm']:.4f} mm",
            f"  axis direction +- {s['axis_direction_deg']:.4f} deg, position +- {s['axis_position_mm']:.4f} mm",
            f"  residuals: corners {joint.rms_corner_px:.3f} px, laser points {joint.rms_laser_px:.3f} px (step-wise "
            f"{joint.start_rms_corner_px:.3f} and {joint.start_rms_laser_px:.3f} px)",
            f"  kept: {joint.kept} values ({joint.reason})",
        ]
        + [f"  warning: {w}" for w in joint.warnings]
    )
