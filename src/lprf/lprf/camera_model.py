"""The camera model, one type for every package: the pinhole matrix K and the Brown (plumb_bob) distortion of
the thesis (Sec. 3.2), with the image size, and its conversions to the camera_calibration_parsers YAML (what
ROS's camera_calibration writes and camera_info_manager reads), to sensor_msgs/CameraInfo and to OpenCV's
arrays. A monocular camera's P is K with a zero fourth column, built here only."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from lprf import names
from lprf.errors import LprfError
from lprf.fileio import read_yaml, write_text

if TYPE_CHECKING:
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import CameraInfo

DEFAULT_NAME = "lprf_camera"
YAML_KEYS = (
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
)


@dataclass
class CameraModel:
    width: int
    height: int
    camera_matrix: np.ndarray  # K, 3 x 3
    distortion: np.ndarray  # plumb_bob: k1, k2, p1, p2, k3
    distortion_model: str = "plumb_bob"
    name: str = DEFAULT_NAME
    rectification: np.ndarray = field(default_factory=lambda: np.eye(3))
    projection: np.ndarray | None = None  # P, 3 x 4; None: a monocular camera's, K | 0

    def __post_init__(self) -> None:
        self.width, self.height = int(self.width), int(self.height)
        self.camera_matrix = np.asarray(self.camera_matrix, float).reshape(3, 3)
        self.distortion = np.asarray(self.distortion, float).ravel()
        self.rectification = np.asarray(self.rectification, float).reshape(3, 3)
        if self.projection is not None:
            self.projection = np.asarray(self.projection, float).reshape(3, 4)
        if self.width <= 0 or self.height <= 0:
            raise LprfError(f"a camera of {self.width}x{self.height} px: both must be positive")
        if not (np.all(np.isfinite(self.camera_matrix)) and np.all(np.isfinite(self.distortion))):
            raise LprfError("the camera matrix and the distortion coefficients must be finite numbers")

    @property
    def size(self) -> tuple:
        """(width, height) in px, as OpenCV takes it."""
        return self.width, self.height

    @property
    def projection_matrix(self) -> np.ndarray:
        if self.projection is not None:
            return self.projection
        return np.hstack([self.camera_matrix, np.zeros((3, 1))])

    def opencv(self) -> tuple:
        """(K, distortion) as OpenCV's functions take them."""
        return self.camera_matrix, self.distortion

    def with_intrinsics(self, camera_matrix: np.ndarray, distortion: np.ndarray) -> CameraModel:
        """A copy with new K and distortion (a refinement's): its P follows K."""
        return CameraModel(
            self.width, self.height, camera_matrix, distortion, self.distortion_model, self.name, self.rectification
        )

    # ---- the simulator's truth files and other plain mappings (camera-file keys) ----------------------------
    @classmethod
    def from_dict(cls, data: dict) -> CameraModel:
        """From a mapping with the keys width, height, camera_matrix, distortion_coefficients (and optionally
        distortion_model, camera_name, rectification_matrix, projection_matrix): the simulator's truth['camera']."""
        try:
            return cls(
                data["width"],
                data["height"],
                data["camera_matrix"],
                data["distortion_coefficients"],
                str(data.get("distortion_model", "plumb_bob")),
                str(data.get("camera_name", DEFAULT_NAME)),
                data.get("rectification_matrix", np.eye(3)),
                data.get("projection_matrix"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise LprfError(
                f"not a camera model ({exc}): it needs width, height, camera_matrix (3x3) and distortion_coefficients"
            ) from None

    def to_dict(self) -> dict:
        """The simulator's truth['camera'] form, in plain lists (for JSON): K, distortion and size; a
        monocular camera's R and P follow from them."""
        return {
            "width": self.width,
            "height": self.height,
            "camera_matrix": self.camera_matrix.tolist(),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": self.distortion.tolist(),
        }

    # ---- camera_calibration_parsers YAML ------------------------------------------------------------------
    def yaml_text(self, extra: dict | None = None) -> str:
        """The file's text; `extra`'s top-level keys (lprf's own calibration data) follow the camera's."""
        d = self.distortion.tolist()
        data = {
            "image_width": self.width,
            "image_height": self.height,
            "camera_name": self.name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": self.camera_matrix.ravel().tolist()},
            "distortion_model": self.distortion_model,
            "distortion_coefficients": {"rows": 1, "cols": len(d), "data": d},
            "rectification_matrix": {"rows": 3, "cols": 3, "data": self.rectification.ravel().tolist()},
            "projection_matrix": {"rows": 3, "cols": 4, "data": self.projection_matrix.ravel().tolist()},
        }
        data.update(extra or {})
        return yaml.safe_dump(data, sort_keys=False)

    def write_yaml(self, path: str | Path, extra: dict | None = None) -> None:
        """Written atomically: a reader sees the old file or the new one."""
        write_text(path, self.yaml_text(extra))

    @classmethod
    def read_yaml(cls, path: str | Path) -> tuple[CameraModel, dict]:
        """(CameraModel, the file's top-level keys beyond the camera part) from a camera_calibration_parsers
        YAML file; LprfError says what is missing."""
        path = Path(path)
        data = read_yaml(path, "calibration file")
        if not isinstance(data, dict):
            raise LprfError(f"{path} is not a camera calibration file")
        try:
            model = cls(
                int(data["image_width"]),
                int(data["image_height"]),
                _matrix(data, "camera_matrix", 3, 3),
                np.asarray(data["distortion_coefficients"]["data"], dtype=float),
                str(data.get("distortion_model", "plumb_bob")),
                str(data.get("camera_name", DEFAULT_NAME)),
                _matrix(data, "rectification_matrix", 3, 3) if "rectification_matrix" in data else np.eye(3),
                _matrix(data, "projection_matrix", 3, 4) if "projection_matrix" in data else None,
            )
        except (KeyError, TypeError, ValueError, LprfError) as exc:
            raise LprfError(
                f"{path} is not a complete camera calibration ({exc}); it needs image_width, image_height, "
                "camera_matrix and distortion_coefficients"
            ) from None
        return model, {k: v for k, v in data.items() if k not in YAML_KEYS}

    # ---- sensor_msgs/CameraInfo (imported here only: the rest of the type needs no ROS) -------------------
    def to_camera_info(self, stamp: Time, frame_id: str = names.CAMERA_OPTICAL_FRAME) -> CameraInfo:
        from sensor_msgs.msg import CameraInfo

        msg = CameraInfo()
        msg.header.stamp = stamp
        msg.header.frame_id = frame_id
        msg.width, msg.height = self.width, self.height
        msg.distortion_model = self.distortion_model
        msg.d = self.distortion.tolist()
        msg.k = self.camera_matrix.ravel().tolist()
        msg.r = self.rectification.ravel().tolist()
        msg.p = self.projection_matrix.ravel().tolist()
        return msg

    @classmethod
    def from_camera_info(cls, msg: CameraInfo) -> CameraModel:
        """The model a CameraInfo carries; LprfError for a message that holds none (K all zero: uncalibrated)."""
        k = np.reshape(np.asarray(msg.k, float), (3, 3))
        if not k[0, 0] or not k[1, 1]:
            raise LprfError("the CameraInfo has no camera matrix (K is zero: the camera is not calibrated)")
        p = np.reshape(np.asarray(msg.p, float), (3, 4)) if any(msg.p) else None
        r = np.reshape(np.asarray(msg.r, float), (3, 3)) if any(msg.r) else np.eye(3)
        return cls(msg.width, msg.height, k, list(msg.d), msg.distortion_model or "plumb_bob", DEFAULT_NAME, r, p)


def _matrix(data: dict, key: str, rows: int, cols: int) -> np.ndarray:
    block = data.get(key)
    if not isinstance(block, dict) or "data" not in block:
        raise LprfError(f"`{key}` needs rows, cols and data")
    values = np.asarray(block["data"], dtype=float)
    if values.size != rows * cols:
        raise LprfError(f"`{key}` has {values.size} values; expected {rows}x{cols}")
    return values.reshape(rows, cols)
