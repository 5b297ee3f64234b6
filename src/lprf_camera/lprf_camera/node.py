"""The camera node: publishes sensor_msgs/Image on /lprf/image_raw and CameraInfo on /lprf/camera_info
(sensor-data QoS) from one of the backends; serves Capture and the laser switch; reconnects by itself;
drops and counts malformed frames. Thin: the backends live in lprf_camera.backends."""

from __future__ import annotations

import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lprf_interfaces.msg import TableState
from lprf_interfaces.srv import Capture
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from sensor_msgs.srv import SetCameraInfo
from std_msgs.msg import Header
from std_srvs.srv import SetBool

from lprf import names
from lprf.actions import serve
from lprf.camera_model import CameraModel
from lprf.errors import LprfError
from lprf.node_main import quiet_after_shutdown, run_node
from lprf.outage import OutageLog
from lprf.ros_convert import ENCODINGS, image_msg, stamp_from_seconds

from .backends import (
    BACKENDS,
    PIXEL_FORMATS,
    CameraError,
    FolderBackend,
    OpenCVBackend,
    PylonBackend,
    Settings,
    SimBackend,
)
from .laser import LaserSwitch


def make_backend(node) -> object:
    g = lambda name: node.get_parameter(name).value  # noqa: E731
    roi = [int(v) for v in g("roi")]
    if len(roi) != 4:
        raise CameraError(f"roi {roi} must be [x, y, width, height] ([0, 0, 0, 0]: the whole sensor)")
    settings = Settings(
        pixel_format=g("pixel_format"),
        laser_channel=g("laser_channel"),
        frame_rate=g("frame_rate"),
        exposure_us=g("exposure_us"),
        gain_db=g("gain_db"),
        roi=tuple(roi) if roi[2] > 0 and roi[3] > 0 else (),
    )
    kind = g("backend")
    if kind == "opencv":
        return OpenCVBackend(settings, g("device"))
    if kind == "pylon":
        return PylonBackend(settings, g("device"))
    if kind == "folder":
        if not g("folder"):
            raise CameraError("the folder backend needs the parameter folder:=DIR (a folder with manifest.yaml)")
        return FolderBackend(settings, g("folder"), g("loop"))
    if kind == "sim":
        items = [item for item in g("sim_set") if item]
        bad = [item for item in items if "=" not in item]
        if bad:
            raise CameraError(f"sim_set entries must be NAME=VALUE (e.g. laser.sigma=0.0003), not {bad}")
        overrides = dict(item.split("=", 1) for item in items)
        return SimBackend(settings, g("sim_scene"), g("sim_scale"), overrides, g("sim_noise"))
    raise CameraError(f"unknown backend '{kind}'; choose one of: {', '.join(BACKENDS)}")


CAPTURE_TIMEOUT_S = 5.0


class CameraNode(Node):
    def __init__(self):
        super().__init__(names.CAMERA_NODE, namespace=names.DEFAULT_NAMESPACE)
        d = ParameterDescriptor
        self.declare_parameter("backend", "sim", d(description=f"image source: {', '.join(BACKENDS)}"))
        self.declare_parameter(
            "device", "0", d(description="opencv: index, path, file or URL; pylon: serial (empty: first)")
        )
        self.declare_parameter("folder", "", d(description="folder backend: a folder with manifest.yaml"))
        self.declare_parameter("loop", True, d(description="folder backend: start again at the end"))
        self.declare_parameter(
            "frame_rate",
            14.0,
            d(
                description="frames per second",
                floating_point_range=[FloatingPointRange(from_value=0.1, to_value=1000.0)],
            ),
        )
        self.declare_parameter(
            "exposure_us",
            0.0,
            d(
                description="exposure time, us (0: the camera's setting)",
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e7)],
            ),
        )
        self.declare_parameter(
            "gain_db",
            -1.0,
            d(
                description="gain, dB (negative: the camera's setting)",
                floating_point_range=[FloatingPointRange(from_value=-1.0, to_value=48.0)],
            ),
        )
        self.declare_parameter("roi", [0, 0, 0, 0], d(description="[x, y, width, height]; width 0: the whole sensor"))
        self.declare_parameter("pixel_format", "mono8", d(description=f"one of {', '.join(PIXEL_FORMATS)}"))
        self.declare_parameter("laser_channel", False, d(description="publish a colour camera's red channel as mono8"))
        self.declare_parameter(
            "frame_id",
            names.frame_id(names.CAMERA_OPTICAL_FRAME, self.get_namespace()),
            d(description="frame of the images (default: the optical frame in the node's namespace)"),
        )
        self.declare_parameter(
            "qos_depth",
            5,
            d(description="sensor-data QoS depth", integer_range=[IntegerRange(from_value=1, to_value=1000, step=1)]),
        )
        self.declare_parameter(
            "calibration_file", "", d(description="camera_calibration_parsers YAML; empty: uncalibrated")
        )
        self.declare_parameter("laser_switch", "", d(description="'', file:PATH or serial:PORT:ON_LINE:OFF_LINE"))
        self.declare_parameter("reconnect_period_s", 1.0, d(description="retry period while the camera is missing"))
        self.declare_parameter(
            "laser_off_every",
            0,
            d(
                description="every N laser-on frames, one frame with the laser off on /lprf/image_laser_off (the "
                "tracker subtracts it while the table stands still); 0: never",
                integer_range=[IntegerRange(from_value=0, to_value=10000, step=1)],
            ),
        )
        self.declare_parameter(
            "sim_scene",
            "cube",
            d(
                description="sim backend: cube, table, ballbar, cloth, board_on_table "
                "(a 12x9-square, 15 mm board centred on the axis)"
            ),
        )
        self.declare_parameter(
            "sim_scale",
            0.25,
            d(
                description="sim backend: sensor binning factor (1: 2592x1944)",
                floating_point_range=[FloatingPointRange(from_value=0.05, to_value=1.0)],
            ),
        )
        self.declare_parameter("sim_noise", True, d(description="sim backend: shot and read noise"))
        self.declare_parameter(
            "sim_set", [""], d(description="sim backend: rig overrides NAME=VALUE (empty entries ignored)")
        )
        self.frame_id = self.get_parameter("frame_id").value
        self.backend = make_backend(self)
        self.add_on_set_parameters_callback(self._on_parameters)
        self.laser = LaserSwitch(self.get_parameter("laser_switch").value)
        path = self.get_parameter("calibration_file").value
        # Without a file, CameraInfo is marked uncalibrated (the simulator fills in its exact model).
        self.info = CameraModel.read_yaml(path)[0] if path else None

        depth = self.get_parameter("qos_depth").value
        qos = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=depth,
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
        self.image_pub = self.create_publisher(Image, names.IMAGE_RAW, qos)
        self.info_pub = self.create_publisher(CameraInfo, names.CAMERA_INFO, qos)
        self.laser_off_pub = self.create_publisher(Image, names.IMAGE_LASER_OFF, qos)
        self.laser_off_every = self.get_parameter("laser_off_every").value
        self._since_laser_off = 0
        self._laser_lock = threading.Lock()  # a capture or a strobe switches the laser, not both at once
        # In-process consumers (lprf_tracker.composed): called with (image, encoding, header) for each frame
        # and each laser-off frame, before and besides any publishing.
        self.frame_consumer = self.laser_off_consumer = None
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        group = ReentrantCallbackGroup()
        serve(self, Capture, names.CAMERA_CAPTURE, self._capture, callback_group=group)
        serve(self, SetBool, names.CAMERA_SET_LASER, self._set_laser, callback_group=group)
        # camera_info_manager's convention: calibration tools push a new model to the running camera.
        serve(self, SetCameraInfo, names.CAMERA_SET_CAMERA_INFO, self._set_camera_info, callback_group=group)
        self.create_subscription(TableState, names.TABLE_STATE, self._on_table_state, 10, callback_group=group)
        self.create_timer(1.0, self._publish_diagnostics, callback_group=group)

        self.outage = OutageLog(self.get_logger())
        self.counts = {"frames": 0, "published": 0, "dropped_malformed": 0, "errors": 0, "reconnects": 0}
        self.description, self.status_text, self.connected = "", "starting", False
        self._clock_offset = None  # camera clock -> node clock, fixed at the first camera stamp
        self._shape = None
        self._rate_window = []
        self._frame_interval = 0.0  # between the last two frames: a slow source (the simulator) sets the waits
        self._latest = None
        self._frame_cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name="camera-grab", daemon=True)
        self._thread.start()

    def _on_parameters(self, parameters):
        """Only the virtual camera's scene changes while running; the rest is read at start."""
        for parameter in parameters:
            if parameter.name != "sim_scene":
                return SetParametersResult(
                    successful=False,
                    reason=f"{parameter.name} is read at start: restart the camera node with the new value",
                )
            if not isinstance(self.backend, SimBackend):
                return SetParametersResult(successful=False, reason="sim_scene applies to the sim backend only")
            try:
                self.backend.set_scene(parameter.value)
            except CameraError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # ---- grabbing ---------------------------------------------------------------------------------
    def _grab_loop(self):
        with quiet_after_shutdown(self.context):
            self._grab_frames()

    def _grab_frames(self):
        period = self.get_parameter("reconnect_period_s").value
        while not self._stop.is_set() and self.context.ok():
            if not self.connected:
                try:
                    self.description = self.backend.open()
                    if self.info is None and isinstance(self.backend, SimBackend):
                        self.info = self.backend.camera_model()
                    if self.counts["frames"] or self.status_text.startswith("disconnected"):
                        self.counts["reconnects"] += 1
                    self.connected, self.status_text = True, "streaming"
                    if self.outage.active:
                        self.outage.cleared(f"streaming again from {self.description}")
                    else:
                        self.get_logger().info(f"streaming from {self.description}")
                except LprfError as exc:  # a missing camera, or a folder whose manifest is broken
                    self._fault(f"disconnected: {exc}")
                    self._stop.wait(period)
                    continue
            try:
                frame = self.backend.grab()
                if frame is not None:
                    self._handle(frame)
                    self._since_laser_off += 1
                if self.laser_off_every and self._since_laser_off >= self.laser_off_every:
                    self._since_laser_off = 0
                    self._strobe()
            except LprfError as exc:
                self.backend.close()
                self.connected = False
                self._fault(f"disconnected: {exc}")

    def _strobe(self):
        """One frame with the laser off, on /lprf/image_laser_off. A frame exposed during a switch may mix
        both states: one is dropped after each. Skipped while a capture switches the laser, or when it is off."""
        if not self._laser_lock.acquire(blocking=False):
            return
        try:
            if not self.backend.laser_on:
                return
            self._switch_laser(False)
            self.backend.grab()
            frame = self.backend.grab()
            self._switch_laser(True)
            self.backend.grab()
        finally:
            self._laser_lock.release()
        if frame is None or self._valid(frame):
            return
        stamp = self._stamp(frame)
        if self.laser_off_consumer is not None:
            self.laser_off_consumer(frame.image, frame.encoding, self._header(stamp))
        if self.laser_off_pub.get_subscription_count() > 0:
            self.laser_off_pub.publish(image_msg(frame.image, frame.encoding, stamp, self.frame_id))

    def _header(self, stamp):
        return Header(stamp=stamp, frame_id=self.frame_id)

    def _fault(self, text):
        """The camera's fault: logged through the outage log (once, then a throttled reminder)."""
        if text != self.status_text:
            self.counts["errors"] += 1
        self.outage.fault(text)
        self.status_text = text

    def _valid(self, frame) -> str:
        image = frame.image
        channels = ENCODINGS.get(frame.encoding)
        if channels is None:
            return f"unsupported encoding {frame.encoding}"
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.size == 0:
            return "not a non-empty uint8 image"
        if image.ndim != (3 if channels == 3 else 2) or (channels == 3 and image.shape[2] != 3):
            return f"shape {image.shape} does not match {frame.encoding}"
        if self._shape is not None and image.shape != self._shape:
            return f"size {image.shape} differs from the stream's {self._shape}"
        return ""

    def _handle(self, frame):
        problem = self._valid(frame)
        if problem:
            self.counts["dropped_malformed"] += 1
            self.get_logger().warn(f"dropped a malformed frame: {problem}", throttle_duration_sec=5.0)
            return
        self._shape = frame.image.shape
        self.counts["frames"] += 1
        now = time.monotonic()
        if self._rate_window:
            self._frame_interval = now - self._rate_window[-1]
        self._rate_window = [t for t in self._rate_window if now - t < 2.0] + [now]
        stamp = self._stamp(frame)
        with self._frame_cond:
            self._latest = (frame, stamp, self.counts["frames"])
            self._frame_cond.notify_all()
        if self.frame_consumer is not None:
            self.frame_consumer(frame.image, frame.encoding, self._header(stamp))
        # Lazy: no conversion or copy when nobody listens.
        if self.image_pub.get_subscription_count() > 0:
            self.image_pub.publish(image_msg(frame.image, frame.encoding, stamp, self.frame_id))
            self.counts["published"] += 1
        if self.info_pub.get_subscription_count() > 0:
            self.info_pub.publish(self._info_msg(frame, stamp))

    def _stamp(self, frame):
        if frame.stamp is None:
            return self.get_clock().now().to_msg()
        return stamp_from_seconds(frame.stamp + self._stamp_offset(frame.stamp))

    def _on_table_state(self, msg):
        self.backend.set_table_state(msg.angle, msg.velocity, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def _stamp_offset(self, camera_stamp):
        """Camera clocks start anywhere: map the first camera stamp to the node's clock, keep their spacing."""
        if self.backend.stamps_on_system_clock:
            return 0.0
        if self._clock_offset is None:
            self._clock_offset = self.get_clock().now().nanoseconds * 1e-9 - camera_stamp
        return self._clock_offset

    def _info_msg(self, frame, stamp):
        h, w = frame.image.shape[:2]
        if self.info is None:
            msg = CameraInfo(width=w, height=h)  # uncalibrated: K all zeros, as camera_info_manager does
            msg.header.stamp, msg.header.frame_id = stamp, self.frame_id
            return msg
        return self.info.to_camera_info(stamp, self.frame_id)

    # ---- services ---------------------------------------------------------------------------------
    def _capture_timeout(self) -> float:
        """How long a capture waits for a new frame: 5 s, or three frame intervals of a slower source."""
        return max(CAPTURE_TIMEOUT_S, 3.0 * self._frame_interval)

    def _next_frame(self):
        timeout = self._capture_timeout()
        with self._frame_cond:
            seen = self._latest[2] if self._latest else 0
            if not self._frame_cond.wait_for(lambda: self._latest and self._latest[2] > seen, timeout):
                return None
            return self._latest

    def _switch_laser(self, on):
        self.laser.set(on)
        self.backend.set_laser(on)

    def _capture(self, request, response):
        with self._laser_lock:
            return self._capture_locked(request, response)

    def _capture_locked(self, request, response):
        try:
            if request.laser not in (0, 1, 2, 3):
                response.message = (
                    "laser must be LASER_UNCHANGED (0), LASER_ON (1), LASER_OFF (2) or LASER_OFF_ON_PAIR (3)"
                )
                return response
            if request.laser == Capture.Request.LASER_OFF_ON_PAIR:
                self._switch_laser(False)
                self._next_frame()  # a frame exposed during the switch may mix both states
                off = self._next_frame()
                self._switch_laser(True)
                self._next_frame()
                on = self._next_frame()
                if off is None or on is None:
                    response.message = f"no frame within {self._capture_timeout():.1f} s ({self.status_text})"
                    return response
                response.laser_off_image = image_msg(off[0].image, off[0].encoding, off[1], self.frame_id)
                chosen = on
            else:
                if request.laser in (1, 2):
                    self._switch_laser(request.laser == 1)
                    self._next_frame()
                chosen = self._next_frame()
                if chosen is None:
                    response.message = f"no frame within {self._capture_timeout():.1f} s ({self.status_text})"
                    return response
            frame, stamp, _ = chosen
            response.image = image_msg(frame.image, frame.encoding, stamp, self.frame_id)
            response.table_angle_valid = frame.table_angle is not None
            response.table_angle = float(frame.table_angle or 0.0)
            response.success, response.message = True, "captured"
        except LprfError as exc:
            response.success, response.message = False, str(exc)
        return response

    def _set_laser(self, request, response):
        try:
            with self._laser_lock:
                self._switch_laser(request.data)
            response.success, response.message = True, f"laser {'on' if request.data else 'off'}"
        except LprfError as exc:
            response.success, response.message = False, str(exc)
        return response

    def _set_camera_info(self, request, response):
        """A new camera model for the published CameraInfo (in memory; the calibration file is the record)."""
        info = request.camera_info
        k = np.reshape(info.k, (3, 3)) if len(info.k) == 9 else np.zeros((3, 3))
        shape = self._shape
        if not (k[0, 0] > 0 and k[1, 1] > 0):
            response.success, response.status_message = False, "camera_info.k needs positive focal lengths (k[0], k[4])"
        elif shape is not None and (info.width, info.height) != (shape[1], shape[0]):
            response.success, response.status_message = (
                False,
                (
                    f"camera_info is for {info.width}x{info.height} but the camera streams {shape[1]}x{shape[0]}; "
                    "calibrate at the streaming resolution"
                ),
            )
        else:
            try:
                self.info = CameraModel.from_camera_info(info)
                response.success, response.status_message = True, "camera model updated"
            except LprfError as exc:
                response.success, response.status_message = False, f"camera_info: {exc}"
        return response

    def _publish_diagnostics(self):
        status = DiagnosticStatus(
            name=f"{self.get_fully_qualified_name()}: camera",
            hardware_id=self.description or self.backend.__class__.__name__,
        )
        status.level = DiagnosticStatus.OK if self.connected else DiagnosticStatus.ERROR
        status.message = self.status_text
        window = self._rate_window
        rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 and window[-1] > window[0] else 0.0
        status.values = [KeyValue(key="frame rate", value=f"{rate:.1f}")] + [
            KeyValue(key=k, value=str(v)) for k, v in self.counts.items()
        ]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def destroy_node(self):
        self._stop.set()
        self.backend.interrupt()
        self._thread.join(5)
        self.backend.close()
        self.get_logger().info("summary: " + ", ".join(f"{k} {v}" for k, v in self.counts.items()))
        super().destroy_node()


def main(args=None):
    # One thread: a capture waits on the grab thread, not on another callback, and rclpy's multi-threaded
    # executor's cost per table state (100 Hz) held the grab loop to 27.6 of 30 fps.
    return run_node(CameraNode, "lprf_camera", threads=1, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
