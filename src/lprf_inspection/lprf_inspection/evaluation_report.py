"""The evaluation's outputs: a Markdown report with the thesis's tables, a JSON file with every figure and
PNG figures (the patch-std heat map, the fitted planes coloured by residual, the edge errors), all
written atomically into one folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lprf import names
from lprf.fileio import write_bytes, write_text
from lprf.pictures import cloud_picture, png_bytes, pyplot


def figures(result: dict) -> dict:
    """The JSON-able figures (arrays used only for pictures left out, at any depth)."""
    return {k: figures(v) if isinstance(v, dict) else v for k, v in result.items() if not k.startswith("_")}


def write_report(
    result: dict, points: np.ndarray, out_dir: str | Path, source: str, checks: dict | None = None
) -> Path:
    """Writes report.md, figures.json and the PNGs; returns the report's path."""
    out = Path(out_dir)
    kind = result["kind"]
    lines = [f"# Precision evaluation: {kind}", "", f"Scan: `{source}`, {result['points']} points.", ""]
    pictures = []
    if kind == "plane":
        lines += _plane_section(result)
        pictures += _heatmaps(result)
    elif kind == "ballbar":
        lines += _ballbar_section(result)
    else:
        lines += _artifact_section(result)
        pictures.append(("planes.png", _residual_render(points, result["_residual_mm"], "residual to its face (mm)")))
        pictures.append(("edges.png", _edge_errors(result)))
    if checks:
        lines += ["", "## Checks", "", "| check | value | limit | result |", "|---|---|---|---|"]
        lines += [
            f"| {name} | {c['value']:.4f} | {c['limit']:g} | {'pass' if c['pass'] else '**FAIL**'} |"
            for name, c in checks.items()
        ]
    lines += ["", *[f"![{name}]({name})" for name, _ in pictures], ""]
    for name, png in pictures:
        write_bytes(out / name, png)
    payload = {**figures(result), "source": source, "checks": checks or {}}
    write_text(out / "figures.json", json.dumps(payload, indent=1, default=float) + "\n")
    write_text(out / "report.md", "\n".join(lines))
    return out / "report.md"


def _plane_section(r):
    cropped = r.get("cropped")
    columns = [("whole scan", r)] + (
        [("cropped to the calibrated region", cropped)] if cropped and "gap" not in cropped else []
    )
    rows = [
        "## Plane (thesis Sec. 5.2)",
        "",
        "| figure | " + " | ".join(name for name, _ in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for label, value in (
        ("support points", lambda c: f"{c['support_points']} of {r['points']}"),
        ("std of distances to the least-squares plane", lambda c: f"{c['std_mm']:.4f} mm"),
        ("largest distance", lambda c: f"{c['max_abs_mm']:.4f} mm"),
        (f"patches of {r['patch_mm']:g} mm", lambda c: f"{c['patches']}"),
        ("patch std: mean / max", lambda c: f"{c['patch_std_mm']['mean']:.4f} / {c['patch_std_mm']['max']:.4f} mm"),
    ):
        rows.append(f"| {label} | " + " | ".join(value(c) for _, c in columns) + " |")
    if cropped is None:
        rows += [
            "",
            "Not cropped to the calibrated region: "
            + r.get("crop_note", "give the calibration (--calibration) to crop."),
        ]
    elif "gap" in cropped:
        rows += ["", f"Cropped to the calibrated region: {cropped['gap']}."]
    return rows


def _ballbar_section(r):
    rows = [
        "## Ball bar",
        "",
        "| sphere | centre (mm) | radius (mm) | radius error (mm) | fit RMS (mm) | points |",
        "|---|---|---|---|---|---|",
    ]
    for k, s in enumerate(r["spheres"]):
        c = ", ".join(f"{x:.3f}" for x in s["centre_mm"])
        rows.append(
            f"| {k + 1} | {c} | {s['radius_mm']:.4f} | {s['radius_error_mm']:+.4f} | {s['rms_mm']:.4f} | "
            f"{s['points']} |"
        )
    rows += [
        "",
        f"Centre distance {r['distance_mm']:.4f} mm against {r['nominal_mm']:.4f} mm: error "
        f"{r['error_mm']:+.4f} mm; scale correction factor {r['scale_correction']:.6f}.",
    ]
    return rows


def _artifact_section(r):
    rows = [
        f"## Faces ({r['faces_assigned']} of {r['faces_total']} found; {r['planes_found']} planes fitted)",
        "",
        "| face | support points | std (mm) |",
        "|---|---|---|",
    ]
    rows += [
        f"| {f['face']} | {f['support_points']} | {f['std_mm']:.4f} |"
        if f["found"]
        else f"| {f['face']} | — | not found |"
        for f in r["faces"]
    ]
    rows += [
        "",
        "## Angles between planes (thesis Table 5.1)",
        "",
        "| nominal (deg) | pairs | mean (deg) | std (deg) | largest error (deg) |",
        "|---|---|---|---|---|",
    ]
    rows += [
        f"| {g['nominal_deg']:g} | {g['count']} | {g['mean_deg']:.4f} | {g['std_deg']:.4f} | {g['max_error_deg']:.4f} |"
        for g in r["angle_groups"]
    ]
    rows += [
        "",
        "## Edge lengths (thesis Table 5.2)",
        "",
        "| V1 | V2 | nominal (mm) | measured (mm) | error (mm) |",
        "|---|---|---|---|---|",
    ]
    for e in r["edges"]:
        if "gap" in e:
            rows.append(f"| {e['v1']} | {e['v2']} | {e['nominal_mm']:.3f} | — | gap: {e['gap']} |")
        else:
            rows.append(
                f"| {e['v1']} | {e['v2']} | {e['nominal_mm']:.3f} | {e['measured_mm']:.3f} | {e['error_mm']:+.3f} |"
            )
    gaps = [v for v in r["vertices"] if "gap" in v]
    if gaps:
        rows += ["", "Vertices not determined: " + "; ".join(f"{v['vertex']}: {v['gap']}" for v in gaps) + "."]
    return rows


def _heatmaps(r) -> list:
    """Patch std in mm over the plane with a colour bar, for the whole scan and cropped to the calibrated
    region, on one colour scale (the thesis's Figs. 5.6/5.7)."""
    maps = [("heatmap.png", "whole scan", r)]
    if r.get("cropped") and "gap" not in r["cropped"]:
        maps.append(("heatmap_cropped.png", "cropped to the calibrated region", r["cropped"]))
    top = max(float(np.nanmax(m["_grid_mm"])) if np.isfinite(m["_grid_mm"]).any() else 0.0 for _, _, m in maps)
    return [
        (
            name,
            _heatmap(
                m["_grid_mm"], r["_grid_origin_mm"], r["patch_mm"], f"{title}: std {m['std_mm']:.4f} mm", max(top, 1e-6)
            ),
        )
        for name, title, m in maps
    ]


def _heatmap(grid, origin, size, title, top) -> bytes:
    plt = pyplot()
    (u0, v0) = origin
    fig, ax = plt.subplots(figsize=(7, 6))
    image = ax.imshow(
        grid.T,
        origin="lower",
        cmap="viridis",
        vmin=0.0,
        vmax=top,
        extent=(u0, u0 + grid.shape[0] * size, v0, v0 + grid.shape[1] * size),
    )
    fig.colorbar(image, ax=ax, label="std of the patch (mm)")
    ax.set_xlabel("in-plane u (mm)")
    ax.set_ylabel("in-plane v (mm)")
    ax.set_title(f"{title}, patches of {size:g} mm")
    return png_bytes(fig)


def _residual_render(points, residual_mm, label, max_points=150_000) -> bytes:
    ok = np.isfinite(residual_mm)
    limit = max(float(np.percentile(np.abs(residual_mm[ok]), 99)), 1e-6) if ok.any() else 1.0
    return cloud_picture(
        points[ok] * 1000,
        residual_mm[ok],
        "fitted planes: support points by residual",
        max_points,
        cmap="coolwarm",
        limits=(-limit, limit),
        label=label,
    )


def _edge_errors(r) -> bytes:
    plt = pyplot()
    edges = [e for e in r["edges"] if "error_mm" in e]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.bar(range(len(edges)), [e["error_mm"] for e in edges], color="tab:blue")
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(range(len(edges)), [f"{e['nominal_mm']:.1f}" for e in edges], rotation=90)
    ax.set_xlabel("edge (nominal length, mm)")
    ax.set_ylabel("error (mm)")
    ax.set_title(f"edge length errors ({len(edges)} of {len(r['edges'])} edges determined)")
    fig.tight_layout()
    return png_bytes(fig)


KINDS = ("plane", "cube", "ballbar")
# Acceptance limits (the precision issue's targets for the virtual LPRF); a real rig sets its own.
LIMITS = {"plane_std_mm": 0.05, "angle_std_deg": 0.05, "edge_error_mm": 0.2, "ballbar_error_mm": 0.05}


def check_kind(kind: str) -> None:
    from .evaluation import EvaluationError

    if kind not in KINDS:
        raise EvaluationError(f"kind '{kind}': use one of {', '.join(KINDS)}")


def default_report_dir(scan_path: str | Path, kind: str) -> str:
    """Where a scan's evaluation goes when no folder is given: beside it (scan_cube_evaluation/)."""
    return str(Path(scan_path).with_suffix("")) + f"_{kind}_evaluation"


def scan_calibration(scan_path: str | Path) -> str:
    """The calibration a scan was made with, as its metadata records it ('' when it does not)."""
    from lprf_reconstruction.ply import read_scan_metadata

    return str(read_scan_metadata(scan_path).get("calibration") or "")


def checks_summary(checks: dict) -> str:
    failed = [name for name, check in checks.items() if not check["pass"]]
    return f"{len(failed)} check(s) failed: {', '.join(failed)}" if failed else f"all {len(checks)} checks pass"


def evaluate_scan(
    kind: str, scan_path: str | Path, out_dir: str | Path, artifact_yaml: str = "", calibration_path: str | Path = ""
) -> tuple:
    """Reads the scan, evaluates it as `kind` with the artifact's parameters (YAML: threshold_mm; plane:
    patch_mm; cube: frustum: {...} or planes: [...]; ballbar: distance_mm, radius_mm; limits: {...}),
    writes the report folder. A ball bar with a calibration also writes the scale-corrected calibration.
    Returns (report path, figures, checks)."""
    from lprf_calibration.calibration_file import read_calibration
    from lprf_reconstruction.ply import read_ply

    from .evaluation import (
        Artifact,
        EvaluationError,
        evaluate_artifact,
        evaluate_ballbar,
        evaluate_plane,
        parse_mapping,
    )

    check_kind(kind)
    spec = parse_mapping(artifact_yaml)
    limits = {**LIMITS, **{k: float(v) for k, v in (spec.pop("limits", None) or {}).items()}}
    threshold = _positive(spec.pop("threshold_mm", 0.5), "threshold_mm") / 1000
    cloud = read_ply(scan_path)
    if not {"x", "y", "z"} <= set(cloud):
        raise EvaluationError(f"{scan_path} has no x, y, z fields")
    points = np.column_stack([cloud["x"], cloud["y"], cloud["z"]])
    finite = np.all(np.isfinite(points), axis=1)
    points = points[finite]
    cloud = {name: values[finite] for name, values in cloud.items()}
    calibration = read_calibration(calibration_path, need=("laser_plane",)) if calibration_path else None
    if kind == "plane":
        in_region, note = _in_calibrated_region(scan_path, cloud, points, calibration)
        result = evaluate_plane(
            points, threshold, _positive(spec.pop("patch_mm", 10.0), "patch_mm") / 1000, in_region=in_region
        )
        checks = {"plane std (mm)": _check(result["std_mm"], limits["plane_std_mm"])}
        if note:
            result["crop_note"] = note
        elif "gap" not in result["cropped"]:
            checks["plane std, cropped (mm)"] = _check(result["cropped"]["std_mm"], limits["plane_std_mm"])
    elif kind == "ballbar":
        result = evaluate_ballbar(
            points,
            _positive(spec.pop("distance_mm", 100.0), "distance_mm") / 1000,
            _positive(spec.pop("radius_mm", 12.5), "radius_mm") / 1000,
            threshold,
        )
        checks = {"ball-bar distance error (mm)": _check(abs(result["error_mm"]), limits["ballbar_error_mm"])}
    else:
        result = evaluate_artifact(points, Artifact.from_spec(spec), threshold)
        spec = {}
        checks = {
            f"angle std, {g['nominal_deg']:g} deg group": _check(g["std_deg"], limits["angle_std_deg"])
            for g in result["angle_groups"]
            if g["count"] > 1
        }
        errors = [abs(e["error_mm"]) for e in result["edges"] if "error_mm" in e]
        if errors:
            checks["largest edge error (mm)"] = _check(max(errors), limits["edge_error_mm"])
        gaps = sum("gap" in e for e in result["edges"])
        if gaps:
            checks["edges not determined"] = {"value": float(gaps), "limit": 0.0, "pass": False}
    if spec:
        raise EvaluationError(f"unknown artifact parameters for {kind}: {sorted(spec)}")
    out = Path(out_dir)
    report = write_report(result, points, out, str(scan_path), checks)
    if kind == "ballbar" and calibration is not None:
        _write_scale_corrected(calibration, result["scale_correction"], out / "calibration_scale_corrected.yaml")
    return report, figures(result), checks


def _in_calibrated_region(scan_path, cloud, points, calibration) -> tuple:
    """(mask of the points seen inside the calibration's region of the image, None), or (None, why not):
    each point goes back to the camera frame at its cut's table angle and through the camera model."""
    from lprf_calibration.camera_step import in_calibrated_region
    from lprf_reconstruction.core import Model, image_points, table_to_camera
    from lprf_reconstruction.ply import read_scan_metadata

    if calibration is None:
        return None, "give the calibration (--calibration) to crop."
    region = calibration.lprf.get("calibrated_region")
    if not region:
        return None, "the calibration has no calibrated region (run the camera step)."
    metadata = read_scan_metadata(scan_path)
    frame = str(metadata.get("frame_id") or "")
    model = Model.from_calibration(calibration, float(metadata.get("board_thickness_mm", 0.0)))
    if names.is_frame(frame, names.CAMERA_OPTICAL_FRAME):
        camera = points
    elif names.is_frame(frame, names.TABLE_FRAME) and model.has_table and "angle" in cloud:
        camera = np.empty_like(points)
        angles = cloud["angle"]
        for angle in np.unique(angles):
            at = angles == angle
            camera[at] = table_to_camera(model, points[at], float(angle))
    else:
        return None, (
            f"the scan's frame ({frame or 'not recorded beside it'}) and fields do not say where each "
            f"point was seen: crop needs a {names.CAMERA_OPTICAL_FRAME} scan, or a {names.TABLE_FRAME} scan with an "
            "angle "
            "field and a calibration with the table axis."
        )
    return in_calibrated_region(image_points(model, camera), region), None


def _write_scale_corrected(calibration, factor, path):
    corrected = calibration.with_laser_plane(scale=factor)
    corrected.lprf["scale_correction"] = {"factor": factor, "from": "ball-bar evaluation"}
    corrected.write(path)


def _positive(value, name):
    try:
        value = float(value)
    except (TypeError, ValueError):
        value = -1.0
    if not value > 0:
        from .evaluation import EvaluationError

        raise EvaluationError(f"{name} must be a positive number")
    return value


def _check(value, limit):
    return {"value": float(value), "limit": float(limit), "pass": bool(value <= limit)}
