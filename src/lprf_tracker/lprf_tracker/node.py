"""The tracker node: /lprf/image_raw -> lprf_interfaces/LaserLine on /lprf/laser_line, and an overlay on
/lprf/tracker/debug_image only while someone subscribes. Parameters are live-reconfigurable and checked.
What the tracker chose for the last frame (window, line width, read and shot noise, and where each came
from) is on /diagnostics every second, and logged when the window changes."""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lprf_interfaces.msg import LaserLine, TableState
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from lprf import names
from lprf.camera_model import CameraModel
from lprf.errors import LprfError
from lprf.node_main import run_node
from lprf.ros_convert import image_array, image_msg, seconds_from_stamp

from .core import AUTO_READ_NOISE, AUTO_SHOT_NOISE, AUTO_WINDOW, TrackerConfig, TrackerError, detect, roi_from_region

PARAMETERS = (
    "scan",
    "window",
    "min_peak",
    "min_snr",
    "saturation",
    "reflections",
    "read_noise",
    "shot_noise",
    "channel",
)


class TrackerNode(Node):
    def __init__(self, subscribe_images: bool = True):
        super().__init__("lprf_tracker", namespace=names.DEFAULT_NAMESPACE)
        d = TrackerConfig()
        self.declare_parameter(
            "scan", d.scan, ParameterDescriptor(description="rows (line runs vertically) or columns")
        )
        self.declare_parameter(
            "window",
            d.window,
            ParameterDescriptor(
                description=f"fit window, px: odd, >= 5; {AUTO_WINDOW}: about 6 line sigmas, measured on each frame",
                integer_range=[IntegerRange(from_value=AUTO_WINDOW, to_value=101, step=1)],
            ),
        )
        self.declare_parameter(
            "min_peak", d.min_peak, ParameterDescriptor(description="minimum peak above background, DN")
        )
        self.declare_parameter("min_snr", d.min_snr, ParameterDescriptor(description="minimum peak in noise sigmas"))
        self.declare_parameter("saturation", d.saturation, ParameterDescriptor(description="saturated from this DN"))
        self.declare_parameter("reflections", d.reflections, ParameterDescriptor(description="strongest or consistent"))
        self.declare_parameter(
            "read_noise",
            d.read_noise,
            ParameterDescriptor(
                description=f"noise at the background, DN; {AUTO_READ_NOISE:g}: measured on each frame",
                floating_point_range=[FloatingPointRange(from_value=AUTO_READ_NOISE, to_value=64.0)],
            ),
        )
        self.declare_parameter(
            "shot_noise",
            d.shot_noise,
            ParameterDescriptor(
                description=f"shot-noise variance per DN of signal (1 / electrons per DN), 0: read noise only; "
                f"{AUTO_SHOT_NOISE:g}: estimated from each frame",
                floating_point_range=[FloatingPointRange(from_value=AUTO_SHOT_NOISE, to_value=16.0)],
            ),
        )
        self.declare_parameter("channel", d.channel, ParameterDescriptor(description="auto, gray, red or bayer_rggb"))
        self.declare_parameter(
            "undistort",
            True,
            ParameterDescriptor(
                description="undistort the points with the camera's model when it is calibrated (from "
                "/lprf/camera_info; composed with the camera, from the camera itself)"
            ),
        )
        self.declare_parameter(
            "calibration_file",
            "",
            ParameterDescriptor(
                description="lprf calibration YAML: its calibrated region (for cropping) and camera model (for "
                "undistortion until the camera's calibrated model arrives); empty: none"
            ),
        )
        self.declare_parameter(
            "crop_to_calibrated_region",
            False,
            ParameterDescriptor(description="search only the rows (or columns) covered by the calibration corners"),
        )
        self.config = self._config_from({n: self.get_parameter(n).value for n in PARAMETERS})
        self.calibration = load_calibration(self.get_parameter("calibration_file").value)
        self.add_on_set_parameters_callback(self._on_parameters)
        self.camera = None
        self.table_angle = None
        self.still_since = None  # stamp (s) of the first table state of the current standstill
        self.background = None  # (laser-off image, table angle): subtracted while the table stays there
        self.sequence = 0
        self.dropped = 0
        self.tuning = None  # what the last frame's fit used (lprf_tracker.core.Tuning)
        self.points = 0  # in the last line
        # Lines are small and every one is a cut of the scan: reliable (best-effort subscribers match too).
        self.line_pub = self.create_publisher(LaserLine, names.LASER_LINE, 50)
        self.debug_pub = self.create_publisher(Image, names.TRACKER_DEBUG_IMAGE, qos_profile_sensor_data)
        # Composed with the camera, images and the camera model come by hand, not over DDS: a CameraInfo per
        # frame through the executor cost more than the tracking (648x486 at 300 fps fell to 7 fps).
        if subscribe_images:
            self.create_subscription(Image, names.IMAGE_RAW, self._on_image, qos_profile_sensor_data)
            self.create_subscription(Image, names.IMAGE_LASER_OFF, self._on_laser_off, qos_profile_sensor_data)
            self.create_subscription(CameraInfo, names.CAMERA_INFO, self._on_info, qos_profile_sensor_data)
        self.create_subscription(TableState, names.TABLE_STATE, self._on_table, 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics)

    def _config_from(self, values) -> TrackerConfig:
        config = TrackerConfig(**{k: values[k] for k in PARAMETERS})
        config.validate((max(config.window, 8), max(config.window, 8)))
        return config

    def _on_parameters(self, params):
        values = {n: self.get_parameter(n).value for n in PARAMETERS}
        values.update({p.name: p.value for p in params if p.name in PARAMETERS})
        try:
            config = self._config_from(values)
            calibration = self.calibration
            for p in params:
                if p.name == "calibration_file":
                    calibration = load_calibration(p.value)
        except (LprfError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.config, self.calibration = config, calibration
        return SetParametersResult(successful=True)

    def _search_config(self, config) -> TrackerConfig:
        if not self.get_parameter("crop_to_calibrated_region").value:
            return config
        if self.calibration is None or not self.calibration.region:
            self.get_logger().warn(
                "crop_to_calibrated_region is set but calibration_file gives no calibrated region; "
                "searching the whole image",
                throttle_duration_sec=10.0,
            )
            return config
        return TrackerConfig(**{**vars(config), "roi": roi_from_region(self.calibration.region, config.scan)})

    def _on_info(self, msg):
        try:
            self.set_camera_model(CameraModel.from_camera_info(msg))
        except LprfError:  # uncalibrated (K all zero, as camera_info_manager marks it): nothing to undistort with
            self.set_camera_model(None)

    def set_camera_model(self, camera: CameraModel | None):
        """The camera model to undistort with (None: the calibration file's, if any)."""
        self.camera = camera

    def _on_table(self, msg):
        moved = msg.velocity != 0.0 or msg.angle != self.table_angle
        self.table_angle = msg.angle
        if moved:
            self.still_since, self.background = None, None  # the scene behind the line moves
        elif self.still_since is None:
            self.still_since = seconds_from_stamp(msg.header.stamp)

    def _exposed_still(self, header) -> bool:
        """Whether an image was exposed during the current standstill of the table (not while it turned)."""
        return self.still_since is not None and seconds_from_stamp(header.stamp) > self.still_since

    def _on_laser_off(self, msg):
        try:
            self.set_background(image_array(msg), msg.encoding, msg.header)
        except ValueError as exc:
            self.get_logger().warn(f"laser-off image dropped: {exc}", throttle_duration_sec=5.0)

    def set_background(self, image, encoding, header):
        """A laser-off frame (the camera's strobe) exposed while the table stands still is the background for
        the frames that follow, as long as the table stays there (the encoder's counts do not change)."""
        if self._exposed_still(header):
            self.background = (self._oriented(image, encoding).copy(), self.table_angle)

    def _oriented(self, image, encoding):
        """bgr8 images as RGB, the order the tracker's red channel expects."""
        return image[..., ::-1] if encoding == "bgr8" and self.config.channel in ("auto", "red") else image

    def _on_image(self, msg):
        try:
            image = image_array(msg)
        except ValueError as exc:
            self.dropped += 1
            self.get_logger().warn(f"image dropped: {exc}", throttle_duration_sec=5.0)
            return
        self.track(image, msg.encoding, msg.header)

    def track(self, image, encoding, header):
        """Tracks one image and publishes its LaserLine: from /lprf/image_raw, or handed over directly by a
        camera in the same process (lprf_tracker.composed: 5 MP images stay off the wire)."""
        try:
            config = self.config
            if encoding == "bayer_rggb8" and config.channel == "auto":
                config = TrackerConfig(**{**vars(config), "channel": "bayer_rggb"})
            config = self._search_config(config)
            image = self._oriented(image, encoding)
            background = self.background
            if background is not None and (
                background[0].shape != image.shape
                or not self._exposed_still(header)
                or self.table_angle != background[1]
            ):
                background = None
            points = detect(image, config, laser_off=None if background is None else background[0]).found()
        except (ValueError, TrackerError) as exc:
            self.dropped += 1
            self.get_logger().warn(f"image dropped: {exc}", throttle_duration_sec=5.0)
            return
        self.sequence += 1
        self._note_tuning(points.tuning)
        self.points = len(points.u)
        camera = self.camera or (self.calibration.camera if self.calibration else None)
        out = line_msg(
            points,
            header,
            (image.shape[1], image.shape[0]),
            config.scan,
            self.sequence,
            camera if self.get_parameter("undistort").value else None,
            self.table_angle,
            background is not None,
        )
        self.line_pub.publish(out)
        if self.debug_pub.get_subscription_count() > 0:
            self.debug_pub.publish(self._overlay(image, points, header))

    def _note_tuning(self, tuning):
        # Throttled: a line whose width lies between two windows' may switch between them frame by frame.
        if self.tuning is None or tuning.window != self.tuning.window:
            self.get_logger().info(
                f"fit window {tuning.window} px ({tuning.window_from}); read noise "
                f"{tuning.read_noise_dn:.2f} DN ({tuning.read_noise_from}); shot noise "
                f"{tuning.shot_noise:.4f} DN^2/DN ({tuning.shot_noise_from})",
                throttle_duration_sec=10.0,
            )
        self.tuning = tuning

    def _publish_diagnostics(self):
        status = DiagnosticStatus(
            name=f"{self.get_fully_qualified_name()}: tracker",
            hardware_id="lprf_tracker",
            level=DiagnosticStatus.OK,
            message="tracking" if self.tuning else "no frame yet",
        )
        values = {
            "frames": str(self.sequence),
            "dropped": str(self.dropped),
            "points in the last line": str(self.points),
        }
        if self.tuning is not None:
            values.update(self.tuning.summary())
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def _overlay(self, image, points, header):
        canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else np.ascontiguousarray(image[..., ::-1])
        cols = np.clip(np.rint(points.u).astype(int), 0, canvas.shape[1] - 1)
        rows = np.clip(np.rint(points.v).astype(int), 0, canvas.shape[0] - 1)
        canvas[rows, cols] = (0, 255, 0)
        return image_msg(canvas, "bgr8", header.stamp, header.frame_id)


def line_msg(points, header, size, scan, sequence, camera=None, table_angle=None, laser_off_subtracted=False):
    """The LaserLine of a tracked image: `camera` (a CameraModel) undistorts the points; `size` (w, h)."""
    out = LaserLine(
        image_width=size[0],
        image_height=size[1],
        frame_sequence=sequence,
        header=header,
        laser_off_subtracted=laser_off_subtracted,
        scan_direction=LaserLine.SCAN_ROWS if scan == "rows" else LaserLine.SCAN_COLUMNS,
    )
    u, v = points.u, points.v
    if camera is not None and len(u):
        k, dist = camera.opencv()
        und = cv2.undistortPoints(np.stack([u, v], 1).reshape(-1, 1, 2), k, dist, P=k)[:, 0]
        u, v = und[:, 0], und[:, 1]
        out.undistorted = True
    out.u, out.v = u.astype(np.float32).tolist(), v.astype(np.float32).tolist()
    out.peak_intensity = points.peak.astype(np.float32).tolist()
    out.width = points.width.astype(np.float32).tolist()
    out.quality = points.quality.astype(np.float32).tolist()
    if table_angle is not None:
        out.table_angle_valid, out.table_angle = True, float(table_angle)
    return out


class TrackerCalibration(NamedTuple):
    """What the tracker takes from an lprf calibration file."""

    camera: CameraModel  # to undistort the line
    region: dict | None  # the calibrated region, to crop the search to


def load_calibration(path: str) -> TrackerCalibration | None:
    """The tracker's part of an lprf calibration file; None for ''."""
    if not path:
        return None
    camera, extra = CameraModel.read_yaml(path)
    return TrackerCalibration(camera, (extra.get("lprf") or {}).get("calibrated_region"))


def main(args=None):
    # No callback of the tracker blocks: one thread, and rclpy's multi-threaded executor's cost per message
    # (several times the single-threaded one's) is not paid at the frame rate.
    return run_node(TrackerNode, "lprf_tracker", threads=1, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
