"""The three step-wise calibrations (thesis Secs. 3.1, 3.4, 3.5) on folders of images, with the checks
that decide whether the data can give a trustworthy result."""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lprf_camera.manifest import read_manifest
from lprf_tracker import TrackerConfig, detect

from . import geometry as geo
from .board import Board, CalibrationError, edge_width_px, find_corners, sample_gray, to_gray

MIN_CAMERA_VIEWS = 6          # 9 intrinsic parameters + 6 per view: fewer views leave the distortion unstable
RECOMMENDED_CAMERA_VIEWS = 12
MIN_LASER_POINTS_PER_POSE = 20
MIN_LINE_ANGLE_DEG = 2.0      # laser lines of all poses within this of parallel: the plane is not determined
MIN_PLANE_SPREAD_MM = 5.0     # RMS spread of the laser points across their main direction
MIN_AXIS_ROTATION_DEG = 5.0   # pairs of table views closer than this carry no axis information
COVERAGE_RANGES = (0.7, 0.7, 0.4, 0.5)  # x, y, size, skew spans that count as full coverage (as ROS's camera_calibration)


@dataclass
class View:
    name: str
    image: np.ndarray
    laser_off: np.ndarray | None = None
    table_angle_deg: float | None = None
    corners: np.ndarray | None = None    # the inner corners found (N x 2) ...
    ids: np.ndarray | None = None        # ... and their indices in Board.object_points()
    rotation: np.ndarray | None = None   # board -> camera
    translation: np.ndarray | None = None
    laser_uv: np.ndarray | None = None   # the laser points kept on the board (laser step) ...
    laser_scan: str = "rows"             # ... and the tracker's scan direction for them


@dataclass
class ViewSet:
    folder: Path
    board: Board
    views: list
    image_size: tuple   # (width, height)
    skipped: list = field(default_factory=list)


def load_views(folder, board: Board | None = None, need_angles=False) -> ViewSet:
    """Reads a folder with manifest.yaml; every image must exist, load and share one size."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    if board is None:
        if not manifest.board:
            raise CalibrationError(f"{folder}/manifest.yaml has no `board:` entry; add board: {{cols: 8, rows: 7, "
                                   "square_mm: 35}} (squares) or give the board explicitly")
        board = Board.from_dict(manifest.board)
    views, size = [], None
    for frame in manifest.frames:
        if need_angles and frame.table_angle_deg is None:
            raise CalibrationError(f"{folder}: frame {frame.image} has no table_angle_deg; the table-axis step needs "
                                   "the commanded angle of every frame")
        image = read_image(folder / frame.image)
        off = read_image(folder / frame.laser_off) if frame.laser_off else None
        for name, img in ((frame.image, image), (frame.laser_off, off)):
            if img is None:
                continue
            shape = (img.shape[1], img.shape[0])
            if size is None:
                size = shape
            elif shape != size:
                raise CalibrationError(f"{folder / name} is {shape[0]}x{shape[1]} but the first image is "
                                       f"{size[0]}x{size[1]}; all images of a calibration come from one camera mode")
        views.append(View(frame.image, image, off, frame.table_angle_deg))
    return ViewSet(folder, board, views, size)


def check_image_size(viewset: ViewSet, calibrated_size: tuple):
    """The later steps need images of the size the camera was calibrated at."""
    if viewset.image_size != tuple(calibrated_size):
        raise CalibrationError(f"the images in {viewset.folder} are {viewset.image_size[0]}x{viewset.image_size[1]} but "
                               f"the camera was calibrated at {calibrated_size[0]}x{calibrated_size[1]}; use images of "
                               "the same camera mode")


def read_image(path: Path) -> np.ndarray:
    """An 8-bit mono image, or RGB (OpenCV reads colour as BGR; the tracker's red channel is channel 0)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise CalibrationError(f"{path} is not a readable image")
    if image.dtype != np.uint8:
        raise CalibrationError(f"{path}: {image.dtype} images are not supported; use 8-bit images")
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels == 1:
        return image.reshape(image.shape[:2])
    if channels in (3, 4):
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB if channels == 3 else cv2.COLOR_BGRA2RGB)
    raise CalibrationError(f"{path} has {channels} channels; use mono or colour (RGB) images")


def detect_boards(viewset: ViewSet, warnings: list) -> list:
    """Corners of every view (found on the laser-off image where there is one); views without a board are
    skipped and named in a warning."""
    found = []
    for view in viewset.views:
        detection = find_corners(view.laser_off if view.laser_off is not None else view.image, viewset.board)
        if detection is None:
            viewset.skipped.append(view.name)
        else:
            view.corners, view.ids = detection
            found.append(view)
    if viewset.skipped:
        warnings.append(f"no {viewset.board.describe()} board found in {len(viewset.skipped)} image(s), skipped: "
                        + ", ".join(viewset.skipped))
    return found


# ---- camera -------------------------------------------------------------------------------------------
@dataclass
class CameraCalibration:
    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_size: tuple
    rms_px: float
    per_image_px: dict
    intrinsic_std: np.ndarray      # fx, fy, cx, cy, k1, k2, p1, p2, k3
    coverage: tuple                # x, y, size, skew in [0, 1]
    region: dict                   # rows / columns spanned by the calibration corners, and their hull
    views: list
    skipped: list
    warnings: list
    board: Board

    def camera_dict(self, name="lprf_camera") -> dict:
        k = self.camera_matrix
        return {"width": self.image_size[0], "height": self.image_size[1], "camera_name": name,
                "camera_matrix": k.tolist(), "distortion_model": "plumb_bob",
                "distortion_coefficients": self.distortion.tolist(), "rectification_matrix": np.eye(3).tolist(),
                "projection_matrix": np.hstack([k, np.zeros((3, 1))]).tolist()}


def view_coverage(view: View, board: Board, image_size) -> tuple:
    """ROS camera_calibration's measures of one view: x, y of the board's centre (0..1), its size
    (sqrt of its area over the image's) and skew (how far the corner angle is from 90 degrees). The board's
    outline comes from the homography of the corners found, so partial (ChArUco) views count too."""
    w, h = image_size
    plane = board.object_points()[:, :2]
    homography = cv2.findHomography(plane[view.ids], view.corners)[0]
    if homography is None:   # degenerate corners (find_corners refuses collinear ones): measure what was found
        outline = view.corners[[0, 0, -1, -1]]
    else:
        outline = cv2.perspectiveTransform(board.outline(plane).reshape(-1, 1, 2), homography).reshape(-1, 2)
    x, y = outline.mean(axis=0) / [w, h]
    area = cv2.contourArea(outline.astype(np.float32))
    size = np.sqrt(area / (w * h))
    a, b = outline[0] - outline[1], outline[2] - outline[1]
    angle = np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))
    skew = min(1.0, 2.0 * abs(np.pi / 2 - angle))
    return float(x), float(y), float(size), float(skew)


def coverage(views, board, image_size) -> tuple:
    """Per measure, the span covered by the views over the span that counts as enough, capped at 1."""
    if not views:
        return (0.0, 0.0, 0.0, 0.0)
    measures = np.array([view_coverage(v, board, image_size) for v in views])
    span = measures.max(axis=0) - measures.min(axis=0)
    return tuple(float(min(1.0, s / r)) for s, r in zip(span, COVERAGE_RANGES))


def calibrated_region(corner_sets, image_size) -> dict:
    points = np.vstack(corner_sets)
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2)
    return {"rows": [float(points[:, 1].min()), float(points[:, 1].max())],
            "columns": [float(points[:, 0].min()), float(points[:, 0].max())],
            "hull": hull.astype(float).round(2).tolist(),
            "image_fraction": float(cv2.contourArea(hull) / (image_size[0] * image_size[1]))}


def in_calibrated_region(image_points: np.ndarray, region: dict) -> np.ndarray:
    """Which image points (N x 2, px) lie inside the region's convex hull of board corners (on its border
    counts as inside)."""
    hull = np.asarray(region["hull"], float).reshape(-1, 2)
    if len(hull) >= 3:
        # The stored hull is rounded: hulled again, no short edge points the wrong way.
        hull = cv2.convexHull(hull.astype(np.float32)).reshape(-1, 2).astype(float)
    if len(hull) < 3:
        raise CalibrationError("the calibrated region's hull has fewer than 3 corners; re-run the camera step")
    points = np.asarray(image_points, float).reshape(-1, 2)
    # A convex polygon holds a point when the point lies on the same side of every edge.
    left = np.ones(len(points), bool)
    right = np.ones(len(points), bool)
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        side = (b[0] - a[0]) * (points[:, 1] - a[1]) - (b[1] - a[1]) * (points[:, 0] - a[0])
        left &= side >= 0
        right &= side <= 0
    return left | right


def calibrate_camera(viewset: ViewSet) -> CameraCalibration:
    """OpenCV's calibration (pinhole without skew; k1, k2, p1, p2, k3 as OpenCV defines them) on every view
    in which the whole board is found (thesis Sec. 3.1)."""
    warnings = []
    views = detect_boards(viewset, warnings)
    if len(views) < MIN_CAMERA_VIEWS:
        raise CalibrationError(f"only {len(views)} usable image(s) of the board in {viewset.folder}; the camera "
                               f"calibration needs at least {MIN_CAMERA_VIEWS} (better {RECOMMENDED_CAMERA_VIEWS}+) at "
                               "varied distances, tilts and image positions")
    obj = viewset.board.object_points().astype(np.float32)
    try:
        rms, k, dist, rvecs, tvecs, std_intr, _, per_view = cv2.calibrateCameraExtended(
            [obj[v.ids] for v in views], [v.corners.astype(np.float32) for v in views], viewset.image_size, None, None,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV's calibration failed on these views ({exc.err}); take views with the board "
                               "tilted and at different positions") from None
    if not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError("the calibration did not converge to a valid camera (non-finite or negative focal "
                               "length); the views do not constrain it: tilt the board more, cover the image")
    for view, rvec, tvec in zip(views, rvecs, tvecs):
        view.rotation, view.translation = cv2.Rodrigues(rvec)[0], tvec.ravel()
    dist = dist.ravel()[:5]
    cov = coverage(views, viewset.board, viewset.image_size)
    _weak_data_warnings(views, viewset, cov, warnings)
    return CameraCalibration(k, dist, viewset.image_size, float(rms),
                             {v.name: float(e) for v, e in zip(views, per_view.ravel())}, std_intr.ravel()[:9], cov,
                             calibrated_region([v.corners for v in views], viewset.image_size), views,
                             list(viewset.skipped), warnings, viewset.board)


def _weak_data_warnings(views, viewset, cov, warnings):
    if len(views) < RECOMMENDED_CAMERA_VIEWS:
        warnings.append(f"only {len(views)} board views; {RECOMMENDED_CAMERA_VIEWS} or more give stable intrinsics")
    normals = np.array([v.rotation[:, 2] for v in views])
    spread = max(geo.angle_between_deg(a, b) for a, b in itertools.combinations(normals, 2)) if len(views) > 1 else 0.0
    if spread < 15.0:
        warnings.append(f"the board poses are nearly parallel (normals within {spread:.1f} deg); tilt the board "
                        "by 20-40 degrees in different directions, or the focal length is poorly determined")
    names = ("x", "y", "size", "skew")
    weak = [f"{n} {c:.0%}" for n, c in zip(names, cov) if c < 0.5]
    if weak:
        warnings.append("weak coverage of the image by the board (" + ", ".join(weak) + "): move the board to the "
                        "image edges and corners, nearer and farther, and tilt it")
    w, h = viewset.image_size
    small = [v.name for v in views if view_coverage(v, viewset.board, (w, h))[2] < 0.15]
    if small:
        warnings.append(f"the board is small in {len(small)} image(s) ({', '.join(small[:5])}): bring it closer")
    # Edges widen with the board's tilt too; a view is blurred when its edges are much wider than the others'.
    whole = [v for v in views if not viewset.board.charuco]
    widths = np.array([edge_width_px(v.laser_off if v.laser_off is not None else v.image, viewset.board, v.corners)
                       for v in whole])
    limit = max(5.0, 1.6 * float(np.median(widths))) if len(widths) else 0.0
    blurred = [f"{v.name} ({w:.1f} px)" for v, w in zip(whole, widths) if w > limit]
    if blurred:
        warnings.append("blurred board in " + ", ".join(blurred[:5]) + ": focus, or hold the board still")


def solve_pose(view: View, board: Board, camera_matrix, distortion):
    obj = board.object_points()[view.ids]
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, view.corners, camera_matrix, distortion, flags=cv2.SOLVEPNP_IPPE)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(obj, view.corners, camera_matrix, distortion, rvec, tvec,
                                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    except cv2.error:
        ok = False
    if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        raise CalibrationError(f"{view.name}: the board's pose could not be solved (PnP); the corners found do not "
                               "span the board (leave the view out, or show more of the board)")
    view.rotation, view.translation = cv2.Rodrigues(rvec)[0], tvec.ravel()


# ---- laser plane --------------------------------------------------------------------------------------
@dataclass
class LaserPlaneCalibration:
    normal: np.ndarray
    d: float                       # metres; n . X + d = 0 in the camera optical frame
    fit_rms_mm: float
    normal_std_deg: float
    distance_std_mm: float
    points: np.ndarray             # all laser points (camera frame, m)
    pose_of_point: np.ndarray
    views: list
    pose_points: dict              # view name -> points used
    skipped: list
    warnings: list
    board: Board | None = None

    @property
    def residuals_mm(self) -> np.ndarray:
        return (self.points @ self.normal + self.d) * 1000.0


def line_scan_direction(image, laser_off) -> str:
    """rows where the laser line runs more vertically than horizontally in the image, else columns."""
    diff = to_gray(image).astype(np.int16) - (0 if laser_off is None else to_gray(laser_off).astype(np.int16))
    bright = np.argwhere(diff > max(20, np.percentile(diff, 99.5)))
    if len(bright) < 10:
        return "rows"
    spread = np.cov(bright.T.astype(float))
    return "rows" if spread[0, 0] >= spread[1, 1] else "columns"


def laser_points_on_board(view: View, board: Board, camera_matrix, distortion, tracker: TrackerConfig | None = None):
    """The laser line on one board pose as 3D points in the camera frame (eq. 3.4 with the board plane) and
    their image points, kept where the board is white and at least three line sigmas (in mm on the board)
    from a square's edge (an albedo step inside the profile moves its centre, physically so)."""
    config = tracker or TrackerConfig(window=9)
    view.laser_scan = line_scan_direction(view.image, view.laser_off)
    config = TrackerConfig(**{**vars(config), "scan": view.laser_scan})
    line = detect(view.image, config, laser_off=view.laser_off).found()
    if len(line.u) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    uv = np.column_stack([line.u, line.v])
    n, d = geo.board_plane(view.rotation, view.translation)
    points = geo.intersect_rays_with_plane(geo.rays(uv, camera_matrix, distortion), n, d)
    board_xy = ((points - view.translation) @ view.rotation)[:, :2] * 1000.0   # mm in the board frame
    s = board.square_mm
    ic, ir = board.inner
    f = camera_matrix[0, 0]
    width_mm = 3.0 * line.width * points[:, 2] * 1000.0 / f
    inside = np.all(np.isfinite(board_xy), axis=1) & (board_xy[:, 0] > -s) & (board_xy[:, 0] < ic * s) \
        & (board_xy[:, 1] > -s) & (board_xy[:, 1] < ir * s)
    i, j = np.floor(board_xy[:, 0] / s) + 1, np.floor(board_xy[:, 1] / s) + 1
    white = (i + j) % 2 == (0 if _first_square_is_white(view, board, camera_matrix, distortion) else 1)
    to_edge = np.minimum(np.abs(board_xy[:, 0] - np.round(board_xy[:, 0] / s) * s),
                         np.abs(board_xy[:, 1] - np.round(board_xy[:, 1] / s) * s))
    keep = inside & white & (to_edge > width_mm)
    return points[keep], uv[keep]


def _first_square_is_white(view, board, camera_matrix, distortion) -> bool:
    """Whether the square inside the first four corners is the light one (canonical order makes it dark
    on boards with an odd total of squares; on others the image decides)."""
    s = board.square_mm / 1000.0
    centres = np.array([[0.5 * s, 0.5 * s, 0.0], [1.5 * s, 0.5 * s, 0.0]])
    uv = cv2.projectPoints(centres, cv2.Rodrigues(view.rotation)[0], view.translation, camera_matrix, distortion)[0]
    gray = to_gray(view.laser_off if view.laser_off is not None else view.image)
    first, second = (sample_gray(gray, p) for p in uv.reshape(-1, 2))
    return first > second


def calibrate_laser_plane(viewset: ViewSet, camera_matrix, distortion, tracker: TrackerConfig | None = None) -> LaserPlaneCalibration:
    """Thesis Sec. 3.4: per pose the board's pose by PnP, its plane, the traced line back-projected onto it
    (eq. 3.4); one total-least-squares plane through the points of all poses."""
    if viewset.board.charuco:
        raise CalibrationError(f"{viewset.folder}: the laser step needs a plain chessboard (pattern: chessboard); "
                               "ChArUco markers in the white squares break up the laser line's profile")
    warnings = []
    views = detect_boards(viewset, warnings)
    pose_points, used = {}, []
    for view in views:
        solve_pose(view, viewset.board, camera_matrix, distortion)
        pts, view.laser_uv = laser_points_on_board(view, viewset.board, camera_matrix, distortion, tracker)
        if len(pts) < MIN_LASER_POINTS_PER_POSE:
            warnings.append(f"{view.name}: only {len(pts)} laser point(s) on the board's white squares; pose left out "
                            "(is the laser line on the board, and the laser on in this image?)")
            continue
        pose_points[f"{view.name}" if view.name not in pose_points else f"{view.name} ({len(used) + 1})"] = pts
        used.append(view)
    if len(used) < 2:
        raise CalibrationError(f"{len(used)} usable laser pose(s) in {viewset.folder}; the laser plane needs at least 2 "
                               "(better 3-5) board poses with the laser line across the board, tilted differently")
    line_dirs = [np.linalg.svd(p - p.mean(axis=0), full_matrices=False)[2][0] for p in pose_points.values()]
    max_angle = max(geo.angle_between_deg(a, b) for a, b in itertools.combinations(line_dirs, 2))
    if max_angle < MIN_LINE_ANGLE_DEG:
        raise CalibrationError(f"the laser lines of the {len(used)} poses are within {max_angle:.2f} deg of parallel in "
                               "3D: they do not fix the plane's orientation; tilt the board differently between poses "
                               f"(lines at least {MIN_LINE_ANGLE_DEG:g} deg apart, better 20+)")
    points = np.vstack(list(pose_points.values()))
    pose_of_point = np.concatenate([[k] * len(p) for k, p in enumerate(pose_points.values())])
    n, d, s, vt = geo.fit_plane(points)
    spread_mm = s[1] / np.sqrt(len(points)) * 1000.0
    if spread_mm < MIN_PLANE_SPREAD_MM:
        raise CalibrationError(f"the laser points are nearly collinear (spread {spread_mm:.2f} mm across their line): "
                               "move or tilt the board so the lines of the poses lie apart")
    if max_angle < 10.0:
        warnings.append(f"the laser lines of the poses are within {max_angle:.1f} deg of parallel; tilt the board more "
                        "between poses for a well-determined plane")
    residual = points @ n + d
    sigma = float(np.sqrt(np.sum(residual ** 2) / max(len(points) - 3, 1)))
    # TLS normal covariance: sigma^2 / s_k^2 along each in-plane principal direction.
    normal_std = sigma / s[1]
    centre = points.mean(axis=0)
    cov_n = sigma ** 2 * (np.outer(vt[0], vt[0]) / s[0] ** 2 + np.outer(vt[1], vt[1]) / s[1] ** 2)
    distance_std = float(np.sqrt(sigma ** 2 / len(points) + centre @ cov_n @ centre))
    return LaserPlaneCalibration(n, d, float(np.sqrt(np.mean(residual ** 2)) * 1000.0), float(np.degrees(normal_std)),
                                 distance_std * 1000.0, points, pose_of_point, used, pose_points,
                                 list(viewset.skipped), warnings, viewset.board)


# ---- table axis ---------------------------------------------------------------------------------------
@dataclass
class TableAxisCalibration:
    point: np.ndarray              # where the axis meets the plane of the board lying on the table (camera frame, m)
    direction: np.ndarray          # unit, pointing up out of the table
    table_plane: tuple             # (n, d) of the board's face on the table, n pointing up
    residual_mm: float
    commanded_deg: np.ndarray
    recovered_deg: np.ndarray
    circle: dict                   # cross-check: circle through the board origins
    x_axis: np.ndarray             # the board's x axis at table angle 0 (camera frame, perpendicular to the axis)
    views: list
    skipped: list
    warnings: list
    board: Board | None = None
    first_angle_deg: float = 0.0   # the table angle of the first view (commanded and recovered are relative to it)


def camera_frame_motion(r_i, t_i, r_j, t_j):
    """The table's motion from view i to view j in camera coordinates, X_j = R X_i + t: the thesis's relative
    motion (Sec. 3.5) of the inverse poses (camera in board frames), R = R_j R_i^T, t = t_j - R t_i."""
    return geo.relative_motion(r_i.T, -r_i.T @ t_i, r_j.T, -r_j.T @ t_j)


def calibrate_table_axis(viewset: ViewSet, camera_matrix, distortion) -> TableAxisCalibration:
    """Thesis Sec. 3.5 over every pair of table views at once: the axis direction from all rotations
    (eq. 3.5) and its point from all motions (eq. 3.9) by least squares; the circle through the board origins
    as a cross-check; the recovered rotation of each view against the commanded one."""
    if not viewset.board.unambiguous:
        raise CalibrationError(f"board {viewset.board.describe()}: with cols + rows even the board looks the same "
                               "turned by 180 degrees, so views cannot be matched; use a board with an odd total "
                               "(e.g. 8x7 squares)")
    warnings = []
    views = detect_boards(viewset, warnings)
    if len(views) < 3:
        raise CalibrationError(f"{len(views)} usable table view(s) in {viewset.folder}; the axis needs at least 3 "
                               "(better 8+) at angles spread over 90 degrees or more")
    for view in views:
        solve_pose(view, viewset.board, camera_matrix, distortion)
    angles = np.array([v.table_angle_deg for v in views], float)
    pairs = [(i, j) for i, j in itertools.combinations(range(len(views)), 2)
             if abs(_wrap_deg(angles[j] - angles[i])) >= MIN_AXIS_ROTATION_DEG]
    if not pairs:
        raise CalibrationError(f"the table angles ({', '.join(f'{a:g}' for a in angles)}) are all within "
                               f"{MIN_AXIS_ROTATION_DEG:g} deg of each other; rotate the table between views")
    motions = [camera_frame_motion(views[i].rotation, views[i].translation, views[j].rotation, views[j].translation)
               for i, j in pairs]
    direction = geo.rotation_axis_direction([r for r, _ in motions])
    if direction @ views[0].rotation[:, 2] > 0:   # the board's z points into the table; the axis points up
        direction = -direction
    y = geo.rotation_axis_point([r for r, _ in motions], [t for _, t in motions], direction)
    # The table plane: the boards' faces (z_b = 0) averaged over the views; the axis point where they cross.
    normals = np.array([-v.rotation[:, 2] for v in views])
    plane_n = normals.mean(axis=0)
    plane_n /= np.linalg.norm(plane_n)
    plane_d = -float(np.mean([plane_n @ v.translation for v in views]))
    point = y - direction * (plane_n @ y + plane_d) / (plane_n @ direction)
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
    commanded = _wrap_deg(angles - angles[0])
    recovered = commanded + _wrap_deg(recovered - commanded)
    origins = np.array([v.translation for v in views])
    centre, normal, radius, rms = geo.fit_circle_3d(origins)
    circle = {"centre_to_axis_mm": float(geo.point_line_distance(centre, point, direction)[0] * 1000),
              "normal_to_axis_deg": geo.angle_between_deg(normal, direction),
              "radius_mm": radius * 1000, "rms_mm": rms * 1000}
    span = np.ptp(np.unwrap(np.radians(angles)))
    if np.degrees(span) < 90:
        warnings.append(f"the table views span only {np.degrees(span):.0f} deg; 180 deg or more determine the axis "
                        "position much better")
    x_axis = board_x_at_zero(first.rotation, direction, angles[0])
    return TableAxisCalibration(point, direction, (plane_n, plane_d), float(np.sqrt(np.mean(np.concatenate(residuals) ** 2)) * 1000),
                                commanded, recovered, circle, x_axis, views, list(viewset.skipped), warnings,
                                viewset.board, float(angles[0]))


def board_x_at_zero(rotation, direction, angle_deg) -> np.ndarray:
    """The board's x axis (camera frame) turned back from table angle `angle_deg` to 0 and made
    perpendicular to the axis: the table frame's x axis (the reconstruction's object frame)."""
    back, _ = geo.axis_rotation(direction, np.zeros(3), -np.radians(angle_deg))
    x = back @ rotation[:, 0]
    x = x - (x @ direction) * direction
    return x / np.linalg.norm(x)


_wrap_deg = geo.wrap_deg


# ---- what each step stores and prints -----------------------------------------------------------------
def camera_section(cal: CameraCalibration) -> dict:
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    return {"board": cal.board.to_dict(), "rms_reprojection_px": cal.rms_px, "per_image_px": cal.per_image_px,
            "intrinsic_std": dict(zip(names, cal.intrinsic_std.tolist())),
            "coverage": dict(zip(("x", "y", "size", "skew"), cal.coverage)), "images_used": len(cal.views),
            "images_skipped": cal.skipped, "warnings": cal.warnings}


def camera_summary(cal: CameraCalibration) -> str:
    k, std = cal.camera_matrix, cal.intrinsic_std
    worst = max(cal.per_image_px.items(), key=lambda kv: kv[1])
    return "\n".join([
        f"camera: {len(cal.views)} image(s) used, {len(cal.skipped)} skipped; board {cal.board.describe()}",
        f"  fx {k[0, 0]:.2f} +- {std[0]:.2f}  fy {k[1, 1]:.2f} +- {std[1]:.2f}  cx {k[0, 2]:.2f} +- {std[2]:.2f}  "
        f"cy {k[1, 2]:.2f} +- {std[3]:.2f} px",
        "  distortion k1 k2 p1 p2 k3: " + " ".join(f"{x:+.5f}" for x in cal.distortion),
        f"  reprojection RMS {cal.rms_px:.3f} px (worst image {worst[0]}: {worst[1]:.3f} px)",
        "  coverage x {:.0%} y {:.0%} size {:.0%} skew {:.0%}".format(*cal.coverage),
        f"  calibrated region: rows {cal.region['rows'][0]:.0f}-{cal.region['rows'][1]:.0f}, columns "
        f"{cal.region['columns'][0]:.0f}-{cal.region['columns'][1]:.0f} ({cal.region['image_fraction']:.0%} of the image)"]
        + [f"  warning: {w}" for w in cal.warnings])


def laser_section(cal: LaserPlaneCalibration) -> dict:
    return {"normal": cal.normal.tolist(), "d_m": cal.d, "fit_rms_mm": cal.fit_rms_mm,
            "normal_std_deg": cal.normal_std_deg, "distance_std_mm": cal.distance_std_mm,
            "poses": {name: len(p) for name, p in cal.pose_points.items()}, "images_skipped": cal.skipped,
            "warnings": cal.warnings}


def laser_summary(cal: LaserPlaneCalibration) -> str:
    n = cal.normal
    return "\n".join([
        f"laser plane: {len(cal.pose_points)} pose(s), {len(cal.points)} points",
        f"  normal ({n[0]:+.6f}, {n[1]:+.6f}, {n[2]:+.6f}) +- {cal.normal_std_deg:.4f} deg, distance to the camera "
        f"{abs(cal.d) * 1000:.3f} +- {cal.distance_std_mm:.3f} mm",
        f"  fit RMS {cal.fit_rms_mm:.4f} mm"] + [f"  warning: {w}" for w in cal.warnings])


def table_section(cal: TableAxisCalibration) -> dict:
    n, d = cal.table_plane
    return {"point_m": cal.point.tolist(), "direction": cal.direction.tolist(),
            "table_plane": {"normal": n.tolist(), "d_m": d}, "residual_mm": cal.residual_mm,
            "commanded_deg": cal.commanded_deg.tolist(), "recovered_deg": cal.recovered_deg.tolist(),
            "x_axis_at_zero": cal.x_axis.tolist(), "circle_check": cal.circle, "images_skipped": cal.skipped, "warnings": cal.warnings}


def table_summary(cal: TableAxisCalibration) -> str:
    p, a = cal.point * 1000, cal.direction
    err = cal.recovered_deg - cal.commanded_deg
    lines = [f"table axis: {len(cal.views)} view(s)",
             f"  point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm, direction ({a[0]:+.6f}, {a[1]:+.6f}, {a[2]:+.6f})",
             f"  rigid-rotation residual {cal.residual_mm:.4f} mm; recovered - commanded angle: max |{np.max(np.abs(err)):.4f}| deg"]
    if cal.circle:
        lines.append(f"  circle check: centre {cal.circle['centre_to_axis_mm']:.4f} mm from the axis, normal "
                     f"{cal.circle['normal_to_axis_deg']:.4f} deg from it")
    return "\n".join(lines + [f"  warning: {w}" for w in cal.warnings])
