"""Scene primitives of the virtual LPRF and the standard scenes (board, table top, cube, ball bar, cloth).

Every primitive intersects rays in its own local frame; a `SceneObject` places it either on the rotary
table (it then turns with the table angle) or fixed in the camera frame. Units are metres."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from lprf.errors import LprfError

from .artifacts import frustum_planes, polyhedron_vertices
from .camera import SimParameterError

MISS = np.inf


@dataclass
class Hit:
    """First intersections of N rays: distance t along the ray (inf: miss), unit normal facing the ray,
    albedo, and a face index (which face of the primitive; -1 for a miss). `texture` tells apart
    regions of one face that differ in albedo (the squares of a chessboard), for anti-aliasing."""

    t: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    face: np.ndarray
    texture: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "Hit":
        return cls(np.full(n, MISS), np.zeros((n, 3)), np.zeros(n), np.full(n, -1, np.int32), np.zeros(n, np.int32))


def _facing(normal: np.ndarray, d: np.ndarray) -> np.ndarray:
    flip = np.einsum("ij,ij->i", normal, d) > 0
    normal[flip] *= -1.0
    return normal


def _distance_to_plane_z0(p: np.ndarray) -> np.ndarray:
    """Distance to a flat primitive's plane z = 0."""
    return np.abs(p[:, 2])


@dataclass
class Rectangle:
    """A planar rectangle z = 0, x in [x0, x1], y in [y0, y1], optionally textured as a chessboard."""

    x0: float
    x1: float
    y0: float
    y1: float
    albedo: float = 0.8
    checker: "Checker | None" = None

    def intersect(self, o: np.ndarray, d: np.ndarray) -> Hit:
        hit = Hit.empty(len(o))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, 2] / d[:, 2]
        p = o + t[:, None] * d
        ok = (t > 1e-9) & (p[:, 0] >= self.x0) & (p[:, 0] <= self.x1) & (p[:, 1] >= self.y0) & (p[:, 1] <= self.y1)
        hit.t[ok] = t[ok]
        hit.normal[ok] = _facing(np.tile([0.0, 0.0, 1.0], (ok.sum(), 1)), d[ok])
        hit.face[ok] = 0
        if self.checker is None:
            hit.albedo[ok] = self.albedo
        else:
            hit.albedo[ok], hit.texture[ok] = self.checker.albedo_at(p[ok, 0], p[ok, 1])
        return hit

    def distance(self, p: np.ndarray) -> np.ndarray:
        return _distance_to_plane_z0(p)


@dataclass
class Checker:
    """Chessboard texture: cols x rows squares of `square` metres; the first inner corner is at (0, 0),
    so the squares span x in [-square, (cols-1) square], y in [-square, (rows-1) square]. The square at
    the origin's upper-left (x < 0, y < 0) is black. Outside the squares: the white margin."""

    cols: int
    rows: int
    square: float
    black: float = 0.05
    white: float = 0.85

    def albedo_at(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.floor(x / self.square).astype(np.int64) + 1
        j = np.floor(y / self.square).astype(np.int64) + 1
        inside = (i >= 0) & (i < self.cols) & (j >= 0) & (j < self.rows)
        is_black = inside & ((i + j) % 2 == 0)
        texture = np.where(inside, 1 + (i + j) % 2, 0).astype(np.int32)
        return np.where(is_black, self.black, self.white), texture


class CharucoTexture:
    """A ChArUco board's texture (OpenCV's drawing, PIXELS_PER_SQUARE per square), in the chessboard's
    frame: first inner corner at (0, 0), squares over x in [-square, (cols-1) square]; white margin outside."""

    PIXELS_PER_SQUARE = 120

    def __init__(
        self,
        cols: int,
        rows: int,
        square: float,
        marker: float,
        dictionary: str,
        black: float = 0.05,
        white: float = 0.85,
    ) -> None:
        from lprf.charuco import charuco_board

        self.cols, self.rows, self.square, self.black, self.white = cols, rows, square, black, white
        n = self.PIXELS_PER_SQUARE
        board = charuco_board(cols, rows, square, marker, dictionary)
        self.image = board.generateImage((cols * n, rows * n), marginSize=0, borderBits=1) > 127

    def albedo_at(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.PIXELS_PER_SQUARE
        i = np.floor((x / self.square + 1) * n).astype(np.int64)
        j = np.floor((y / self.square + 1) * n).astype(np.int64)
        inside = (i >= 0) & (i < self.cols * n) & (j >= 0) & (j < self.rows * n)
        white = np.ones(len(x), bool)
        white[inside] = self.image[j[inside], i[inside]]
        texture = np.where(inside, 1 + white, 0).astype(np.int32)
        return np.where(white, self.white, self.black), texture


@dataclass
class Disk:
    """A planar disk z = 0 of the given radius (the table top)."""

    radius: float
    albedo: float = 0.6

    def intersect(self, o: np.ndarray, d: np.ndarray) -> Hit:
        hit = Hit.empty(len(o))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, 2] / d[:, 2]
        p = o + t[:, None] * d
        ok = (t > 1e-9) & (p[:, 0] ** 2 + p[:, 1] ** 2 <= self.radius**2)
        hit.t[ok] = t[ok]
        hit.normal[ok] = _facing(np.tile([0.0, 0.0, 1.0], (ok.sum(), 1)), d[ok])
        hit.albedo[ok] = self.albedo
        hit.face[ok] = 0
        return hit

    def distance(self, p: np.ndarray) -> np.ndarray:
        return _distance_to_plane_z0(p)


@dataclass
class ConvexPolyhedron:
    """The intersection of half-spaces n_k . x <= h_k (outward unit normals n_k); albedo per face."""

    normals: np.ndarray
    offsets: np.ndarray
    albedos: np.ndarray

    def intersect(self, o: np.ndarray, d: np.ndarray) -> Hit:
        n = len(o)
        denom = d @ self.normals.T  # (N, M)
        num = self.offsets[None, :] - o @ self.normals.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / denom
        entering = denom < 0
        exiting = denom > 0
        parallel_outside = (denom == 0) & (num < 0)
        t_in = np.where(entering, t, -np.inf)
        face = np.argmax(t_in, axis=1)
        t_enter = t_in[np.arange(n), face]
        t_exit = np.min(np.where(exiting, t, np.inf), axis=1)
        ok = (t_enter <= t_exit) & (t_enter > 1e-9) & ~parallel_outside.any(axis=1)
        hit = Hit.empty(n)
        hit.t[ok] = t_enter[ok]
        hit.normal[ok] = self.normals[face[ok]]
        hit.albedo[ok] = self.albedos[face[ok]]
        hit.face[ok] = face[ok]
        return hit

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Distance to the surface of points near it (exact inside and over a face; at an outside edge the
        nearer face's plane, a lower bound)."""
        return np.abs(np.max(p @ self.normals.T - self.offsets, axis=1))

    def vertices(self) -> np.ndarray:
        """The polyhedron's vertices (intersections of three planes that satisfy all half-spaces)."""
        return polyhedron_vertices(self.normals, self.offsets)[0]


@dataclass
class Sphere:
    center: tuple
    radius: float
    albedo: float = 0.8

    def intersect(self, o: np.ndarray, d: np.ndarray) -> Hit:
        oc = o - np.asarray(self.center)
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", oc, d)
        c = np.einsum("ij,ij->i", oc, oc) - self.radius**2
        disc = b * b - a * c
        hit = Hit.empty(len(o))
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t0 = (-b - sq) / a
        t1 = (-b + sq) / a
        t = np.where(t0 > 1e-9, t0, t1)
        ok &= t > 1e-9
        hit.t[ok] = t[ok]
        p = o[ok] + t[ok, None] * d[ok]
        hit.normal[ok] = _facing((p - np.asarray(self.center)) / self.radius, d[ok])
        hit.albedo[ok] = self.albedo
        hit.face[ok] = 0
        return hit

    def distance(self, p: np.ndarray) -> np.ndarray:
        return np.abs(np.linalg.norm(p - np.asarray(self.center), axis=1) - self.radius)


@dataclass
class HeightField:
    """A free-form surface z = h(x, y) over a rectangle: a base height plus Gaussian-profiled folds
    (a cloth lying on the table). Rays are marched with steps that cannot skip the surface, using the
    field's maximum slope, then refined by bisection."""

    half_x: float
    half_y: float
    base: float
    folds: np.ndarray  # rows: amplitude, centre x, centre y, direction angle, width, length
    albedo: float = 0.7

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self._height_and_gradient(x, y)[0]

    def _height_and_gradient(self, x, y):
        h = np.full_like(x, self.base)
        gx = np.zeros_like(x)
        gy = np.zeros_like(x)
        for amp, x0, y0, ang, width, length in self.folds:
            c, s = np.cos(ang), np.sin(ang)
            across = (x - x0) * c + (y - y0) * s
            along = -(x - x0) * s + (y - y0) * c
            g = amp * np.exp(-0.5 * (across / width) ** 2 - 0.5 * (along / length) ** 2)
            da = -across / width**2
            dl = -along / length**2
            h += g
            gx += g * (da * c - dl * s)
            gy += g * (da * s + dl * c)
        return h, gx, gy

    @cached_property
    def max_slope(self) -> float:
        xs, ys = np.meshgrid(np.linspace(-self.half_x, self.half_x, 400), np.linspace(-self.half_y, self.half_y, 400))
        _, gx, gy = self._height_and_gradient(xs, ys)
        return float(np.max(np.hypot(gx, gy))) * 1.5 + 1e-6

    def intersect(self, o: np.ndarray, d: np.ndarray) -> Hit:
        n = len(o)
        hit = Hit.empty(n)
        top = self.base + float(np.sum(np.abs(self.folds[:, 0]))) + 1e-6
        box = ConvexPolyhedron(
            np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]]),
            np.array([self.half_x, self.half_x, self.half_y, self.half_y, top, 0.0]),
            np.zeros(6),
        )
        entry = box.intersect(o, d).t
        idx = np.nonzero(np.isfinite(entry))[0]
        if idx.size == 0:
            return hit
        oo, dd = o[idx], d[idx]
        norm = np.linalg.norm(dd, axis=1)
        rate = self.max_slope * np.hypot(dd[:, 0], dd[:, 1]) + np.abs(dd[:, 2])  # max decrease of (z - h) per unit t
        t = entry[idx].copy()
        alive = np.ones(len(idx), bool)
        for _ in range(400):
            p = oo + t[:, None] * dd
            gap = p[:, 2] - self.height(p[:, 0], p[:, 1])
            inside = (
                (np.abs(p[:, 0]) <= self.half_x + 1e-9) & (np.abs(p[:, 1]) <= self.half_y + 1e-9) & (p[:, 2] >= -1e-9)
            )
            alive &= inside
            done = alive & (gap < 1e-7)
            if not np.any(alive & ~done):
                break
            step = np.where(alive & ~done, np.maximum(gap / rate, 1e-7 / norm), 0.0)
            t += step
        ok = alive & (gap < 1e-6)
        tt, pp = t[ok], oo[ok] + t[ok, None] * dd[ok]
        _, gx, gy = self._height_and_gradient(pp[:, 0], pp[:, 1])
        normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        sel = idx[ok]
        hit.t[sel] = tt
        hit.normal[sel] = _facing(normal, dd[ok])
        hit.albedo[sel] = self.albedo
        hit.face[sel] = 0
        return hit


@dataclass
class SceneObject:
    """A primitive placed by `pose` (4x4, local -> parent frame). `on_table`: the parent is the table frame
    (origin where the axis meets the table top, z up the axis) and the object turns with the table;
    otherwise the parent is the camera optical frame."""

    name: str
    primitive: object
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    on_table: bool = True


@dataclass
class Scene:
    objects: list
    board: "BoardSpec | None" = None  # set when the scene holds a calibration board

    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    def surface_distance(self, points: np.ndarray) -> np.ndarray:
        """Ground truth for scans: the distance (m) of table-frame points (table angle 0) to the nearest
        surface of the objects on the table (flat objects: their plane; the cloth has no closed form and is
        left out)."""
        best = np.full(len(points), np.inf)
        for obj in self.objects:
            if not obj.on_table:
                continue
            local = (points - obj.pose[:3, 3]) @ obj.pose[:3, :3]
            if hasattr(obj.primitive, "distance"):
                best = np.minimum(best, obj.primitive.distance(local))
        return best


@dataclass
class BoardSpec:
    """Which object is the chessboard and its pattern (squares, not inner corners)."""

    object_name: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0  # ChArUco marker size (m); 0: a plain chessboard

    def object_points(self) -> np.ndarray:
        """Inner corners in the board frame, row by row, as cv2.findChessboardCorners orders them."""
        ic, ir = self.cols - 1, self.rows - 1
        gx, gy = np.meshgrid(np.arange(ic), np.arange(ir))
        return np.stack([gx.ravel() * self.square, gy.ravel() * self.square, np.zeros(ic * ir)], axis=1)


def pose_matrix(rotation: np.ndarray, translation: np.ndarray | Sequence[float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = translation
    return m


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# ---- the standard scenes -------------------------------------------------------------------------


def chessboard_object(
    cols: int = 8,
    rows: int = 7,
    square: float = 0.035,
    margin: float | None = None,
    name: str = "board",
    marker: float = 0.0,
    dictionary: str = "DICT_5X5_100",
) -> tuple:
    """A chessboard rectangle (with a white margin of one square by default) and its spec; with a marker
    size, a ChArUco board (ArUco markers in the white squares)."""
    if cols < 3 or rows < 3 or square <= 0:
        raise SimParameterError(
            f"chessboard {cols}x{rows} squares of {square} m: need at least 3x3 squares and a positive square size"
        )
    margin = square if margin is None else margin
    checker = CharucoTexture(cols, rows, square, marker, dictionary) if marker else Checker(cols, rows, square)
    rect = Rectangle(
        -square - margin,
        (cols - 1) * square + margin,
        -square - margin,
        (rows - 1) * square + margin,
        checker.white,
        checker,
    )
    return rect, BoardSpec(name, cols, rows, square, marker)


def board_scene(
    pose_in_camera: np.ndarray,
    cols: int = 8,
    rows: int = 7,
    square: float = 0.035,
    table_radius: float | None = None,
    marker: float = 0.0,
) -> Scene:
    """A chessboard (ChArUco with a marker size) held at any pose in the camera frame (board frame: origin
    at the first inner corner, z away from the camera when the board faces it)."""
    rect, spec = chessboard_object(cols, rows, square, marker=marker)
    objects = [SceneObject("board", rect, pose_in_camera, on_table=False)]
    if table_radius:
        objects.append(SceneObject("table", Disk(table_radius)))
    return Scene(objects, spec)


def board_on_table_scene(
    x: float = 0.0,
    y: float = 0.0,
    yaw: float = 0.0,
    cols: int = 8,
    rows: int = 7,
    square: float = 0.035,
    thickness: float = 0.003,
    table_radius: float = 0.175,
    marker: float = 0.0,
) -> Scene:
    """A chessboard lying face up on the table, turning with it. Its z axis points down into the table
    (away from a camera looking from above), matching the board frame of a board facing the camera."""
    rect, spec = chessboard_object(cols, rows, square, marker=marker)
    pose = pose_matrix(rot_z(yaw) @ rot_x(np.pi), [x, y, thickness])
    return Scene([SceneObject("board", rect, pose), SceneObject("table", Disk(table_radius))], spec)


def centred_board_on_table_scene(
    cols: int = 12, rows: int = 9, square: float = 0.015, table_radius: float = 0.175, marker: float = 0.0
) -> Scene:
    """A calibration board lying face up with the centre of its inner corners on the table axis (board x
    along table x, board y along table -y), so that it stays in view at every table angle."""
    ic, ir = cols - 1, rows - 1
    return board_on_table_scene(
        -(ic - 1) / 2 * square, (ir - 1) / 2 * square, 0.0, cols, rows, square, table_radius=table_radius, marker=marker
    )


def table_scene(table_radius: float = 0.175, albedo: float = 0.6) -> Scene:
    return Scene([SceneObject("table", Disk(table_radius, albedo))])


def frustum_cube(
    base: float = 0.150,
    cuboid_height: float = 0.050,
    top: float = 0.070,
    height: float = 0.090,
    albedos: np.ndarray | Sequence[float] | None = None,
) -> ConvexPolyhedron:
    """The thesis artifact (lprf_sim.artifacts.frustum_planes). Faces: 0 top, 1 bottom, 2-5 vertical sides
    (+x, -x, +y, -y), 6-9 sloped sides (+x, -x, +y, -y)."""
    try:
        normals, offsets = frustum_planes(base, cuboid_height, top, height)
    except LprfError as exc:
        raise SimParameterError(str(exc)) from None
    albedos = np.full(10, 0.75) if albedos is None else np.asarray(albedos, float)
    return ConvexPolyhedron(normals, offsets, albedos)


def cube_scene(yaw: float = 0.0, x: float = 0.0, y: float = 0.0, table_radius: float = 0.175) -> Scene:
    return Scene(
        [
            SceneObject("cube", frustum_cube(), pose_matrix(rot_z(yaw), [x, y, 0.0])),
            SceneObject("table", Disk(table_radius)),
        ]
    )


def ballbar_scene(
    distance: float = 0.100, radius: float = 0.0125, height: float = 0.060, table_radius: float = 0.175
) -> Scene:
    """Two spheres whose centres are `distance` apart, floating at `height` above the table."""
    if distance <= 2 * radius:
        raise SimParameterError(
            f"ball bar: centre distance {distance} m must exceed the sphere diameter {2 * radius} m"
        )
    return Scene(
        [
            SceneObject("ball_a", Sphere((-distance / 2, 0.0, height), radius)),
            SceneObject("ball_b", Sphere((distance / 2, 0.0, height), radius)),
            SceneObject("table", Disk(table_radius)),
        ]
    )


def cloth_scene(seed: int = 0, half: float = 0.09, table_radius: float = 0.175) -> Scene:
    rng = np.random.default_rng(seed)
    n = 5
    folds = np.column_stack(
        [
            rng.uniform(0.008, 0.025, n),
            rng.uniform(-half / 2, half / 2, n),
            rng.uniform(-half / 2, half / 2, n),
            rng.uniform(0, np.pi, n),
            rng.uniform(0.008, 0.02, n),
            rng.uniform(0.03, 0.08, n),
        ]
    )
    return Scene(
        [SceneObject("cloth", HeightField(half, half, 0.002, folds)), SceneObject("table", Disk(table_radius))]
    )


SCENES = {
    "board": "chessboard at a pose in front of the camera",
    "board_on_table": "chessboard lying on the rotary table",
    "table": "the empty table top",
    "cube": "the thesis frustum 'cube' artifact on the table",
    "ballbar": "two spheres at a known distance",
    "cloth": "a cloth-like free-form surface on the table",
}


def rodrigues(axis: np.ndarray | Sequence[float], angle: float) -> np.ndarray:
    """Rotation matrix by `angle` about the unit vector `axis`."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
