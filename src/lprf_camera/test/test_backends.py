"""Backend pieces without ROS: conversions, ROI checks, the laser switch."""

import math
import threading
import time

import numpy as np
import pytest

from lprf_camera.backends import STATE_WAIT_S, CameraError, FolderBackend, Settings, SimBackend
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


def _turning_table(backend, velocity, delay_s, stop):
    """Table states at 100 Hz of a table turning at `velocity` rad/s from angle 0 at t0, each handed to the
    backend `delay_s` after its stamp (a loaded machine's executor); the true angle at time t. It has
    turned for 0.1 s when the first state is handed over."""
    t0 = time.time() - delay_s - 0.1

    def publish():
        while not stop.is_set():
            stamp = time.time() - delay_s
            if stamp >= t0:
                backend.set_table_state(math.remainder(velocity * (stamp - t0), 2 * math.pi), velocity, stamp)
            stop.wait(0.01)

    threading.Thread(target=publish, daemon=True).start()
    return lambda t: velocity * (t - t0)


@pytest.mark.parametrize("delay_s", [0.0, 0.4])
def test_a_sim_frame_shows_the_table_where_it_was_at_the_exposure_also_with_late_states(delay_s):
    """The frame waits for the table state after its exposure and interpolates: states 0.4 s late (a loaded
    machine) delay the frames, but each still shows the table at its exposure's angle."""
    backend = SimBackend(Settings(pixel_format="mono8", frame_rate=20.0), scene="cube", scale=0.1)
    backend.open()
    stop = threading.Event()
    try:
        true_angle = _turning_table(backend, math.radians(45.0), delay_s, stop)
        frames = [backend.grab() for _ in range(6)]
    finally:
        stop.set()
    assert all(f is not None for f in frames) and backend.stale_frames == 0
    errors = [abs(math.remainder(f.table_angle - true_angle(f.stamp), 2 * math.pi)) for f in frames]
    assert max(errors) < math.radians(0.01), np.degrees(errors)  # 45 deg/s: 0.01 deg is 0.2 ms


def test_a_sim_frame_is_dropped_when_no_state_tells_where_the_turning_table_was():
    backend = SimBackend(Settings(pixel_format="mono8", frame_rate=20.0), scene="cube", scale=0.1)
    backend.open()
    assert backend.grab().table_angle == 0.0  # no table node heard: the table at 0
    backend.set_table_state(1.0, 0.0, time.time() - 5.0)  # at rest, then silent (a capture holds states up)
    started = time.monotonic()
    assert backend.grab().table_angle == 1.0 and time.monotonic() - started < STATE_WAIT_S / 2  # no wait
    backend.set_table_state(1.0, 0.5, time.time() - 5.0)  # turning, then silent: where is it now?
    started = time.monotonic()
    assert backend.grab() is None and backend.stale_frames == 1
    assert STATE_WAIT_S <= time.monotonic() - started < 2 * STATE_WAIT_S  # it waited for a state, once
    threading.Timer(0.1, backend.interrupt).start()  # the node stops: the wait ends at once
    started = time.monotonic()
    assert backend.grab() is None and time.monotonic() - started < STATE_WAIT_S / 2
