"""The calibration node: services that run the three calibration steps on a folder of frames or on the
frames collected from the camera node, keep the result, publish it as parameters and save / load it.

Collection: `/lprf/calibration/collect_{camera,laser,table}` (std_srvs/Trigger) call the camera node's
Capture (a laser-off/on pair for the laser step; the table angle for the table step) and store the frame
in `session_dir/<step>/` with a manifest, so a collected session is an ordinary folder that `lprf calibrate`
reads too. Each camera frame's reply tells the board coverage (x, y, size, skew) so far. The table step can
turn the table itself (RotateTable) through `capture_angles_deg`. New camera models go to the camera node
by its set_camera_info service.

Frames also come by topic: each CalibrationFrame on `/lprf/calibration/frame` (a bag replay, a remote
capture tool) is stored like a captured one, and every stored frame, whatever its source, is published on
`/lprf/calibration/collected`, so recording that topic records the session (bags/sim_calibration)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from lprf_interfaces.action import RotateTable
from lprf_interfaces.msg import CalibrationFrame
from lprf_interfaces.srv import (
    CalibrateCamera,
    CalibrateLaserPlane,
    CalibrateTableAxis,
    Capture,
    LoadCalibration,
    SaveCalibration,
)
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.srv import SetCameraInfo
from std_srvs.srv import Trigger

from lprf import names
from lprf.actions import (
    RESEND_FOR_S,
    ReliableActionClient,
    call_from_callback,
    repeats_end_on_failure,
    serve,
    unknown_goal,
    wait_for_future,
)
from lprf.errors import LprfError
from lprf.manifest import MANIFEST_NAME, Manifest, ManifestFrame, read_manifest
from lprf.node_main import DISCOVERY_S, run_node
from lprf.request_paths import RequestPaths
from lprf.ros_convert import image_array

from . import board_views, camera_step, laser_plane, refine, table_step
from .board import Board, find_corners
from .calibration_file import Calibration, read_calibration
from .messages import board_message, board_of_message

STEP_FOLDERS = ("camera", "laser", "table")
CALIBRATION_ENCODINGS = ("mono8", "rgb8", "bgr8")
SETTLE_ATTEMPTS = 5
SETTLED_DEG = 0.05  # a captured frame's table angle within this of where the table stopped


class CalibrationNode(Node):
    def __init__(self):
        super().__init__("lprf_calibration", namespace=names.DEFAULT_NAMESPACE)
        d = ParameterDescriptor
        self.declare_parameter("board_cols", 8, d(description="board squares along x (not inner corners)"))
        self.declare_parameter("board_rows", 7, d(description="board squares along y"))
        self.declare_parameter("square_mm", 35.0, d(description="board square size, mm"))
        self.declare_parameter("pattern", "chessboard", d(description="chessboard or charuco"))
        self.declare_parameter("marker_mm", 0.0, d(description="ChArUco marker side, mm"))
        self.declare_parameter("dictionary", "DICT_5X5_100", d(description="ChArUco ArUco dictionary"))
        self.declare_parameter("session_dir", "lprf_calibration_session", d(description="where collected frames go"))
        self.declare_parameter("calibration_file", "", d(description="calibration YAML to load at start; empty: none"))
        self.declare_parameter(
            "joint_refinement",
            True,
            d(
                description="after the table-axis step, refine intrinsics, poses, plane and axis together when "
                "this node ran the camera and laser steps in this session"
            ),
        )
        for name in (
            "result.fx",
            "result.fy",
            "result.cx",
            "result.cy",
            "result.rms_px",
            "result.laser_plane_fit_rms_mm",
            "result.axis_residual_mm",
        ):
            self.declare_parameter(name, 0.0, d(description="calibration result (set by the node; changes refused)"))
        for name in ("result.laser_plane", "result.axis_point", "result.axis_direction"):
            self.declare_parameter(name, [0.0], d(description="calibration result (set by the node; changes refused)"))
        self.calibration: Calibration | None = None
        self.step_results = {}  # this session's step-wise results, for the joint refinement
        self.camera_coverage = camera_step.CameraCoverage()
        # rclpy refuses read-only parameters even to their own node, so results are guarded by a callback instead.
        self._publishing_results = False
        self.add_on_set_parameters_callback(self._guard_results)
        self.paths = RequestPaths(
            self, lambda: [self.get_parameter("session_dir").value], "session_dir (source_dir, save, load)"
        )
        path = self.get_parameter("calibration_file").value
        if path:
            self._apply(read_calibration(path))
        work = MutuallyExclusiveCallbackGroup()  # one calibration at a time
        clients = ReentrantCallbackGroup()
        self.capture = self.create_client(Capture, names.CAMERA_CAPTURE, callback_group=clients)
        self.set_camera_info = self.create_client(SetCameraInfo, names.CAMERA_SET_CAMERA_INFO, callback_group=clients)
        self.rotate = ReliableActionClient(self, RotateTable, names.TABLE_ROTATE, callback_group=clients)
        serve(self, CalibrateCamera, names.CALIBRATE_CAMERA, self._camera, callback_group=work)
        serve(self, CalibrateLaserPlane, names.CALIBRATE_LASER_PLANE, self._laser, callback_group=work)
        serve(self, CalibrateTableAxis, names.CALIBRATE_TABLE_AXIS, self._table, callback_group=work)
        serve(self, SaveCalibration, names.SAVE_CALIBRATION, self._save, callback_group=work)
        serve(self, LoadCalibration, names.LOAD_CALIBRATION, self._load, callback_group=work)
        # Keep all: a frame waits while a calibration or an earlier frame's board search runs, and none is dropped.
        every = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        # Its subscribers matched are logged: a recorder knows its first frame will reach it (a test awaits it).
        self.collected_pub = self.create_publisher(
            CalibrationFrame,
            names.CALIBRATION_COLLECTED,
            every,
            event_callbacks=PublisherEventCallbacks(matched=self._on_collected_matched),
        )
        self.create_subscription(CalibrationFrame, names.CALIBRATION_FRAME, self._on_frame, every, callback_group=work)
        for step in STEP_FOLDERS:
            serve(
                self,
                Trigger,
                names.collect_service(step),
                lambda req, res, step=step: self._collect(step, res),
                callback_group=work,
            )

    # ---- helpers --------------------------------------------------------------------------------------
    def _on_collected_matched(self, status):
        self.get_logger().info(f"{self.collected_pub.topic_name}: {status.current_count} subscriber(s) matched")

    def _board(self, request, folder: Path) -> Board | None:
        """The request's board where it names one (0 values: the node's parameters); else the folder
        manifest's board (None); else the node's parameters."""
        explicit = request.pattern or request.board_cols or request.board_rows or request.square_mm
        if not explicit and (folder / MANIFEST_NAME).is_file() and read_manifest(folder).board:
            return None
        return self._parameter_board(request)

    def _parameter_board(self, request=None) -> Board:
        def pick(field, default=0):
            return getattr(request, field, default) or self.get_parameter(field).value

        return Board(
            int(pick("board_cols")),
            int(pick("board_rows")),
            float(pick("square_mm")),
            pick("pattern", ""),
            self.get_parameter("marker_mm").value,
            self.get_parameter("dictionary").value,
        )

    def _folder(self, request, step) -> Path:
        if request.source_dir:
            return self.paths.check(request.source_dir, "source_dir")
        return Path(self.get_parameter("session_dir").value) / step

    def _views(self, request, folder: Path, calibration: Calibration, need_angles=False):
        """The frames of a laser or table step, of the size the camera was calibrated at."""
        views = board_views.load_views(folder, self._board(request, folder), need_angles=need_angles)
        board_views.check_image_size(views, calibration.camera.size)
        return views

    def _need_camera(self):
        if self.calibration is None:
            raise LprfError(
                f"no camera calibration yet: call {self.resolve_service_name(names.CALIBRATE_CAMERA)} or "
                f"{self.resolve_service_name(names.LOAD_CALIBRATION)} first"
            )
        return self.calibration

    def _guard_results(self, params):
        if not self._publishing_results and any(p.name.startswith("result.") for p in params):
            return SetParametersResult(
                successful=False,
                reason="result.* parameters are set by the calibration; "
                f"call a calibrate service or {self.resolve_service_name(names.LOAD_CALIBRATION)}",
            )
        return SetParametersResult(successful=True)

    def _push_camera_info(self) -> str:
        """Sends the camera model to the running camera node, so its CameraInfo carries it from now on."""
        reply, reason = call_from_callback(
            self.set_camera_info,
            SetCameraInfo.Request(camera_info=self.calibration.camera.to_camera_info(Time())),
            10.0,
            quick=True,
        )
        if reply is None or not reply.success:
            return f"CameraInfo NOT updated: {reason or reply.status_message}"
        return "CameraInfo of the camera node updated"

    def _apply(self, calibration: Calibration):
        self.calibration = calibration
        k = calibration.camera_matrix
        values = {
            "result.fx": k[0, 0],
            "result.fy": k[1, 1],
            "result.cx": k[0, 2],
            "result.cy": k[1, 2],
            "result.rms_px": float(calibration.lprf.get("camera", {}).get("rms_reprojection_px", 0.0)),
        }
        if calibration.laser_plane:
            n, dist = calibration.laser_plane
            values["result.laser_plane"] = [*n.tolist(), dist]
            values["result.laser_plane_fit_rms_mm"] = float(calibration.lprf["laser_plane"].get("fit_rms_mm", 0.0))
        if calibration.table_axis:
            p, a = calibration.table_axis
            values["result.axis_point"], values["result.axis_direction"] = p.tolist(), a.tolist()
            values["result.axis_residual_mm"] = float(calibration.lprf["table_axis"].get("residual_mm", 0.0))
        self._publishing_results = True
        try:
            results = self.set_parameters(
                [
                    Parameter(name, value=[float(x) for x in v] if isinstance(v, list) else float(v))
                    for name, v in values.items()
                ]
            )
        finally:
            self._publishing_results = False
        failed = [r.reason for r in results if not r.successful]
        if failed:
            self.get_logger().error("could not publish the results as parameters: " + "; ".join(failed))

    # ---- services ---------------------------------------------------------------------------------------
    def _camera(self, request, response):
        try:
            folder = self._folder(request, "camera")
            result = camera_step.calibrate_camera(board_views.load_views(folder, self._board(request, folder)))
        except (LprfError, OSError) as exc:  # OSError: an unreadable folder or file
            response.success, response.message = False, str(exc)
            return response
        calibration = Calibration(result.camera_model())
        if self.calibration is not None:
            # The plane, the axis and their joint refinement belong to the camera model replaced here.
            calibration.lprf = {
                k: v
                for k, v in self.calibration.lprf.items()
                if k not in ("laser_plane", "table_axis", "joint_refinement")
            }
        calibration.update("camera", camera_step.camera_section(result))
        calibration.update("calibrated_region", result.region)
        self.step_results = {"camera": result}
        self._apply(calibration)
        response.success, response.message = True, camera_step.camera_summary(result) + "\n" + self._push_camera_info()
        response.camera_info = calibration.camera.to_camera_info(Time())
        response.rms_reprojection_px = result.rms_px
        response.per_image_error_px = list(result.per_image_px.values())
        response.images_used = list(result.per_image_px)
        response.images_skipped = result.skipped + list(result.left_out)  # no board, or fitting far worse
        response.warnings = result.warnings
        response.coverage = list(result.coverage)
        return response

    def _laser(self, request, response):
        try:
            calibration = self._need_camera()
            views = self._views(request, self._folder(request, "laser"), calibration)
            result = laser_plane.calibrate_laser_plane(
                views, calibration.camera_matrix, calibration.distortion, intrinsic_cov=calibration.intrinsic_cov
            )
        except (LprfError, OSError) as exc:
            response.success, response.message = False, str(exc)
            return response
        calibration.update("laser_plane", laser_plane.laser_section(result))
        self.step_results["laser"] = result
        self._apply(calibration)
        response.success, response.message = True, laser_plane.laser_summary(result)
        response.plane = [*result.normal.tolist(), result.d]
        response.fit_rms_mm, response.normal_std_deg = result.fit_rms_mm, result.normal_std_deg
        response.distance_std_mm, response.poses_used = result.distance_std_mm, len(result.pose_points)
        response.warnings = result.warnings + self._superseded(calibration)
        return response

    def _table(self, request, response):
        try:
            calibration = self._need_camera()
            folder = (
                self._collect_at_angles(list(request.capture_angles_deg))
                if len(request.capture_angles_deg)
                else self._folder(request, "table")
            )
            views = self._views(request, folder, calibration, need_angles=True)
            result = table_step.calibrate_table_axis(
                views, calibration.camera_matrix, calibration.distortion, calibration.intrinsic_cov
            )
        except (LprfError, OSError) as exc:
            response.success, response.message = False, str(exc)
            return response
        calibration.update("table_axis", table_step.table_section(result))
        response.message = table_step.table_summary(result)
        point, direction, refined = result.point, result.direction, False
        camera, laser = self.step_results.get("camera"), self.step_results.get("laser")
        if self.get_parameter("joint_refinement").value and camera and laser:
            try:
                joint = refine.refine(camera, laser, result)
            except refine.InconsistentCalibration as exc:  # the CLI refuses this too
                response.success, response.message = False, str(exc)
                return response
            except LprfError as exc:
                response.warnings = [f"joint refinement skipped: {exc}"]
            else:
                refine.apply_joint(calibration, joint)
                if joint.kept == "joint":
                    point, direction, refined = joint.axis_point, joint.axis_direction, True
                response.message += "\n" + refine.joint_summary(joint)
                response.warnings = joint.warnings
        self._apply(calibration)
        if refined:  # the camera model changed
            response.message += "\n" + self._push_camera_info()
        response.success = True
        response.axis_point.x, response.axis_point.y, response.axis_point.z = point.tolist()
        response.axis_direction.x, response.axis_direction.y, response.axis_direction.z = direction.tolist()
        response.residual_mm = result.residual_mm
        response.commanded_angles_deg = result.commanded_deg.tolist()
        response.recovered_angles_deg = result.recovered_deg.tolist()
        response.warnings = list(response.warnings) + result.warnings + self._superseded(calibration)
        return response

    @staticmethod
    def _superseded(calibration) -> list:
        return [f"the joint refinement: {calibration.superseded}"] if calibration.superseded else []

    def _save(self, request, response):
        try:
            if not request.path:
                raise LprfError("give the path of the YAML file to write")
            path = self.paths.check(request.path, "path")  # before the state: the request is wrong either way
            self._need_camera().write(path)
        except (LprfError, OSError) as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success, response.path, response.message = True, str(path), f"wrote {path}"
        return response

    def _load(self, request, response):
        try:
            self._apply(read_calibration(self.paths.check(request.path, "path")))
            self.step_results = {}  # a loaded calibration's views are not this session's
        except (LprfError, OSError) as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success, response.message = True, f"loaded {request.path}; {self._push_camera_info()}"
        return response

    def _collect_at_angles(self, angles_deg) -> Path:
        """Turns the table to each angle (RotateTable) and captures a laser-off frame there, into a new
        session folder (earlier collections are kept)."""
        import datetime

        if len(angles_deg) < 3:
            raise LprfError(
                f"capture_angles_deg has {len(angles_deg)} angle(s); give at least 3 (better 8+), spread "
                "over 90 degrees or more"
            )
        if not self.rotate.wait_for_server(timeout_sec=DISCOVERY_S):
            raise LprfError(
                f"the table node's {self.resolve_topic_name(names.TABLE_ROTATE)} action is not available; "
                "start lprf_table"
            )
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S")
        folder = Path(self.get_parameter("session_dir").value) / f"table_{stamp}"
        for angle in angles_deg:
            goal = RotateTable.Goal(mode=RotateTable.Goal.ABSOLUTE, angle=float(np.radians(angle)))
            with repeats_end_on_failure(self.rotate.send_goal_async(goal)) as answer:
                handle = wait_for_future(answer, RESEND_FOR_S, f"the table (a goal to turn to {angle:g} deg)")
            if not handle.accepted:
                raise LprfError(f"the table refused to turn to {angle:g} deg")
            outcome = wait_for_future(handle.get_result_async(), 120.0, f"the table (turning to {angle:g} deg)")
            if unknown_goal(outcome):
                raise LprfError(f"the table does not hold the goal to turn to {angle:g} deg (it refused it)")
            if not outcome.result.success:
                raise LprfError(f"turning the table to {angle:g} deg failed: {outcome.result.message}")
            self._store("table", self._capture_at_rest(angle, outcome.result.final_angle), folder)
        return folder

    def _capture_at_rest(self, angle, final_angle):
        """A laser-off frame taken with the table at its final angle: a frame begun while the table still
        moved (or before the camera heard it stop) carries another angle and is taken again, as is a missed one."""
        problem = ""
        for _ in range(SETTLE_ATTEMPTS):  # a missed frame or one begun before the table stopped is taken again
            reply, reason = call_from_callback(self.capture, Capture.Request(laser=Capture.Request.LASER_OFF), 30.0)
            if reply is None or not reply.success or not reply.table_angle_valid:
                problem = reason or reply.message or "the frame has no table angle (is the table node running?)"
            elif abs(np.degrees(np.angle(np.exp(1j * (reply.table_angle - final_angle))))) > SETTLED_DEG:
                problem = f"the frames showed the table at {np.degrees(reply.table_angle):.2f} deg, not at rest"
            else:
                return reply
        raise LprfError(f"capture at {angle:g} deg failed {SETTLE_ATTEMPTS} times: {problem}")

    def _collect(self, step, response):
        """One frame from the camera node into session_dir/<step>/."""
        request = Capture.Request(
            laser=Capture.Request.LASER_OFF_ON_PAIR if step == "laser" else Capture.Request.LASER_OFF
        )
        reply, reason = call_from_callback(self.capture, request, 30.0)
        if reply is None or not reply.success:
            response.success, response.message = False, f"capture failed: {reason or reply.message}"
            return response
        if step == "table" and not reply.table_angle_valid:
            response.success, response.message = False, "the table angle is unknown (is the table node running?)"
            return response
        try:
            response.message = self._store(step, reply)
        except (LprfError, ValueError) as exc:  # ValueError: a malformed image from the camera
            response.success, response.message = False, str(exc)
            return response
        response.success = True
        return response

    def _on_frame(self, msg):
        """A frame given by topic, stored in session_dir/<step>/ like a captured one."""
        problem = ""
        if msg.step not in STEP_FOLDERS:
            problem = f"step {msg.step!r} is none of {', '.join(STEP_FOLDERS)}"
        elif msg.step == "laser" and not msg.laser_off_image.data:
            problem = "a laser frame needs its laser-off frame (laser_off_image)"
        elif msg.step == "table" and not msg.table_angle_valid:
            problem = "a table frame needs its table angle (table_angle_valid)"
        if not problem:
            try:
                self.get_logger().info(self._store(msg.step, msg, board=board_of_message(msg.board)))
                return
            except (LprfError, ValueError) as exc:  # ValueError: a malformed image
                problem = str(exc)
        self.get_logger().error(
            f"calibration frame on {self.resolve_topic_name(names.CALIBRATION_FRAME)} not stored: {problem}"
        )

    def _store(self, step, reply, folder: Path | None = None, board: Board | None = None) -> str:
        """Stores a Capture reply or a CalibrationFrame (the same fields) and publishes it as collected. The
        folder's frames show one board: the first frame's own `board` (a CalibrationFrame's), else the
        node's parameters; a frame that shows another (a capture: the parameters name another) is refused."""
        from lprf.fileio import write_png

        encodings = [reply.image.encoding] + ([reply.laser_off_image.encoding] if step == "laser" else [])
        for encoding in encodings:
            if encoding not in CALIBRATION_ENCODINGS:
                raise LprfError(
                    f"a {encoding} frame: the calibration reads {', '.join(CALIBRATION_ENCODINGS)} (a Bayer "
                    "mosaic's corners and laser line are not whole-pixel images): set the camera's pixel_format "
                    "to mono8 or rgb8"
                )
        folder = folder or Path(self.get_parameter("session_dir").value) / step
        shown = board or self._parameter_board()
        manifest = read_manifest(folder) if (folder / MANIFEST_NAME).exists() else Manifest(board=shown.to_dict())
        # A manifest written without a board holds frames of the node's parameters' board (what calibrates them).
        folder_board = Board.from_dict(manifest.board) if manifest.board else self._parameter_board()
        if folder_board != shown:
            source = "the frame shows" if board else "the node's board parameters name"
            raise LprfError(
                f"{source} a board of {shown.describe()}, but the frames in {folder} show one of "
                f"{folder_board.describe()}: keep to one board, or give another session_dir"
            )
        manifest.board = folder_board.to_dict()
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"{step}_{len(manifest.frames):03d}"
        frame = ManifestFrame(image=f"{stem}.png", laser=step == "laser")
        image = image_array(reply.image)
        for name, img in (
            (frame.image, image),
            (f"{stem}_off.png", image_array(reply.laser_off_image) if step == "laser" else None),
        ):
            if img is not None:
                write_png(folder / name, img, rgb=reply.image.encoding == "rgb8")
        if step == "laser":
            frame.laser_off = f"{stem}_off.png"
        if step == "table":
            frame.table_angle_deg = float(np.degrees(reply.table_angle))
        manifest.frames.append(frame)
        manifest.write(folder)
        self.collected_pub.publish(
            CalibrationFrame(
                header=reply.image.header,
                step=step,
                image=reply.image,
                laser_off_image=reply.laser_off_image,
                table_angle_valid=reply.table_angle_valid,
                table_angle=reply.table_angle,
                board=board_message(shown),
            )
        )
        message = f"{stem}: stored, {len(manifest.frames)} frame(s) in {folder}"
        try:  # the frame is stored: what the board search finds is advice, not a reason to fail
            corners = find_corners(image if step != "laser" else image_array(reply.laser_off_image), shown)
            message += "; board found" if corners is not None else "; NO board found in this frame"
            if step == "camera":
                cov, found = self.camera_coverage.add(folder, shown, corners, image.shape[1::-1])
                message += "; coverage x {:.0%} y {:.0%} size {:.0%} skew {:.0%}".format(*cov) + (
                    "; enough" if min(cov) >= 0.9 and found >= camera_step.RECOMMENDED_CAMERA_VIEWS else ""
                )
        except LprfError as exc:
            message += f"; warning: {exc}"
        return message


def main(args=None):
    return run_node(CalibrationNode, "lprf_calibration", threads=3, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
