"""Conversions between numpy images and sensor_msgs/Image (the camera model's CameraInfo: lprf.camera_model)."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image

from lprf import names

ENCODINGS = {"mono8": 1, "rgb8": 3, "bgr8": 3, "bayer_rggb8": 1}


def stamp_from_seconds(seconds: float) -> Time:
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds_from_stamp(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def image_msg(image: np.ndarray, encoding: str, stamp: Time, frame_id: str = names.CAMERA_OPTICAL_FRAME) -> Image:
    channels = ENCODINGS[encoding]
    if image.dtype != np.uint8 or image.ndim != (3 if channels == 3 else 2):
        raise ValueError(
            f"{encoding} needs a uint8 array of {'HxWx3' if channels == 3 else 'HxW'}, got {image.dtype} {image.shape}"
        )
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = image.shape[:2]
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels
    msg.data = np.ascontiguousarray(image).tobytes()
    return msg


def image_array(msg: Image) -> np.ndarray:
    """sensor_msgs/Image -> numpy view (HxW or HxWx3 uint8); ValueError says what is wrong with the message."""
    channels = ENCODINGS.get(msg.encoding)
    if channels is None:
        raise ValueError(f"unsupported encoding '{msg.encoding}' (supported: {', '.join(ENCODINGS)})")
    if msg.height == 0 or msg.width == 0:
        raise ValueError("empty image (width or height 0)")
    if msg.step < msg.width * channels:
        raise ValueError(f"step {msg.step} is shorter than a row of {msg.width} x {channels} bytes")
    data = np.frombuffer(msg.data, np.uint8)
    if data.size < msg.step * msg.height:
        raise ValueError(f"{data.size} data bytes for {msg.height} rows of step {msg.step}")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, : msg.width * channels]
    return rows.reshape(msg.height, msg.width, channels) if channels == 3 else rows
