"""The reconstruction node: each LaserLine on /lprf/laser_line -> a PointCloud2 cut on /lprf/cloud
(sensor-data QoS, the image's stamp), in the camera optical frame, the table frame, or an output frame
(e.g. the robot's base) given by a static transform from the camera frame. The Scan action turns the table
(the table node's RotateTable) and accumulates the cuts into a full scan in the table frame: published on
/lprf/scan (transient-local) and saved as PLY + metadata JSON; SaveScan saves it again, or a partial one."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from lprf_interfaces.action import RotateTable, Scan
from lprf_interfaces.msg import LaserLine, TableState
from lprf_interfaces.srv import SaveScan
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.action import CancelResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2, PointField
from std_srvs.srv import SetBool

from lprf import names
from lprf.actions import (
    RESEND_FOR_S,
    ActionServerWatch,
    ReliableActionClient,
    ReliableActionServer,
    call_resending,
    repeats_end_on_failure,
    serve,
    unknown_goal,
    wait_for_future,
)
from lprf.errors import LprfError
from lprf.node_main import DISCOVERY_S, quiet_after_shutdown, run_node
from lprf.request_paths import RequestPaths
from lprf.ros_convert import seconds_from_stamp
from lprf_calibration.calibration_file import read_calibration

from .core import (
    CLOUD_DTYPE,
    Model,
    ReconstructionError,
    check_image_size,
    cloud_array,
    quaternion_matrix,
    to_table,
    triangulate,
)
from .scan import Filters, ScanCloud, check_continuous, step_angles
from .session import Cut, LineFeed, ScanAborted, ScanRecord, ScanSession, ScanSettings, recover_interrupted_scans

FRAMES = ("camera", "table", "custom")
# A scan looks this long for lprf's camera node before it takes the camera for another driver's, which may
# have no laser switch (seen in the graph, lprf's is awaited for DISCOVERY_S).
OTHER_CAMERA_AFTER_S = 5.0


def _range(description, lo, hi):
    return ParameterDescriptor(
        description=description, floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    )


class ReconstructionNode(Node):
    def __init__(self):
        super().__init__("lprf_reconstruction", namespace=names.DEFAULT_NAMESPACE)
        d = ParameterDescriptor
        self.declare_parameter(
            "calibration_file",
            "",
            d(
                description="lprf calibration YAML (laser plane; table axis for the table frame and scans); may be set "
                "while running (e.g. after calibrating); empty: lines are dropped until one is given"
            ),
        )
        self.declare_parameter("board_thickness_mm", 0.0, _range("board thickness in the axis step, mm", 0.0, 100.0))
        self.declare_parameter(
            "frame",
            "camera",
            d(
                description="camera, table or custom (output_frame_id with the "
                "transform output_translation / output_rotation)"
            ),
        )
        self.declare_parameter("output_frame_id", "base_link", d(description="custom frame: its name"))
        self.declare_parameter(
            "output_translation",
            [0.0, 0.0, 0.0],
            d(description="custom frame: the camera optical frame's origin in it, m"),
        )
        self.declare_parameter(
            "output_rotation",
            [0.0, 0.0, 0.0, 1.0],
            d(description="custom frame: the camera optical frame's orientation in it (x, y, z, w)"),
        )
        self.declare_parameter("scan.output_dir", "lprf_scans", d(description="where scans are saved by default"))
        self.paths = RequestPaths(
            self, lambda: [self.get_parameter("scan.output_dir").value], "scan.output_dir (output_path, save_scan)"
        )
        self.declare_parameter(
            "scan.settle_s", 0.3, _range("step scans: wait after each turn before the cut, s", 0.0, 60.0)
        )
        self.declare_parameter(
            "scan.laser_off",
            False,
            d(
                description="step scans: take only lines from which a laser-off image was subtracted (set the camera's "
                "laser_off_every): ambient light then does not bias the cuts"
            ),
        )
        self.declare_parameter("scan.line_timeout_s", 10.0, _range("longest wait for a laser line, s", 0.5, 600.0))
        self.declare_parameter(
            "scan.volume_radius_mm",
            0.0,
            _range("scans: keep points within this radius of the axis, mm; 0: no volume filter", 0.0, 10000.0),
        )
        self.declare_parameter(
            "scan.volume_height_mm",
            0.0,
            _range(
                "scans: keep points up to this height above the table top, mm (with volume_radius_mm)", 0.0, 10000.0
            ),
        )
        self.declare_parameter(
            "scan.remove_table_mm",
            0.0,
            _range("scans: drop points within this distance of the table top, mm; 0: keep them", 0.0, 1000.0),
        )
        self.declare_parameter(
            "scan.merge_mm",
            0.0,
            _range(
                "scans: merge the double coverage: a point seen again from the other half-turn within this distance "
                "is averaged into the first; 0: off",
                0.0,
                100.0,
            ),
        )
        value = self.get_parameter
        self.frame = value("frame").value
        if self.frame not in FRAMES:
            raise LprfError(f"frame '{self.frame}': use one of {', '.join(FRAMES)}")
        self.table_frame = names.frame_id(names.TABLE_FRAME, self.get_namespace())
        self.frame_id = {
            "camera": names.frame_id(names.CAMERA_OPTICAL_FRAME, self.get_namespace()),
            "table": self.table_frame,
        }.get(self.frame, value("output_frame_id").value)
        rotation, translation = value("output_rotation").value, value("output_translation").value
        if len(rotation) != 4 or np.linalg.norm(rotation) < 1e-9 or len(translation) != 3:
            raise LprfError("output_rotation needs a quaternion [x, y, z, w] and output_translation [x, y, z]")
        self.output = (quaternion_matrix(rotation), np.asarray(translation, float))
        self.model, self.calibration_path, self.calibration_data = None, "", None
        path = value("calibration_file").value
        if path:
            self._load_model(path, value("board_thickness_mm").value)
        else:
            self.get_logger().warn("no calibration_file yet: lines are dropped and scans refused until it is set")
        self.add_on_set_parameters_callback(self._on_parameters)

        self.feed = LineFeed()  # the table states and lines, for angle matching and the scans' waits
        self.scan: ScanRecord | None = None  # the running or last scan
        self._scan_running = False
        self._scan_start_lock = threading.Lock()

        self.cloud_pub = self.create_publisher(PointCloud2, names.CLOUD, qos_profile_sensor_data)
        latched = QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
        )
        self.scan_pub = self.create_publisher(PointCloud2, names.SCAN_CLOUD, latched)
        # The stream (lines and table states in, clouds out) runs at the frame rate on a node of its own,
        # spun by a single-threaded executor in a thread of its own: rclpy's multi-threaded executor, which
        # the scan action and the services need, costs several times more per message (measured: 300
        # lines/s gave 100 clouds/s through it).
        self.stream = rclpy.create_node(
            "lprf_reconstruction_stream",
            namespace=self.get_namespace(),
            context=self.context,
            start_parameter_services=False,
        )
        self.stream.create_subscription(LaserLine, names.LASER_LINE, self._on_line, 50)
        self.stream.create_subscription(TableState, names.TABLE_STATE, self._on_state, 50)
        self._stream_executor = SingleThreadedExecutor(context=self.context)
        self._stream_executor.add_node(self.stream)
        self._stream_thread = threading.Thread(target=self._spin_stream, name="reconstruction-stream", daemon=True)
        self._stream_thread.start()
        clients = ReentrantCallbackGroup()
        self.rotate = ReliableActionClient(self, RotateTable, names.TABLE_ROTATE, callback_group=clients)
        self.set_laser = self.create_client(SetBool, names.CAMERA_SET_LASER, callback_group=clients)
        # Reentrant: a second goal runs at once and is refused with the reason, instead of queueing silently.
        ReliableActionServer(
            self,
            Scan,
            names.SCAN,
            self._execute_scan,
            callback_group=ReentrantCallbackGroup(),
            cancel_callback=lambda _: CancelResponse.ACCEPT,
        )
        serve(self, SaveScan, names.SAVE_SCAN, self._save_scan, callback_group=clients)
        self._recover_interrupted_scans()

    def _spin_stream(self):
        try:
            with quiet_after_shutdown(self.context):  # a cloud published as SIGINT/SIGTERM shut it down
                self._stream_executor.spin()
        except ExternalShutdownException:
            pass

    def destroy_node(self):
        # rclpy's shutdown() does not wait for a running callback: the join does, before anything is destroyed.
        self._stream_executor.shutdown()
        self._stream_thread.join(5.0)
        self.stream.destroy_node()
        return super().destroy_node()

    # ---- configuration ----------------------------------------------------------------------------
    def _load_model(self, path, board_thickness_mm):
        calibration = read_calibration(path, need=("laser_plane",) + (("table_axis",) if self.frame == "table" else ()))
        self.model = Model.from_calibration(calibration, board_thickness_mm)
        self.calibration_path, self.calibration_data = str(Path(path).resolve()), calibration.lprf
        self.get_logger().info(f"calibration {path}" + ("" if self.model.has_table else " (no table axis)"))
        for warning in calibration.warnings:
            self.get_logger().warn(f"the calibration says {warning}")

    def _on_parameters(self, params):
        changed = {p.name: p.value for p in params}
        static = {"frame", "output_frame_id", "output_translation", "output_rotation"} & set(changed)
        if static:
            return SetParametersResult(successful=False, reason=f"{', '.join(sorted(static))}: set at start only")
        if self._scan_running and ({"calibration_file", "board_thickness_mm"} & set(changed)):
            return SetParametersResult(successful=False, reason="a scan is running; change the calibration after it")
        if "calibration_file" in changed or "board_thickness_mm" in changed:
            path = changed.get("calibration_file", self.get_parameter("calibration_file").value)
            thickness = changed.get("board_thickness_mm", self.get_parameter("board_thickness_mm").value)
            try:
                if path:
                    self._load_model(path, thickness)
                else:
                    self.model = None
            except LprfError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _filters(self) -> Filters:
        mm = lambda name: self.get_parameter(f"scan.{name}").value / 1000.0  # noqa: E731
        radius, height, table = mm("volume_radius_mm"), mm("volume_height_mm"), mm("remove_table_mm")
        if radius > 0 and height <= 0:
            raise ReconstructionError("scan.volume_radius_mm is set but scan.volume_height_mm is 0: give both")
        return Filters(radius or None, height if radius else None, table or None)

    # ---- live cuts --------------------------------------------------------------------------------
    def _on_state(self, msg):
        self.feed.add_state(seconds_from_stamp(msg.header.stamp), msg.angle)

    def _on_line(self, msg):
        stamp = seconds_from_stamp(msg.header.stamp)
        try:
            model = self.model
            if model is None:
                raise ReconstructionError("no calibration: set the calibration_file parameter")
            check_image_size(model, msg.image_width, msg.image_height)
            camera_points = triangulate(model, np.asarray(msg.u), np.asarray(msg.v), msg.undistorted)
            intensity = np.asarray(msg.peak_intensity, np.float32)
            self.feed.add_cut(Cut(stamp, camera_points, intensity, msg.laser_off_subtracted), msg.frame_sequence)
            angle = self.feed.line_angle(stamp, msg.table_angle if msg.table_angle_valid else None)
            points = camera_points
            if self.frame == "table":
                if angle is None:
                    raise ReconstructionError(
                        "no table angle for this line (neither in the LaserLine nor from "
                        f"{self.resolve_topic_name(names.TABLE_STATE)} at its stamp)"
                    )
                points = to_table(model, points, angle)
            elif self.frame == "custom":
                rotation, translation = self.output
                points = points @ rotation.T + translation
        except ReconstructionError as exc:
            self.get_logger().warn(f"line dropped: {exc}", throttle_duration_sec=5.0)
            return
        ok = np.all(np.isfinite(points), axis=1)
        records = cloud_array(points[ok], intensity[ok], np.nan if angle is None else angle)
        self.cloud_pub.publish(cloud_msg(records, msg.header.stamp, self.frame_id))

    # ---- scans ------------------------------------------------------------------------------------
    def _execute_scan(self, handle):
        goal, result = handle.request, Scan.Result()
        with self._scan_start_lock:
            try:
                model, filters, output_path = self._check_scan_goal(goal)
            except (ReconstructionError, LprfError) as exc:
                result.message = str(exc)
                self.get_logger().warn(f"scan refused: {exc}")
                handle.abort()
                return result
            self._scan_running = True
        try:
            end = self._run_scan(handle, goal, model, filters, output_path, result)
        finally:
            self._scan_running = False
        end()  # the goal's end is told once the next scan may start: a client may start it at once
        return result

    def _run_scan(self, handle, goal, model, filters, output_path, result):
        """Runs the scan and saves it (at `output_path`, resolved; empty: the default path), filling `result`;
        returns the handle's method that ends the goal (succeed, canceled or abort)."""
        settings = {
            "mode": "step" if goal.mode == Scan.Goal.STEP else "continuous",
            "start_deg": math.degrees(goal.start_angle),
            "end_deg": math.degrees(goal.end_angle),
            "step_deg": math.degrees(goal.step),
            "speed_deg_s": math.degrees(goal.speed),
            "merge_mm": self.get_parameter("scan.merge_mm").value,
            **filters.describe(),
            "calibration": self.calibration_path,
            "calibration_data": self.calibration_data,
            "board_thickness_mm": self.get_parameter("board_thickness_mm").value,
        }
        try:
            record = ScanRecord(ScanCloud(self.table_frame), settings, settings["merge_mm"], self._output_dir())
            session = ScanSession(
                model,
                filters,
                record,
                ScanSettings(
                    self._output_dir(),
                    self.get_parameter("scan.settle_s").value,
                    self.get_parameter("scan.line_timeout_s").value,
                    self.get_parameter("scan.laser_off").value,
                ),
                self.feed,
                lambda angle, speed=0.0, on_angle=None: self._turn(handle, angle, speed, on_angle),
                self._switch_laser_on,
                lambda: self.get_clock().now().nanoseconds * 1e-9,
                lambda: handle.is_cancel_requested,
                lambda text: self.get_logger().warn(text),
                output_path,
            )
        except (LprfError, OSError) as exc:  # the journal cannot be opened: nothing has moved yet
            result.message = f"scan refused: its journal cannot be written in {self._output_dir()} ({exc})"
            self.get_logger().warn(result.message)
            return handle.abort
        record.turning = True  # before it is the last scan: a SaveScan then saves it as partial
        self.scan = record  # the last scan from now on (a refused one leaves the one before)
        progress = Progress(handle, record.cloud, goal.start_angle, goal.end_angle)
        try:
            if goal.mode == Scan.Goal.STEP:
                angles = step_angles(goal.start_angle, goal.end_angle, goal.step)
                message = session.run("step", angles, progress)
            else:
                message = session.run("continuous", (goal.start_angle, goal.end_angle), progress, goal.speed)
        finally:
            record.turning = False  # a SaveScan from now on saves the scan whole
        partial = record.partial
        outcome = "succeeded" if not partial else "canceled" if handle.is_cancel_requested else "aborted"
        result.cut_count, result.partial = record.cloud.cuts, partial
        if record.interruptions:
            message = "; ".join(filter(None, [message, "interrupted: " + "; ".join(record.interruptions)]))
        try:
            # Checked again when it is written: the folders may have changed in the minutes of a scan.
            target = self._ply_path(output_path, "output_path") if output_path else ""
            path, records, merged = session.finish(target)
            self.scan_pub.publish(cloud_msg(records, self.get_clock().now().to_msg(), self.table_frame))
            result.path, result.point_count = str(path), len(records)
            result.message = (f"{message}; " if message else "") + (
                f"{'partial scan' if partial else 'scan'}: {record.cloud.cuts} cuts, {len(records)} points "
                f"({merged} merged), saved to {path}"
            )
            result.success = outcome == "succeeded"
        except (LprfError, OSError) as exc:
            result.message = (
                (f"{message}; " if message else "") + f"the scan could not be saved ({exc}); it is kept: "
                f"call {self.resolve_service_name(names.SAVE_SCAN)} with another path"
            )
            outcome = "aborted"
        self.get_logger().info(result.message)
        return {"succeeded": handle.succeed, "canceled": handle.canceled, "aborted": handle.abort}[outcome]

    def _check_scan_goal(self, goal):
        if self._scan_running:
            raise ReconstructionError("a scan is already running; cancel it or wait for it")
        model = self.model
        if model is None:
            raise ReconstructionError(
                "no calibration: set the reconstruction node's calibration_file parameter to a "
                "calibration with laser plane and table axis (lprf calibrate all)"
            )
        if not model.has_table:
            raise ReconstructionError(
                f"{self.calibration_path} has no table axis: run the table step "
                f"({self.resolve_service_name(names.CALIBRATE_TABLE_AXIS)}) before scanning"
            )
        if goal.mode == Scan.Goal.STEP:
            step_angles(goal.start_angle, goal.end_angle, goal.step)
        elif goal.mode == Scan.Goal.CONTINUOUS:
            check_continuous(goal.start_angle, goal.end_angle, goal.speed)
        else:
            raise ReconstructionError(f"mode {goal.mode}: use STEP (0) or CONTINUOUS (1)")
        output_path = self._ply_path(goal.output_path, "output_path") if goal.output_path else ""
        filters = self._filters()
        if not self.rotate.wait_for_server(timeout_sec=DISCOVERY_S):
            raise ReconstructionError(
                f"the table node's {self.resolve_topic_name(names.TABLE_ROTATE)} action is not "
                "available; start lprf_table"
            )
        return model, filters, output_path

    def _switch_laser_on(self):
        """The camera node's laser switch (a calibration capture may have left it off). Another camera
        driver may have none. On a loaded machine lprf's camera node and its service are seen late: the
        switch is awaited for DISCOVERY_S, unless no lprf camera node has been seen in this namespace after
        OTHER_CAMERA_AFTER_S; lprf's camera seen without its switch by then ends the scan."""
        start = time.monotonic()
        camera_seen = False
        here = (names.CAMERA_NODE, self.get_namespace())
        while not self.set_laser.wait_for_service(timeout_sec=0.1):
            waited = time.monotonic() - start
            camera_seen = camera_seen or here in self.get_node_names_and_namespaces()
            if not camera_seen and waited > OTHER_CAMERA_AFTER_S:
                return  # another camera driver: no switch to call
            if waited > DISCOVERY_S:
                raise ScanAborted(
                    f"lprf's camera node runs, but its laser switch ({self.set_laser.srv_name}) did not appear "
                    f"within {DISCOVERY_S:g} s; is the camera node overloaded or stuck?"
                )
        reply = call_resending(self.set_laser, SetBool.Request(data=True), 10.0)
        if reply is None:
            raise ScanAborted(f"no answer from the laser switch ({self.set_laser.srv_name}) within 10 s")
        if not reply.success:
            raise ScanAborted(f"the laser could not be switched on: {reply.message}")

    def _wait(self, future, timeout, what, handle=None, server=None):
        """A future's result; with a scan's handle, a cancel request ends the wait early; with an
        ActionServerWatch, so does the goal's server being replaced (its answer will never come)."""

        def abort():
            if handle is not None and handle.is_cancel_requested:
                return "cancelled"
            if server is not None and server.replaced():
                return f"{what} node stopped during the turn (restarted?); its motion is unknown"
            return None

        return wait_for_future(future, timeout, what, abort=abort, error=ScanAborted)

    def _turn(self, handle, angle, speed=0.0, on_angle=None, timeout=600.0):
        """Turns the table to `angle` (rad, absolute); returns the encoder's final angle; `on_angle` hears
        the angles of the table's feedback. A cancel stops the table; a table fault aborts the scan with
        the table's reason."""
        goal = RotateTable.Goal(mode=RotateTable.Goal.ABSOLUTE, angle=float(angle), speed=float(speed))
        server = ActionServerWatch(self, names.TABLE_ROTATE)
        feedback = None if on_angle is None else lambda message: on_angle(message.feedback.angle)
        with repeats_end_on_failure(self.rotate.send_goal_async(goal, feedback_callback=feedback)) as answer:
            table = self._wait(answer, RESEND_FOR_S, "the table", handle, server)
        if not table.accepted:
            raise ScanAborted(f"the table refused to turn to {math.degrees(angle):.2f} deg")
        future = table.get_result_async()
        try:
            outcome = self._wait(future, timeout, "the table", handle, server)
        except ScanAborted:
            if handle.is_cancel_requested:
                self._wait(table.cancel_goal_async(), 10.0, "the table's cancel")
            raise
        if unknown_goal(outcome):
            raise ScanAborted(
                f"the table does not hold the goal to turn to {math.degrees(angle):.2f} deg (it refused it)"
            )
        if not outcome.result.success:
            raise ScanAborted(
                f"the table failed at {math.degrees(outcome.result.final_angle):.2f} deg: {outcome.result.message}"
            )
        return outcome.result.final_angle

    def _ply_path(self, text: str, what: str) -> str:
        """A request's scan path as it will be written: within the allowed roots and, symlinks followed, a PLY
        (a link named .ply must not lead the write onto another kind of file)."""
        if not text.endswith(".ply"):
            raise ReconstructionError(f"{what} '{text}' must end in .ply")
        path = self.paths.check(text, what)
        if not path.name.endswith(".ply"):
            raise ReconstructionError(f"{what} '{text}' leads to {path}, not a .ply file: give the PLY's own path")
        return str(path)

    def _output_dir(self) -> Path:
        return Path(self.get_parameter("scan.output_dir").value)

    def _recover_interrupted_scans(self):
        """Journals left by a killed node: saved as interrupted, partial scans; the last becomes the last scan."""
        recoveries = recover_interrupted_scans(
            self._output_dir(),
            self.get_parameter("scan.merge_mm").value,
            lambda text: self.paths.check(text, "the interrupted scan's output_path"),
        )
        for recovery in recoveries:
            self.scan = recovery.record or self.scan
            if recovery.error is not None:
                self.get_logger().error(f"could not recover the interrupted scan {recovery.journal}: {recovery.error}")
            else:
                self.get_logger().warn(
                    f"recovered an interrupted scan: {recovery.record.cloud.cuts} cuts saved to {recovery.path}"
                    + (f", beside its journal: {recovery.refused}" if recovery.refused else "")
                )

    def _save_scan(self, request, response):
        if self.scan is None:
            response.message = f"there is no scan yet: run the {self.resolve_topic_name(names.SCAN)} action first"
            return response
        partial = self.scan.partial or self.scan.turning
        try:
            target = self._ply_path(request.path, "path") if request.path else ""
            path, records, _ = self.scan.write(target, partial)
        except (LprfError, OSError) as exc:
            response.message = f"could not save to {request.path or 'the output folder'}: {exc}"
            return response
        response.success, response.path, response.point_count, response.partial = True, str(path), len(records), partial
        response.message = f"saved {len(records)} points to {path}" + (" (partial scan)" if partial else "")
        return response


class Progress:
    """Scan feedback: percent of the angle range, cuts, points, the ETA from the rate so far."""

    def __init__(self, handle, cloud, start, end):
        self.handle, self.cloud, self.start, self.end = handle, cloud, start, end
        self.angle, self.began = start, time.monotonic()

    def report(self, angle, publish=True):
        self.angle = angle
        if not publish:
            return
        fraction = min(max((angle - self.start) / (self.end - self.start), 0.0), 1.0)
        elapsed = time.monotonic() - self.began
        eta = elapsed * (1 - fraction) / fraction if fraction > 1e-6 else 0.0
        self.handle.publish_feedback(
            Scan.Feedback(
                percent=100.0 * fraction, cuts=self.cloud.cuts, points=self.cloud.points, eta_s=eta, angle=float(angle)
            )
        )


def cloud_msg(records: np.ndarray, stamp, frame_id: str) -> PointCloud2:
    msg = PointCloud2(
        height=1,
        width=len(records),
        is_bigendian=False,
        is_dense=True,
        point_step=CLOUD_DTYPE.itemsize,
        row_step=CLOUD_DTYPE.itemsize * len(records),
    )
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.fields = [
        PointField(name=name, offset=CLOUD_DTYPE.fields[name][1], datatype=PointField.FLOAT32, count=1)
        for name in CLOUD_DTYPE.names
    ]
    msg.data = records.tobytes()
    return msg


def main(args=None):
    return run_node(ReconstructionNode, "lprf_reconstruction", threads=4, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
