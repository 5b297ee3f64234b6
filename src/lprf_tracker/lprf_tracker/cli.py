"""`lprf bag lines-from-folder`: a scan's image folder tracked and written as the tracker would publish it
(LaserLine, with the table's state at each frame), for bags that need the lines and not the images."""

from __future__ import annotations

import math
from pathlib import Path

from lprf import names
from lprf.errors import LprfError


def register(sub):
    from lprf.bag.cli import GROUPS

    lines = GROUPS["bag"].add_parser(
        "lines-from-folder",
        help="track an image folder (manifest.yaml) and write its lines as a bag",
        description="Writes /lprf/laser_line (one LaserLine per frame, laser-off images subtracted, points not "
        "undistorted), /lprf/table/state (the table standing at each frame's angle) and /lprf/sim/truth "
        "where the folder has ground truth.",
    )
    lines.add_argument("folder")
    lines.add_argument("--out", required=True, help="bag folder to create")
    lines.add_argument("--min-peak", type=float, default=20.0, help="tracker min_peak, DN")
    lines.add_argument(
        "--window",
        type=int,
        default=0,
        help="tracker fit window, px (odd, >= 5); 0 (default): about 6 line sigmas, measured on each frame",
    )
    lines.add_argument("--start", type=float, default=1.0e9, help="stamp of the first frame, seconds since the epoch")
    lines.set_defaults(handler=run_lines_from_folder)


def run_lines_from_folder(args):
    import json

    from lprf_interfaces.msg import TableState
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header, String

    from lprf.bag import BagWriter
    from lprf.fileio import read_image
    from lprf.manifest import read_manifest
    from lprf.ros_convert import stamp_from_seconds

    from .core import TrackerConfig, detect
    from .node import line_msg

    folder = Path(args.folder)
    manifest = read_manifest(folder)
    config = TrackerConfig(window=args.window, min_peak=args.min_peak)
    if any(f.table_angle_deg is None for f in manifest.frames):
        raise LprfError(f"{folder}/manifest.yaml: every frame needs table_angle_deg for the table's state")
    with BagWriter(args.out, compression="zstd") as bag:
        bag.add_topic(names.absolute(names.LASER_LINE), "lprf_interfaces/msg/LaserLine")
        bag.add_topic(names.absolute(names.TABLE_STATE), "lprf_interfaces/msg/TableState")
        for i, frame in enumerate(manifest.frames):
            image = read_image(folder / frame.image)
            if i == 0:
                config.validate((image.shape[1], image.shape[0]))
            off = read_image(folder / frame.laser_off) if frame.laser_off else None
            t = args.start + (frame.stamp if frame.stamp is not None else i / 14.0)
            ns = int(round(t * 1e9))
            angle = math.radians(frame.table_angle_deg)

            def state(dt):
                """The table at rest at the frame's angle around its exposure, as in a step scan."""
                msg = TableState(angle=angle, velocity=0.0, target=angle, homed=True)
                msg.header = Header(stamp=stamp_from_seconds(t + dt), frame_id=names.TABLE_FRAME)
                bag.write(names.absolute(names.TABLE_STATE), serialize_message(msg), ns + int(round(dt * 1e9)))

            state(-0.02)
            state(0.0)
            points = detect(image, config, laser_off=off).found()
            header = Header(stamp=stamp_from_seconds(t), frame_id=names.CAMERA_OPTICAL_FRAME)
            line = line_msg(
                points, header, (image.shape[1], image.shape[0]), config.scan, i + 1, None, angle, off is not None
            )
            bag.write(names.absolute(names.LASER_LINE), serialize_message(line), ns)
            if frame.truth:
                bag.add_topic(names.absolute(names.SIM_TRUTH), "std_msgs/msg/String")
                truth = json.loads((folder / frame.truth).read_text())
                bag.write(names.absolute(names.SIM_TRUTH), serialize_message(String(data=json.dumps(truth))), ns)
            state(0.02)
    print(f"wrote {bag.message_count} message(s) from {len(manifest.frames)} frame(s) into {args.out}")
