"""The ChArUco board definition shared by the simulator (which draws it) and the calibration (which
detects it): OpenCV's CharucoBoard, counted in squares like the chessboard."""

from __future__ import annotations

import cv2

from lprf.errors import LprfError

DEFAULT_DICTIONARY = "DICT_5X5_100"


def charuco_board(
    cols: int, rows: int, square_m: float, marker_m: float, dictionary: str = DEFAULT_DICTIONARY
) -> cv2.aruco.CharucoBoard:
    if not 0 < marker_m < square_m:
        raise LprfError(
            f"ChArUco marker {marker_m * 1000:g} mm must be smaller than the square ({square_m * 1000:g} mm)"
        )
    name = dictionary.upper()
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise LprfError(f"ArUco dictionary '{dictionary}' is unknown; use one of {', '.join(known)}")
    aruco_dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    needed = (cols * rows) // 2
    if needed > aruco_dictionary.bytesList.shape[0]:
        raise LprfError(
            f"a {cols}x{rows} ChArUco board needs {needed} markers; {name} has {aruco_dictionary.bytesList.shape[0]}"
        )
    return cv2.aruco.CharucoBoard((cols, rows), square_m, marker_m, aruco_dictionary)
