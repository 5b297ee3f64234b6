"""Rendered calibration sessions: the three folders a user collects on a real rig (manifest format of
`lprf calibrate`), with ground truth beside every frame.

- camera/: the board held at varied distances, tilts and image positions, laser off;
- laser/: the board held across the laser plane near the table axis at varied tilts, a laser-off/laser-on
  pair per pose;
- table/: the board lying on the table, centred on the axis, at several table angles, laser off."""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lprf.errors import LprfError
from lprf.manifest import Manifest, ManifestFrame

from . import scene as scenes
from .camera import PinholeCamera
from .render import Renderer
from .rig import Rig


def _board_pose(rotation, centre_in_camera, board):
    """Pose (board -> camera) putting the board's centre at `centre_in_camera`."""
    ic, ir = board.cols - 1, board.rows - 1
    centre_b = np.array([(ic - 1) / 2 * board.square, (ir - 1) / 2 * board.square, 0.0])
    return scenes.pose_matrix(rotation, np.asarray(centre_in_camera) - rotation @ centre_b)


@functools.lru_cache(maxsize=64)
def field_radius(camera: PinholeCamera) -> float:
    """The largest undistorted radius (x/z, y/z) the image sees: that of its farthest corner."""
    corners = np.array(
        [
            [-0.5, -0.5],
            [camera.width - 0.5, -0.5],
            [-0.5, camera.height - 0.5],
            [camera.width - 0.5, camera.height - 0.5],
        ]
    )
    return float(np.max(np.linalg.norm(camera.pixel_rays(corners)[:, :2], axis=1)))


def in_view(camera: PinholeCamera, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Which camera-frame points the camera sees inside the image (`margin` px from its border). A point
    outside the field of view can project into the image through the distortion polynomial beyond its
    valid range (strong barrel with k2 < 0 folds back): such points are outside."""
    points = np.asarray(points, float)
    ok = points[:, 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.linalg.norm(points[:, :2] / points[:, 2:3], axis=1)
    ok &= radius <= field_radius(camera) * (1 + 1e-9)
    uv = camera.project(np.where(ok[:, None], points, [0.0, 0.0, 1.0]))
    return ok & np.all((uv >= margin) & (uv <= [camera.width - 1 - margin, camera.height - 1 - margin]), axis=1)


def _corners_in_view(renderer, pose, board, margin=8.0, fraction=1.0):
    """Whether all corners (or at least `fraction` of them) are seen in the image."""
    pts = (pose[:3, :3] @ board.object_points().T).T + pose[:3, 3]
    if np.any(pts[:, 2] <= 0):
        return False
    return bool(in_view(renderer.camera, pts, margin).mean() >= fraction)


def camera_poses(
    renderer: Renderer,
    board: scenes.BoardSpec,
    count: int,
    rng: np.random.Generator,
    distance: tuple[float, float] = (0.30, 0.55),
    max_tilt_deg: float = 50.0,
    partial: bool = False,
    reach: tuple[float, float] | None = None,
    max_roll_deg: float = 20.0,
    edge_fraction: float = 0.0,
) -> list[np.ndarray]:
    """Boards at random distances, tilts and image positions; `partial` (ChArUco) lets up to half the
    board fall outside the image and aims at the whole image, corners and edges included. `reach`: the
    span (fractions of the image) the board's centre is aimed at (default (0.1, 0.9); (0, 1) when
    partial). `edge_fraction`: that fraction of the views (at random) is then slid sideways toward one of
    the image's four edges or four corners until the board touches it (`margin` px; whole boards, as a
    chessboard must be found whole)."""
    cam = renderer.camera
    poses, tries = [], 0
    if reach is None:
        reach = (0.0, 1.0) if partial else (0.1, 0.9)
    while len(poses) < count:
        tries += 1
        if tries > 200 * count:
            raise LprfError("could not place the board in view for the camera set; use a smaller board (--board)")
        z = rng.uniform(*distance)
        u, v = rng.uniform(*reach) * cam.width, rng.uniform(*reach) * cam.height
        ray = np.linalg.solve(cam.matrix, [u, v, 1.0])
        tx, ty = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
        roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        rotation = scenes.rot_x(tx) @ scenes.rot_y(ty) @ scenes.rot_z(roll)
        pose = _board_pose(rotation, ray * z, board)
        if _corners_in_view(renderer, pose, board, fraction=0.5 if partial else 1.0):
            if edge_fraction and rng.random() < edge_fraction:
                pose = _slide_to_edge(
                    renderer,
                    pose,
                    board,
                    np.radians(rng.integers(8) * 45.0 + rng.uniform(-10, 10)),
                    fraction=0.5 if partial else 1.0,
                )
            poses.append(pose)
    return poses


def _slide_to_edge(renderer, pose, board, direction_angle, fraction=1.0):
    """The pose moved sideways (in the camera's x-y plane, toward `direction_angle` in the image) as far as
    the board stays in view: it then touches the image's edge or corner that way."""
    step = np.array([np.cos(direction_angle), np.sin(direction_angle), 0.0])

    def moved(s):
        out = pose.copy()
        out[:3, 3] = pose[:3, 3] + s * step
        return out

    lo, hi = 0.0, float(pose[2, 3])
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _corners_in_view(renderer, moved(mid), board, fraction=fraction):
            lo = mid
        else:
            hi = mid
    return moved(lo)


def laser_poses(
    renderer: Renderer,
    board: scenes.BoardSpec,
    count: int,
    rng: np.random.Generator,
    plan: "LaserPosePlan | None" = None,
) -> list[np.ndarray]:
    """Boards around the point where the camera looks (on the table axis), tilted differently about the
    camera's x axis so that the laser lines on them are far from parallel in 3D. With a `plan`
    (LaserPosePlan), the boards are placed on the laser plane and rolled and shifted as it says (the
    line along a diagonal, across a corner, ...); without one, the default placement."""
    if plan is not None:
        return planned_laser_poses(renderer, board, count, rng, plan)
    look = renderer.camera_from_rig @ np.array([0.0, 0.0, renderer.rig.camera_placement.look_height, 1.0])
    tilts = np.linspace(-35, 35, count) if count > 1 else np.array([20.0])
    poses = []
    for tilt in tilts:
        for _ in range(200):
            rotation = scenes.rot_x(np.radians(tilt + rng.uniform(-3, 3))) @ scenes.rot_y(
                np.radians(rng.uniform(-15, 15))
            )
            pose = _board_pose(rotation, look[:3] + rng.uniform(-0.02, 0.02, 3), board)
            if _corners_in_view(renderer, pose, board):
                poses.append(pose)
                break
        else:
            raise LprfError(
                f"could not place the board across the laser plane at tilt {tilt:.0f} deg in view; "
                "use a smaller board (--board)"
            )
    return poses


@dataclass(frozen=True)
class LaserPosePlan:
    """How the boards of the laser step are held (laser_poses with a plan). Every board's centre is put on
    the laser plane near where the camera looks, so the line always crosses it; then:

    - `tilt_deg`: the poses' tilts about the camera's x axis are spread over +-tilt_deg (plus a jitter of
      `tilt_jitter_deg`), the angle between their lines in 3D; `yaw_deg`: a random tilt about y within +-it;
    - `rolls`: per pose (cycled), the board's roll about its normal: degrees, or "diagonal" /
      "antidiagonal": rolled so that the line runs along the board's diagonal through its centre (from the
      first square's outer corner to the opposite one, or the other diagonal); empty: no roll;
    - `crossings`: per pose (cycled), where the line crosses the board: the signed distance of the line
      from the board's centre as a fraction of the board's half-extent across the line (0: through the
      centre; 0.8: near an edge or across a corner); empty: through the centre;
    - `heights`: per pose (cycled), how far (m) the board's centre is moved up (or down) within the laser
      plane from the look point, so that the lines of the poses lie apart instead of all crossing there;
      empty: not moved;
    - `centre_jitter_m`: the board's centre is drawn within +-this of the look point before it is moved
      onto the plane;
    - `min_lit_fraction`: the fraction of the line across the board that the laser must light (fan,
      incidence, shadows), or the pose is drawn again."""

    tilt_deg: float = 35.0
    tilt_jitter_deg: float = 3.0
    yaw_deg: float = 15.0
    rolls: tuple = ()
    crossings: tuple = ()
    heights: tuple = ()
    centre_jitter_m: float = 0.02
    min_lit_fraction: float = 0.8

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


def _diagonal_angle(board) -> float:
    """The angle (rad, board frame) of the diagonal of the board's squares from its first outer corner."""
    return float(np.arctan2(board.rows * board.square, board.cols * board.square))


def laser_line_on_board(renderer: Renderer, pose: np.ndarray, board: scenes.BoardSpec) -> np.ndarray | None:
    """Where the laser plane's centre line crosses the board's squares: its two ends in the board frame (m,
    2 x 2, x and y), or None when the plane misses the squares."""
    n_l, d_l = renderer.laser_normal, renderer.laser_d
    rot, t = pose[:3, :3], pose[:3, 3]
    n_b = rot[:, 2]
    direction = np.cross(n_b, n_l)
    if np.linalg.norm(direction) < 1e-9:
        return None
    direction /= np.linalg.norm(direction)
    # A point on both planes: the board origin moved within the board plane toward the laser plane.
    across = np.cross(direction, n_b)
    along = across @ n_l
    if abs(along) < 1e-12:
        return None
    point = t - (n_l @ t + d_l) / along * across
    q0 = rot.T @ (point - t)
    qd = rot.T @ direction
    lo = np.array([-board.square, -board.square])
    hi = np.array([(board.cols - 1) * board.square, (board.rows - 1) * board.square])
    s_min, s_max = -np.inf, np.inf
    for k in range(2):
        if abs(qd[k]) < 1e-12:
            if not lo[k] <= q0[k] <= hi[k]:
                return None
            continue
        a, b = (lo[k] - q0[k]) / qd[k], (hi[k] - q0[k]) / qd[k]
        s_min, s_max = max(s_min, min(a, b)), min(s_max, max(a, b))
    if s_max <= s_min:
        return None
    return np.array([q0[:2] + s_min * qd[:2], q0[:2] + s_max * qd[:2]])


def laser_lit_fraction(renderer: Renderer, pose: np.ndarray, board: scenes.BoardSpec, samples: int = 41) -> float:
    """The fraction of the line across the board's squares that the laser lights (fan, incidence on the
    face the camera sees, shadows): 0 when the plane misses the board."""
    ends = laser_line_on_board(renderer, pose, board)
    if ends is None:
        return 0.0
    s = np.linspace(0.02, 0.98, samples)[:, None]
    q = ends[0] + s * (ends[1] - ends[0])
    points = np.column_stack([q, np.zeros(len(q))]) @ pose[:3, :3].T + pose[:3, 3]
    normals = np.tile(-pose[:3, 2], (len(points), 1))  # the face toward the camera (board z points away)
    scene = scenes.board_scene(pose, board.cols, board.rows, board.square)
    poses = renderer.object_poses(scene, 0.0)
    lit = renderer.laser_dn(scene, poses, points, normals, np.full(len(points), 0.85))
    return float(np.mean(lit > 0))


def planned_laser_poses(
    renderer: Renderer, board: scenes.BoardSpec, count: int, rng: np.random.Generator, plan: LaserPosePlan
) -> list[np.ndarray]:
    """The laser boards of a LaserPosePlan (see there)."""
    look = (renderer.camera_from_rig @ np.array([0.0, 0.0, renderer.rig.camera_placement.look_height, 1.0]))[:3]
    n_l, d_l = renderer.laser_normal, renderer.laser_d
    tilts = np.linspace(-plan.tilt_deg, plan.tilt_deg, count) if count > 1 else np.array([20.0])
    half = np.array([board.cols * board.square, board.rows * board.square]) / 2
    up = renderer.camera_from_rig[:3, :3] @ np.array([0.0, 0.0, 1.0])
    up = up - (up @ n_l) * n_l  # the rig's vertical, within the laser plane
    up /= np.linalg.norm(up)
    poses = []
    for k, tilt in enumerate(tilts):
        roll_spec = plan.rolls[k % len(plan.rolls)] if plan.rolls else 0.0
        crossing = float(plan.crossings[k % len(plan.crossings)]) if plan.crossings else 0.0
        height = float(plan.heights[k % len(plan.heights)]) if plan.heights else 0.0
        for _ in range(200):
            r0 = scenes.rot_x(
                np.radians(tilt + rng.uniform(-plan.tilt_jitter_deg, plan.tilt_jitter_deg))
            ) @ scenes.rot_y(np.radians(rng.uniform(-plan.yaw_deg, plan.yaw_deg)))
            centre = look + rng.uniform(-plan.centre_jitter_m, plan.centre_jitter_m, 3)
            n_b = r0[:, 2]
            line = np.cross(n_b, n_l)
            if np.linalg.norm(line) < 1e-6:
                continue
            line /= np.linalg.norm(line)
            if isinstance(roll_spec, str):
                if roll_spec not in ("diagonal", "antidiagonal"):
                    raise LprfError(f"laser pose roll '{roll_spec}': give degrees, 'diagonal' or 'antidiagonal'")
                line_b = r0.T @ line
                alpha = np.arctan2(line_b[1], line_b[0])
                beta = _diagonal_angle(board) * (1 if roll_spec == "diagonal" else -1)
                roll = alpha - beta
            else:
                roll = np.radians(float(roll_spec))
            rotation = r0 @ scenes.rot_z(roll)
            centre = centre - (n_l @ centre + d_l) * n_l + height * up  # onto the laser plane, up or down in it
            across = np.cross(n_b, line)  # in the board plane, perpendicular to the line
            across_b = rotation.T @ across
            extent = half[0] * abs(across_b[0]) + half[1] * abs(across_b[1])
            pose = _board_pose(rotation, centre + crossing * extent * across, board)
            if (
                _corners_in_view(renderer, pose, board)
                and laser_lit_fraction(renderer, pose, board) >= plan.min_lit_fraction
            ):
                poses.append(pose)
                break
        else:
            raise LprfError(
                f"could not place the board across the laser plane at tilt {tilt:.0f} deg in view and lit "
                f"(roll {roll_spec}, crossing {crossing:+.2f}, height {height * 1000:+.0f} mm); use a "
                "smaller board (--board)"
            )
    return poses


def session_poses(
    renderer: Renderer,
    spec: scenes.BoardSpec,
    camera_views: int,
    laser_poses_count: int,
    rng: np.random.Generator,
    partial: bool = False,
    camera_distance: tuple[float, float] = (0.30, 0.55),
    camera_reach: tuple[float, float] | None = None,
    camera_max_tilt_deg: float = 50.0,
    camera_max_roll_deg: float = 20.0,
    laser_plan: LaserPosePlan | None = None,
    camera_edge_fraction: float = 0.0,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The board poses (board -> camera) of a session's camera and laser sets, drawn in the order
    render_calibration_set draws them: with the same generator state, the same poses (so a rig can be
    checked for a placeable session without rendering it). Raises LprfError when a set cannot be placed."""
    camera_set = camera_poses(
        renderer,
        spec,
        camera_views,
        rng,
        camera_distance,
        camera_max_tilt_deg,
        partial=partial,
        reach=camera_reach,
        max_roll_deg=camera_max_roll_deg,
        edge_fraction=camera_edge_fraction,
    )
    return camera_set, laser_poses(renderer, spec, laser_poses_count, rng, laser_plan)


def render_calibration_set(
    rig: Rig,
    out: str | Path,
    board: tuple[int, int, float] = (12, 9, 0.015),
    camera_views: int = 20,
    laser_poses_count: int = 4,
    table_angles: Sequence[float] = tuple(range(0, 360, 30)),
    seed: int = 0,
    noise: bool = True,
    log: Callable[[str], object] = print,
    charuco_marker: float = 0.0,
    camera_distance: tuple[float, float] = (0.30, 0.55),
    camera_reach: tuple[float, float] | None = None,
    camera_max_tilt_deg: float = 50.0,
    camera_max_roll_deg: float = 20.0,
    laser_plan: "LaserPosePlan | None" = None,
    camera_edge_fraction: float = 0.0,
    steps: Sequence[str] = ("camera", "laser", "table"),
) -> dict[str, Path]:
    """Renders camera/, laser/ and table/ (those of them in `steps`) under `out`; returns the folders.
    With a ChArUco marker size (m) the camera and table boards are ChArUco boards, partly out of view where
    they fall so; the laser board stays a chessboard (markers in the white squares would disturb the line).

    The placement options (defaults: the thesis rig's session, unchanged): `camera_distance` (m, range of
    the camera views' board distances), `camera_reach` (image span the boards are aimed at, see
    camera_poses), `camera_edge_fraction` (that fraction of the camera views slid to touch an image edge or
    corner), `camera_max_tilt_deg`, `camera_max_roll_deg`, `laser_plan` (LaserPosePlan: how the laser
    boards are tilted, rolled, and where the line crosses them)."""
    from lprf.fileio import write_json, write_png

    renderer = Renderer(rig)
    cols, rows, square = board
    spec = scenes.BoardSpec("board", int(cols), int(rows), float(square))
    # The simulated boards have a white margin of one square (scene.chessboard_object), as printed ones do.
    manifest_board = {
        "cols": int(cols),
        "rows": int(rows),
        "square_mm": float(square) * 1000,
        "margin_mm": float(square) * 1000,
    }
    charuco_board = dict(manifest_board, pattern="charuco", marker_mm=charuco_marker * 1000)
    rng = np.random.default_rng(seed)
    out = Path(out)
    folders = {}

    shots = itertools.count(1)  # every frame its own noise seeds

    def shoot(folder, stem, scene, angle=0.0, pair=False, laser=False):
        k = next(shots)
        frame = ManifestFrame(image=f"{stem}.png", truth=f"{stem}.truth.json", laser=laser or pair)
        if pair:
            off = renderer.render(scene, np.radians(angle), laser_on=False, seed=seed * 1000 + 2 * k, noise=noise)
            write_png(folder / f"{stem}_off.png", off.image)
            frame.laser_off = f"{stem}_off.png"
        shot = renderer.render(
            scene, np.radians(angle), laser_on=laser or pair, seed=seed * 1000 + 2 * k + 1, noise=noise
        )
        write_png(folder / frame.image, shot.image)
        write_json(folder / frame.truth, shot.truth)
        return frame

    camera_set, laser_set = session_poses(
        renderer,
        spec,
        camera_views,
        laser_poses_count,
        rng,
        bool(charuco_marker),
        camera_distance,
        camera_reach,
        camera_max_tilt_deg,
        camera_max_roll_deg,
        laser_plan,
        camera_edge_fraction,
    )
    for name, poses, pair, marker in (("camera", camera_set, False, charuco_marker), ("laser", laser_set, True, 0.0)):
        if name not in steps:
            continue
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        manifest = Manifest(board=charuco_board if marker else manifest_board)
        for i, pose in enumerate(poses):
            scene = scenes.board_scene(pose, spec.cols, spec.rows, spec.square, marker=marker)
            manifest.frames.append(shoot(folder, f"{name}_{i:03d}", scene, pair=pair))
            log(f"{name}: {i + 1}/{len(poses)}")
        manifest.write(folder)
        folders[name] = folder

    if "table" not in steps:
        return folders
    folder = out / "table"
    folder.mkdir(parents=True, exist_ok=True)
    scene = scenes.centred_board_on_table_scene(spec.cols, spec.rows, spec.square, rig.table_radius, charuco_marker)
    manifest = Manifest(board=charuco_board if charuco_marker else manifest_board)
    for i, angle in enumerate(table_angles):
        frame = shoot(folder, f"table_{i:03d}", scene, angle=float(angle))
        frame.table_angle_deg = float(angle)
        manifest.frames.append(frame)
        log(f"table: {i + 1}/{len(table_angles)}")
    manifest.write(folder)
    folders["table"] = folder
    return folders
