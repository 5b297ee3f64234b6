"""Random rigs of the virtual LPRF, for the campaign that shows the calibration works on any rig (issue 15,
item 5; bench/bench_rigs.py), and named hard cases for the tests.

A rig is drawn as a dict of named parameters (`draw_parameters`), every one from a wide range (RANGES),
then built (`build_rig`) into a Rig and a SessionPlan (how its calibration session and cube scan are
taken), then checked (`check_rig`): the camera sees the cube at every scan angle and the laser line on
it, the boards of all three calibration sets can be placed (whole in view, the laser line across the
laser boards and lit), the board on the table stays in view with corners far enough apart at every
table angle, the line on the cube at least MIN_LINE_PEAK_DN high and MIN_LINE_SNR times the noise of the
laser-off-subtracted image. A rig that fails is drawn again (`draw_rig`, a bounded number of tries).

"In view" means seen through the lens (calibration_set.in_view): a strong barrel with k2 < 0 folds back
beyond the field of view, where the distortion polynomial maps points far outside it into the image; the
first campaign placed a board there, which the renderer then did not see.

Geometry first, pixels second: the camera distance, the camera's elevation over the table plane, the
axis tilt and offset, and how much of the image the cube's sweep fills are drawn; the focal length in
pixels follows from the fill, the focal length in mm is drawn within what the pixel-pitch range allows.
Distortion is drawn as k1, k2 in normalised coordinates, as a lens has them, so that a strong barrel
(-10 % to -25 % at the image corner) comes with a wide field of view, as it does in lenses (drawn at the
image corner instead, the first campaign got long lenses with -10 % barrel, whose calibration is
ill-conditioned and which no lens has). Line width, lens blur and speckle grain are drawn in pixels of the sensor
the rig is rendered at (laser.sigma = sigma_px * Z / f_px at the look point).

Rendering cost: `max_pixels` caps the rendered sensor. The drawn resolution (640x480 to 4096x3000) and
pixel pitch are kept as the nominal sensor; the rendered one is binned from it (same optics and field of
view, pitch / factor), and everything drawn in pixels (line sigma, blur, grain, board squares' minimum
size) refers to the rendered pixels, which are what the tracker and the corner detector see. The draw's
checks judge every rig at one size (DRAW_CHECK_PIXELS, or the cap if smaller), so a larger cap renders the
same rigs larger."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from lprf.errors import LprfError
from lprf.fileio import plain

from . import scene as scenes
from .camera import PinholeCamera, SimParameterError
from .render import Renderer
from .rig import AxisPlacement, CameraPlacement, LaserConfig, Rig, SensorConfig


class InvalidRig(LprfError):
    """A drawn rig that cannot be used (the camera would not see what it must); the message says why."""


# The ranges every rig is drawn from (the list, and what a physically sensible rig needs).
RANGES = {
    "width": (640, 4096),
    "height": (480, 3000),  # px, the nominal sensor
    "pixel_pitch_um": (1.2, 10.0),  # admissible; the focal length decides within it
    "focal_length_mm": (3.5, 50.0),
    "camera_distance_m": (0.30, 1.50),  # camera centre to the look point
    "elevation_deg": (15.0, 65.0),  # the camera's elevation over the table plane
    "axis_tilt_toward_deg": (-35.0, 35.0),  # + : the axis's top leans toward the camera
    "axis_tilt_side_deg": (-5.0, 5.0),
    "axis_offset_x_m": (-0.03, 0.03),
    "axis_offset_y_m": (-0.02, 0.02),
    "camera_roll_deg": (-15.0, 15.0),
    "look_height_m": (0.03, 0.07),
    "scene_fill": (0.35, 0.85),  # the cube's sweep over the image's limiting side
    "k1": (-0.55, 0.10),  # radial distortion, normalised image coordinates
    "tangential": (-0.0008, 0.0008),
    "board_cols": (5, 14),
    "board_rows": (4, 10),
    "square_mm": (8.0, 40.0),
    "camera_views": (12, 24),
    "camera_fill": (0.35, 0.80),
    "camera_max_tilt_deg": (30.0, 55.0),
    "laser_azimuth_deg": (15.0, 60.0),  # the sheet's angle from the view, either side
    "laser_tilt_deg": (-8.0, 8.0),
    "plane_offset_mm": (-10.0, 10.0),
    "source_distance_m": (0.30, 0.90),
    "source_height_m": (0.10, 0.60),
    "fan_angle_deg": (50.0, 90.0),
    "sigma_px": (0.8, 5.0),
    "optics_blur_px": (0.3, 2.0),
    "speckle_contrast": (0.0, 0.6),
    "speckle_grain_px": (1.0, 3.0),
    "laser_poses": (3, 6),
    "laser_tilt_range_deg": (20.0, 40.0),
    "laser_crossing": (-0.7, 0.7),
    "table_views": (5, 12),
    "table_span_deg": (120.0, 360.0),
    "ambient_dn": (8.0, 250.0),  # white (albedo 1) under room light; squares 0.85 of it
    "peak_dn": (40.0, 700.0),  # laser on white facing the diode at the axis
    "electrons_per_dn": (4.0, 80.0),
    "read_noise_dn": (0.3, 3.0),
    "black_level_dn": (0.0, 8.0),
}
LASER_MODES = ("plain", "diagonal", "anywhere", "mixed")
CUBE_SWEEP_ANGLES = np.radians(np.arange(0, 360, 15))
MIN_SQUARE_PX = 10.0  # chessboard squares in the rendered image at the working distance
MIN_CHARUCO_SQUARE_PX = 28.0  # ChArUco: the markers' bits need ~3 px each
MIN_TABLE_CORNER_SPACING_PX = 7.0
MIN_LINE_PEAK_DN = 30.0  # the laser line's peak in the image on the cube, above the background
MIN_LINE_SNR = 8.0  # ... and over the noise of the laser-off-subtracted image there
MAX_WHITE_DN = 215.0  # the board's white squares leave room for the laser line (~40 DN) below 255
CHECK_WIDTH_PX = 240  # the quick render that checks the laser line on the cube


@dataclass
class SessionPlan:
    """How one rig's calibration session and cube scan are taken (the options of render_calibration_set)."""

    board: tuple  # (cols, rows, square m), squares
    charuco_marker: float  # m; 0: chessboard
    camera_views: int
    camera_distance: tuple  # m
    camera_edge_fraction: float  # this fraction of the camera views slid to touch an image edge or corner
    camera_max_tilt_deg: float
    laser_poses: int
    laser_plan: object  # calibration_set.LaserPosePlan
    laser_mode: str
    table_angles: tuple  # deg
    cube_angles: tuple  # deg, the scan
    seed: int

    def calibration_set_kwargs(self) -> dict:
        """Keyword arguments of render_calibration_set(rig, out, **kwargs)."""
        return {
            "board": self.board,
            "camera_views": self.camera_views,
            "laser_poses_count": self.laser_poses,
            "table_angles": self.table_angles,
            "seed": self.seed,
            "charuco_marker": self.charuco_marker,
            "camera_distance": self.camera_distance,
            "camera_edge_fraction": self.camera_edge_fraction,
            "camera_max_tilt_deg": self.camera_max_tilt_deg,
            "laser_plan": self.laser_plan,
        }

    def to_dict(self) -> dict:
        data = {
            k: getattr(self, k)
            for k in (
                "board",
                "charuco_marker",
                "camera_views",
                "camera_distance",
                "camera_edge_fraction",
                "camera_max_tilt_deg",
                "laser_poses",
                "laser_mode",
                "table_angles",
                "cube_angles",
                "seed",
            )
        }
        data["laser_plan"] = self.laser_plan.to_dict()
        return plain(data)


@dataclass
class DrawnRig:
    name: str
    rig: Rig  # the rig as rendered (binned to max_pixels)
    plan: SessionPlan
    parameters: dict  # the drawn parameters (nominal sensor)
    derived: dict  # what follows from them: render size, focal length px, k1 k2, sigma m, ...

    @property
    def key(self) -> str:
        """A short hash of everything that decides the renders (the cache key)."""
        text = json.dumps(plain({"rig": self.rig.to_dict(), "plan": self.plan.to_dict()}), sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:10]

    def describe(self) -> str:
        p, d, r = self.parameters, self.derived, self.rig
        cols, rows, square = self.plan.board
        board = f"{cols}x{rows} squares of {square * 1000:.1f} mm " + (
            f"ChArUco ({self.plan.charuco_marker * 1000:.1f} mm markers)" if self.plan.charuco_marker else "chessboard"
        )
        lines = [
            f"{self.name}: sensor {p['width']}x{p['height']} rendered {r.width}x{r.height} (x{d['render_scale']:.3f}), "
            f"f {r.focal_length_mm:.1f} mm = {d['f_px']:.0f} px, pitch {p['pixel_pitch_um']:.2f} um; corner distortion "
            f"{d['corner_distortion'] * 100:+.1f} % (k1 {r.k1:+.4f} k2 {r.k2:+.4f}), cube sweep fills "
            f"{p['scene_fill']:.0%}",
            f"  camera {p['camera_distance_m'] * 1000:.0f} mm away, elevation {p['elevation_deg']:.0f} deg (depression "
            f"{r.camera_placement.depression_deg:.0f}), roll {p['camera_roll_deg']:+.0f}; axis tilted "
            f"{p['axis_tilt_toward_deg']:+.0f} deg toward the camera, {p['axis_tilt_side_deg']:+.1f} sideways, offset "
            f"({p['axis_offset_x_m'] * 1000:+.0f}, {p['axis_offset_y_m'] * 1000:+.0f}) mm",
            f"  board {board}, {d['square_px']:.0f} px a square at the axis; {self.plan.camera_views} camera views at "
            f"{self.plan.camera_distance[0] * 1000:.0f}-{self.plan.camera_distance[1] * 1000:.0f} mm"
            + (f", {self.plan.camera_edge_fraction:.0%} at the image edges" if self.plan.camera_edge_fraction else "")
            + (", partly out of view" if self.plan.charuco_marker else ""),
            f"  laser {p['laser_azimuth_deg']:+.0f} deg from the view, tilt {p['laser_tilt_deg']:+.1f} deg, offset "
            f"{p['plane_offset_mm']:+.1f} mm; line sigma {p['sigma_px']:.2f} px ({r.laser.sigma * 1000:.3f} mm), blur "
            f"{r.sensor.optics_blur_px:.2f} px, speckle {r.laser.speckle_contrast:.2f}; {self.plan.laser_poses} laser "
            f"poses ({self.plan.laser_mode}), {len(self.plan.table_angles)} table views over "
            f"{p['table_span_deg']:.0f} deg",
            f"  ambient {r.sensor.ambient_dn:.0f} DN (white squares {d['white_dn']:.0f}), laser peak "
            f"{r.laser.peak_dn:.0f} DN "
            f"(line ~{d['line_peak_dn']:.0f} DN on the cube), {r.sensor.electrons_per_dn:.1f} e-/DN, read noise "
            f"{r.sensor.read_noise_dn:.2f} DN",
        ]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return plain(
            {
                "name": self.name,
                "key": self.key,
                "parameters": self.parameters,
                "derived": self.derived,
                "rig": self.rig.to_dict(),
                "plan": self.plan.to_dict(),
            }
        )


# ---- drawing ---------------------------------------------------------------------------------------
def _uniform(rng, name):
    lo, hi = RANGES[name]
    return float(rng.uniform(lo, hi))


def _log_uniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def draw_parameters(rng: np.random.Generator) -> dict:
    """One rig's parameters, each from its range (RANGES), without checking that they go together."""
    p = {}
    width = int(round(_log_uniform(rng, *RANGES["width"])))
    aspect = float(rng.choice([4 / 3, 5 / 4, 3 / 2, 16 / 9, 4096 / 3000, 1.2]))
    height = int(np.clip(round(width / aspect), *RANGES["height"]))
    p["width"], p["height"] = width, height
    p["camera_distance_m"] = _log_uniform(rng, *RANGES["camera_distance_m"])
    p["elevation_deg"] = _uniform(rng, "elevation_deg")
    p["axis_tilt_toward_deg"] = _uniform(rng, "axis_tilt_toward_deg") if rng.random() < 0.7 else 0.0
    p["axis_tilt_side_deg"] = _uniform(rng, "axis_tilt_side_deg")
    p["axis_offset_x_m"] = _uniform(rng, "axis_offset_x_m")
    p["axis_offset_y_m"] = _uniform(rng, "axis_offset_y_m")
    p["camera_roll_deg"] = _uniform(rng, "camera_roll_deg") if rng.random() < 0.5 else 0.0
    p["look_height_m"] = _uniform(rng, "look_height_m")
    p["scene_fill"] = _uniform(rng, "scene_fill")
    p["focal_length_u"] = float(rng.random())  # where in the admissible focal-length range (see build_rig)
    kind = rng.random()
    lo, hi = RANGES["k1"]
    # k1 in normalised coordinates, as lenses have it: the distortion at the image corner then grows with the
    # field of view (strong barrel, -10 to -25 % at the corner, from a strong k1 on a wide lens).
    p["k1"] = (
        float(rng.uniform(lo, -0.25))
        if kind < 0.4
        else float(rng.uniform(-0.25, 0.0))
        if kind < 0.85
        else float(rng.uniform(0.0, hi))
    )
    p["k2_share"] = float(rng.uniform(-0.2, 0.5))
    p["p1"], p["p2"] = (float(x) for x in rng.uniform(*RANGES["tangential"], 2))
    p["charuco"] = bool(rng.random() < 0.25)
    cols = int(rng.integers(RANGES["board_cols"][0], RANGES["board_cols"][1] + 1))
    rows = int(rng.integers(RANGES["board_rows"][0], min(RANGES["board_rows"][1], cols - 1) + 1))
    if not p["charuco"] and (cols + rows) % 2 == 0:  # the table step needs an odd total (no 180-degree ambiguity)
        rows = rows + 1 if rows + 1 < cols and rows < RANGES["board_rows"][1] else rows - 1
    p["board_cols"], p["board_rows"] = cols, rows
    p["square_mm"] = _log_uniform(rng, *RANGES["square_mm"])
    p["camera_views"] = int(rng.integers(RANGES["camera_views"][0], RANGES["camera_views"][1] + 1))
    p["camera_fill"] = _uniform(rng, "camera_fill")
    p["camera_depth_ratio"] = float(rng.uniform(1.3, 1.8))
    p["camera_edges"] = bool(rng.random() < 0.4)
    p["camera_max_tilt_deg"] = _uniform(rng, "camera_max_tilt_deg")
    p["laser_azimuth_deg"] = _uniform(rng, "laser_azimuth_deg") * (1 if rng.random() < 0.7 else -1)
    p["laser_tilt_deg"] = _uniform(rng, "laser_tilt_deg") if rng.random() < 0.5 else 0.0
    p["plane_offset_mm"] = _uniform(rng, "plane_offset_mm") if rng.random() < 0.5 else 0.0
    p["source_distance_m"] = _uniform(rng, "source_distance_m")
    p["source_height_m"] = _uniform(rng, "source_height_m")
    p["fan_angle_deg"] = _uniform(rng, "fan_angle_deg")
    p["sigma_px"] = _log_uniform(rng, *RANGES["sigma_px"])
    p["optics_blur_px"] = _uniform(rng, "optics_blur_px")
    p["speckle_contrast"] = _uniform(rng, "speckle_contrast") if rng.random() < 0.75 else 0.0
    p["speckle_grain_px"] = _uniform(rng, "speckle_grain_px")
    p["laser_mode"] = str(rng.choice(LASER_MODES, p=[0.3, 0.25, 0.25, 0.2]))
    p["laser_poses"] = int(rng.integers(RANGES["laser_poses"][0], RANGES["laser_poses"][1] + 1))
    p["laser_tilt_range_deg"] = _uniform(rng, "laser_tilt_range_deg")
    p["laser_rolls"] = [float(x) for x in rng.uniform(-40, 40, p["laser_poses"])]
    p["laser_crossings"] = [float(x) for x in rng.uniform(*RANGES["laser_crossing"], p["laser_poses"])]
    p["laser_heights"] = [float(x) for x in rng.permutation(np.linspace(-1, 1, p["laser_poses"]))]
    p["table_views"] = int(rng.integers(RANGES["table_views"][0], RANGES["table_views"][1] + 1))
    p["table_span_deg"] = min(_uniform(rng, "table_span_deg"), 360.0)
    p["table_start_deg"] = float(rng.uniform(0, 360))
    p["ambient_dn"] = _log_uniform(rng, *RANGES["ambient_dn"])
    p["peak_dn"] = _log_uniform(rng, *RANGES["peak_dn"])
    p["electrons_per_dn"] = _log_uniform(rng, *RANGES["electrons_per_dn"])
    p["read_noise_dn"] = _log_uniform(rng, *RANGES["read_noise_dn"])
    p["black_level_dn"] = _uniform(rng, "black_level_dn")
    p["seed"] = int(rng.integers(0, 2**31 - 1))
    return p


def render_scale(width: int, height: int, max_pixels: int | None = None) -> float:
    """The binning factor that keeps a width x height sensor within max_pixels (1: no cap)."""
    if not max_pixels or width * height <= max_pixels:
        return 1.0
    return float(np.sqrt(max_pixels / (width * height)))


def _normalised_extent(rig: Rig) -> tuple:
    """The largest |x/z| and |y/z| of the cube's vertices over a turn (the cube on the real axis), from the
    camera's pinhole: the field of view the cube's sweep needs."""
    verts = scenes.frustum_cube().vertices()
    cam_from_table = rig.camera_from_rig() @ rig.rig_from_table()
    pts = []
    for a in CUBE_SWEEP_ANGLES:
        turned = verts @ scenes.rot_z(a).T
        pts.append(turned @ cam_from_table[:3, :3].T + cam_from_table[:3, 3])
    pts = np.vstack(pts)
    if np.any(pts[:, 2] <= 0.05):
        raise InvalidRig("the cube is behind or too near the camera")
    return float(np.max(np.abs(pts[:, 0] / pts[:, 2]))), float(np.max(np.abs(pts[:, 1] / pts[:, 2])))


def build_rig(p: dict, max_pixels: int | None = None, name: str = "rig", cube_angles: int = 12) -> DrawnRig:
    """The Rig and SessionPlan of a parameter dict (draw_parameters, or a preset). Raises InvalidRig when
    the parameters cannot make a rig (no admissible focal length, a folding distortion...)."""
    from .calibration_set import LaserPosePlan

    p = dict(p)
    scale = render_scale(p["width"], p["height"], max_pixels)
    width, height = int(round(p["width"] * scale)), int(round(p["height"] * scale))
    toward = p["axis_tilt_toward_deg"]
    depression = p["elevation_deg"] - toward
    if not -5.0 <= depression <= 75.0:
        raise InvalidRig(
            f"camera depression {depression:.0f} deg (elevation {p['elevation_deg']:.0f}, axis tilt "
            f"{toward:+.0f} toward the camera) out of -5..75"
        )
    placement = CameraPlacement(
        distance=p["camera_distance_m"],
        depression_deg=depression,
        look_height=p["look_height_m"],
        roll_deg=p["camera_roll_deg"],
    )
    axis = AxisPlacement(
        offset_x=p["axis_offset_x_m"],
        offset_y=p["axis_offset_y_m"],
        tilt_x_deg=p["axis_tilt_side_deg"],
        tilt_y_deg=-toward,
    )
    geometry = Rig(camera_placement=placement, axis=axis)
    ex, ey = _normalised_extent(geometry)
    f_nominal = p["scene_fill"] * min(p["width"] / 2 / ex, p["height"] / 2 / ey)
    f_lo = max(RANGES["focal_length_mm"][0], RANGES["pixel_pitch_um"][0] * f_nominal / 1000)
    f_hi = min(RANGES["focal_length_mm"][1], RANGES["pixel_pitch_um"][1] * f_nominal / 1000)
    if f_lo > f_hi:
        raise InvalidRig(
            f"no lens fits: {f_nominal:.0f} px focal length needs {f_nominal * 1.2e-3:.1f}-"
            f"{f_nominal * 1e-2:.1f} mm, outside {RANGES['focal_length_mm']} mm"
        )
    f_mm = float(np.exp(np.log(f_lo) + p.get("focal_length_u", 0.5) * (np.log(f_hi) - np.log(f_lo))))
    pitch = f_mm * 1000 / f_nominal
    p["pixel_pitch_um"] = pitch
    f_px = f_nominal * scale
    r2 = (np.hypot(width / 2, height / 2) / f_px) ** 2
    # k2_share > 0: k2 against k1 (a barrel lens's usual k1 < 0 < k2), in normalised coordinates.
    k1 = p["k1"]
    k2 = -p["k2_share"] * k1
    corner = k1 * r2 + k2 * r2**2
    z = p["camera_distance_m"]
    laser = LaserConfig(
        azimuth_deg=p["laser_azimuth_deg"],
        source_distance=p["source_distance_m"],
        source_height=p["source_height_m"],
        sigma=p["sigma_px"] * z / f_px,
        fan_angle_deg=p["fan_angle_deg"],
        peak_dn=p["peak_dn"],
        plane_offset=p["plane_offset_mm"] / 1000,
        tilt_deg=p["laser_tilt_deg"],
        speckle_contrast=p["speckle_contrast"],
        speckle_grain_px=p["speckle_grain_px"],
    )
    sensor = SensorConfig(
        ambient_dn=p["ambient_dn"],
        black_level_dn=p["black_level_dn"],
        electrons_per_dn=p["electrons_per_dn"],
        read_noise_dn=p["read_noise_dn"],
        optics_blur_px=p["optics_blur_px"],
    )
    rig = Rig(
        width=width,
        height=height,
        focal_length_mm=f_mm,
        pixel_pitch_um=pitch / scale,
        k1=float(k1),
        k2=float(k2),
        p1=p["p1"],
        p2=p["p2"],
        k3=0.0,
        camera_placement=placement,
        axis=axis,
        laser=laser,
        sensor=sensor,
    )
    try:
        rig.validate()
    except SimParameterError as exc:
        raise InvalidRig(str(exc)) from None

    # The session: the board, where the camera views are held, the laser boards, the table angles.
    cols, rows, square = p["board_cols"], p["board_rows"], p["square_mm"] / 1000
    square_px = square * f_px / z
    extent = max(cols * square * f_px / width, rows * square * f_px / height)  # board / image at distance 1 m
    near = float(np.clip(extent / p["camera_fill"], 0.5 * z, 1.2 * z))
    far = float(min(near * p["camera_depth_ratio"], 1.3 * z))
    if far <= near:
        far = near * 1.05
    marker = round(0.75 * square, 6) if p["charuco"] else 0.0
    mode = p["laser_mode"]
    n = p["laser_poses"]
    if mode == "plain":
        rolls, crossings = (), ()
    elif mode == "diagonal":
        rolls, crossings = tuple("diagonal" if k % 2 == 0 else "antidiagonal" for k in range(n)), ()
    elif mode == "anywhere":
        rolls, crossings = tuple(p["laser_rolls"]), tuple(p["laser_crossings"])
    else:
        rolls = ("diagonal",) + tuple(p["laser_rolls"][1:])
        crossings = (0.0,) + tuple(p["laser_crossings"][1:])
    # Away from the default ('plain') the boards are also held higher and lower in the plane, so that the
    # poses' lines lie apart.
    heights = (
        () if mode == "plain" else tuple(float(h) * min(0.6 * rows * square, 0.04) for h in p["laser_heights"][:n])
    )
    laser_plan = LaserPosePlan(tilt_deg=p["laser_tilt_range_deg"], rolls=rolls, crossings=crossings, heights=heights)
    span = p["table_span_deg"]
    count = p["table_views"]
    if span >= 330:
        table = p["table_start_deg"] + np.arange(count) * 360.0 / count
    else:
        table = p["table_start_deg"] + np.linspace(0, span, count)
    table_angles = tuple(float(round(a % 360.0, 3)) for a in table)
    cube = tuple(float(a) for a in np.arange(cube_angles) * 360.0 / cube_angles)
    plan = SessionPlan(
        (cols, rows, square),
        marker,
        p["camera_views"],
        (near, far),
        0.5 if p["camera_edges"] else 0.0,
        p["camera_max_tilt_deg"],
        n,
        laser_plan,
        mode,
        table_angles,
        cube,
        p["seed"] % 100_000,
    )
    blur_factor = p["sigma_px"] / np.hypot(p["sigma_px"], p["optics_blur_px"])
    derived = {
        "render_scale": scale,
        "render_size": [width, height],
        "f_px": f_px,
        "f_px_nominal": f_nominal,
        "k1": float(k1),
        "k2": float(k2),
        "corner_distortion": float(corner),
        "field_radius": float(np.sqrt(r2)),
        "sigma_m": laser.sigma,
        "square_px": square_px,
        "white_dn": 0.85 * p["ambient_dn"] + p["black_level_dn"],
        "depression_deg": depression,
        "line_peak_dn": p["peak_dn"] * 0.75 * blur_factor,
        "line_sigma_image_px": float(np.hypot(p["sigma_px"], p["optics_blur_px"])),
    }
    return DrawnRig(name, rig, plan, dict(p), derived)


# ---- checks ----------------------------------------------------------------------------------------
def _in_image(cam: PinholeCamera, pts: np.ndarray, margin: float) -> bool:
    from .calibration_set import in_view

    return bool(np.all(in_view(cam, pts, margin)))


def check_rig(drawn: DrawnRig, quick_render: bool = True, min_square_sigmas: float = 0.0) -> None:
    """Raises InvalidRig unless the rig's session and scan can be taken: see the module's docstring.
    `min_square_sigmas` > 0 also refuses boards whose squares (at the axis) are narrower than that many
    sigmas of the line in the image (a board chosen for the line, as a laser step that keeps only points
    inside white squares needs); 0: any board."""
    from .calibration_set import session_poses

    rig, plan, d = drawn.rig, drawn.plan, drawn.derived
    renderer = Renderer(rig)
    cam = renderer.camera
    cols, rows, square = plan.board
    need = MIN_CHARUCO_SQUARE_PX if plan.charuco_marker else MIN_SQUARE_PX
    if d["square_px"] < need:
        raise InvalidRig(f"board squares {d['square_px']:.1f} px at the axis (< {need:g}): too small to detect")
    if min_square_sigmas and d["square_px"] < min_square_sigmas * d["line_sigma_image_px"]:
        raise InvalidRig(
            f"board squares {d['square_px']:.1f} px at the axis, under {min_square_sigmas:g} line sigmas "
            f"({d['line_sigma_image_px']:.2f} px)"
        )
    if d["white_dn"] > MAX_WHITE_DN:
        raise InvalidRig(f"white squares at {d['white_dn']:.0f} DN leave no room for the laser line")
    if d["line_peak_dn"] < MIN_LINE_PEAK_DN:
        raise InvalidRig(f"laser line ~{d['line_peak_dn']:.0f} DN on the cube: too dim to see")
    # The cube in view at every scan angle and over the sweep.
    cube = scenes.cube_scene(table_radius=rig.table_radius)
    verts = scenes.frustum_cube().vertices()
    margin = 0.02 * min(cam.width, cam.height)
    for a in np.unique(np.concatenate([np.radians(plan.cube_angles), CUBE_SWEEP_ANGLES])):
        pose = renderer.object_poses(cube, a)[0]
        if not _in_image(cam, verts @ pose[:3, :3].T + pose[:3, 3], margin):
            raise InvalidRig(f"the cube leaves the image at table angle {np.degrees(a):.0f} deg")
    # The board lying on the table: whole, with corners apart, at every table angle.
    table = scenes.centred_board_on_table_scene(cols, rows, square, rig.table_radius, plan.charuco_marker)
    obj = table.board.object_points()
    spacing_need = 2.5 * MIN_TABLE_CORNER_SPACING_PX if plan.charuco_marker else MIN_TABLE_CORNER_SPACING_PX
    for a in plan.table_angles:
        pose = renderer.object_poses(table, np.radians(a))[0]
        pts = obj @ pose[:3, :3].T + pose[:3, 3]
        if not _in_image(cam, pts, 8.0):
            raise InvalidRig(f"the board on the table leaves the image at table angle {a:.0f} deg")
        uv = cam.project(pts).reshape(rows - 1, cols - 1, 2)
        spacing = min(
            np.min(np.linalg.norm(np.diff(uv, axis=0), axis=2)), np.min(np.linalg.norm(np.diff(uv, axis=1), axis=2))
        )
        if spacing < spacing_need:
            raise InvalidRig(
                f"the board on the table has corners {spacing:.1f} px apart at {a:.0f} deg (< {spacing_need:g})"
            )
    # The camera and laser boards, drawn exactly as render_calibration_set draws them.
    spec = scenes.BoardSpec("board", cols, rows, square)
    try:
        session_poses(
            renderer,
            spec,
            plan.camera_views,
            plan.laser_poses,
            np.random.default_rng(plan.seed),
            bool(plan.charuco_marker),
            plan.camera_distance,
            None,
            plan.camera_max_tilt_deg,
            laser_plan=plan.laser_plan,
            camera_edge_fraction=plan.camera_edge_fraction,
        )
    except LprfError as exc:
        raise InvalidRig(f"session: {exc}") from None
    if quick_render:
        check_cube_line(drawn)


def check_cube_line(drawn: DrawnRig, angles: int = 4) -> None:
    """A small noise-free render of the cube at a few scan angles: the laser line must be on the cube
    along a good part of its height, bright enough to track."""
    rig = drawn.rig
    factor = min(1.0, CHECK_WIDTH_PX / rig.width)
    small = rig.scaled(factor).with_overrides(
        {"sensor.supersampling": 1, "laser.speckle_contrast": 0.0, "sensor.optics_blur_px": 0.0}
    )
    renderer = Renderer(small)
    cube = scenes.cube_scene(table_radius=rig.table_radius)
    verts = scenes.frustum_cube().vertices()
    blur_factor = drawn.parameters["sigma_px"] / drawn.derived["line_sigma_image_px"]
    counts, peaks = [], []
    for a in np.radians(drawn.plan.cube_angles[:: max(1, len(drawn.plan.cube_angles) // angles)]):
        frame = renderer.render(cube, a, laser_on=True, noise=False)
        line = frame.truth["line"]
        on_cube = np.array([o == "cube" for o in line["object"]], bool)
        pose = renderer.object_poses(cube, a)[0]
        rows = np.ptp(renderer.camera.project(verts @ pose[:3, :3].T + pose[:3, 3])[:, 1])
        counts.append(on_cube.sum() / max(rows, 1.0))
        if on_cube.any():
            peaks.append(np.median(np.asarray(line["laser_dn"])[on_cube]) * blur_factor)
    if np.median(counts) < 0.25:
        raise InvalidRig(f"the laser line covers only {np.median(counts):.0%} of the cube's height in the image")
    if not peaks or np.median(peaks) < MIN_LINE_PEAK_DN:
        raise InvalidRig(f"the laser line on the cube peaks at ~{np.median(peaks) if peaks else 0:.0f} DN: too dim")
    snr = np.median(peaks) / difference_noise_dn(rig, 0.75 * rig.sensor.ambient_dn, np.median(peaks))
    if snr < MIN_LINE_SNR:
        raise InvalidRig(
            f"the laser line on the cube is {snr:.1f} noise sigmas high (< {MIN_LINE_SNR:g}): lost in "
            "the noise (the first campaign's floor was 28 mm RMS on such a rig)"
        )


def difference_noise_dn(rig: Rig, background_dn: float, line_dn: float) -> float:
    """The noise (DN, one sigma) of a laser-on minus laser-off pixel at the line's peak: shot and read noise
    of both frames."""
    s = rig.sensor

    def variance(level):
        return (max(level, 0.0) / s.electrons_per_dn if s.shot_noise else 0.0) + s.read_noise_dn**2

    base = background_dn + s.black_level_dn
    return float(np.sqrt(variance(base) + variance(base + line_dn)))


# The render size the draw's checks judge a rig at (the first campaign's cap): see draw_rig.
DRAW_CHECK_PIXELS = 400_000


def draw_rig(
    rng: np.random.Generator,
    max_pixels: int | None = None,
    name: str = "rig",
    tries: int = 200,
    cube_angles: int = 12,
    quick_render: bool = True,
    min_square_sigmas: float = 0.0,
) -> DrawnRig:
    """A valid random rig: parameters drawn (draw_parameters), built and checked, drawn again when they do
    not make a usable rig, at most `tries` times. `rng`: a numpy Generator (the draw is deterministic for
    its state). The returned rig's `derived['tries']` says how many draws it took.

    The checks judge the rig rendered at min(max_pixels, DRAW_CHECK_PIXELS): so every cap from
    DRAW_CHECK_PIXELS up to the drawn resolution draws the same rigs under the same names, and a rig of the
    0.4 MP campaign can be rendered larger for a figure that needs it. A rig valid at that size that cannot
    be built at `max_pixels` is an error, not drawn again (that would part the draws)."""
    check_pixels = min(max_pixels or DRAW_CHECK_PIXELS, DRAW_CHECK_PIXELS)
    reasons = []
    for attempt in range(1, tries + 1):
        p = draw_parameters(rng)
        try:
            check_rig(build_rig(p, check_pixels, name, cube_angles), quick_render, min_square_sigmas)
        except InvalidRig as exc:
            reasons.append(str(exc))
            continue
        try:
            drawn = build_rig(p, max_pixels, name, cube_angles)
        except InvalidRig as exc:
            raise InvalidRig(
                f"{name}, valid at {check_pixels} px, cannot be built at {max_pixels or 'its drawn'} px: {exc}"
            ) from None
        drawn.derived["tries"] = attempt
        drawn.derived["rejected"] = reasons
        return drawn
    raise InvalidRig(f"no valid rig in {tries} draws; last reasons: " + "; ".join(reasons[-3:]))


def draw_rigs(
    count: int,
    seed: int,
    max_pixels: int | None = None,
    cube_angles: int = 12,
    quick_render: bool = True,
    min_square_sigmas: float = 0.0,
) -> list:
    """`count` valid rigs from one seed, named rig_000, rig_001, ..."""
    rng = np.random.default_rng(seed)
    return [
        draw_rig(
            rng,
            max_pixels,
            f"rig_{i:03d}",
            cube_angles=cube_angles,
            quick_render=quick_render,
            min_square_sigmas=min_square_sigmas,
        )
        for i in range(count)
    ]


# ---- named hard cases ------------------------------------------------------------------------------
BASE_PARAMETERS = {
    "width": 1280,
    "height": 1024,
    "camera_distance_m": 0.6,
    "elevation_deg": 22.0,
    "axis_tilt_toward_deg": 0.0,
    "axis_tilt_side_deg": 0.0,
    "axis_offset_x_m": 0.004,
    "axis_offset_y_m": -0.003,
    "camera_roll_deg": 0.0,
    "look_height_m": 0.05,
    "scene_fill": 0.65,
    "focal_length_u": 0.5,
    "k1": -0.12,
    "k2_share": 0.2,
    "p1": 0.0002,
    "p2": -0.0002,
    "charuco": False,
    "board_cols": 9,
    "board_rows": 6,
    "square_mm": 15.0,
    "camera_views": 16,
    "camera_fill": 0.6,
    "camera_depth_ratio": 1.5,
    "camera_edges": False,
    "camera_max_tilt_deg": 45.0,
    "laser_azimuth_deg": 30.0,
    "laser_tilt_deg": 0.0,
    "plane_offset_mm": 0.0,
    "source_distance_m": 0.5,
    "source_height_m": 0.3,
    "fan_angle_deg": 70.0,
    "sigma_px": 1.5,
    "optics_blur_px": 1.0,
    "speckle_contrast": 0.3,
    "speckle_grain_px": 1.5,
    "laser_mode": "plain",
    "laser_poses": 4,
    "laser_tilt_range_deg": 35.0,
    "laser_rolls": [0.0, 0.0, 0.0, 0.0],
    "laser_crossings": [0.0, 0.0, 0.0, 0.0],
    "laser_heights": [-1.0, 1.0, -0.33, 0.33],
    "table_views": 8,
    "table_span_deg": 360.0,
    "table_start_deg": 0.0,
    "ambient_dn": 60.0,
    "peak_dn": 180.0,
    "electrons_per_dn": 40.0,
    "read_noise_dn": 0.8,
    "black_level_dn": 2.0,
    "seed": 1515,
}

PRESETS = {
    # The line runs along the board's diagonals (alternately), through their centres.
    "diagonal_laser": {"laser_mode": "diagonal", "board_cols": 10, "board_rows": 7, "seed": 1501},
    # A 5x4 board of 10 mm squares held at the working distance: it fills a small part of the image.
    "small_board": {
        "board_cols": 5,
        "board_rows": 4,
        "square_mm": 10.0,
        "camera_fill": 0.9,
        "elevation_deg": 35.0,
        "seed": 1502,
    },
    # A wide line: sigma 4 px.
    "wide_line": {"sigma_px": 4.0, "optics_blur_px": 1.2, "seed": 1503},
    # A wide line with coarse speckle (as campaign rig_007): its centre scatters 0.5 mm on the board, noise
    # that the points average, not a misfit.
    "speckled_wide_line": {
        "sigma_px": 4.4,
        "speckle_contrast": 0.55,
        "speckle_grain_px": 2.0,
        "optics_blur_px": 1.6,
        "seed": 1507,
    },
    # The table axis leans 30 degrees toward the camera (the camera sees the table top steeply).
    "axis_toward_camera": {"axis_tilt_toward_deg": 30.0, "elevation_deg": 50.0, "seed": 1504},
    # A wide-angle lens (the camera 320 mm from the axis) with strong barrel distortion (-20 % at the corner).
    "strong_barrel": {
        "k1": -0.5,
        "k2_share": 0.25,
        "scene_fill": 0.8,
        "camera_distance_m": 0.32,
        "focal_length_u": 0.0,
        "seed": 1505,
    },
    # A faint, speckled line on a brightly lit board (as campaign rig_097): on the black squares it is lost
    # in their noise, which the albedo's division lifts twentyfold.
    "faint_line": {
        "laser_mode": "diagonal",
        "sigma_px": 3.0,
        "speckle_contrast": 0.42,
        "ambient_dn": 150.0,
        "peak_dn": 60.0,
        "seed": 1506,
    },
}


def preset_parameters(name: str) -> dict:
    if name not in PRESETS:
        raise KeyError(f"unknown preset '{name}'; presets: {', '.join(PRESETS)}")
    return {**BASE_PARAMETERS, **PRESETS[name]}


def preset(name: str, max_pixels: int | None = None, cube_angles: int = 12) -> DrawnRig:
    """A named hard case (PRESETS), deterministic; not checked (check_rig does that)."""
    return build_rig(preset_parameters(name), max_pixels, name, cube_angles)
