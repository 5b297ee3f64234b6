"""Every service and action of the node set, fuzzed over DDS: requests and goals whose every field is drawn at
random from its type (NaN and infinities, huge and negative numbers, unicode, paths that do not exist, are
folders, or are too long; all paths under this test's folder). Each is answered: success, or a refusal that
says why; no node stops, and no node logs a traceback (lprf.actions.serve logs one for an exception that
escaped a callback: a bug)."""

import importlib
import re

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from lprf import names
from lprf.client import Actions, call
from lprf.testing import start_virtual_lprf

EXAMPLES = 4
TIMEOUT_S = 120.0

texts = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)
numbers = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -1.0, 1e308, 1e-300, 3.0])


def paths(folder):
    """Paths under `folder` (existing, missing, a folder, unicode, too long), or empty."""
    names_ = texts.map(lambda t: t.replace("/", "_").replace("..", "_"))
    return st.sampled_from(
        ["", str(folder), str(folder / "missing" / "x.ply"), str(folder / ("n" * 300)), str(folder / "ä→𝄞.yaml")]
    ) | names_.map(lambda name: str(folder / f"f{name}"))


def request_of(message_type, folder):
    """Instances of a ROS request, goal or message type, each field drawn from its type, nested messages
    (a CameraInfo, its Header) and fixed-size arrays too."""
    return st.builds(
        message_type,
        **{name: field_of(name, kind, folder) for name, kind in message_type.get_fields_and_field_types().items()},
    )


def field_of(name, kind, folder):
    fixed = re.fullmatch(r"(\w+)\[(\d+)\]", kind)
    if fixed:
        size = int(fixed.group(2))
        return st.lists(field_of(name, fixed.group(1), folder), min_size=size, max_size=size)
    sequence = re.fullmatch(r"sequence<([\w/<=]+)(?:, \d+)?>", kind)
    if sequence:
        element = sequence.group(1)
        sane = st.floats(-360, 360) if element in ("double", "float") else st.nothing()  # angles in range too
        return st.lists(field_of(name, element, folder) | sane, max_size=3)
    if kind == "string" or kind.startswith("string<="):
        bound = int(kind.removeprefix("string<=")) if "<=" in kind else None
        strings = paths(folder) if ("path" in name or "dir" in name) else texts
        return strings if bound is None else strings.map(lambda text: text[:bound])
    if kind in ("double", "float"):
        return numbers
    if kind == "octet":
        return st.binary(min_size=1, max_size=1)
    if kind.startswith("uint"):
        return st.integers(0, 2 ** int(kind.removeprefix("uint")) - 1)
    if kind.startswith("int"):
        bits = int(kind.removeprefix("int"))
        return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    if kind == "boolean":
        return st.booleans()
    package, type_name = kind.split("/")
    return request_of(getattr(importlib.import_module(f"{package}.msg"), type_name), folder)


def services():
    from lprf_interfaces.srv import (
        CalibrateCamera,
        CalibrateLaserPlane,
        CalibrateTableAxis,
        Capture,
        Evaluate,
        LoadCalibration,
        SaveCalibration,
        SaveScan,
    )
    from sensor_msgs.srv import SetCameraInfo
    from std_srvs.srv import SetBool, Trigger

    return [
        (Capture, names.CAMERA_CAPTURE),
        (SetBool, names.CAMERA_SET_LASER),
        (SetCameraInfo, names.CAMERA_SET_CAMERA_INFO),
        (Trigger, names.TABLE_HOME),
        (Trigger, names.TABLE_STOP),
        (CalibrateCamera, names.CALIBRATE_CAMERA),
        (CalibrateLaserPlane, names.CALIBRATE_LASER_PLANE),
        (CalibrateTableAxis, names.CALIBRATE_TABLE_AXIS),
        (SaveCalibration, names.SAVE_CALIBRATION),
        (LoadCalibration, names.LOAD_CALIBRATION),
        *[(Trigger, names.collect_service(step)) for step in ("camera", "laser", "table")],
        (SaveScan, names.SAVE_SCAN),
        (Evaluate, names.EVALUATE),
    ]


@pytest.fixture
def graph(processes, tmp_path):
    start_virtual_lprf(processes, tmp_path)
    # The fuzzed paths under tmp_path reach the readers; the others are refused by the roots.
    roots = ["-p", f"allowed_roots:=[{tmp_path}]"]
    processes.start("-m", "lprf_calibration.node", "--ros-args", "-p", f"session_dir:={tmp_path / 'session'}", *roots)
    processes.start("-m", "lprf_inspection.node", "--ros-args", *roots)
    yield processes, tmp_path


def answered(reply) -> bool:
    """A reply that succeeded, or one that says why it did not."""
    if getattr(reply, "success", True):
        return True
    return bool(getattr(reply, "message", "") or getattr(reply, "status_message", ""))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_every_request_is_answered_and_no_node_stops(graph, ros_node, data):
    from action_msgs.msg import GoalStatus
    from lprf_interfaces.action import RotateTable, Scan

    processes, folder = graph
    for srv_type, name in services():
        request = data.draw(request_of(srv_type.Request, folder), label=name)
        reply = call(ros_node, srv_type, f"/lprf/{name}", request, TIMEOUT_S)
        assert answered(reply), (name, request, reply)
    for action_type, name in ((RotateTable, names.TABLE_ROTATE), (Scan, names.SCAN)):
        goal = data.draw(request_of(action_type.Goal, folder), label=name)
        actions = Actions(ros_node, action_type, f"/lprf/{name}")
        handle = actions.send(goal)  # every goal is taken; a bad one is aborted with the reason
        if not actions.spin_until(lambda: handle.status >= GoalStatus.STATUS_SUCCEEDED, 15.0):
            actions.cancel(handle)  # a long motion (a slow speed): ended here
        result = actions.result(handle, timeout=TIMEOUT_S)
        assert result.success or result.message, (name, goal, result)
    for proc in processes.running:
        assert proc.poll() is None, processes.log(proc)
    for proc in processes.running:
        log = processes.log(proc) if proc in processes.logs else ""
        assert "Traceback" not in log and "unexpected error" not in log, log
