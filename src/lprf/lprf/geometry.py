"""The thesis's calibration geometry, one function per equation (Ch. 3), vectorised with numpy.

Conventions: poses map board coordinates into the camera optical frame, X_c = R X_b + t. A plane is
(n, d) with unit normal n and n . X + d = 0. An axis is a point on it and a unit direction."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def board_plane(rotation: np.ndarray, translation: np.ndarray) -> tuple:
    """The board plane z_b = 0 in camera coordinates (Sec. 3.4): n = R [0, 0, 1]^T, t = [R | t] [0, 0, 0, 1]^T,
    d = -n . t."""
    n = rotation @ np.array([0.0, 0.0, 1.0])
    return n, -float(n @ translation)


def rays(points_px: np.ndarray, camera_matrix: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Undistorted viewing rays [x, y, 1] of image points (N x 2)."""
    if len(points_px) == 0:
        return np.zeros((0, 3))
    normalised = cv2.undistortPointsIter(
        np.asarray(points_px, np.float64).reshape(-1, 1, 2),
        camera_matrix,
        distortion,
        None,
        None,
        (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
    )
    return np.column_stack([normalised.reshape(-1, 2), np.ones(len(points_px))])


def intersect_rays_with_plane(ray_directions: np.ndarray, normal: np.ndarray, d: float) -> np.ndarray:
    """Camera-plane triangulation (eq. 3.4): s [u, v, 1, 0]^T = [K [I | 0]; a^T] [X, Y, Z, 1]^T with the
    camera frame as the global frame; for the undistorted ray r = K^-1 [u, v, 1]^T, X = s r with
    s = -d / (n . r). Rays parallel to the plane give NaN."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -d / (ray_directions @ normal)
    s = np.where(s > 0, s, np.nan)
    return ray_directions * s[:, None]


def fit_plane(points: np.ndarray) -> tuple:
    """Total-least-squares plane through 3D points (Sec. 3.4: the laser plane as the approximation of the
    traced points): the normal is the right singular vector of the centred points with the smallest singular
    value. Returns (n, d, singular values, principal directions as rows); n points away from the origin's
    side (d < 0)."""
    centre = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[2]
    d = -float(n @ centre)
    if d > 0:
        n, d = -n, -d
    return n, d, s, vt


def fit_plane_weighted(points: np.ndarray, weights: np.ndarray) -> tuple:
    """Weighted total least squares (thesis Sec. 3.4's plane through the traced points, each point weighted
    by the inverse variance of its distance to the plane): the normal is the eigenvector of the weighted
    scatter matrix about the weighted centroid with the smallest eigenvalue. Returns (n, d) with d < 0."""
    w = weights / weights.sum()
    centre = w @ points
    centred = points - centre
    scatter = (centred * w[:, None]).T @ centred
    n = np.linalg.eigh(scatter)[1][:, 0]
    d = -float(n @ centre)
    return (-n, -d) if d > 0 else (n, d)


def relative_motion(r1: np.ndarray, t1: np.ndarray, r2: np.ndarray, t2: np.ndarray) -> tuple:
    """The rigid transformation from board pose O1 to O2 (Sec. 3.5): R = R2^-1 R1, t = R2^-1 (t1 - t2)."""
    r2_inv = r2.T
    return r2_inv @ r1, r2_inv @ (t1 - t2)


def rotation_axis_direction(rotations: Sequence[np.ndarray]) -> np.ndarray:
    """Eq. 3.5, a = R a, i.e. (R - I) a = 0: for one rotation the eigenvector of R whose eigenvalue is real
    (1); for several about the same axis, the least-squares solution of all (R_k - I) a = 0 stacked (the
    right singular vector with the smallest singular value, which is that eigenvector for one R)."""
    stacked = np.vstack([r - np.eye(3) for r in rotations])
    a = np.linalg.svd(stacked)[2][2]
    return a / np.linalg.norm(a)


def rotation_axis_point(
    rotations: Sequence[np.ndarray], translations: Sequence[np.ndarray], direction: np.ndarray
) -> np.ndarray:
    """Eqs. 3.7-3.9: (R - I) y = -t with a^T y = 0, solved by the Moore-Penrose pseudo-inverse of
    [(R - I); a^T]. Given several motions about the same axis, all their rows are stacked into one
    least-squares system (the thesis uses one pair)."""
    blocks = [r - np.eye(3) for r in rotations] + [direction[None, :]]
    rhs = [-t for t in translations] + [np.zeros(1)]
    return np.linalg.pinv(np.vstack(blocks)) @ np.concatenate(rhs)


def rotation_angle_about(rotation: np.ndarray, direction: np.ndarray) -> float:
    """The signed angle (rad) of a rotation matrix about a unit direction (right-handed)."""
    rv = cv2.Rodrigues(rotation)[0].ravel()
    return float(np.linalg.norm(rv) * np.sign(rv @ direction)) if np.linalg.norm(rv) > 0 else 0.0


def axis_rotation(direction: np.ndarray, point: np.ndarray, angle: float) -> tuple:
    """The rigid motion rotating by `angle` about the line through `point` along unit `direction`:
    X' = R (X - p) + p (Rodrigues; the thesis's Sec. 3.6 matrix L written compactly)."""
    r = cv2.Rodrigues(np.asarray(direction, float) * angle)[0]
    return r, point - r @ point


def wrap_deg(a: float | np.ndarray) -> np.ndarray | float:
    """Angles (deg) to [-180, 180)."""
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def perpendicular_basis(v: np.ndarray) -> tuple:
    """Two unit vectors perpendicular to the unit vector v and to each other."""
    helper = np.eye(3)[int(np.argmin(np.abs(v)))]
    e1 = np.cross(v, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(v, e1)


def fit_circle_3d(points: np.ndarray) -> tuple:
    """A circle through 3D points: their TLS plane, then an algebraic (Kasa) circle in it.
    Returns (centre, plane normal, radius, RMS radial residual)."""
    n = fit_plane(points)[0]
    centre0 = points.mean(axis=0)
    e1, e2 = perpendicular_basis(n)
    q = np.column_stack([(points - centre0) @ e1, (points - centre0) @ e2])
    a = np.column_stack([2 * q, np.ones(len(q))])
    sol, *_ = np.linalg.lstsq(a, (q**2).sum(axis=1), rcond=None)
    cx, cy = sol[:2]
    radius = float(np.sqrt(sol[2] + cx**2 + cy**2))
    residual = float(np.sqrt(np.mean((np.hypot(q[:, 0] - cx, q[:, 1] - cy) - radius) ** 2)))
    return centre0 + cx * e1 + cy * e2, n, radius, residual


def point_line_distance(points: np.ndarray, line_point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    diff = np.atleast_2d(points) - line_point
    return np.linalg.norm(diff - np.outer(diff @ direction, direction), axis=1)


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions regardless of sign (axes and plane normals have no sign). From atan2
    of |a x b| and |a . b|: arccos of the cosine loses its precision near 0 (1e-6 deg at float rounding)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), abs(float(np.dot(a, b))))))


def angle_at(stamps: np.ndarray, angles: np.ndarray, t: float, max_gap: float = 0.1) -> float | None:
    """The table angle at time t, interpolated between the table states around it (continuous rotation;
    angles unwrapped first), or None when t is outside the states or farther than max_gap s from them."""
    stamps, angles = np.asarray(stamps, float), np.unwrap(np.asarray(angles, float))
    if len(stamps) == 0 or t < stamps[0] - max_gap or t > stamps[-1] + max_gap:
        return None
    k = np.searchsorted(stamps, t)
    neighbours = stamps[max(k - 1, 0) : k + 1]
    if np.min(np.abs(neighbours - t)) > max_gap:
        return None
    return float(np.interp(t, stamps, angles))
