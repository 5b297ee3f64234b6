"""Precision evaluation: synthetic artifacts with known geometry, rendered scans of the virtual LPRF with
its exact calibration, errors injected into the calibration (they must show, not be absorbed), bad input,
and the Evaluate service over DDS."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from lprf_interfaces.action import Scan
from lprf_interfaces.srv import Evaluate

from lprf import geometry as geo
from lprf.cli import main as lprf_main
from lprf.client import Actions, call
from lprf.errors import LprfError
from lprf.testing import start_virtual_lprf
from lprf_calibration.calibration_file import Calibration, read_calibration
from lprf_inspection.evaluation import Artifact, EvaluationError, evaluate_artifact, evaluate_plane, parse_mapping
from lprf_inspection.evaluation_report import scan_calibration
from lprf_reconstruction.ply import read_ply, write_ply

# Rendered sessions and scans, or subprocesses: make test-fast leaves the module out.
pytestmark = pytest.mark.slow


def sample_artifact(artifact, yaw, shift, noise, rng, per_face=1500, table=True):
    """Points on every face but the base, and on the table around it; the artifact turned by yaw, moved."""
    points = []
    vertices = artifact.vertices
    for k in range(len(artifact.faces)):
        if k == artifact.base:
            continue
        on = [v for v, planes in zip(vertices, artifact.vertex_planes) if k in planes]
        corners = np.array(on)
        weights = rng.dirichlet(np.ones(len(corners)), per_face)
        points.append(weights @ corners)  # inside the (convex) face
    if table:
        r = rng.uniform(0.11, 0.16, 4000)
        a = rng.uniform(0, 2 * np.pi, 4000)
        points.append(np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(4000)]))
    p = np.vstack(points)
    c, s = np.cos(yaw), np.sin(yaw)
    p = p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [shift[0], shift[1], 0]
    return p + rng.normal(0, noise, p.shape)


@settings(max_examples=6, deadline=None)
@given(yaw=st.floats(0, 2 * np.pi), x=st.floats(-0.02, 0.02), y=st.floats(-0.02, 0.02))
def test_cube_faces_are_assigned_automatically_at_any_pose(yaw, x, y):
    artifact = Artifact.frustum()
    points = sample_artifact(artifact, yaw, (x, y), 5e-5, np.random.default_rng(0))
    result = evaluate_artifact(points, artifact)
    assert result["faces_assigned"] == 10
    for group in result["angle_groups"]:
        assert abs(group["mean_deg"] - group["nominal_deg"]) < 0.02 and group["std_deg"] < 0.02
    assert {g["nominal_deg"] for g in result["angle_groups"]} == {45, 60, 90, 135, 180}
    assert len(result["edges"]) == 20 and all(abs(e["error_mm"]) < 0.05 for e in result["edges"])
    assert sorted(round(e["nominal_mm"], 3) for e in result["edges"]) == sorted(
        [150.0] * 8 + [70.0] * 4 + [50.0] * 4 + [69.282] * 4
    )
    assert np.allclose(result["pose"]["translation_mm"][:2], [x * 1000, y * 1000], atol=0.05)


def test_a_scale_error_shows_in_the_edges_and_any_planar_artifact_works():
    artifact = Artifact.from_spec(
        parse_mapping(
            "planes: [[0,0,1,40],[0,0,-1,0],[1,0,0,60],[-1,0,0,60],[0,1,0,30],[0,-1,0,30]]\nbase: 1\nname: box"
        )
    )
    points = sample_artifact(artifact, 0.4, (0.0, 0.01), 5e-5, np.random.default_rng(1)) * 1.005
    result = evaluate_artifact(points, artifact)
    assert result["faces_assigned"] == 6
    errors = {round(e["nominal_mm"]): e["error_mm"] for e in result["edges"]}
    assert errors[120] == pytest.approx(0.6, abs=0.05) and errors[60] == pytest.approx(0.3, abs=0.05)


_ANY_VALUE = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**6), 10**6) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=30,
)
_BOX = [[0, 0, 1, 40], [0, 0, -1, 0], [1, 0, 0, 60], [-1, 0, 0, 60], [0, 1, 0, 30], [0, -1, 0, 30]]


_SIZES = st.dictionaries(
    st.sampled_from(["base_mm", "cuboid_mm", "top_mm", "height_mm"]),
    _ANY_VALUE | st.floats(-1e7, 1e7) | st.integers(-10, 500),
    max_size=4,
)
_PLANES = st.lists(st.lists(st.floats() | st.integers(-(10**9), 10**9), min_size=3, max_size=5), min_size=1, max_size=8)


@settings(max_examples=200, deadline=None)
@given(
    key=st.sampled_from(["planes", "faces", "base", "name", "frustum", "extra"]),
    value=_ANY_VALUE | _SIZES | _PLANES,
    frustum=st.booleans(),
)
def test_any_artifact_spec_is_read_or_refused_with_a_reason(key, value, frustum):
    """A user's artifact spec with any one entry replaced by anything YAML can hold: an artifact, or an
    LprfError naming what to give (never an exception of numpy's, never an assert that -O removes)."""
    spec = {"frustum": {"base_mm": 150, "top_mm": 70}} if frustum else {"planes": _BOX, "base": 1, "name": "box"}
    spec[key] = value
    try:
        artifact = Artifact.from_spec(spec)
    except LprfError as e:
        assert str(e)
        return
    assert len(artifact.vertices) >= 4 and len(artifact.faces) == len(artifact.offsets)
    assert artifact.base is None or 0 <= artifact.base < len(artifact.faces)
    assert np.allclose(np.linalg.norm(artifact.normals, axis=1), 1.0) and np.all(np.isfinite(artifact.offsets))


def test_missing_faces_leave_marked_gaps():
    artifact = Artifact.frustum()
    points = sample_artifact(artifact, 0.2, (0, 0), 5e-5, np.random.default_rng(2))
    top = np.abs(points[:, 2] - 0.090) < 0.001
    result = evaluate_artifact(points[~top], artifact)
    assert result["faces_assigned"] == 9 and not result["faces"][0]["found"]
    gaps = [e for e in result["edges"] if "gap" in e]
    assert len(gaps) == 8 and all("top" in e["gap"] for e in gaps)  # the top ring and the slanted edges


def test_plane_std_and_patches_against_a_known_noise():
    rng = np.random.default_rng(3)
    n = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    e1, e2 = geo.perpendicular_basis(n)
    uv = rng.uniform(-0.1, 0.1, (40000, 2))
    points = uv[:, :1] * e1 + uv[:, 1:] * e2 + 0.3 * n + rng.normal(0, 1e-4, (40000, 1)) * n
    outliers = rng.uniform(-0.1, 0.1, (500, 3))
    result = evaluate_plane(np.vstack([points, outliers]), threshold=0.0005, patch=0.02)
    assert result["std_mm"] == pytest.approx(0.1, rel=0.05)
    assert result["patches"] == 100 and result["patch_std_mm"]["mean"] == pytest.approx(0.1, rel=0.1)
    with pytest.raises(EvaluationError, match="no plane found"):
        evaluate_plane(rng.uniform(-0.1, 0.1, (2000, 3)), threshold=0.0001)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Scans of the virtual LPRF (648x486, noise, laser-off/on pairs) with its exact calibration."""
    out = tmp_path_factory.mktemp("eval")
    scans = {}
    # The laser plane (azimuth 30 degrees) meets the ball bar's spheres only within 14 degrees of table
    # angles 30 and 210: cut densely there.
    ball_angles = ",".join(str(a) for a in [*range(18, 43, 3), *range(198, 223, 3)])
    for kind, angles in (("cube", "0:360:10"), ("table", "0:360:90"), ("ballbar", ball_angles)):
        folder = out / kind
        assert (
            lprf_main(
                ["sim", "render", kind, "--out", str(folder), "--angles", angles, "--scale", "0.25", "--laser", "pair"]
            )
            == 0
        )
        Calibration.from_sim_truth(json.loads((folder / "frame_0000.truth.json").read_text())).write(folder / "c.yaml")
        assert (
            lprf_main(
                ["reconstruct", str(folder), "--calibration", str(folder / "c.yaml"), "--out", str(folder / "scan.ply")]
            )
            == 0
        )
        scans[kind] = folder
    return scans


def evaluate(kind, folder, out, *extra, scan_name="scan.ply"):
    assert lprf_main(["evaluate", kind, str(folder / scan_name), "--out", str(out), *map(str, extra)]) == 0
    return json.loads((out / "figures.json").read_text())


def test_rendered_scans_meet_the_targets(rendered, tmp_path):
    cube = evaluate("cube", rendered["cube"], tmp_path / "cube")
    assert cube["faces_assigned"] == 10 and all(c["pass"] for c in cube["checks"].values()), cube["checks"]
    assert max(abs(e["error_mm"]) for e in cube["edges"]) < 0.2
    for name in ("report.md", "planes.png", "edges.png"):
        assert (tmp_path / "cube" / name).stat().st_size > 0
    assert "Table 5.1" in (tmp_path / "cube" / "report.md").read_text()
    plane = evaluate("plane", rendered["table"], tmp_path / "plane", "--artifact", "patch_mm: 20")
    assert plane["std_mm"] < 0.1 and plane["patches"] > 10  # 648x486: 4x the default rig's pixel footprint
    assert (tmp_path / "plane" / "heatmap.png").read_bytes()[:4] == b"\x89PNG"
    ball = evaluate("ballbar", rendered["ballbar"], tmp_path / "ball", "--calibration", rendered["ballbar"] / "c.yaml")
    assert abs(ball["error_mm"]) < 0.05 and ball["scale_correction"] == pytest.approx(1.0, abs=5e-4)
    corrected = read_calibration(tmp_path / "ball" / "calibration_scale_corrected.yaml")
    assert corrected.lprf["scale_correction"]["factor"] == ball["scale_correction"]


def test_plane_heat_maps_with_and_without_cropping(rendered, tmp_path):
    """Cropping by reprojection (each point back through its cut's angle and the camera model) keeps the
    points the tracker found in the region: against `lprf reconstruct --crop` (the tracker searching only
    the region's rows), an independent path, on a region spanning rows 100.5 to 300.5."""
    folder = rendered["table"]
    exact = read_calibration(folder / "c.yaml")
    width, height = exact.camera.size
    region = {
        "rows": [400.5, 460.5],
        "columns": [-1.0, width],
        "image_fraction": 60 / height,
        "hull": [[-1.0, 400.5], [width, 400.5], [width, 460.5], [-1.0, 460.5]],
    }
    calibration = tmp_path / "region.yaml"
    Calibration(exact.camera, {**exact.lprf, "calibrated_region": region}).write(calibration)
    plane = evaluate("plane", folder, tmp_path / "plane", "--calibration", calibration)
    assert (
        lprf_main(
            [
                "reconstruct",
                str(folder),
                "--calibration",
                str(calibration),
                "--crop",
                "--out",
                str(tmp_path / "cropped.ply"),
            ]
        )
        == 0
    )
    by_tracker = evaluate("plane", tmp_path, tmp_path / "by_tracker", scan_name="cropped.ply")
    cropped = plane["cropped"]
    assert abs(cropped["support_points"] - by_tracker["support_points"]) <= 0.002 * by_tracker["support_points"]
    assert cropped["support_points"] < 0.7 * plane["support_points"]  # 60 of the 110 rows
    assert cropped["std_mm"] == pytest.approx(by_tracker["std_mm"], rel=0.02)
    assert "plane std, cropped (mm)" in plane["checks"]
    for name in ("heatmap.png", "heatmap_cropped.png"):
        assert (tmp_path / "plane" / name).read_bytes()[:4] == b"\x89PNG"
    assert "cropped to the calibrated region" in (tmp_path / "plane" / "report.md").read_text()
    without = evaluate("plane", folder, tmp_path / "without")
    assert "cropped" not in without and "--calibration" in (tmp_path / "without" / "report.md").read_text()


def test_injected_calibration_errors_are_detected(rendered, tmp_path):
    """A 0.5 % scale error and a 0.2 degree laser-plane tilt put into the calibration the scan is
    reconstructed with must fail the checks, not be absorbed by the fits."""
    folder = rendered["cube"]
    exact = read_calibration(folder / "c.yaml")
    for name, error in (("scale", {"scale": 1.005}), ("tilt", {"tilt_deg": 0.2})):
        wrong = tmp_path / f"{name}.yaml"
        exact.with_laser_plane(**error).write(wrong)
        scan = tmp_path / f"{name}.ply"
        assert lprf_main(["reconstruct", str(folder), "--calibration", str(wrong), "--out", str(scan)]) == 0
        assert lprf_main(["evaluate", "cube", str(scan), "--out", str(tmp_path / name)]) == 0
        figures = json.loads((tmp_path / name / "figures.json").read_text())
        failed = [k for k, c in figures["checks"].items() if not c["pass"]]
        assert failed, (name, figures["checks"])


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "lprf.cli", *map(str, args)], capture_output=True, text=True, timeout=120
    )


def test_bad_evaluation_input(rendered, tmp_path):
    few = tmp_path / "few.ply"
    write_ply(few, {"x": np.zeros(10), "y": np.zeros(10), "z": np.zeros(10)})
    noise = tmp_path / "noise.ply"
    xyz = np.random.default_rng(4).uniform(-0.1, 0.1, (3000, 3))
    write_ply(noise, {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]})
    scan = rendered["cube"] / "scan.ply"
    cases = [
        (("plane", few), "at least 50"),
        (("cube", noise), "no plane found"),
        (("plane", noise, "--artifact", "threshold_mm: 0.01"), "no plane found"),
        (("cube", scan, "--artifact", "planes: [[0,0,1,10],[0,0,-1,0],[1,0,0,5],[2,0,0,5]]"), "do not bound"),
        (("cube", scan, "--artifact", "frustum: {base_mm: 50, top_mm: 70}"), "0 < top < base"),
        (("cube", scan, "--artifact", "sides: 3"), "unknown artifact keys"),
        (("plane", scan, "--artifact", "patch_mm: -1"), "patch_mm must be a positive"),
        (("ballbar", rendered["table"] / "scan.ply"), "two spheres"),
        (("ballbar", rendered["ballbar"] / "scan.ply", "--artifact", "radius_mm: 30"), "too close"),
        (("cube", tmp_path / "none.ply"), "cannot be read"),
        (("plane", scan, "--artifact", "[1, 2"), "does not parse"),
    ]
    for args, words in cases:
        result = run("evaluate", *args, "--out", tmp_path / "out")
        assert result.returncode == 2 and words in result.stderr and "Traceback" not in result.stderr, (
            args,
            result.stderr,
        )


def test_evaluate_service(rendered, processes, ros_node, tmp_path):
    roots = json.dumps([str(rendered["cube"]), str(tmp_path)])
    processes.start("-m", "lprf_inspection.node", "--ros-args", "-p", f"allowed_roots:={roots}")
    processes.start(
        "-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={rendered['cube'] / 'c.yaml'}"
    )
    request = Evaluate.Request(kind="cube", scan_path=str(rendered["cube"] / "scan.ply"), output_dir=str(tmp_path))
    reply = call(ros_node, Evaluate, "/lprf/evaluate", request, timeout=60)
    assert reply.success and reply.report_path == str(tmp_path / "report.md"), reply.message
    figures = json.loads(reply.figures_json)
    assert figures["faces_assigned"] == 10 and "checks" in figures
    for request, words in (
        (Evaluate.Request(kind="sphere", scan_path=request.scan_path), "use one of"),
        (Evaluate.Request(kind="cube"), "no scan yet"),
        (Evaluate.Request(kind="cube", scan_path=request.scan_path, output_dir=str(tmp_path.parent)), "outside"),
        (Evaluate.Request(kind="cube", scan_path=str(tmp_path / ".." / "scan.ply")), "outside the folders"),
    ):
        reply = call(ros_node, Evaluate, "/lprf/evaluate", request)
        assert not reply.success and words in reply.message, reply.message


def test_evaluate_service_with_no_scan_path_takes_the_reconstruction_nodes_last_scan(
    rendered, processes, ros_node, tmp_path
):
    """The whole graph: a step scan of the cube, then Evaluate with nothing but the kind. The scan is saved
    first, its report goes beside it, and its calibration is the one the scan was made with."""
    calibration = rendered["cube"] / "c.yaml"
    # As the sim profile scans: laser-off frames subtracted, so that the cube's dim top face keeps its cuts.
    volume = ["-p", "scan.volume_radius_mm:=130.0", "-p", "scan.volume_height_mm:=120.0"]
    start_virtual_lprf(
        processes,
        tmp_path,
        calibration,
        [*volume, "-p", "scan.laser_off:=true"],
        camera=["-p", "laser_off_every:=3"],
        min_peak=15.0,
    )
    roots = json.dumps([str(rendered["cube"]), str(tmp_path)])
    processes.start("-m", "lprf_inspection.node", "--ros-args", "-p", f"allowed_roots:={roots}")
    scans = Actions(ros_node, Scan, "/lprf/scan")
    # 36 cuts, as the demo takes: with 12 the evaluation finds too few of the cube's faces to measure it.
    result = scans.result(
        scans.send(
            Scan.Goal(mode=Scan.Goal.STEP, start_angle=0.0, end_angle=math.radians(350.0), step=math.radians(10.0))
        ),
        timeout=300,
    )
    assert result.success and result.cut_count == 36, result.message
    reply = call(ros_node, Evaluate, "/lprf/evaluate", Evaluate.Request(kind="cube"), timeout=180)
    assert reply.success, reply.message
    report = Path(reply.report_path).parent
    scan = report.parent / (report.name.removesuffix("_cube_evaluation") + ".ply")
    assert report.parent == tmp_path / "scans" and report.name.endswith("_cube_evaluation"), reply.report_path
    assert scan_calibration(scan) == str(calibration) and f"(calibration: {calibration})" in reply.message
    # The report is of that scan (how well a live scan meets the targets is not this test's concern: the
    # rendered scans above are).
    assert json.loads(reply.figures_json)["points"] == len(read_ply(scan)["x"]) == result.point_count
