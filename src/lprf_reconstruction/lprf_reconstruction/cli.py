"""`lprf reconstruct DIR --calibration calib.yaml --out scan.ply` (offline, on an image folder) and
`lprf view scan.ply --out scan.png`."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lprf import names
from lprf.errors import LprfError


def register(sub):
    rec = sub.add_parser(
        "reconstruct",
        help="triangulate an image folder into a point cloud (PLY)",
        description="Tracks the laser line in every frame of DIR (manifest.yaml; laser_off images "
        "are subtracted), triangulates it with the calibration's laser plane and turns "
        "each cut by its table_angle_deg into the table frame. Writes a binary PLY "
        "(x, y, z in metres, intensity, angle in rad) and <out>.json with the metadata.",
    )
    rec.add_argument("dir")
    rec.add_argument("--calibration", required=True)
    rec.add_argument("--out", required=True, help="PLY to write")
    rec.add_argument(
        "--frame",
        choices=("table", "camera"),
        default="table",
        help="table: the object frame lprf_table (needs the table axis and per-frame angles); "
        "camera: lprf_camera_optical_frame",
    )
    rec.add_argument(
        "--board-thickness-mm",
        type=float,
        default=0.0,
        help="thickness of the board used in the axis step: the table top lies this far below it",
    )
    rec.add_argument("--crop", action="store_true", help="track only the rows the calibration corners covered")
    rec.add_argument(
        "--window", type=int, default=0, help="tracker fit window, px (odd, >= 5); 0: chosen from the line width"
    )
    rec.add_argument(
        "--min-peak",
        type=float,
        default=15.0,
        help="tracker: least line peak above the row's fitted background, DN; without laser-off frames raise it "
        "above the brightest ambient-lit edges",
    )
    rec.add_argument(
        "--volume",
        metavar="RADIUS_MM,HEIGHT_MM",
        help="table frame: keep only points inside this cylinder about the axis (the scanning volume)",
    )
    rec.add_argument(
        "--remove-table",
        type=float,
        metavar="MM",
        help="table frame: drop points within this distance of the table top",
    )
    rec.add_argument(
        "--merge-mm",
        type=float,
        default=0.0,
        metavar="MM",
        help="table frame: merge the double coverage (a point seen again from the other half-turn "
        "within this distance is averaged into the first, not kept twice); 0: off",
    )
    rec.set_defaults(handler=run_reconstruct)
    view = sub.add_parser("view", help="render a PLY point cloud to a PNG picture")
    view.add_argument("ply")
    view.add_argument("--out", required=True, help="PNG to write")
    view.add_argument("--max-points", type=int, default=200_000, help="subsample to at most this many points")
    view.set_defaults(handler=run_view)


def run_reconstruct(args):
    from lprf.fileio import read_image
    from lprf.manifest import read_manifest
    from lprf_calibration.calibration_file import read_calibration
    from lprf_tracker import TrackerConfig, detect
    from lprf_tracker.core import roi_from_region

    from .core import Model, check_image_size, cloud_array, to_table, triangulate
    from .ply import write_scan
    from .scan import Filters, ScanCloud, merge_double_coverage

    calibration = read_calibration(
        args.calibration, need=("laser_plane",) + (("table_axis",) if args.frame == "table" else ())
    )
    model = Model.from_calibration(calibration, args.board_thickness_mm)
    for warning in calibration.warnings:
        print(f"warning: the calibration says {warning}")
    folder = Path(args.dir)
    manifest = read_manifest(folder)
    if args.frame == "table":
        missing = [f.image for f in manifest.frames if f.table_angle_deg is None]
        if missing:
            raise LprfError(
                f"{len(missing)} frame(s) have no table_angle_deg (first: {missing[0]}); the table frame "
                "needs each cut's angle, or use --frame camera"
            )
    angles = [f.table_angle_deg for f in manifest.frames if f.table_angle_deg is not None]
    if any(b < a for a, b in zip(angles, angles[1:])):
        print("warning: the table angles are not in increasing order; each cut uses its own angle, as given")
    region = calibration.lprf.get("calibrated_region")
    if args.crop and not region:
        raise LprfError(f"--crop: {args.calibration} has no calibrated region (run the camera step)")
    config = TrackerConfig(window=args.window, min_peak=args.min_peak)
    if args.crop:
        config.roi = roi_from_region(region, config.scan)
    config.validate((model.camera.height, model.camera.width))
    radius, height = _volume(args.volume) if args.volume else (None, None)
    filters = Filters(radius, height, None if args.remove_table is None else args.remove_table / 1000.0)
    if (filters.active or args.merge_mm) and args.frame != "table":
        raise LprfError("--volume, --remove-table and --merge-mm work in the table frame; drop --frame camera")
    if args.merge_mm < 0:
        raise LprfError("--merge-mm takes a distance in mm >= 0")
    started = time.perf_counter()
    cloud = ScanCloud(names.TABLE_FRAME if args.frame == "table" else names.CAMERA_OPTICAL_FRAME)
    for frame in manifest.frames:
        image = read_image(folder / frame.image)
        check_image_size(model, image.shape[1], image.shape[0])
        off = read_image(folder / frame.laser_off) if frame.laser_off else None
        line = detect(image, config, laser_off=off).found()
        points = triangulate(model, line.u, line.v)
        angle = np.radians(frame.table_angle_deg or 0.0)
        if args.frame == "table":
            points = to_table(model, points, angle)
        ok = filters.keep(points)
        cloud.add(cloud_array(points[ok], line.peak[ok], angle), angle)
    records, merged = merge_double_coverage(cloud.records(), args.merge_mm / 1000.0)
    metadata = cloud.metadata(
        points=len(records),
        source=str(folder),
        calibration=str(Path(args.calibration).resolve()),
        calibration_data=calibration.lprf,
        board_thickness_mm=args.board_thickness_mm,
        cropped=bool(args.crop),
        merged_points=merged,
        merge_mm=args.merge_mm,
        **filters.describe(),
    )
    write_scan(args.out, records, metadata)
    print(
        f"{cloud.cuts} cut(s), {len(records)} points ({merged} merged) in {time.perf_counter() - started:.1f} s; "
        f"wrote {args.out} and {args.out}.json ({cloud.frame_id})"
    )


def _volume(text):
    try:
        radius, height = (float(x) for x in text.split(","))
    except ValueError:
        raise LprfError(f"--volume '{text}': give RADIUS_MM,HEIGHT_MM, e.g. 150,150") from None
    if radius <= 0 or height <= 0:
        raise LprfError(f"--volume '{text}': radius and height must be positive")
    return radius / 1000.0, height / 1000.0


def run_view(args):
    from lprf.fileio import write_bytes
    from lprf.pictures import cloud_picture

    from .ply import read_ply

    if args.max_points < 1:
        raise LprfError("--max-points must be at least 1")
    cloud = read_ply(args.ply)
    if not {"x", "y", "z"} <= set(cloud):
        raise LprfError(f"{args.ply} has no x, y, z fields")
    xyz = np.column_stack([cloud["x"], cloud["y"], cloud["z"]]) * 1000.0
    if len(xyz) == 0:
        raise LprfError(f"{args.ply} holds no points")
    write_bytes(
        args.out,
        cloud_picture(xyz, xyz[:, 2], f"{Path(args.ply).name}: {len(xyz)} points", args.max_points, equal_axes=True),
    )
    print(f"wrote {args.out}")
