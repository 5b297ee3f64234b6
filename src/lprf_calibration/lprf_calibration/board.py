"""The calibration board: a chessboard counted in squares (the thesis: 8 x 7 squares of 35 mm, i.e. 7 x 6
inner corners), its corners in the board frame and their detection in an image.

Board frame (thesis Sec. 3.4): origin at the first inner corner, x along a row of inner corners, y down the
columns, z perpendicular to the board, away from the camera that sees its face. Detection returns the inner
corners in one canonical order: the square inside the first four corners is dark. With an odd number of
squares in total (cols + rows odd) that fixes the board's 180-degree ambiguity, which the table-axis step
needs (every view must report the same corner first)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from lprf.charuco import DEFAULT_DICTIONARY, charuco_board
from lprf.errors import LprfError

if TYPE_CHECKING:
    from .board_views import View


class CalibrationError(LprfError):
    pass


PATTERNS = ("chessboard", "charuco")


@dataclass(frozen=True)
class Board:
    cols: int = 8  # squares along x
    rows: int = 7  # squares along y
    square_mm: float = 35.0
    pattern: str = "chessboard"
    marker_mm: float = 0.0  # ChArUco: the markers' side
    dictionary: str = DEFAULT_DICTIONARY
    margin_mm: float = 0.0  # the plain border around the squares (0: unknown, only the squares are trusted)

    def __post_init__(self):
        if self.pattern == "chessboard":  # the ChArUco fields mean nothing here: one chessboard, one value
            object.__setattr__(self, "marker_mm", 0.0)
            object.__setattr__(self, "dictionary", DEFAULT_DICTIONARY)
        if self.cols < 3 or self.rows < 3:
            raise CalibrationError(
                f"board {self.cols}x{self.rows} squares: a chessboard needs at least 3x3 squares "
                "(counts are squares, not inner corners)"
            )
        if not self.square_mm > 0:
            raise CalibrationError(f"board square {self.square_mm} mm: the square size must be positive")
        if not self.margin_mm >= 0:
            raise CalibrationError(f"board margin {self.margin_mm} mm: the margin must not be negative")
        if self.pattern not in PATTERNS:
            raise CalibrationError(f"board pattern '{self.pattern}': use one of {', '.join(PATTERNS)}")
        if self.charuco:
            self.charuco_board()  # checks the marker size and the dictionary

    @classmethod
    def from_dict(cls, data: dict) -> "Board":
        try:
            pattern = str(data.get("pattern", "chessboard"))
            marker = float(data["marker_mm"]) if pattern == "charuco" else 0.0
            return cls(
                int(data["cols"]),
                int(data["rows"]),
                float(data["square_mm"]),
                pattern,
                marker,
                str(data.get("dictionary", DEFAULT_DICTIONARY)),
                float(data.get("margin_mm", 0.0)),
            )
        except (KeyError, TypeError, ValueError):
            raise CalibrationError(
                f"board {data!r}: give cols, rows (squares) and square_mm, e.g. "
                "{cols: 8, rows: 7, square_mm: 35}, optionally margin_mm (its plain border); a ChArUco "
                "board also pattern: charuco, "
                "marker_mm and optionally dictionary"
            ) from None

    def to_dict(self) -> dict:
        data = {"cols": self.cols, "rows": self.rows, "square_mm": self.square_mm}
        if self.margin_mm:
            data["margin_mm"] = self.margin_mm
        if self.charuco:
            data.update(pattern="charuco", marker_mm=self.marker_mm, dictionary=self.dictionary)
        return data

    @property
    def charuco(self) -> bool:
        return self.pattern == "charuco"

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        try:
            return charuco_board(
                self.cols, self.rows, self.square_mm / 1000.0, self.marker_mm / 1000.0, self.dictionary
            )
        except LprfError as exc:
            raise CalibrationError(str(exc)) from None

    @property
    def inner(self) -> tuple:
        """Inner corners (per row, per column): what OpenCV calls the pattern size."""
        return self.cols - 1, self.rows - 1

    @property
    def unambiguous(self) -> bool:
        """Whether every view tells the board's corners apart: ChArUco markers always do; a chessboard
        only with an odd total of squares."""
        return self.charuco or (self.cols + self.rows) % 2 == 1

    @property
    def corner_count(self) -> int:
        return self.inner[0] * self.inner[1]

    def object_points(self) -> np.ndarray:
        """Inner corners in the board frame (metres), row by row."""
        ic, ir = self.inner
        gx, gy = np.meshgrid(np.arange(ic), np.arange(ir))
        s = self.square_mm / 1000.0
        return np.stack([gx.ravel() * s, gy.ravel() * s, np.zeros(ic * ir)], axis=1)

    def outline(self, corners: np.ndarray) -> np.ndarray:
        """The four outer inner corners, in order around the board (image or board coordinates)."""
        ic, ir = self.inner
        return corners[[0, ic - 1, ic * ir - 1, ic * (ir - 1)]]

    def describe(self) -> str:
        kind = f" ChArUco ({self.marker_mm:g} mm {self.dictionary} markers)" if self.charuco else ""
        margin = f", {self.margin_mm:g} mm margin" if self.margin_mm else ""
        return (
            f"{self.cols}x{self.rows} squares of {self.square_mm:g} mm{kind}{margin} "
            f"({self.inner[0]}x{self.inner[1]} inner corners)"
        )


POSE_SAMPLES = 64  # Monte Carlo draws of the board poses: their spread is known to about 9 %


def pose_covariance(view: View, board: Board, camera_matrix: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """The 6 x 6 covariance of a board pose (Rodrigues vector, translation) from its corners: their residual
    variance after the pose's fit (2N - 6 degrees of freedom) times (J^T J)^-1, J the projection's
    Jacobian by the pose. A dim or blurred view's noisy corners give a loose pose, and say so."""
    obj = board.object_points()[view.ids].astype(np.float64)
    rvec = cv2.Rodrigues(view.rotation)[0]
    projected, jacobian = cv2.projectPoints(obj, rvec, view.translation.reshape(3, 1), camera_matrix, distortion)
    residual = projected.reshape(-1, 2) - view.corners
    variance = float(np.sum(residual**2) / max(residual.size - 6, 1))
    j = jacobian[:, :6]
    return variance * np.linalg.pinv(j.T @ j)


def sampled_poses(
    views: list[View],
    board: Board,
    camera_matrix: np.ndarray,
    distortion: np.ndarray,
    rng: np.random.Generator,
    count: int = POSE_SAMPLES,
) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """`count` draws of every view's pose from its pose_covariance: a list (per draw) of (rotation,
    translation) per view, for how far an estimate from the poses moves with the corners' noise."""
    means = [np.concatenate([cv2.Rodrigues(v.rotation)[0].ravel(), v.translation]) for v in views]
    covariances = [pose_covariance(v, board, camera_matrix, distortion) for v in views]
    draws = []
    for _ in range(count):
        poses = []
        for mean, cov in zip(means, covariances):
            x = rng.multivariate_normal(mean, cov)
            poses.append((cv2.Rodrigues(x[:3])[0], x[3:]))
        draws.append(poses)
    return draws


def to_gray(image: np.ndarray) -> np.ndarray:
    """Mono of an 8-bit mono or RGB image (the calibration's images are RGB, as the tracker expects)."""
    if image.dtype != np.uint8:
        raise CalibrationError(f"images must be 8-bit (got {image.dtype})")
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


DETECTION_SIZE = 800  # px: larger images are searched at this size, then refined at full resolution


def detection_scale(gray: np.ndarray) -> float:
    return min(1.0, DETECTION_SIZE / max(gray.shape))


# A partial view at the image's edge is what fixes the distortion there: 6 corners not on one board line
# give its pose (12 left out 15 of 24 views of a 6x5 board partly out of view in the campaign, 6 left 3).
MIN_CHARUCO_CORNERS = 6
MAX_GRID_BEND = 0.25  # a corner's distance from its neighbours' midpoint over their distance (_grid_is_regular)
MIN_SQUARE_CONTRAST_SIGMAS = 3.0  # the dark and light squares' median levels apart by this many noise sigmas
SQUARE_SAMPLES = 5  # a square's level: the mean of SQUARE_SAMPLES x SQUARE_SAMPLES points, spread over
SQUARE_SAMPLED_SHARE = 0.4  # this share of the square's side around its centre
MIN_SQUARES_ON_THEIR_SIDE = 0.8  # and this fraction of the squares on their colour's side of midway
LARGER_WINDOW_GAIN = 0.95  # a larger sub-pixel window is taken when its corners fit this much better
LOCAL_GRID_SPAN = 5  # corners per side of the blocks the sub-pixel window is judged on
MIN_REGION_PX = 400  # a bright region searched for a board covers this many pixels at least ...
MAX_REGION_OF_IMAGE = 0.5  # ... and its crop at most this fraction of the image (else the whole-image
# searches had it)
BRIGHT_REGIONS_SEARCHED = 3  # the largest ones
STRETCH_PERCENTILES = (0.5, 99.5)  # the levels stretched to full scale: a line or highlight does not set them
# Searched denoised (a view not found otherwise): the blur, px at the size searched (DETECTION_SIZE for
# chessboards, full size for ChArUco). On the campaign's six
# rigs with no board found (dim, noisy views), ChArUco boards went from 0 to 5-22 views found at full
# contrast, chessboards on a dim rig from 1 to 16 of 16 views.
DENOISE_SIGMA_PX = 1.0
# cornerSubPix runs on the image as it is, or blurred by one of these (px) where that leaves the corners
# closer to local homographies by more than LARGER_WINDOW_GAIN: the gradients carry the pixel noise. On 46
# random rigs' camera views, against the truth: the median rig's corners 0.83 times as far off as unblurred,
# none farther; noisy rigs 0.3-0.5 times. Always blurred by 1.2 px (85 rigs), the median was 0.79, the worst 1.11,
# and on the sharp default rig the table views' corners shifted alike: its axis moved 0.17 -> 0.43 mm.
# ChArUco corners, whose windows stop short of the markers, are not blurred: a marker edge blurred into
# the window made them worse.
SUBPIXEL_BLUR_SIGMAS_PX = (0.0, 0.8, 1.2, 1.6)
SUBPIXEL_WINDOWS_OF_SPACING = (0.3, 0.4, 0.5)  # cornerSubPix half-windows tried, over a corner's distance to
# its nearest neighbour (a half-window of 0.6 of it failed on
# strong barrel: 2 px off)


def find_corners(image: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """(corners N x 2, ids N): the inner corners found and their indices in Board.object_points(), or None.
    A ChArUco board may be partly out of view (at least MIN_CHARUCO_CORNERS corners); a chessboard must
    be found whole.

    Chessboards: sub-pixel inner corners in canonical order.
    The classic detector first, the sector-based one as the fallback (robust to blur and to a laser line
    across the board), both on the image reduced to DETECTION_SIZE (a failing search at 5 MP takes
    seconds); then crops around bright regions, twice the size, and last the image denoised at full
    contrast (for_detection); then cornerSubPix at full resolution on the image blurred as
    _subpixel_denoised chooses, with a window of 0.6-1.0 of each corner's spacing (_subpixel_by_spacing;
    measured on the virtual LPRF at half resolution: 0.048 px RMS, against 0.25 px for the sector-based
    detector's own sub-pixel step)."""
    gray = to_gray(image)
    if board.charuco:
        return _find_charuco(gray, board)
    scale = detection_scale(gray)
    # cv2's quad search erodes squares of a dozen pixels away (a small board, a dark or blurred view): a board
    # not found is looked for again at twice the size (on 14 random rigs' sessions: 431 of 459 views found,
    # against 411; their corners 0.32 px RMS from the truth). The grids found are checked: noise gave some.
    # A small board lit in a dark scene is found on a crop around it (cheaper than the doubled search).
    searched = gray
    corners = _search_chessboard(gray, board.inner, scale)
    if corners is None:
        corners = _search_bright_regions(gray, board.inner)
    if corners is None:
        corners = _search_chessboard(gray, board.inner, 2.0 * scale)
    if corners is None:
        # A dim, noisy view: its pixel noise breaks the squares' outlines in cv2's quad search. Searched
        # once more denoised and at full contrast; the squares must alternate on what was searched.
        searched = for_detection(gray, DENOISE_SIGMA_PX / scale)
        corners = _search_chessboard(searched, board.inner, scale)
        if corners is None:
            corners = _search_bright_regions(searched, board.inner)
    if corners is None:
        return None
    corners = _subpixel_denoised(gray, corners, board)
    if not (_grid_is_regular(corners, board) and _squares_alternate(searched, corners, board)):
        return None
    return _canonical(searched, corners, board), np.arange(board.corner_count)


def for_detection(gray: np.ndarray, blur_sigma_px: float = 0.0) -> np.ndarray:
    """The image blurred by `blur_sigma_px` (0: not) and stretched to full contrast between its
    STRETCH_PERCENTILES (a line or a highlight on a few pixels does not set the scale): for the detectors
    only, whose fixed thresholds (ArUco's adaptive-threshold constant, 7 DN, and the bits' minimum
    spread, 5 DN) a board of 15 DN against 2 DN does not clear."""
    if blur_sigma_px > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), blur_sigma_px)
    low, high = np.percentile(gray, STRETCH_PERCENTILES)
    scale = 255.0 / max(float(high - low), 1.0)
    return np.clip((gray.astype(np.float32) - low) * scale, 0, 255).astype(np.uint8)


def _grid_is_regular(corners, board) -> bool:
    """Whether the corners form a smooth grid: each one near the midpoint of its two neighbours along a row
    or a column (perspective and lens distortion move it by a few per cent of their distance). The
    sector-based detector, searching an enlarged dark image, has returned grids of scattered noise."""
    ic, ir = board.inner
    grid = corners.reshape(ir, ic, 2).astype(float)
    worst = 0.0
    for g in (grid, grid.transpose(1, 0, 2)):
        if g.shape[1] < 3:
            continue
        span = np.linalg.norm(g[:, 2:] - g[:, :-2], axis=2)
        bend = np.linalg.norm(g[:, 1:-1] - 0.5 * (g[:, 2:] + g[:, :-2]), axis=2)
        worst = max(worst, float(np.max(bend / np.maximum(span, 1e-9))))
    return worst < MAX_GRID_BEND


def square_levels(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Each square's level between a grid of corners (rows x columns x 2; the result is one row and one
    column smaller): the mean of SQUARE_SAMPLES x SQUARE_SAMPLES points (nearest pixels) spread bilinearly
    over SQUARE_SAMPLED_SHARE of its side around its centre, so that a dim, noisy board's squares are told
    apart by far more than one pixel's noise."""
    grid = grid.astype(float)
    t = np.linspace(0.5 - SQUARE_SAMPLED_SHARE / 2, 0.5 + SQUARE_SAMPLED_SHARE / 2, SQUARE_SAMPLES)
    down, along = (w[None, None, :, :, None] for w in np.meshgrid(t, t, indexing="ij"))
    p00, p01 = grid[:-1, :-1, None, None], grid[:-1, 1:, None, None]
    p10, p11 = grid[1:, :-1, None, None], grid[1:, 1:, None, None]
    points = (1 - down) * ((1 - along) * p00 + along * p01) + down * ((1 - along) * p10 + along * p11)
    h, w = gray.shape
    cols = np.clip(np.rint(points[..., 0]).astype(int), 0, w - 1)
    rows = np.clip(np.rint(points[..., 1]).astype(int), 0, h - 1)
    return gray[rows, cols].astype(float).mean(axis=(2, 3))


def first_square_is_light(gray: np.ndarray, corners: np.ndarray, board: Board) -> bool:
    """Whether the square inside the first four corners is the light one (canonical order makes it dark
    on boards with an odd total of squares; on others the image decides): the two colours' median levels
    compared, not two squares' (one noisy square turned dim boards by 180 deg)."""
    ic, ir = board.inner
    grid = corners.reshape(ir, ic, 2).astype(float)
    if (ir - 1) * (ic - 1) < 2:  # one square inside the corners: the next one out, to its right, is the other colour
        grid = np.concatenate([grid, 2 * grid[:, -1:] - grid[:, -2:-1]], axis=1)
    levels = square_levels(gray, grid)
    first_colour = _first_colour(levels.shape)
    return bool(np.median(levels[first_colour]) > np.median(levels[~first_colour]))


def _first_colour(shape) -> np.ndarray:
    """The squares (rows x columns) of the colour of the first one: a chessboard's parity."""
    return (np.add.outer(np.arange(shape[0]), np.arange(shape[1])) % 2) == 0


def _squares_alternate(gray, corners, board) -> bool:
    """Whether the squares inside the corners alternate dark and light: the two colours' median levels
    (square_levels) apart by MIN_SQUARE_CONTRAST_SIGMAS of the noise of a square's level, and most squares
    on their colour's side of midway (a laser line across a square does not undo it)."""
    ic, ir = board.inner
    if (ir - 1) * (ic - 1) < 2:
        return True
    levels = square_levels(gray, corners.reshape(ir, ic, 2))
    first_colour = _first_colour(levels.shape)
    first_level, second_level = np.median(levels[first_colour]), np.median(levels[~first_colour])
    x0, y0 = np.floor(corners.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 1
    patch = gray[max(y0, 0) : y1, max(x0, 0) : x1].astype(float)
    # The pixel noise from neighbouring pixels' differences (robust to the squares' edges).
    noise = 1.4826 * np.median(np.abs(np.diff(patch, axis=1))) / np.sqrt(2) if patch.shape[1] > 1 else 0.0
    # The noise of a mean of SQUARE_SAMPLES^2 independent pixels (squares under ~12 px repeat some, and the
    # mean is noisier than this; the second test below still holds there).
    level_noise = max(noise, 0.5) / SQUARE_SAMPLES
    if abs(first_level - second_level) <= MIN_SQUARE_CONTRAST_SIGMAS * level_noise:
        return False
    # Above midway where the squares' colour is the brighter one, below it where it is the darker.
    midway = 0.5 * (first_level + second_level)
    right_side = np.where(first_colour == (first_level > second_level), levels > midway, levels < midway)
    return float(np.mean(right_side)) >= MIN_SQUARES_ON_THEIR_SIDE


def _search_chessboard(gray, inner, scale):
    """The inner corners (N x 2, full-resolution px, not yet sub-pixel) found on the image resized by
    `scale`: the classic detector, then the sector-based one; None when neither finds the board."""
    if scale == 1.0:
        resized = gray
    else:
        resized = cv2.resize(
            gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
        )
    try:
        found, corners = cv2.findChessboardCorners(
            resized, inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not found:
            found, corners = cv2.findChessboardCornersSB(resized, inner, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    except cv2.error:  # an image too small for the detectors' filters (a few pixels): no board in it
        return None
    if not found:
        return None
    # A pixel centre x in the resized image is at (x + 0.5) / scale - 0.5 in the full one.
    return ((corners.reshape(-1, 2) + 0.5) / scale - 0.5).astype(np.float32)


def _search_bright_regions(gray, inner):
    """The inner corners found in a crop around one of the image's largest bright regions: a small board
    lit in a dark scene (a fifth of the image's width, 13 px squares) defeats cv2's detectors on the whole
    image (their thresholds and quad search follow the dark surround) but not on a crop around it."""
    blurred = cv2.GaussianBlur(gray, (5, 5), 0)
    _, bright = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    # Closed over a few pixels, the white squares and the margin make one region with the dark squares in it.
    closing = max(3, int(round(max(gray.shape) / 200)) | 1)
    bright = cv2.morphologyEx(bright, cv2.MORPH_CLOSE, np.ones((closing, closing), np.uint8))
    count, _, stats, _ = cv2.connectedComponentsWithStats(bright)
    h, w = gray.shape
    regions = sorted(
        (
            stats[k]
            for k in range(1, count)
            if MIN_REGION_PX <= stats[k][cv2.CC_STAT_AREA] <= MAX_REGION_OF_IMAGE * h * w
        ),
        key=lambda st: -st[cv2.CC_STAT_AREA],
    )
    for x, y, rw, rh, _ in regions[:BRIGHT_REGIONS_SEARCHED]:
        pad = int(0.25 * max(rw, rh)) + 8
        x0, y0, x1, y1 = max(x - pad, 0), max(y - pad, 0), min(x + rw + pad, w), min(y + rh + pad, h)
        if (x1 - x0) * (y1 - y0) > MAX_REGION_OF_IMAGE * h * w:  # the whole-image searches cover it
            continue
        crop = np.ascontiguousarray(gray[y0:y1, x0:x1])
        for scale in (detection_scale(crop), 2.0 * detection_scale(crop)):
            corners = _search_chessboard(crop, inner, scale)
            if corners is not None:
                return (corners + np.array([x0, y0], np.float32)).astype(np.float32)
    return None


def _subpixel_by_spacing(gray, corners, board):
    """cornerSubPix with each corner's window from its own distance to its nearest grid neighbour: one
    window for the whole board, sized by its most foreshortened row, was too small for the rest (measured
    on a random rig's table views: 0.144 px RMS against the truth, 0.110 px so). The window's share of that
    distance is the one of SUBPIXEL_WINDOWS_OF_SPACING whose corners lie best on local homographies
    (_local_homography_rms) by more than LARGER_WINDOW_GAIN: a blurred board's small squares need a larger
    share (a campaign rig's 9 px squares under a 1.8 px blur: 1.09 px RMS against the truth at 0.3, 0.42 px
    at 0.5, the homographies' RMS 0.3-0.7 times that at 0.3). Where the larger window fitted them only 0-4 %
    better, it was as often 1.1-3.8 times farther from the truth (two campaign rigs' camera views)."""
    ic, ir = board.inner
    grid = corners.reshape(ir, ic, 2)
    gaps = np.full((ir, ic, 4), np.inf)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    down = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    gaps[:, 1:, 0], gaps[:, :-1, 1], gaps[1:, :, 2], gaps[:-1, :, 3] = along, along, down, down
    gap = gaps.min(axis=2).ravel()
    # A window that crosses the image's border refines on replicated pixels: a corner 12 px from it moved
    # 0.64 px with a 25 px window (the 5 MP benchmark's most oblique view), the focal length 0.006 % with it.
    h, w = gray.shape[:2]
    x, y = corners[:, 0], corners[:, 1]
    room = np.floor(np.min([x, y, w - 1 - x, h - 1 - y], axis=0)) - 1

    def refined_at(share):
        half = np.clip(np.minimum(np.floor(share * gap), room), 2, 25).astype(int)
        refined = corners.astype(np.float64).copy()
        for h in np.unique(half):
            refined[half == h] = _subpixel(gray, corners[half == h], h)
        return refined

    return _first_unless_clearly_better((refined_at(share) for share in SUBPIXEL_WINDOWS_OF_SPACING), board)


def _subpixel_denoised(gray, corners, board):
    """_subpixel_by_spacing on the image blurred by the least of SUBPIXEL_BLUR_SIGMAS_PX unless a larger one
    leaves the corners closer to local homographies by more than LARGER_WINDOW_GAIN (noise shows there; a
    shift of all corners alike, which a blur can add, does not)."""
    blurred = (cv2.GaussianBlur(gray, (0, 0), sigma) if sigma > 0 else gray for sigma in SUBPIXEL_BLUR_SIGMAS_PX)
    return _first_unless_clearly_better((_subpixel_by_spacing(image, corners, board) for image in blurred), board)


def _first_unless_clearly_better(candidates, board):
    """The first of the candidate corner sets (in order of preference) unless a later one lies closer to local
    homographies (_local_homography_rms) by more than LARGER_WINDOW_GAIN: a larger window or blur can also
    move the corners alike, a bias no homography shows."""
    best, best_rms = None, np.inf
    for refined in candidates:
        rms = _local_homography_rms(refined, board)
        if best is None or rms < LARGER_WINDOW_GAIN * best_rms:
            best, best_rms = refined, rms
    return best


def _local_homography_rms(corners, board, span=LOCAL_GRID_SPAN) -> float:
    """The RMS distance of the corners from homographies fitted to every block of span x span of them (the
    whole grid where it is smaller): over such a block the lens's distortion is nearly projective, so what
    is left is the corners' own error."""
    ic, ir = board.inner
    grid = corners.reshape(ir, ic, 2).astype(np.float32)
    plane = board.object_points()[:, :2].reshape(ir, ic, 2).astype(np.float32)
    rows, cols = min(span, ir), min(span, ic)
    squares, count = 0.0, 0
    for r in range(ir - rows + 1):
        for c in range(ic - cols + 1):
            source, target = (
                plane[r : r + rows, c : c + cols].reshape(-1, 2),
                grid[r : r + rows, c : c + cols].reshape(-1, 2),
            )
            homography, _ = cv2.findHomography(source, target)
            if homography is None:
                return np.inf
            squares += float(np.sum((cv2.perspectiveTransform(source[None], homography)[0] - target) ** 2))
            count += len(source)
    return float(np.sqrt(squares / max(count, 1)))


def _find_charuco(gray, board):
    """OpenCV's ChArUco detector (markers, then the chessboard corners between them, sub-pixel refined)."""
    detector = cv2.aruco.CharucoDetector(board.charuco_board())
    corners, ids, _, _ = detector.detectBoard(for_detection(gray))
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        corners, ids, _, _ = detector.detectBoard(for_detection(gray, DENOISE_SIGMA_PX))  # searched at full size
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    grid = np.column_stack(np.divmod(ids.ravel(), board.inner[0])).astype(float)
    if np.linalg.matrix_rank(grid - grid.mean(axis=0)) < 2:  # all on one board line (a row, column or diagonal)
        return None
    order = np.argsort(ids.ravel())
    corners = corners.reshape(-1, 2)[order].astype(np.float32)
    # ChArUco corners are chessboard corners: cornerSubPix sharpens them too, with its window kept inside
    # the white border between the corner and the nearest markers (a marker edge in the window biases it; measured:
    # 0.70 px RMS from the detector, 0.10 px after).
    spacing = np.sqrt(cv2.contourArea(cv2.convexHull(corners)) / max(len(corners) - 1, 1))
    border = (board.square_mm - board.marker_mm) / (2 * board.square_mm) * spacing
    return _subpixel(gray, corners, min(spacing / 4, 0.45 * border)), ids.ravel()[order].astype(int)


def _subpixel(gray, corners, half_window):
    half = int(np.clip(half_window, 2, 25))
    refined = cv2.cornerSubPix(
        gray,
        corners.reshape(-1, 1, 2).astype(np.float32),
        (half, half),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4),
    )
    return refined.reshape(-1, 2).astype(np.float64)


def edge_width_px(image: np.ndarray, board: Board, corners: np.ndarray) -> float:
    """The board's mean edge width (px at full resolution, ~2-3 for a sharp image), by OpenCV's chessboard
    sharpness measure on the reduced image."""
    gray = to_gray(image)
    scale = detection_scale(gray)
    small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    small_corners = ((corners + 0.5) * scale - 0.5).astype(np.float32)
    return float(cv2.estimateChessboardSharpness(small, board.inner, small_corners)[0][0] / scale)


def _canonical(gray, corners, board):
    """The corners in canonical order: reversed (the board turned by 180 deg) where the first square is the
    light one."""
    ic, ir = board.inner
    if (ir - 1) * (ic - 1) < 2:  # one square inside the corners: no other colour to compare with
        return corners
    return corners[::-1].copy() if first_square_is_light(gray, corners, board) else corners
