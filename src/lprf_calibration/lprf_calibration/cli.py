"""`lprf calibrate camera|laser|table DIR ...`: the offline calibration on image folders (manifest.yaml).
Each prints a quality summary; data that cannot give a trustworthy result is an error (exit 2) and
nothing is written."""

from __future__ import annotations

from pathlib import Path

from lprf import names
from lprf.errors import LprfError


def register(sub):
    cal = sub.add_parser("calibrate", help="calibrate camera, laser plane and table axis from image folders")
    calsub = cal.add_subparsers(dest="calibrate_command", metavar="STEP")
    calsub.required = True
    for name, text in (
        ("camera", "camera intrinsics and distortion from chessboard views"),
        ("laser", "the laser plane from board poses with the laser line on the board"),
        ("table", "the table axis from the board lying on the table at several angles"),
    ):
        p = calsub.add_parser(
            name,
            help=text,
            description=f"Calibrate {text}. DIR holds the images and a "
            "manifest.yaml (board: {cols, rows, square_mm} in squares; frames: image, laser_off, "
            "table_angle_deg).",
        )
        p.add_argument("dir", help="folder with images and manifest.yaml")
        if name != "camera":
            p.add_argument("--calibration", required=True, help="calibration YAML with the camera part (input)")
        p.add_argument("--out", required=True, help="calibration YAML to write (may be the input file)")
        p.add_argument("--board", help="COLSxROWSxSQUARE_MM (squares), overriding the manifest's board, e.g. 8x7x35")
        p.add_argument("--report", help="PNG report path (default: beside --out, <out>.<step>.png)")
        p.set_defaults(handler=run, step=name)
    every = calsub.add_parser(
        "all",
        help="the three steps and their joint refinement, from the three folders of a session",
        description="Runs the camera, laser and table steps, then one least-squares refinement of the intrinsics, "
        "every board pose, the laser plane and the table axis over all observations at once, reporting "
        "each parameter's standard deviation. The refined values are written; the step-wise ones are "
        "kept under lprf.joint_refinement.stepwise.",
    )
    every.add_argument("camera_dir")
    every.add_argument("laser_dir")
    every.add_argument("table_dir")
    every.add_argument("--out", required=True, help="calibration YAML to write")
    every.add_argument("--board", help="COLSxROWSxSQUARE_MM (squares), overriding the manifests' boards")
    every.add_argument("--report-dir", help="folder for the PNG reports (default: beside --out)")
    every.set_defaults(handler=run_all)

    from lprf.bag.cli import GROUPS

    to_bag = GROUPS["bag"].add_parser(
        "calibration-from-folders",
        help="write a calibration session's three folders as a bag",
        description="Writes /lprf/calibration/collected, one CalibrationFrame per frame (camera views, laser-off/on "
        "pairs, table frames with their angles), as the calibration node publishes the frames it stores: "
        "the bag of a calibration session. Played with --remap "
        "/lprf/calibration/collected:=/lprf/calibration/frame, it gives the frames to a calibration node.",
    )
    to_bag.add_argument("camera_dir")
    to_bag.add_argument("laser_dir")
    to_bag.add_argument("table_dir")
    to_bag.add_argument("--out", required=True, help="bag folder to create")
    to_bag.add_argument("--interval", type=float, default=0.25, help="seconds between frames (default 0.25)")
    to_bag.add_argument("--start", type=float, default=1.0e9, help="stamp of the first frame, seconds since the epoch")
    to_bag.set_defaults(handler=run_session_to_bag)


def parse_board(text):
    from .board import Board

    if text is None:
        return None
    try:
        cols, rows, square = text.lower().split("x")
        return Board(int(cols), int(rows), float(square))
    except ValueError:
        raise LprfError(f"--board '{text}': give COLSxROWSxSQUARE_MM in squares, e.g. 8x7x35") from None


def run(args):
    # The step modules load OpenCV and the tracker: only for this command, not for every `lprf` start.
    from . import board_views, camera_step, laser_plane, report, table_step
    from .calibration_file import Calibration, read_calibration

    board = parse_board(args.board)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise LprfError(f"--out {out}: the folder {out.parent} does not exist")
    report_path = Path(args.report) if args.report else out.with_suffix(f".{args.step}.png")
    if args.step == "camera":
        views = board_views.load_views(args.dir, board)
        result = camera_step.calibrate_camera(views)
        calibration = Calibration(result.camera_model())
        calibration.update("camera", camera_step.camera_section(result))
        calibration.update("calibrated_region", result.region)
        summary = camera_step.camera_summary(result)
        draw = report.camera_report
    else:
        calibration = read_calibration(args.calibration)
        views = board_views.load_views(args.dir, board, need_angles=args.step == "table")
        board_views.check_image_size(views, calibration.camera.size)
        if args.step == "laser":
            result = laser_plane.calibrate_laser_plane(
                views, calibration.camera_matrix, calibration.distortion, intrinsic_cov=calibration.intrinsic_cov
            )
            calibration.update("laser_plane", laser_plane.laser_section(result))
            summary, draw = laser_plane.laser_summary(result), report.laser_report
        else:
            result = table_step.calibrate_table_axis(
                views, calibration.camera_matrix, calibration.distortion, calibration.intrinsic_cov
            )
            calibration.update("table_axis", table_step.table_section(result))
            summary, draw = table_step.table_summary(result), report.table_report
    print(summary)
    if calibration.superseded:
        print(f"  warning: the joint refinement in {args.calibration}: {calibration.superseded}")
    calibration.write(out)
    draw(result, report_path)
    print(f"wrote {out} and {report_path}")


def run_all(args):
    from . import board_views, camera_step, laser_plane, refine, report, table_step
    from .calibration_file import Calibration

    board = parse_board(args.board)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise LprfError(f"--out {out}: the folder {out.parent} does not exist")
    camera = camera_step.calibrate_camera(board_views.load_views(args.camera_dir, board))
    k, dist = camera.camera_matrix, camera.distortion
    laser_views = board_views.load_views(args.laser_dir, board)
    table_views = board_views.load_views(args.table_dir, board, need_angles=True)
    for views in (laser_views, table_views):
        board_views.check_image_size(views, camera.image_size)
    laser = laser_plane.calibrate_laser_plane(laser_views, k, dist, intrinsic_cov=camera.intrinsic_cov)
    table = table_step.calibrate_table_axis(table_views, k, dist, camera.intrinsic_cov)
    joint = refine.refine(camera, laser, table)
    calibration = Calibration(camera.camera_model())
    calibration.update("camera", camera_step.camera_section(camera))
    calibration.update("calibrated_region", camera.region)
    calibration.update("laser_plane", laser_plane.laser_section(laser))
    calibration.update("table_axis", table_step.table_section(table))
    refine.apply_joint(calibration, joint)
    for text in (
        camera_step.camera_summary(camera),
        laser_plane.laser_summary(laser),
        table_step.table_summary(table),
        refine.joint_summary(joint),
    ):
        print(text)
    calibration.write(out)
    reports = Path(args.report_dir) if args.report_dir else out.parent
    reports.mkdir(parents=True, exist_ok=True)
    for name, draw, result in (
        ("camera", report.camera_report, camera),
        ("laser", report.laser_report, laser),
        ("table", report.table_report, table),
    ):
        draw(result, reports / f"{out.stem}.{name}.png")
    print(f"wrote {out} and its reports in {reports}")


def run_session_to_bag(args):
    import math

    from lprf_interfaces.msg import CalibrationBoard, CalibrationFrame
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from lprf.bag import BagWriter
    from lprf.fileio import read_image
    from lprf.manifest import read_manifest
    from lprf.ros_convert import image_msg, stamp_from_seconds

    from .board import Board
    from .messages import board_message

    if not args.interval > 0:
        raise LprfError(f"--interval {args.interval:g}: give a positive number of seconds")

    def image(folder, name, stamp):
        pixels = read_image(folder / name)
        return image_msg(pixels, "mono8" if pixels.ndim == 2 else "rgb8", stamp)

    frames, boards = [], {}
    for step, folder in (
        ("camera", Path(args.camera_dir)),
        ("laser", Path(args.laser_dir)),
        ("table", Path(args.table_dir)),
    ):
        manifest = read_manifest(folder)
        boards[folder] = board_message(Board.from_dict(manifest.board)) if manifest.board else CalibrationBoard()
        for frame in manifest.frames:
            if step == "laser" and not frame.laser_off:
                raise LprfError(f"{folder}/manifest.yaml: laser frame {frame.image} has no laser_off frame")
            if step == "table" and frame.table_angle_deg is None:
                raise LprfError(f"{folder}/manifest.yaml: table frame {frame.image} has no table_angle_deg")
            frames.append((step, folder, frame))
    with BagWriter(args.out, compression="zstd") as bag:
        bag.add_topic(names.absolute(names.CALIBRATION_COLLECTED), "lprf_interfaces/msg/CalibrationFrame")
        truth = next((folder / frame.truth for _, folder, frame in frames if frame.truth), None)
        if truth is not None:  # the simulator's ground truth (the rig's camera, laser plane and table pose)
            bag.add_topic(names.absolute(names.SIM_TRUTH), "std_msgs/msg/String")
            bag.write(
                names.absolute(names.SIM_TRUTH),
                serialize_message(String(data=truth.read_text())),
                int(round(args.start * 1e9)),
            )
        for i, (step, folder, frame) in enumerate(frames):
            t = args.start + i * args.interval
            stamp = stamp_from_seconds(t)
            msg = CalibrationFrame(step=step, image=image(folder, frame.image, stamp), board=boards[folder])
            msg.header = msg.image.header
            if step == "laser":
                msg.laser_off_image = image(folder, frame.laser_off, stamp)
            if step == "table":
                msg.table_angle_valid, msg.table_angle = True, math.radians(frame.table_angle_deg)
            bag.write(names.absolute(names.CALIBRATION_COLLECTED), serialize_message(msg), int(round(t * 1e9)))
    counts = {step: sum(1 for s, _, _ in frames if s == step) for step in ("camera", "laser", "table")}
    print(
        f"wrote {len(frames)} calibration frame(s) ({counts['camera']} camera, {counts['laser']} laser, "
        f"{counts['table']} table) into {args.out}"
    )
