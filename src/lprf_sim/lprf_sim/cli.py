"""`lprf sim ...`: the virtual LPRF from the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lprf.errors import LprfError
from lprf.fileio import write_json, write_png
from lprf.manifest import Manifest, ManifestFrame

from . import scene as scenes
from .render import Renderer
from .rig import Rig, parameter_names


def register(sub):
    sim = sub.add_parser("sim", help="the virtual LPRF (simulator)")
    simsub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    simsub.required = True
    render = simsub.add_parser(
        "render",
        help="render frames of a scene with ground truth",
        description="Render frames of the virtual LPRF into a folder: PNG images, a <frame>.truth.json per "
        "frame (intrinsics, distortion, laser plane, table axis and angle, the true sub-pixel line "
        "per row and its 3D points, board corners) and a manifest.yaml.",
        epilog="Scenes: " + "; ".join(f"{k}: {v}" for k, v in scenes.SCENES.items()),
    )
    render.add_argument("scene", choices=sorted(scenes.SCENES))
    render.add_argument("--out", required=True, help="output folder")
    render.add_argument(
        "--angles",
        default="0",
        help="table angles in degrees: a list 0,30,60 or start:stop:step (stop excluded); default 0",
    )
    render.add_argument(
        "--laser",
        choices=("on", "off", "pair"),
        default="on",
        help="laser on, off, or a laser-off/laser-on pair per angle",
    )
    render.add_argument("--scale", type=float, default=1.0, help="bin the sensor by this factor (0.25: 648x486)")
    render.add_argument("--fps", type=float, default=14.0, help="frame rate for the stamps in the manifest")
    render.add_argument("--seed", type=int, default=0)
    render.add_argument("--no-noise", action="store_true", help="no shot or read noise")
    render.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a rig parameter, e.g. laser.sigma=0.0003 (repeatable); `lprf sim params` lists them",
    )
    render.add_argument("--board", default="8x7x0.035", help="board: COLSxROWSxSQUARE_M (squares), default 8x7x0.035")
    render.add_argument(
        "--board-pose", default="0.6,0,0", help="board scene: DISTANCE_M,TILT_X_DEG,TILT_Y_DEG in front of the camera"
    )
    render.add_argument("--place", default="0,0,0", help="objects on the table: X_M,Y_M,YAW_DEG")
    render.set_defaults(handler=run_render)
    calset = simsub.add_parser(
        "calibration-set",
        help="render a calibration session: camera/, laser/ and table/ folders",
        description="Renders the three folders `lprf calibrate camera|laser|table` reads (manifest.yaml, images, "
        "ground truth): board views for the intrinsics, laser-off/on pairs of the board across the laser "
        "plane, the board lying on the table at several angles.",
    )
    calset.add_argument("--out", required=True, help="output folder")
    calset.add_argument("--scale", type=float, default=1.0, help="bin the sensor by this factor (0.5: 1296x972)")
    calset.add_argument("--board", default="12x9x0.015", help="COLSxROWSxSQUARE_M (squares); default 12x9x0.015")
    calset.add_argument(
        "--charuco-marker",
        type=float,
        default=0.0,
        help="marker side (m) for ChArUco camera and table boards (partial views allowed); 0: chessboards",
    )
    calset.add_argument("--camera-views", type=int, default=20)
    calset.add_argument("--laser-poses", type=int, default=4)
    calset.add_argument("--angles", default="0:360:30", help="table angles, degrees (as for render)")
    calset.add_argument("--seed", type=int, default=0)
    calset.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a rig parameter")
    calset.set_defaults(handler=run_calibration_set)
    params = simsub.add_parser("params", help="list the rig parameters and their defaults")
    params.set_defaults(handler=run_params)


def run_params(args):
    rig = Rig()
    for name in parameter_names():
        target = rig
        for part in name.split("."):
            target = getattr(target, part)
        print(f"{name} = {target}")


def parse_angles(text: str) -> list:
    try:
        if ":" in text:
            start, stop, step = (float(x) for x in text.split(":"))
            if step <= 0:
                raise ValueError("step must be positive")
            return list(np.arange(start, stop - 1e-9, step))
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise LprfError(f"--angles '{text}': {exc}; give 0,30,60 or start:stop:step in degrees") from None


def _floats(text: str, count: int, option: str) -> list:
    try:
        values = [float(x) for x in text.replace("x", ",").split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise LprfError(f"{option} '{text}' needs {count} numbers")
    return values


def parse_overrides(items) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise LprfError(f"--set '{item}' must be NAME=VALUE, e.g. laser.sigma=0.0003")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out


def build_scene(args):
    cols, rows, square = _floats(args.board, 3, "--board")
    x, y, yaw = _floats(args.place, 3, "--place")
    yaw = np.radians(yaw)
    if args.scene == "board":
        distance, tx, ty = _floats(args.board_pose, 3, "--board-pose")
        centre = np.array([(cols - 2) / 2 * square, (rows - 2) / 2 * square, 0.0])
        rot = scenes.rot_x(np.radians(tx)) @ scenes.rot_y(np.radians(ty))
        pose = scenes.pose_matrix(rot, np.array([0.0, 0.0, distance]) - rot @ centre)
        return scenes.board_scene(pose, int(cols), int(rows), square)
    if args.scene == "board_on_table":
        return scenes.board_on_table_scene(x, y, yaw, int(cols), int(rows), square)
    if args.scene == "cube":
        return scenes.cube_scene(yaw, x, y)
    if args.scene == "ballbar":
        return scenes.ballbar_scene()
    if args.scene == "cloth":
        return scenes.cloth_scene(args.seed)
    return scenes.table_scene()


def rig_from_args(args) -> Rig:
    """The rig of `--set` overrides binned by `--scale`."""
    rig = Rig().with_overrides(parse_overrides(args.set))
    if args.scale != 1.0:
        if not (0.05 <= args.scale <= 1.0):
            raise LprfError(f"--scale {args.scale}: use a factor between 0.05 and 1")
        rig = rig.scaled(args.scale)
    return rig


def run_render(args):
    renderer = Renderer(rig_from_args(args))
    scene = build_scene(args)
    angles = parse_angles(args.angles)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(
        board=None
        if scene.board is None
        else {"cols": scene.board.cols, "rows": scene.board.rows, "square_mm": scene.board.square * 1000}
    )
    for i, angle in enumerate(angles):
        stem = f"frame_{i:04d}"
        frame = ManifestFrame(
            image=f"{stem}.png",
            table_angle_deg=float(angle),
            stamp=i / args.fps,
            laser=args.laser != "off",
            truth=f"{stem}.truth.json",
        )
        if args.laser == "pair":
            off = renderer.render(
                scene, np.radians(angle), laser_on=False, seed=args.seed + 2 * i + 1, noise=not args.no_noise
            )
            write_png(out / f"{stem}_off.png", off.image)
            frame.laser_off = f"{stem}_off.png"
        shot = renderer.render(
            scene, np.radians(angle), laser_on=args.laser != "off", seed=args.seed + 2 * i, noise=not args.no_noise
        )
        write_png(out / frame.image, shot.image)
        write_json(out / frame.truth, shot.truth)
        manifest.frames.append(frame)
        points = len(shot.truth.get("line", {}).get("u", []))
        print(
            f"{frame.image}: angle {angle:7.2f} deg, laser {'on' if frame.laser else 'off'}, {points} true line points"
        )
    path = manifest.write(out)
    print(f"wrote {len(angles)} frame(s) and {path}")


def run_calibration_set(args):
    from .calibration_set import render_calibration_set

    rig = rig_from_args(args)
    cols, rows, square = _floats(args.board, 3, "--board")
    if args.camera_views < 1 or args.laser_poses < 1:
        raise LprfError("--camera-views and --laser-poses must be at least 1")
    folders = render_calibration_set(
        rig,
        args.out,
        (int(cols), int(rows), square),
        args.camera_views,
        args.laser_poses,
        parse_angles(args.angles),
        args.seed,
        log=print,
        charuco_marker=args.charuco_marker,
    )
    print("wrote " + ", ".join(str(f) for f in folders.values()))
