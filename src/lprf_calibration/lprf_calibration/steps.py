"""The three step-wise calibrations (thesis Secs. 3.1, 3.4, 3.5) on folders of images, with the checks
that decide whether the data can give a trustworthy result. The laser-plane step lives in laser_plane."""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lprf import geometry as geo
from lprf.fileio import read_image
from lprf.manifest import read_manifest

from .board import Board, CalibrationError, edge_width_px, find_corners, sampled_poses

MIN_CAMERA_VIEWS = 6          # 9 intrinsic parameters + 6 per view: fewer views leave the distortion unstable
RECOMMENDED_CAMERA_VIEWS = 12
OUTLIER_VIEW_RATIO = 2.5      # a view whose corners fit worse than this times the median view's is left out
CALIBRATION_RESTARTS = 4   # OpenCV's solver started again from its own result, at most this often
RESTART_GAIN = 1e-3        # while a restart lowers the RMS by more than this fraction
MIN_AXIS_ROTATION_DEG = 5.0   # pairs of table views closer than this carry no axis information
RECOMMENDED_TABLE_VIEWS = 8
WARN_AXIS_DIRECTION_STD_DEG = 0.02   # the goals (0.05 deg, 0.1 mm) over 2.5
WARN_AXIS_POSITION_STD_MM = 0.04
WARN_ANGLE_DISAGREEMENT_DEG = 0.1
REFUSE_ANGLE_DISAGREEMENT_DEG = 5.0   # beyond noise: a wrong pose or a wrong angle, and the axis with it
SMALL_BOARD_SIZE = 0.15   # a board covering less of the image (sqrt of its area's share) is small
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
    laser_uv: np.ndarray | None = None   # the laser points kept on the board (laser step), ...
    laser_std_px: np.ndarray | None = None   # ... their position standard deviations across the line ...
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
    intrinsic_cov: np.ndarray      # their 9 x 9 covariance (correlations: fx with the distortion, cx with p1 ...)
    coverage: tuple                # x, y, size, skew in [0, 1]
    region: dict                   # rows / columns spanned by the calibration corners, and their hull
    views: list
    skipped: list
    warnings: list
    board: Board
    left_out: dict = field(default_factory=dict)   # image -> its corners' RMS (px), left out as fitting far worse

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
    return coverage_of([view_coverage(v, board, image_size) for v in views])


def coverage_of(measures) -> tuple:
    """coverage() from the views' own measures (view_coverage)."""
    if not len(measures):
        return (0.0, 0.0, 0.0, 0.0)
    measures = np.asarray(measures)
    span = measures.max(axis=0) - measures.min(axis=0)
    return tuple(float(min(1.0, s / r)) for s, r in zip(span, COVERAGE_RANGES))


class CameraCoverage:
    """The coverage of camera folders whose views are collected one by one: each new view's board is
    measured once, from the corners found when it was stored. A folder is searched whole when it is met
    for the first time (frames stored before, another board or image size) or when its manifest no longer
    holds just one frame more than was counted (frames removed, the folder made anew)."""

    def __init__(self):
        self._counted = {}   # key -> (frames in the manifest, the coverage measures of those with a board)

    def add(self, folder: Path, board: Board, corners, image_size) -> tuple:
        """(coverage, views with a board) once the newest view of `folder` (already stored there), whose
        board search gave `corners` ((corners, ids) or None), is counted."""
        key = (Path(folder).resolve(), board.describe(), tuple(image_size))
        frames = len(read_manifest(folder).frames)
        seen, measures = self._counted.get(key, (None, None))
        if seen != frames - 1:
            views = load_views(folder, board)
            measures = [view_coverage(v, board, views.image_size) for v in detect_boards(views, [])]
        elif corners is not None:
            view = View(name="", image=None, corners=corners[0], ids=corners[1])
            measures = [*measures, view_coverage(view, board, image_size)]
        self._counted[key] = (frames, measures)
        return coverage_of(measures), len(measures)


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
    rms, k, dist, rvecs, tvecs, per_view = _opencv_calibration(views, viewset)
    # Views fitting far worse than the others (blur, a moving board) pull the intrinsics with the weight of
    # good ones (OpenCV weighs every corner alike): they are left out, and the camera calibrated again.
    per_view = per_view.ravel()
    median = float(np.median(per_view))
    worse = per_view > OUTLIER_VIEW_RATIO * median
    left_out = {}
    if worse.any():
        named = ", ".join(f"{v.name} ({e:.3f} px)" for v, e, w in zip(views, per_view, worse) if w)
        fitting = f"their corners fitting worse than {OUTLIER_VIEW_RATIO:g} x the median image's {median:.3f} px"
        rest = [v for v, w in zip(views, worse) if not w]
        rerun, why_kept = None, "as too few would be left"
        if len(rest) >= MIN_CAMERA_VIEWS:
            try:
                rerun = _opencv_calibration(rest, viewset)
            except CalibrationError:   # the first result stands
                why_kept = "as the camera could not be calibrated without them"
        if rerun is None:
            warnings.append(f"image(s) {fitting} kept, {why_kept}: {named}; retake them (blur, a moving board, a "
                            "reflection)")
        else:
            left_out = {v.name: float(e) for v, e, w in zip(views, per_view, worse) if w}
            warnings.append(f"{len(left_out)} image(s) left out, {fitting}: {named} (blur, a moving board, a reflection)")
            views = rest
            rms, k, dist, rvecs, tvecs, per_view = rerun
    for view, rvec, tvec in zip(views, rvecs, tvecs):
        view.rotation, view.translation = cv2.Rodrigues(rvec)[0], tvec.ravel()
    dist = dist.ravel()[:5]
    cov = coverage(views, viewset.board, viewset.image_size)
    _weak_data_warnings(views, viewset, cov, warnings)
    # Its diagonal is OpenCV's stdDeviationsIntrinsics, except where OpenCV's pseudo-inverse of the whole
    # problem drops a poorly determined direction (k3 on a narrow field: 2000 times smaller on a campaign rig).
    intrinsic_cov = intrinsic_covariance(views, viewset.board, k, dist)
    return CameraCalibration(k, dist, viewset.image_size, float(rms),
                             {v.name: float(e) for v, e in zip(views, per_view.ravel())},
                             np.sqrt(np.diag(intrinsic_cov)), intrinsic_cov, cov,
                             calibrated_region([v.corners for v in views], viewset.image_size), views,
                             list(viewset.skipped), warnings, viewset.board, left_out)


def _opencv_calibration(views, viewset) -> tuple:
    """cv2.calibrateCameraExtended on the views' corners: (rms, K, distortion, rvecs, tvecs, per-view RMS).
    Started again from its own result while that lowers the RMS: from
    OpenCV's distortion-free start, strong barrel can leave its solver far from the optimum after its
    iterations (the campaign's strong_barrel retake: 0.735 px and fx 1.2 % off, stating 0.3 %; one restart:
    0.061 px and fx within 0.001 %)."""
    obj = viewset.board.object_points().astype(np.float32)
    objects, images = [obj[v.ids] for v in views], [v.corners.astype(np.float32) for v in views]
    best, k, dist, flags = None, None, None, 0
    try:
        for _ in range(CALIBRATION_RESTARTS + 1):
            fit = cv2.calibrateCameraExtended(objects, images, viewset.image_size, k, dist, flags=flags,
                                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
            if best is not None and not fit[0] < best[0] * (1 - RESTART_GAIN):
                break
            best, k, dist, flags = fit, fit[1].copy(), fit[2].copy(), cv2.CALIB_USE_INTRINSIC_GUESS
    except cv2.error as exc:
        if best is None:
            raise CalibrationError(f"OpenCV's calibration failed on these views ({exc.err}); take views with the "
                                   "board tilted and at different positions") from None
    rms, k, dist, rvecs, tvecs, _, _, per_view = best
    if not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError("the calibration did not converge to a valid camera (non-finite or negative focal "
                               "length); the views do not constrain it: tilt the board more, cover the image")
    return rms, k, dist, rvecs, tvecs, per_view


def intrinsic_covariance(views, board: Board, camera_matrix, distortion) -> np.ndarray:
    """The 9 x 9 covariance of fx, fy, cx, cy, k1, k2, p1, p2, k3 from the corners' reprojection (the
    Gauss-Newton normal matrix of intrinsics and every view's pose, the poses eliminated by their Schur
    complement, scaled by the residual variance): the covariance whose diagonal OpenCV's
    calibrateCameraExtended returns as stdDeviationsIntrinsics, with the correlations it leaves out."""
    obj = board.object_points()
    normal, residuals, count = np.zeros((9, 9)), 0.0, 0
    for v in views:
        rvec = cv2.Rodrigues(v.rotation)[0]
        projected, jac = cv2.projectPoints(obj[v.ids].astype(np.float64), rvec, v.translation.astype(np.float64),
                                           camera_matrix, distortion)
        pose, intr = jac[:, :6], jac[:, 6:15]
        cross = intr.T @ pose
        normal += intr.T @ intr - cross @ np.linalg.solve(pose.T @ pose, cross.T)
        residuals += float(np.sum((projected.reshape(-1, 2) - v.corners) ** 2))
        count += v.corners.size
    dof = count - 9 - 6 * len(views)
    cov = np.linalg.pinv(normal) * residuals / max(dof, 1)
    return 0.5 * (cov + cov.T)     # the pseudo-inverse leaves it asymmetric by up to 2e-5 (relative)


def small_board_views(views, viewset) -> list:
    """The names of the views in which the board covers under SMALL_BOARD_SIZE of the image (ROS
    camera_calibration's size measure): their poses are noisy."""
    return [v.name for v in views if view_coverage(v, viewset.board, viewset.image_size)[2] < SMALL_BOARD_SIZE]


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
    small = small_board_views(views, viewset)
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


def with_intrinsics(camera_matrix, distortion, deltas):
    """The camera model with fx, fy, cx, cy, k1, k2, p1, p2, k3 moved by `deltas`."""
    k, dist = camera_matrix.astype(float).copy(), np.asarray(distortion, float).ravel().copy()
    k[0, 0] += deltas[0]
    k[1, 1] += deltas[1]
    k[0, 2] += deltas[2]
    k[1, 2] += deltas[3]
    moved = min(len(dist), len(deltas) - 4)    # a model of more coefficients keeps the rest
    dist[:moved] += deltas[4:4 + moved]
    return k, dist


def intrinsic_spread(estimate, camera_matrix, distortion, intrinsic_cov):
    """How far an estimate (a function of the camera model returning a vector) moves under the camera
    model's uncertainty: the share of its error that the camera model leaves in every view alike, which no
    spread over views can show. The model is moved along each column of a square-root factor of the
    covariance (its principal axes, each by its standard deviation: the correlations kept) and the moves are
    summed in quadrature. `intrinsic_cov`: 9 x 9, or the standard deviations alone (taken as independent);
    None: None."""
    if intrinsic_cov is None:
        return None
    cov = np.asarray(intrinsic_cov, float)
    cov = np.diag(cov ** 2) if cov.ndim == 1 else cov
    size = 4 + len(np.ravel(distortion))
    cov = cov[:size, :size]
    scale = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    held = scale > 0          # intrinsics the calibration held fixed move nowhere
    if not held.any():
        return np.zeros_like(np.asarray(estimate(camera_matrix, distortion), float))
    # On the correlation matrix (the units differ by orders); rounding's tiny negative eigenvalues dropped.
    corr = cov[np.ix_(held, held)] / np.outer(scale[held], scale[held])
    eigenvalues, axes = np.linalg.eigh(0.5 * (corr + corr.T))
    factor = axes * np.sqrt(np.clip(eigenvalues, 0.0, None)) * scale[held][:, None]
    base = np.asarray(estimate(camera_matrix, distortion), float)
    shifts = []
    for column in factor.T:
        deltas = np.zeros(9)
        deltas[np.flatnonzero(held)] = column
        shifts.append(np.asarray(estimate(*with_intrinsics(camera_matrix, distortion, deltas)), float) - base)
    return np.sqrt(np.sum(np.square(shifts), axis=0))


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


# The laser-plane step (its own module) is called through here by the CLI, the node and the benchmarks.
from .laser_plane import LaserPlaneCalibration, calibrate_laser_plane, laser_section, laser_summary  # noqa: E402,F401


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
    std: dict = field(default_factory=dict)   # direction_deg, position_mm, and their sources (_axis_pose_spread ...)


def camera_frame_motion(r_i, t_i, r_j, t_j):
    """The table's motion from view i to view j in camera coordinates, X_j = R X_i + t: the thesis's relative
    motion (Sec. 3.5) of the inverse poses (camera in board frames), R = R_j R_i^T, t = t_j - R t_i."""
    return geo.relative_motion(r_i.T, -r_i.T @ t_i, r_j.T, -r_j.T @ t_j)


def calibrate_table_axis(viewset: ViewSet, camera_matrix, distortion, intrinsic_cov=None) -> TableAxisCalibration:
    """Thesis Sec. 3.5 over every pair of table views at once: the axis direction from all rotations
    (eq. 3.5) and its point from all motions (eq. 3.9) by least squares; the circle through the board origins
    as a cross-check; the recovered rotation of each view against the commanded one. Its uncertainty: the
    larger of the spread when each view is left out and the spread when every board pose moves by its own
    uncertainty, combined with what the camera model's uncertainty (`intrinsic_cov`, the camera step's covariance)
    moves it by."""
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
    if not any(abs(_wrap_deg(b - a)) >= MIN_AXIS_ROTATION_DEG for a, b in itertools.combinations(angles, 2)):
        raise CalibrationError(f"the table angles ({', '.join(f'{a:g}' for a in angles)}) are all within "
                               f"{MIN_AXIS_ROTATION_DEG:g} deg of each other; rotate the table between views")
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
    commanded = _wrap_deg(angles - angles[0])
    recovered = commanded + _wrap_deg(recovered - commanded)
    disagreement = np.abs(recovered - commanded)
    if disagreement.max() > REFUSE_ANGLE_DISAGREEMENT_DEG:
        worst = views[int(np.argmax(disagreement))].name
        # Angles count from the first view: when most views disagree, the first view, or the angles' sense.
        reversed_sense = np.max(np.abs(_wrap_deg(recovered + commanded))) <= REFUSE_ANGLE_DISAGREEMENT_DEG
        hint = ("the table turns the other way than its angles say (counter-clockwise seen from above is "
                "positive): negate the angles" if reversed_sense else
                f"check {views[0].name}, the first view, which the others are measured from"
                if np.mean(disagreement[1:] > REFUSE_ANGLE_DISAGREEMENT_DEG) > 0.5 else
                f"check {worst} and its angle, or leave it out")
        raise CalibrationError(f"the board's turn disagrees with the commanded table angle by {disagreement.max():.1f} deg "
                               f"at {worst} (limit {REFUSE_ANGLE_DISAGREEMENT_DEG:g}): a board found wrongly, a slipped "
                               f"board, or a wrong angle (table_angle_deg in the manifest, the table's gear ratio); {hint}")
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
    left_out = _axis_jackknife(views, angles, direction, point)
    poses = _axis_pose_spread(views, viewset.board, angles, direction, point, camera_matrix, distortion)
    # The larger of the views' spread and the corners' noise (either may miss what the other shows), then
    # what the camera model adds.
    std = {key: max(left_out.get(key, 0.0), poses[key]) for key in ("direction_deg", "position_mm")}
    std.update(from_views=left_out, from_board_poses=poses)
    model = _axis_intrinsic_spread(views, viewset.board, angles, direction, point, camera_matrix, distortion, intrinsic_cov)
    if model is not None:
        std["direction_deg"] = float(np.hypot(std["direction_deg"], model[0]))
        std["position_mm"] = float(np.hypot(std["position_mm"], model[1]))
        std["from_camera_model"] = {"direction_deg": float(model[0]), "position_mm": float(model[1])}
    result = TableAxisCalibration(point, direction, (plane_n, plane_d),
                                  float(np.sqrt(np.mean(np.concatenate(residuals) ** 2)) * 1000), commanded, recovered,
                                  circle, x_axis, views, list(viewset.skipped), warnings, viewset.board, float(angles[0]),
                                  std)
    _axis_warnings(result, viewset)
    return result


def axis_from_views(views, angles) -> tuple:
    """The axis direction (up out of the table), its point on the table-top plane and that plane (n, d), from
    every pair of views turned at least MIN_AXIS_ROTATION_DEG apart."""
    pairs = [(i, j) for i, j in itertools.combinations(range(len(views)), 2)
             if abs(_wrap_deg(angles[j] - angles[i])) >= MIN_AXIS_ROTATION_DEG]
    motions = [camera_frame_motion(views[i].rotation, views[i].translation, views[j].rotation, views[j].translation)
               for i, j in pairs]
    direction = geo.rotation_axis_direction([r for r, _ in motions])
    if direction @ views[0].rotation[:, 2] > 0:   # the board's z points into the table; the axis points up
        direction = -direction
    y = geo.rotation_axis_point([r for r, _ in motions], [t for _, t in motions], direction)
    point, table_plane = axis_at_table_top([(v.rotation, v.translation) for v in views], direction, y)
    return direction, point, table_plane


def axis_at_table_top(poses, direction, on_axis) -> tuple:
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
        return [np.degrees(np.arctan2(np.linalg.norm(np.cross(a, direction)), a @ direction)),
                *((p - point) @ np.array([e1, e2]).T * 1000.0)]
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
    return {"direction_deg": float(np.degrees(np.sqrt(np.sum(np.var(tilts, axis=0))))),
            "position_mm": float(np.sqrt(np.sum(np.var(shifts, axis=0))) * 1000.0)}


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
        if not any(abs(_wrap_deg(b - a)) >= MIN_AXIS_ROTATION_DEG for a, b in itertools.combinations(rest, 2)):
            return {}
        tilt, shift = _axis_moved(*axis_from_views([views[i] for i in keep], rest)[:2], point, (e1, e2))
        tilts.append(tilt)
        shifts.append(shift)
    factor = (len(views) - 1) / len(views)
    tilts, shifts = np.array(tilts), np.array(shifts)
    return {"direction_deg": float(np.degrees(np.sqrt(factor * np.sum((tilts - tilts.mean(0)) ** 2)))),
            "position_mm": float(np.sqrt(factor * np.sum((shifts - shifts.mean(0)) ** 2)) * 1000.0)}


def _axis_warnings(cal: TableAxisCalibration, viewset):
    """The table step's weak-data warnings, as the camera step has them."""
    warnings = cal.warnings
    if len(cal.views) < RECOMMENDED_TABLE_VIEWS:
        warnings.append(f"only {len(cal.views)} table views; {RECOMMENDED_TABLE_VIEWS} or more, spread over 360 deg, "
                        "give a stable axis")
    std = cal.std
    if (std["direction_deg"] > WARN_AXIS_DIRECTION_STD_DEG or std["position_mm"] > WARN_AXIS_POSITION_STD_MM):
        warnings.append(f"the table axis is uncertain: direction +- {std['direction_deg']:.3f} deg, position +- "
                        f"{std['position_mm']:.3f} mm (limits {WARN_AXIS_DIRECTION_STD_DEG:g} deg, "
                        f"{WARN_AXIS_POSITION_STD_MM:g} mm): take more table angles over a full turn, with the board "
                        "larger in the image")
    angle_error = np.max(np.abs(cal.recovered_deg - cal.commanded_deg))
    if angle_error > WARN_ANGLE_DISAGREEMENT_DEG:
        warnings.append(f"the board's turn disagrees with the commanded table angle by up to {angle_error:.3f} deg: the "
                        "board slipped, the table's zero or gear ratio is off, or the angles were recorded wrongly")
    small = small_board_views(cal.views, viewset)
    if small:
        warnings.append(f"the board on the table is small in {len(small)} view(s): its poses, and so the axis, are noisy; "
                        "use a larger board or bring the camera closer")
    if cal.circle and cal.circle["centre_to_axis_mm"] > max(0.2, 4 * std.get("position_mm", 0.0)):
        warnings.append(f"the circle through the board origins is centred {cal.circle['centre_to_axis_mm']:.3f} mm from "
                        "the axis: the table's motion is not a pure rotation (wobble or slip)")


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
            "intrinsic_covariance": cal.intrinsic_cov.tolist(),
            "coverage": dict(zip(("x", "y", "size", "skew"), cal.coverage)), "images_used": len(cal.views),
            "images_skipped": cal.skipped, "images_left_out_px": cal.left_out, "warnings": cal.warnings}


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


def table_section(cal: TableAxisCalibration) -> dict:
    n, d = cal.table_plane
    return {"point_m": cal.point.tolist(), "direction": cal.direction.tolist(),
            "table_plane": {"normal": n.tolist(), "d_m": d}, "residual_mm": cal.residual_mm,
            "commanded_deg": cal.commanded_deg.tolist(), "recovered_deg": cal.recovered_deg.tolist(),
            "x_axis_at_zero": cal.x_axis.tolist(), "circle_check": cal.circle, "std": cal.std,
            "images_skipped": cal.skipped, "warnings": cal.warnings}


def table_summary(cal: TableAxisCalibration) -> str:
    p, a = cal.point * 1000, cal.direction
    err = cal.recovered_deg - cal.commanded_deg
    lines = [f"table axis: {len(cal.views)} view(s)",
             f"  point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm, direction ({a[0]:+.6f}, {a[1]:+.6f}, {a[2]:+.6f})",
             f"  rigid-rotation residual {cal.residual_mm:.4f} mm; recovered - commanded angle: max |{np.max(np.abs(err)):.4f}| deg"]
    source = "views, board poses and camera model" if "from_camera_model" in cal.std else "views and board poses"
    lines.append(f"  uncertainty ({source}): direction +- {cal.std['direction_deg']:.4f} deg, position +- "
                 f"{cal.std['position_mm']:.4f} mm")
    if cal.circle:
        lines.append(f"  circle check: centre {cal.circle['centre_to_axis_mm']:.4f} mm from the axis, normal "
                     f"{cal.circle['normal_to_axis_deg']:.4f} deg from it")
    return "\n".join(lines + [f"  warning: {w}" for w in cal.warnings])
