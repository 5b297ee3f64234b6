"""The geometry and photometry of a virtual LPRF. Defaults: the thesis rig (Basler daA2500-14uc, 12 mm
lens, ~630 mm from the table axis, scanning volume 300 mm diameter x 150 mm). Every field can be
overridden, from Python or as `section.field=value` strings on the command line."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .camera import PinholeCamera, SimParameterError
from .scene import rodrigues, rot_x, rot_y


@dataclass
class CameraPlacement:
    """Where the camera stands, in the table frame: it looks at a point on the axis at `look_height`
    from `distance` away along its optical axis, depressed by `depression_deg` below the horizontal."""

    distance: float = 0.630
    depression_deg: float = 20.0
    look_height: float = 0.060
    roll_deg: float = 0.0


@dataclass
class AxisPlacement:
    """The table axis relative to its nominal pose (vertical through the look-at point): shifted by
    `offset_x`, `offset_y` (m) and tilted about the rig frame's x and y axes, for rigs whose table is not
    where the camera looks or whose axis is not perfectly vertical."""

    offset_x: float = 0.0
    offset_y: float = 0.0
    tilt_x_deg: float = 0.0
    tilt_y_deg: float = 0.0


@dataclass
class LaserConfig:
    """The laser plane: by default vertical, containing the table axis, turned `azimuth_deg` from the
    camera's direction (the triangulation angle). The diode sits in the plane `source_distance` from the
    axis at `source_height`. The sheet's cross-section is Gaussian with standard deviation `sigma`.
    `peak_dn`: the noise-free pixel value of the line centre on a white surface facing the diode at the
    axis. `plane_offset` shifts the plane along its normal; `tilt_deg` turns it about the line where it
    meets the horizontal plane through the source (a plane that misses the axis)."""

    azimuth_deg: float = 30.0
    source_distance: float = 0.500
    source_height: float = 0.300
    sigma: float = 0.00025
    fan_angle_deg: float = 70.0
    peak_dn: float = 180.0
    plane_offset: float = 0.0
    tilt_deg: float = 0.0
    speckle_contrast: float = 0.0
    speckle_grain_px: float = 1.5


@dataclass
class SensorConfig:
    """Photometry, optics and noise. `ambient_dn`: value of a white surface under the room light alone."""

    ambient_dn: float = 60.0
    black_level_dn: float = 2.0
    electrons_per_dn: float = 40.0
    read_noise_dn: float = 0.8
    shot_noise: bool = True
    pixel_format: str = "mono8"  # mono8, rgb8, bayer_rggb8
    laser_green_crosstalk: float = 0.08
    supersampling: int = 4
    optics_blur_px: float = 1.0  # Gaussian sigma of the lens point-spread function (lens and focus)


PIXEL_FORMATS = ("mono8", "rgb8", "bayer_rggb8")


@dataclass
class Rig:
    width: int = 2592
    height: int = 1944
    focal_length_mm: float = 12.0
    pixel_pitch_um: float = 2.2
    k1: float = -0.08
    k2: float = 0.12
    p1: float = 0.0004
    p2: float = -0.0003
    k3: float = 0.0
    camera_placement: CameraPlacement = field(default_factory=CameraPlacement)
    axis: AxisPlacement = field(default_factory=AxisPlacement)
    laser: LaserConfig = field(default_factory=LaserConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    table_radius: float = 0.175

    # ---- derived geometry -------------------------------------------------------------------------
    def camera(self) -> PinholeCamera:
        return PinholeCamera.from_sensor(
            self.width,
            self.height,
            self.focal_length_mm,
            self.pixel_pitch_um,
            k1=self.k1,
            k2=self.k2,
            p1=self.p1,
            p2=self.p2,
            k3=self.k3,
        )

    def camera_from_rig(self) -> np.ndarray:
        """4x4 transform from the rig frame (the nominal table frame: origin where the nominal axis meets
        the table top, z up) to the camera optical frame."""
        pl = self.camera_placement
        dep = np.radians(pl.depression_deg)
        look = np.array([0.0, 0.0, pl.look_height])
        # The camera stands on the -x side of the axis, looking along +x and down.
        forward = np.array([np.cos(dep), 0.0, -np.sin(dep)])
        centre = look - pl.distance * forward
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        roll = np.radians(pl.roll_deg)
        r_right = np.cos(roll) * right + np.sin(roll) * down
        r_down = np.cross(forward, r_right)
        rotation = np.stack([r_right, r_down, forward])  # rows: camera axes in the rig frame
        m = np.eye(4)
        m[:3, :3] = rotation
        m[:3, 3] = -rotation @ centre
        return m

    def rig_from_table(self) -> np.ndarray:
        """The physical table frame (z along the real axis) may be shifted and tilted against the nominal one."""
        m = np.eye(4)
        m[:3, :3] = rot_x(np.radians(self.axis.tilt_x_deg)) @ rot_y(np.radians(self.axis.tilt_y_deg))
        m[:3, 3] = [self.axis.offset_x, self.axis.offset_y, 0.0]
        return m

    def laser_source_and_plane(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Laser diode position and the plane (unit normal n, offset d: n.x + d = 0), in the rig frame."""
        lc = self.laser
        az = np.radians(lc.azimuth_deg)
        # The camera looks along +x; the laser looks along +x turned by the azimuth about z.
        toward_axis = np.array([np.cos(az), np.sin(az), 0.0])
        source = -lc.source_distance * toward_axis + np.array([0.0, 0.0, lc.source_height])
        normal = np.array([-np.sin(az), np.cos(az), 0.0])
        tilt_axis = toward_axis
        normal = rodrigues(tilt_axis, np.radians(lc.tilt_deg)) @ normal
        source = source + lc.plane_offset * normal
        return source, normal, -float(normal @ source)

    def validate(self) -> PinholeCamera:
        cam = self.camera()
        s = self.sensor
        if s.pixel_format not in PIXEL_FORMATS:
            raise SimParameterError(
                f"pixel_format '{s.pixel_format}' is unknown; use one of {', '.join(PIXEL_FORMATS)}"
            )
        if not (1 <= s.supersampling <= 16):
            raise SimParameterError(f"sensor.supersampling={s.supersampling}: use 1 to 16 samples per pixel side")
        if self.laser.sigma <= 0:
            raise SimParameterError(f"laser.sigma={self.laser.sigma} m: the sheet width must be positive")
        if not (0 < self.laser.fan_angle_deg < 180):
            raise SimParameterError("laser.fan_angle_deg must be between 0 and 180")
        if self.camera_placement.distance <= 0:
            raise SimParameterError("camera_placement.distance must be positive")
        for name in ("peak_dn", "speckle_contrast", "speckle_grain_px"):
            if getattr(self.laser, name) < 0:
                raise SimParameterError(f"laser.{name} must not be negative")
        if not (0 <= self.laser.speckle_contrast <= 1):
            raise SimParameterError("laser.speckle_contrast must be in [0, 1]")
        for name in ("ambient_dn", "black_level_dn", "read_noise_dn", "optics_blur_px"):
            if getattr(s, name) < 0:
                raise SimParameterError(f"sensor.{name} must not be negative")
        if s.electrons_per_dn <= 0:
            raise SimParameterError("sensor.electrons_per_dn must be positive")
        # The camera centre is the table-frame point that maps to the camera origin.
        centre = np.linalg.inv(self.camera_from_rig())[:3, 3]
        _, n, d = self.laser_source_and_plane()
        if abs(n @ centre + d) < 0.005:
            raise SimParameterError(
                f"the laser plane passes {abs(n @ centre + d) * 1000:.1f} mm from the camera centre: the camera "
                "would see the plane edge-on and cannot triangulate; turn the laser (laser.azimuth_deg) away "
                "from the camera's direction"
            )
        return cam

    # ---- overrides --------------------------------------------------------------------------------
    def with_overrides(self, overrides: dict) -> "Rig":
        """A copy with `{'laser.sigma': 0.0003, 'width': 648, ...}` applied; unknown names are an error."""
        rig = dataclasses.replace(
            self,
            camera_placement=dataclasses.replace(self.camera_placement),
            axis=dataclasses.replace(self.axis),
            laser=dataclasses.replace(self.laser),
            sensor=dataclasses.replace(self.sensor),
        )
        for key, value in overrides.items():
            target, name = rig, key
            if "." in key:
                section, name = key.split(".", 1)
                if section not in _SECTIONS:
                    raise SimParameterError(
                        f"unknown parameter section '{section}' in '{key}'; sections: {', '.join(_SECTIONS)}"
                    )
                target = getattr(rig, section)
            fields = {f.name: f for f in dataclasses.fields(target)}
            if name not in fields or isinstance(
                getattr(target, name), (CameraPlacement, AxisPlacement, LaserConfig, SensorConfig)
            ):
                raise SimParameterError(f"unknown parameter '{key}'; known: {', '.join(sorted(parameter_names()))}")
            current = getattr(target, name)
            try:
                value = type(current)(value) if not isinstance(current, bool) else _as_bool(value)
            except (TypeError, ValueError):
                raise SimParameterError(f"parameter '{key}' takes a {type(current).__name__}, not {value!r}") from None
            setattr(target, name, value)
        return rig

    def scaled(self, factor: float) -> "Rig":
        """The same rig with the sensor binned by `factor` (e.g. 0.25 for fast test data)."""
        return self.with_overrides(
            {
                "width": int(round(self.width * factor)),
                "height": int(round(self.height * factor)),
                "pixel_pitch_um": self.pixel_pitch_um / factor,
            }
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_SECTIONS = ("camera_placement", "axis", "laser", "sensor")


def parameter_names() -> list[str]:
    rig = Rig()
    names = []
    for f in dataclasses.fields(rig):
        if f.name in _SECTIONS:
            names += [f"{f.name}.{g.name}" for g in dataclasses.fields(getattr(rig, f.name))]
        else:
            names.append(f.name)
    return names


def _as_bool(value):
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ValueError(value)
