"""The joint refinement's model (refine.py solves it): where each unknown sits in the parameter vector
(JointLayout), the normalised residuals of every observation (JointResiduals), and which unknowns each
residual depends on (jacobian_sparsity), so that finite differences perturb many unknowns at once."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy.sparse import lil_matrix

from lprf import geometry as geo

if TYPE_CHECKING:
    from .board_views import View
    from .camera_step import CameraCalibration
    from .laser_plane import LaserPlaneCalibration
    from .table_step import TableAxisCalibration

N_INTRINSICS = 9  # fx, fy, cx, cy, k1, k2, p1, p2, k3


@dataclass
class JointState:
    """The unknowns of one parameter vector, unpacked."""

    camera_matrix: np.ndarray
    distortion: np.ndarray
    poses: list  # (R, t) of every camera and laser view's board
    plane: tuple  # (unit normal, d)
    axis: tuple  # (unit direction, point)
    table_poses: list  # (R, t) of every table view's board: view 0's turned about the axis
    angles: np.ndarray  # rad, the table views' angles (view 0's is 0)


class JointLayout:
    """x = [intrinsics | camera and laser views' poses (Rodrigues, t) | plane (2 tilts, d) | axis (2 tilts,
    2 shifts) | table view 0's pose | table angles 1..]. The plane and the axis are parametrised as small
    tilts and shifts of their step-wise estimates, in two directions perpendicular to them."""

    def __init__(
        self, n_free_views: int, n_table_views: int, laser: LaserPlaneCalibration, table: TableAxisCalibration
    ) -> None:
        self.n_free, self.n_table = n_free_views, n_table_views
        self.free = N_INTRINSICS
        self.plane = self.free + 6 * n_free_views
        self.axis = self.plane + 3
        self.table0 = self.axis + 4
        self.angles = self.table0 + 6
        self.size = self.angles + n_table_views - 1
        self.n0, self.a0, self.p0 = laser.normal, table.direction, table.point
        self.plane_basis = geo.perpendicular_basis(self.n0)
        self.axis_basis = geo.perpendicular_basis(self.a0)

    def pack(
        self,
        camera: CameraCalibration,
        laser: LaserPlaneCalibration,
        table: TableAxisCalibration,
        free_views: list,
        table_views: list,
    ) -> np.ndarray:
        """The step-wise results as the start vector."""
        k = camera.camera_matrix
        return np.concatenate(
            [
                [k[0, 0], k[1, 1], k[0, 2], k[1, 2]],
                camera.distortion,
                *[np.r_[cv2.Rodrigues(v.rotation)[0].ravel(), v.translation] for v in free_views],
                [0.0, 0.0, laser.d],
                [0.0, 0.0, 0.0, 0.0],
                cv2.Rodrigues(table_views[0].rotation)[0].ravel(),
                table_views[0].translation,
                np.radians(table.recovered_deg[1:]),
            ]
        )

    def unpack(self, x: np.ndarray) -> JointState:
        kk = np.array([[x[0], 0, x[2]], [0, x[1], x[3]], [0, 0, 1.0]])
        poses = [
            (
                cv2.Rodrigues(x[self.free + 6 * j : self.free + 6 * j + 3])[0],
                x[self.free + 6 * j + 3 : self.free + 6 * j + 6],
            )
            for j in range(self.n_free)
        ]
        (ne1, ne2), (ae1, ae2) = self.plane_basis, self.axis_basis
        n = self.n0 + x[self.plane] * ne1 + x[self.plane + 1] * ne2
        n /= np.linalg.norm(n)
        a = self.a0 + x[self.axis] * ae1 + x[self.axis + 1] * ae2
        a /= np.linalg.norm(a)
        p = self.p0 + x[self.axis + 2] * ae1 + x[self.axis + 3] * ae2
        r0, t0 = cv2.Rodrigues(x[self.table0 : self.table0 + 3])[0], x[self.table0 + 3 : self.table0 + 6]
        angles = np.r_[0.0, x[self.angles :]]
        table_poses = []
        for theta in angles:
            rot, shift = geo.axis_rotation(a, p, theta)
            table_poses.append((rot @ r0, rot @ t0 + shift))
        return JointState(kk, x[4:9], poses, (n, x[self.plane + 2]), (a, p), table_poses, angles)

    def std(self, sd: np.ndarray) -> dict:
        """The unknowns' one-sigma figures from the diagonal of the covariance: the plane's normal and the
        axis's direction in degrees (both tilts combined), the plane's d and the axis's position in mm."""
        return {
            "plane_normal_deg": float(np.degrees(np.hypot(sd[self.plane], sd[self.plane + 1]))),
            "plane_d_mm": float(sd[self.plane + 2] * 1000),
            "axis_direction_deg": float(np.degrees(np.hypot(sd[self.axis], sd[self.axis + 1]))),
            "axis_position_mm": float(np.hypot(sd[self.axis + 2], sd[self.axis + 3]) * 1000),
        }


class JointResiduals:
    """The residuals, each over its own noise: every view's corners reprojected (px), and every laser point
    (its ray through the camera model, met with its board's plane) off the laser plane, in px across the
    line over the tracker's standard deviation of its position. Each kind is then scaled by its robust
    spread at the start, which absorbs what the per-point noise leaves out (the board poses' own errors)."""

    def __init__(
        self,
        layout: JointLayout,
        x0: np.ndarray,
        cam_views: list[View],
        laser_views: list[View],
        table_views: list[View],
        boards: tuple,
    ) -> None:
        self.layout = layout
        self.cam_views, self.laser_views, self.table_views = cam_views, laser_views, table_views
        self.free_views = cam_views + laser_views
        self.objects = {
            id(v): board.object_points()[v.ids]
            for views, board in zip((cam_views, laser_views, table_views), boards)
            for v in views
        }
        self.laser_uv = [v.laser_uv for v in laser_views]
        laser_std = [v.laser_std_px for v in laser_views]
        self.laser_weights = 1.0 / np.concatenate(laser_std) ** 2
        state = layout.unpack(x0)
        base = self.laser_distances(state)
        # How far the plane distance moves per pixel across the line (the tracker's error is across it).
        shifted = []
        for (r, t), uv, view in zip(state.poses[len(cam_views) :], self.laser_uv, laser_views):
            across = [1.0, 0.0] if view.laser_scan == "rows" else [0.0, 1.0]
            bn, bd = geo.board_plane(r, t)
            pts = geo.intersect_rays_with_plane(geo.rays(uv + across, state.camera_matrix, state.distortion), bn, bd)
            shifted.append(pts @ state.plane[0] + state.plane[1])
        self.per_std = [np.maximum(np.abs(s - b), 1e-9) * sd for s, b, sd in zip(shifted, base, laser_std)]
        # Each kind weighted by its own noise (maximum likelihood): a laser line on a speckled board is ten
        # times noisier than a chessboard corner, and must not pull the intrinsics.
        self.sigma_corner = robust_sigma(np.concatenate(self.corner_residuals(state, state.poses, self.free_views)))
        self.sigma_laser = robust_sigma(np.concatenate([b / w for b, w in zip(base, self.per_std)]))
        self.corner_rows = [2 * len(v.ids) for v in self.free_views + table_views]
        self.n_corner_rows = sum(self.corner_rows)

    def corner_residuals(self, state: JointState, poses: list, views: list) -> list:
        out = []
        for (r, t), v in zip(poses, views):
            uv = cv2.projectPoints(self.objects[id(v)], cv2.Rodrigues(r)[0], t, state.camera_matrix, state.distortion)[
                0
            ].reshape(-1, 2)
            out.append((uv - v.corners).ravel())
        return out

    def laser_distances(self, state: JointState) -> list:
        """Each laser view's points off the plane (m): thesis eq. 3.4 on the board's plane, then the plane."""
        n, d = state.plane
        out = []
        for (r, t), uv in zip(state.poses[len(self.cam_views) :], self.laser_uv):
            bn, bd = geo.board_plane(r, t)
            pts = geo.intersect_rays_with_plane(geo.rays(uv, state.camera_matrix, state.distortion), bn, bd)
            out.append(pts @ n + d)
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        state = self.layout.unpack(x)
        parts = self.corner_residuals(state, state.poses, self.free_views)
        parts += self.corner_residuals(state, state.table_poses, self.table_views)
        corners = np.concatenate(parts) / self.sigma_corner
        laser = [r / w for r, w in zip(self.laser_distances(state), self.per_std)]
        return np.concatenate([corners, np.concatenate(laser) / self.sigma_laser])


def jacobian_sparsity(layout: JointLayout, residuals: JointResiduals) -> lil_matrix:
    """1 where a residual depends on an unknown: every residual on the intrinsics; a view's corners on its
    own pose; a table view's corners on the axis, view 0's pose and its own angle; a laser view's points on
    its board's pose and the plane."""
    rows = residuals.n_corner_rows + sum(len(u) for u in residuals.laser_uv)
    sparsity = lil_matrix((rows, layout.size), dtype=int)
    sparsity[:, :N_INTRINSICS] = 1
    row = 0
    for j in range(layout.n_free):
        sparsity[row : row + residuals.corner_rows[j], layout.free + 6 * j : layout.free + 6 * j + 6] = 1
        row += residuals.corner_rows[j]
    for j in range(layout.n_table):
        count = residuals.corner_rows[layout.n_free + j]
        sparsity[row : row + count, layout.axis : layout.angles] = 1
        if j > 0:
            sparsity[row : row + count, layout.angles + j - 1] = 1
        row += count
    for j, uv in enumerate(residuals.laser_uv):
        view = len(residuals.cam_views) + j
        sparsity[row : row + len(uv), layout.free + 6 * view : layout.free + 6 * view + 6] = 1
        sparsity[row : row + len(uv), layout.plane : layout.plane + 3] = 1
        row += len(uv)
    return sparsity


class GroupedJacobian:
    """The residuals' Jacobian by forward differences, dense (for a dense trust-region solve), perturbing at
    once every group of unknowns that share no residual (jacobian_sparsity's structure, grouped greedily:
    Curtis, Powell and Reid): the views' poses, and the table's angles, each take one evaluation for all views
    instead of one each."""

    def __init__(self, structure: np.ndarray) -> None:
        self.structure = np.asarray(structure, bool)
        self.groups: list[list[int]] = []
        rows_taken: list[np.ndarray] = []
        for column in range(self.structure.shape[1]):
            rows = self.structure[:, column]
            free = next((g for g, taken in enumerate(rows_taken) if not (taken & rows).any()), None)
            if free is None:
                self.groups.append([column])
                rows_taken.append(rows.copy())
            else:
                self.groups[free].append(column)
                rows_taken[free] |= rows

    def __call__(self, fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f0: np.ndarray) -> np.ndarray:
        jac = np.zeros((f0.size, x.size))
        step = np.sqrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
        for group in self.groups:
            moved = x.copy()
            moved[group] += step[group]
            change = fun(moved) - f0
            for column in group:
                rows = self.structure[:, column]
                jac[rows, column] = change[rows] / (moved[column] - x[column])
        return jac


def robust_sigma(values: np.ndarray) -> float:
    """1.4826 x the median absolute deviation: the sigma of the inliers, whatever the outliers."""
    return float(max(1.4826 * np.median(np.abs(values - np.median(values))), 1e-6))
