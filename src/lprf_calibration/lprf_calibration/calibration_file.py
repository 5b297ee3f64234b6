"""The calibration file: one YAML whose camera part is in the camera_calibration_parsers format (so other
ROS tools read it) and whose `lprf:` part holds the laser plane, the table axis, the calibrated region,
their uncertainties and the date. Written atomically: a reader sees the old file or the new one."""

from __future__ import annotations

import datetime
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lprf import geometry as geo
from lprf.camera_model import CameraModel
from lprf.fileio import plain

from .board import CalibrationError

FORMAT_VERSION = 1
SECTIONS_WITH_WARNINGS = ("camera", "laser_plane", "table_axis", "joint_refinement")


@dataclass
class Calibration:
    camera: CameraModel  # the camera_calibration_parsers part
    lprf: dict = field(default_factory=dict)

    @property
    def camera_matrix(self) -> np.ndarray:
        return self.camera.camera_matrix

    @property
    def distortion(self) -> np.ndarray:
        return self.camera.distortion

    @property
    def intrinsic_std(self) -> np.ndarray | None:
        """The camera step's standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3, or None."""
        std = self.lprf.get("camera", {}).get("intrinsic_std")
        names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
        return None if not isinstance(std, dict) else np.array([float(std.get(n, 0.0)) for n in names])

    @property
    def intrinsic_cov(self) -> np.ndarray | None:
        """The camera step's 9 x 9 covariance of fx, fy, cx, cy, k1, k2, p1, p2, k3; from files written
        before it was stored, its standard deviations alone (independent); or None."""
        cov = self.lprf.get("camera", {}).get("intrinsic_covariance")
        return self.intrinsic_std if cov is None else np.asarray(cov, float)

    @property
    def laser_plane(self) -> tuple[np.ndarray, float] | None:
        """(unit normal, d in metres) in the camera optical frame, or None before the laser step."""
        plane = self.lprf.get("laser_plane")
        return None if not plane else (np.asarray(plane["normal"], float), float(plane["d_m"]))

    @property
    def table_axis(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(point on the table top, unit direction up) in the camera optical frame, or None."""
        axis = self.lprf.get("table_axis")
        return None if not axis else (np.asarray(axis["point_m"], float), np.asarray(axis["direction"], float))

    @classmethod
    def from_sim_truth(cls, truth: dict) -> "Calibration":
        """The virtual LPRF's exact model (a frame's ground truth) as a calibration: for testing what comes
        after the calibration, and as the reference the calibration is measured against."""
        cam, table, plane = truth["camera"], np.array(truth["camera_from_table"]), truth["laser_plane"]
        return cls(
            CameraModel.from_dict(cam),
            {
                "laser_plane": {"normal": plane["normal"], "d_m": plane["d"]},
                "table_axis": {
                    "point_m": table[:3, 3].tolist(),
                    "direction": table[:3, 2].tolist(),
                    "x_axis_at_zero": table[:3, 0].tolist(),
                },
            },
        )

    def with_laser_plane(self, scale: float = 1.0, tilt_deg: float = 0.0) -> "Calibration":
        """A copy whose laser plane has its distance d times `scale` (triangulated points scale with d, eq.
        3.4: X = -d r / (n . r)) and its normal tilted by `tilt_deg` about the plane's first in-plane
        direction: a scale correction, or a known error put in to see that an evaluation finds it."""
        n, d = self.laser_plane
        tilt = geo.axis_rotation(geo.perpendicular_basis(n)[0], np.zeros(3), np.radians(tilt_deg))[0]
        plane = {**self.lprf["laser_plane"], "normal": (tilt @ n).tolist(), "d_m": d * scale}
        return Calibration(self.camera, {**self.lprf, "laser_plane": plane})

    def update(self, section: str, values: dict) -> None:
        """Sets a section. A step's section calibrated again after a joint refinement leaves that refinement
        behind: its record says so (`superseded`), as `superseded` returns."""
        now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        joint = self.lprf.get("joint_refinement")
        if section in ("laser_plane", "table_axis") and isinstance(joint, dict):
            joint["superseded"] = (
                f"{section} calibrated again on {now}, after this joint refinement: this record "
                "describes the earlier values; run `lprf calibrate all` to refine them jointly again"
            )
        self.lprf[section] = values
        self.lprf["version"] = FORMAT_VERSION
        self.lprf.setdefault("dates", {})[section] = now

    @property
    def superseded(self) -> str:
        """Why the file's joint refinement no longer covers every step, or ''."""
        joint = self.lprf.get("joint_refinement")
        superseded = joint.get("superseded") if isinstance(joint, dict) else None
        return superseded if isinstance(superseded, str) else ""

    @property
    def warnings(self) -> list[str]:
        """Every warning the calibration's steps left in the file, each prefixed by its step: a figure that
        may miss its goal, which whatever is measured with this calibration inherits."""
        found = []
        for section in SECTIONS_WITH_WARNINGS:
            record = self.lprf.get(section)
            if isinstance(record, dict):
                found += [f"{section}: {w}" for w in record.get("warnings") or []]
        return found + ([f"joint_refinement: {self.superseded}"] if self.superseded else [])

    def write(self, path: str | Path) -> None:
        self.camera.write_yaml(path, {"lprf": plain(self.lprf)})


def read_calibration(path: str | Path, need: Iterable[str] = ()) -> Calibration:
    """Reads a calibration file; `need` names the lprf sections that must be there (laser_plane, table_axis)."""
    camera, extra = CameraModel.read_yaml(path)
    lprf = extra.get("lprf") or {}
    if not isinstance(lprf, dict):
        raise CalibrationError(f"{path}: the `lprf:` section is not a mapping")
    _check_sections(path, lprf)
    missing = [n for n in need if n not in lprf]
    if missing:
        steps = {"laser_plane": "lprf calibrate laser", "table_axis": "lprf calibrate table"}
        raise CalibrationError(
            f"{path} has no {', '.join(missing)} yet; run " + " and ".join(steps[m] for m in missing) + " first"
        )
    return Calibration(camera, lprf)


def _check_sections(path, lprf: dict):
    """The lprf sections hold what their readers take; a hand-edited file is refused with what is wrong."""
    shapes = {"laser_plane": {"normal": 3, "d_m": 1}, "table_axis": {"point_m": 3, "direction": 3}}
    for section, fields in shapes.items():
        if section not in lprf:
            continue
        for name, size in fields.items():
            try:
                value = np.asarray(lprf[section][name], dtype=float)
            except (KeyError, TypeError, ValueError, OverflowError):
                raise CalibrationError(
                    f"{path}: lprf.{section}.{name} is missing or not numeric; re-run the "
                    f"{section.replace('_', ' ')} step"
                ) from None
            # d_m is one number, not a list of one: its reader takes float() of it.
            if value.shape != ((size,) if size > 1 else ()) or not np.all(np.isfinite(value)):
                raise CalibrationError(f"{path}: lprf.{section}.{name} needs {size} finite number(s)")
    for section in SECTIONS_WITH_WARNINGS:
        record = lprf.get(section)
        warnings = record.get("warnings") if isinstance(record, dict) else None
        if warnings is not None and not (isinstance(warnings, list) and all(isinstance(w, str) for w in warnings)):
            raise CalibrationError(
                f"{path}: lprf.{section}.warnings needs a list of texts; re-run "
                + ("`lprf calibrate all`" if section == "joint_refinement" else f"the {section.replace('_', ' ')} step")
                + ", or delete it"
            )
    camera = lprf.get("camera", {})
    if not isinstance(camera, dict):
        raise CalibrationError(f"{path}: lprf.camera is not a mapping; re-run the camera step")
    std = camera.get("intrinsic_std")
    if std is not None:
        try:
            numeric = isinstance(std, dict) and all(np.isfinite(float(v)) for v in std.values())
        except (TypeError, ValueError, OverflowError):
            numeric = False
        if not numeric:
            raise CalibrationError(
                f"{path}: lprf.camera.intrinsic_std needs a finite number for each of fx, fy, cx, "
                "cy, k1, k2, p1, p2, k3; re-run the camera step, or delete it"
            )
    if camera.get("intrinsic_covariance") is not None:
        try:
            cov = np.asarray(camera["intrinsic_covariance"], dtype=float)
        except (TypeError, ValueError, OverflowError):
            cov = None
        if cov is None or cov.shape != (9, 9) or not np.all(np.isfinite(cov)):
            raise CalibrationError(
                f"{path}: lprf.camera.intrinsic_covariance needs 9 x 9 finite numbers (fx, fy, "
                "cx, cy, k1, k2, p1, p2, k3); re-run the camera step, or delete it"
            )
        # Judged on the correlations: the variances differ by orders (px^2 against k3's).
        scale = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        corr = cov / np.maximum(np.outer(scale, scale), 1e-300)
        if np.abs(corr - corr.T).max() > 1e-4 or np.linalg.eigvalsh(0.5 * (corr + corr.T)).min() < -1e-6:
            raise CalibrationError(
                f"{path}: lprf.camera.intrinsic_covariance is not a covariance (symmetric, no "
                "negative variance in any direction); re-run the camera step, or delete it"
            )
