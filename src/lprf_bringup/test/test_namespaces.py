"""Two rigs on one ROS graph: two virtual LPRF node sets in one DDS domain, started from one profile in the
namespaces rig_a and rig_b (what `lprf up --namespace` does), each showing the thesis cube. Each rig's scan
holds only its own camera's lines, and its frames carry its namespace."""

import math

import numpy as np
import pytest
from lprf_interfaces.action import Scan
from lprf_interfaces.msg import LaserLine

from lprf.client import Actions, Watch
from lprf.testing import SimProcess
from lprf_bringup.bringup import load_profile
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.ply import read_ply
from lprf_sim import Renderer, Rig, scene as scenes

RIGS = ("rig_a", "rig_b")
CUBE = scenes.cube_scene()
# Cuts 60 degrees apart: the cube has a 90-degree symmetry, so a line of the other rig's, whose table rests
# at another angle, would fall off the cube at most of them.
STEP_DEG = 60.0

PROFILE = """
nodes:
  table:
    module: lprf_table.node
    set: {{port: "${{run_dir}}/ttyMARS8", speed_deg_s: 360.0, acceleration_deg_s2: 1440.0}}
  camera:
    module: lprf_camera.node
    set: {{backend: sim, sim_scene: cube, sim_scale: 0.25, frame_rate: 10.0}}
  tracker:
    module: lprf_tracker.node
    set: {{min_peak: 40.0}}
  reconstruction:
    module: lprf_reconstruction.node
    set: {{calibration_file: "{calibration}", scan.output_dir: "${{output_dir}}", scan.settle_s: 0.2,
           scan.volume_radius_mm: 130.0, scan.volume_height_mm: 120.0, scan.line_timeout_s: 60.0}}
"""
# The line timeout: two rigs' sim cameras render every frame of a turning table anew (0.75 s each on 2
# cores); beside two CPU hogs a step's line took over the default 10 s. The test is about names, not speed.


@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """The simulator's exact calibration (both rigs are the default one): this test checks the names."""
    truth = Renderer(Rig().scaled(0.25)).render(scenes.cube_scene(), 0.0, noise=False).truth
    path = tmp_path_factory.mktemp("rigs") / "calib.yaml"
    Calibration.from_sim_truth(truth).write(path)
    return path


def start_rig(processes, tmp_path, namespace, calibration):
    folder = tmp_path / namespace
    folder.mkdir()
    (folder / "rig.yaml").write_text(PROFILE.format(calibration=calibration))
    SimProcess(processes, folder / "ttyMARS8")
    for spec in load_profile(str(folder / "rig.yaml"), folder, folder, namespace).processes:
        processes.start(*spec.argv)


def test_two_rigs_in_one_domain_each_scan_gets_only_its_own_rigs_lines(calibration, processes, ros_node, tmp_path):
    lines = {}
    for namespace in RIGS:
        start_rig(processes, tmp_path, namespace, calibration)
        lines[namespace] = Watch(ros_node, LaserLine, f"/{namespace}/laser_line", keep=True)
    for namespace in RIGS:  # one after the other: the other rig's table rests meanwhile, its camera streams
        scans = Actions(ros_node, Scan, f"/{namespace}/scan")
        goal = Scan.Goal(
            mode=Scan.Goal.STEP,
            start_angle=0.0,
            end_angle=math.radians(300.0),
            step=math.radians(STEP_DEG),
            output_path=str(tmp_path / namespace / "scan.ply"),
        )
        result = scans.result(scans.send(goal), timeout=180)
        assert result.success and result.cut_count == 6, (namespace, result.message)
        points = np.column_stack([read_ply(result.path)[k] for k in "xyz"])
        on_cube = CUBE.surface_distance(points) * 1000 < 0.5
        assert len(points) > 500 and np.mean(on_cube) > 0.99, (namespace, len(points), np.mean(on_cube))
    for namespace, watch in lines.items():
        frames = {m.header.frame_id for m in watch.messages}
        assert frames == {f"{namespace}/lprf_camera_optical_frame"}, (namespace, frames)
