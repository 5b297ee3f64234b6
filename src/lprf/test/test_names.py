"""The node set's names: relative, spelt in lprf.names only, resolved in a namespace, frames prefixed."""

import ast
from pathlib import Path

import pytest

from lprf import names

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize(
    "given, expected",
    [(None, "/lprf"), ("", "/lprf"), ("rig_a", "/rig_a"), ("/rig_a/", "/rig_a"), ("cell/rig_b", "/cell/rig_b")],
)
def test_a_namespace_takes_its_ros_form(given, expected):
    assert names.namespace(given) == expected


def test_names_resolve_in_the_default_namespace_to_todays_names():
    assert names.absolute(names.CLOUD) == "/lprf/cloud"
    assert names.absolute(names.TABLE_ROTATE) == "/lprf/table/rotate"
    assert names.absolute(names.collect_service("laser")) == "/lprf/calibration/collect_laser"
    assert names.absolute(names.LASER_LINE, "rig_b") == "/rig_b/laser_line"


def test_frames_are_prefixed_outside_the_default_namespace_and_recognised_in_any():
    assert names.frame_id(names.TABLE_FRAME) == "lprf_table"
    assert names.frame_id(names.TABLE_FRAME, "/lprf") == "lprf_table"
    assert names.frame_id(names.TABLE_FRAME, "/rig_a") == "rig_a/lprf_table"
    assert names.is_frame("rig_a/lprf_table", names.TABLE_FRAME) and names.is_frame("lprf_table", names.TABLE_FRAME)
    assert not names.is_frame("lprf_table_2", names.TABLE_FRAME)
    assert not names.is_frame(names.CAMERA_OPTICAL_FRAME, names.TABLE_FRAME)
    assert not names.is_frame(None, names.TABLE_FRAME)


def test_every_name_is_relative():
    values = [v for k, v in vars(names).items() if k.isupper() and isinstance(v, str) and k != "DEFAULT_NAMESPACE"]
    assert values and not [v for v in values if v.startswith("/")]


def test_no_package_spells_a_name_of_the_node_set_itself():
    """A "/lprf/..." (or "/lprf_node/...") literal outside lprf.names would not follow the namespace (tests
    and docs may use them: they check the defaults)."""
    found = []
    for path in sorted(ROOT.glob("src/*/*/**/*.py")) + sorted(ROOT.glob("bench/*.py")):
        if "test" in path.relative_to(ROOT).parts[2:-1] or path.name.startswith("test_") or path.name == "names.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("/lprf"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value!r}")
    assert not found, "use lprf.names instead:\n" + "\n".join(found)
