"""A campaign of random rigs (issue 15, item 5): the evidence that the calibration works on any rig.

    source tools/env.sh
    python bench/bench_rigs.py --rigs 200 --seed 0                 # the campaign (hours: renders are cached)
    python bench/bench_rigs.py --rigs 12 --seed 0 --presets        # a shake-out, plus the five named hard cases
    python bench/bench_rigs.py --rigs 200 --seed 0 --jobs 2        # rigs in parallel processes
    python bench/bench_rigs.py --rigs 200 --seed 0 --cached-only   # the report of the rigs rendered so far
    python bench/bench_rigs.py --rigs 12 --seed 0 --min-square-sigmas 7   # boards whose squares hold the line

`--min-square-sigmas K` draws only boards whose squares are at least K line sigmas wide in the image (at
the axis). Default 0: any board of the issue's range (the laser step no longer needs white squares wider
than the line: it divides the board's albedo out).

Each rig is drawn by lprf_sim.random_rigs.draw_rig (every dimension from a wide range, see RANGES
there; invalid rigs are drawn again), then:

1. rendered, once, into --data/<rig>_<key>/ (key: a hash of the rig and its session plan, so a re-run
   skips rendering): its calibration session (camera/, laser/, table/, render_calibration_set with the
   rig's plan) and a cube scan (--cube-angles laser-off/on pairs over a turn, 12 by default: ~5000
   points, the RMS is stable to a few per cent; more angles only cost time);
2. calibrated with lprf as a user does (`lprf calibrate all`, the manifests' boards), the warnings of
   every step collected (from the calibration file and the printed summaries);
3. the cube reconstructed with `lprf reconstruct` (the tracker tuning itself, as a user runs it; the
   board's 3 mm thickness given; cropped to the scan volume, 180 mm radius x 160 mm, `--volume`) with that
   calibration, and with the simulator's exact calibration (Calibration.from_sim_truth): the floor that
   the tracker alone leaves on this rig. When `lprf calibrate all` fails, the steps are run one by one to
   tell which fails (and how good the camera step alone was);
4. calibrated and reconstructed by a plain baseline (in this file): cv2.findChessboardCorners with its
   default flags, cornerSubPix as OpenCV's tutorial (11 px half-window, shrunk to fit inside a square on
   small boards, where it would slide to the neighbouring corner) and cv2.calibrateCamera with its
   defaults (ChArUco boards: cv2's CharucoDetector with its defaults); the laser line as the brightest
   pixel per row of the laser-off-subtracted image refined by a 3-point parabola; the laser points on the
   whole board (black squares too), one unweighted TLS plane through them; the thesis's axis method
   (Sec. 3.5: the axis of each consecutive pair of table views' relative motion, averaged) on the same
   table views; the scan by the same 3-point peak per row, cropped to the same volume of its own table
   frame. Its corner order is made canonical (the dark
   square first) as lprf's is, since a board with an odd total of squares tells that apart;
5. compared with the simulator's truth: the laser plane's normal (deg) and its distance from the camera
   (mm), the table axis's direction (deg) and its position at the table top (mm, across the axis), the
   focal length (%), the cube scan's RMS distance to the true surfaces in the true table frame (mm: the
   scan's table-frame points taken back to the camera through the calibration they were made with, then
   into the simulator's true table frame, so that every calibration error shows) and after a best rigid
   fit to the true surfaces (mm: what is left of the shape), and the ratio of the table-frame RMS to the
   floor's.

Goals (the issue's): on 95 % of rigs the laser normal <= 0.1 deg and offset <= 0.1 mm, the axis <= 0.05 deg
and <= 0.1 mm, the scan within 2.5 x the floor; every rig that misses one is flagged by a warning of lprf's
calibration (a miss with no warning is a 'silent miss'); lprf ahead of the baseline on every figure.

Resolution: rendering costs ~1 s per 0.4 MP frame here, and a rig needs ~80 frames. So every rig is
rendered with its pixel count capped (--max-pixels, 400 000 by default; 0: the drawn resolution): the drawn
sensor (640x480 to 4096x3000, any aspect) keeps its optics and field of view and is binned (pixel pitch /
factor), and everything drawn in pixels (line sigma 0.8-5 px, lens blur, speckle grain, the minimum board
square) refers to the rendered pixels, which are what the tracker and the corner detector see. The px-per-mm
of a capped rig is therefore that of a coarser sensor of the same lens: the figures of a capped 12 MP rig
are those of the same rig binned to 0.4 MP, not better.

Also, per rig: lprf's laser and table steps on the simulator's exact camera model (what each step reaches
once the camera is known, apart from the camera step's error), and every estimate's error over the standard
deviation lprf stated for it (z: the camera's fx, cx, cy, the plane's normal and offset, the axis's
direction and position; |z| near 1 when the stated uncertainty is honest).

Output: per-metric distributions (median, 95th percentile, worst) for lprf and the baseline side by side,
the fraction of rigs meeting each goal, the five worst rigs with their parameters and lprf's warnings, the
count of silent misses, and per-rig times; all per-rig results in --data/results_seed<S>_n<N>.json. A rig
whose calibration (or anything else) raises is recorded with the message, not a crash."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import multiprocessing
import sys
import time
import traceback
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from lprf import geometry as geo
from lprf.cli import main as lprf_main
from lprf.fileio import write_json, write_png
from lprf.manifest import Manifest, ManifestFrame, read_manifest
from lprf_calibration.calibration_file import Calibration, read_calibration
from lprf_reconstruction.core import Model, in_table_frame_of
from lprf_reconstruction.ply import read_ply
from lprf_sim import Renderer, scene as scenes
from lprf_sim.calibration_set import render_calibration_set
from lprf_sim.random_rigs import DRAW_CHECK_PIXELS, PRESETS, draw_rigs, preset

GOALS = {"normal_deg": 0.1, "offset_mm": 0.1, "axis_deg": 0.05, "axis_mm": 0.1, "scan_ratio": 2.5}
GOAL_STEPS = {
    "normal_deg": "laser_plane",
    "offset_mm": "laser_plane",
    "axis_deg": "table_axis",
    "axis_mm": "table_axis",
    "scan_ratio": "",
}  # the calibration file's section whose warnings flag a miss ("" any)
METRICS = [  # key, label, goal key
    ("normal_deg", "laser normal (deg)", "normal_deg"),
    ("offset_mm", "laser offset |d| (mm)", "offset_mm"),
    ("plane_at_table_mm", "laser plane at the table (mm)", None),
    ("plane_tilt_deg", "laser plane's tilt to the axis (deg)", None),
    ("plane_axis_mm", "laser plane's offset from the axis (mm)", None),
    ("axis_deg", "axis direction (deg)", "axis_deg"),
    ("axis_mm", "axis position (mm)", "axis_mm"),
    ("fx_pct", "focal length |fx| (%)", None),
    ("scan_table_mm", "scan RMS, true table frame (mm)", None),
    ("scan_rigid_mm", "scan RMS after rigid fit (mm)", None),
    ("scan_ratio", "scan / exact-calibration floor", "scan_ratio"),
]
PEAK_THRESHOLD_DN = 20.0  # the baseline's 3-point peak: a row's maximum below this is no line
BOARD_THICKNESS_MM = 3.0  # the simulator's board lying on the table (scene.board_on_table_scene)
VOLUME_MM = (180.0, 160.0)  # every scan cropped to this cylinder (radius, height) of its own table frame
VOLUME = f"{VOLUME_MM[0]:g},{VOLUME_MM[1]:g}"
RENDER_SESSION_DONE = "rendered.json"


# ---- rendering (cached) ------------------------------------------------------------------------------
def cached_render_times(folder: Path, key: str):
    """The render times recorded in `folder`'s marker file when it holds this rig's renders, else None."""
    marker = folder / RENDER_SESSION_DONE
    if marker.exists() and json.loads(marker.read_text()).get("key") == key:
        return json.loads(marker.read_text())["times"]
    return None


def render_rig(drawn, folder: Path, log) -> dict:
    """The rig's session and cube scan under `folder`, rendered once (a marker file with the rig's key)."""
    cached = cached_render_times(folder, drawn.key)
    if cached is not None:
        return cached
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "rig.json", drawn.to_dict())
    times = {}
    t = time.perf_counter()
    render_calibration_set(drawn.rig, folder / "session", log=lambda m: None, **drawn.plan.calibration_set_kwargs())
    times["render_session"] = time.perf_counter() - t
    t = time.perf_counter()
    render_scan(drawn, folder / "cube")
    times["render_scan"] = time.perf_counter() - t
    write_json(folder / RENDER_SESSION_DONE, {"key": drawn.key, "times": times})
    log(f"  rendered in {sum(times.values()):.0f} s")
    return times


def render_scan(drawn, out: Path):
    renderer = Renderer(drawn.rig)
    scene = scenes.cube_scene(table_radius=drawn.rig.table_radius)
    out.mkdir(parents=True, exist_ok=True)
    manifest = Manifest()
    seed = drawn.plan.seed * 1000 + 500
    for i, angle in enumerate(drawn.plan.cube_angles):
        stem = f"frame_{i:04d}"
        frame = ManifestFrame(
            image=f"{stem}.png",
            laser_off=f"{stem}_off.png",
            table_angle_deg=float(angle),
            laser=True,
            truth=f"{stem}.truth.json" if i == 0 else None,
        )
        off = renderer.render(scene, math.radians(angle), laser_on=False, seed=seed + 2 * i + 1)
        write_png(out / frame.laser_off, off.image)
        shot = renderer.render(scene, math.radians(angle), laser_on=True, seed=seed + 2 * i)
        write_png(out / frame.image, shot.image)
        if i == 0:
            write_json(out / frame.truth, shot.truth)
        manifest.frames.append(frame)
    manifest.write(out)


# ---- lprf --------------------------------------------------------------------------------------------
def run_lprf(args) -> tuple:
    """`lprf ARGS` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = lprf_main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def lprf_warnings(calibration: Calibration, stdout: str) -> list:
    """Every warning lprf's calibration gave: each step's `warnings` in the file (and the joint refinement's
    when it has them), and the 'warning:' lines of the printed summaries."""
    found = []
    for section in ("camera", "laser_plane", "table_axis", "joint_refinement"):
        data = calibration.lprf.get(section) or {}
        for w in data.get("warnings", []) or []:
            found.append(f"{section}: {w}")
        if section == "joint_refinement" and data and data.get("converged") is False:
            found.append("joint_refinement: did not converge")
    for line in stdout.splitlines():
        text = line.strip()
        if text.lower().startswith("warning"):
            body = text.split(":", 1)[1].strip() if ":" in text else text
            if not any(body in w for w in found):
                found.append(f"printed: {body}")
    return found


def calibration_errors(normal, d, point, direction, k, truth) -> dict:
    plane = truth["laser_plane"]
    n_true, d_true = np.array(plane["normal"]), float(plane["d"])
    table = np.array(truth["camera_from_table"])
    p_true, a_true = table[:3, 3], table[:3, 2]
    k_true = np.array(truth["camera"]["camera_matrix"])
    normal = np.asarray(normal, float)
    # Where the scan is: the point of the true plane nearest the table's centre (the sheet often holds the
    # axis, so the axis may not cross it). The estimated plane's distance from that point is its error in
    # the measured volume; d is taken at the camera's origin, where a tilt about the volume moves it by the
    # working distance times the angle (0.26 mm for 0.05 deg at 0.3 m).
    centre = p_true - (n_true @ p_true + d_true) * n_true
    # The plane against the axis, what a scan's shape depends on: a rigid motion of the camera frame (a
    # principal point off, say) moves plane and axis alike and cancels here. The offset is taken at the
    # estimated axis's point at the height of the true table's centre (the axis point of a calibration is
    # the board's top, BOARD_THICKNESS_MM above the table).
    # Signed, each side turned to the truth's: the sheet often holds the axis, where unsigned angles and
    # distances fold.
    side = np.sign(normal @ n_true) or 1.0
    signed_n, signed_d = side * normal / np.linalg.norm(normal), side * d
    point, direction = np.asarray(point, float), np.asarray(direction, float) / np.linalg.norm(direction)
    direction = direction * (np.sign(direction @ a_true) or 1.0)
    level = point + ((p_true - point) @ direction) * direction
    return {
        "plane_tilt_deg": float(
            abs(
                np.degrees(np.arcsin(np.clip(direction @ signed_n, -1, 1)) - np.arcsin(np.clip(a_true @ n_true, -1, 1)))
            )
        ),
        "plane_axis_mm": float(abs((signed_n @ level + signed_d) - (n_true @ p_true + d_true)) * 1000.0),
        "normal_deg": geo.angle_between_deg(n_true, normal),
        "offset_mm": abs(abs(d) - abs(d_true)) * 1000.0,
        "offset_signed_mm": (abs(d) - abs(d_true)) * 1000.0,
        "plane_at_table_mm": abs(normal @ centre + d) * 1000.0,
        "axis_deg": geo.angle_between_deg(a_true, np.asarray(direction, float)),
        "axis_mm": float(geo.point_line_distance(np.asarray(point, float), p_true, a_true)[0] * 1000.0),
        "fx_pct": abs(k[0][0] / k_true[0, 0] - 1) * 100.0,
        "cx_px": float(k[0][2] - k_true[0, 2]),
        "cy_px": float(k[1][2] - k_true[1, 2]),
    }


def camera_z(calibration: Calibration, truth) -> dict:
    """The camera model's errors over the standard deviations stated for it (fx, cx, cy): about 1 when the
    uncertainty is honest, far above 1 when it claims more than it knows."""
    std, k, k_true = calibration.intrinsic_std, calibration.camera_matrix, np.array(truth["camera"]["camera_matrix"])
    if std is None:
        return {}
    return {
        f"{name}_z": float((k[i, j] - k_true[i, j]) / std[s])
        for name, (i, j), s in (("fx", (0, 0), 0), ("cx", (0, 2), 2), ("cy", (1, 2), 3))
        if std[s] > 0
    }


def stated_z(sections, errors) -> dict:
    """The laser plane's and the axis's errors over the standard deviations their steps stated."""
    laser, std = sections.get("laser_plane") or {}, (sections.get("table_axis") or {}).get("std") or {}
    stated = {
        "normal_deg": laser.get("normal_std_deg"),
        "offset_mm": laser.get("distance_std_mm"),
        "axis_deg": std.get("direction_deg"),
        "axis_mm": std.get("position_mm"),
    }
    return {f"{key}_z": errors[key] / sd for key, sd in stated.items() if sd and key in errors}


def calibration_file_errors(calibration: Calibration, truth) -> dict:
    n, d = calibration.laser_plane
    p, a = calibration.table_axis
    errors = calibration_errors(n, d, p, a, calibration.camera_matrix.tolist(), truth)
    errors.update(camera_z(calibration, truth))
    errors.update(stated_z(calibration.lprf, errors))
    stepwise = (calibration.lprf.get("joint_refinement") or {}).get("stepwise")
    if stepwise:
        try:
            errors["stepwise"] = calibration_errors(
                stepwise["laser_plane"]["normal"],
                stepwise["laser_plane"]["d_m"],
                stepwise["table_axis"]["point_m"],
                stepwise["table_axis"]["direction"],
                stepwise["camera_matrix"],
                truth,
            )
        except (KeyError, TypeError, ValueError):
            pass
    kept = (calibration.lprf.get("joint_refinement") or {}).get("kept")
    if kept:
        errors["kept"] = kept
    return errors


def scan_points_lprf(ply, calibration_path, truth, board_thickness_mm=0.0):
    cloud = read_ply(ply)
    points = np.column_stack([cloud["x"], cloud["y"], cloud["z"]]).astype(np.float64)
    model = Model.from_calibration(read_calibration(calibration_path), board_thickness_mm)
    return in_table_frame_of(model, points, truth["camera_from_table"])


def scan_figures(points, scene) -> dict:
    if len(points) == 0:
        return {"points": 0, "scan_table_mm": math.inf, "scan_rigid_mm": math.inf}
    d = scene.surface_distance(points) * 1000.0
    return {
        "points": int(len(points)),
        "scan_table_mm": float(np.sqrt(np.mean(d**2))),
        "scan_rigid_mm": rigid_fit_rms(points, scene),
    }


def rigid_fit_rms(points, scene, sample=4000) -> float:
    """RMS distance (mm) to the true surfaces after the rigid motion that minimises it."""
    rng = np.random.default_rng(0)
    sub = points[rng.choice(len(points), min(len(points), sample), replace=False)]

    def moved(x, p):
        return p @ cv2.Rodrigues(x[:3] * 1e-3)[0].T + x[3:] * 1e-3

    def residuals(x):
        return scene.surface_distance(moved(x, sub)) * 1000.0

    sol = least_squares(residuals, np.zeros(6), method="trf", x_scale=1.0, max_nfev=200)
    d = scene.surface_distance(moved(sol.x, points)) * 1000.0
    return float(np.sqrt(np.mean(d**2)))


def lprf_pipeline(drawn, folder: Path, truth, scene, result):
    session, work = folder / "session", folder / "work"
    work.mkdir(exist_ok=True)
    calib = work / "lprf.yaml"
    t = time.perf_counter()
    code, out, err = run_lprf(
        [
            "calibrate",
            "all",
            session / "camera",
            session / "laser",
            session / "table",
            "--out",
            calib,
            "--report-dir",
            work / "reports",
        ]
    )
    result["times"]["lprf_calibrate"] = time.perf_counter() - t
    (work / "lprf_calibrate.log").write_text(out + err)
    if code != 0:
        message = (err.strip().splitlines() or [f"exit {code}"])[-1]
        t = time.perf_counter()
        diagnosis = diagnose_steps(session, work)
        result["times"]["lprf_diagnose"] = time.perf_counter() - t
        result["lprf"] = {"error": message, "warnings": [], **diagnosis}
        try:
            camera = read_calibration(work / "camera_only.yaml")
            errors = calibration_errors([0, 0, 1], 0.0, [0, 0, 0], [0, 0, 1], camera.camera_matrix.tolist(), truth)
            result["lprf"]["camera_only"] = {k: errors[k] for k in ("fx_pct", "cx_px", "cy_px")}
            result["lprf"].update(camera_z(camera, truth))
        except Exception:  # noqa: BLE001 - no camera file: the camera step failed
            pass
        return
    calibration = read_calibration(calib)
    lp = calibration_file_errors(calibration, truth)
    lp["warnings"] = lprf_warnings(calibration, out)
    t = time.perf_counter()
    # The tracker tunes itself (window from the line width it measures): nothing from the truth.
    code, out, err = run_lprf(
        [
            "reconstruct",
            folder / "cube",
            "--calibration",
            calib,
            "--out",
            work / "lprf.ply",
            "--board-thickness-mm",
            BOARD_THICKNESS_MM,
            "--volume",
            VOLUME,
        ]
    )
    result["times"]["lprf_reconstruct"] = time.perf_counter() - t
    if code != 0:
        lp.update(error=(err.strip().splitlines() or [f"exit {code}"])[-1], failed_step="reconstruct")
    else:
        lp.update(scan_figures(scan_points_lprf(work / "lprf.ply", calib, truth, BOARD_THICKNESS_MM), scene))
    result["lprf"] = lp


RETAKE_VIEWS_FACTOR, RETAKE_MAX_VIEWS = 2, 48  # the camera session retaken with twice its views (at most 48)
RETAKE_EDGE_FRACTION = 0.5  # half of them slid to touch the image's edges and corners


def retake_camera_pipeline(drawn, folder: Path, truth, scene, result):
    """The camera session taken again as lprf's camera advice asks (more views, reaching the image's edges
    and corners: the camera step's coverage warnings, the laser step's 'calibrate the camera better'),
    with the laser and table sessions kept; then lprf's pipeline again on it. It measures how much of
    lprf's error the camera session leaves."""
    retake = folder / "retake"
    kwargs = drawn.plan.calibration_set_kwargs()
    views = min(RETAKE_VIEWS_FACTOR * kwargs["camera_views"], RETAKE_MAX_VIEWS)
    kwargs.update(camera_views=views, camera_edge_fraction=RETAKE_EDGE_FRACTION, seed=kwargs["seed"] + 1)
    times = {}
    if cached_render_times(retake, drawn.key) is None:
        t = time.perf_counter()
        render_calibration_set(drawn.rig, retake / "session", log=lambda m: None, steps=("camera",), **kwargs)
        for name in ("session/laser", "session/table", "cube"):
            if not (retake / name).is_symlink():
                (retake / name).symlink_to((folder / name).resolve())
        times["render_retake"] = time.perf_counter() - t
        write_json(retake / RENDER_SESSION_DONE, {"key": drawn.key, "times": times})
    again = {"times": {}}
    lprf_pipeline(drawn, retake, truth, scene, again)
    times.update({f"retake_{k}": v for k, v in again["times"].items()})
    result["times"].update(times)
    result["retake_camera"] = dict(again["lprf"], camera_views=views)


def diagnose_steps(session: Path, work: Path) -> dict:
    """When `lprf calibrate all` fails: the steps one by one (`lprf calibrate camera`, then laser and table on
    its camera), which of them fail and with what, and the camera step's own errors and warnings."""
    out = {}
    cam = work / "camera_only.yaml"
    code, stdout, err = run_lprf(["calibrate", "camera", session / "camera", "--out", cam, "--report", work / "c.png"])
    if code != 0:
        return {"failed_step": "camera", "camera": (err.strip().splitlines() or [f"exit {code}"])[-1]}
    calibration = read_calibration(cam)
    out["camera_warnings"] = list((calibration.lprf.get("camera") or {}).get("warnings", []))
    out["camera_rms_px"] = (calibration.lprf.get("camera") or {}).get("rms_reprojection_px")
    failed = []
    for step in ("laser", "table"):
        code, stdout, err = run_lprf(
            [
                "calibrate",
                step,
                session / step,
                "--calibration",
                cam,
                "--out",
                work / f"{step}_only.yaml",
                "--report",
                work / f"{step}.png",
            ]
        )
        if code != 0:
            out[step] = (err.strip().splitlines() or [f"exit {code}"])[-1]
            failed.append(step)
        else:
            section = "laser_plane" if step == "laser" else "table_axis"
            out[f"{step}_warnings"] = list(
                (read_calibration(work / f"{step}_only.yaml").lprf.get(section) or {}).get("warnings", [])
            )
    out["failed_step"] = failed[0] if failed else "joint"
    return out


def floor_pipeline(drawn, folder, truth, scene, result):
    work = folder / "work"
    work.mkdir(exist_ok=True)
    exact = work / "exact.yaml"
    Calibration.from_sim_truth(truth).write(exact)
    t = time.perf_counter()
    code, out, err = run_lprf(
        ["reconstruct", folder / "cube", "--calibration", exact, "--out", work / "exact.ply", "--volume", VOLUME]
    )
    result["times"]["floor_reconstruct"] = time.perf_counter() - t
    if code != 0:
        result["floor"] = {"error": (err.strip().splitlines() or [f"exit {code}"])[-1]}
        return
    result["floor"] = scan_figures(scan_points_lprf(work / "exact.ply", exact, truth), scene)


def true_camera_pipeline(drawn, folder, truth, scene, result):
    """lprf's laser and table steps on the simulator's exact camera model: how good each step is on its own,
    apart from what the camera step's error leaves (the figures lprf reaches once the camera is known)."""
    work = folder / "work"
    work.mkdir(exist_ok=True)
    camera = work / "exact_camera.yaml"
    exact = Calibration.from_sim_truth(truth)
    Calibration(exact.camera, {}).write(camera)
    figures = {"warnings": []}
    t = time.perf_counter()
    plane = axis = None
    for step, section in (("laser", "laser_plane"), ("table", "table_axis")):
        out = work / f"{step}_on_exact_camera.yaml"
        code, stdout, err = run_lprf(
            ["calibrate", step, folder / "session" / step, "--calibration", camera, "--out", out]
        )
        if code != 0:
            figures[f"{step}_error"] = (err.strip().splitlines() or [f"exit {code}"])[-1]
            continue
        calibration = read_calibration(out)
        figures["warnings"] += [f"{section}: {w}" for w in (calibration.lprf.get(section) or {}).get("warnings", [])]
        if step == "laser":
            plane = n, d = calibration.laser_plane
            errors = calibration_errors(n, d, [0, 0, 0], [0, 0, 1], exact.camera_matrix.tolist(), truth)
            figures.update({k: errors[k] for k in ("normal_deg", "offset_mm", "plane_at_table_mm")})
        else:
            axis = p, a = calibration.table_axis
            errors = calibration_errors([0, 0, 1], 0.0, p, a, exact.camera_matrix.tolist(), truth)
            figures.update({k: errors[k] for k in ("axis_deg", "axis_mm")})
        figures.update(stated_z(calibration.lprf, figures))
    if plane is not None and axis is not None:
        errors = calibration_errors(*plane, *axis, exact.camera_matrix.tolist(), truth)
        figures.update({k: errors[k] for k in ("plane_tilt_deg", "plane_axis_mm")})
    result["times"]["true_camera_steps"] = time.perf_counter() - t
    result["true_camera"] = figures


# ---- the plain baseline ------------------------------------------------------------------------------
class BaselineError(Exception):
    pass


def gray_image(path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise BaselineError(f"{path} unreadable")
    return image


def baseline_board(manifest):
    board = manifest.board
    return (
        int(board["cols"]),
        int(board["rows"]),
        float(board["square_mm"]) / 1000.0,
        float(board.get("marker_mm", 0.0)) / 1000.0 if board.get("pattern") == "charuco" else 0.0,
    )


def baseline_corners(gray, board):
    """(object points N x 3, image points N x 2) of the board in one image, or None."""
    cols, rows, square, marker = board
    inner = (cols - 1, rows - 1)
    if marker:
        from lprf.charuco import charuco_board

        cb = charuco_board(cols, rows, square, marker, "DICT_5X5_100")
        corners, ids, _, _ = cv2.aruco.CharucoDetector(cb).detectBoard(gray)
        if ids is None or len(ids) < 6:
            return None
        obj = cb.getChessboardCorners()[ids.ravel()]
        return obj.astype(np.float32), corners.reshape(-1, 2).astype(np.float32)
    found, corners = cv2.findChessboardCorners(gray, inner)
    if not found:
        return None
    corners = corners.reshape(-1, 2)
    spacing = float(np.min(np.linalg.norm(np.diff(corners.reshape(inner[1], inner[0], 2), axis=1), axis=2)))
    half = int(max(2, min(11, spacing / 2 - 1)))
    corners = cv2.cornerSubPix(
        gray,
        corners.reshape(-1, 1, 2),
        (half, half),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001),
    ).reshape(-1, 2)
    # The dark square first (as the thesis's asymmetric board is read): reverse the order otherwise.
    ic = inner[0]
    first = corners[[0, 1, ic, ic + 1]].mean(axis=0)
    second = (
        corners[[1, 2, ic + 1, ic + 2]].mean(axis=0)
        if ic >= 3
        else corners[[ic, ic + 1, 2 * ic, 2 * ic + 1]].mean(axis=0)
    )

    def at(p):
        x, y = int(round(p[0])), int(round(p[1]))
        return float(gray[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2].mean())

    if at(first) > at(second):
        corners = corners[::-1].copy()
    gx, gy = np.meshgrid(np.arange(inner[0]), np.arange(inner[1]))
    obj = np.stack([gx.ravel() * square, gy.ravel() * square, np.zeros(gx.size)], axis=1)
    return obj.astype(np.float32), corners.astype(np.float32)


def baseline_pose(obj, img, k, dist):
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist)
    if not ok:
        raise BaselineError("solvePnP failed")
    return cv2.Rodrigues(rvec)[0], tvec.ravel()


def three_point_peaks(diff: np.ndarray, scan="rows"):
    """The brightest pixel of every row (or column) refined by a parabola through it and its neighbours."""
    img = diff if scan == "rows" else diff.T
    j = np.argmax(img, axis=1)
    i = np.arange(img.shape[0])
    ok = (j > 0) & (j < img.shape[1] - 1)
    c = img[i, j].astype(float)
    left = img[i, np.clip(j - 1, 0, None)].astype(float)
    right = img[i, np.clip(j + 1, None, img.shape[1] - 1)].astype(float)
    denom = left - 2 * c + right
    ok &= (c >= PEAK_THRESHOLD_DN) & (denom < 0)
    delta = np.where(ok, 0.5 * (left - right) / np.where(denom < 0, denom, -1), 0.0)
    u, v = j[ok] + delta[ok], i[ok].astype(float)
    return (np.column_stack([u, v]) if scan == "rows" else np.column_stack([v, u])).astype(np.float64)


def baseline_rays(uv, k, dist):
    if len(uv) == 0:
        return np.zeros((0, 3))
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), k, dist).reshape(-1, 2)
    return np.column_stack([xy, np.ones(len(xy))])


def on_plane(rays, n, d):
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -d / (rays @ n)
    return rays * s[:, None]


def baseline_calibrate(session: Path):
    # Camera.
    manifest = read_manifest(session / "camera")
    board = baseline_board(manifest)
    obj, img, size = [], [], None
    for frame in manifest.frames:
        gray = gray_image(session / "camera" / frame.image)
        size = (gray.shape[1], gray.shape[0])
        found = baseline_corners(gray, board)
        if found is not None:
            obj.append(found[0])
            img.append(found[1])
    if len(obj) < 3:
        raise BaselineError(f"camera: board found in {len(obj)} view(s)")
    rms, k, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    dist = dist.ravel()
    # Laser plane: the whole board's plane, a 3-point peak per row (or column), one TLS plane.
    manifest = read_manifest(session / "laser")
    lboard = baseline_board(manifest)
    cols, rows, square, _ = lboard
    outline = np.array(
        [
            [-square, -square, 0],
            [(cols - 1) * square, -square, 0],
            [(cols - 1) * square, (rows - 1) * square, 0],
            [-square, (rows - 1) * square, 0],
        ]
    )
    points = []
    for frame in manifest.frames:
        off = gray_image(session / "laser" / frame.laser_off)
        on = gray_image(session / "laser" / frame.image)
        found = baseline_corners(off, lboard)
        if found is None:
            continue
        r, t = baseline_pose(found[0], found[1], k, dist)
        diff = np.clip(on.astype(np.int16) - off.astype(np.int16), 0, None)
        bright = np.argwhere(diff > max(20, np.percentile(diff, 99.5)))
        scan = "rows" if len(bright) < 10 or np.var(bright[:, 0]) >= np.var(bright[:, 1]) else "columns"
        uv = three_point_peaks(diff, scan)
        quad = cv2.projectPoints(outline, cv2.Rodrigues(r)[0], t, k, dist)[0].reshape(-1, 2).astype(np.float32)
        inside = np.array([cv2.pointPolygonTest(quad, (float(a), float(b)), False) > 0 for a, b in uv], bool)
        n = r[:, 2]
        pts = on_plane(baseline_rays(uv[inside], k, dist), n, -float(n @ t))
        points.append(pts[np.all(np.isfinite(pts), axis=1)])
    points = np.vstack(points) if points else np.zeros((0, 3))
    if len(points) < 10:
        raise BaselineError(f"laser: {len(points)} laser point(s) on the boards")
    centre = points.mean(axis=0)
    normal = np.linalg.svd(points - centre, full_matrices=False)[2][2]
    d = -float(normal @ centre)
    # Table axis: the thesis's method on consecutive pairs of table views.
    manifest = read_manifest(session / "table")
    tboard = baseline_board(manifest)
    views = []
    for frame in manifest.frames:
        found = baseline_corners(gray_image(session / "table" / frame.image), tboard)
        if found is not None:
            r, t = baseline_pose(found[0], found[1], k, dist)
            views.append((float(frame.table_angle_deg), r, t))
    if len(views) < 2:
        raise BaselineError(f"table: board found in {len(views)} view(s)")
    views.sort(key=lambda v: v[0])
    directions, points_on = [], []
    for (a0, r0, t0), (a1, r1, t1) in zip(views, views[1:]):
        step = geo.wrap_deg(a1 - a0)
        if abs(step) < 1.0:
            continue
        rot = r1 @ r0.T
        shift = t1 - rot @ t0
        rv = cv2.Rodrigues(rot)[0].ravel()
        directions.append(rv / np.linalg.norm(rv) * np.sign(step))
    if not directions:
        raise BaselineError("table: no pair of views turned apart")
    direction = np.mean(directions, axis=0)
    direction /= np.linalg.norm(direction)
    for (a0, r0, t0), (a1, r1, t1) in zip(views, views[1:]):
        if abs(geo.wrap_deg(a1 - a0)) < 1.0:
            continue
        rot = r1 @ r0.T
        shift = t1 - rot @ t0
        a_pair = cv2.Rodrigues(rot)[0].ravel()
        a_pair = a_pair / np.linalg.norm(a_pair)
        system = np.vstack([rot - np.eye(3), a_pair[None, :]])
        points_on.append(np.linalg.lstsq(system, np.r_[-shift, 0.0], rcond=None)[0])
    point = np.mean(points_on, axis=0)
    normals = np.array([-r[:, 2] for _, r, _ in views])
    plane_n = normals.mean(axis=0)
    plane_n /= np.linalg.norm(plane_n)
    plane_d = -float(np.mean([plane_n @ t for _, _, t in views]))
    top = point - direction * (plane_n @ point + plane_d) / (plane_n @ direction)
    return {
        "camera_matrix": k,
        "distortion": dist,
        "rms_px": float(rms),
        "views": len(obj),
        "normal": normal,
        "d": d,
        "laser_points": int(len(points)),
        "axis_point": top,
        "axis_direction": direction,
        "table_views": len(views),
    }


def baseline_scan(cal, cube: Path, truth) -> np.ndarray:
    """The cube scan by the 3-point peak per row, triangulated with the baseline calibration, turned back by
    each cut's angle about the baseline axis, then expressed in the simulator's true table frame."""
    table = np.array(truth["camera_from_table"])
    out = []
    for frame in read_manifest(cube).frames:
        on, off = gray_image(cube / frame.image), gray_image(cube / frame.laser_off)
        uv = three_point_peaks(np.clip(on.astype(np.int16) - off.astype(np.int16), 0, None), "rows")
        pts = on_plane(baseline_rays(uv, cal["camera_matrix"], cal["distortion"]), cal["normal"], cal["d"])
        pts = pts[np.all(np.isfinite(pts), axis=1) & (pts[:, 2] > 0)]
        rot, shift = geo.axis_rotation(cal["axis_direction"], cal["axis_point"], -math.radians(frame.table_angle_deg))
        out.append(pts @ rot.T + shift)
    points = np.vstack(out)
    # The same scan volume as lprf's, in the baseline's own table frame (origin: the table top).
    a = cal["axis_direction"]
    rel = points - (cal["axis_point"] - a * BOARD_THICKNESS_MM / 1000.0)
    height = rel @ a
    radius = np.linalg.norm(rel - np.outer(height, a), axis=1)
    keep = (radius <= VOLUME_MM[0] / 1000.0) & (height >= -1e-3) & (height <= VOLUME_MM[1] / 1000.0)
    return (points[keep] - table[:3, 3]) @ table[:3, :3]


def baseline_pipeline(drawn, folder, truth, scene, result):
    t = time.perf_counter()
    try:
        cal = baseline_calibrate(folder / "session")
    except (BaselineError, cv2.error) as exc:
        result["baseline"] = {"error": str(exc)}
        result["times"]["baseline"] = time.perf_counter() - t
        return
    bl = calibration_errors(
        cal["normal"], cal["d"], cal["axis_point"], cal["axis_direction"], cal["camera_matrix"].tolist(), truth
    )
    bl.update(scan_figures(baseline_scan(cal, folder / "cube", truth), scene))
    bl.update(views=cal["views"], laser_points=cal["laser_points"], table_views=cal["table_views"])
    result["baseline"] = bl
    result["times"]["baseline"] = time.perf_counter() - t


# ---- one rig -----------------------------------------------------------------------------------------
def run_rig(drawn, data: Path, log=print, retake_camera=False) -> dict:
    folder = data / f"{drawn.name}_{drawn.key}"
    result = {
        "name": drawn.name,
        "key": drawn.key,
        "folder": str(folder),
        "description": drawn.describe(),
        "rig": drawn.to_dict(),
        "times": {},
    }
    started = time.perf_counter()
    try:
        result["times"].update(render_rig(drawn, folder, log))
        truth = json.loads((folder / "cube" / "frame_0000.truth.json").read_text())
        scene = scenes.cube_scene(table_radius=drawn.rig.table_radius)
        stages = [
            ("lprf", lprf_pipeline),
            ("floor", floor_pipeline),
            ("true_camera", true_camera_pipeline),
            ("baseline", baseline_pipeline),
        ] + ([("retake_camera", retake_camera_pipeline)] if retake_camera else [])
        for name, stage in stages:
            try:
                stage(drawn, folder, truth, scene, result)
            except Exception as exc:  # noqa: BLE001 - a failing rig is a result, not a crash
                result[name] = {
                    "error": f"{type(exc).__name__}: {exc}",
                    "traceback": traceback.format_exc(limit=4),
                    **({"warnings": []} if name == "lprf" else {}),
                }
    except Exception as exc:  # noqa: BLE001
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc(limit=6)
    for side in ("lprf", "baseline", "retake_camera"):
        figures, floor = result.get(side), result.get("floor", {})
        if figures and "scan_table_mm" in figures and "scan_table_mm" in floor:
            figures["scan_ratio"] = figures["scan_table_mm"] / max(floor["scan_table_mm"], 1e-9)
    result["times"]["total"] = time.perf_counter() - started
    result["verdict"] = verdict(result)
    return result


def verdict(result) -> dict:
    """Which goals lprf met on this rig, whether it warned, and whether a miss was silent."""
    lp = result.get("lprf") or {}
    missed = [g for g, limit in GOALS.items() if not (lp.get(g, math.inf) <= limit)]
    warnings = lp.get("warnings") or []
    # A miss counts as flagged only by a warning of the step that made the missed figure (any for the scan).
    flagged = ["error" in lp or any(w.startswith(GOAL_STEPS[g]) for w in warnings) for g in missed]
    return {
        "missed": missed,
        "warned": bool(warnings) or "error" in lp,
        "silent_miss": not all(flagged) and not not_run(result),
        "failed": "error" in lp or "error" in result,
    }


def _worker(job):
    drawn, data, retake_camera = job
    log = lambda m: None  # noqa: E731
    return run_rig(drawn, Path(data), log, retake_camera)


# ---- the report --------------------------------------------------------------------------------------
def values(results, side, key):
    out = []
    for r in results:
        v = (r.get(side) or {}).get(key)
        out.append(math.inf if v is None or (isinstance(v, float) and math.isnan(v)) else float(v))
    return np.array(out)


def stats(v):
    """Median, 95th percentile and worst of the rigs with a value, and how many they are."""
    finite = v[np.isfinite(v)]
    if len(finite) == 0:
        return f"{'-':>9s} {'-':>9s} {'-':>9s} {0:3d}"
    return f"{np.median(finite):9.4f} {np.percentile(finite, 95):9.4f} {np.max(finite):9.4f} {len(finite):3d}"


def not_run(result) -> bool:
    """A rig the benchmark could not take to lprf at all (the simulator refused to render it): a defect of
    the draw, reported apart, never a miss of lprf's."""
    return "error" in result and not result.get("lprf")


def report(results, args, elapsed):
    unrun = [r for r in results if not_run(r)]
    results = [r for r in results if not not_run(r)]
    for r in unrun:
        print(f"not run: {r['name']} ({r['key']}): {r['error']}")
    n = len(results)
    print(
        f"\nRandom-rig campaign: {n} rig(s), seed {args.seed}, rendered at <= {args.max_pixels or 'the drawn'} px "
        f"({'capped' if args.max_pixels else 'uncapped'}), {args.cube_angles} cube angles; {elapsed / 60:.1f} min"
    )
    print(
        "\nper figure: median, 95th percentile and worst over the rigs with a value (n: how many; a failed "
        "calibration has none),\nthe fraction of all rigs within the goal (a failure counts as a miss), and of "
        "the rigs where lprf is better than the baseline"
    )
    print(
        f"\n{'figure':34s} {'lprf: median':>12s} {'p95':>9s} {'worst':>9s} {'n':>3s}   "
        f"{'baseline: median':>16s} {'p95':>9s} {'worst':>9s} {'n':>3s}  {'goal':>6s} {'lprf ok':>8s} {'base ok':>8s} "
        f"{'lprf<base':>9s}"
    )
    for key, label, goal in METRICS:
        a, b = values(results, "lprf", key), values(results, "baseline", key)
        limit = GOALS.get(goal) if goal else None
        ok_a = f"{np.mean(a <= limit):7.0%}" if limit else "      -"
        ok_b = f"{np.mean(b <= limit):7.0%}" if limit else "      -"
        both = np.isfinite(a) | np.isfinite(b)
        ahead = f"{np.mean(a[both] < b[both]):8.0%}" if both.any() else "       -"
        print(
            f"{label:34s} {stats(a):>36s}   {stats(b):>40s}  {limit if limit else '':>6} {ok_a:>8s} {ok_b:>8s} "
            f"{ahead:>9s}"
        )
    fl = values(results, "floor", "scan_table_mm")
    print(f"{'floor: exact calibration (mm)':34s} {stats(fl):>36s}")
    against_axis = [
        f"{side} tilt {np.mean(values(results, side, 'plane_tilt_deg') <= GOALS['normal_deg']):.0%}, offset "
        f"{np.mean(values(results, side, 'plane_axis_mm') <= GOALS['offset_mm']):.0%}"
        for side in ("lprf", "baseline", "true_camera")
        if np.isfinite(values(results, side, "plane_tilt_deg")).any()  # results files before 0dc4249: none
    ]
    print(
        "the plane against the axis, within the normal's and the offset's goals (not goals: those are in the "
        "camera frame): " + (", ".join(against_axis) or "not in these results")
    )
    print("\nlprf's laser and table steps on the exact camera model (what the camera step's error costs):")
    for key, label, goal in METRICS[:7]:
        a = values(results, "true_camera", key)
        print(
            f"{label:34s} {stats(a):>36s}"
            + (f"   goal {GOALS[goal]:<6} ok {np.mean(a <= GOALS[goal]):4.0%}" if goal else "")
        )
    for key in ("normal_deg_z", "offset_mm_z", "axis_deg_z", "axis_mm_z"):
        print(f"  |{key}|: {stats(np.abs(values(results, 'true_camera', key)))}")
    refused = [s for r in results for s in ("laser", "table") if f"{s}_error" in (r.get("true_camera") or {})]
    print(f"refused on the exact camera: laser {refused.count('laser')}, table {refused.count('table')}")
    print(
        "\neach estimate's error over the standard deviation lprf states for it (|z| about 1: the uncertainty is "
        "honest; far above: it claims more than it knows):"
    )
    for key in ("fx_z", "cx_z", "cy_z", "normal_deg_z", "offset_mm_z", "axis_deg_z", "axis_mm_z"):
        z = np.abs(values(results, "lprf", key))
        print(f"  |{key}|: {stats(z)}")
    report_data_limited(results)
    steps_failed = {}
    for r in results:
        step = (r.get("lprf") or {}).get("failed_step")
        if step:
            steps_failed[step] = steps_failed.get(step, 0) + 1
    if steps_failed:
        print("lprf failures by step: " + ", ".join(f"{k} {v}" for k, v in sorted(steps_failed.items())))
    if any("retake_camera" in r for r in results):
        report_retake(results)
    verdicts = [r["verdict"] for r in results]
    met = sum(1 for v in verdicts if not v["missed"])
    failed = [r for r in results if r["verdict"]["failed"]]
    silent = [r for r in results if r["verdict"]["silent_miss"]]
    print(
        f"\nall goals met on {met}/{n} rigs ({met / max(n, 1):.0%}); lprf failed (error) on {len(failed)}; "
        f"baseline failed on {sum(1 for r in results if 'error' in (r.get('baseline') or {}))}; "
        f"warned on {sum(1 for v in verdicts if v['warned'])}"
    )
    print(
        f"silent misses (a goal missed, no warning): {len(silent)}"
        + (": " + ", ".join(f"{r['name']} ({', '.join(r['verdict']['missed'])})" for r in silent) if silent else "")
    )
    for r in failed:
        lp = r.get("lprf") or {}
        msg = lp.get("error") or r.get("error")
        extra = ""
        if "camera_only" in lp:
            warned = len(lp.get("camera_warnings", []))
            extra = f" [camera alone: fx {lp['camera_only']['fx_pct']:.3f} %, {warned} warning(s)]"
        print(f"  failed: {r['name']} ({lp.get('failed_step', '?')}): {msg}{extra}")

    def badness(r):
        lp = r.get("lprf") or {}
        return max((lp.get(g, math.inf) / limit for g, limit in GOALS.items()), default=math.inf)

    print("\nthe five worst rigs (largest value / goal over the goals):")
    for r in sorted(results, key=badness, reverse=True)[:5]:
        lp, bl = r.get("lprf") or {}, r.get("baseline") or {}
        print(f"\n{r['description']}")
        if "error" in lp:
            print(f"  lprf: ERROR ({lp.get('failed_step', '?')}) {lp['error']}")
            if "camera_only" in lp:
                print(
                    f"  lprf camera step alone: fx {lp['camera_only']['fx_pct']:.3f} %, cx "
                    f"{lp['camera_only']['cx_px']:+.2f} "
                    f"cy {lp['camera_only']['cy_px']:+.2f} px; " + "; ".join(lp.get("camera_warnings", []))
                )
        else:
            print("  lprf:     " + figures_line(lp) + (f"  kept {lp['kept']}" if lp.get("kept") else ""))
        if "stepwise" in lp:
            print("  stepwise: " + figures_line(lp["stepwise"]))
        print("  baseline: " + (f"ERROR {bl['error']}" if "error" in bl else figures_line(bl)))
        print(
            f"  floor {(r.get('floor') or {}).get('scan_table_mm', math.nan):.4f} mm; missed: "
            f"{', '.join(r['verdict']['missed']) or 'none'}"
        )
        for w in lp.get("warnings", []):
            print(f"  warning: {w}")
    times = np.array([r["times"].get("total", math.nan) for r in results])
    parts = {}
    for r in results:
        for k, v in r["times"].items():
            parts.setdefault(k, []).append(v)
    print(
        "\nper-rig time (s): "
        + ", ".join(f"{k} {np.median(v):.1f}" for k, v in parts.items() if k != "total")
        + f"; total median {np.nanmedian(times):.1f}, max {np.nanmax(times):.1f} (renders cached: a re-run skips them)"
    )


def report_data_limited(results):
    """Whether a calibrated rig that misses a goal could have met it: its error over the standard deviation
    lprf states for it gives that deviation. Where the deviation is above half the goal, the rig's data
    cannot show the goal (a 2-sigma claim would exceed it); at or below, the method missed what its own
    uncertainty says the data hold."""
    print(
        "\nmisses of the calibrated rigs by their stated deviation (sigma = error / |z|): the data cannot show "
        "the goal (sigma > goal / 2), or could (sigma <= goal / 2)"
    )
    for key, zkey in (
        ("normal_deg", "normal_deg_z"),
        ("offset_mm", "offset_mm_z"),
        ("axis_deg", "axis_deg_z"),
        ("axis_mm", "axis_mm_z"),
    ):
        goal = GOALS[key]
        error, z = values(results, "lprf", key), np.abs(values(results, "lprf", zkey))
        calibrated = np.isfinite(error) & np.isfinite(z) & (z > 0)
        sigma = np.full(len(error), np.inf)
        np.divide(error, z, out=sigma, where=calibrated)
        capable = calibrated & (sigma <= goal / 2)
        missed = calibrated & (error > goal)
        within = missed & capable
        print(
            f"  {key:11s} goal {goal:<5g} calibrated {int(np.sum(calibrated)):3d}; whose data can show it "
            f"{int(np.sum(capable)):3d}, of which met {int(np.sum(capable & ~missed)):3d}; missed "
            f"{int(np.sum(missed)):3d}: data cannot show it {int(np.sum(missed & ~capable)):3d}, could "
            f"{int(np.sum(within)):3d}" + (f" (median |z| of those {np.median(z[within]):.1f})" if within.any() else "")
        )


def report_retake(results):
    """lprf on the first camera session and on the retaken one, side by side, over the same rigs."""
    done = [r for r in results if "retake_camera" in r]
    first, again = [r.get("lprf") or {} for r in done], [r["retake_camera"] for r in done]
    print(
        f"\nthe camera session retaken ({RETAKE_VIEWS_FACTOR} x the views, at most {RETAKE_MAX_VIEWS}, "
        f"{RETAKE_EDGE_FRACTION:.0%} at the image edges; laser and table sessions kept), {len(done)} rigs: "
        f"lprf calibrated {sum('error' not in f for f in first)} on the first take, "
        f"{sum('error' not in f for f in again)} on the retake"
    )
    print(
        f"{'figure':34s} {'first: median':>13s} {'p95':>9s} {'worst':>9s} {'n':>3s}   {'retake: median':>14s} "
        f"{'p95':>9s} {'worst':>9s} {'n':>3s}  {'goal':>6s} {'first ok':>8s} {'retake ok':>9s}"
    )
    for key, label, goal in METRICS:
        a, b = values(done, "lprf", key), values(done, "retake_camera", key)
        limit = GOALS.get(goal) if goal else None
        oks = f"{np.mean(a <= limit):8.0%} {np.mean(b <= limit):9.0%}" if limit else f"{'-':>8s} {'-':>9s}"
        print(f"{label:34s} {stats(a):>37s}   {stats(b):>38s}  {limit if limit else '':>6} {oks}")
    met = sum(1 for f in again if all(f.get(g, math.inf) <= limit for g, limit in GOALS.items()))
    print(f"all goals met on the retake: {met}/{len(done)}")
    for r, f in zip(done, again):
        if "error" in f:
            print(f"  retake refused: {r['name']}: {f['error'][:200]}")


def figures_line(f) -> str:
    keys = (
        "normal_deg",
        "offset_mm",
        "plane_at_table_mm",
        "axis_deg",
        "axis_mm",
        "fx_pct",
        "scan_table_mm",
        "scan_rigid_mm",
        "scan_ratio",
    )
    short = ("n", "d", "pl", "ax", "axp", "fx%", "scan", "rigid", "ratio")
    return " ".join(f"{s} {f[k]:.4f}" for k, s in zip(keys, short) if k in f and f[k] is not None)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rigs", type=int, default=200, help="how many random rigs (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data", default="out/bench_rigs", help="cache folder (renders, per-rig work, results)")
    parser.add_argument("--jobs", type=int, default=1, help="rigs in parallel processes")
    parser.add_argument("--max-pixels", type=int, default=400_000, help="render pixel cap (0: the drawn resolution)")
    parser.add_argument("--cube-angles", type=int, default=12, help="cube scan: laser-off/on pairs over a turn")
    parser.add_argument("--presets", action="store_true", help="add the named hard cases of random_rigs.PRESETS")
    parser.add_argument("--only", action="append", default=[], help="run only these rigs (names; repeatable)")
    parser.add_argument(
        "--cached-only",
        action="store_true",
        help="only the rigs already rendered under --data (a report of a campaign cut short)",
    )
    parser.add_argument(
        "--retake-camera",
        action="store_true",
        help="also retake each rig's camera session with twice the views, half at the image edges, "
        "and run lprf again (the laser and table sessions kept)",
    )
    parser.add_argument(
        "--min-square-sigmas",
        type=float,
        default=0.0,
        help="draw only boards whose squares span at least this many line sigmas (0: any board)",
    )
    parser.add_argument(
        "--report",
        metavar="RESULTS_JSON",
        nargs="+",
        help="print the report of results files written by earlier runs (also cut short); of several, one "
        "report over their rigs (a rig in two: the later file's), all of the same draw (seed, cap, angles)",
    )
    args = parser.parse_args(argv)
    if args.report:
        return report_files([Path(p) for p in args.report])
    data = Path(args.data)
    data.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    rigs = draw_rigs(
        args.rigs, args.seed, args.max_pixels or None, args.cube_angles, min_square_sigmas=args.min_square_sigmas
    )
    if args.presets:
        rigs += [preset(name, args.max_pixels or None, args.cube_angles) for name in PRESETS]
    if args.only:
        rigs = [r for r in rigs if r.name in args.only]
    if args.cached_only:
        rigs = [r for r in rigs if (data / f"{r.name}_{r.key}" / RENDER_SESSION_DONE).exists()]
    if not rigs:
        print(
            f"no rig to run: none of the {args.rigs} drawn{' (and the presets)' if args.presets else ''} "
            f"{'is rendered under ' + str(data) if args.cached_only else 'matches --only'}",
            file=sys.stderr,
        )
        return 2
    print(
        f"drew {len(rigs)} rig(s) in {time.perf_counter() - started:.1f} s "
        f"({sum(r.derived.get('tries', 1) - 1 for r in rigs)} invalid draws rejected)",
        flush=True,
    )
    path = data / (
        f"results_seed{args.seed}_n{args.rigs}{'_presets' if args.presets else ''}"
        f"{f'_sq{args.min_square_sigmas:g}' if args.min_square_sigmas else ''}"
        f"{'_cached' if args.cached_only else ''}{'_retake' if args.retake_camera else ''}.json"
    )
    results = []

    def record(result):
        """Keeps every finished rig on disk at once: a run cut short still has a report (--report)."""
        results.append(result)
        print(progress_line(result, len(results), len(rigs)), flush=True)
        write_json(
            path,
            {
                "arguments": vars(args),
                "draw_check_pixels": DRAW_CHECK_PIXELS,
                "goals": GOALS,
                "results": results,
                "elapsed_s": time.perf_counter() - started,
            },
        )

    if args.jobs > 1:
        with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
            for result in pool.imap(_worker, [(r, str(data), args.retake_camera) for r in rigs]):
                record(result)
    else:
        for i, drawn in enumerate(rigs):
            print(f"[{i + 1}/{len(rigs)}] {drawn.name} ({drawn.key}) ...", flush=True)
            record(run_rig(drawn, data, retake_camera=args.retake_camera))
    report(results, args, time.perf_counter() - started)
    print(f"\nwrote {path}")


def report_files(paths) -> int:
    merged, elapsed, args, draw = {}, 0.0, None, None
    for path in paths:
        try:
            saved = json.loads(path.read_text())
            args, results = argparse.Namespace(**saved["arguments"]), saved["results"]
            # Before the draw's checks ran at one size (DRAW_CHECK_PIXELS), files carry none: another draw.
            this_draw = (
                args.seed,
                args.max_pixels,
                args.cube_angles,
                getattr(args, "min_square_sigmas", 0.0),
                saved.get("draw_check_pixels"),
            )
            names = [r["name"] for r in results]
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            print(
                f"bench_rigs: {path} is not a results file of this benchmark ({e}); give the "
                f"results_seed*.json that a run wrote under its --data folder",
                file=sys.stderr,
            )
            return 2
        if draw is not None and this_draw != draw:
            print(
                f"bench_rigs: {path} is of another draw or render size (seed, max pixels, cube angles, min square "
                f"sigmas, draw check pixels {this_draw}, not {draw}): its figures are of other rigs under the same "
                "names, or of the same rigs rendered at another size",
                file=sys.stderr,
            )
            return 2
        draw = this_draw
        replaced = sum(name in merged for name in names)
        merged.update(zip(names, results))
        elapsed += saved.get("elapsed_s", 0.0)
        again = f", {replaced} replacing an earlier file's" if replaced else ""
        print(f"{path}: {len(results)} rig(s) finished{again}")
    report(list(merged.values()), args, elapsed)
    return 0


def progress_line(result, k, n):
    lp, bl = result.get("lprf") or {}, result.get("baseline") or {}
    text = f"  {result['name']}: {result['times'].get('total', 0):.0f} s; lprf "
    text += f"ERROR {lp['error']}" if "error" in lp else figures_line(lp)
    text += "; baseline " + (f"ERROR {bl['error']}" if "error" in bl else figures_line(bl))
    v = result["verdict"]
    text += f"; missed {','.join(v['missed']) or '-'}; {len(lp.get('warnings', []))} warning(s)"
    return text


if __name__ == "__main__":
    sys.exit(main())
