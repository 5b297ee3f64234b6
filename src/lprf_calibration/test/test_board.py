"""The board's square tests on drawn images: which way round a dim, noisy board lies, and that noise is not
taken for one."""

import numpy as np

from lprf_calibration import board as boards

SQUARE_PX = 20
BOARD = boards.Board(8, 7, 10.0)  # cols + rows odd: canonical order puts a dark square first


def drawn_board(rng, contrast_dn: float, noise_dn: float) -> tuple[np.ndarray, np.ndarray]:
    """(an image of the board's squares with the first one dark, its inner corners in canonical order)."""
    margin = 40
    rows, cols = np.mgrid[0 : BOARD.rows * SQUARE_PX, 0 : BOARD.cols * SQUARE_PX] // SQUARE_PX
    squares = 100.0 + contrast_dn * ((rows + cols) % 2)  # square (0, 0) dark
    image = np.full((BOARD.rows * SQUARE_PX + 2 * margin, BOARD.cols * SQUARE_PX + 2 * margin), 100.0 + contrast_dn)
    image[margin:-margin, margin:-margin] = squares
    image = np.clip(np.rint(image + rng.normal(0.0, noise_dn, image.shape)), 0, 255).astype(np.uint8)
    ic, ir = BOARD.inner
    y, x = np.mgrid[1 : ir + 1, 1 : ic + 1] * SQUARE_PX + margin - 0.5
    return image, np.column_stack([x.ravel(), y.ravel()]).astype(np.float64)


def test_a_dim_noisy_board_is_never_read_turned_by_180_degrees():
    """Contrast 4 DN under 4 DN of noise: two squares' 3x3 means, as the first square's colour was told
    before, disagree with the truth about one time in sixty; the colours' median levels never do."""
    rng = np.random.default_rng(7)
    for _ in range(100):
        image, corners = drawn_board(rng, 4.0, 4.0)
        given = corners if rng.random() < 0.5 else corners[::-1].copy()
        assert np.array_equal(boards._canonical(image, given, BOARD), corners)
        assert boards._squares_alternate(image, corners, BOARD)


def test_noise_where_the_squares_would_be_is_not_a_board():
    rng = np.random.default_rng(8)
    _, corners = drawn_board(rng, 0.0, 4.0)
    for _ in range(100):
        noise, _ = drawn_board(rng, 0.0, 4.0)
        assert not boards._squares_alternate(noise, corners, BOARD)


def drawn_corner_grid(square_px, first_corner, angle_deg, shape, rng) -> tuple[np.ndarray, np.ndarray]:
    """(an image of an unbounded chessboard of `square_px` squares turned by `angle_deg`, drawn at 8 x 8
    samples a pixel, slightly blurred and noisy; BOARD's inner corners, the first at `first_corner`, in
    rows x cols order)."""
    import cv2

    samples, (height, width) = 8, shape
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    y, x = (np.mgrid[0 : samples * height, 0 : samples * width] + 0.5) / samples - 0.5
    along = (c * (x - first_corner[0]) + s * (y - first_corner[1])) / square_px
    down = (-s * (x - first_corner[0]) + c * (y - first_corner[1])) / square_px
    light = (np.floor(along) + np.floor(down)) % 2
    image = 60.0 + 140.0 * light.reshape(height, samples, width, samples).mean(axis=(1, 3))
    image = cv2.GaussianBlur(image, (0, 0), 1.0) + rng.normal(0.0, 1.0, image.shape)
    ic, ir = BOARD.inner
    j, i = np.mgrid[0:ir, 0:ic] * square_px
    corners = np.column_stack([(c * i - s * j).ravel(), (s * i + c * j).ravel()]) + np.asarray(first_corner)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), corners


def test_a_corner_near_the_image_border_is_refined_within_the_image():
    """The refinement window shrinks to fit. A corner 9 px from the border, its edges oblique to it: a
    25 px window reads replicated pixels, which continue the edges along the border, not across it."""
    rng = np.random.default_rng(9)
    image, truth = drawn_corner_grid(60.0, (9.3, 200.6), -25.0, (540, 520), rng)
    start = truth + rng.uniform(-0.7, 0.7, truth.shape)
    refined = boards._subpixel_by_spacing(image, start.astype(np.float32), BOARD)
    error = np.linalg.norm(refined - truth, axis=1)
    assert error[0] < 0.05 and np.max(error) < 0.05, error


def test_a_chessboard_is_the_same_board_whatever_its_charuco_fields_say():
    """The calibration node tells a session's board from a frame's by equality: a chessboard's marker and
    dictionary (which the node's parameters always carry) must not make two of the same board differ."""
    given = boards.Board(8, 7, 35.0, "chessboard", 12.0, "DICT_4X4_50")
    assert given == boards.Board.from_dict(given.to_dict()) == boards.Board(8, 7, 35.0)
    assert boards.Board(8, 7, 35.0, "charuco", 26.0) != boards.Board(8, 7, 35.0, "charuco", 20.0)
