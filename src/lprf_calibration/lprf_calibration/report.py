"""PNG reports of the calibration steps (matplotlib, no display needed), written atomically."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lprf import geometry as geo
from lprf.fileio import write_bytes
from lprf.pictures import png_bytes, pyplot

if TYPE_CHECKING:
    from .camera_step import CameraCalibration
    from .laser_plane import LaserPlaneCalibration
    from .table_step import TableAxisCalibration


def _figure(ncols, title):
    plt = pyplot()
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 4.8))
    fig.suptitle(title)
    return fig, np.atleast_1d(axes)


def _save(fig, path):
    fig.tight_layout()
    write_bytes(path, png_bytes(fig, dpi=90))


def camera_report(cal: CameraCalibration, path: str | Path) -> None:
    fig, (bars, cover) = _figure(2, f"Camera calibration: RMS {cal.rms_px:.3f} px")
    names = list(cal.per_image_px)
    bars.bar(range(len(names)), list(cal.per_image_px.values()))
    bars.axhline(cal.rms_px, color="k", ls="--", label="overall RMS")
    bars.set_xticks(range(len(names)), names, rotation=90, fontsize=6)
    bars.set_ylabel("reprojection error (px)")
    bars.legend()
    w, h = cal.image_size
    for view in cal.views:
        cover.plot(view.corners[:, 0], view.corners[:, 1], ".", ms=2)
    hull = np.array(cal.region["hull"] + cal.region["hull"][:1])
    cover.plot(hull[:, 0], hull[:, 1], "k-", label="calibrated region")
    r0, r1 = cal.region["rows"]
    cover.axhspan(r0, r1, color="g", alpha=0.08, label="calibrated rows")
    cover.set_xlim(0, w)
    cover.set_ylim(h, 0)
    cover.set_aspect("equal")
    cover.set_title(
        "corner coverage " + " ".join(f"{n} {c:.0%}" for n, c in zip(("x", "y", "size", "skew"), cal.coverage))
    )
    cover.legend(fontsize=7)
    _save(fig, path)


def laser_report(cal: LaserPlaneCalibration, path: str | Path) -> None:
    fig, (hist, pts) = _figure(
        2, f"Laser plane: fit RMS {cal.fit_rms_mm:.4f} mm, normal +- {cal.normal_std_deg:.4f} deg"
    )
    hist.hist(cal.residuals_mm, bins=50)
    hist.set_xlabel("distance to the fitted plane (mm)")
    hist.set_ylabel("points")
    n = cal.normal
    e1 = np.cross(n, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    for k, name in enumerate(cal.pose_points):
        p = cal.points[cal.pose_of_point == k]
        pts.plot(p @ e1 * 1000, p @ e2 * 1000, ".", ms=2, label=name)
    pts.set_aspect("equal")
    pts.set_xlabel("in-plane (mm)")
    pts.set_title("laser points of each pose, in the plane")
    pts.legend(fontsize=7)
    _save(fig, path)


def table_report(cal: TableAxisCalibration, path: str | Path) -> None:
    fig, (angles, circle) = _figure(2, f"Table axis: residual {cal.residual_mm:.4f} mm")
    angles.plot(cal.commanded_deg, cal.recovered_deg - cal.commanded_deg, "o-")
    angles.set_xlabel("commanded angle (deg)")
    angles.set_ylabel("recovered - commanded (deg)")
    angles.grid(True)
    a = cal.direction
    e1, e2 = geo.perpendicular_basis(a)
    origins = np.array([v.translation for v in cal.views]) - cal.point
    circle.plot(origins @ e1 * 1000, origins @ e2 * 1000, "o", label="board origins")
    radius = np.mean(geo.point_line_distance(origins, np.zeros(3), a)) * 1000
    t = np.linspace(0, 2 * np.pi, 200)
    circle.plot(radius * np.cos(t), radius * np.sin(t), "-", label="circle about the axis")
    circle.plot(0, 0, "k+", ms=12, label="axis")
    circle.set_aspect("equal")
    circle.set_xlabel("mm")
    circle.legend(fontsize=7)
    _save(fig, path)
