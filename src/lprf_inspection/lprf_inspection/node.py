"""The inspection node: serves evaluate (lprf_interfaces/Evaluate), the precision evaluation of a scan
against a known artifact, which lprf_inspection.evaluation_report carries out. An empty scan_path evaluates
the reconstruction node's last scan, saved first through its save_scan service; an empty calibration_path
takes the calibration the scan was made with, from the scan's metadata."""

from __future__ import annotations

import json

from lprf_interfaces.srv import Evaluate, SaveScan
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node

from lprf import names
from lprf.actions import call_from_callback, serve
from lprf.errors import LprfError
from lprf.node_main import run_node
from lprf.request_paths import RequestPaths

from .evaluation_report import check_kind, checks_summary, default_report_dir, evaluate_scan, scan_calibration

# Saving a scan of millions of points writes tens of megabytes: allow it time, and send the request once.
SAVE_TIMEOUT_S = 120.0


class InspectionNode(Node):
    def __init__(self):
        super().__init__("lprf_inspection", namespace=names.DEFAULT_NAMESPACE)
        # No folder of its own: the scans and calibrations it reads are the other nodes'.
        self.paths = RequestPaths(self, lambda: [], "none of its own (scan_path, calibration_path, output_dir)")
        self.save_scan = self.create_client(SaveScan, names.SAVE_SCAN, callback_group=ReentrantCallbackGroup())
        serve(self, Evaluate, names.EVALUATE, self._evaluate, callback_group=MutuallyExclusiveCallbackGroup())

    def _last_scan(self) -> str:
        """The reconstruction node's last scan, saved now; its path."""
        reply, reason = call_from_callback(self.save_scan, SaveScan.Request(), SAVE_TIMEOUT_S)
        if reply is None:
            raise LprfError(f"no scan_path, and {reason}: give a PLY, or start the reconstruction node and run a scan")
        if not reply.success:
            raise LprfError(f"no scan_path, and the last scan could not be saved: {reply.message}")
        return reply.path

    def _evaluate(self, request, response):
        try:
            check_kind(request.kind)  # the request's own paths too, before a last scan is saved for nothing
            out = request.output_dir and self.paths.check(request.output_dir, "output_dir")
            calibration = request.calibration_path and self.paths.check(request.calibration_path, "calibration_path")
            path = self.paths.check(request.scan_path or self._last_scan(), "scan_path")
            out = out or self.paths.check(default_report_dir(path, request.kind), "output_dir")
            named = "" if calibration else scan_calibration(path)
            if named:  # the one a scan's metadata names is checked too: the request chose the scan
                calibration = self.paths.check(named, "calibration_path")
            report, figures, checks = evaluate_scan(request.kind, path, out, request.artifact_yaml, calibration)
        except (LprfError, OSError) as exc:
            response.message = str(exc)
            return response
        response.success, response.report_path = True, str(report)
        response.figures_json = json.dumps({**figures, "checks": checks}, default=float)
        response.message = f"{request.kind}: {report} (calibration: {calibration or 'none'}); {checks_summary(checks)}"
        return response


def main(args=None):
    # Three threads: the evaluate callback waits on the save_scan reply, which another thread takes.
    return run_node(InspectionNode, "lprf_inspection", threads=3, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
