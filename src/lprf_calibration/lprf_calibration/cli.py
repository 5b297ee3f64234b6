"""`lprf calibrate camera|laser|table DIR ...`: the offline calibration on image folders (manifest.yaml).
Each prints a quality summary; data that cannot give a trustworthy result is an error (exit 2) and
nothing is written."""
from __future__ import annotations

from pathlib import Path

from lprf.errors import LprfError


def register(sub):
    cal = sub.add_parser("calibrate", help="calibrate camera, laser plane and table axis from image folders")
    calsub = cal.add_subparsers(dest="calibrate_command", metavar="STEP")
    calsub.required = True
    for name, text in (("camera", "camera intrinsics and distortion from chessboard views"),
                       ("laser", "the laser plane from board poses with the laser line on the board"),
                       ("table", "the table axis from the board lying on the table at several angles")):
        p = calsub.add_parser(name, help=text, description=f"Calibrate {text}. DIR holds the images and a "
                              "manifest.yaml (board: {cols, rows, square_mm} in squares; frames: image, laser_off, "
                              "table_angle_deg).")
        p.add_argument("dir", help="folder with images and manifest.yaml")
        if name != "camera":
            p.add_argument("--calibration", required=True, help="calibration YAML with the camera part (input)")
        p.add_argument("--out", required=True, help="calibration YAML to write (may be the input file)")
        p.add_argument("--board", help="COLSxROWSxSQUARE_MM (squares), overriding the manifest's board, e.g. 8x7x35")
        p.add_argument("--report", help="PNG report path (default: beside --out, <out>.<step>.png)")
        p.set_defaults(handler=run, step=name)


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
    from . import report, steps
    from .calibration_file import Calibration, read_calibration
    board = parse_board(args.board)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise LprfError(f"--out {out}: the folder {out.parent} does not exist")
    report_path = Path(args.report) if args.report else out.with_suffix(f".{args.step}.png")
    if args.step == "camera":
        views = steps.load_views(args.dir, board)
        result = steps.calibrate_camera(views)
        calibration = Calibration(result.camera_dict())
        calibration.update("camera", steps.camera_section(result))
        calibration.update("calibrated_region", result.region)
        summary = steps.camera_summary(result)
        draw = report.camera_report
    else:
        calibration = read_calibration(args.calibration)
        views = steps.load_views(args.dir, board, need_angles=args.step == "table")
        _check_size(views, calibration, args)
        if args.step == "laser":
            result = steps.calibrate_laser_plane(views, calibration.camera_matrix, calibration.distortion)
            calibration.update("laser_plane", steps.laser_section(result))
            summary, draw = steps.laser_summary(result), report.laser_report
        else:
            result = steps.calibrate_table_axis(views, calibration.camera_matrix, calibration.distortion)
            calibration.update("table_axis", steps.table_section(result))
            summary, draw = steps.table_summary(result), report.table_report
    print(summary)
    calibration.write(out)
    draw(result, report_path)
    print(f"wrote {out} and {report_path}")


def _check_size(views, calibration, args):
    size = (calibration.camera["width"], calibration.camera["height"])
    if views.image_size != size:
        raise LprfError(f"the images in {args.dir} are {views.image_size[0]}x{views.image_size[1]} but {args.calibration} "
                        f"was calibrated at {size[0]}x{size[1]}; use images of the same camera mode")
