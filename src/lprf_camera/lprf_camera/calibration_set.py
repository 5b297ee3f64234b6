"""Rendered calibration sessions: the three folders a user collects on a real rig (manifest format of
`lprf calibrate`), with ground truth beside every frame.

- camera/: the board held at varied distances, tilts and image positions, laser off;
- laser/: the board held across the laser plane near the table axis at varied tilts, a laser-off/laser-on
  pair per pose;
- table/: the board lying on the table, centred on the axis, at several table angles, laser off."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from lprf.errors import LprfError

from .manifest import Manifest, ManifestFrame
from .sim import Renderer, scene as scenes


def _board_pose(rotation, centre_in_camera, board):
    """Pose (board -> camera) putting the board's centre at `centre_in_camera`."""
    ic, ir = board.cols - 1, board.rows - 1
    centre_b = np.array([(ic - 1) / 2 * board.square, (ir - 1) / 2 * board.square, 0.0])
    return scenes.pose_matrix(rotation, np.asarray(centre_in_camera) - rotation @ centre_b)


def _corners_in_view(renderer, pose, board, margin=8.0, fraction=1.0):
    """Whether all corners (or at least `fraction` of them) project into the image."""
    pts = (pose[:3, :3] @ board.object_points().T).T + pose[:3, 3]
    if np.any(pts[:, 2] <= 0):
        return False
    uv = renderer.camera.project(pts)
    cam = renderer.camera
    inside = np.all((uv >= margin) & (uv <= [cam.width - 1 - margin, cam.height - 1 - margin]), axis=1)
    return bool(inside.mean() >= fraction)


def camera_poses(renderer, board, count, rng, distance=(0.30, 0.55), max_tilt_deg=50.0, partial=False):
    """Boards at random distances, tilts and image positions; `partial` (ChArUco) lets up to half the
    board fall outside the image and aims at the whole image, corners and edges included."""
    cam = renderer.camera
    poses, tries = [], 0
    while len(poses) < count:
        tries += 1
        if tries > 200 * count:
            raise LprfError("could not place the board in view for the camera set; use a smaller board (--board)")
        z = rng.uniform(*distance)
        reach = (0.0, 1.0) if partial else (0.1, 0.9)
        u, v = rng.uniform(*reach) * cam.width, rng.uniform(*reach) * cam.height
        ray = np.linalg.solve(cam.matrix, [u, v, 1.0])
        tx, ty = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
        roll = np.radians(rng.uniform(-20, 20))
        rotation = scenes.rot_x(tx) @ scenes.rot_y(ty) @ scenes.rot_z(roll)
        pose = _board_pose(rotation, ray * z, board)
        if _corners_in_view(renderer, pose, board, fraction=0.5 if partial else 1.0):
            poses.append(pose)
    return poses


def laser_poses(renderer, board, count, rng):
    """Boards around the point where the camera looks (on the table axis), tilted differently about the
    camera's x axis so that the laser lines on them are far from parallel in 3D."""
    look = renderer.camera_from_rig @ np.array([0.0, 0.0, renderer.rig.camera_placement.look_height, 1.0])
    tilts = np.linspace(-35, 35, count) if count > 1 else np.array([20.0])
    poses = []
    for tilt in tilts:
        for _ in range(200):
            rotation = scenes.rot_x(np.radians(tilt + rng.uniform(-3, 3))) @ scenes.rot_y(np.radians(rng.uniform(-15, 15)))
            pose = _board_pose(rotation, look[:3] + rng.uniform(-0.02, 0.02, 3), board)
            if _corners_in_view(renderer, pose, board):
                poses.append(pose)
                break
        else:
            raise LprfError(f"could not place the board across the laser plane at tilt {tilt:.0f} deg in view; "
                            "use a smaller board (--board)")
    return poses


def render_calibration_set(rig, out, board=(12, 9, 0.015), camera_views=20, laser_poses_count=4,
                           table_angles=tuple(range(0, 360, 30)), seed=0, noise=True, log=print, charuco_marker=0.0):
    """Renders camera/, laser/ and table/ under `out`; returns the three folders. With a ChArUco marker
    size (m) the camera and table boards are ChArUco boards, partly out of view where they fall so; the
    laser board stays a chessboard (markers in the white squares would disturb the line)."""
    from .cli import write_png
    from lprf.fileio import write_json

    renderer = Renderer(rig)
    cols, rows, square = board
    spec = scenes.BoardSpec("board", int(cols), int(rows), float(square))
    manifest_board = {"cols": int(cols), "rows": int(rows), "square_mm": float(square) * 1000}
    charuco_board = dict(manifest_board, pattern="charuco", marker_mm=charuco_marker * 1000)
    rng = np.random.default_rng(seed)
    out = Path(out)
    folders = {}

    shots = itertools.count(1)   # every frame its own noise seeds

    def shoot(folder, stem, scene, angle=0.0, pair=False, laser=False):
        k = next(shots)
        frame = ManifestFrame(image=f"{stem}.png", truth=f"{stem}.truth.json", laser=laser or pair)
        if pair:
            off = renderer.render(scene, np.radians(angle), laser_on=False, seed=seed * 1000 + 2 * k, noise=noise)
            write_png(folder / f"{stem}_off.png", off.image)
            frame.laser_off = f"{stem}_off.png"
        shot = renderer.render(scene, np.radians(angle), laser_on=laser or pair, seed=seed * 1000 + 2 * k + 1,
                               noise=noise)
        write_png(folder / frame.image, shot.image)
        write_json(folder / frame.truth, shot.truth)
        return frame

    for name, poses, pair, marker in (
            ("camera", camera_poses(renderer, spec, camera_views, rng, partial=bool(charuco_marker)), False, charuco_marker),
            ("laser", laser_poses(renderer, spec, laser_poses_count, rng), True, 0.0)):
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        manifest = Manifest(board=charuco_board if marker else manifest_board)
        for i, pose in enumerate(poses):
            scene = scenes.board_scene(pose, spec.cols, spec.rows, spec.square, marker=marker)
            manifest.frames.append(shoot(folder, f"{name}_{i:03d}", scene, pair=pair))
            log(f"{name}: {i + 1}/{len(poses)}")
        manifest.write(folder)
        folders[name] = folder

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
