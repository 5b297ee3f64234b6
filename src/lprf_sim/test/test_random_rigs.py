"""The random-rig sampler of the campaign (lprf_sim.random_rigs) and the session options it needs
(lprf_sim.calibration_set): every drawn rig valid, the ranges reached, the draw deterministic, the
named hard cases valid and what they claim, the laser boards placed where a plan says (checked against
the rendered ground truth)."""

import json

import numpy as np
import pytest

from lprf_sim import Renderer, Rig, scene as scenes
from lprf_sim.calibration_set import (
    LaserPosePlan,
    camera_poses,
    laser_line_on_board,
    laser_lit_fraction,
    laser_poses,
    render_calibration_set,
)
from lprf_sim.random_rigs import (
    PRESETS,
    RANGES,
    InvalidRig,
    build_rig,
    check_rig,
    draw_parameters,
    draw_rig,
    draw_rigs,
    preset,
    preset_parameters,
    render_scale,
)

CAP = 400_000


@pytest.fixture(scope="module")
def drawn():
    """40 valid rigs from one seed (the quick cube render skipped: it is tested on its own below)."""
    rng = np.random.default_rng(20)
    return [draw_rig(rng, CAP, f"rig_{i}", quick_render=False) for i in range(40)]


def test_parameters_cover_their_ranges():
    """500 raw draws reach both ends of every continuous range (within 10 % of its span)."""
    rng = np.random.default_rng(1)
    draws = [draw_parameters(rng) for _ in range(500)]
    for name in (
        "width",
        "height",
        "camera_distance_m",
        "elevation_deg",
        "axis_tilt_toward_deg",
        "scene_fill",
        "k1",
        "square_mm",
        "laser_azimuth_deg",
        "sigma_px",
        "optics_blur_px",
        "speckle_contrast",
        "ambient_dn",
        "peak_dn",
        "electrons_per_dn",
        "read_noise_dn",
        "board_cols",
        "board_rows",
        "camera_views",
        "laser_poses",
        "table_views",
        "table_span_deg",
    ):
        lo, hi = RANGES.get(name, (None, None))
        values = np.array([d[name] for d in draws], float)
        if name == "laser_azimuth_deg":
            values = np.abs(values)
        span = hi - lo
        assert values.min() >= lo - 1e-9 and values.max() <= hi + 1e-9, name
        assert values.min() <= lo + 0.1 * span and values.max() >= hi - 0.1 * span, (name, values.min(), values.max())
    modes = {d["laser_mode"] for d in draws}
    assert modes == {"plain", "diagonal", "anywhere", "mixed"}
    assert any(d["charuco"] for d in draws) and any(d["camera_edges"] for d in draws)
    assert any(d["laser_azimuth_deg"] < 0 for d in draws) and any(d["laser_azimuth_deg"] > 0 for d in draws)
    # A chessboard's total of squares is odd (the table step needs to tell its corners apart).
    assert all((d["board_cols"] + d["board_rows"]) % 2 == 1 for d in draws if not d["charuco"])


@pytest.mark.slow
def test_every_drawn_rig_is_valid_and_the_valid_rigs_span_the_ranges(drawn):
    for d in drawn:
        check_rig(d, quick_render=False)  # raises InvalidRig otherwise
        assert d.rig.width * d.rig.height <= CAP * 1.01
        # The sheet's sigma is the drawn width in rendered pixels at the look point.
        assert d.rig.laser.sigma == pytest.approx(
            d.parameters["sigma_px"] * d.parameters["camera_distance_m"] / d.derived["f_px"]
        )
        assert RANGES["focal_length_mm"][0] <= d.rig.focal_length_mm <= RANGES["focal_length_mm"][1]
    p = {
        k: np.array([d.parameters[k] for d in drawn])
        for k, v in drawn[0].parameters.items()
        if not isinstance(v, (list, str))
    }
    assert p["width"].min() < 1000 and p["width"].max() > 2500
    assert p["sigma_px"].min() < 1.2 and p["sigma_px"].max() > 3.5
    corner = np.array([d.derived["corner_distortion"] for d in drawn])
    assert corner.min() < -0.10 and corner.max() > 0.0  # strong barrel (on wide lenses) and pincushion
    assert np.abs(p["axis_tilt_toward_deg"]).max() > 20
    assert p["axis_tilt_toward_deg"].min() < -10 and p["axis_tilt_toward_deg"].max() > 10
    assert p["ambient_dn"].min() < 20 and p["ambient_dn"].max() > 120
    assert p["peak_dn"].min() < 80 and p["peak_dn"].max() > 400
    assert p["square_mm"].min() < 12 and p["square_mm"].max() > 25
    assert p["camera_distance_m"].min() < 0.5 and p["camera_distance_m"].max() > 1.0
    assert p["board_cols"].min() <= 6 and p["board_cols"].max() >= 12
    assert p["charuco"].any() and p["camera_edges"].any()
    assert {d.plan.laser_mode for d in drawn} >= {"plain", "diagonal", "anywhere"}
    assert len({d.key for d in drawn}) == len(drawn)


def test_the_draw_is_deterministic_by_seed():
    a = [d.key for d in draw_rigs(3, seed=5, max_pixels=CAP, quick_render=False)]
    b = [d.key for d in draw_rigs(3, seed=5, max_pixels=CAP, quick_render=False)]
    c = [d.key for d in draw_rigs(3, seed=6, max_pixels=CAP, quick_render=False)]
    assert a == b and a != c
    first = draw_rigs(1, seed=5, max_pixels=CAP, quick_render=False)[0]
    assert first.describe() == draw_rigs(1, seed=5, max_pixels=CAP, quick_render=False)[0].describe()
    assert "sigma" in first.describe() and "board" in first.describe()
    json.dumps(first.to_dict())  # the campaign writes it


def test_every_cap_from_the_campaigns_up_draws_the_same_rigs():
    """The draw's checks judge a rig at one size, so a rig of the 0.4 MP campaign is the same rig when it
    is rendered at 3 MP or at its drawn size (before, the checks ran at the cap: these draws, without the
    cube's quick render, parted from the ninth rig on; the campaign's, with it, from the sixth)."""
    at_cap = draw_rigs(12, seed=0, max_pixels=CAP, quick_render=False)
    for larger in (3_000_000, None):
        again = draw_rigs(12, seed=0, max_pixels=larger, quick_render=False)
        assert [d.parameters for d in again] == [d.parameters for d in at_cap]
    assert all((d.rig.width, d.rig.height) == (d.parameters["width"], d.parameters["height"]) for d in again)


def test_the_render_cap_keeps_the_optics():
    p = dict(preset_parameters("wide_line"), width=4096, height=3000)
    full, capped = build_rig(p), build_rig(p, max_pixels=CAP)
    assert capped.rig.width * capped.rig.height <= CAP
    assert render_scale(4096, 3000, CAP) == pytest.approx(capped.rig.width / 4096, rel=1e-3)
    assert capped.rig.focal_length_mm == pytest.approx(full.rig.focal_length_mm)
    # The same field of view, and the line as wide in rendered pixels as drawn.
    assert capped.rig.camera().fx / capped.rig.width == pytest.approx(full.rig.camera().fx / full.rig.width, rel=2e-3)
    assert capped.rig.laser.sigma * capped.derived["f_px"] == pytest.approx(full.rig.laser.sigma * full.derived["f_px"])


def test_an_impossible_rig_is_refused_with_the_reason():
    with pytest.raises(InvalidRig, match="depression"):
        build_rig(dict(preset_parameters("wide_line"), elevation_deg=15.0, axis_tilt_toward_deg=35.0))
    with pytest.raises(InvalidRig, match="too small"):
        check_rig(build_rig(dict(preset_parameters("wide_line"), square_mm=3.0), CAP), quick_render=False)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_hard_presets_are_valid_and_deterministic(name):
    rig = preset(name, CAP)
    check_rig(rig)  # with the quick render of the laser line on the cube
    assert preset(name, CAP).key == rig.key
    p, r = rig.parameters, rig.rig
    if name == "diagonal_laser":
        assert set(rig.plan.laser_plan.rolls) == {"diagonal", "antidiagonal"}
    elif name == "small_board":
        cols, rows, square = rig.plan.board
        width_m = r.width * p["camera_distance_m"] / rig.derived["f_px"]
        assert cols * square / width_m < 0.15  # the board spans less than a sixth of the image at the axis
    elif name == "wide_line":
        assert p["sigma_px"] == 4.0 and rig.derived["line_sigma_image_px"] > 4.0
    elif name == "axis_toward_camera":
        assert r.axis.tilt_y_deg == -30.0  # the axis's top toward the camera (which looks along +x)
        axis = r.rig_from_table()[:3, 2]
        assert axis[0] < -0.45
    elif name == "strong_barrel":
        cam = r.camera()
        corner = np.array([[cam.width - 1.0, cam.height - 1.0]])
        ray = cam.pixel_rays(corner)[0]
        ideal = np.array([cam.fx * ray[0] + cam.cx, cam.fy * ray[1] + cam.cy])
        shrink = np.linalg.norm(corner[0] - [cam.cx, cam.cy]) / np.linalg.norm(ideal - [cam.cx, cam.cy]) - 1
        assert shrink < -0.15  # barrel: the corner is pulled in by more than 15 %


@pytest.mark.slow
def test_diagonal_laser_line_runs_along_the_board_diagonal_in_the_rendered_truth(tmp_path):
    """The diagonal preset's laser set, rendered small (~320x256): in every pair's ground truth, the line's
    3D points on the board, taken into the board frame, run along one of the board's diagonals through
    its centre."""
    rig = preset("diagonal_laser", max_pixels=82_000)
    kwargs = dict(rig.plan.calibration_set_kwargs(), camera_views=0, table_angles=(), laser_poses_count=3)
    render_calibration_set(rig.rig, tmp_path, log=lambda m: None, **kwargs)
    cols, rows, square = rig.plan.board
    centre = np.array([(cols - 2) / 2 * square, (rows - 2) / 2 * square])
    diagonal = np.arctan2(rows, cols)
    frames = sorted((tmp_path / "laser").glob("laser_*.truth.json"))
    assert len(frames) == 3
    for k, path in enumerate(frames):
        truth = json.loads(path.read_text())
        pose = np.array(truth["board"]["pose"])
        line = truth["line"]
        pts = np.array([x for x, o in zip(line["xyz"], line["object"]) if o == "board"])
        assert len(pts) > 20
        local = (pts - pose[:3, 3]) @ pose[:3, :3]
        assert np.max(np.abs(local[:, 2])) < 1e-9  # on the board's face
        xy = local[:, :2]
        mean = xy.mean(axis=0)
        direction = np.linalg.svd(xy - mean)[2][0]
        angle = np.degrees(np.arctan2(direction[1], direction[0])) % 180
        want = np.degrees(diagonal if k % 2 == 0 else -diagonal) % 180
        assert min(abs(angle - want), 180 - abs(angle - want)) < 1.0
        # Through the board's centre: the centre's distance from the fitted line.
        offset = (centre - mean) - ((centre - mean) @ direction) * direction
        assert np.linalg.norm(offset) < 0.2 * square


def test_laser_plan_crossings_and_rolls_place_the_line(tmp_path):
    rig = Rig().scaled(0.25)
    renderer = Renderer(rig)
    spec = scenes.BoardSpec("board", 9, 6, 0.02)
    plan = LaserPosePlan(rolls=(25.0, -30.0, 0.0), crossings=(0.6, -0.5, 0.0))
    poses = laser_poses(renderer, spec, 3, np.random.default_rng(4), plan)
    half = np.array([spec.cols, spec.rows]) * spec.square / 2
    centre = np.array([(spec.cols - 2) / 2, (spec.rows - 2) / 2]) * spec.square
    for pose, crossing in zip(poses, (0.6, -0.5, 0.0)):
        ends = laser_line_on_board(renderer, pose, spec)
        direction = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
        normal = np.array([-direction[1], direction[0]])
        extent = half @ np.abs(normal)
        assert abs(abs((centre - ends[0]) @ normal) / extent - abs(crossing)) < 0.02
        assert laser_lit_fraction(renderer, pose, spec) >= plan.min_lit_fraction
    # The rolls: the boards' x axes turn against the unrolled placement.
    rolled = [np.degrees(np.arctan2(p[1, 0], p[0, 0])) for p in poses]
    assert rolled[0] - rolled[2] == pytest.approx(25.0, abs=8) and rolled[1] - rolled[2] == pytest.approx(-30.0, abs=8)


def test_camera_views_reach_the_image_edges_when_asked():
    rig = Rig().scaled(0.25)
    renderer = Renderer(rig)
    spec = scenes.BoardSpec("board", 6, 5, 0.02)
    cam = renderer.camera

    def nearest_edge(poses):
        out = []
        for pose in poses:
            uv = cam.project(spec.object_points() @ pose[:3, :3].T + pose[:3, 3])
            out.append(
                min(uv[:, 0].min(), uv[:, 1].min(), cam.width - 1 - uv[:, 0].max(), cam.height - 1 - uv[:, 1].max())
            )
        return np.array(out)

    default = nearest_edge(camera_poses(renderer, spec, 20, np.random.default_rng(2)))
    edges = nearest_edge(camera_poses(renderer, spec, 20, np.random.default_rng(2), edge_fraction=1.0))
    assert edges.min() >= 8.0 and edges.max() < 8.5  # every board touches an edge, whole (the 8 px margin)
    assert np.median(default) > 20
    half = nearest_edge(camera_poses(renderer, spec, 40, np.random.default_rng(3), edge_fraction=0.5))
    assert 0.25 < np.mean(half < 8.5) < 0.75
    wide = nearest_edge(camera_poses(renderer, spec, 20, np.random.default_rng(2), reach=(0.0, 1.0)))
    assert wide.min() >= 8.0
    near = camera_poses(renderer, spec, 5, np.random.default_rng(2), distance=(0.2, 0.25))
    centre = np.array([(spec.cols - 2) / 2 * spec.square, (spec.rows - 2) / 2 * spec.square, 0.0])
    assert all(0.2 - 1e-9 <= (p[:3, :3] @ centre + p[:3, 3])[2] <= 0.25 + 1e-9 for p in near)


def test_default_options_give_the_default_session():
    """The options' defaults are the unchanged session: passing them explicitly changes nothing."""
    renderer = Renderer(Rig().scaled(0.25))
    spec = scenes.BoardSpec("board", 12, 9, 0.015)
    a = camera_poses(renderer, spec, 6, np.random.default_rng(0)) + laser_poses(
        renderer, spec, 3, np.random.default_rng(1)
    )
    b = camera_poses(
        renderer, spec, 6, np.random.default_rng(0), (0.30, 0.55), 50.0, reach=(0.1, 0.9), max_roll_deg=20.0
    ) + laser_poses(renderer, spec, 3, np.random.default_rng(1), None)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_points_outside_the_field_of_view_are_not_in_view_through_a_folding_distortion():
    """Strong barrel with k2 < 0 folds back beyond the field of view: a point 35 degrees off the axis
    projects near the image centre, yet the camera cannot see it (the campaign found a board placed there)."""
    from lprf_sim import PinholeCamera
    from lprf_sim.calibration_set import field_radius, in_view

    cam = PinholeCamera(693, 577, 1352.0, 1352.0, 346.0, 288.0, -1.4267, -1.554)
    point = np.array([[0.7, 0.0, 1.0]])
    uv = cam.project(point)[0]
    assert 0 <= uv[0] < cam.width and 0 <= uv[1] < cam.height  # the polynomial says: in the image
    assert not in_view(cam, point)[0]
    assert np.hypot(346.5, 288.5) / 1352.0 < field_radius(cam) < 0.7  # barrel: wider than the pinhole's field
    inside = np.array([[0.1, 0.05, 1.0]])
    assert in_view(cam, inside)[0]


def test_laser_plan_heights_spread_the_lines_in_the_plane():
    renderer = Renderer(Rig().scaled(0.25))
    spec = scenes.BoardSpec("board", 9, 6, 0.015)
    plain = laser_poses(renderer, spec, 3, np.random.default_rng(1), LaserPosePlan(centre_jitter_m=0.0))
    raised = laser_poses(
        renderer, spec, 3, np.random.default_rng(1), LaserPosePlan(centre_jitter_m=0.0, heights=(-0.03, 0.0, 0.03))
    )
    centre = np.array([(spec.cols - 2) / 2 * spec.square, (spec.rows - 2) / 2 * spec.square, 0.0])
    up = renderer.camera_from_rig[:3, 2]
    for a, b, h in zip(plain, raised, (-0.03, 0.0, 0.03)):
        ca, cb = (p[:3, :3] @ centre + p[:3, 3] for p in (a, b))
        assert abs(renderer.laser_normal @ cb + renderer.laser_d) < 1e-9  # still on the plane
        assert (cb - ca) @ up == pytest.approx(h, abs=2e-3)


def test_a_line_lost_in_the_noise_or_too_dim_is_refused():
    from lprf_sim.random_rigs import check_cube_line, difference_noise_dn

    base = preset_parameters("wide_line")
    noisy = build_rig(dict(base, ambient_dn=200.0, peak_dn=60.0, electrons_per_dn=4.0), max_pixels=82_000)
    assert difference_noise_dn(noisy.rig, 150.0, 40.0) > difference_noise_dn(preset("wide_line").rig, 150.0, 40.0)
    with pytest.raises(InvalidRig, match="noise sigmas"):
        check_cube_line(noisy)
    with pytest.raises(InvalidRig, match="too dim"):
        check_cube_line(build_rig(dict(base, peak_dn=30.0), max_pixels=82_000))
    check_cube_line(build_rig(base, max_pixels=82_000))
