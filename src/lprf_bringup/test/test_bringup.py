"""`lprf up`: profiles and the ROS 2 parameter files they name; the supervised node set over DDS (every
node up with the profile's parameters, a SIGKILLed node or helper started again, a clean stop on SIGTERM);
configuration errors and missing devices reported at once."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from lprf.errors import LprfError
from lprf.testing import process_alive
from lprf_bringup.bringup import UpProcess, available_profiles, load_profile, ros_package_and_executable

ROOT = Path(__file__).resolve().parents[3]


def test_embedded_profiles_name_standard_parameter_files_and_real_executables(tmp_path):
    assert {"sim", "hardware"} <= set(available_profiles())
    for name in available_profiles():
        profile = load_profile(name, tmp_path / "run", tmp_path / "out")
        params = yaml.safe_load(profile.parameters.read_text())
        nodes = [spec for spec in profile.processes if not spec.helper]
        # Every key names a node of the profile (a node without parameters needs none).
        assert set(params) <= {f"/**/lprf_{spec.name}" for spec in nodes} and len(params) >= 5
        assert all(set(v) == {"ros__parameters"} for v in params.values())
        for spec in nodes:
            package, executable = ros_package_and_executable(spec)
            setup = (ROOT / "src" / package / "setup.py").read_text()
            assert f'"{executable} = {spec.argv[1]}:main"' in setup, (package, executable)
    sim = load_profile("sim", tmp_path / "run", tmp_path / "out")
    table = next(s for s in sim.processes if s.name == "table")
    assert table.needs == ["mars8_sim"] and f"port:={(tmp_path / 'run').resolve()}/ttyMARS8" in table.argv
    assert [s.name for s in sim.processes][0] == "mars8_sim"
    # The nodes whose requests name paths keep to the run's output folder (lists are substituted too).
    roots = f'allowed_roots:=["{(tmp_path / "out").resolve()}"]'
    assert {s.name for s in sim.processes if roots in s.argv} == {"calibration", "reconstruction", "inspection"}


@pytest.mark.parametrize(
    "text, words",
    [
        ("nodes: {}", "give `nodes:`"),
        ("nodes: {camera: {module: lprf_camera.node}}\nextra: 1", "unknown keys"),
        ("nodes: {camera: {}}", "needs `module:`"),
        ("nodes: {table: {module: lprf_table.node, needs: [sim]}}", "not helpers"),
        ("nodes: {camera: {module: m, set: {a: '${home}'}}}", "only ${run_dir} and ${output_dir}"),
        ("parameters: none.yaml\nnodes: {camera: {module: m}}", "does not exist"),
        ("parameters: bad.params.yaml\nnodes: {camera: {module: m}}", "not a ROS 2 parameter file"),
        ("nodes: [1, 2", "is not valid YAML"),
        ("devices: [{what: x}]\nnodes: {camera: {module: m}}", "needs `path:`"),
    ],
)
def test_bad_profiles_are_refused_with_the_reason(tmp_path, text, words):
    (tmp_path / "bad.params.yaml").write_text("camera: {backend: sim}\n")
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(LprfError, match=re.escape(words)):
        load_profile(str(tmp_path / "p.yaml"), tmp_path, tmp_path)


def test_a_parameter_file_keyed_by_a_bare_node_name_is_refused_with_the_fix(tmp_path):
    """A bare key matches only a node in the root namespace: the nodes, in /lprf, would silently drop it."""
    (tmp_path / "p.params.yaml").write_text("lprf_camera:\n  ros__parameters:\n    backend: sim\n")
    (tmp_path / "p.yaml").write_text("parameters: p.params.yaml\nnodes: {camera: {module: lprf_camera.node}}\n")
    with pytest.raises(LprfError, match=re.escape("write /**/lprf_camera (any namespace) instead")):
        load_profile(str(tmp_path / "p.yaml"), tmp_path, tmp_path)


@pytest.mark.parametrize("given, expected", [(None, "/lprf"), ("rig_a", "/rig_a"), ("/cell_2/rig_b/", "/cell_2/rig_b")])
def test_every_node_of_a_profile_runs_in_the_namespace_given(tmp_path, given, expected):
    profile = load_profile("sim", tmp_path / "run", tmp_path / "out", given)
    for spec in profile.processes:
        if not spec.helper:
            ros_args = spec.argv[spec.argv.index("--ros-args") + 1 :]
            assert ros_args[:2] == ["-r", f"__ns:={expected}"], spec.argv


def test_two_rigs_get_folders_of_their_own():
    from lprf_bringup.bringup import default_folders

    assert default_folders(None) == default_folders("/lprf") == ("lprf_run", "lprf_output")
    assert default_folders("cell_2/rig_b") == ("lprf_run_cell_2_rig_b", "lprf_output_cell_2_rig_b")


@pytest.mark.parametrize("bad", ["2rig", "rig-a", "rig a", "/rig//a"])
def test_a_namespace_that_is_no_ros_name_is_refused(tmp_path, bad):
    with pytest.raises(LprfError, match="give a ROS name such as rig_a"):
        load_profile("sim", tmp_path / "run", tmp_path / "out", bad)


def seconds(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def sim_calibration(path):
    """The virtual LPRF's exact calibration, written to `path`."""
    from lprf_calibration.calibration_file import Calibration
    from lprf_sim import Renderer, Rig, scene as scenes

    truth = Renderer(Rig().scaled(0.25)).render(scenes.cube_scene(), 0.0, noise=False).truth
    Calibration.from_sim_truth(truth).write(path)
    return path


def test_the_sim_node_set_comes_up_survives_sigkill_and_stops_cleanly(ros_env, ros_node, tmp_path):
    from lprf_interfaces.msg import LaserLine, TableState
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from lprf.client import Watch

    up = UpProcess("sim", tmp_path / "run", tmp_path / "out", ros_env)
    try:
        up.wait_up(timeout=60)
        status = up.status()
        assert set(status) == {"mars8_sim", "camera", "table", "tracker", "calibration", "reconstruction", "inspection"}
        images = Watch(ros_node, Image, "/lprf/image_raw", qos_profile_sensor_data)
        lines = Watch(ros_node, LaserLine, "/lprf/laser_line")
        states = Watch(ros_node, TableState, "/lprf/table/state")
        # The parameter file reached the nodes: the camera runs binned to 648x486, the table on the pty.
        assert images.wait_for(lambda m: m.width == 648 and m.height == 486, 60)
        assert states.wait_for(lambda m: m.fault_code == 0, 60)
        assert lines.wait_for(lambda m: len(m.u) > 0, 60)
        for name in ("tracker", "mars8_sim"):
            pid = status[name]["pid"]
            os.kill(pid, signal.SIGKILL)
            up.expect(rf"{name} stopped \(killed by SIGKILL\); starting it again in 1 s", timeout=10)
            up.expect(rf"{name} restarted \(pid \d+, restart 1\)", timeout=30)
        restarted = time.time()
        assert lines.wait_for(lambda m: seconds(m.header.stamp) > restarted, 60), "the restarted tracker publishes"
        # The table node reconnects to the restarted simulator (a new pty behind the same link).
        assert states.wait_for(lambda m: seconds(m.header.stamp) > restarted and m.fault_code == 0, 60)
        status = up.status()
        assert status["tracker"]["restarts"] == 1 and status["tracker"]["last_exit"] == "killed by SIGKILL"
        pids = [v["pid"] for v in status.values()]
    finally:
        code = up.stop()
    assert code == 0
    up.expect("lprf up: stopped", timeout=5)
    assert not any(process_alive(pid) for pid in pids)
    assert not (tmp_path / "run" / "ttyMARS8").exists()  # the simulator removed its link
    logs = {p.stem for p in (tmp_path / "run" / "logs").glob("*.log")}
    assert logs == set(status) and "restart" not in (tmp_path / "run" / "logs" / "camera.log").read_text()


def test_a_configuration_error_stops_the_set_with_the_nodes_message(ros_env, tmp_path):
    (tmp_path / "p.params.yaml").write_text("/**/lprf_camera:\n  ros__parameters:\n    backend: nonsense\n")
    (tmp_path / "p.yaml").write_text("parameters: p.params.yaml\nnodes:\n  camera: {module: lprf_camera.node}\n")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "lprf.cli",
            "up",
            str(tmp_path / "p.yaml"),
            "--run-dir",
            str(tmp_path / "run"),
            "--output-dir",
            str(tmp_path / "out"),
        ],
        env=ros_env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stdout + result.stderr
    assert (
        "camera stopped with a configuration error" in result.stderr and "unknown backend 'nonsense'" in result.stderr
    )
    assert "Traceback" not in result.stderr + result.stdout


def test_a_missing_device_fails_fast(ros_env, tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "lprf.cli",
            "up",
            "hardware",
            "--run-dir",
            str(tmp_path / "run"),
            "--output-dir",
            str(tmp_path / "out"),
        ],
        env=ros_env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2 and "/dev/ttyUSB0 does not exist" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "run" / "logs").exists()


def turning_scan(ros_node, path, past_deg):
    """A continuous scan of 270 deg at 30 deg/s sent to /lprf/scan, once the table has turned past `past_deg`:
    (the client, the goal's handle)."""
    import math

    from lprf_interfaces.action import Scan

    from lprf.client import Actions

    scans = Actions(ros_node, Scan, "/lprf/scan")
    handle = scans.send(
        Scan.Goal(
            mode=Scan.Goal.CONTINUOUS,
            start_angle=0.0,
            end_angle=math.radians(270.0),
            speed=math.radians(30.0),
            output_path=str(path),
        )
    )
    assert scans.spin_until(lambda: any(f.angle > math.radians(past_deg) for f in scans.feedback), 60)
    return scans, handle


def test_nodes_killed_during_scans_are_restarted_and_nothing_saved_is_lost(ros_env, ros_node, tmp_path):
    """SIGKILL during scans under `lprf up`: the tracker (the scan goes on and reports the restart), the
    table while it turns (a partial scan, saved, with the reason), the reconstruction node itself (the
    client is told; the restarted node recovers the cuts from its journal). Saved scans and the
    calibration are untouched throughout."""
    import hashlib
    import math

    from lprf_interfaces.action import Scan
    from lprf_interfaces.srv import SaveScan

    from lprf.client import Actions, call, set_string_parameter

    def digest(path):
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()

    calibration = sim_calibration(tmp_path / "calib.yaml")
    up = UpProcess("sim", tmp_path / "run", tmp_path / "out", ros_env)
    try:
        up.wait_up(timeout=60)
        assert set_string_parameter(ros_node, "lprf_reconstruction", "calibration_file", str(calibration)).successful

        def step_scan(name, kill=None, cuts_before_kill=2):
            scans = Actions(ros_node, Scan, "/lprf/scan")
            handle = scans.send(
                Scan.Goal(
                    mode=Scan.Goal.STEP,
                    start_angle=0.0,
                    end_angle=math.radians(300.0),
                    step=math.radians(60.0),
                    output_path=str(tmp_path / "out" / name),
                )
            )
            if kill:
                assert scans.spin_until(lambda: scans.feedback and scans.feedback[-1].cuts >= cuts_before_kill, 120)
                os.kill(up.status()[kill]["pid"], signal.SIGKILL)
            return scans, scans.result(handle, timeout=180)

        _, first = step_scan("first.ply")
        assert first.success and first.cut_count == 6, first.message
        saved = {p: digest(p) for p in (first.path, first.path + ".json", calibration)}

        _, tracker_killed = step_scan("tracker.ply", kill="tracker")
        assert tracker_killed.success and tracker_killed.cut_count == 6, tracker_killed.message
        assert "the tracker restarted" in tracker_killed.message
        assert (
            "the tracker restarted" in json.loads(Path(tracker_killed.path + ".json").read_text())["interruptions"][0]
        )
        up.expect(r"tracker restarted \(pid \d+, restart 1\)", timeout=5)

        scans, handle = turning_scan(ros_node, tmp_path / "out" / "table.ply", past_deg=20.0)
        os.kill(up.status()["table"]["pid"], signal.SIGKILL)
        table_killed = scans.result(handle, timeout=120)
        assert not table_killed.success and table_killed.partial, table_killed.message
        assert "the table node stopped during the turn" in table_killed.message
        assert json.loads(Path(table_killed.path + ".json").read_text())["partial"] is True
        up.expect(r"table restarted \(pid \d+, restart 1\)", timeout=30)

        scans = Actions(ros_node, Scan, "/lprf/scan")
        handle = scans.send(
            Scan.Goal(
                mode=Scan.Goal.STEP,
                start_angle=0.0,
                end_angle=math.radians(300.0),
                step=math.radians(60.0),
                output_path=str(tmp_path / "out" / "own.ply"),
            )
        )
        assert scans.spin_until(lambda: scans.feedback and scans.feedback[-1].cuts >= 2, 120)
        cuts_seen = scans.feedback[-1].cuts
        os.kill(up.status()["reconstruction"]["pid"], signal.SIGKILL)
        with pytest.raises(LprfError, match="restarted or stopped while the goal ran"):
            scans.result(handle, timeout=120)
        up.expect(r"reconstruction restarted \(pid \d+, restart 1\)", timeout=30)
        # The dead node's service lingers in the graph until its lease ends, and a request can go to it: asked
        # again (saving is idempotent) until the restarted node answers, for up to two minutes (a loaded
        # machine's restart and discovery took over a minute once).
        deadline = time.monotonic() + 120.0
        while True:
            try:
                again = call(
                    ros_node,
                    SaveScan,
                    "/lprf/save_scan",
                    SaveScan.Request(path=str(tmp_path / "out" / "again.ply")),
                    15,
                )
                break
            except LprfError:
                if time.monotonic() > deadline:
                    raise
        assert again.success and again.partial, again.message
        recovered = json.loads((tmp_path / "out" / "own_interrupted.ply.json").read_text())
        assert recovered["partial"] is True and recovered["cuts"] >= cuts_seen
        assert "reconstruction node stopped" in recovered["interruptions"][0]
        assert not list((tmp_path / "out" / "scans").glob("*.scan-journal"))
        assert {p: digest(p) for p in saved} == saved
    finally:
        assert up.stop() == 0


def test_a_supervisor_killed_during_a_scan_leaves_no_process_behind(ros_env, ros_node, tmp_path):
    """SIGKILL cannot be caught, so lprf up cannot stop its children; they end with it (lprf.lifetime)."""

    from lprf.client import set_string_parameter

    calibration = sim_calibration(tmp_path / "calib.yaml")
    up = UpProcess("sim", tmp_path / "run", tmp_path / "out", ros_env)
    try:
        up.wait_up(timeout=60)
        pids = [v["pid"] for v in up.status().values()]
        assert set_string_parameter(ros_node, "lprf_reconstruction", "calibration_file", str(calibration)).successful
        turning_scan(ros_node, tmp_path / "out" / "scan.ply", past_deg=10.0)
        up.proc.kill()
        up.proc.wait(10)
        deadline = time.monotonic() + 2.0
        while any(process_alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.05)  # the kernel's signals to the children: nothing here to await them by
        left = [Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ") for pid in pids if process_alive(pid)]
        assert not left, f"processes outlived their supervisor: {left}"
    finally:
        up.stop()


def test_a_process_that_fast_dds_left_deaf_is_started_again(ros_env, tmp_path):
    """A restarted participant that cannot open its shared-memory port hears nothing while the others write
    into that port (seen once in the killed-node test beside two CPU hogs). The process here prints Fast
    DDS's line, coloured as Fast DDS prints it, on its first run only: the supervisor ends it, says why,
    and starts it again."""
    (tmp_path / "deaf_once.py").write_text(
        "import pathlib, time\n"
        "mark = pathlib.Path(__file__).with_suffix('.started')\n"
        "first = not mark.exists()\n"
        "mark.touch()\n"
        "line = '\\x1b[37;1m[RTPS_TRANSPORT_SHM Error] \\x1b[37mFailed init_port fastrtps_port7411: "
        "open_and_lock_file failed\\x1b[m'\n"
        "print('\\n'.join([line] * 3) if first else 'listening', flush=True)  # Fast DDS tries again, and says so\n"
        "time.sleep(600)\n"
    )
    (tmp_path / "p.yaml").write_text("nodes:\n  deaf: {module: deaf_once}\n")
    env = {**ros_env, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ros_env.get('PYTHONPATH', '')}"}
    up = UpProcess(str(tmp_path / "p.yaml"), tmp_path / "run", tmp_path / "out", env)
    try:
        said = up.expect(r"deaf: Fast DDS could not open its shared-memory port", timeout=60)
        assert "Failed init_port fastrtps_port7411" in said and "\x1b" not in said, said
        up.expect(r"deaf restarted \(pid \d+, restart 1\)", timeout=30)
        log = tmp_path / "run" / "logs" / "deaf.log"
        deadline = time.monotonic() + 30
        while "listening" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)  # the restarted process's first line, copied to its log: no event to await
        assert log.read_text().count("open_and_lock_file failed") == 3 and "listening" in log.read_text()
        status = up.status()["deaf"]
        assert status["restarts"] == 1 and status["last_exit"] == "ended by lprf up: deaf to DDS", status
    finally:
        assert up.stop() == 0
    up.expect("lprf up: stopped", timeout=10)  # every line said is seen by now
    assert sum("ending it to start it again" in line for line in up.output.seen) == 1, up.output.seen


def test_shared_memory_of_dead_participants_is_removed_and_live_ones_kept(tmp_path):
    """The rule of `fastdds shm clean`: a port or segment none of whose lock files is held has no owner."""
    import fcntl

    from lprf_bringup.dds_shm import remove_zombie_files

    files = [
        "fastrtps_port7411",
        "fastrtps_port7411_el",
        "sem.fastrtps_port7411_mutex",  # dead port
        "fastrtps_0123456789abcdef",
        "fastrtps_0123456789abcdef_el",  # dead segment
        "fastrtps_port7413",
        "fastrtps_port7413_el",
        "fastrtps_port7413_sl",  # live: _el held
        "fastrtps_fedcba9876543210",
        "fastrtps_fedcba9876543210_el",  # live segment
        "other_file",
        "fastrtps_port7415_el.bak",
    ]
    for name in files:
        (tmp_path / name).write_bytes(b"")
    held = [open(tmp_path / name, "ab") for name in ("fastrtps_port7413_el", "fastrtps_fedcba9876543210_el")]
    try:
        for lock in held:  # a live owner's flock, as Fast DDS holds it
            fcntl.flock(lock, fcntl.LOCK_SH)
        assert remove_zombie_files(tmp_path) == 0  # just made: their owners may be starting
        old = time.time() - 60
        for name in files:
            os.utime(tmp_path / name, (old, old))
        assert remove_zombie_files(tmp_path) == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files[5:])
    finally:
        for lock in held:
            lock.close()
    assert remove_zombie_files(tmp_path) == 2 and sorted(p.name for p in tmp_path.iterdir()) == sorted(files[10:])
    assert remove_zombie_files(tmp_path / "missing") == 0
