"""Calibration accuracy against the virtual LPRF's ground truth and the wall time of each step.

Renders (once, cached under --data) a calibration session on the default rig at full resolution
(2592x1944, realistic noise and speckle): 20 camera views, laser-off/on pairs at 4 board poses, 12 table
angles; then runs the three steps as `lprf calibrate` does. Baseline in the same run: OpenCV's
findChessboardCornersSB + calibrateCamera on the same camera views (the detector the thesis's successors
would reach for), its time and its intrinsic errors."""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import cv2
import numpy as np

from lprf import geometry as geo
from lprf_calibration import board_views, camera_step, laser_plane, table_step
from lprf_calibration.refine import refine
from lprf_sim import Rig
from lprf_sim.calibration_set import render_calibration_set


def truth_of(folder):
    first = sorted(Path(folder).glob("*.truth.json"))[0]
    return json.loads(first.read_text())


def session_arguments(parser):
    parser.add_argument("--data", default="out/bench_calibration", help="cache folder for the rendered session")
    parser.add_argument("--scale", type=float, default=1.0, help="sensor binning (1: the default 5 MP rig)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="rig override (repeatable)")


def rendered_session(args):
    """The rig (realistic noise and speckle 0.3, plus --set overrides) and its calibration session folder,
    rendered once and cached by resolution, seed and overrides."""
    overrides = {"laser.speckle_contrast": 0.3}
    overrides.update(dict(item.split("=", 1) for item in args.set))
    rig = Rig().with_overrides(overrides)
    if args.scale != 1.0:
        rig = rig.scaled(args.scale)
    key = hashlib.sha1(json.dumps(sorted(overrides.items())).encode()).hexdigest()[:8]
    data = Path(args.data) / f"{rig.width}x{rig.height}_seed{args.seed}_{key}"
    if not (data / "table" / "manifest.yaml").exists():
        print(f"rendering the calibration session into {data} (once) ...")
        render_calibration_set(rig, data, seed=args.seed, log=lambda m: None)
    return rig, overrides, data


def main():
    parser = argparse.ArgumentParser()
    session_arguments(parser)
    args = parser.parse_args()
    rig, overrides, data = rendered_session(args)

    times = {}
    t = time.perf_counter()
    cam = camera_step.calibrate_camera(board_views.load_views(data / "camera"))
    times[f"camera ({len(cam.views)} views used)"] = time.perf_counter() - t
    t = time.perf_counter()
    laser = laser_plane.calibrate_laser_plane(board_views.load_views(data / "laser"), cam.camera_matrix, cam.distortion)
    times[f"laser plane ({len(laser.pose_points)} pairs)"] = time.perf_counter() - t
    t = time.perf_counter()
    axis = table_step.calibrate_table_axis(
        board_views.load_views(data / "table", need_angles=True), cam.camera_matrix, cam.distortion
    )
    times[f"table axis ({len(axis.views)} views)"] = time.perf_counter() - t
    t = time.perf_counter()
    joint = refine(cam, laser, axis)
    times["joint refinement"] = time.perf_counter() - t

    truth = truth_of(data / "camera")["camera"]
    k_true = np.array(truth["camera_matrix"])
    plane = truth_of(data / "laser")["laser_plane"]
    n_true, d_true = np.array(plane["normal"]), plane["d"]
    if n_true @ laser.normal < 0:
        n_true, d_true = -n_true, -d_true
    ax = truth_of(data / "table")["table_axis"]
    p_true, a_true = np.array(ax["point"]), np.array(ax["direction"])

    # Baseline: OpenCV's sector-based detector with its own sub-pixel step, then calibrateCamera.
    board = cam.board
    t = time.perf_counter()
    corners = []
    for view in cam.views:
        ok, c = cv2.findChessboardCornersSB(
            view.image, board.inner, flags=cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok:
            corners.append(c.astype(np.float32))
    _, k_base, _, _, _ = cv2.calibrateCamera(
        [board.object_points().astype(np.float32)] * len(corners), corners, cam.image_size, None, None
    )
    baseline_time = time.perf_counter() - t

    def intrinsics(k):
        return (
            (k[0, 0] / k_true[0, 0] - 1) * 100,
            (k[1, 1] / k_true[1, 1] - 1) * 100,
            k[0, 2] - k_true[0, 2],
            k[1, 2] - k_true[1, 2],
        )

    print(f"\nCalibration on the virtual LPRF, {rig.width}x{rig.height}, speckle 0.3 (errors against ground truth)")
    print(f"{'quantity':36s} {'step-wise':>10s} {'joint':>10s} {'joint std':>10s} {'target':>8s}")

    def errors(k, normal, d, point, direction):
        return [
            *intrinsics(k),
            geo.angle_between_deg(n_true, normal),
            (abs(d) - abs(d_true)) * 1000,
            geo.angle_between_deg(a_true, direction),
            float(geo.point_line_distance(point, p_true, a_true)[0] * 1000),
        ]

    stepwise = errors(cam.camera_matrix, laser.normal, laser.d, axis.point, axis.direction)
    refined = errors(joint.camera_matrix, joint.plane_normal, joint.plane_d, joint.axis_point, joint.axis_direction)
    kk = joint.camera_matrix
    stds = [
        joint.std["fx"] / kk[0, 0] * 100,
        joint.std["fy"] / kk[1, 1] * 100,
        joint.std["cx"],
        joint.std["cy"],
        joint.std["plane_normal_deg"],
        joint.std["plane_d_mm"],
        joint.std["axis_direction_deg"],
        joint.std["axis_position_mm"],
    ]
    names = [
        ("fx (%)", 0.1),
        ("fy (%)", 0.1),
        ("cx (px)", 1.0),
        ("cy (px)", 1.0),
        ("laser plane normal (deg)", 0.05),
        ("laser plane distance to camera (mm)", 0.1),
        ("axis direction (deg)", 0.05),
        ("axis position at the table top (mm)", 0.1),
    ]
    for (name, target), a, b, sd in zip(names, stepwise, refined, stds):
        verdict = "ok" if max(abs(a), abs(b)) <= target else "MISSED"
        print(f"{name:36s} {a:+10.4f} {b:+10.4f} {sd:10.4f} {target:8.2f}  {verdict}")
    bfx, bfy, bcx, bcy = intrinsics(k_base)
    print(f"{'baseline SB detector: fx fy (%)':36s} {bfx:+.4f} {bfy:+.4f}; cx cy (px) {bcx:+.3f} {bcy:+.3f}")
    print(
        f"\nreported: reprojection RMS {cam.rms_px:.3f} px, plane fit RMS {laser.fit_rms_mm:.4f} mm, normal std "
        f"{laser.normal_std_deg:.4f} deg, distance std {laser.distance_std_mm:.4f} mm, axis residual "
        f"{axis.residual_mm:.4f} mm;\n"
        f"joint: corner RMS {joint.rms_corner_px:.3f} px, laser points RMS {joint.rms_laser_px:.3f} px"
    )
    print(f"\n{'step':36s} {'wall s':>8s}")
    for name, seconds in times.items():
        print(f"{name:36s} {seconds:8.2f}")
    print(f"{'total':36s} {sum(times.values()):8.2f}")
    print(f"{'baseline: SB detector + calibrateCamera':36s} {baseline_time:8.2f}")


if __name__ == "__main__":
    main()
