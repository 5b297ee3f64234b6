# A calibration board, as lprf_calibration's Board: a chessboard or a ChArUco board, its squares counted (not
# its inner corners), their side, and for ChArUco its markers' side and dictionary. An empty pattern says
# nothing of the board: the receiver takes its own board parameters.
# chessboard, charuco, or empty
string pattern
uint16 cols
uint16 rows
float64 square_mm
# ChArUco only: the markers' side and their OpenCV dictionary (e.g. DICT_5X5_100)
float64 marker_mm
string dictionary
# The plain border around the squares; 0: unknown, only the squares are trusted
float64 margin_mm
