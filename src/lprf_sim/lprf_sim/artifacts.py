"""Test artifacts as convex polyhedra: half-spaces n_k . x <= h_k with outward unit normals, in the
artifact's frame (z up, z = 0 the face it stands on). One definition serves the simulator (which renders
them) and the precision evaluation (which measures them)."""

from __future__ import annotations

from itertools import combinations

import numpy as np

from lprf.errors import LprfError

FRUSTUM_FACES = (
    "top",
    "bottom",
    "side +x",
    "side -x",
    "side +y",
    "side -y",
    "slope +x",
    "slope -x",
    "slope +y",
    "slope -y",
)


def frustum_planes(
    base: float = 0.150, cuboid_height: float = 0.050, top: float = 0.070, height: float = 0.090
) -> tuple[np.ndarray, np.ndarray]:
    """The thesis cube (Fig. 5.8): a square cuboid base, then sloped sides up to a smaller square top; with
    the defaults the sides are at 45 degrees. Returns (normals, offsets) in FRUSTUM_FACES order, metres."""
    if not (0 < top < base and 0 < cuboid_height < height):
        raise LprfError(
            f"frustum: need 0 < top < base and 0 < cuboid height < height (got base {base * 1000:g}, "
            f"cuboid {cuboid_height * 1000:g}, top {top * 1000:g}, height {height * 1000:g} mm)"
        )
    hb, ht = base / 2, top / 2
    slope_h, inset = height - cuboid_height, hb - ht
    # The sloped plane through (hb, cuboid_height) and (ht, height): n = (slope_h, 0, inset), normalised.
    k = np.hypot(slope_h, inset)
    a, c = slope_h / k, inset / k
    off = a * hb + c * cuboid_height
    normals = np.array(
        [
            [0, 0, 1],
            [0, 0, -1],
            [1, 0, 0],
            [-1, 0, 0],
            [0, 1, 0],
            [0, -1, 0],
            [a, 0, c],
            [-a, 0, c],
            [0, a, c],
            [0, -a, c],
        ],
        dtype=float,
    )
    offsets = np.array([height, 0, hb, hb, hb, hb, off, off, off, off])
    return normals, offsets


def polyhedron_vertices(
    normals: np.ndarray, offsets: np.ndarray, tol: float = 1e-9
) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """The vertices of the polyhedron and, for each, the planes through it (3, or more where more faces
    meet, like the thesis cube's middle ring)."""
    found, planes = [], []
    for a, b, c in combinations(range(len(offsets)), 3):
        m = normals[[a, b, c]]
        if abs(np.linalg.det(m)) < 1e-9:
            continue
        x = np.linalg.solve(m, offsets[[a, b, c]])
        if np.all(normals @ x <= offsets + tol) and not any(np.allclose(x, f) for f in found):
            found.append(x)
            planes.append(tuple(int(k) for k in np.flatnonzero(np.abs(normals @ x - offsets) < 1e-7)))
    return np.array(found), planes
