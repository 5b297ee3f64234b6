"""`lprf demo`: the main job on the virtual LPRF, through the running graph's services and actions.

It starts the `sim` node set (`lprf up sim`), then, as a user beside the rig would:
  1. calibrates the camera and the laser plane from board views (rendered into a session folder: the
     virtual camera cannot hold a board up to itself) through /lprf/calibration/calibrate_camera and
     calibrate_laser_plane;
  2. shows the board lying on the table (the camera's `sim_scene`) and calibrates the table axis live:
     /lprf/calibration/calibrate_table_axis turns the table node and captures at each angle;
  3. saves the calibration and gives it to the reconstruction node (its `calibration_file`);
  4. puts the thesis cube on the table and scans it through 360 degrees with the /lprf/scan action;
  5. evaluates the scan (/lprf/evaluate: the cube, and the table top around it as a plane);
  6. renders the scan, and compares everything with the simulator's ground truth.
Everything lands in one folder; a summary is printed and written as summary.md and summary.json."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from lprf import names
from lprf.errors import LprfError
from lprf.fileio import write_bytes, write_text

SCAN_STEP_DEG = 10.0
TABLE_AXIS_ANGLES = [float(a) for a in range(0, 360, 30)]
BOARD = (12, 9, 0.015)  # the calibration node's board in the sim profile (sim.params.yaml)
# What a robot stack would keep of a scan: the lines, the table's motion and the clouds (no images).
RECORDED_TOPICS = [names.absolute(n) for n in (names.LASER_LINE, names.TABLE_STATE, names.CLOUD, names.SCAN_CLOUD)]


class Step:
    """One line per step: a progress bar while it runs (fed by feedback, or elapsed time), then its result."""

    def __init__(self, number: int, title: str):
        self.label = f"{number}. {title}"
        self.started = time.monotonic()
        self._done = threading.Event()
        self._fraction = None
        self._thread = threading.Thread(target=self._tick, daemon=True)
        self._thread.start()

    def progress(self, fraction: float, text: str = ""):
        self._fraction = (min(max(fraction, 0.0), 1.0), text)

    def _draw(self):
        elapsed = time.monotonic() - self.started
        if self._fraction is None:
            bar = f"{elapsed:5.1f} s"
        else:
            fraction, text = self._fraction
            filled = int(round(30 * fraction))
            bar = f"[{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:3.0f}% {text} {elapsed:5.1f} s"
        if sys.stdout.isatty():
            print(f"\r  {self.label}: {bar}\033[K", end="", flush=True)

    def _tick(self):
        while not self._done.wait(0.25):
            self._draw()

    def done(self, text: str, warnings=()):
        """The step's result, and the warnings its service gave: what a user must read on their own rig."""
        self._done.set()
        self._thread.join()
        print(
            f"\r  {self.label}: {text} ({time.monotonic() - self.started:.1f} s)"
            + ("\033[K" if sys.stdout.isatty() else ""),
            flush=True,
        )
        for warning in warnings:
            print(f"     warning: {warning}", flush=True)


class Graph:
    """The sim node set started by `lprf up`, and a node here to talk to it."""

    def __init__(self, out: Path, env: dict):
        from lprf_bringup.bringup import UpProcess

        self.up = UpProcess("sim", out / "run", out, env)
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(
            f"lprf_demo_{os.getpid()}", namespace=names.DEFAULT_NAMESPACE, context=self.context
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()

    def wait_up(self, timeout=90):
        try:
            self.up.wait_up(timeout)
        except LprfError as exc:
            raise LprfError(f"the node set did not come up: {exc}") from None

    def record(self, bag: Path, topics: list):
        """`lprf bag record` in its own process, returned once it subscribes to every topic."""
        from lprf.bag.ros import start_recording

        return start_recording(bag, topics), bag

    def stop_recording(self, recorder) -> str:
        proc, bag = recorder
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            return f"the bag recorder did not stop; {bag} may be incomplete"
        return f"bag {bag}"

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        import rclpy

        rclpy.try_shutdown(context=self.context)
        self.up.stop()


def _checked(reply, what):
    if not reply.success:
        raise LprfError(f"{what} failed: {reply.message}")
    return reply


def run_demo(args) -> int:
    from lprf_interfaces.action import Scan
    from lprf_interfaces.srv import CalibrateCamera, CalibrateLaserPlane, CalibrateTableAxis, Evaluate, SaveCalibration

    from lprf.client import Actions, call, set_string_parameter
    from lprf.pictures import cloud_picture
    from lprf_reconstruction.ply import read_ply, read_scan_metadata
    from lprf_sim import Rig
    from lprf_sim.calibration_set import render_calibration_set

    out = Path(args.out).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LprfError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    env = dict(os.environ)
    started = time.monotonic()
    print(f"lprf demo: the virtual LPRF through the running graph; everything goes into {out}")

    step = Step(0, "start the node set (lprf up sim)")
    graph = Graph(out, env)
    try:
        graph.wait_up()
        step.done("camera, table (MARS 8 simulator on a pty), tracker, calibration, reconstruction, inspection up")
        node = graph.node

        step = Step(1, "render board views for the camera and laser steps")
        rig = Rig().scaled(_sim_scale())
        folders = render_calibration_set(
            rig, out / "calibration_views", BOARD, table_angles=(), log=lambda text: step.progress(_count(text), text)
        )
        step.done(f"{out / 'calibration_views'}")

        step = Step(2, "calibrate the camera (/lprf/calibration/calibrate_camera)")
        camera = _checked(
            call(
                node,
                CalibrateCamera,
                names.CALIBRATE_CAMERA,
                CalibrateCamera.Request(source_dir=str(folders["camera"])),
                timeout=300,
            ),
            "camera step",
        )
        step.done(
            f"RMS reprojection {camera.rms_reprojection_px:.3f} px on {len(camera.images_used)} views", camera.warnings
        )

        step = Step(3, "calibrate the laser plane (/lprf/calibration/calibrate_laser_plane)")
        laser = _checked(
            call(
                node,
                CalibrateLaserPlane,
                names.CALIBRATE_LASER_PLANE,
                CalibrateLaserPlane.Request(source_dir=str(folders["laser"])),
                timeout=300,
            ),
            "laser step",
        )
        step.done(
            f"fit RMS {laser.fit_rms_mm:.4f} mm over {laser.poses_used} poses, normal +- "
            f"{laser.normal_std_deg:.4f} deg, distance +- {laser.distance_std_mm:.4f} mm",
            laser.warnings,
        )

        step = Step(4, f"calibrate the table axis live: turn the table to {len(TABLE_AXIS_ANGLES)} angles and capture")
        _set_scene(node, "board_on_table")
        axis = _checked(
            call(
                node,
                CalibrateTableAxis,
                names.CALIBRATE_TABLE_AXIS,
                CalibrateTableAxis.Request(capture_angles_deg=TABLE_AXIS_ANGLES),
                timeout=600,
            ),
            "axis step",
        )
        step.done(f"rigid-rotation residual {axis.residual_mm:.4f} mm", axis.warnings)

        step = Step(5, "save the calibration and load it into the reconstruction node")
        calibration = out / "calibration.yaml"
        _checked(
            call(node, SaveCalibration, names.SAVE_CALIBRATION, SaveCalibration.Request(path=str(calibration))),
            "saving the calibration",
        )
        result = set_string_parameter(node, "lprf_reconstruction", "calibration_file", str(calibration))
        if not result.successful:
            raise LprfError(f"the reconstruction node refused the calibration: {result.reason}")
        step.done(str(calibration))

        cuts = int(round(360.0 / SCAN_STEP_DEG))
        step = Step(6, f"scan the thesis cube through 360 degrees (/lprf/scan, {cuts} cuts), recorded to a bag")
        _set_scene(node, "cube")
        recorder = graph.record(out / "scan_bag", RECORDED_TOPICS)
        scans = Actions(node, Scan, names.SCAN)
        scans.on_feedback = lambda f: step.progress(f.percent / 100.0, f"{f.cuts} cuts, {f.points} points")
        handle = scans.send(
            Scan.Goal(
                mode=Scan.Goal.STEP,
                start_angle=0.0,
                end_angle=math.radians(360.0 - SCAN_STEP_DEG),
                step=math.radians(SCAN_STEP_DEG),
                output_path=str(out / "scan.ply"),
            )
        )
        scan = scans.result(handle, timeout=900)
        recorded = graph.stop_recording(recorder)
        if not scan.success:
            raise LprfError(f"the scan failed: {scan.message}")
        step.done(f"{scan.cut_count} cuts, {scan.point_count} points -> {scan.path}; {recorded}")

        step = Step(7, "evaluate the scan (/lprf/evaluate: cube, and the table top as a plane)")
        evaluations = {}
        for kind, folder in (("cube", "evaluation_cube"), ("plane", "evaluation_table_top")):
            reply = _checked(
                call(
                    node,
                    Evaluate,
                    names.EVALUATE,
                    Evaluate.Request(
                        kind=kind, scan_path=scan.path, calibration_path=str(calibration), output_dir=str(out / folder)
                    ),
                    timeout=300,
                ),
                f"the {kind} evaluation",
            )
            evaluations[kind] = json.loads(reply.figures_json)
        step.done(f"reports in {out / 'evaluation_cube'} and {out / 'evaluation_table_top'}")

        step = Step(8, "render the scan and compare with the ground truth")
        cloud = read_ply(scan.path)
        points = np.column_stack([cloud["x"], cloud["y"], cloud["z"]])
        write_bytes(
            out / "scan.png",
            cloud_picture(
                points * 1000, points[:, 2] * 1000, f"scan of the cube: {len(points)} points", 200_000, equal_axes=True
            ),
        )
        truth = json.loads(sorted(folders["camera"].glob("*.truth.json"))[0].read_text())
        summary = ground_truth_summary(points, read_scan_metadata(scan.path), calibration, truth, axis, evaluations)
        summary["duration_s"] = round(time.monotonic() - started, 1)
        step.done(f"{out / 'scan.png'}")
    finally:
        graph.close()
    write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    text = summary_text(summary)
    write_text(out / "summary.md", text + "\n")
    print("\n" + text)
    failed = [k for k, c in summary["checks"].items() if not c["pass"]]
    print(
        f"\nlprf demo: {len(summary['checks']) - len(failed)} of {len(summary['checks'])} checks pass in "
        f"{summary['duration_s']:.0f} s; everything is in {out}"
    )
    return 1 if failed else 0


def _sim_scale() -> float:
    """The virtual camera's binning in the sim profile: the board views must come from the same camera."""
    import yaml

    from lprf_bringup.bringup import load_profile

    profile = load_profile("sim", ".", ".")
    return float(yaml.safe_load(profile.parameters.read_text())["/**/lprf_camera"]["ros__parameters"]["sim_scale"])


def _count(text: str) -> float:
    """The fraction done from a renderer's 'name: i/n' log line."""
    try:
        done, total = text.rsplit(" ", 1)[1].split("/")
        return int(done) / int(total)
    except (ValueError, IndexError):
        return 0.0


def _set_scene(node, scene: str):
    from lprf.client import set_string_parameter

    result = set_string_parameter(node, "lprf_camera", "sim_scene", scene)
    if not result.successful:
        raise LprfError(f"the camera node did not change its scene to {scene}: {result.reason}")


def ground_truth_summary(points, scan_metadata, calibration_path, truth, axis_reply, evaluations) -> dict:
    """The calibration and the scan against the simulator's truth: focal length, laser plane and axis
    errors; the scan's distance to the true cube and table in the true table frame."""
    from lprf import geometry as geo
    from lprf_calibration.calibration_file import read_calibration
    from lprf_reconstruction.core import Model, in_table_frame_of
    from lprf_sim import scene as scenes

    calibration = read_calibration(calibration_path, need=("laser_plane", "table_axis"))
    k_true = np.array(truth["camera"]["camera_matrix"])
    normal, _ = calibration.laser_plane
    point, direction = calibration.table_axis
    pose = np.array(truth["camera_from_table"])
    model = Model.from_calibration(calibration, float(scan_metadata.get("board_thickness_mm", 0.0)))
    true_points = in_table_frame_of(model, points, pose)
    distance_mm = scenes.cube_scene().surface_distance(true_points) * 1000
    cube = evaluations["cube"]
    plane = evaluations["plane"]
    edges = [abs(e["error_mm"]) for e in cube["edges"] if "error_mm" in e]
    figures = {
        "focal length error (%)": abs(calibration.camera_matrix[0, 0] / k_true[0, 0] - 1) * 100,
        "laser plane normal error (deg)": geo.angle_between_deg(normal, np.array(truth["laser_plane"]["normal"])),
        "table axis direction error (deg)": geo.angle_between_deg(direction, pose[:3, 2]),
        "table axis position error (mm)": float(geo.point_line_distance(pose[:3, 3], point, direction)[0] * 1000),
        "scan RMS distance to the true surfaces (mm)": float(np.sqrt(np.mean(distance_mm**2))),
        "scan points beyond 0.5 mm of the true surfaces (%)": float(np.mean(distance_mm > 0.5) * 100),
        "table top plane std (mm)": plane["std_mm"],
        "cube faces found": float(cube["faces_assigned"]),
        "largest cube edge error (mm)": max(edges) if edges else float("nan"),
        "largest cube angle-group std (deg)": max(g["std_deg"] for g in cube["angle_groups"] if g["count"] > 1),
    }
    # At 648x486 a pixel spans four times the 5 MP rig's footprint. The scan limits are twice the 5 MP
    # targets (RMS 0.1, plane std 0.05, edge 0.2 mm, angle std 0.05 deg); the calibration limits are
    # the calibration node's tests' (the axis at 648x486; focal length and laser plane at 1296x972, doubled).
    limits = {
        "focal length error (%)": 0.2,
        "laser plane normal error (deg)": 0.1,
        "table axis direction error (deg)": 0.1,
        "table axis position error (mm)": 0.4,
        "scan RMS distance to the true surfaces (mm)": 0.2,
        "scan points beyond 0.5 mm of the true surfaces (%)": 1.0,
        "table top plane std (mm)": 0.1,
        "largest cube edge error (mm)": 0.4,
        "largest cube angle-group std (deg)": 0.1,
    }
    checks = {
        name: {"value": float(figures[name]), "limit": limit, "pass": bool(figures[name] <= limit)}
        for name, limit in limits.items()
    }
    checks["cube faces found"] = {
        "value": figures["cube faces found"],
        "limit": float(cube["faces_total"]),
        "pass": cube["faces_assigned"] == cube["faces_total"],
    }
    return {
        "points": int(len(points)),
        "figures": {k: float(v) for k, v in figures.items()},
        "checks": checks,
        "axis_residual_mm": float(axis_reply.residual_mm),
    }


def summary_text(summary: dict) -> str:
    lines = [
        "# lprf demo: the virtual LPRF, calibrated and scanned through the graph",
        "",
        f"{summary['points']} points; {summary['duration_s']:.0f} s in all. Errors against the simulator's "
        "ground truth.",
        "",
        "| figure | value | limit | result |",
        "|---|---|---|---|",
    ]
    for name, check in summary["checks"].items():
        lines.append(
            f"| {name} | {check['value']:.4f} | {check['limit']:g} | {'pass' if check['pass'] else '**FAIL**'} |"
        )
    return "\n".join(lines)


def register(sub):
    demo = sub.add_parser(
        "demo",
        help="the main job on the virtual LPRF, through the running node set",
        description=__doc__.split("\n\n")[0],
    )
    demo.add_argument("--out", default="out/demo", help="output folder (scan, calibration, reports, pictures)")
    demo.set_defaults(handler=run_demo)
