"""Precision evaluation of scans (the thesis's Chapter 5, fully automatic): a plane (RANSAC support
points, least squares, std overall and per square patch), the thesis cube or any convex artifact given as
planes (multi-plane RANSAC, faces assigned automatically, grouped angles, vertices, edge lengths) and a
ball bar (two spheres, the centre distance and the scale correction it implies). Pure numpy/scipy; every
figure comes back in plain dicts for the Markdown/JSON report."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import yaml

from lprf import geometry as geo
from lprf.errors import LprfError
from lprf_sim.artifacts import FRUSTUM_FACES, frustum_planes, polyhedron_vertices

ANGLE_MATCH_DEG = 8.0  # a fitted plane is a face when its normal is this close to the face's
OFFSET_MATCH_M = 0.005  # ... and its offset this close
MIN_POINTS = 50  # points a scan needs at all
MIN_FACE_POINTS = 20  # points a plane needs to be fitted
MAX_SPEC_VALUE = 1e6  # an artifact spec's numbers (mm, or normal components) lie below this
MIN_NORMAL_LENGTH = 1e-6  # ... and its normals are no shorter
# A surface's points cluster well inside the RANSAC threshold (their noise is a fraction of it); points
# near a plane by chance fill it evenly (std = threshold / sqrt(3) = 0.58 threshold).
EVEN_SPREAD = 0.45


class EvaluationError(LprfError):
    pass


def parse_mapping(text: str) -> dict:
    """Artifact parameters given as YAML text (empty: none)."""
    try:
        spec = yaml.safe_load(text) if text and text.strip() else {}
    except yaml.YAMLError as exc:
        raise EvaluationError(f"artifact YAML does not parse: {exc}") from None
    if not isinstance(spec, dict):
        raise EvaluationError("artifact YAML must be a mapping, e.g. 'threshold_mm: 0.5' or 'frustum: {top_mm: 70}'")
    return dict(spec)


@dataclass
class Artifact:
    """A convex artifact standing on the table: planes n . x = h (outward normals, metres) in its own frame
    (z up, z = 0 its base on the table top); `base` is the face that lies on the table."""

    name: str
    normals: np.ndarray
    offsets: np.ndarray
    faces: list
    base: int | None = None
    vertices: np.ndarray = field(init=False)
    vertex_planes: list = field(init=False)

    def __post_init__(self):
        self.normals = np.asarray(self.normals, float)
        self.normals /= np.linalg.norm(self.normals, axis=1, keepdims=True)
        self.offsets = np.asarray(self.offsets, float)
        self.vertices, self.vertex_planes = polyhedron_vertices(self.normals, self.offsets)
        if len(self.vertices) < 4:
            raise EvaluationError(
                f"artifact {self.name}: its planes do not bound a solid (found "
                f"{len(self.vertices)} vertices); give outward normals and offsets"
            )

    @classmethod
    def frustum(
        cls, base_mm: float = 150.0, cuboid_mm: float = 50.0, top_mm: float = 70.0, height_mm: float = 90.0
    ) -> "Artifact":
        normals, offsets = frustum_planes(base_mm / 1000, cuboid_mm / 1000, top_mm / 1000, height_mm / 1000)
        return cls("cube", normals, offsets, list(FRUSTUM_FACES), base=1)

    @classmethod
    def from_spec(cls, spec: dict) -> "Artifact":
        """`frustum: {base_mm, cuboid_mm, top_mm, height_mm}` or `planes: [[nx, ny, nz, h_mm], ...]` with
        optional `faces: [names]` and `base: index`; empty: the thesis cube."""
        unknown = set(spec) - {"frustum", "planes", "faces", "base", "name"}
        if unknown:
            raise EvaluationError(
                f"unknown artifact keys {sorted(unknown)}; use frustum: {{...}} or planes: [...] "
                "(with faces, base, name)"
            )
        if "planes" in spec:
            try:
                rows = np.array(spec["planes"], float)
            except (ValueError, TypeError, OverflowError):
                rows = None
            if (
                rows is None
                or rows.ndim != 2
                or rows.shape[1] != 4
                or len(rows) < 4
                or not np.all(np.abs(rows) < MAX_SPEC_VALUE)
                or np.any(np.linalg.norm(rows[:, :3], axis=1) < MIN_NORMAL_LENGTH)
            ):
                raise EvaluationError(
                    f"artifact planes: give at least 4 rows [nx, ny, nz, offset_mm] of numbers "
                    f"below {MAX_SPEC_VALUE:g}, each normal of length {MIN_NORMAL_LENGTH:g} or more"
                )
            faces = spec.get("faces") or [f"face {k}" for k in range(len(rows))]
            if not isinstance(faces, list) or len(faces) != len(rows):
                raise EvaluationError(f"artifact faces: give a list of {len(rows)} names, one per plane")
            base = spec.get("base")
            if base is not None and (not isinstance(base, int) or isinstance(base, bool) or not 0 <= base < len(rows)):
                raise EvaluationError(
                    f"artifact base: give the index (0 to {len(rows) - 1}) of the plane the artifact stands on"
                )
            return cls(str(spec.get("name", "artifact")), rows[:, :3], rows[:, 3] / 1000, [str(f) for f in faces], base)
        if "faces" in spec or "base" in spec:
            raise EvaluationError("artifact: faces and base go with planes: [...]; the frustum names its own")
        frustum = spec.get("frustum", {}) or {}
        if not isinstance(frustum, dict):
            raise EvaluationError("frustum: give a mapping of base_mm, cuboid_mm, top_mm, height_mm")
        unknown = set(frustum) - {"base_mm", "cuboid_mm", "top_mm", "height_mm"}
        if unknown:
            raise EvaluationError(f"frustum: unknown keys {sorted(unknown)}; use base_mm, cuboid_mm, top_mm, height_mm")
        sizes = {}
        for key, value in frustum.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < MAX_SPEC_VALUE:
                raise EvaluationError(f"frustum {key}: {value!r} is not a size; give millimetres, > 0")
            sizes[key] = float(value)
        artifact = cls.frustum(**sizes)
        artifact.name = str(spec.get("name", artifact.name))
        return artifact

    def edges(self) -> list[tuple[int, int]]:
        """(i, j) vertex pairs sharing two planes."""
        return [
            (i, j)
            for i, j in itertools.combinations(range(len(self.vertices)), 2)
            if len(set(self.vertex_planes[i]) & set(self.vertex_planes[j])) >= 2
        ]


# ---- fitting ------------------------------------------------------------------------------------------
def ransac_plane(
    points: np.ndarray,
    threshold: float,
    min_points: int = MIN_POINTS,
    rng: np.random.Generator | None = None,
    sample: int = 20000,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """RANSAC plane: the hypothesis from 3 random points with the most points within `threshold` (scored on
    a random subsample for speed), then the support points: the inliers of its least-squares refit. Enough
    hypotheses are drawn to hit a plane of min_points with 99 % probability (300 to 3000).
    Returns (support mask, normal, d) with n . x + d = 0, or None when fewer than 3 points."""
    rng = rng or np.random.default_rng(0)
    if len(points) < 3:
        return None
    w = min(min_points / len(points), 0.99)
    iterations = int(np.clip(math.log(0.01) / math.log1p(-(w**3)), 300, 3000))
    scored = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    triples = scored[rng.integers(0, len(scored), (iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    if not ok.any():
        return None
    normals, triples = normals[ok] / norms[ok, None], triples[ok]
    ds = -np.einsum("ij,ij->i", normals, triples[:, 0])
    counts = (np.abs(scored @ normals.T + ds) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, d = normals[best], ds[best]
    for _ in range(2):  # least squares on the support points, then the support of that plane
        support = np.abs(points @ n + d) < threshold
        if support.sum() < 3:
            return None
        n, d = least_squares_plane(points[support])
    return np.abs(points @ n + d) < threshold, n, d


def least_squares_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The plane minimising the squared orthogonal distances (n . x + d = 0, |n| = 1)."""
    n, d, _, _ = geo.fit_plane(points)
    return n, d


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """A sphere: algebraic least squares (x.x + D.x + F = 0, linear), then geometric least squares on
    |x - c| - r from there. Returns (centre, radius, rms residual)."""
    from scipy.optimize import least_squares

    a = np.column_stack([points, np.ones(len(points))])
    b = -np.einsum("ij,ij->i", points, points)
    sol = np.linalg.lstsq(a, b, rcond=None)[0]
    centre = -sol[:3] / 2
    radius = math.sqrt(max(centre @ centre - sol[3], 1e-18))
    fit = least_squares(lambda p: np.linalg.norm(points - p[:3], axis=1) - p[3], np.r_[centre, radius])
    return fit.x[:3], float(fit.x[3]), float(np.sqrt(np.mean(fit.fun**2)))


def multi_plane_ransac(
    points: np.ndarray, threshold: float, max_planes: int, min_points: int, rng: np.random.Generator | None = None
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Planes found one after another, each from the points the earlier ones did not take (the thesis's
    multi-run RANSAC); then every point goes to its nearest plane within the threshold and each plane is
    refitted on its own points (a plane found early takes the strips of its neighbours along their common
    edges). Returns [(indices into points, normal, d)], largest support first."""
    rng = rng or np.random.default_rng(0)
    remaining = np.arange(len(points))
    planes = []
    while len(planes) < max_planes and len(remaining) >= min_points:
        found = ransac_plane(points[remaining], threshold, min_points, rng=rng)
        if found is None or found[0].sum() < min_points:
            break
        support, n, d = found
        if np.std(points[remaining[support]] @ n + d) > EVEN_SPREAD * threshold:
            break  # points filling the threshold evenly lie near a plane by chance: no surface is left
        planes.append((remaining[support], n, d))
        remaining = remaining[~support]
    if not planes:
        return planes
    distance = np.abs(points @ np.array([n for _, n, _ in planes]).T + np.array([d for _, _, d in planes]))
    nearest = np.argmin(distance, axis=1)
    near = distance[np.arange(len(points)), nearest] < threshold
    refitted = []
    for k in range(len(planes)):
        idx = np.flatnonzero(near & (nearest == k))
        if len(idx) >= min_points:
            refitted.append((idx, *least_squares_plane(points[idx])))
    return sorted(refitted, key=lambda p: -len(p[0]))


# ---- plane ----------------------------------------------------------------------------------------------
def evaluate_plane(
    points: np.ndarray,
    threshold: float = 0.0005,
    patch: float = 0.010,
    min_patch_points: int = 10,
    in_region: np.ndarray | None = None,
) -> dict:
    """The thesis's flat-surface experiment (Sec. 5.2): RANSAC support points, the least-squares plane on
    them, the std of their distances to it, overall and per square patch of side `patch` (m) in the plane.
    `in_region` (a mask over the points: seen inside the calibrated region of the image) adds the same
    figures for those points alone, on the same patch grid (the thesis's Figs. 5.6 and 5.7)."""
    _check_points(points, "plane")
    found = ransac_plane(points, threshold)
    if found is None or found[0].sum() < MIN_POINTS:
        raise EvaluationError(
            f"no plane found: fewer than {MIN_POINTS} of {len(points)} points lie within "
            f"{threshold * 1000:g} mm of one plane; is this a scan of a flat surface?"
        )
    support, n, d = found
    basis = np.array(geo.perpendicular_basis(n))
    centre = points[support].mean(axis=0)
    cells = np.floor((points - centre) @ basis.T / patch).astype(int)
    origin = cells[support].min(axis=0)
    shape = tuple(cells[support].max(axis=0) - origin + 1)
    result = {
        "kind": "plane",
        "points": int(len(points)),
        "normal": n.tolist(),
        "d_m": float(d),
        **_plane_statistics(points[support], n, d, cells[support] - origin, shape, min_patch_points),
        "patch_mm": patch * 1000,
        "_grid_origin_mm": (origin * patch * 1000).tolist(),
    }
    if in_region is not None:
        kept = support & in_region
        if kept.sum() < MIN_POINTS:
            result["cropped"] = {"gap": f"only {int(kept.sum())} support points lie in the calibrated region"}
        else:
            n_kept, d_kept = least_squares_plane(points[kept])
            result["cropped"] = _plane_statistics(
                points[kept], n_kept, d_kept, cells[kept] - origin, shape, min_patch_points
            )
    return result


def _plane_statistics(on, n, d, cells, shape, min_patch_points) -> dict:
    """Distances of the points `on` to the plane n . x + d = 0, overall and per patch (cells: their patch
    indices on a grid of `shape`)."""
    distance = on @ n + d
    flat = np.ravel_multi_index(cells.T, shape)
    counts = np.bincount(flat, minlength=int(np.prod(shape)))
    full = counts >= min_patch_points
    mean = np.bincount(flat, distance, counts.size)[full] / counts[full]
    square = np.bincount(flat, distance**2, counts.size)[full] / counts[full]
    grid = np.full(counts.size, np.nan)
    grid[full] = np.sqrt(np.maximum(square - mean**2, 0.0))
    grid = grid.reshape(shape) * 1000
    return {
        "support_points": int(len(on)),
        "std_mm": float(np.std(distance) * 1000),
        "max_abs_mm": float(np.max(np.abs(distance)) * 1000),
        "patches": int(full.sum()),
        "patch_std_mm": {
            "mean": float(np.nanmean(grid)) if full.any() else float("nan"),
            "max": float(np.nanmax(grid)) if full.any() else float("nan"),
        },
        "_grid_mm": grid,
    }


# ---- cube (any convex artifact) ---------------------------------------------------------------------------
def _orient(planes, points):
    """Outward normals: the artifact's inside (the mean of the points on all planes but the largest) lies
    behind every plane."""
    inside = (
        points[np.concatenate([idx for idx, _, _ in planes[1:]])].mean(axis=0)
        if len(planes) > 1
        else points.mean(axis=0)
    )
    oriented = []
    for idx, n, d in planes:
        if n @ inside + d > 0:
            n, d = -n, -d
        oriented.append((idx, n, d))
    return oriented


def _rotation_from_pairs(a1, a2, b1, b2):
    """The rotation taking directions a1, a2 onto b1, b2 (least squares, Kabsch)."""
    h = np.outer(a1, b1) + np.outer(a2, b2) + np.outer(np.cross(a1, a2), np.cross(b1, b2))
    u, _, vt = np.linalg.svd(h)
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:
        vt[-1] *= -1
        r = vt.T @ u.T
    return r


def assign_faces(artifact: Artifact, normals: np.ndarray, offsets: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray]:
    """Assigns fitted planes (outward normals, n . x = offset) to the artifact's faces: the pose (rotation
    tried from every pair of faces onto every pair of fitted planes at the same angle; translation from the
    offsets) under which the most faces match a fitted plane in direction and position. Returns
    ({face: plane}, R, t)."""
    from scipy.optimize import linear_sum_assignment

    m = artifact.normals
    cos_match = math.cos(math.radians(ANGLE_MATCH_DEG))
    best = ((0, 0.0), {}, np.eye(3), np.zeros(3))
    for i, j in itertools.permutations(range(len(normals)), 2):
        fitted = normals[i] @ normals[j]
        if abs(fitted) > 0.99:
            continue
        for a_face, b_face in itertools.permutations(range(len(m)), 2):
            if abs(m[a_face] @ m[b_face] - fitted) > 0.05:
                continue
            r = _rotation_from_pairs(m[a_face], m[b_face], normals[i], normals[j])
            cos = normals @ (m @ r.T).T  # fitted x faces
            rows, cols = linear_sum_assignment(-cos)
            good = cos[rows, cols] > cos_match
            if good.sum() < 3:
                continue
            rows, cols = rows[good], cols[good]
            # Translation: fitted n . x = h_face + n . t for every matched face.
            a, b = normals[rows], offsets[rows] - artifact.offsets[cols]
            t = np.linalg.lstsq(a, b, rcond=None)[0]
            placed = np.abs(a @ t - b) < OFFSET_MATCH_M
            score = (int(placed.sum()), -float(np.sum(np.abs(a @ t - b)[placed])))
            if score > best[0]:
                best = (score, dict(zip(cols[placed].tolist(), rows[placed].tolist())), r, t)
    (count, _), faces, r, t = best
    if count < 3:
        raise EvaluationError(
            f"the fitted planes match fewer than 3 faces of the {artifact.name}; is it the "
            "artifact that was scanned, and are its dimensions right?"
        )
    return faces, r, t


def evaluate_artifact(
    points: np.ndarray, artifact: Artifact, threshold: float = 0.0005, rng: np.random.Generator | None = None
) -> dict:
    """The thesis's cube experiment (Sec. 5.3), automatic: the planes by multi-run RANSAC, each assigned
    to a face; angles between every two faces grouped by their nominal value (Table 5.1); vertices as
    intersections of their faces (a vertex of more than three faces: the mean of every three-face
    solution) and the edge lengths against nominal (Table 5.2). Faces or vertices that cannot be determined
    are reported as gaps."""
    _check_points(points, artifact.name)
    planes = multi_plane_ransac(
        points, threshold, max_planes=len(artifact.faces) + 4, min_points=MIN_FACE_POINTS, rng=rng
    )
    if not planes:
        raise EvaluationError(
            f"no plane found: fewer than {MIN_FACE_POINTS} points lie within {threshold * 1000:g} mm of any plane"
        )
    planes = _orient(planes, points)
    normals = np.array([n for _, n, _ in planes])
    offsets = np.array([-d for _, _, d in planes])
    faces, rotation, translation = assign_faces(artifact, normals, offsets)
    residual = np.full(len(points), np.nan)
    face_rows = []
    for k, name in enumerate(artifact.faces):
        if k not in faces:
            face_rows.append({"face": name, "found": False})
            continue
        idx, n, d = planes[faces[k]]
        r = points[idx] @ n + d
        residual[idx] = r * 1000
        face_rows.append(
            {"face": name, "found": True, "support_points": int(len(idx)), "std_mm": float(np.std(r) * 1000)}
        )
    angles = _angle_groups(artifact, faces, normals)
    vertices, vertex_rows = _vertices(artifact, faces, normals, offsets)
    edges = []
    for i, j in artifact.edges():
        nominal = float(np.linalg.norm(artifact.vertices[i] - artifact.vertices[j]) * 1000)
        row = {"v1": _vertex_name(artifact, i), "v2": _vertex_name(artifact, j), "nominal_mm": nominal}
        if vertices[i] is not None and vertices[j] is not None:
            length = float(np.linalg.norm(vertices[i] - vertices[j]) * 1000)
            row.update(measured_mm=length, error_mm=length - nominal)
        else:
            missing = [_vertex_name(artifact, v) for v in (i, j) if vertices[v] is None]
            row["gap"] = f"vertex {' and '.join(missing)} not determined"
        edges.append(row)
    extra = len(planes) - len(faces)
    return {
        "kind": artifact.name,
        "points": int(len(points)),
        "planes_found": len(planes),
        "faces_assigned": len(faces),
        "faces_total": len(artifact.faces),
        "unassigned_planes": extra,
        "faces": face_rows,
        "angle_groups": angles,
        "vertices": vertex_rows,
        "edges": edges,
        "pose": {"rotation": rotation.tolist(), "translation_mm": (translation * 1000).tolist()},
        "_residual_mm": residual,
    }


def _vertex_name(artifact, i):
    return "V(" + ", ".join(artifact.faces[k] for k in artifact.vertex_planes[i]) + ")"


def _angle_groups(artifact, faces, normals):
    groups = {}
    for a, b in itertools.combinations(sorted(faces), 2):
        nominal = round(math.degrees(math.acos(np.clip(artifact.normals[a] @ artifact.normals[b], -1, 1))), 3)
        measured = math.degrees(math.acos(np.clip(normals[faces[a]] @ normals[faces[b]], -1, 1)))
        groups.setdefault(nominal, []).append(measured)
    return [
        {
            "nominal_deg": nominal,
            "count": len(v),
            "mean_deg": float(np.mean(v)),
            "std_deg": float(np.std(v)),
            "max_error_deg": float(np.max(np.abs(np.array(v) - nominal))),
        }
        for nominal, v in sorted(groups.items())
    ]


def _vertices(artifact, faces, normals, offsets):
    """Each vertex from its faces' fitted planes; more than three faces: the mean of every three-face
    solution (the thesis's middle ring: four planes, four solutions)."""
    out, rows = [], []
    for i, through in enumerate(artifact.vertex_planes):
        name = _vertex_name(artifact, i)
        missing = [artifact.faces[k] for k in through if k not in faces]
        if missing:
            out.append(None)
            rows.append({"vertex": name, "gap": f"face {', '.join(missing)} not found"})
            continue
        solutions = []
        for triple in itertools.combinations(through, 3):
            a = normals[[faces[k] for k in triple]]
            if abs(np.linalg.det(a)) < 1e-3:  # nearly parallel planes: no stable intersection
                continue
            solutions.append(np.linalg.solve(a, offsets[[faces[k] for k in triple]]))
        if not solutions:
            out.append(None)
            rows.append({"vertex": name, "gap": "its planes are degenerate (nearly parallel)"})
            continue
        x = np.mean(solutions, axis=0)
        out.append(x)
        rows.append(
            {
                "vertex": name,
                "position_mm": (x * 1000).tolist(),
                "solutions": len(solutions),
                "spread_mm": float(np.max(np.linalg.norm(np.array(solutions) - x, axis=1)) * 1000),
            }
        )
    return out, rows


# ---- ball bar -------------------------------------------------------------------------------------------
def evaluate_ballbar(
    points: np.ndarray, distance: float = 0.100, radius: float = 0.0125, threshold: float = 0.0005
) -> dict:
    """Two spheres (the table top and points within half a radius of it removed first when there is one):
    the two largest clusters, each fitted
    by algebraic then geometric least squares; the centre distance against nominal and the scale
    correction factor nominal / measured that a calibration would need."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    _check_points(points, "ball bar")
    found = ransac_plane(points, threshold)
    rest = points
    if found is not None and found[0].sum() > 0.2 * len(points):
        _, n, d = found  # the table top, and its rim and stray points near it
        rest = points[np.abs(points @ n + d) > radius / 2]
    # Linked within a sphere diameter: the cuts over one sphere join, the two spheres stay apart.
    if distance < 5 * radius:
        raise EvaluationError(
            f"ball bar: centres {distance * 1000:g} mm apart are too close for spheres of "
            f"{radius * 1000:g} mm to be told apart (need at least 5 radii)"
        )
    pairs = cKDTree(rest).query_pairs(2 * radius, output_type="ndarray")
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(rest), len(rest)))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    order = np.argsort(sizes)[::-1]
    if len(order) < 2 or sizes[order[1]] < MIN_POINTS:
        raise EvaluationError(
            f"the ball bar needs two spheres; found {int(np.sum(sizes >= MIN_POINTS))} cluster(s) of "
            f"at least {MIN_POINTS} points off the table"
        )
    spheres = []
    for label in order[:2]:
        centre, r, rms = fit_sphere(rest[labels == label])
        if not 0.8 * radius < r < 1.25 * radius:
            raise EvaluationError(
                f"ball bar: a sphere fit gave radius {r * 1000:.2f} mm, not about "
                f"{radius * 1000:g} mm; the scan covers too little of the sphere, or radius_mm "
                "is wrong"
            )
        spheres.append(
            {
                "centre_mm": (centre * 1000).tolist(),
                "radius_mm": r * 1000,
                "radius_error_mm": (r - radius) * 1000,
                "rms_mm": rms * 1000,
                "points": int(sizes[label]),
            }
        )
    measured = float(np.linalg.norm(np.subtract(spheres[0]["centre_mm"], spheres[1]["centre_mm"])))
    return {
        "kind": "ballbar",
        "points": int(len(points)),
        "spheres": spheres,
        "nominal_mm": distance * 1000,
        "distance_mm": measured,
        "error_mm": measured - distance * 1000,
        "scale_correction": distance * 1000 / measured,
    }


def _check_points(points, what):
    if len(points) < MIN_POINTS:
        raise EvaluationError(f"{what}: the scan has {len(points)} points; at least {MIN_POINTS} are needed")
