"""The simulated camera: pinhole projection with Brown-Conrady distortion exactly as OpenCV defines it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lprf.camera_model import CameraModel
from lprf.errors import LprfError


class SimParameterError(LprfError, ValueError):
    """A simulator parameter is out of its valid range; the message says which and how to fix it."""


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics (pixels) and OpenCV distortion coefficients (k1, k2, p1, p2, k3) of a camera.

    Pixel (column j, row i) has its centre at (u, v) = (j, i) and covers [j-0.5, j+0.5] x [i-0.5, i+0.5].
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self):
        if int(self.width) != self.width or int(self.height) != self.height or self.width < 8 or self.height < 8:
            raise SimParameterError(
                f"camera size {self.width}x{self.height} px: width and height must be whole numbers >= 8"
            )
        values = [self.fx, self.fy, self.cx, self.cy, *self.distortion]
        if not all(np.isfinite(values)):
            raise SimParameterError("camera parameters must be finite numbers")
        if self.fx <= 0 or self.fy <= 0:
            raise SimParameterError(
                f"focal length fx={self.fx}, fy={self.fy} px: both must be positive "
                "(focal length in mm divided by the pixel pitch in mm)"
            )
        self._check_distortion_is_monotonic()

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """In OpenCV's order: k1, k2, p1, p2, k3."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    def model(self) -> CameraModel:
        """The exact camera model, as a calibration states it."""
        return CameraModel(self.width, self.height, self.matrix, self.distortion)

    @classmethod
    def from_sensor(
        cls, width: int, height: int, focal_length_mm: float, pixel_pitch_um: float, **distortion: float
    ) -> "PinholeCamera":
        if pixel_pitch_um <= 0:
            raise SimParameterError(f"pixel pitch {pixel_pitch_um} um must be positive")
        f_px = focal_length_mm * 1000.0 / pixel_pitch_um
        return cls(width, height, f_px, f_px, (width - 1) / 2.0, (height - 1) / 2.0, **distortion)

    def scaled(self, factor: float) -> "PinholeCamera":
        """The same optics on a sensor binned by `factor` (pixel centres stay consistent)."""
        return PinholeCamera(
            int(round(self.width * factor)),
            int(round(self.height * factor)),
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            self.k1,
            self.k2,
            self.p1,
            self.p2,
            self.k3,
        )

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted image coordinates (x', y') -> distorted (x'', y'') (thesis Sec. 3.1)."""
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """3D points in the camera optical frame (..., 3) -> distorted pixel coordinates (..., 2) (thesis eq. 3.1)."""
        points = np.asarray(points, dtype=np.float64)
        xy = points[..., :2] / points[..., 2:3]
        d = self.distort(xy)
        return np.stack([self.fx * d[..., 0] + self.cx, self.fy * d[..., 1] + self.cy], axis=-1)

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixel coordinates (..., 2) -> ray directions (x', y', 1) in the camera frame (..., 3).

        Inverts the distortion by Newton's method to machine precision (cv2.undistortPoints stops after
        a fixed number of fixed-point iterations, too early for ground truth)."""
        uv = np.asarray(uv, dtype=np.float64)
        target = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)
        xy = target.copy()
        for _ in range(30):
            residual = self.distort(xy) - target
            if np.max(np.abs(residual), initial=0.0) < 1e-15:
                break
            j = self._distortion_jacobian(xy)
            det = j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]
            dx = (j[..., 1, 1] * residual[..., 0] - j[..., 0, 1] * residual[..., 1]) / det
            dy = (-j[..., 1, 0] * residual[..., 0] + j[..., 0, 0] * residual[..., 1]) / det
            xy[..., 0] -= dx
            xy[..., 1] -= dy
        return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)

    def _distortion_jacobian(self, xy: np.ndarray) -> np.ndarray:
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)  # d radial / d r2
        j = np.empty(xy.shape[:-1] + (2, 2))
        j[..., 0, 0] = radial + 2 * x * x * dradial + 2 * self.p1 * y + 6 * self.p2 * x
        j[..., 0, 1] = 2 * x * y * dradial + 2 * self.p1 * x + 2 * self.p2 * y
        j[..., 1, 0] = 2 * x * y * dradial + 2 * self.p1 * x + 2 * self.p2 * y
        j[..., 1, 1] = radial + 2 * y * y * dradial + 6 * self.p1 * y + 2 * self.p2 * x
        return j

    def _check_distortion_is_monotonic(self):
        """Radial distortion must not fold the image back on itself inside the field of view, or a pixel
        would see two directions."""
        corners = np.array(
            [[-0.5 - self.cx, -0.5 - self.cy], [self.width - 0.5 - self.cx, self.height - 0.5 - self.cy]]
        )
        r_max = np.hypot(np.max(np.abs(corners[:, 0])) / self.fx, np.max(np.abs(corners[:, 1])) / self.fy) * 1.2
        r = np.linspace(0.0, r_max, 512)
        r2 = r * r
        rd = r * (1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3)))
        if np.any(np.diff(rd) <= 0):
            raise SimParameterError(
                f"distortion k1={self.k1}, k2={self.k2}, k3={self.k3} folds the image within the field of view "
                f"(distorted radius stops growing before r={r_max:.3f}); use smaller radial coefficients"
            )
