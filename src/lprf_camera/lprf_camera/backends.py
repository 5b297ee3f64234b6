"""Camera backends behind one small interface: OpenCV devices, Basler cameras (pypylon), image folders
and the virtual LPRF. Pure Python/numpy; the node (lprf_camera.node) only converts to messages."""

from __future__ import annotations

import abc
import collections
import dataclasses
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from lprf import geometry as geo
from lprf.camera_model import CameraModel
from lprf.errors import LprfError

if TYPE_CHECKING:
    from lprf_sim.scene import Scene

# The longest a sim frame of a turning table waits for the table state that follows its exposure (states
# come at 100 Hz; a loaded machine delays them).
STATE_WAIT_S = 1.0
# Table states a sim camera keeps: 2 s at the table node's highest rate (500 Hz), more than STATE_WAIT_S.
STATES_KEPT = 1000

PIXEL_FORMATS = ("mono8", "rgb8", "bgr8", "bayer_rggb8")


class CameraError(LprfError):
    """The camera cannot deliver (missing, disconnected, misconfigured); the message says why."""


@dataclass
class Settings:
    pixel_format: str = "mono8"
    laser_channel: bool = False  # publish a colour camera's red channel (the laser's) as mono8
    frame_rate: float = 14.0
    exposure_us: float = 0.0  # 0: leave the camera's setting
    gain_db: float = -1.0  # < 0: leave the camera's setting
    roi: tuple = ()  # (x, y, width, height) or empty: the whole sensor


@dataclass
class Frame:
    image: np.ndarray
    encoding: str
    stamp: float | None = None  # seconds, from the camera's clock when it has one
    table_angle: float | None = None  # rad, when the source knows it (folders, the simulator)
    laser_on: bool | None = None


class CameraBackend(abc.ABC):
    def __init__(self, settings: Settings) -> None:
        if settings.pixel_format not in PIXEL_FORMATS:
            raise CameraError(
                f"pixel_format '{settings.pixel_format}' is not supported; use one of {', '.join(PIXEL_FORMATS)}"
            )
        self.settings = settings
        self.laser_on = True

    @abc.abstractmethod
    def open(self) -> str:
        """Opens the source; returns a description. Raises CameraError."""

    @abc.abstractmethod
    def grab(self) -> Frame | None:
        """The next frame (blocking up to about one frame period; the simulator's, of a turning table, up to
        STATE_WAIT_S more); None when none came in time."""

    def close(self) -> None:
        pass

    def interrupt(self) -> None:
        """Ends a wait inside grab() at once: the node is stopping (only the simulator waits on others)."""

    def set_laser(self, on: bool) -> None:
        """Backends that can show the scene without the laser (folders with laser-off images, the
        simulator) obey; a real rig switches the laser by its own line (lprf_camera.laser)."""
        self.laser_on = on

    # Frame stamps in seconds of the system clock (the node's clock) need no mapping to it.
    stamps_on_system_clock = False

    def set_table_state(self, angle: float, velocity: float, stamp: float) -> None:
        """The table's latest state: angle (rad), velocity (rad/s) at stamp (s, system clock). Only the
        simulator needs it."""

    # Conversions shared by every backend: BGR/grey from OpenCV-like sources to the requested format.
    def convert(self, image: np.ndarray) -> tuple:
        s = self.settings
        if s.roi:
            x, y, w, h = s.roi
            if x < 0 or y < 0 or w <= 0 or h <= 0 or y + h > image.shape[0] or x + w > image.shape[1]:
                raise CameraError(f"roi {tuple(s.roi)} does not fit the {image.shape[1]}x{image.shape[0]} image")
            image = image[y : y + h, x : x + w]
        if image.ndim == 2:
            if s.pixel_format in ("mono8", "bayer_rggb8"):
                return np.ascontiguousarray(image), s.pixel_format
            return cv2.cvtColor(
                image, cv2.COLOR_GRAY2RGB if s.pixel_format == "rgb8" else cv2.COLOR_GRAY2BGR
            ), s.pixel_format
        if s.laser_channel:
            return np.ascontiguousarray(image[..., 2]), "mono8"  # OpenCV's BGR: index 2 is red
        if s.pixel_format == "mono8":
            return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), "mono8"
        if s.pixel_format == "rgb8":
            return cv2.cvtColor(image, cv2.COLOR_BGR2RGB), "rgb8"
        if s.pixel_format == "bgr8":
            return np.ascontiguousarray(image), "bgr8"
        raise CameraError("bayer_rggb8 needs a raw Bayer source (a Basler camera or the simulator)")


class Pacer:
    """Releases frames at a fixed rate (for sources that have no rate of their own)."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate
        self.next = time.monotonic()

    def wait(self) -> None:
        delay = self.next - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # the frame rate is the point of pacing
        self.next = max(self.next + self.period, time.monotonic() - self.period)


class OpenCVBackend(CameraBackend):
    """cv2.VideoCapture: a V4L2 device index or path, a video file, a GStreamer pipeline or RTSP URL."""

    def __init__(self, settings: Settings, device: str) -> None:
        super().__init__(settings)
        self.device = device
        self.capture = None

    def open(self) -> str:
        source = int(self.device) if str(self.device).isdigit() else self.device
        capture = cv2.VideoCapture(source)
        if not capture.isOpened():
            raise CameraError(
                f"OpenCV cannot open '{self.device}'; give a device index (0), a path (/dev/video0), "
                "a video file or a stream URL"
            )
        s = self.settings
        if s.frame_rate:
            capture.set(cv2.CAP_PROP_FPS, s.frame_rate)
        if s.exposure_us > 0:
            capture.set(cv2.CAP_PROP_EXPOSURE, s.exposure_us)
        if s.gain_db >= 0:
            capture.set(cv2.CAP_PROP_GAIN, s.gain_db)
        self.capture = capture
        self._is_file = Path(str(self.device)).is_file()
        self._pacer = Pacer(s.frame_rate) if self._is_file else None
        return f"OpenCV {self.device} ({capture.getBackendName()})"

    def grab(self) -> Frame:
        if self._pacer:
            self._pacer.wait()
        ok, image = self.capture.read()
        if not ok:
            if self._is_file:
                raise CameraError(f"end of video file {self.device}")
            raise CameraError(f"OpenCV device {self.device} delivered no frame (disconnected?)")
        image, encoding = self.convert(image)
        return Frame(image, encoding)  # VideoCapture has no portable capture clock: the node stamps on arrival

    def close(self) -> None:
        if self.capture is not None:
            self.capture.release()
            self.capture = None


class FolderBackend(CameraBackend):
    """An image folder with a manifest.yaml (lprf.manifest): each frame with its stamp, table
    angle and laser state; laser off serves a frame's laser_off image."""

    def __init__(self, settings: Settings, folder: str, loop: bool = True) -> None:
        super().__init__(settings)
        self.folder, self.loop = Path(folder), loop
        self.index = 0

    def open(self) -> str:
        from lprf.manifest import read_manifest

        self.manifest = read_manifest(self.folder)
        self._pacer = Pacer(self.settings.frame_rate)
        self._cache = {}
        self.index = 0
        self._loops = 0
        return f"folder {self.folder} ({len(self.manifest.frames)} frames)"

    def _load(self, name):
        image = self._cache.get(name)
        if image is None:
            image = cv2.imread(str(self.folder / name), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise CameraError(f"{self.folder / name} is not a readable image")
            self._cache[name] = image  # a folder is replayed again and again: decode once
        return image

    def grab(self) -> Frame:
        frames = self.manifest.frames
        if self.index >= len(frames):
            if not self.loop:
                raise CameraError(f"the folder {self.folder} has been played to its end (loop is off)")
            self.index = 0
            self._loops += 1
        entry = frames[self.index]
        self.index += 1
        self._pacer.wait()
        name = entry.image if self.laser_on or not entry.laser_off else entry.laser_off
        image, encoding = self.convert(self._load(name))
        period = len(frames) / self.settings.frame_rate
        stamp = None if entry.stamp is None else entry.stamp + self._loops * period
        angle = None if entry.table_angle_deg is None else np.radians(entry.table_angle_deg)
        laser = entry.laser if (self.laser_on or not entry.laser_off) else False
        return Frame(image, encoding, stamp, angle, laser)


class SimBackend(CameraBackend):
    """The virtual LPRF: renders the scene at the current table angle. Rendered frames are cached by
    angle and laser state, so a table standing still costs nothing."""

    def __init__(
        self,
        settings: Settings,
        scene: str = "cube",
        scale: float = 0.25,
        overrides: dict | None = None,
        noise: bool = True,
    ) -> None:
        super().__init__(settings)
        self.scene_name, self.scale, self.overrides, self.noise = scene, scale, overrides or {}, noise
        self._states = collections.deque(maxlen=STATES_KEPT)  # (stamp, angle, velocity), as they arrived
        self._state_arrived = threading.Condition()
        self._interrupted = False
        self.sequence = 0
        self.stale_frames = 0  # frames not rendered: no table state came after their exposure while it turned

    @staticmethod
    def build_scene(name: str) -> Scene:
        from lprf_sim import scene as scenes

        builders = {
            "cube": scenes.cube_scene,
            "table": scenes.table_scene,
            "ballbar": scenes.ballbar_scene,
            "cloth": scenes.cloth_scene,
            "board_on_table": scenes.centred_board_on_table_scene,
        }
        if name not in builders:
            raise CameraError(f"sim scene '{name}' is unknown; use one of {', '.join(builders)}")
        return builders[name]()

    def set_scene(self, name: str) -> None:
        """Shows another scene from the next frame on (e.g. the board for the table-axis step, then the
        object to scan)."""
        self._scene = (name, self.build_scene(name))
        self.scene_name = name

    def open(self) -> str:
        from lprf_sim import Renderer, Rig

        scene = self.build_scene(self.scene_name)
        fmt = (
            "bayer_rggb8"
            if self.settings.pixel_format == "bayer_rggb8"
            else "mono8"
            if self.settings.pixel_format == "mono8" or self.settings.laser_channel
            else "rgb8"
        )
        rig = Rig().with_overrides({**self.overrides, "sensor.pixel_format": fmt})
        if self.scale != 1.0:
            rig = rig.scaled(self.scale)
        self.renderer = Renderer(rig)
        self._scene = (self.scene_name, scene)  # one attribute: the grab thread reads name and scene together
        self._pacer = Pacer(self.settings.frame_rate)
        self._cache = {}
        cam = self.renderer.camera
        return f"virtual LPRF, scene {self.scene_name}, {cam.width}x{cam.height}"

    stamps_on_system_clock = True

    def set_table_state(self, angle: float, velocity: float, stamp: float) -> None:
        with self._state_arrived:
            self._states.append((float(stamp), float(angle), float(velocity)))
            self._state_arrived.notify_all()

    def interrupt(self) -> None:
        with self._state_arrived:
            self._interrupted = True
            self._state_arrived.notify_all()

    def _angle_at(self, t: float) -> float | None:
        """The table's angle at exposure time t. Turning (by its latest state): interpolated between the
        states around t, as the reconstruction does (lprf.geometry.angle_at); the frame waits up to
        STATE_WAIT_S for the state after it, so that a loaded machine, which delays the states, delays the
        frame but does not move it; None when no state around t comes (no frame). At rest: its latest
        angle at once, since a capture, which holds up the node's executor and so its states, comes at rest.
        0 when no table node was ever heard."""
        with self._state_arrived:
            if not self._states:
                return 0.0
            _, angle, velocity = self._states[-1]
            if velocity == 0.0:
                return angle
            self._state_arrived.wait_for(lambda: self._interrupted or self._states[-1][0] >= t, STATE_WAIT_S)
            states = sorted(self._states)
        if states[-1][0] < t:  # no state after the exposure: where the table went from there is unknown
            return None
        stamps, angles, _ = zip(*states)
        return geo.angle_at(stamps, angles, t)

    def grab(self) -> Frame | None:
        self._pacer.wait()
        exposure, laser = time.time(), self.laser_on
        angle = self._angle_at(exposure)
        if angle is None:
            # The table turned and no state told where it was at the exposure (the table node held up or
            # gone): a frame at a guessed angle would carry a false truth downstream. No frame, as a camera
            # that missed one.
            self.stale_frames += 1
            return None
        name, scene = self._scene
        key = (name, round(angle, 6), laser)
        frame = self._cache.get(key)
        if frame is None:
            rendered = self.renderer.render(scene, angle, laser_on=laser, seed=len(self._cache), noise=self.noise)
            image = rendered.image
            if image.ndim == 3:  # the simulator renders RGB
                image = image if self.settings.pixel_format == "rgb8" else image[..., ::-1].copy()
            frame = Frame(
                image,
                "bayer_rggb8"
                if image.ndim == 2 and self.settings.pixel_format == "bayer_rggb8"
                else ("mono8" if image.ndim == 2 else self.settings.pixel_format),
                None,
                angle,
                laser,
            )
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = frame
        return dataclasses.replace(frame, stamp=exposure)

    def camera_model(self) -> CameraModel:
        """The simulator knows its exact calibration."""
        return self.renderer.camera.model()


class PylonBackend(CameraBackend):
    """Basler cameras through pypylon (an optional extra: pip install pypylon). With PYLON_CAMEMU=N set,
    pylon offers N emulated cameras, which need no hardware."""

    def __init__(self, settings: Settings, serial: str = "") -> None:
        super().__init__(settings)
        self.serial = serial
        self.camera = None

    def open(self) -> str:
        try:
            from pypylon import genicam, pylon
        except ImportError:
            raise CameraError("the pylon backend needs pypylon: pip install pypylon (in .venv)") from None
        self._pylon, self._genicam = pylon, genicam
        factory = pylon.TlFactory.GetInstance()
        devices = factory.EnumerateDevices()
        if self.serial:
            devices = [d for d in devices if d.GetSerialNumber() == self.serial]
        if not devices:
            raise CameraError(
                f"no Basler camera{' with serial ' + self.serial if self.serial else ''} found; "
                "check the USB cable (or set PYLON_CAMEMU=1 for an emulated camera)"
            )
        try:
            camera = pylon.InstantCamera(factory.CreateDevice(devices[0]))
            camera.Open()
            self._configure(camera)
            camera.StartGrabbing(pylon.GrabStrategy_LatestImageOnly)
        except genicam.GenericException as exc:
            raise CameraError(f"pylon could not open the camera: {exc}") from None
        self.camera = camera
        self._converter = None
        return f"Basler {devices[0].GetModelName()} {devices[0].GetSerialNumber()}"

    def _configure(self, camera):
        s = self.settings
        nodes = camera.GetNodeMap()

        def set_node(name, value):
            node = nodes.GetNode(name)
            if node is not None and self._genicam.IsWritable(node):
                node.SetValue(value)

        if s.pixel_format in ("mono8", "bayer_rggb8"):
            set_node("PixelFormat", "Mono8" if s.pixel_format == "mono8" else "BayerRG8")
        if s.exposure_us > 0:
            set_node("ExposureTime", float(s.exposure_us))
        if s.gain_db >= 0:
            set_node("Gain", float(s.gain_db))
        set_node("AcquisitionFrameRateEnable", True)
        set_node("AcquisitionFrameRate", float(s.frame_rate))
        if s.roi:
            x, y, w, h = s.roi
            set_node("Width", int(w))
            set_node("Height", int(h))
            set_node("OffsetX", int(x))
            set_node("OffsetY", int(y))

    def grab(self) -> Frame | None:
        pylon = self._pylon
        try:
            result = self.camera.RetrieveResult(
                int(3000 / self.settings.frame_rate) + 100, pylon.TimeoutHandling_Return
            )
        except self._genicam.GenericException as exc:
            raise CameraError(f"the Basler camera stopped delivering: {exc}") from None
        if result is None or not result.IsValid():
            if self.camera.IsCameraDeviceRemoved():
                raise CameraError("the Basler camera was disconnected")
            return None
        try:
            if not result.GrabSucceeded():
                return None
            image = result.GetArray()
            stamp = result.GetTimeStamp() * 1e-9  # camera clock ticks (ns on USB3 cameras)
        finally:
            result.Release()
        if image.ndim == 2 and self.settings.pixel_format in ("mono8", "bayer_rggb8"):
            return Frame(np.ascontiguousarray(image), self.settings.pixel_format, stamp)
        converted, encoding = self.convert(image)
        return Frame(converted, encoding, stamp)

    def close(self) -> None:
        if self.camera is not None:
            try:
                self.camera.StopGrabbing()
                self.camera.Close()
            except self._genicam.GenericException:
                pass
            self.camera = None


BACKENDS = ("opencv", "pylon", "folder", "sim")
