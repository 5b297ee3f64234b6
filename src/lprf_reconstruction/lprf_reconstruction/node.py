"""The reconstruction node: each LaserLine on /lprf/laser_line -> a PointCloud2 cut on /lprf/cloud
(sensor-data QoS, the image's stamp), in the camera optical frame, the table frame, or an output frame
(e.g. the robot's base) given by a static transform from the camera frame."""
from __future__ import annotations

import collections

import numpy as np
from lprf_interfaces.msg import LaserLine, TableState
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2, PointField

from lprf.errors import LprfError
from lprf.node_main import run_node
from lprf_calibration.calibration_file import read_calibration

from .core import (CAMERA_FRAME, CLOUD_DTYPE, TABLE_FRAME, Model, ReconstructionError, angle_at, check_image_size,
                   cloud_array, quaternion_matrix, to_table, triangulate)

FRAMES = ("camera", "table", "custom")


class ReconstructionNode(Node):
    def __init__(self):
        super().__init__("lprf_reconstruction")
        d = ParameterDescriptor
        self.declare_parameter("calibration_file", "", d(description="lprf calibration YAML (laser plane; table axis "
                                                                         "for the table frame)"))
        self.declare_parameter("board_thickness_mm", 0.0, d(description="board thickness in the axis step, mm"))
        self.declare_parameter("frame", "camera", d(description="camera, table or custom (output_frame_id with the "
                                                                "transform output_translation / output_rotation)"))
        self.declare_parameter("output_frame_id", "base_link", d(description="custom frame: its name"))
        self.declare_parameter("output_translation", [0.0, 0.0, 0.0],
                               d(description="custom frame: the camera optical frame's origin in it, m"))
        self.declare_parameter("output_rotation", [0.0, 0.0, 0.0, 1.0],
                               d(description="custom frame: the camera optical frame's orientation in it (x, y, z, w)"))
        def value(name):
            return self.get_parameter(name).value
        path = value("calibration_file")
        if not path:
            raise LprfError("calibration_file is empty: give the calibration YAML (lprf calibrate ...) with "
                            "-p calibration_file:=calib.yaml")
        self.model = Model.from_calibration(read_calibration(path), value("board_thickness_mm"))
        self.frame = value("frame")
        if self.frame not in FRAMES:
            raise LprfError(f"frame '{self.frame}': use one of {', '.join(FRAMES)}")
        if self.frame == "table" and not self.model.has_table:
            raise LprfError(f"{path} has no table axis; calibrate it, or use frame camera")
        self.frame_id = {"camera": CAMERA_FRAME, "table": TABLE_FRAME}.get(self.frame, value("output_frame_id"))
        rotation = value("output_rotation")
        if len(rotation) != 4 or np.linalg.norm(rotation) < 1e-9 or len(value("output_translation")) != 3:
            raise LprfError("output_rotation needs a quaternion [x, y, z, w] and output_translation [x, y, z]")
        self.output = (quaternion_matrix(rotation), np.asarray(value("output_translation"), float))
        self.states = collections.deque(maxlen=2000)   # (stamp s, angle rad) of the table, for angle matching
        self.counts = {"cuts": 0, "dropped": 0}
        self.cloud_pub = self.create_publisher(PointCloud2, "/lprf/cloud", qos_profile_sensor_data)
        self.create_subscription(LaserLine, "/lprf/laser_line", self._on_line, 50)
        self.create_subscription(TableState, "/lprf/table/state", self._on_state, 50)

    def _on_state(self, msg):
        self.states.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.angle))

    def _angle(self, msg):
        if msg.table_angle_valid:
            return msg.table_angle
        if not self.states:
            return None
        stamps, angles = zip(*self.states)
        return angle_at(stamps, angles, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def _on_line(self, msg):
        try:
            check_image_size(self.model, msg.image_width, msg.image_height)
            points = triangulate(self.model, np.asarray(msg.u), np.asarray(msg.v), msg.undistorted)
            angle = self._angle(msg)
            if self.frame == "table":
                if angle is None:
                    raise ReconstructionError("no table angle for this line (neither in the LaserLine nor from "
                                              "/lprf/table/state at its stamp)")
                points = to_table(self.model, points, angle)
            elif self.frame == "custom":
                rotation, translation = self.output
                points = points @ rotation.T + translation
        except ReconstructionError as exc:
            self.counts["dropped"] += 1
            self.get_logger().warn(f"line dropped: {exc}", throttle_duration_sec=5.0)
            return
        ok = np.all(np.isfinite(points), axis=1)
        records = cloud_array(points[ok], np.asarray(msg.peak_intensity, np.float32)[ok],
                              np.nan if angle is None else angle)
        self.cloud_pub.publish(cloud_msg(records, msg.header.stamp, self.frame_id))
        self.counts["cuts"] += 1


def cloud_msg(records: np.ndarray, stamp, frame_id: str) -> PointCloud2:
    msg = PointCloud2(height=1, width=len(records), is_bigendian=False, is_dense=True,
                      point_step=CLOUD_DTYPE.itemsize, row_step=CLOUD_DTYPE.itemsize * len(records))
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.fields = [PointField(name=name, offset=CLOUD_DTYPE.fields[name][1], datatype=PointField.FLOAT32, count=1)
                  for name in CLOUD_DTYPE.names]
    msg.data = records.tobytes()
    return msg


def main(args=None):
    return run_node(ReconstructionNode, "lprf_reconstruction", threads=2, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
