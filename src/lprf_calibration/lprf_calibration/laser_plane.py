"""The laser-plane step (thesis Sec. 3.4), made robust for any rig: per board pose the traced line is
back-projected onto the board's plane (eq. 3.4), every point that lies on the board is used (white squares,
black squares and the white margin, away from the albedo steps between them), each weighted by its own
noise; one plane through the points of all poses by RANSAC and then an iteratively reweighted total least
squares; every rejected point is counted with its reason, and the fit's quality is judged against what the
line's width and the board's size allow."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from lprf import geometry as geo
from lprf_tracker import LinePoints, TrackerConfig, detect
from lprf_tracker.core import to_intensity

from .board import Board, CalibrationError, first_square_is_light, sampled_poses, to_gray

if TYPE_CHECKING:
    from .board_views import View, ViewSet

MIN_LASER_POINTS_PER_POSE = 20
MIN_LINE_ANGLE_DEG = 2.0  # laser lines of all poses within this of parallel: the plane is not determined
WARN_LINE_ANGLE_DEG = 10.0
EDGE_CLEARANCE_SIGMAS = 3.0  # points this many line sigmas (on the board) from the outline (and, on the
# plain difference, from any albedo step) are left out
OUTLIER_SCALES = 5.0  # a point farther off the plane than this many robust scales is an outlier
MAX_POSE_OUTLIER_FRACTION = 0.5  # a pose losing more of its points than this has a wrong board pose: left out
LEFT_OUT_FEW = "in a pose left out for too few points"
LEFT_OUT_OFF_PLANE = "in a pose left out for most of its points off the plane"
WARN_OUTLIER_FRACTION = 0.1
# The fit RMS against the line's own width on the board (its Gaussian sigma in mm): sub-pixel tracking
# leaves a small fraction of it; residuals of the width itself mean the poses or the camera model are wrong.
WARN_RMS_OF_LINE_SIGMA = 0.25
REFUSE_RMS_OF_LINE_SIGMA = 1.0
REFUSE_RMS_MM = 1.0  # and never a fit RMS of millimetres, whatever the line's width
# Of a fit RMS over WARN_RMS_MM, the part the poses' lines leave off one plane (their trends: a wrong board
# pose or camera model, which biases the plane) refuses it over REFUSE_TREND_MM; the lines' own scatter
# (a wide or speckled line: noise, which the points average) warns, the plane's uncertainty carrying it.
WARN_RMS_MM = 0.5
REFUSE_TREND_MM = 0.5
WARN_NORMAL_STD_DEG = 0.04  # the goal (0.1 deg) over 2.5: an error past the goal is then a 2.5-sigma event
REFUSE_NORMAL_STD_DEG = 0.5  # five times the goal: no use to a scan
MIN_SPREAD_OF_BOARD = 0.03  # the points' RMS spread across their main direction, of the board's shorter side
WARN_DISTANCE_STD_MM = 0.04  # likewise for the goal of 0.1 mm
MIN_LINE_COVERAGE = 0.3  # a pose whose points span less of the board than this along the line
RANSAC_ITERATIONS = 300
RANSAC_THRESHOLD_SIGMAS = 3.0  # line sigmas on the board: what the RANSAC start counts as on the plane
EDGE_CLEARANCE_PX = 2.0  # normalised by the albedo: a square edge only disturbs where the lens blurs it
MIN_AMBIENT_DN = 8.0  # the white squares in the laser-off frame: darker, the albedo is not divided out
MAX_ALBEDO_GAIN = 20.0
BAND_SIGMAS = 4.0  # the normalised image is searched this many line sigmas (and a few px) around
BAND_MARGIN_PX = 3.0  # the line found on the plain difference
MIN_POINTS_OWN_NOISE = 30  # a kind of surface with this many inliers gets its own shared noise
FAINT_ON_DARK = "too faint for the noise of its square (the gain that lifts a dark square lifts its noise too)"
DARK_GAIN = 2.0  # a board pixel lifted more than this by the albedo's division lies on a black square
MIN_DARK_PIXELS = 500  # black-square pixels enough to measure their own noise on
FULL_SCALE_DN = 255  # the normalised image's: a peak clipped there is no measure of the line's strength
DETECTION_SIGMAS = 6.0  # a line's peak must stand this many noise sigmas of the laser-on/off difference
# Within the band the line is already known to cross, a point need only stand clear of the band's noise:
# the largest of ~30 noise pixels a row is ~2.5 sigmas, and 4 sigmas leaves about one false peak in 1000 rows.
BAND_DETECTION_SIGMAS = 4.0


@dataclass
class PoseObservation:
    """The laser points of one board pose and what was left out of them."""

    name: str
    points: np.ndarray  # camera frame, m
    uv: np.ndarray  # image, px
    std_px: np.ndarray  # each point's position standard deviation across the line, px
    motion: np.ndarray  # how the 3D point moves per px across the line (m/px, camera frame)
    surface: np.ndarray  # 'white', 'black' or 'margin' per point
    line_sigma_mm: float  # the line's Gaussian sigma on the board ...
    line_sigma_px: float  # ... and in the image, along the tracker's scan
    line_extent_mm: float  # how much of the line lies on the board (its longest chord through the points)
    rejected: dict = field(default_factory=dict)  # reason -> count
    note: str = ""  # why few points could be used, when the image says why (a dark board)


@dataclass
class LaserPlaneCalibration:
    normal: np.ndarray
    d: float  # metres; n . X + d = 0 in the camera optical frame
    fit_rms_mm: float  # weighted by each point's inverse variance, as the fit
    normal_std_deg: float
    distance_std_mm: float
    points: np.ndarray  # the inlier laser points (camera frame, m)
    pose_of_point: np.ndarray
    views: list
    pose_points: dict  # pose name -> inlier points
    skipped: list
    warnings: list
    board: Board | None = None
    point_std_mm: np.ndarray | None = None  # each inlier's standard deviation off the plane, mm
    rejected: dict = field(default_factory=dict)  # reason -> count, over all poses
    poses: list = field(default_factory=list)  # per pose: name, points, inliers, rms, mean residual
    line_sigma_mm: float = 0.0
    line_sigma_px: float = 0.0  # the line's Gaussian sigma in the image (median over the poses)
    jackknife: dict = field(default_factory=dict)  # the spreads behind the uncertainty: poses left out in turn,
    # from_board_poses, from_camera_model

    @property
    def residuals_mm(self) -> np.ndarray:
        return (self.points @ self.normal + self.d) * 1000.0


def line_scan_direction(image: np.ndarray, laser_off: np.ndarray | None) -> str:
    """rows where the laser line runs more vertically than horizontally in the image, else columns."""
    diff = to_gray(image).astype(np.int16) - (0 if laser_off is None else to_gray(laser_off).astype(np.int16))
    bright = np.argwhere(diff > max(20, np.percentile(diff, 99.5)))
    if len(bright) < 10:
        return "rows"
    spread = np.cov(bright.T.astype(float))
    return "rows" if spread[0, 0] >= spread[1, 1] else "columns"


def observe_pose(
    view: View,
    board: Board,
    camera_matrix: np.ndarray,
    distortion: np.ndarray,
    tracker: TrackerConfig | None = None,
) -> PoseObservation:
    """The laser line on one board pose as 3D points on the board's plane (eq. 3.4), kept where they lie on
    the board (inside its outline, the margin included) and away from every albedo step (square edges, the
    squares' border with the margin, the board's outline): a step inside the profile moves its centre."""
    view.laser_scan = line_scan_direction(view.image, view.laser_off)
    config = TrackerConfig(**{**vars(tracker or TrackerConfig()), "scan": view.laser_scan})
    # First the line on the laser-on minus laser-off image: reliable where the board is white. The faint
    # line on the black squares is found within 6 sigmas of that difference's own noise.
    pair = LaserPair.of(view, config.channel) if view.laser_off is not None else None
    noise = difference_noise(pair.difference, pair.hull) if pair is not None else None
    floor = DETECTION_SIGMAS * noise if noise is not None else config.min_peak
    line = detect(view.image, TrackerConfig(**{**vars(config), "min_peak": floor}), laser_off=view.laser_off)
    on_board = board_mask(view, board, camera_matrix, distortion)
    normalised = albedo_normalised(pair, on_board, config.saturation) if pair is not None else None
    band = line_band(line) if normalised is not None else None
    note = ""
    if normalised is None and pair is not None and on_board.any():
        note = (
            f"its white squares are {white_level(pair.off, on_board):.0f} DN in the laser-off frame, under "
            f"the {MIN_AMBIENT_DN:g} DN the board's albedo can be divided out at, so the points near the squares' "
            "edges and most of those on the black squares are lost: light the board more, or expose longer"
        )
    std_scale = None
    if band is not None:
        # Then the albedo-normalised image, searched only in a band around that line: lifted by the gain,
        # the noise of the black squares would otherwise outshine the line in rows it crosses on black.
        # The masked image has no background left to measure the noise on: the difference's noise over the
        # board (gain 1) is given, and the black squares' points are scaled by their gain below.
        image, gain = normalised
        image = np.where(band if view.laser_scan == "rows" else band.T, image, 0).astype(np.uint8)
        line = detect(image, TrackerConfig(**{**vars(config), "channel": "gray", "read_noise": noise}))
        std_scale = gain
    # Rows (or columns) that cross the board but gave no line: the others never could.
    crossing = on_board.any(axis=1 if view.laser_scan == "rows" else 0)
    rejected = {}
    if std_scale is not None:
        gain_at = _at_points(std_scale, line)
        faint = line.valid & too_faint(
            line.peak,
            gain_at,
            normalised_at=_at_points(image, line),
            difference_at=_at_points(pair.difference, line),
            saturated_at=_at_points(pair.on, line) >= config.saturation,
            noise_at=np.where(gain_at > DARK_GAIN, noise_on_dark(pair, std_scale, noise), noise),
        )
        rejected[FAINT_ON_DARK] = int(np.sum(faint & crossing))
        line.valid = line.valid & ~faint
    rejected["no line in a row crossing the board"] = int(np.sum(crossing & ~line.valid)) - rejected.get(
        FAINT_ON_DARK, 0
    )
    found = line.valid
    line = line.found()
    uv = np.column_stack([line.u, line.v])
    std_px = line.position_std
    if std_scale is not None:
        # The normalised image's noise grows with the gain that lifted the dark squares.
        std_px = std_px * gain_at[found]
    n, d = geo.board_plane(view.rotation, view.translation)
    across = np.array([1.0, 0.0] if view.laser_scan == "rows" else [0.0, 1.0])
    points = geo.intersect_rays_with_plane(geo.rays(uv, camera_matrix, distortion), n, d)
    moved = geo.intersect_rays_with_plane(geo.rays(uv + across, camera_matrix, distortion), n, d)
    board_xy = ((points - view.translation) @ view.rotation)[:, :2] * 1000.0
    px_mm = np.linalg.norm(moved - points, axis=1) * 1000.0
    sigma_mm = line.width * px_mm
    line_sigma_mm = float(np.nanmedian(sigma_mm)) if len(sigma_mm) else 0.0
    line_sigma_px = float(np.nanmedian(line.width)) if len(line.width) else 0.0
    outline_clearance = EDGE_CLEARANCE_SIGMAS * np.maximum(sigma_mm, line_sigma_mm)
    # Normalised by the albedo, a square edge disturbs the profile only where the lens blurs it.
    clearance = outline_clearance if std_scale is None else EDGE_CLEARANCE_PX * px_mm

    s, m = board.square_mm, board.margin_mm
    ic, ir = board.inner
    x, y = board_xy.T
    finite = np.all(np.isfinite(board_xy), axis=1)
    lo_x, hi_x, lo_y, hi_y = -s - m, ic * s + m, -s - m, ir * s + m
    on_board = (
        finite
        & (x > lo_x + outline_clearance)
        & (x < hi_x - outline_clearance)
        & (y > lo_y + outline_clearance)
        & (y < hi_y - outline_clearance)
    )
    in_squares_x = (x > -s - clearance) & (x < ic * s + clearance)
    in_squares_y = (y > -s - clearance) & (y < ir * s + clearance)
    # Distance to the nearest grid line of the squares (the outer ones border the margin) where it is a step.
    to_x_line = np.where(in_squares_y, np.abs(x - np.clip(np.round(x / s), -1, ic) * s), np.inf)
    to_y_line = np.where(in_squares_x, np.abs(y - np.clip(np.round(y / s), -1, ir) * s), np.inf)
    at_step = np.minimum(to_x_line, to_y_line) <= clearance
    keep = on_board & ~at_step
    rejected["off the board (or within 3 line sigmas of its outline)"] = int(np.sum(~on_board))
    rejected["at a square edge (albedo step inside the profile)"] = int(np.sum(on_board & at_step))
    i, j = np.floor(x / s) + 1, np.floor(y / s) + 1
    inside_squares = (i >= 0) & (i < board.cols) & (j >= 0) & (j < board.rows)
    off = to_gray(view.laser_off if view.laser_off is not None else view.image)
    black = (i + j) % 2 == (1 if first_square_is_light(off, view.corners, board) else 0)
    surface = np.where(~inside_squares, "margin", np.where(black, "black", "white"))
    kept = points[keep]
    extent = float(np.max(np.linalg.norm(kept - kept[0], axis=1)) * 1000.0) if len(kept) else 0.0
    return PoseObservation(
        view.name,
        kept,
        uv[keep],
        std_px[keep],
        (moved - points)[keep],
        surface[keep],
        line_sigma_mm,
        line_sigma_px,
        extent,
        {k: v for k, v in rejected.items() if v},
        note,
    )


def too_faint(
    peak: np.ndarray,
    gain: np.ndarray,
    normalised_at: np.ndarray,
    difference_at: np.ndarray,
    saturated_at: np.ndarray,
    noise_at: np.ndarray,
) -> np.ndarray:
    """Which points found on the albedo-normalised image stand less than BAND_DETECTION_SIGMAS of their own
    pixel's noise (`noise_at`, the laser-on/off difference's, DN) above the background, both taken before
    the albedo's gain. Where the gain clipped the normalised line at full scale its fitted peak says
    nothing, and the raw difference at the point decides; a pixel saturated in the laser-on frame is strong
    whatever its square."""
    clipped = normalised_at >= FULL_SCALE_DN
    strength = np.where(clipped, difference_at, peak / np.maximum(gain, 1e-6))
    return (strength < BAND_DETECTION_SIGMAS * noise_at) & ~saturated_at


def _at_points(image: np.ndarray, line) -> np.ndarray:
    """The image's values at the line's points (nearest pixel), one per entry of `line`."""
    rows = np.clip(np.round(np.nan_to_num(line.v)).astype(int), 0, image.shape[0] - 1)
    cols = np.clip(np.round(np.nan_to_num(line.u)).astype(int), 0, image.shape[1] - 1)
    return image[rows, cols]


def line_band(line: LinePoints) -> np.ndarray | None:
    """A mask (rows x columns in the tracker's scan orientation) of the pixels within a few line widths of
    the line found, as a quadratic through its points fitted robustly (the image of a straight line on a
    plane, bent by the lens); None when too few points were found to place it."""
    found = line.found()
    along, across = (found.v, found.u) if line.scan == "rows" else (found.u, found.v)
    if len(along) < MIN_LASER_POINTS_PER_POSE:
        return None
    keep = np.ones(len(along), bool)
    for _ in range(5):
        coefficients = np.polyfit(along[keep], across[keep], 2)
        off = across - np.polyval(coefficients, along)
        scale = max(1.4826 * float(np.median(np.abs(off[keep]))), 0.5)
        keep = np.abs(off) < 4 * scale
    half = BAND_SIGMAS * float(np.median(found.width[keep])) + BAND_MARGIN_PX + 4 * scale
    rows, cols = line.shape if line.scan == "rows" else line.shape[::-1]
    centre = np.polyval(coefficients, np.arange(rows))
    lo, hi = np.floor(along[keep].min()), np.ceil(along[keep].max())
    reach = np.arange(rows)
    inside = (reach >= lo - 0.1 * (hi - lo)) & (reach <= hi + 0.1 * (hi - lo))
    return inside[:, None] & (np.abs(np.arange(cols)[None, :] - centre[:, None]) <= half)


def board_mask(view: View, board: Board, camera_matrix: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """The image pixels the board covers (its outline with the margin, or the squares' outline without
    one), from its pose."""
    import cv2

    s, m = board.square_mm / 1000.0, board.margin_mm / 1000.0
    ic, ir = board.inner
    t = np.linspace(0.0, 1.0, 16)[:, None]  # outline sampled along each side: distortion bends the edges
    corners = np.array([[-s - m, -s - m], [ic * s + m, -s - m], [ic * s + m, ir * s + m], [-s - m, ir * s + m]])
    outline = np.vstack([a + t * (b - a) for a, b in zip(corners, np.roll(corners, -1, axis=0))])
    uv = cv2.projectPoints(
        np.column_stack([outline, np.zeros(len(outline))]),
        cv2.Rodrigues(view.rotation)[0],
        view.translation,
        camera_matrix,
        distortion,
    )[0].reshape(-1, 2)
    shape = view.image.shape[:2]
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
    return mask > 0


@dataclass(frozen=True)
class LaserPair:
    """A pose's laser-on and laser-off frames in the tracker's channel (float DN), their difference and the
    mask of the pixels inside the convex hull of its detected corners: made once per pose."""

    on: np.ndarray
    off: np.ndarray
    difference: np.ndarray
    hull: np.ndarray

    @classmethod
    def of(cls, view: View, channel: str) -> "LaserPair":
        import cv2

        on = to_intensity(view.image, channel).astype(np.float32)
        off = to_intensity(view.laser_off, channel).astype(np.float32)
        hull = np.zeros(view.image.shape[:2], np.uint8)
        cv2.fillConvexPoly(hull, cv2.convexHull(view.corners.astype(np.int32)), 1)
        return cls(on, off, on - off, hull > 0)


def albedo_normalised(
    pair: LaserPair, mask: np.ndarray, saturation: float = 255
) -> tuple[np.ndarray, np.ndarray] | None:
    """(laser-on minus laser-off) / laser-off, scaled to the white squares' level: the laser's irradiance
    with the board's albedo divided out, so the line keeps its profile across the squares' edges and is as
    strong on the black squares as on the white ones (its noise larger there, by the gain, capped at
    MAX_ALBEDO_GAIN). Returns (uint8 image, gain per pixel), or None when the board is not in the `mask` or
    the ambient light leaves the white squares too dark to divide by."""
    if not mask.any():
        return None
    white = white_level(pair.off, mask)
    if white < MIN_AMBIENT_DN:
        return None
    # Off the board nothing is divided out: the background is not the board's surface.
    gain = np.where(mask, np.clip(white / np.maximum(pair.off, 1.0), 0.0, MAX_ALBEDO_GAIN), 0.0)
    normalised = np.clip(np.rint(pair.difference * gain), 0, 255)
    # A pixel clipped in the laser-on frame stays clipped, so that the tracker leaves it out of its fit.
    normalised[pair.on >= saturation] = 255
    return normalised.astype(np.uint8), gain


def white_level(laser_off: np.ndarray, mask: np.ndarray) -> float:
    """The board's white level (DN) in the laser-off frame: the 90th percentile over the board."""
    return float(np.percentile(laser_off[mask], 90))


def difference_noise(difference: np.ndarray, where: np.ndarray) -> float:
    """The noise sigma (DN, in the tracker's channel: the line's own units) of the laser-on minus laser-off
    image over the pixels in `where` (inside the corners), where the ambient light's shot noise of both
    frames adds up (the line itself, a few per cent of the pixels, does not move the MAD)."""
    values = difference[where]
    return max(1.4826 * float(np.median(np.abs(values - np.median(values)))), 0.5)


def noise_on_dark(pair: LaserPair, gain: np.ndarray, noise: float) -> float:
    """The laser-on/off difference's noise (DN) on the black squares (gain over DARK_GAIN) before the
    albedo's gain: their own, lower than the white squares' (less ambient light, less shot noise), measured
    over those inside the corners where they hold MIN_DARK_PIXELS; else `noise`."""
    dark = (gain > DARK_GAIN) & pair.hull
    if np.count_nonzero(dark) < MIN_DARK_PIXELS:
        return noise
    return difference_noise(pair.difference, dark)


def plane_std_mm(normal: np.ndarray, std_px: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Each point's standard deviation off the plane (mm): its position noise across the line times how far
    a pixel across the line moves it along the plane's normal."""
    return np.maximum(std_px * np.abs(motion @ normal), 1e-9) * 1000.0


def robust_plane(
    points: np.ndarray,
    pose_of_point: np.ndarray,
    std_px: np.ndarray,
    motion: np.ndarray,
    line_sigma_m: float,
    rng: np.random.Generator,
    surface: np.ndarray | None = None,
) -> tuple:
    """RANSAC (3 points from two poses at least, threshold from the line's noise) for a start free of gross
    errors, then iteratively reweighted TLS with Tukey's biweight on the normalised residuals: each residual
    over the point's own standard deviation combined with the noise its kind of surface shares (shared_sigma:
    the board poses' own errors, speckle, the albedo's division on black squares, which the per-point noise
    leaves out). Returns (n, d, inlier mask)."""
    n_pts = len(points)
    poses = np.unique(pose_of_point)
    best, best_count = None, -1
    # The start only has to be free of gross errors: a threshold of a few line widths is enough.
    threshold = RANSAC_THRESHOLD_SIGMAS * line_sigma_m
    for _ in range(RANSAC_ITERATIONS):
        chosen_poses = rng.choice(poses, size=2, replace=False)
        first = rng.choice(np.nonzero(pose_of_point == chosen_poses[0])[0], size=2, replace=False)
        second = rng.choice(np.nonzero(pose_of_point == chosen_poses[1])[0], size=1)
        sample = points[np.r_[first, second]]
        normal = np.cross(sample[1] - sample[0], sample[2] - sample[0])
        if np.linalg.norm(normal) < 1e-12:
            continue
        normal /= np.linalg.norm(normal)
        count = int(np.sum(np.abs(points @ normal - normal @ sample[0]) < threshold))
        if count > best_count:
            best, best_count = (normal, -float(normal @ sample[0])), count
    n, d = best
    inliers = np.abs(points @ n + d) < threshold
    n, d = geo.fit_plane_weighted(points[inliers], np.ones(int(inliers.sum())))
    point_sigma = plane_std_mm(n, std_px, motion) / 1000.0
    for _ in range(10):
        residual = points @ n + d
        sigma = np.hypot(point_sigma, shared_sigma(residual, point_sigma, surface, inliers))
        u = residual / (OUTLIER_SCALES * sigma)
        tukey = np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
        new_inliers = tukey > 0
        n_new, d_new = geo.fit_plane_weighted(points[new_inliers], (tukey / sigma**2)[new_inliers])
        converged = (
            geo.angle_between_deg(n_new, n) < 1e-7 and abs(d_new - d) < 1e-9 and np.array_equal(new_inliers, inliers)
        )
        n, d, inliers = n_new, d_new, new_inliers
        point_sigma = plane_std_mm(n, std_px, motion) / 1000.0
        if converged:
            break
    if n_pts and inliers.sum() < 3:
        raise CalibrationError("no consistent laser plane: fewer than 3 laser points agree on one plane")
    return n, d, inliers


def shared_sigma(
    residual: np.ndarray, point_sigma: np.ndarray, surface: np.ndarray | None, inliers: np.ndarray
) -> np.ndarray:
    """Per point, the common_sigma of the inliers on its kind of surface (white, black, margin), where that
    kind has MIN_POINTS_OWN_NOISE inliers, else of all inliers: on a dark board the black squares' points,
    found through a 20-fold gain, scatter ten times more than the tracker's figure says (a campaign rig),
    and one shared figure would weigh them like the white squares' points."""
    overall = common_sigma(residual[inliers], point_sigma[inliers])
    shared = np.full(len(residual), overall)
    if surface is None:
        return shared
    for kind in np.unique(surface):
        on_kind = surface == kind
        if np.sum(on_kind & inliers) >= MIN_POINTS_OWN_NOISE:
            shared[on_kind] = common_sigma(residual[on_kind & inliers], point_sigma[on_kind & inliers])
    return shared


def common_sigma(residual: np.ndarray, point_sigma: np.ndarray) -> float:
    """The noise every point shares beyond its own (the board poses' errors, the board's flatness): the
    sigma that, added in quadrature, makes the median normalised square residual that of a chi-square with
    one degree of freedom (0.455), found by bisection; 0 when the points' own noise already explains it."""
    target = 0.4549
    if len(residual) == 0 or np.median((residual / point_sigma) ** 2) <= target:
        return 0.0
    lo, hi = 0.0, float(np.max(np.abs(residual))) + 1e-12
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.median(residual**2 / (point_sigma**2 + mid**2)) > target:
            lo = mid
        else:
            hi = mid
    return hi


def plane_uncertainty(
    points: np.ndarray, weights: np.ndarray, normal: np.ndarray, d: float, sigma2_unit: float
) -> tuple:
    """Standard deviations of the normal (rad) and of d (m) of the weighted TLS plane: sigma^2 (J^T W J)^-1
    with J the derivatives of the point distances by two tilts of the normal and by d."""
    e1, e2 = geo.perpendicular_basis(normal)
    jac = np.column_stack([points @ e1, points @ e2, np.ones(len(points))])
    info = (jac * weights[:, None]).T @ jac
    cov = sigma2_unit * np.linalg.pinv(info)
    return float(np.sqrt(cov[0, 0] + cov[1, 1])), float(np.sqrt(cov[2, 2]))


def calibrate_laser_plane(
    viewset: ViewSet,
    camera_matrix: np.ndarray,
    distortion: np.ndarray,
    tracker: TrackerConfig | None = None,
    seed: int = 0,
    intrinsic_cov: np.ndarray | None = None,
) -> LaserPlaneCalibration:
    """Thesis Sec. 3.4 made robust: the board's pose by PnP, the line's points on the board (observe_pose),
    one robust weighted plane through all poses' points (robust_plane), its uncertainty (the largest of the
    formal one, the spread when each pose is left out in turn and the spread when every board pose moves by
    its own uncertainty, combined with what the camera model's uncertainty `intrinsic_cov` moves it by), and
    the checks that refuse or warn when the fit is out of line with the line's width and the board's size."""
    from .board_views import detect_boards, solve_pose

    if viewset.board.charuco:
        raise CalibrationError(
            f"{viewset.folder}: the laser step needs a plain chessboard (pattern: chessboard); "
            "ChArUco markers in the white squares break up the laser line's profile"
        )
    warnings = []
    views = detect_boards(viewset, warnings)
    left_out = []  # why each pose was left out, for a refusal
    observations, used = [], []
    rejected = {}
    for view in views:
        solve_pose(view, viewset.board, camera_matrix, distortion)
        obs = observe_pose(view, viewset.board, camera_matrix, distortion, tracker)
        for reason, count in obs.rejected.items():
            rejected[reason] = rejected.get(reason, 0) + count
        if len(obs.points) < MIN_LASER_POINTS_PER_POSE:
            reasons = ", ".join(
                f"{count} {reason}" for reason, count in sorted(obs.rejected.items(), key=lambda item: -item[1])[:2]
            )
            left_out.append(
                f"{view.name}: only {len(obs.points)} laser point(s) on the board away from its edges "
                f"({reasons or 'no line found'}); pose left out: "
                + (obs.note or "is the laser line on the board, and the laser on in this image?")
            )
            warnings.append(left_out[-1])
            if len(obs.points):
                rejected[LEFT_OUT_FEW] = rejected.get(LEFT_OUT_FEW, 0) + len(obs.points)
            continue
        obs.name = view.name if view.name not in [o.name for o in observations] else f"{view.name} ({len(used) + 1})"
        observations.append(obs)
        used.append(view)
    dark = [o for o in observations if o.note]
    if dark:
        warnings.append(f"{', '.join(o.name for o in dark[:5])}: {dark[0].note}")
    _require_poses(used, viewset, warnings[:1] if viewset.skipped else [], left_out)
    rng = np.random.default_rng(seed)
    for _ in range(len(observations)):
        points = np.vstack([o.points for o in observations])
        pose_of_point = np.concatenate([[k] * len(o.points) for k, o in enumerate(observations)])
        std_px = np.concatenate([o.std_px for o in observations])
        motion = np.concatenate([o.motion for o in observations])
        line_sigma_m = float(np.median([o.line_sigma_mm for o in observations])) / 1000.0
        surface = np.concatenate([o.surface for o in observations])
        n, d, inliers = robust_plane(points, pose_of_point, std_px, motion, line_sigma_m, rng, surface)
        lost = np.array([1 - inliers[pose_of_point == k].mean() for k in range(len(observations))])
        worst = int(np.argmax(lost))
        if lost[worst] <= MAX_POSE_OUTLIER_FRACTION:
            break
        left_out.append(
            f"{observations[worst].name}: {lost[worst]:.0%} of its laser points lie off the plane the other "
            "poses agree on; pose left out (its board pose is wrong: blur, a reflection, or the board moved "
            "between the laser-off and laser-on frames)"
        )
        warnings.append(left_out[-1])
        rejected[LEFT_OUT_OFF_PLANE] = rejected.get(LEFT_OUT_OFF_PLANE, 0) + len(observations[worst].points)
        del observations[worst], used[worst]
        _require_poses(used, viewset, warnings[:1] if viewset.skipped else [], left_out)
    outliers = int(np.sum(~inliers))
    if outliers:
        rejected[f"off the plane (> {OUTLIER_SCALES:g} robust scales)"] = outliers
    for view, obs, k in zip(used, observations, range(len(observations))):
        view.laser_uv = obs.uv[inliers[pose_of_point == k]]
        view.laser_std_px = obs.std_px[inliers[pose_of_point == k]]
    pts, kept_poses = points[inliers], pose_of_point[inliers]
    residual = pts @ n + d
    own_mm = plane_std_mm(n, std_px[inliers], motion[inliers])
    sigma_mm = np.hypot(
        own_mm, shared_sigma(residual, own_mm / 1000.0, surface[inliers], np.ones(len(pts), bool)) * 1000.0
    )
    weights = 1.0 / (sigma_mm / 1000.0) ** 2
    dof = max(len(pts) - 3, 1)
    sigma2_unit = float(np.sum(weights * residual**2) / dof)
    normal_std, distance_std = plane_uncertainty(pts, weights, n, d, sigma2_unit)
    jackknife = _leave_one_pose_out(pts, kept_poses, weights, n, d)
    poses_spread = _board_pose_spread(used, viewset.board, camera_matrix, distortion, weights, n, d, rng)
    jackknife["from_board_poses"] = poses_spread
    # The larger, not the sum: the formal figure's common sigma already carries the poses' errors as noise
    # shared by the points; leaving poses out and moving them by their corners' noise measure that error again.
    normal_std_deg = max(np.degrees(normal_std), jackknife.get("normal_deg", 0.0), poses_spread["normal_deg"])
    distance_std_mm = max(distance_std * 1000.0, jackknife.get("distance_mm", 0.0), poses_spread["distance_mm"])
    model = _plane_intrinsic_spread(used, viewset.board, n, d, weights, camera_matrix, distortion, intrinsic_cov)
    if model is not None:
        jackknife["from_camera_model"] = {"normal_deg": float(model[0]), "distance_mm": float(model[1])}
        normal_std_deg, distance_std_mm = np.hypot(normal_std_deg, model[0]), np.hypot(distance_std_mm, model[1])
    # Weighted: the faint line on the black squares is noisier, and counts for less, as in the fit.
    fit_rms_mm = float(np.sqrt(np.sum(weights * residual**2) / np.sum(weights)) * 1000.0)
    line_sigma_mm = float(np.median([o.line_sigma_mm for o in observations]))
    line_sigma_px = float(np.median([o.line_sigma_px for o in observations]))
    poses = []
    for k, obs in enumerate(observations):
        r = residual[kept_poses == k] * 1000.0
        surfaces = obs.surface[inliers[pose_of_point == k]]
        poses.append(
            {
                "name": obs.name,
                "points": int(len(obs.points)),
                "inliers": int(len(r)),
                "rms_mm": float(np.sqrt(np.mean(r**2))),
                "mean_mm": float(np.mean(r)),
                "line_extent_mm": obs.line_extent_mm,
                "rejected": obs.rejected,
                "surfaces": {
                    s: int(np.sum(surfaces == s)) for s in ("white", "black", "margin") if np.any(surfaces == s)
                },
            }
        )
    pose_points = {obs.name: pts[kept_poses == k] for k, obs in enumerate(observations)}
    result = LaserPlaneCalibration(
        n,
        float(d),
        fit_rms_mm,
        float(normal_std_deg),
        float(distance_std_mm),
        pts,
        kept_poses,
        used,
        pose_points,
        list(viewset.skipped),
        warnings,
        viewset.board,
        sigma_mm,
        rejected,
        poses,
        line_sigma_mm,
        line_sigma_px,
        jackknife,
    )
    try:
        _check_plane(result, viewset, outliers, len(points))
    except CalibrationError as exc:
        if not dark:
            raise
        raise CalibrationError(f"{exc}. Likely cause: {', '.join(o.name for o in dark[:5])}: {dark[0].note}") from None
    return result


def _require_poses(used, viewset, not_found, left_out):
    """Refuses fewer than two poses, with why: the images without a board (`not_found`, the warning) and
    the poses left out (the last three reasons, the latest first)."""
    if len(used) < 2:
        why = list(not_found) + left_out[::-1][:3]
        more = f"; and {len(left_out) - 3} pose(s) more" if len(left_out) > 3 else ""
        raise CalibrationError(
            f"{len(used)} usable laser pose(s) in {viewset.folder}; the laser plane needs at least 2 "
            "(better 3-5) board poses with the laser line across the board, tilted differently"
            + (f". Why: {'; '.join(why)}{more}" if why else "")
        )


def _plane_intrinsic_spread(views, board, n, d, weights, camera_matrix, distortion, intrinsic_cov):
    """(normal deg, distance mm) that the camera model's uncertainty moves the plane by: the same image
    points, board poses solved again and the plane fitted again for each move of intrinsic_spread."""
    from .board_views import View, solve_pose
    from .camera_step import intrinsic_spread

    e1, e2 = geo.perpendicular_basis(n)

    def estimate(k, dist):
        points = []
        for v in views:
            moved = View(v.name, v.image, corners=v.corners, ids=v.ids)
            solve_pose(moved, board, k, dist)
            bn, bd = geo.board_plane(moved.rotation, moved.translation)
            points.append(geo.intersect_rays_with_plane(geo.rays(v.laser_uv, k, dist), bn, bd))
        tilt1, tilt2, shift = _plane_moved(np.vstack(points), weights, n, d, (e1, e2))
        return [np.degrees(tilt1), np.degrees(tilt2), shift * 1000.0]

    spread = intrinsic_spread(estimate, camera_matrix, distortion, intrinsic_cov)
    return None if spread is None else (float(np.hypot(spread[0], spread[1])), float(spread[2]))


def _plane_moved(points, weights, n, d, basis) -> tuple:
    """The weighted plane through `points` against the plane (n, d): its normal's tilts along the two
    `basis` directions (rad) and its shift in d (m), the normal taken on the side of n."""
    nk, dk = geo.fit_plane_weighted(points, weights)
    if nk @ n < 0:
        nk, dk = -nk, -dk
    return nk @ basis[0], nk @ basis[1], dk - d


def _board_pose_spread(views, board, camera_matrix, distortion, weights, n, d, rng) -> dict:
    """How far the plane moves (normal deg, distance mm) when every board pose moves by its own uncertainty
    (board.sampled_poses): the error a pose's corners leave in all of its points alike, which the points'
    scatter about the plane does not show when the poses are few. The points are the views' inliers
    (laser_uv), in the order of `weights`."""
    rays = [geo.rays(v.laser_uv, camera_matrix, distortion) for v in views]
    e1, e2 = geo.perpendicular_basis(n)
    tilts, shifts = [], []
    for poses in sampled_poses(views, board, camera_matrix, distortion, rng):
        points = np.vstack(
            [
                geo.intersect_rays_with_plane(r, *geo.board_plane(rotation, translation))
                for r, (rotation, translation) in zip(rays, poses)
            ]
        )
        *tilt, shift = _plane_moved(points, weights, n, d, (e1, e2))
        tilts.append(tilt)
        shifts.append(shift)
    return {
        "normal_deg": float(np.degrees(np.sqrt(np.sum(np.var(tilts, axis=0))))),
        "distance_mm": float(np.std(shifts) * 1000.0),
    }


def _leave_one_pose_out(points, pose_of_point, weights, n, d) -> dict:
    """Jackknife spreads of the normal (deg) and the distance (mm) over the poses, and the pose whose absence
    moves the plane most: the per-pose errors (a board pose's own error) that the per-point noise misses."""
    poses = np.unique(pose_of_point)
    if len(poses) < 3:
        return {}
    tilts, shifts = [], []
    e1, e2 = geo.perpendicular_basis(n)
    for k in poses:
        keep = pose_of_point != k
        *tilt, shift = _plane_moved(points[keep], weights[keep], n, d, (e1, e2))
        tilts.append(tilt)
        shifts.append(shift)
    tilts, shifts = np.array(tilts), np.array(shifts)
    factor = (len(poses) - 1) / len(poses)
    normal = np.sqrt(factor * np.sum((tilts - tilts.mean(0)) ** 2))
    distance = np.sqrt(factor * np.sum((shifts - shifts.mean()) ** 2))
    moved = np.hypot(tilts[:, 0], tilts[:, 1])
    return {
        "normal_deg": float(np.degrees(normal)),
        "distance_mm": float(distance * 1000.0),
        "most_influential_pose": int(poses[int(np.argmax(moved))]),
        "its_tilt_deg": float(np.degrees(moved.max())),
    }


def _undetermined_advice(cal: LaserPlaneCalibration) -> str:
    """What to retake for an undetermined plane: the camera step when the camera model's own uncertainty
    moves the plane by more than the limit, the laser poses when what they leave is over it (both may be),
    and otherwise the larger of the two."""
    model_deg = cal.jackknife.get("from_camera_model", {}).get("normal_deg", 0.0)
    poses_deg = float(np.sqrt(max(cal.normal_std_deg**2 - model_deg**2, 0.0)))
    camera = (
        f"the camera model's uncertainty alone moves it by {model_deg:.2f} deg: calibrate the camera better "
        "first (more views, the board tilted 20-40 deg in different directions and reaching the image "
        "corners), then re-run this step"
    )
    poses = (
        f"the laser poses leave {poses_deg:.2f} deg: take 4 or more poses with the line across the whole board, "
        "tilted 20-40 deg apart, and a board that fills more of the image"
    )
    over = [text for part, text in ((model_deg, camera), (poses_deg, poses)) if part > REFUSE_NORMAL_STD_DEG]
    return "; and ".join(over) if over else (camera if model_deg > poses_deg else poses)


def _residual_split(cal: LaserPlaneCalibration) -> tuple:
    """The fit's residuals (mm RMS) split in two: each pose's scatter about a quadratic trend along its own
    line (how well the line's centre is found in the image) and those trends (how far the poses' lines sit
    off one plane, tilted or bent: wrong board poses, or a camera model whose distortion is wrong). Weighted
    by the points' own standard deviations as the fit is, when the calibration has them (else unweighted):
    unweighted, the noisiest points (the faint line on the black squares) set both figures."""
    std = cal.point_std_mm
    scatter, trend, weights = [], [], []
    for k, pts in enumerate(cal.pose_points.values()):
        w = np.ones(len(pts)) if std is None else 1.0 / std[cal.pose_of_point == k] ** 2
        residual = pts @ cal.normal + cal.d
        centred = pts - pts.mean(axis=0)
        along = centred @ np.linalg.svd(centred, full_matrices=False)[2][0]
        fitted = np.polyval(np.polyfit(along, residual, 2, w=np.sqrt(w)), along)
        scatter.append(residual - fitted)
        trend.append(fitted)
        weights.append(w)
    w = np.concatenate(weights)
    return tuple(
        float(np.sqrt(np.sum(w * np.concatenate(part) ** 2) / np.sum(w)) * 1000.0) for part in (scatter, trend)
    )


LINE_NOISE_ADVICE = (
    "the line's centre is found poorly (a faint, wide or speckled line, saturation, or reflections); raise the "
    "laser's power or the exposure if the line is faint, lower them if it saturates, focus the laser to a "
    "thinner line, or bring the camera closer"
)
POSES_ADVICE = (
    "the board poses or the camera model are wrong; re-run the camera step, and check that the board did not "
    "move between the laser-off and laser-on frames"
)


def _misfit_cause(scatter_mm: float, trend_mm: float, poses_blamed: bool) -> str:
    """The split of a misfit and its remedy: the poses' when `poses_blamed` (or their trends exceed the
    scatter), else the line's."""
    split = (
        f"the points scatter {scatter_mm:.3f} mm RMS about each pose's own line, and the poses' lines lie "
        f"{trend_mm:.3f} mm RMS off one plane: "
    )
    return split + (POSES_ADVICE if poses_blamed or trend_mm > scatter_mm else LINE_NOISE_ADVICE)


def _check_plane(cal: LaserPlaneCalibration, viewset, outliers, total):
    """Refuses a fit whose residuals are of the order of the line's width (or millimetres), or over WARN_RMS_MM
    with the poses' lines over REFUSE_TREND_MM off one plane (wrong poses or camera model), and warns when
    the plane's spread, uncertainty or outliers say it is weakly determined."""
    line_dirs = [np.linalg.svd(p - p.mean(axis=0), full_matrices=False)[2][0] for p in cal.pose_points.values()]
    max_angle = max(geo.angle_between_deg(a, b) for a, b in itertools.combinations(line_dirs, 2))
    if max_angle < MIN_LINE_ANGLE_DEG:
        raise CalibrationError(
            f"the laser lines of the {len(line_dirs)} poses are within {max_angle:.2f} deg of parallel "
            "in 3D: they do not fix the plane's orientation; tilt the board differently between poses "
            f"(lines at least {MIN_LINE_ANGLE_DEG:g} deg apart, better 20+)"
        )
    centred = cal.points - cal.points.mean(axis=0)
    s = np.linalg.svd(centred, full_matrices=False)[1]
    spread_mm = s[1] / np.sqrt(len(cal.points)) * 1000.0
    board_mm = min(viewset.board.cols, viewset.board.rows) * viewset.board.square_mm
    if spread_mm < MIN_SPREAD_OF_BOARD * board_mm:
        raise CalibrationError(
            f"the laser points are nearly collinear (spread {spread_mm:.2f} mm across their line, "
            f"against a board of {board_mm:.0f} mm): move or tilt the board so the lines of the poses "
            "lie apart"
        )
    limit = min(REFUSE_RMS_OF_LINE_SIGMA * cal.line_sigma_mm, REFUSE_RMS_MM)
    scatter_mm, trend_mm = _residual_split(cal)
    off_plane = cal.fit_rms_mm > WARN_RMS_MM and trend_mm > REFUSE_TREND_MM
    if cal.fit_rms_mm > limit or off_plane:
        why = (
            f"limit {limit:.3f} mm"
            if cal.fit_rms_mm > limit
            else f"over {WARN_RMS_MM:g} mm, with the poses' lines over {REFUSE_TREND_MM:g} mm off one plane"
        )
        raise CalibrationError(
            f"the laser plane fit leaves {cal.fit_rms_mm:.3f} mm RMS, against a line {cal.line_sigma_mm:.3f} "
            f"mm wide (sigma) on the board ({why}): {_misfit_cause(scatter_mm, trend_mm, off_plane)}"
        )
    warnings = cal.warnings
    if cal.fit_rms_mm > WARN_RMS_MM:
        warnings.append(
            f"the laser plane fit leaves {cal.fit_rms_mm:.3f} mm RMS, over {WARN_RMS_MM:g} mm: "
            f"{_misfit_cause(scatter_mm, trend_mm, False)}; the plane's stated uncertainty carries what the "
            "points' noise leaves"
        )
    if cal.fit_rms_mm > WARN_RMS_OF_LINE_SIGMA * cal.line_sigma_mm:
        warnings.append(
            f"the laser plane fit RMS {cal.fit_rms_mm:.4f} mm is {cal.fit_rms_mm / cal.line_sigma_mm:.0%} of the "
            "line's sigma on the board; sub-pixel tracking leaves under "
            f"{WARN_RMS_OF_LINE_SIGMA:.0%}: check focus, the camera model and the board's flatness"
        )
    if total and outliers > WARN_OUTLIER_FRACTION * total:
        warnings.append(
            f"{outliers} of {total} laser points ({outliers / total:.0%}) lie off the plane and were left out: "
            "reflections or a second line in the images"
        )
    if max_angle < WARN_LINE_ANGLE_DEG:
        warnings.append(
            f"the laser lines of the poses are within {max_angle:.1f} deg of parallel; tilt the board more "
            "between poses for a well-determined plane"
        )
    if cal.normal_std_deg > REFUSE_NORMAL_STD_DEG:
        raise CalibrationError(
            f"the laser plane is undetermined: its normal is uncertain by {cal.normal_std_deg:.2f} deg "
            f"(limit {REFUSE_NORMAL_STD_DEG:g}) over {len(cal.pose_points)} pose(s) and {len(cal.points)} "
            f"points; {_undetermined_advice(cal)}"
        )
    if cal.normal_std_deg > WARN_NORMAL_STD_DEG or cal.distance_std_mm > WARN_DISTANCE_STD_MM:
        jk = cal.jackknife
        culprit = (
            f"; leaving out {cal.poses[jk['most_influential_pose']]['name']} tilts it by {jk['its_tilt_deg']:.3f} deg"
            if "most_influential_pose" in jk
            else ""
        )
        warnings.append(
            f"the laser plane is uncertain: normal +- {cal.normal_std_deg:.3f} deg, distance +- "
            f"{cal.distance_std_mm:.3f} mm (limits {WARN_NORMAL_STD_DEG:g} deg, {WARN_DISTANCE_STD_MM:g} mm)"
            f"{culprit}; add poses, tilted further apart, with the line across more of the board"
        )
    if len(cal.pose_points) < 3:
        warnings.append(
            f"only {len(cal.pose_points)} laser poses: a wrong pose cannot be told from the others; take 4 or more"
        )
    short = [
        p["name"]
        for p in cal.poses
        if p["line_extent_mm"]
        < MIN_LINE_COVERAGE * np.hypot(viewset.board.cols, viewset.board.rows) * viewset.board.square_mm
    ]
    if short:
        warnings.append(
            f"the laser line covers little of the board in {', '.join(short)}: centre the board on the line"
        )


def laser_section(cal: LaserPlaneCalibration) -> dict:
    return {
        "normal": cal.normal.tolist(),
        "d_m": cal.d,
        "fit_rms_mm": cal.fit_rms_mm,
        "normal_std_deg": cal.normal_std_deg,
        "distance_std_mm": cal.distance_std_mm,
        "line_sigma_mm": cal.line_sigma_mm,
        "line_sigma_px": cal.line_sigma_px,
        "poses": {p["name"]: p for p in cal.poses},
        "rejected_points": cal.rejected,
        "images_skipped": cal.skipped,
        "warnings": cal.warnings,
        "uncertainty_sources": cal.jackknife,
    }


def laser_summary(cal: LaserPlaneCalibration) -> str:
    n = cal.normal
    lines = [
        f"laser plane: {len(cal.pose_points)} pose(s), {len(cal.points)} points",
        f"  normal ({n[0]:+.6f}, {n[1]:+.6f}, {n[2]:+.6f}) +- {cal.normal_std_deg:.4f} deg, distance to the camera "
        f"{abs(cal.d) * 1000:.3f} +- {cal.distance_std_mm:.3f} mm",
        f"  fit RMS {cal.fit_rms_mm:.4f} mm (the line's sigma on the board: {cal.line_sigma_mm:.3f} mm)",
    ]
    for p in cal.poses:
        surfaces = ", ".join(f"{v} {k}" for k, v in p["surfaces"].items())
        lines.append(
            f"  {p['name']}: {p['inliers']} of {p['points']} points ({surfaces}), RMS {p['rms_mm']:.4f} mm, "
            f"mean {p['mean_mm']:+.4f} mm"
        )
    if cal.rejected:
        lines.append("  left out: " + "; ".join(f"{v} {k}" for k, v in cal.rejected.items()))
    return "\n".join(lines + [f"  warning: {w}" for w in cal.warnings])
