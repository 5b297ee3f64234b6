"""The table-axis step (thesis Sec. 3.5): the rotary table's axis from board views at known table angles,
with its uncertainty and warnings, its calibration-file section and printed summary."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from lprf import geometry as geo

from .board import Board, CalibrationError, sampled_poses
from .board_views import View, ViewSet, detect_boards, solve_pose
from .camera_step import intrinsic_spread, small_board_views

MIN_AXIS_ROTATION_DEG = 5.0  # pairs of table views closer than this carry no axis information
RECOMMENDED_TABLE_VIEWS = 8
WARN_AXIS_DIRECTION_STD_DEG = 0.02  # the goals (0.05 deg, 0.1 mm) over 2.5
WARN_AXIS_POSITION_STD_MM = 0.04
WARN_ANGLE_DISAGREEMENT_DEG = 0.1
REFUSE_ANGLE_DISAGREEMENT_DEG = 5.0  # beyond noise: a wrong pose or a wrong angle, and the axis with it


@dataclass
class TableAxisCalibration:
    point: np.ndarray  # where the axis meets the plane of the board lying on the table (camera frame, m)
    direction: np.ndarray  # unit, pointing up out of the table
    table_plane: tuple  # (n, d) of the board's face on the table, n pointing up
    residual_mm: float
    commanded_deg: np.ndarray
    recovered_deg: np.ndarray
    circle: dict  # cross-check: circle through the board origins
    x_axis: np.ndarray  # the board's x axis at table angle 0 (camera frame, perpendicular to the axis)
    views: list
    skipped: list
    warnings: list
    board: Board | None = None
    first_angle_deg: float = 0.0  # the table angle of the first view (commanded and recovered are relative to it)
    std: dict = field(default_factory=dict)  # direction_deg, position_mm, and their sources (_axis_pose_spread ...)


def camera_frame_motion(r_i: np.ndarray, t_i: np.ndarray, r_j: np.ndarray, t_j: np.ndarray) -> tuple:
    """The table's motion from view i to view j in camera coordinates, X_j = R X_i + t: the thesis's relative
    motion (Sec. 3.5) of the inverse poses (camera in board frames), R = R_j R_i^T, t = t_j - R t_i."""
    return geo.relative_motion(r_i.T, -r_i.T @ t_i, r_j.T, -r_j.T @ t_j)


def calibrate_table_axis(
    viewset: ViewSet, camera_matrix: np.ndarray, distortion: np.ndarray, intrinsic_cov: np.ndarray | None = None
) -> TableAxisCalibration:
    """Thesis Sec. 3.5 over every pair of table views at once: the axis direction from all rotations
    (eq. 3.5) and its point from all motions (eq. 3.9) by least squares; the circle through the board origins
    as a cross-check; the recovered rotation of each view against the commanded one. Its uncertainty: the
    larger of the spread when each view is left out and the spread when every board pose moves by its own
    uncertainty, combined with what the camera model's uncertainty (`intrinsic_cov`, the camera step's covariance)
    moves it by."""
    if not viewset.board.unambiguous:
        raise CalibrationError(
            f"board {viewset.board.describe()}: with cols + rows even the board looks the same "
            "turned by 180 degrees, so views cannot be matched; use a board with an odd total "
            "(e.g. 8x7 squares)"
        )
    warnings = []
    views = detect_boards(viewset, warnings)
    if len(views) < 3:
        raise CalibrationError(
            f"{len(views)} usable table view(s) in {viewset.folder}; the axis needs at least 3 "
            "(better 8+) at angles spread over 90 degrees or more"
        )
    for view in views:
        solve_pose(view, viewset.board, camera_matrix, distortion)
    angles = np.array([v.table_angle_deg for v in views], float)
    if not any(abs(geo.wrap_deg(b - a)) >= MIN_AXIS_ROTATION_DEG for a, b in itertools.combinations(angles, 2)):
        raise CalibrationError(
            f"the table angles ({', '.join(f'{a:g}' for a in angles)}) are all within "
            f"{MIN_AXIS_ROTATION_DEG:g} deg of each other; rotate the table between views"
        )
    direction, point, (plane_n, plane_d) = axis_from_views(views, angles)
    # Recovered angles (relative to the first view) and the residual of the rigid-rotation model.
    obj = viewset.board.object_points()
    first = views[0]
    recovered, residuals = [], []
    for v in views:
        r, _ = camera_frame_motion(first.rotation, first.translation, v.rotation, v.translation)
        theta = geo.rotation_angle_about(r, direction)
        recovered.append(np.degrees(theta))
        rot, shift = geo.axis_rotation(direction, point, theta)
        predicted = (rot @ ((first.rotation @ obj.T).T + first.translation).T).T + shift
        observed = (v.rotation @ obj.T).T + v.translation
        residuals.append(np.linalg.norm(predicted - observed, axis=1))
    recovered = np.array(recovered)
    commanded = geo.wrap_deg(angles - angles[0])
    recovered = commanded + geo.wrap_deg(recovered - commanded)
    disagreement = np.abs(recovered - commanded)
    if disagreement.max() > REFUSE_ANGLE_DISAGREEMENT_DEG:
        worst = views[int(np.argmax(disagreement))].name
        # Angles count from the first view: when most views disagree, the first view, or the angles' sense.
        reversed_sense = np.max(np.abs(geo.wrap_deg(recovered + commanded))) <= REFUSE_ANGLE_DISAGREEMENT_DEG
        hint = (
            "the table turns the other way than its angles say (counter-clockwise seen from above is "
            "positive): negate the angles"
            if reversed_sense
            else f"check {views[0].name}, the first view, which the others are measured from"
            if np.mean(disagreement[1:] > REFUSE_ANGLE_DISAGREEMENT_DEG) > 0.5
            else f"check {worst} and its angle, or leave it out"
        )
        raise CalibrationError(
            f"the board's turn disagrees with the commanded table angle by {disagreement.max():.1f} deg "
            f"at {worst} (limit {REFUSE_ANGLE_DISAGREEMENT_DEG:g}): a board found wrongly, a slipped "
            f"board, or a wrong angle (table_angle_deg in the manifest, the table's gear ratio); {hint}"
        )
    origins = np.array([v.translation for v in views])
    centre, normal, radius, rms = geo.fit_circle_3d(origins)
    circle = {
        "centre_to_axis_mm": float(geo.point_line_distance(centre, point, direction)[0] * 1000),
        "normal_to_axis_deg": geo.angle_between_deg(normal, direction),
        "radius_mm": radius * 1000,
        "rms_mm": rms * 1000,
    }
    span = np.ptp(np.unwrap(np.radians(angles)))
    if np.degrees(span) < 90:
        warnings.append(
            f"the table views span only {np.degrees(span):.0f} deg; 180 deg or more determine the axis "
            "position much better"
        )
    x_axis = board_x_at_zero(first.rotation, direction, angles[0])
    left_out = _axis_jackknife(views, angles, direction, point)
    poses = _axis_pose_spread(views, viewset.board, angles, direction, point, camera_matrix, distortion)
    # The larger of the views' spread and the corners' noise (either may miss what the other shows), then
    # what the camera model adds.
    std = {key: max(left_out.get(key, 0.0), poses[key]) for key in ("direction_deg", "position_mm")}
    std.update(from_views=left_out, from_board_poses=poses)
    model = _axis_intrinsic_spread(
        views, viewset.board, angles, direction, point, camera_matrix, distortion, intrinsic_cov
    )
    if model is not None:
        std["direction_deg"] = float(np.hypot(std["direction_deg"], model[0]))
        std["position_mm"] = float(np.hypot(std["position_mm"], model[1]))
        std["from_camera_model"] = {"direction_deg": float(model[0]), "position_mm": float(model[1])}
    result = TableAxisCalibration(
        point,
        direction,
        (plane_n, plane_d),
        float(np.sqrt(np.mean(np.concatenate(residuals) ** 2)) * 1000),
        commanded,
        recovered,
        circle,
        x_axis,
        views,
        list(viewset.skipped),
        warnings,
        viewset.board,
        float(angles[0]),
        std,
    )
    _axis_warnings(result, viewset)
    return result


def axis_from_views(views: list[View], angles: np.ndarray) -> tuple:
    """The axis direction (up out of the table), its point on the table-top plane and that plane (n, d), from
    every pair of views turned at least MIN_AXIS_ROTATION_DEG apart."""
    pairs = [
        (i, j)
        for i, j in itertools.combinations(range(len(views)), 2)
        if abs(geo.wrap_deg(angles[j] - angles[i])) >= MIN_AXIS_ROTATION_DEG
    ]
    motions = [
        camera_frame_motion(views[i].rotation, views[i].translation, views[j].rotation, views[j].translation)
        for i, j in pairs
    ]
    direction = geo.rotation_axis_direction([r for r, _ in motions])
    if direction @ views[0].rotation[:, 2] > 0:  # the board's z points into the table; the axis points up
        direction = -direction
    y = geo.rotation_axis_point([r for r, _ in motions], [t for _, t in motions], direction)
    point, table_plane = axis_at_table_top([(v.rotation, v.translation) for v in views], direction, y)
    return direction, point, table_plane


def axis_at_table_top(
    poses: Sequence[tuple[np.ndarray, np.ndarray]], direction: np.ndarray, on_axis: np.ndarray
) -> tuple:
    """The table plane, the boards' faces (z_b = 0) of the (rotation, translation) poses averaged, and the
    point where the axis through `on_axis` meets it: (point, (n, d)), n pointing up."""
    normals = np.array([-r[:, 2] for r, _ in poses])
    plane_n = normals.mean(axis=0)
    plane_n /= np.linalg.norm(plane_n)
    plane_d = -float(np.mean([plane_n @ t for _, t in poses]))
    return on_axis - direction * (plane_n @ on_axis + plane_d) / (plane_n @ direction), (plane_n, plane_d)


def _axis_intrinsic_spread(views, board, angles, direction, point, camera_matrix, distortion, intrinsic_cov):
    """(direction deg, position mm across the axis) that the camera model's uncertainty moves the axis by."""
    e1, e2 = geo.perpendicular_basis(direction)

    def estimate(k, dist):
        moved = [View(v.name, v.image, corners=v.corners, ids=v.ids) for v in views]
        for v in moved:
            solve_pose(v, board, k, dist)
        a, p, _ = axis_from_views(moved, angles)
        return [
            np.degrees(np.arctan2(np.linalg.norm(np.cross(a, direction)), a @ direction)),
            *((p - point) @ np.array([e1, e2]).T * 1000.0),
        ]

    spread = intrinsic_spread(estimate, camera_matrix, distortion, intrinsic_cov)
    return None if spread is None else (float(spread[0]), float(np.hypot(spread[1], spread[2])))


def _axis_moved(direction, point_on_axis, point, basis) -> tuple:
    """An axis (direction, point) against the axis through `point`: its direction's and its point's
    components along the two `basis` directions across that axis (rad, m)."""
    shift = point_on_axis - point
    return [direction @ basis[0], direction @ basis[1]], [shift @ basis[0], shift @ basis[1]]


def _axis_pose_spread(views, board, angles, direction, point, camera_matrix, distortion) -> dict:
    """How far the axis moves (direction deg, position mm across it) when every board pose moves by its own
    uncertainty (board.sampled_poses): measured even on three views, where none can be left out."""
    e1, e2 = geo.perpendicular_basis(direction)
    tilts, shifts = [], []
    rng = np.random.default_rng(0)
    for poses in sampled_poses(views, board, camera_matrix, distortion, rng):
        moved = [View(v.name, v.image, rotation=r, translation=t) for v, (r, t) in zip(views, poses)]
        tilt, shift = _axis_moved(*axis_from_views(moved, angles)[:2], point, (e1, e2))
        tilts.append(tilt)
        shifts.append(shift)
    return {
        "direction_deg": float(np.degrees(np.sqrt(np.sum(np.var(tilts, axis=0))))),
        "position_mm": float(np.sqrt(np.sum(np.var(shifts, axis=0))) * 1000.0),
    }


def _axis_jackknife(views, angles, direction, point) -> dict:
    """Leave-one-view-out spreads of the axis direction (deg) and of its point across the axis (mm): what
    the poses' own errors leave of the axis, measured on the data rather than assumed."""
    if len(views) < 4:
        return {}
    e1, e2 = geo.perpendicular_basis(direction)
    tilts, shifts = [], []
    for k in range(len(views)):
        keep = [i for i in range(len(views)) if i != k]
        rest = angles[keep]
        if not any(abs(geo.wrap_deg(b - a)) >= MIN_AXIS_ROTATION_DEG for a, b in itertools.combinations(rest, 2)):
            return {}
        tilt, shift = _axis_moved(*axis_from_views([views[i] for i in keep], rest)[:2], point, (e1, e2))
        tilts.append(tilt)
        shifts.append(shift)
    factor = (len(views) - 1) / len(views)
    tilts, shifts = np.array(tilts), np.array(shifts)
    return {
        "direction_deg": float(np.degrees(np.sqrt(factor * np.sum((tilts - tilts.mean(0)) ** 2)))),
        "position_mm": float(np.sqrt(factor * np.sum((shifts - shifts.mean(0)) ** 2)) * 1000.0),
    }


def _axis_warnings(cal: TableAxisCalibration, viewset):
    """The table step's weak-data warnings, as the camera step has them."""
    warnings = cal.warnings
    if len(cal.views) < RECOMMENDED_TABLE_VIEWS:
        warnings.append(
            f"only {len(cal.views)} table views; {RECOMMENDED_TABLE_VIEWS} or more, spread over 360 deg, "
            "give a stable axis"
        )
    std = cal.std
    if std["direction_deg"] > WARN_AXIS_DIRECTION_STD_DEG or std["position_mm"] > WARN_AXIS_POSITION_STD_MM:
        warnings.append(
            f"the table axis is uncertain: direction +- {std['direction_deg']:.3f} deg, position +- "
            f"{std['position_mm']:.3f} mm (limits {WARN_AXIS_DIRECTION_STD_DEG:g} deg, "
            f"{WARN_AXIS_POSITION_STD_MM:g} mm): take more table angles over a full turn, with the board "
            "larger in the image"
        )
    angle_error = np.max(np.abs(cal.recovered_deg - cal.commanded_deg))
    if angle_error > WARN_ANGLE_DISAGREEMENT_DEG:
        warnings.append(
            f"the board's turn disagrees with the commanded table angle by up to {angle_error:.3f} deg: the "
            "board slipped, the table's zero or gear ratio is off, or the angles were recorded wrongly"
        )
    small = small_board_views(cal.views, viewset)
    if small:
        warnings.append(
            f"the board on the table is small in {len(small)} view(s): its poses, and so the axis, are noisy; "
            "use a larger board or bring the camera closer"
        )
    if cal.circle and cal.circle["centre_to_axis_mm"] > max(0.2, 4 * std.get("position_mm", 0.0)):
        warnings.append(
            f"the circle through the board origins is centred {cal.circle['centre_to_axis_mm']:.3f} mm from "
            "the axis: the table's motion is not a pure rotation (wobble or slip)"
        )


def board_x_at_zero(rotation: np.ndarray, direction: np.ndarray, angle_deg: float) -> np.ndarray:
    """The board's x axis (camera frame) turned back from table angle `angle_deg` to 0 and made
    perpendicular to the axis: the table frame's x axis (the reconstruction's object frame)."""
    back, _ = geo.axis_rotation(direction, np.zeros(3), -np.radians(angle_deg))
    x = back @ rotation[:, 0]
    x = x - (x @ direction) * direction
    return x / np.linalg.norm(x)


def table_section(cal: TableAxisCalibration) -> dict:
    n, d = cal.table_plane
    return {
        "point_m": cal.point.tolist(),
        "direction": cal.direction.tolist(),
        "table_plane": {"normal": n.tolist(), "d_m": d},
        "residual_mm": cal.residual_mm,
        "commanded_deg": cal.commanded_deg.tolist(),
        "recovered_deg": cal.recovered_deg.tolist(),
        "x_axis_at_zero": cal.x_axis.tolist(),
        "circle_check": cal.circle,
        "std": cal.std,
        "images_skipped": cal.skipped,
        "warnings": cal.warnings,
    }


def table_summary(cal: TableAxisCalibration) -> str:
    p, a = cal.point * 1000, cal.direction
    err = cal.recovered_deg - cal.commanded_deg
    lines = [
        f"table axis: {len(cal.views)} view(s)",
        f"  point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm, direction ({a[0]:+.6f}, {a[1]:+.6f}, {a[2]:+.6f})",
        f"  rigid-rotation residual {cal.residual_mm:.4f} mm; recovered - commanded angle: max "
        f"|{np.max(np.abs(err)):.4f}| deg",
    ]
    source = "views, board poses and camera model" if "from_camera_model" in cal.std else "views and board poses"
    lines.append(
        f"  uncertainty ({source}): direction +- {cal.std['direction_deg']:.4f} deg, position +- "
        f"{cal.std['position_mm']:.4f} mm"
    )
    if cal.circle:
        lines.append(
            f"  circle check: centre {cal.circle['centre_to_axis_mm']:.4f} mm from the axis, normal "
            f"{cal.circle['normal_to_axis_deg']:.4f} deg from it"
        )
    return "\n".join(lines + [f"  warning: {w}" for w in cal.warnings])
