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
