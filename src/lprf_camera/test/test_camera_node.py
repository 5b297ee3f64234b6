"""The camera node in its own process over DDS: folder, sim, opencv and pylon backends, Capture, laser
switching, malformed frames, missing devices."""

import time

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lprf_interfaces.msg import TableState
from lprf_interfaces.srv import Capture
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import SetBool

from lprf.camera_model import CameraModel
from lprf.client import Watch, call, set_string_parameter
from lprf.manifest import Manifest, ManifestFrame
from lprf_sim import Renderer, Rig, scene as scenes


def as_array(msg):
    channels = 3 if msg.encoding in ("rgb8", "bgr8") else 1
    data = np.frombuffer(bytes(msg.data), np.uint8)
    return data.reshape(msg.height, msg.width, channels) if channels == 3 else data.reshape(msg.height, msg.width)


@pytest.fixture
def folder(tmp_path):
    """Four frames with laser-off twins; frame 2 has a different size (malformed for the stream)."""
    manifest = Manifest()
    rng = np.random.default_rng(0)
    for i in range(4):
        size = (48, 64) if i != 2 else (40, 64)
        on = rng.integers(0, 255, size, dtype=np.uint8)
        cv2.imwrite(str(tmp_path / f"on{i}.png"), on)
        cv2.imwrite(str(tmp_path / f"off{i}.png"), np.full(size, 7, np.uint8))
        manifest.frames.append(
            ManifestFrame(image=f"on{i}.png", laser_off=f"off{i}.png", table_angle_deg=10.0 * i, stamp=0.1 * i)
        )
    manifest.write(tmp_path)
    return tmp_path


def test_folder_backend_streams_captures_and_drops_malformed(folder, processes, ros_node, tmp_path):
    calib = tmp_path / "calib.yaml"
    CameraModel(64, 48, [[100, 0, 31.5], [0, 100, 23.5], [0, 0, 1]], [0.1, 0, 0, 0, 0]).write_yaml(calib)
    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=folder",
        "-p",
        f"folder:={folder}",
        "-p",
        "frame_rate:=40.0",
        "-p",
        f"calibration_file:={calib}",
    )
    images = Watch(ros_node, Image, "/lprf/image_raw", qos_profile_sensor_data, keep=True)
    infos = Watch(ros_node, CameraInfo, "/lprf/camera_info", qos_profile_sensor_data, keep=True)
    diags = Watch(ros_node, DiagnosticArray, "/diagnostics", 10, keep=True)
    msgs = images.wait_for_all(lambda m: len(m) >= 9)
    assert all(m.height == 48 and m.width == 64 and m.encoding == "mono8" for m in msgs)
    assert all(m.header.frame_id == "lprf_camera_optical_frame" for m in msgs)
    expected = [cv2.imread(str(folder / f"on{i}.png"), cv2.IMREAD_UNCHANGED) for i in (0, 1, 3)]
    assert any(np.array_equal(as_array(msgs[0]), e) for e in expected)
    info = infos.wait_for_all(bool, 30)[0]
    assert info.k[0] == 100 and info.d[0] == pytest.approx(0.1) and info.distortion_model == "plumb_bob"
    diag = diags.wait_for_all(
        lambda m: any(
            dict((v.key, v.value) for v in d.status[0].values).get("dropped_malformed", "0") != "0"
            for d in m
            if d.status and d.status[0].name.startswith("/lprf/lprf_camera")
        )
    )
    assert diag
    pair = call(ros_node, Capture, "/lprf/camera/capture", Capture.Request(laser=Capture.Request.LASER_OFF_ON_PAIR))
    assert pair.success, pair.message
    assert np.all(as_array(pair.laser_off_image) == 7) and not np.all(as_array(pair.image) == 7)
    assert pair.table_angle_valid
    off = call(ros_node, SetBool, "/lprf/camera/set_laser", SetBool.Request(data=False))
    assert off.success
    one = call(ros_node, Capture, "/lprf/camera/capture", Capture.Request(laser=Capture.Request.LASER_UNCHANGED))
    assert one.success and np.all(as_array(one.image) == 7)


def test_sim_backend_renders_at_the_table_angle(processes, ros_node):
    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=sim",
        "-p",
        "sim_scale:=0.1",
        "-p",
        "sim_noise:=false",
        "-p",
        "frame_rate:=20.0",
    )
    state_pub = ros_node.create_publisher(TableState, "/lprf/table/state", 10)
    infos = Watch(ros_node, CameraInfo, "/lprf/camera_info", qos_profile_sensor_data, keep=True)
    info = infos.wait_for_all(bool, 30)[0]
    angle = 0.8
    reference = Renderer(Rig().scaled(0.1)).render(scenes.cube_scene(), angle, noise=False).image
    deadline = time.monotonic() + 60
    while True:
        state_pub.publish(TableState(angle=angle))
        shot = call(ros_node, Capture, "/lprf/camera/capture", Capture.Request())
        assert shot.success, shot.message
        if shot.table_angle == pytest.approx(angle):
            break
        assert time.monotonic() < deadline
    assert np.array_equal(as_array(shot.image), reference)
    cam = Rig().scaled(0.1).camera()
    assert info.width == cam.width and info.k[0] == pytest.approx(cam.fx)
    dark = call(ros_node, Capture, "/lprf/camera/capture", Capture.Request(laser=Capture.Request.LASER_OFF))
    assert as_array(dark.image).max() < as_array(shot.image).max()
    # The scene changes while the node runs (the board for the axis step, then the object); nothing else does.
    assert set_string_parameter(ros_node, "lprf_camera", "sim_scene", "board_on_table").successful
    board = call(ros_node, Capture, "/lprf/camera/capture", Capture.Request(laser=Capture.Request.LASER_ON))
    expected = Renderer(Rig().scaled(0.1)).render(scenes.centred_board_on_table_scene(), angle, noise=False).image
    assert np.array_equal(as_array(board.image), expected)
    refused = set_string_parameter(ros_node, "lprf_camera", "sim_scene", "teapot")
    assert not refused.successful and "sim scene 'teapot' is unknown" in refused.reason
    fixed = set_string_parameter(ros_node, "lprf_camera", "frame_id", "elsewhere")
    assert not fixed.successful and "read at start" in fixed.reason


def test_opencv_backend_reads_a_video_file(processes, ros_node, tmp_path):
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 20, (80, 60))
    for i in range(30):
        frame = np.zeros((60, 80, 3), np.uint8)
        frame[:, 10 + i] = (0, 0, 255)  # a red laser line moving right
        writer.write(frame)
    writer.release()
    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=opencv",
        "-p",
        f"device:={video}",
        "-p",
        "laser_channel:=true",
        "-p",
        "frame_rate:=50.0",
    )
    images = Watch(ros_node, Image, "/lprf/image_raw", qos_profile_sensor_data, keep=True)
    diags = Watch(ros_node, DiagnosticArray, "/diagnostics", 10, keep=True)
    msgs = images.wait_for_all(lambda m: len(m) >= 5)
    img = as_array(msgs[-1])
    assert msgs[-1].encoding == "mono8" and img.shape == (60, 80)
    assert img[:, 10:40].max() > 150  # the red channel carries the line
    # At the end of the file the source is gone; the node reconnects by itself and streams on.
    images.wait_for_all(lambda m: len(m) >= 45)
    reconnects = lambda d: int(dict((v.key, v.value) for v in d.status[0].values).get("reconnects", 0))  # noqa: E731
    assert diags.wait_for_all(
        lambda m: any(d.status and d.status[0].name.startswith("/lprf/lprf_camera") and reconnects(d) >= 1 for d in m)
    )


def test_missing_device_keeps_the_node_up_with_an_error(processes, ros_node):
    proc = processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=opencv",
        "-p",
        "device:=/dev/video-missing",
        "-p",
        "reconnect_period_s:=0.2",
    )
    diags = Watch(ros_node, DiagnosticArray, "/diagnostics", 10, keep=True)
    msgs = diags.wait_for_all(
        lambda m: any(
            d.status
            and d.status[0].name.startswith("/lprf/lprf_camera")
            and d.status[0].level == DiagnosticStatus.ERROR
            for d in m
        )
    )
    status = [d.status[0] for d in msgs if d.status and d.status[0].name.startswith("/lprf/lprf_camera")][-1]
    assert "cannot open '/dev/video-missing'" in status.message
    # Two more seconds of retries (every 0.2 s) are not logged: the loss is, once.
    seen = len(msgs)
    assert diags.wait_for_all(lambda m: len(m) >= seen + 2)
    errors = [line for line in processes.log(proc).splitlines() if "[ERROR]" in line]
    assert len(errors) == 1, "\n".join(errors)
    assert proc.poll() is None


@pytest.mark.parametrize(
    "args, message",
    [
        (["-p", "backend:=nope"], "unknown backend 'nope'"),
        (["-p", "backend:=folder"], "needs the parameter folder"),
        (["-p", "pixel_format:=yuv422"], "pixel_format 'yuv422'"),
        (["-p", "roi:=[1, 2]"], "roi"),
    ],
)
def test_bad_configuration_exits_with_a_clear_message(processes, args, message):
    proc = processes.start("-m", "lprf_camera.node", "--ros-args", *args)
    assert proc.wait(30) == 2
    out = processes.log(proc)
    assert message in out and "Traceback" not in out and not proc.stdout.read()


def test_folder_manifest_naming_missing_files(processes, ros_node, tmp_path):
    (tmp_path / "manifest.yaml").write_text("frames:\n  - {image: gone.png}\n")
    proc = processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=folder",
        "-p",
        f"folder:={tmp_path}",
        "-p",
        "reconnect_period_s:=0.2",
    )
    diags = Watch(ros_node, DiagnosticArray, "/diagnostics", 10, keep=True)
    msgs = diags.wait_for_all(lambda m: any(d.status and "missing file" in d.status[0].message for d in m))
    assert msgs and proc.poll() is None


def test_pylon_backend_with_pylon_camera_emulation(processes, ros_node, ros_env):
    try:
        import pypylon  # noqa: F401  (only: can it be imported here?)
    except ImportError:
        pytest.skip("pypylon could not be installed here, so the pylon backend cannot be exercised")
    processes.env = dict(ros_env, PYLON_CAMEMU="1")
    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=pylon",
        "-p",
        "device:=''",
        "-p",
        "frame_rate:=10.0",
        "-p",
        "exposure_us:=5000.0",
    )
    images = Watch(ros_node, Image, "/lprf/image_raw", qos_profile_sensor_data, keep=True)
    msgs = images.wait_for_all(lambda m: len(m) >= 3)
    assert msgs[0].encoding == "mono8" and msgs[0].width > 0 and msgs[0].height > 0


def test_set_camera_info_checks_and_replaces_the_model(folder, processes, ros_node):
    from sensor_msgs.srv import SetCameraInfo

    processes.start(
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=folder",
        "-p",
        f"folder:={folder}",
        "-p",
        "frame_rate:=20.0",
    )
    infos = Watch(ros_node, CameraInfo, "/lprf/camera_info", qos_profile_sensor_data, keep=True)
    assert infos.wait_for_all(bool, 30)[0].k[0] == 0  # uncalibrated until a model arrives
    k = [120.0, 0, 31.5, 0, 121.0, 23.5, 0, 0, 1]
    wrong = call(
        ros_node,
        SetCameraInfo,
        "/lprf/camera/set_camera_info",
        SetCameraInfo.Request(camera_info=CameraInfo(width=640, height=480, k=k, d=[0.0] * 5)),
    )
    assert not wrong.success and "64x48" in wrong.status_message
    zero = call(
        ros_node,
        SetCameraInfo,
        "/lprf/camera/set_camera_info",
        SetCameraInfo.Request(camera_info=CameraInfo(width=64, height=48)),
    )
    assert not zero.success and "focal" in zero.status_message
    ok = call(
        ros_node,
        SetCameraInfo,
        "/lprf/camera/set_camera_info",
        SetCameraInfo.Request(camera_info=CameraInfo(width=64, height=48, k=k, d=[0.01] * 5)),
    )
    assert ok.success
    assert infos.wait_for_all(lambda m: m[-1].k[0] == 120.0)[-1].k[4] == 121.0
