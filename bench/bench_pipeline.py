"""Whole-pipeline accuracy on the virtual LPRF: calibrate on rendered calibration frames (`lprf calibrate
all`, the bench_calibration session), then scan rendered frames (`lprf reconstruct`, laser-off/on pairs,
realistic noise and speckle 0.3) of the table top, of the thesis cube through 360 degrees and of the ball
bar, and compare the points with the simulator's true surfaces. Then `lprf evaluate` on the calibrated
scans (the precision issue's checks, the table top with and without cropping to the calibrated region),
and on cube scans reconstructed with known errors put into the calibration (a 0.5 % scale, a 0.2 degree
laser-plane tilt), which its checks must catch.

The comparison does not trust the calibration: a scan's table-frame points go back to the camera frame
with the table at angle 0 through the calibration they were made with, then into the true table frame
through the simulator's true pose. Axis, plane and intrinsic errors all show.

Baseline in the same run: the same frames reconstructed with the simulator's exact calibration (what the
tracker alone leaves)."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import time

import numpy as np

from lprf.cli import main as lprf_main
from lprf_calibration.calibration_file import Calibration, read_calibration
from lprf_inspection.evaluation import Artifact
from lprf_reconstruction.core import Model, in_table_frame_of
from lprf_reconstruction.ply import read_ply
from lprf_sim import scene as scenes

from bench_calibration import rendered_session, session_arguments

EDGE_M = 0.001


def quiet(args):
    with contextlib.redirect_stdout(io.StringIO()):
        code = lprf_main([str(a) for a in args])
    if code != 0:
        raise SystemExit(f"lprf {' '.join(map(str, args))} failed ({code})")


def render(kind, folder, angles, scale, overrides):
    if (folder / "manifest.yaml").exists():
        return
    print(f"rendering {kind} frames into {folder} (once) ...", flush=True)
    sets = [x for k, v in overrides.items() for x in ("--set", f"{k}={v}")]
    quiet(["sim", "render", kind, "--out", folder, "--angles", angles, "--scale", scale, "--laser", "pair", *sets])


def true_table_points(ply, calibration_path, truth):
    """The scan's points in the simulator's true table frame (see the module's docstring)."""
    cloud = read_ply(ply)
    points = np.column_stack([cloud["x"], cloud["y"], cloud["z"]])
    model = Model.from_calibration(read_calibration(calibration_path))
    return in_table_frame_of(model, points, truth["camera_from_table"])  # at table angle 0 (frame_0000)


def near_cube_edge(points):
    """Points within EDGE_M of an edge of the cube (its base edges on the table included)."""
    cube = Artifact.frustum()
    near = np.zeros(len(points), bool)
    for i, j in cube.edges():
        a, b = cube.vertices[i], cube.vertices[j]
        s = np.clip((points - a) @ (b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        near |= np.linalg.norm(points - (a + s[:, None] * (b - a)), axis=1) < EDGE_M
    return near


def table_figures(points):
    z = points[:, 2] * 1000
    return {"points": len(z), "std": float(np.std(z)), "mean": float(np.mean(z))}


def cube_figures(points):
    d = scenes.cube_scene().surface_distance(points) * 1000
    edge = near_cube_edge(points)
    return {
        "points": len(d),
        "rms": float(np.sqrt(np.mean(d**2))),
        "over": float(np.mean(d > 0.5)),
        "over_off_edges": float(np.mean(d[~edge] > 0.5)),
        "edge_fraction": float(np.mean(edge)),
        "max_off_edges": float(np.max(d[~edge])),
    }


def print_checks(label, figures):
    for name, check in figures["checks"].items():
        print(
            f"  {label:14s} {name:40s} {check['value']:9.4f}  limit {check['limit']:g}  "
            f"{'pass' if check['pass'] else 'FAIL'}"
        )


def main():
    parser = argparse.ArgumentParser()
    session_arguments(parser)
    parser.add_argument("--cube-step", type=float, default=15.0, help="cube scan step, deg")
    parser.add_argument("--table-step", type=float, default=45.0, help="table-top scan step, deg")
    parser.add_argument(
        "--ball-step",
        type=float,
        default=2.0,
        help="ball-bar scan step, deg, over the 28 degrees around each sphere's cut (30 and 210)",
    )
    parser.add_argument(
        "--window",
        type=int,
        default=15,
        help="tracker fit window, px: about 6 line sigmas (the 5 MP rig's line has sigma ~2.5 px)",
    )
    args = parser.parse_args()
    rig, overrides, session = rendered_session(args)
    work = session / "pipeline"
    work.mkdir(exist_ok=True)

    t = time.perf_counter()
    calibration = work / "calib.yaml"
    quiet(
        [
            "calibrate",
            "all",
            session / "camera",
            session / "laser",
            session / "table",
            "--out",
            calibration,
            "--board",
            "12x9x15",
        ]
    )
    calibrate_s = time.perf_counter() - t
    cube_dir, table_dir = work / f"cube_{args.cube_step:g}", work / f"table_{args.table_step:g}"
    render("cube", cube_dir, f"0:360:{args.cube_step:g}", args.scale, overrides)
    render("table", table_dir, f"0:360:{args.table_step:g}", args.scale, overrides)
    ball_dir = work / f"ballbar_{args.ball_step:g}"
    # The laser plane (azimuth 30 degrees) meets the ball bar's spheres within 14 degrees of table angles
    # 30 and 210.
    ball_angles = np.concatenate([np.arange(16, 44.01, args.ball_step), np.arange(196, 224.01, args.ball_step)])
    render("ballbar", ball_dir, ",".join(f"{a:g}" for a in ball_angles), args.scale, overrides)
    truth = json.loads((cube_dir / "frame_0000.truth.json").read_text())
    exact = work / "exact.yaml"
    Calibration.from_sim_truth(truth).write(exact)

    rows, times = {}, {}
    for name, cal in (("calibrated", calibration), ("exact (baseline)", exact)):
        for label, folder, extra in (
            ("table", table_dir, []),
            ("table, cropped", table_dir, ["--crop"]),
            ("cube", cube_dir, []),
        ):
            if extra and name != "calibrated":
                continue
            out = work / f"{label.replace(', ', '_')}_{name.split()[0]}.ply"
            t = time.perf_counter()
            quiet(["reconstruct", folder, "--calibration", cal, "--out", out, "--window", args.window, *extra])
            times[(name, label)] = time.perf_counter() - t
            points = true_table_points(out, cal, truth)
            rows[(name, label)] = cube_figures(points) if label == "cube" else table_figures(points)

    print(
        f"\nWhole pipeline on the virtual LPRF, {rig.width}x{rig.height}, speckle 0.3; calibration "
        f"(`lprf calibrate all`) {calibrate_s:.1f} s; tracker window {args.window} px; errors against the "
        "simulator's true surfaces"
    )
    print(
        f"\n{'table top':28s} {'points':>8s} {'std mm':>8s} {'mean mm':>8s} {'time s':>7s}   target ≤ 0.05 mm "
        "(thesis 0.49 / 0.28 cropped)"
    )
    for key, row in rows.items():
        if key[1] != "cube":
            print(
                f"{key[1] + ' / ' + key[0]:28s} {row['points']:8d} {row['std']:8.4f} {row['mean']:+8.4f} "
                f"{times[key]:7.1f}"
            )
    print(
        f"\n{'cube, 360 deg':28s} {'points':>8s} {'RMS mm':>8s} {'>0.5 mm':>8s} {'off edges':>10s} "
        f"{'max off edges':>14s} {'at edges':>9s} {'time s':>7s}   target RMS ≤ 0.1 mm"
    )
    for key, row in rows.items():
        if key[1] == "cube":
            print(
                f"{key[0]:28s} {row['points']:8d} {row['rms']:8.4f} {100 * row['over']:7.2f}% "
                f"{100 * row['over_off_edges']:9.3f}% {row['max_off_edges']:13.3f}  {100 * row['edge_fraction']:7.2f}% "
                f"{times[key]:7.1f}"
            )
    print("\nlprf evaluate on the calibrated scans (the precision issue's targets):")
    for name, cal in (("calibrated", calibration), ("exact", exact)):
        quiet(
            [
                "reconstruct",
                ball_dir,
                "--calibration",
                cal,
                "--out",
                work / f"ballbar_{name}.ply",
                "--window",
                args.window,
            ]
        )
    for label, kind, scan, cal in (
        ("table", "plane", "table_calibrated", calibration),
        ("cube", "cube", "cube_calibrated", ""),
        ("ballbar", "ballbar", "ballbar_calibrated", calibration),
        ("ballbar/exact", "ballbar", "ballbar_exact", exact),
    ):
        report = work / f"evaluation_{scan}"
        quiet(["evaluate", kind, work / f"{scan}.ply", "--out", report, *(["--calibration", cal] if cal else [])])
        print_checks(label, json.loads((report / "figures.json").read_text()))
    print("\nlprf evaluate on the cube reconstructed with a known error put into the calibration:")
    for label, error in (("scale x 1.005", {"scale": 1.005}), ("tilt 0.2 deg", {"tilt_deg": 0.2})):
        name = label.split()[0]
        wrong = work / f"calib_{name}.yaml"
        read_calibration(calibration).with_laser_plane(**error).write(wrong)
        quiet(
            [
                "reconstruct",
                cube_dir,
                "--calibration",
                wrong,
                "--out",
                work / f"cube_{name}.ply",
                "--window",
                args.window,
            ]
        )
        report = work / f"evaluation_cube_{name}"
        quiet(["evaluate", "cube", work / f"cube_{name}.ply", "--out", report])
        figures = json.loads((report / "figures.json").read_text())
        print_checks(label, figures)
        failed = [k for k, c in figures["checks"].items() if not c["pass"]]
        print(f"  {label:14s} {'detected' if failed else 'NOT DETECTED'}: {len(failed)} check(s) fail")
    print(
        f"\n'at edges': points within {EDGE_M * 1000:g} mm of a cube edge (its base edges on the table included); "
        f"'off edges': the rest."
    )


if __name__ == "__main__":
    main()
