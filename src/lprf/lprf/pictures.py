"""Figures without a display (matplotlib's Agg backend), as PNG bytes, and the one 3D point-cloud picture
that `lprf view` and the evaluation reports share."""

from __future__ import annotations

import io
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def pyplot() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig: Figure, dpi: float = 100) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    pyplot().close(fig)
    return buffer.getvalue()


def cloud_picture(
    points_mm: np.ndarray,
    values: np.ndarray,
    title: str,
    max_points: int,
    cmap: str = "viridis",
    limits: tuple[float, float] | None = None,
    label: str | None = None,
    equal_axes: bool = False,
) -> bytes:
    """A 3D scatter of points (mm) coloured by values, subsampled to max_points; `limits` (lo, hi) fixes the
    colour range, `label` adds a colour bar, `equal_axes` keeps the three axes at one scale."""
    if len(points_mm) > max_points:
        pick = np.random.default_rng(0).choice(len(points_mm), max_points, replace=False)
        points_mm, values = points_mm[pick], values[pick]
    fig = pyplot().figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    lo, hi = limits if limits else (None, None)
    scatter = ax.scatter(
        points_mm[:, 0], points_mm[:, 1], points_mm[:, 2], c=values, s=0.3, cmap=cmap, vmin=lo, vmax=hi
    )
    if label:
        fig.colorbar(scatter, ax=ax, label=label, shrink=0.7)
    if equal_axes and len(points_mm):
        span = np.ptp(points_mm, axis=0).max() / 2
        centre = (points_mm.max(axis=0) + points_mm.min(axis=0)) / 2
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - span, c + span)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(title)
    return png_bytes(fig)
