"""Every topic, service and action name of the node set, and its frame names: the one place they are spelt.

The names are relative: each node resolves them in its namespace (ROS 2 name resolution), so that two rigs
run side by side on one ROS graph and anything can be remapped the ROS way. A node's namespace is
DEFAULT_NAMESPACE unless it is started with `--ros-args -r __ns:=/rig_a` (what `lprf up --namespace rig_a`
does); by default every name is therefore /lprf/... . Frame ids get the namespace as a prefix when it is not
the default one (rig_a/lprf_table), so that two rigs' frames stay apart on one TF tree."""

from __future__ import annotations

DEFAULT_NAMESPACE = "/lprf"
CAMERA_NODE = "lprf_camera"  # a peer looks for it in the graph: is this namespace's camera lprf's?

# Topics
IMAGE_RAW = "image_raw"
IMAGE_LASER_OFF = "image_laser_off"
CAMERA_INFO = "camera_info"
LASER_LINE = "laser_line"
TRACKER_DEBUG_IMAGE = "tracker/debug_image"
TABLE_STATE = "table/state"
TABLE_JOINT_STATES = "table/joint_states"
CALIBRATION_FRAME = "calibration/frame"
CALIBRATION_COLLECTED = "calibration/collected"
CLOUD = "cloud"
SCAN_CLOUD = "scan"
SIM_TRUTH = "sim/truth"  # bags made from the virtual LPRF: its ground truth

# Services
CAMERA_CAPTURE = "camera/capture"
CAMERA_SET_LASER = "camera/set_laser"
CAMERA_SET_CAMERA_INFO = "camera/set_camera_info"
TABLE_HOME = "table/home"
TABLE_STOP = "table/stop"
CALIBRATE_CAMERA = "calibration/calibrate_camera"
CALIBRATE_LASER_PLANE = "calibration/calibrate_laser_plane"
CALIBRATE_TABLE_AXIS = "calibration/calibrate_table_axis"
SAVE_CALIBRATION = "calibration/save"
LOAD_CALIBRATION = "calibration/load"
SAVE_SCAN = "save_scan"
EVALUATE = "evaluate"

# Actions
TABLE_ROTATE = "table/rotate"
SCAN = "scan"

# Frames (REP-103: the optical frame is z forward, x right, y down)
CAMERA_OPTICAL_FRAME = "lprf_camera_optical_frame"
TABLE_FRAME = "lprf_table"


def collect_service(step: str) -> str:
    """The calibration node's Trigger that collects the camera's next frame for a step (camera, laser, table)."""
    return f"calibration/collect_{step}"


def namespace(name: str | None = None) -> str:
    """A namespace in its ROS form: rig_a, /rig_a and /rig_a/ all give /rig_a; None or '' the default."""
    name = (name or DEFAULT_NAMESPACE).strip("/")
    return "/" + name if name else "/"


def absolute(name: str, ns: str | None = None) -> str:
    """A relative name resolved in a namespace (the default one: /lprf/cloud), for what is not a node:
    the topics of a bag, a message shown to the user."""
    prefix = namespace(ns)
    return f"{prefix.rstrip('/')}/{name}"


def frame_id(frame: str, ns: str | None = None) -> str:
    """A frame id in a namespace: unchanged in the default one, prefixed in another (rig_a/lprf_table)."""
    ns = namespace(ns)
    return frame if ns in (DEFAULT_NAMESPACE, "/") else f"{ns.strip('/')}/{frame}"


def is_frame(frame_id: str, frame: str) -> bool:
    """Whether a frame id is `frame` in some namespace (lprf_table, rig_a/lprf_table)."""
    return isinstance(frame_id, str) and (frame_id == frame or frame_id.endswith("/" + frame))
