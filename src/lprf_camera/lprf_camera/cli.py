"""`lprf bag from-folder`: an image folder (the camera's folder backend) as a bag."""

from __future__ import annotations

from pathlib import Path

from lprf import names


def register(sub):
    from lprf.bag.cli import GROUPS

    to_bag = GROUPS["bag"].add_parser(
        "from-folder",
        help="write an image folder (with manifest.yaml) as a bag",
        description="Writes /lprf/image_raw and /lprf/camera_info (and /lprf/sim/truth, the simulator's ground "
        "truth as JSON, where the folder has it) with the manifest's stamps.",
    )
    to_bag.add_argument("folder")
    to_bag.add_argument("--out", required=True, help="bag folder to create")
    to_bag.add_argument("--compression", choices=("none", "zstd", "lz4"), default="zstd")
    to_bag.add_argument("--start", type=float, default=1.0e9, help="stamp of the first frame, seconds since the epoch")
    to_bag.set_defaults(handler=run_folder_to_bag)


def run_folder_to_bag(args):
    import json

    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from lprf.bag import BagWriter
    from lprf.camera_model import CameraModel
    from lprf.fileio import read_image
    from lprf.manifest import read_manifest
    from lprf.ros_convert import image_msg, stamp_from_seconds

    folder = Path(args.folder)
    manifest = read_manifest(folder)
    with BagWriter(args.out, compression=args.compression) as bag:
        bag.add_topic(names.absolute(names.IMAGE_RAW), "sensor_msgs/msg/Image")
        bag.add_topic(names.absolute(names.CAMERA_INFO), "sensor_msgs/msg/CameraInfo")
        for i, frame in enumerate(manifest.frames):
            image = read_image(folder / frame.image)
            encoding = "mono8" if image.ndim == 2 else "rgb8"
            t = args.start + (frame.stamp if frame.stamp is not None else i / 14.0)
            stamp = stamp_from_seconds(t)
            ns = int(round(t * 1e9))
            bag.write(names.absolute(names.IMAGE_RAW), serialize_message(image_msg(image, encoding, stamp)), ns)
            if frame.truth:
                truth = json.loads((folder / frame.truth).read_text())
                info = CameraModel.from_dict(truth["camera"]).to_camera_info(stamp)
                bag.write(names.absolute(names.CAMERA_INFO), serialize_message(info), ns)
                bag.add_topic(names.absolute(names.SIM_TRUTH), "std_msgs/msg/String")
                bag.write(names.absolute(names.SIM_TRUTH), serialize_message(String(data=json.dumps(truth))), ns)
    print(f"wrote {bag.message_count} message(s) from {len(manifest.frames)} frame(s) into {args.out}")
