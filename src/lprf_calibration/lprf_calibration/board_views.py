"""Board views from image folders: reading a folder and its manifest, finding the board in each view, and
the board's pose in a view. What every calibration step starts from."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lprf.fileio import read_image
from lprf.manifest import read_manifest

from .board import Board, CalibrationError, find_corners


@dataclass
class View:
    name: str
    image: np.ndarray
    laser_off: np.ndarray | None = None
    table_angle_deg: float | None = None
    corners: np.ndarray | None = None  # the inner corners found (N x 2) ...
    ids: np.ndarray | None = None  # ... and their indices in Board.object_points()
    rotation: np.ndarray | None = None  # board -> camera
    translation: np.ndarray | None = None
    laser_uv: np.ndarray | None = None  # the laser points kept on the board (laser step), ...
    laser_std_px: np.ndarray | None = None  # ... their position standard deviations across the line ...
    laser_scan: str = "rows"  # ... and the tracker's scan direction for them


@dataclass
class ViewSet:
    folder: Path
    board: Board
    views: list
    image_size: tuple  # (width, height)
    skipped: list = field(default_factory=list)


def load_views(folder: str | Path, board: Board | None = None, need_angles: bool = False) -> ViewSet:
    """Reads a folder with manifest.yaml; every image must exist, load and share one size."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    if board is None:
        if not manifest.board:
            raise CalibrationError(
                f"{folder}/manifest.yaml has no `board:` entry; add board: {{cols: 8, rows: 7, "
                "square_mm: 35}} (squares) or give the board explicitly"
            )
        board = Board.from_dict(manifest.board)
    views, size = [], None
    for frame in manifest.frames:
        if need_angles and frame.table_angle_deg is None:
            raise CalibrationError(
                f"{folder}: frame {frame.image} has no table_angle_deg; the table-axis step needs "
                "the commanded angle of every frame"
            )
        image = read_image(folder / frame.image)
        off = read_image(folder / frame.laser_off) if frame.laser_off else None
        for name, img in ((frame.image, image), (frame.laser_off, off)):
            if img is None:
                continue
            shape = (img.shape[1], img.shape[0])
            if size is None:
                size = shape
            elif shape != size:
                raise CalibrationError(
                    f"{folder / name} is {shape[0]}x{shape[1]} but the first image is "
                    f"{size[0]}x{size[1]}; all images of a calibration come from one camera mode"
                )
        views.append(View(frame.image, image, off, frame.table_angle_deg))
    return ViewSet(folder, board, views, size)


def check_image_size(viewset: ViewSet, calibrated_size: tuple) -> None:
    """The later steps need images of the size the camera was calibrated at."""
    if viewset.image_size != tuple(calibrated_size):
        raise CalibrationError(
            f"the images in {viewset.folder} are {viewset.image_size[0]}x{viewset.image_size[1]} but "
            f"the camera was calibrated at {calibrated_size[0]}x{calibrated_size[1]}; use images of "
            "the same camera mode"
        )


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
        warnings.append(
            f"no {viewset.board.describe()} board found in {len(viewset.skipped)} image(s), skipped: "
            + ", ".join(viewset.skipped)
        )
    return found


# ---- camera -------------------------------------------------------------------------------------------
def solve_pose(view: View, board: Board, camera_matrix: np.ndarray, distortion: np.ndarray) -> None:
    obj = board.object_points()[view.ids]
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, view.corners, camera_matrix, distortion, flags=cv2.SOLVEPNP_IPPE)
        if ok:
            rvec, tvec = cv2.solvePnPRefineLM(
                obj,
                view.corners,
                camera_matrix,
                distortion,
                rvec,
                tvec,
                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
            )
    except cv2.error:
        ok = False
    if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        raise CalibrationError(
            f"{view.name}: the board's pose could not be solved (PnP); the corners found do not "
            "span the board (leave the view out, or show more of the board)"
        )
    view.rotation, view.translation = cv2.Rodrigues(rvec)[0], tvec.ravel()


# The laser-plane step (its own module) is called through here by the CLI, the node and the benchmarks.
