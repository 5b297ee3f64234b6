"""Backend pieces without ROS: conversions, ROI checks, the laser switch."""

import numpy as np
import pytest

from lprf_camera.backends import CameraError, FolderBackend, Settings
from lprf_camera.laser import LaserSwitch


def test_laser_switch_writes_a_gpio_value_file(tmp_path):
    value = tmp_path / "value"
    switch = LaserSwitch(f"file:{value}")
    switch.set(True)
    assert value.read_text() == "1\n"
    switch.set(False)
    assert value.read_text() == "0\n"


def test_laser_switch_errors():
    with pytest.raises(CameraError, match="unknown"):
        LaserSwitch("gpio17")
    with pytest.raises(CameraError, match="serial:PORT:ON_LINE:OFF_LINE"):
        LaserSwitch("serial:/dev/ttyUSB0")
    with pytest.raises(CameraError, match="failed"):
        LaserSwitch("file:/nonexistent-dir/value").set(True)
    LaserSwitch("").set(True)  # a rig without a switch: nothing to do, no error


def test_conversions_roi_and_laser_channel():
    bgr = np.zeros((20, 30, 3), np.uint8)
    bgr[..., 2] = 200  # red
    backend = FolderBackend(Settings(pixel_format="mono8", laser_channel=True, roi=(5, 2, 10, 8)), "unused")
    image, encoding = backend.convert(bgr)
    assert encoding == "mono8" and image.shape == (8, 10) and np.all(image == 200)
    rgb, encoding = FolderBackend(Settings(pixel_format="rgb8"), "unused").convert(bgr)
    assert encoding == "rgb8" and np.all(rgb[..., 0] == 200)
    with pytest.raises(CameraError, match="does not fit"):
        FolderBackend(Settings(roi=(25, 0, 10, 10)), "unused").convert(bgr)
    with pytest.raises(CameraError, match="not supported"):
        FolderBackend(Settings(pixel_format="yuv"), "unused")
