"""`lprf evaluate KIND SCAN --out DIR`: the precision evaluation of a scan against a known artifact."""

from __future__ import annotations

import time
from pathlib import Path

from lprf.errors import LprfError


def register(sub):
    ev = sub.add_parser(
        "evaluate",
        help="precision evaluation of a scan: plane, cube or ballbar",
        description="Fits the artifact automatically and writes report.md (the thesis's tables), "
        "figures.json (every figure) and PNG figures into --out; checks the figures "
        "against acceptance limits (exit 0 either way; see the report's Checks).",
    )
    ev.add_argument("kind", choices=("plane", "cube", "ballbar"))
    ev.add_argument("scan", help="PLY (lprf reconstruct, or a saved scan)")
    ev.add_argument("--out", required=True, help="report folder")
    ev.add_argument(
        "--calibration",
        default="",
        help="the calibration the scan was made with (ballbar: a scale-corrected copy is written)",
    )
    ev.add_argument(
        "--artifact",
        default="",
        metavar="YAML",
        help="artifact parameters, a YAML file or inline text: threshold_mm; plane: patch_mm; cube: "
        "frustum: {base_mm, cuboid_mm, top_mm, height_mm} or planes: [[nx, ny, nz, offset_mm], ...]; "
        "ballbar: distance_mm, radius_mm; limits: {plane_std_mm, angle_std_deg, edge_error_mm, "
        "ballbar_error_mm}",
    )
    ev.set_defaults(handler=run_evaluate)


def run_evaluate(args):
    from .evaluation_report import checks_summary, evaluate_scan

    text = args.artifact
    if text and Path(text).suffix in (".yaml", ".yml"):
        try:
            text = Path(text).read_text()
        except OSError as exc:
            raise LprfError(f"--artifact {args.artifact}: {exc.strerror}") from None
    started = time.perf_counter()
    report, _, checks = evaluate_scan(args.kind, args.scan, args.out, text, args.calibration)
    print(f"{args.kind}: wrote {report} in {time.perf_counter() - started:.1f} s; {checks_summary(checks)}")
