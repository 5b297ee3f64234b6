"""Reconstruction (thesis Secs. 3.3 and 3.6): tracked line points -> viewing rays -> the laser plane
(eq. 3.4) -> 3D points in the camera optical frame; each cut turned back by its table angle about the
calibrated axis into the table (object) frame `lprf_table`: origin where the axis meets the table top (the
board's face in the axis step, less the board's thickness), z up along the axis, x the board's x axis at
table angle 0."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from lprf import geometry as geo
from lprf.camera_model import CameraModel
from lprf.errors import LprfError
from lprf_calibration.calibration_file import Calibration


class ReconstructionError(LprfError):
    pass


@dataclass
class Model:
    camera: CameraModel
    plane_normal: np.ndarray
    plane_d: float
    axis_point: np.ndarray | None  # on the table top (camera frame, m)
    axis_direction: np.ndarray | None
    table_rotation: np.ndarray | None  # rows: the table frame's axes in camera coordinates

    @classmethod
    def from_calibration(cls, calibration: Calibration, board_thickness_mm: float = 0.0) -> "Model":
        if calibration.laser_plane is None:
            raise ReconstructionError(
                "the calibration has no laser plane: run the laser step "
                "(lprf calibrate laser, or /lprf/calibration/calibrate_laser_plane) first"
            )
        if not 0.0 <= board_thickness_mm < 100.0:
            raise ReconstructionError(f"board thickness {board_thickness_mm} mm: give 0 to 100 mm")
        n, d = calibration.laser_plane
        point = direction = rotation = None
        if calibration.table_axis is not None:
            point, direction = calibration.table_axis
            x = calibration.lprf["table_axis"].get("x_axis_at_zero")
            if x is None:
                raise ReconstructionError(
                    "the calibration's table axis has no x_axis_at_zero (an older file); re-run the table step"
                )
            x = np.asarray(x, float)
            point = point - direction * board_thickness_mm / 1000.0
            rotation = np.stack([x, np.cross(direction, x), direction])
        return cls(calibration.camera, n, d, point, direction, rotation)

    @property
    def has_table(self) -> bool:
        return self.table_rotation is not None


def triangulate(model: Model, u: np.ndarray, v: np.ndarray, undistorted: bool = False) -> np.ndarray:
    """Camera-plane triangulation (eq. 3.4): the points (N x 3, camera optical frame, m) where the rays of
    the image points meet the laser plane; rays nearly parallel to the plane give NaN. `undistorted`: the
    points were already undistorted with the camera model (pixel coordinates of the ideal pinhole)."""
    uv = np.column_stack([np.asarray(u, float), np.asarray(v, float)])
    if undistorted:
        rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(model.camera.camera_matrix).T
    else:
        rays = geo.rays(uv, *model.camera.opencv())
    return geo.intersect_rays_with_plane(rays, model.plane_normal, model.plane_d)


def to_table(model: Model, points: np.ndarray, angle: float) -> np.ndarray:
    """Camera-frame points of a cut taken at table angle `angle` (rad) in the table frame: turned back by
    -angle about the axis (thesis Sec. 3.6, the rotation L about a line through a point; the thesis prints its
    translation with misplaced parentheses, here t = p - R p), then expressed in the table's axes."""
    if not model.has_table:
        raise ReconstructionError(
            "the calibration has no table axis: run the table step first, or keep cuts in the camera frame"
        )
    rotation, shift = geo.axis_rotation(model.axis_direction, model.axis_point, -angle)
    at_zero = points @ rotation.T + shift
    return (at_zero - model.axis_point) @ model.table_rotation.T


def table_to_camera(model: Model, points: np.ndarray, angle: float = 0.0) -> np.ndarray:
    """Table-frame points in the camera optical frame with the table at `angle` (rad): the inverse of
    to_table, e.g. to compare a scan with a true surface known in the camera frame, or to find where a
    point was seen in the image."""
    at_zero = points @ model.table_rotation + model.axis_point
    if angle == 0.0:
        return at_zero
    rotation, shift = geo.axis_rotation(model.axis_direction, model.axis_point, angle)
    return at_zero @ rotation.T + shift


def in_table_frame_of(model: Model, points: np.ndarray, camera_from_table: np.ndarray) -> np.ndarray:
    """Table-frame points made with `model` re-expressed in another table frame, given by its pose in the
    camera frame at table angle 0 (4 x 4): e.g. the simulator's true table, so that every calibration
    error (axis, plane, intrinsics) shows against the true surfaces instead of cancelling."""
    pose = np.asarray(camera_from_table, float)
    return (table_to_camera(model, points) - pose[:3, 3]) @ pose[:3, :3]


def image_points(model: Model, points: np.ndarray) -> np.ndarray:
    """Where camera-frame points are seen in the (distorted) image, px (N x 2): the camera model forwards."""
    projected, _ = cv2.projectPoints(
        np.asarray(points, np.float64).reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        *model.camera.opencv(),
    )
    return projected.reshape(-1, 2)


def check_image_size(model: Model, width: int, height: int) -> None:
    if (width, height) != model.camera.size:
        raise ReconstructionError(
            f"a {width}x{height} line cannot be triangulated with a calibration made at "
            f"{model.camera.width}x{model.camera.height}; calibrate at this resolution"
        )


def cloud_array(points: np.ndarray, intensity: np.ndarray, angle: float) -> np.ndarray:
    """The packed point records of a PointCloud2 (x, y, z, intensity, angle; float32, little endian)."""
    out = np.empty(len(points), dtype=CLOUD_DTYPE)
    out["x"], out["y"], out["z"] = points[:, 0], points[:, 1], points[:, 2]
    out["intensity"], out["angle"] = intensity, angle
    return out


CLOUD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("angle", "<f4")])


def quaternion_matrix(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w), as ROS writes them."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def in_scan_volume(points: np.ndarray, radius: float, height: float) -> np.ndarray:
    """Mask of table-frame points inside the cylinder of the scanning volume (radius about the axis, from
    the table top up to height, m)."""
    return (np.hypot(points[:, 0], points[:, 1]) <= radius) & (points[:, 2] >= -1e-3) & (points[:, 2] <= height)


def off_table_top(points: np.ndarray, tolerance: float) -> np.ndarray:
    """Mask of table-frame points farther than tolerance (m) from the table top z = 0."""
    return np.abs(points[:, 2]) > tolerance
