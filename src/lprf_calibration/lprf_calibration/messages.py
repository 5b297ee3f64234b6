"""The calibration core's Board as an lprf_interfaces/CalibrationBoard message, and back: what a
CalibrationFrame says of the board it shows (the node and `lprf bag calibration-from-folders` use it)."""

from __future__ import annotations

from lprf_interfaces.msg import CalibrationBoard

from .board import DEFAULT_DICTIONARY, Board


def board_message(board: Board) -> CalibrationBoard:
    return CalibrationBoard(
        pattern=board.pattern,
        cols=board.cols,
        rows=board.rows,
        square_mm=board.square_mm,
        marker_mm=board.marker_mm,
        dictionary=board.dictionary,
        margin_mm=board.margin_mm,
    )


def board_of_message(message: CalibrationBoard) -> Board | None:
    """The board a message describes; None where its pattern is empty (it says nothing of the board). A
    board the core refuses (too few squares, a size that is no positive number) raises CalibrationError
    with the reason."""
    if not message.pattern:
        return None
    charuco = message.pattern == "charuco"
    return Board(
        int(message.cols),
        int(message.rows),
        float(message.square_mm),
        message.pattern,
        float(message.marker_mm) if charuco else 0.0,
        message.dictionary or DEFAULT_DICTIONARY,
        float(message.margin_mm),
    )
