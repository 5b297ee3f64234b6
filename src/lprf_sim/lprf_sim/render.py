"""The virtual LPRF renderer: what the camera sees of a scene at a table angle, with exact ground truth.

Each pixel value is the mean over the pixel's area of albedo x (ambient + laser irradiance): pixels where
anything changes within a pixel (the laser line, edges, texture) are integrated with S x S samples, the
rest take their centre sample. The laser sheet has a Gaussian cross-section in distance from the plane,
its irradiance falls with distance from the diode and with the cosine of incidence, and it is shadowed
by the scene. Units: metres, radians, digital numbers (DN)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .camera import SimParameterError
from .rig import Rig
from .scene import Hit, Scene, rot_z

# A sample farther than this many sheet sigmas from the laser plane gets no laser light.
LASER_REACH_SIGMAS = 7.0


def sample_offsets(ss: int) -> tuple[np.ndarray, np.ndarray]:
    """ss*ss sample positions in a pixel, stratified both in 2D cells and along each axis (a rotated-grid,
    "n-rooks" pattern): an edge aligned with the pixel grid then sees ss*ss distinct sample positions, so
    its coverage is resolved to 1/ss^2 of a pixel, not 1/ss."""
    n = ss * ss
    k = np.arange(n)
    return (k + 0.5) / n - 0.5, ((k % ss) * ss + k // ss + 0.5) / n - 0.5


@dataclass
class Frame:
    image: np.ndarray  # uint8: HxW (mono8, bayer_rggb8) or HxWx3 (rgb8)
    radiance: np.ndarray  # float64 HxW: noise-free pixel values before quantisation (mono)
    truth: dict


class Renderer:
    def __init__(self, rig: Rig | None = None) -> None:
        self.rig = rig or Rig()
        self.camera = self.rig.validate()
        self.camera_from_rig = self.rig.camera_from_rig()
        self.camera_from_table = self.camera_from_rig @ self.rig.rig_from_table()
        source, normal, offset = self.rig.laser_source_and_plane()
        r = self.camera_from_rig[:3, :3]
        self.laser_source = r @ source + self.camera_from_rig[:3, 3]
        self.laser_normal = r @ normal
        self.laser_d = -float(self.laser_normal @ self.laser_source)
        look = self.camera_from_rig @ np.array([0.0, 0.0, self.rig.camera_placement.look_height, 1.0])
        self._reference_range = float(np.linalg.norm(look[:3] - self.laser_source))
        # The fan's central direction: from the diode toward the axis, projected into the plane.
        toward = look[:3] - self.laser_source
        toward -= (toward @ self.laser_normal) * self.laser_normal
        self._fan_centre = toward / np.linalg.norm(toward)
        self._centre_rays = None

    # ---- geometry -----------------------------------------------------------------------------------
    @property
    def axis_in_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """The table axis: a point (where it meets the table top) and its unit direction (up)."""
        return self.camera_from_table[:3, 3].copy(), self.camera_from_table[:3, 2].copy()

    def object_poses(self, scene: Scene, table_angle: float) -> list[np.ndarray]:
        turn = np.eye(4)
        turn[:3, :3] = rot_z(table_angle)
        table_pose = self.camera_from_table @ turn
        return [table_pose @ o.pose if o.on_table else o.pose for o in scene.objects]

    def trace(
        self, scene: Scene, poses: list[np.ndarray], origins: np.ndarray, dirs: np.ndarray
    ) -> tuple[Hit, np.ndarray]:
        """Nearest hit of each ray among the scene's objects, in the camera frame; also the object index."""
        n = len(dirs)
        best = Hit.empty(n)
        index = np.full(n, -1, np.int32)
        for k, (obj, pose) in enumerate(zip(scene.objects, poses)):
            rot, trans = pose[:3, :3], pose[:3, 3]
            hit = obj.primitive.intersect((origins - trans) @ rot, dirs @ rot)
            closer = hit.t < best.t
            best.t[closer] = hit.t[closer]
            best.normal[closer] = hit.normal[closer] @ rot.T
            best.albedo[closer] = hit.albedo[closer]
            best.face[closer] = hit.face[closer]
            best.texture[closer] = hit.texture[closer]
            index[closer] = k
        return best, index

    def plane_distance(self, points: np.ndarray) -> np.ndarray:
        return points @ self.laser_normal + self.laser_d

    def laser_dn(
        self, scene: Scene, poses: list[np.ndarray], points: np.ndarray, normals: np.ndarray, albedo: np.ndarray
    ) -> np.ndarray:
        """Noise-free laser contribution (DN) at surface points seen by the camera."""
        out = np.zeros(len(points))
        dist = self.plane_distance(points)
        sigma = self.rig.laser.sigma
        near = np.abs(dist) < LASER_REACH_SIGMAS * sigma
        if not np.any(near):
            return out
        p, nrm = points[near], normals[near]
        to_source = self.laser_source - p
        rng = np.linalg.norm(to_source, axis=1)
        toward_source = to_source / rng[:, None]
        cos_i = np.einsum("ij,ij->i", nrm, toward_source)  # normals face the camera: the laser must light that side
        from_source = -toward_source - (-toward_source @ self.laser_normal)[:, None] * self.laser_normal
        from_source /= np.linalg.norm(from_source, axis=1, keepdims=True)
        in_fan = from_source @ self._fan_centre >= np.cos(np.radians(self.rig.laser.fan_angle_deg) / 2)
        lit = (cos_i > 0) & in_fan
        if np.any(lit):
            idx = np.nonzero(lit)[0]
            shadow, _ = self.trace(scene, poses, p[idx] + 1e-7 * nrm[idx], toward_source[idx])
            lit[idx[shadow.t < rng[idx] - 1e-6]] = False
        gauss = np.exp(-0.5 * (dist[near] / sigma) ** 2)
        value = self.rig.laser.peak_dn * albedo[near] * (self._reference_range / rng) * gauss * np.clip(cos_i, 0, None)
        out[near] = np.where(lit, value, 0.0)
        return out

    # ---- rendering ----------------------------------------------------------------------------------
    def _pixel_centre_rays(self):
        if self._centre_rays is None:
            cam = self.camera
            v, u = np.mgrid[0 : cam.height, 0 : cam.width]
            self._centre_rays = cam.pixel_rays(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64))
        return self._centre_rays

    def _shade(self, scene, poses, dirs, laser_on):
        hit, index = self.trace(scene, poses, np.zeros_like(dirs), dirs)
        ok = np.isfinite(hit.t)
        points = np.zeros_like(dirs)
        points[ok] = dirs[ok] * hit.t[ok, None]
        ambient = self.rig.sensor.ambient_dn * hit.albedo
        laser = np.zeros(len(dirs))
        if laser_on:
            laser[ok] = self.laser_dn(scene, poses, points[ok], hit.normal[ok], hit.albedo[ok])
        dist = np.where(ok, self.plane_distance(points), np.inf)
        return hit, index, ambient, laser, dist

    def render(
        self, scene: Scene, table_angle: float = 0.0, laser_on: bool = True, seed: int | None = 0, noise: bool = True
    ) -> Frame:
        cam = self.camera
        h, w = cam.height, cam.width
        poses = self.object_poses(scene, table_angle)
        hit, index, ambient, laser, dist = self._shade(scene, poses, self._pixel_centre_rays(), laser_on)
        unseen = [o.name for k, o in enumerate(scene.objects) if not np.any(index == k)]
        if unseen:
            raise SimParameterError(
                f"{', '.join(unseen)} of the scene is outside the camera's view (or hidden) at "
                f"table angle {np.degrees(table_angle):.1f} deg; move it, or the camera (camera_placement.*)"
            )
        ambient, laser = ambient.reshape(h, w), laser.reshape(h, w)
        key = np.where(index >= 0, index * 4096 + hit.face * 16 + hit.texture, -1).reshape(h, w)
        dist_img = dist.reshape(h, w)
        detail = self._detail_mask(key, dist_img, laser_on)
        ss = self.rig.sensor.supersampling
        if ss > 1 and np.any(detail):
            rows, cols = np.nonzero(detail)
            ou, ov = sample_offsets(ss)
            uv = np.stack([(cols[:, None] + ou[None, :]).ravel(), (rows[:, None] + ov[None, :]).ravel()], axis=1)
            _, _, amb_s, las_s, _ = self._shade(scene, poses, cam.pixel_rays(uv), laser_on)
            ambient[rows, cols] = amb_s.reshape(-1, ss * ss).mean(axis=1)
            laser[rows, cols] = las_s.reshape(-1, ss * ss).mean(axis=1)
        rng = np.random.default_rng(seed)
        if laser_on and self.rig.laser.speckle_contrast > 0:
            laser = laser * self._speckle(rng, (h, w))
        blur = self.rig.sensor.optics_blur_px
        if blur > 0:  # the lens's point-spread function, before the light reaches the pixels' noise
            ambient = ndimage.gaussian_filter(ambient, blur, mode="nearest")
            laser = ndimage.gaussian_filter(laser, blur, mode="nearest")
        radiance = ambient + laser + self.rig.sensor.black_level_dn
        image = self._sensor(radiance, ambient, laser, rng if noise else None)
        truth = self._truth(scene, poses, table_angle, laser_on, key, dist_img)
        return Frame(image, radiance, truth)

    def _detail_mask(self, key, dist, laser_on):
        edges = np.zeros(key.shape, bool)
        dx = key[:, 1:] != key[:, :-1]
        dy = key[1:, :] != key[:-1, :]
        edges[:, 1:] |= dx
        edges[:, :-1] |= dx
        edges[1:, :] |= dy
        edges[:-1, :] |= dy
        if laser_on:
            finite = np.isfinite(dist)
            edges |= finite & (np.abs(dist) < LASER_REACH_SIGMAS * self.rig.laser.sigma)
            sign = np.where(finite, np.sign(dist), 0)
            flip_x = (sign[:, 1:] * sign[:, :-1]) < 0
            flip_y = (sign[1:, :] * sign[:-1, :]) < 0
            edges[:, 1:] |= flip_x
            edges[:, :-1] |= flip_x
            edges[1:, :] |= flip_y
            edges[:-1, :] |= flip_y
        return ndimage.binary_dilation(edges, np.ones((3, 3), bool))

    def _speckle(self, rng, shape):
        """Multiplicative laser speckle: the intensity of a spatially correlated complex Gaussian field
        (fully developed speckle, mean 1), mixed with 1 by the configured contrast."""
        grain = self.rig.laser.speckle_grain_px
        field = ndimage.gaussian_filter(rng.standard_normal(shape), grain) + 1j * ndimage.gaussian_filter(
            rng.standard_normal(shape), grain
        )
        intensity = np.abs(field) ** 2
        intensity /= intensity.mean()
        c = self.rig.laser.speckle_contrast
        return (1.0 - c) + c * intensity

    def _sensor(self, radiance, ambient, laser, rng):
        s = self.rig.sensor
        fmt = s.pixel_format
        if fmt == "mono8":
            channels = radiance[..., None]
        else:
            crosstalk = s.laser_green_crosstalk
            base = ambient + s.black_level_dn
            channels = np.stack([base + laser, base + crosstalk * laser, base + 0.25 * crosstalk * laser], axis=-1)
        if rng is not None:
            if s.shot_noise:
                channels = rng.poisson(np.clip(channels, 0, None) * s.electrons_per_dn) / s.electrons_per_dn
            if s.read_noise_dn > 0:
                channels = channels + rng.normal(0.0, s.read_noise_dn, channels.shape)
        image = np.clip(np.rint(channels), 0, 255).astype(np.uint8)
        if fmt == "mono8":
            return image[..., 0]
        if fmt == "rgb8":
            return image
        bayer = np.empty(image.shape[:2], np.uint8)  # RGGB
        bayer[0::2, 0::2] = image[0::2, 0::2, 0]
        bayer[0::2, 1::2] = image[0::2, 1::2, 1]
        bayer[1::2, 0::2] = image[1::2, 0::2, 1]
        bayer[1::2, 1::2] = image[1::2, 1::2, 2]
        return bayer

    # ---- ground truth -------------------------------------------------------------------------------
    def line_truth(self, scene: Scene, poses: list[np.ndarray], key: np.ndarray, dist: np.ndarray) -> dict:
        """Where the laser plane's centre meets the lit surface, for every image row: the sub-pixel column
        u (distorted image coordinates, at the row's pixel centre v) and the 3D point. Found by bracketing
        the sign change of the distance to the plane between neighbouring pixel centres on one surface,
        then bisection on the continuous ray to machine precision."""
        same = (key[:, 1:] == key[:, :-1]) & (key[:, 1:] >= 0)
        change = same & (np.sign(dist[:, 1:]) != np.sign(dist[:, :-1]))
        rows, cols = np.nonzero(change)
        lo = cols.astype(np.float64)
        hi = lo + 1.0
        f_lo = dist[rows, cols]
        v = rows.astype(np.float64)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            _, _, points, f_mid = self._surface_at(scene, poses, mid, v)
            go_right = np.sign(f_mid) == np.sign(f_lo)
            lo = np.where(go_right, mid, lo)
            hi = np.where(go_right, hi, mid)
        u = 0.5 * (lo + hi)
        hit, index, points, _ = self._surface_at(scene, poses, u, v)
        lit_dn = self.laser_dn(scene, poses, points, hit.normal, hit.albedo)
        # The line's width in the image (Gaussian sigma, px, before pixel integration): the sheet's sigma over
        # the rate of change of plane distance per pixel, widened by the lens blur.
        rate = np.abs(dist[rows, cols + 1] - dist[rows, cols])
        keep = (lit_dn > 0) & np.isfinite(hit.t)
        clearance = self._edge_clearance(key, rows, u)
        names = np.array(scene.names(), dtype=object)
        return {
            "v": v[keep].tolist(),
            "u": u[keep].tolist(),
            "xyz": points[keep].tolist(),
            "object": names[index[keep]].tolist(),
            "face": hit.face[keep].tolist(),
            "laser_dn": lit_dn[keep].tolist(),
            "sigma_px": np.hypot(
                self.rig.laser.sigma / np.maximum(rate[keep], 1e-15), self.rig.sensor.optics_blur_px
            ).tolist(),
            "edge_clearance_px": clearance[keep].tolist(),
        }

    @staticmethod
    def _edge_clearance(key, rows, u):
        """The distance (px) from (u, v) to the nearest pixel centre where the surface changes or the image
        ends: a profile closer to an edge than a few widths is cut, not a whole Gaussian."""
        boundary = np.ones(key.shape, bool)
        inner = key[1:-1, 1:-1]
        boundary[1:-1, 1:-1] = (
            (inner != key[:-2, 1:-1]) | (inner != key[2:, 1:-1]) | (inner != key[1:-1, :-2]) | (inner != key[1:-1, 2:])
        )
        distance = ndimage.distance_transform_edt(~boundary)
        return distance[rows, np.clip(np.rint(u).astype(int), 0, key.shape[1] - 1)]

    def _surface_at(self, scene, poses, u, v):
        dirs = self.camera.pixel_rays(np.stack([u, v], axis=1))
        hit, index = self.trace(scene, poses, np.zeros_like(dirs), dirs)
        points = dirs * np.where(np.isfinite(hit.t), hit.t, 0.0)[:, None]
        return hit, index, points, self.plane_distance(points)

    def _truth(self, scene, poses, table_angle, laser_on, key, dist):
        cam = self.camera
        axis_point, axis_dir = self.axis_in_camera
        truth = {
            "camera": cam.model().to_dict(),
            "laser_plane": {
                "normal": self.laser_normal.tolist(),
                "d": self.laser_d,
                "source": self.laser_source.tolist(),
                "sigma_m": self.rig.laser.sigma,
            },
            "table_axis": {"point": axis_point.tolist(), "direction": axis_dir.tolist()},
            "table_angle_rad": float(table_angle),
            "camera_from_table": self.camera_from_table.tolist(),
            "objects": {o.name: p.tolist() for o, p in zip(scene.objects, poses)},
            "laser_on": bool(laser_on),
            "pixel_format": self.rig.sensor.pixel_format,
            "rig": self.rig.to_dict(),
        }
        if laser_on:
            truth["line"] = self.line_truth(scene, poses, key, dist)
        if scene.board is not None:
            board_pose = poses[scene.names().index(scene.board.object_name)]
            obj = scene.board.object_points()
            pts = obj @ board_pose[:3, :3].T + board_pose[:3, 3]
            uv = cam.project(pts)
            truth["board"] = {
                "cols": scene.board.cols,
                "rows": scene.board.rows,
                "square_m": scene.board.square,
                "marker_m": scene.board.marker,
                "pose": board_pose.tolist(),
                "object_points": obj.tolist(),
                "image_points": uv.tolist(),
                "all_corners_in_view": bool(np.all((uv >= 0) & (uv <= [cam.width - 1, cam.height - 1]))),
            }
        return truth
