"""Camera calibration files in the camera_calibration_parsers YAML format (what ROS's camera_calibration
writes and camera_info_manager reads): image_width, image_height, camera_name, camera_matrix,
distortion_model, distortion_coefficients, rectification_matrix, projection_matrix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from lprf.errors import LprfError
from lprf.fileio import read_yaml, write_text


def _matrix(data: dict, key: str, rows: int, cols: int | None = None) -> np.ndarray:
    block = data.get(key)
    if not isinstance(block, dict) or "data" not in block:
        raise LprfError(f"`{key}` needs rows, cols and data")
    values = np.asarray(block["data"], dtype=float)
    cols = cols or int(block.get("cols", values.size // rows))
    if values.size != rows * cols:
        raise LprfError(f"`{key}` has {values.size} values; expected {rows}x{cols}")
    return values.reshape(rows, cols)


def read_camera_yaml(path) -> dict:
    """{width, height, camera_name, camera_matrix (3x3), distortion_model, distortion_coefficients,
    rectification_matrix (3x3), projection_matrix (3x4)}; the top-level keys of the file beyond the camera
    part (lprf's own calibration data) are returned under 'extra'."""
    path = Path(path)
    data = read_yaml(path, "calibration file")
    if not isinstance(data, dict):
        raise LprfError(f"{path} is not a camera calibration file")
    try:
        k = _matrix(data, "camera_matrix", 3, 3)
        d = np.asarray(data["distortion_coefficients"]["data"], dtype=float)
        out = {
            "width": int(data["image_width"]),
            "height": int(data["image_height"]),
            "camera_name": str(data.get("camera_name", "lprf_camera")),
            "camera_matrix": k.tolist(),
            "distortion_model": str(data.get("distortion_model", "plumb_bob")),
            "distortion_coefficients": d.tolist(),
            "rectification_matrix": (
                _matrix(data, "rectification_matrix", 3, 3) if "rectification_matrix" in data else np.eye(3)
            ).tolist(),
            "projection_matrix": (
                _matrix(data, "projection_matrix", 3, 4)
                if "projection_matrix" in data
                else np.hstack([k, np.zeros((3, 1))])
            ).tolist(),
        }
    except (KeyError, TypeError, ValueError, LprfError) as exc:
        raise LprfError(
            f"{path} is not a complete camera calibration ({exc}); it needs image_width, image_height, "
            "camera_matrix and distortion_coefficients"
        ) from None
    out["extra"] = {k: v for k, v in data.items() if k not in CAMERA_KEYS}
    return out


CAMERA_KEYS = (
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
)


def camera_yaml_text(camera: dict, extra: dict | None = None) -> str:
    k = np.asarray(camera["camera_matrix"], float)
    d = [float(x) for x in camera["distortion_coefficients"]]
    r = np.asarray(camera.get("rectification_matrix", np.eye(3)), float)
    p = np.asarray(camera.get("projection_matrix", np.hstack([k, np.zeros((3, 1))])), float)
    data = {
        "image_width": int(camera["width"]),
        "image_height": int(camera["height"]),
        "camera_name": camera.get("camera_name", "lprf_camera"),
        "camera_matrix": {"rows": 3, "cols": 3, "data": k.ravel().tolist()},
        "distortion_model": camera.get("distortion_model", "plumb_bob"),
        "distortion_coefficients": {"rows": 1, "cols": len(d), "data": d},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": r.ravel().tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": p.ravel().tolist()},
    }
    data.update(extra or {})
    return yaml.safe_dump(data, sort_keys=False)


def write_camera_yaml(path, camera: dict, extra: dict | None = None):
    write_text(path, camera_yaml_text(camera, extra))
