"""The camera step (thesis Sec. 3.1): intrinsics and distortion from board views, with the checks that decide
whether the views can give a trustworthy model (coverage, view outliers, weak data), its uncertainty,
its calibration-file section and printed summary."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from lprf import geometry as geo
from lprf.camera_model import CameraModel
from lprf.manifest import read_manifest

from .board import Board, CalibrationError, edge_width_px
from .board_views import View, ViewSet, detect_boards, load_views

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

MIN_CAMERA_VIEWS = 6  # 9 intrinsic parameters + 6 per view: fewer views leave the distortion unstable
RECOMMENDED_CAMERA_VIEWS = 12
OUTLIER_VIEW_RATIO = 2.5  # a view whose corners fit worse than this times the median view's is left out
CALIBRATION_RESTARTS = 4  # OpenCV's solver started again from its own result, at most this often
RESTART_GAIN = 1e-3  # while a restart lowers the RMS by more than this fraction
SMALL_BOARD_SIZE = 0.15  # a board covering less of the image (sqrt of its area's share) is small
COVERAGE_RANGES = (
    0.7,
    0.7,
    0.4,
    0.5,
)  # x, y, size, skew spans that count as full coverage (as ROS's camera_calibration)


@dataclass
class CameraCalibration:
    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_size: tuple
    rms_px: float
    per_image_px: dict
    intrinsic_std: np.ndarray  # fx, fy, cx, cy, k1, k2, p1, p2, k3
    intrinsic_cov: np.ndarray  # their 9 x 9 covariance (correlations: fx with the distortion, cx with p1 ...)
    coverage: tuple  # x, y, size, skew in [0, 1]
    region: dict  # rows / columns spanned by the calibration corners, and their hull
    views: list
    skipped: list
    warnings: list
    board: Board
    left_out: dict = field(default_factory=dict)  # image -> its corners' RMS (px), left out as fitting far worse

    def camera_model(self) -> CameraModel:
        return CameraModel(self.image_size[0], self.image_size[1], self.camera_matrix, self.distortion)


def view_coverage(view: View, board: Board, image_size: tuple) -> tuple:
    """ROS camera_calibration's measures of one view: x, y of the board's centre (0..1), its size
    (sqrt of its area over the image's) and skew (how far the corner angle is from 90 degrees). The board's
    outline comes from the homography of the corners found, so partial (ChArUco) views count too."""
    w, h = image_size
    plane = board.object_points()[:, :2]
    homography = cv2.findHomography(plane[view.ids], view.corners)[0]
    if homography is None:  # degenerate corners (find_corners refuses collinear ones): measure what was found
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


def coverage(views: list[View], board: Board, image_size: tuple) -> tuple:
    """Per measure, the span covered by the views over the span that counts as enough, capped at 1."""
    return coverage_of([view_coverage(v, board, image_size) for v in views])


def coverage_of(measures: Sequence[tuple]) -> tuple:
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

    def __init__(self) -> None:
        self._counted = {}  # key -> (frames in the manifest, the coverage measures of those with a board)

    def add(
        self, folder: Path, board: Board, corners: tuple[np.ndarray, np.ndarray] | None, image_size: tuple
    ) -> tuple:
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


def calibrated_region(corner_sets: list[np.ndarray], image_size: tuple) -> dict:
    points = np.vstack(corner_sets)
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2)
    return {
        "rows": [float(points[:, 1].min()), float(points[:, 1].max())],
        "columns": [float(points[:, 0].min()), float(points[:, 0].max())],
        "hull": hull.astype(float).round(2).tolist(),
        "image_fraction": float(cv2.contourArea(hull) / (image_size[0] * image_size[1])),
    }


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
        raise CalibrationError(
            f"only {len(views)} usable image(s) of the board in {viewset.folder}; the camera "
            f"calibration needs at least {MIN_CAMERA_VIEWS} (better {RECOMMENDED_CAMERA_VIEWS}+) at "
            "varied distances, tilts and image positions"
        )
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
            except CalibrationError:  # the first result stands
                why_kept = "as the camera could not be calibrated without them"
        if rerun is None:
            warnings.append(
                f"image(s) {fitting} kept, {why_kept}: {named}; retake them (blur, a moving board, a reflection)"
            )
        else:
            left_out = {v.name: float(e) for v, e, w in zip(views, per_view, worse) if w}
            warnings.append(
                f"{len(left_out)} image(s) left out, {fitting}: {named} (blur, a moving board, a reflection)"
            )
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
    return CameraCalibration(
        k,
        dist,
        viewset.image_size,
        float(rms),
        {v.name: float(e) for v, e in zip(views, per_view.ravel())},
        np.sqrt(np.diag(intrinsic_cov)),
        intrinsic_cov,
        cov,
        calibrated_region([v.corners for v in views], viewset.image_size),
        views,
        list(viewset.skipped),
        warnings,
        viewset.board,
        left_out,
    )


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
            fit = cv2.calibrateCameraExtended(
                objects,
                images,
                viewset.image_size,
                k,
                dist,
                flags=flags,
                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
            )
            if best is not None and not fit[0] < best[0] * (1 - RESTART_GAIN):
                break
            best, k, dist, flags = fit, fit[1].copy(), fit[2].copy(), cv2.CALIB_USE_INTRINSIC_GUESS
    except cv2.error as exc:
        if best is None:
            raise CalibrationError(
                f"OpenCV's calibration failed on these views ({exc.err}); take views with the "
                "board tilted and at different positions"
            ) from None
    rms, k, dist, rvecs, tvecs, _, _, per_view = best
    if not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(
            "the calibration did not converge to a valid camera (non-finite or negative focal "
            "length); the views do not constrain it: tilt the board more, cover the image"
        )
    return rms, k, dist, rvecs, tvecs, per_view


def intrinsic_covariance(
    views: list[View], board: Board, camera_matrix: np.ndarray, distortion: np.ndarray
) -> np.ndarray:
    """The 9 x 9 covariance of fx, fy, cx, cy, k1, k2, p1, p2, k3 from the corners' reprojection (the
    Gauss-Newton normal matrix of intrinsics and every view's pose, the poses eliminated by their Schur
    complement, scaled by the residual variance): the covariance whose diagonal OpenCV's
    calibrateCameraExtended returns as stdDeviationsIntrinsics, with the correlations it leaves out."""
    obj = board.object_points()
    normal, residuals, count = np.zeros((9, 9)), 0.0, 0
    for v in views:
        rvec = cv2.Rodrigues(v.rotation)[0]
        projected, jac = cv2.projectPoints(
            obj[v.ids].astype(np.float64), rvec, v.translation.astype(np.float64), camera_matrix, distortion
        )
        pose, intr = jac[:, :6], jac[:, 6:15]
        cross = intr.T @ pose
        normal += intr.T @ intr - cross @ np.linalg.solve(pose.T @ pose, cross.T)
        residuals += float(np.sum((projected.reshape(-1, 2) - v.corners) ** 2))
        count += v.corners.size
    dof = count - 9 - 6 * len(views)
    cov = np.linalg.pinv(normal) * residuals / max(dof, 1)
    return 0.5 * (cov + cov.T)  # the pseudo-inverse leaves it asymmetric by up to 2e-5 (relative)


def small_board_views(views: list[View], viewset: ViewSet) -> list:
    """The names of the views in which the board covers under SMALL_BOARD_SIZE of the image (ROS
    camera_calibration's size measure): their poses are noisy."""
    return [v.name for v in views if view_coverage(v, viewset.board, viewset.image_size)[2] < SMALL_BOARD_SIZE]


def _weak_data_warnings(views, viewset, cov, warnings):
    if len(views) < RECOMMENDED_CAMERA_VIEWS:
        warnings.append(f"only {len(views)} board views; {RECOMMENDED_CAMERA_VIEWS} or more give stable intrinsics")
    normals = np.array([v.rotation[:, 2] for v in views])
    spread = max(geo.angle_between_deg(a, b) for a, b in itertools.combinations(normals, 2)) if len(views) > 1 else 0.0
    if spread < 15.0:
        warnings.append(
            f"the board poses are nearly parallel (normals within {spread:.1f} deg); tilt the board "
            "by 20-40 degrees in different directions, or the focal length is poorly determined"
        )
    names = ("x", "y", "size", "skew")
    weak = [f"{n} {c:.0%}" for n, c in zip(names, cov) if c < 0.5]
    if weak:
        warnings.append(
            "weak coverage of the image by the board (" + ", ".join(weak) + "): move the board to the "
            "image edges and corners, nearer and farther, and tilt it"
        )
    small = small_board_views(views, viewset)
    if small:
        warnings.append(f"the board is small in {len(small)} image(s) ({', '.join(small[:5])}): bring it closer")
    # Edges widen with the board's tilt too; a view is blurred when its edges are much wider than the others'.
    whole = [v for v in views if not viewset.board.charuco]
    widths = np.array(
        [edge_width_px(v.laser_off if v.laser_off is not None else v.image, viewset.board, v.corners) for v in whole]
    )
    limit = max(5.0, 1.6 * float(np.median(widths))) if len(widths) else 0.0
    blurred = [f"{v.name} ({w:.1f} px)" for v, w in zip(whole, widths) if w > limit]
    if blurred:
        warnings.append("blurred board in " + ", ".join(blurred[:5]) + ": focus, or hold the board still")


def with_intrinsics(
    camera_matrix: np.ndarray, distortion: np.ndarray, deltas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The camera model with fx, fy, cx, cy, k1, k2, p1, p2, k3 moved by `deltas`."""
    k, dist = camera_matrix.astype(float).copy(), np.asarray(distortion, float).ravel().copy()
    k[0, 0] += deltas[0]
    k[1, 1] += deltas[1]
    k[0, 2] += deltas[2]
    k[1, 2] += deltas[3]
    moved = min(len(dist), len(deltas) - 4)  # a model of more coefficients keeps the rest
    dist[:moved] += deltas[4 : 4 + moved]
    return k, dist


def intrinsic_spread(
    estimate: Callable[[np.ndarray, np.ndarray], ArrayLike],
    camera_matrix: np.ndarray,
    distortion: np.ndarray,
    intrinsic_cov: np.ndarray | None,
) -> np.ndarray | None:
    """How far an estimate (a function of the camera model returning a vector) moves under the camera
    model's uncertainty: the share of its error that the camera model leaves in every view alike, which no
    spread over views can show. The model is moved along each column of a square-root factor of the
    covariance (its principal axes, each by its standard deviation: the correlations kept) and the moves are
    summed in quadrature. `intrinsic_cov`: 9 x 9, or the standard deviations alone (taken as independent);
    None: None."""
    if intrinsic_cov is None:
        return None
    cov = np.asarray(intrinsic_cov, float)
    cov = np.diag(cov**2) if cov.ndim == 1 else cov
    size = 4 + len(np.ravel(distortion))
    cov = cov[:size, :size]
    scale = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    held = scale > 0  # intrinsics the calibration held fixed move nowhere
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


# ---- what each step stores and prints -----------------------------------------------------------------
def camera_section(cal: CameraCalibration) -> dict:
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    return {
        "board": cal.board.to_dict(),
        "rms_reprojection_px": cal.rms_px,
        "per_image_px": cal.per_image_px,
        "intrinsic_std": dict(zip(names, cal.intrinsic_std.tolist())),
        "intrinsic_covariance": cal.intrinsic_cov.tolist(),
        "coverage": dict(zip(("x", "y", "size", "skew"), cal.coverage)),
        "images_used": len(cal.views),
        "images_skipped": cal.skipped,
        "images_left_out_px": cal.left_out,
        "warnings": cal.warnings,
    }


def camera_summary(cal: CameraCalibration) -> str:
    k, std = cal.camera_matrix, cal.intrinsic_std
    worst = max(cal.per_image_px.items(), key=lambda kv: kv[1])
    return "\n".join(
        [
            f"camera: {len(cal.views)} image(s) used, {len(cal.skipped)} skipped; board {cal.board.describe()}",
            f"  fx {k[0, 0]:.2f} +- {std[0]:.2f}  fy {k[1, 1]:.2f} +- {std[1]:.2f}  cx {k[0, 2]:.2f} +- {std[2]:.2f}  "
            f"cy {k[1, 2]:.2f} +- {std[3]:.2f} px",
            "  distortion k1 k2 p1 p2 k3: " + " ".join(f"{x:+.5f}" for x in cal.distortion),
            f"  reprojection RMS {cal.rms_px:.3f} px (worst image {worst[0]}: {worst[1]:.3f} px)",
            "  coverage x {:.0%} y {:.0%} size {:.0%} skew {:.0%}".format(*cal.coverage),
            f"  calibrated region: rows {cal.region['rows'][0]:.0f}-{cal.region['rows'][1]:.0f}, columns "
            f"{cal.region['columns'][0]:.0f}-{cal.region['columns'][1]:.0f} ({cal.region['image_fraction']:.0%} of "
            "the image)",
        ]
        + [f"  warning: {w}" for w in cal.warnings]
    )
