"""The node graph as the nodes' sources declare it (every publisher, subscription, service, client and
action, its name resolved in the default namespace), and the two pictures of it that must not drift: the
README's diagram and the RViz config."""

import ast
import re
from pathlib import Path

import yaml

from lprf import names
from lprf_calibration.node import STEP_FOLDERS

ROOT = Path(__file__).resolve().parents[3]
NODES = ("camera", "table", "tracker", "calibration", "reconstruction", "inspection")
# The call, the role it gives its node, and where its name is among the arguments.
CALLS = {
    "create_publisher": ("publishes", 1),
    "create_subscription": ("subscribes", 1),
    "create_service": ("serves", 1),
    "serve": ("serves", 2),  # lprf.actions.serve(node, type, name, callback)
    "ReliableActionServer": ("serves", 2),
    "create_client": ("calls", 1),
    "ReliableActionClient": ("calls", 2),
}


def _names_of(argument) -> list:
    if isinstance(argument, ast.Attribute) and getattr(argument.value, "id", "") == "names":
        return [names.absolute(getattr(names, argument.attr))]
    if isinstance(argument, ast.Call) and getattr(argument.func, "attr", "") == "collect_service":
        return [names.absolute(names.collect_service(step)) for step in STEP_FOLDERS]
    if isinstance(argument, ast.Constant) and argument.value.startswith("/"):
        return [argument.value]  # a global name (/diagnostics)
    raise AssertionError(f"a name the graph cannot read: {ast.unparse(argument)}")


def code_graph() -> dict:
    """{node: {role: {name}}}, from src/lprf_<node>/lprf_<node>/node.py."""
    graph = {}
    for node in NODES:
        path = ROOT / "src" / f"lprf_{node}" / f"lprf_{node}" / "node.py"
        roles = graph[node] = {role: set() for role, _ in CALLS.values()}
        for call in ast.walk(ast.parse(path.read_text())):
            if not isinstance(call, ast.Call):
                continue
            called = call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", "")
            if called in CALLS:
                role, index = CALLS[called]
                roles[role].update(_names_of(call.args[index]))
    return graph


def readme_graph() -> dict:
    """The same, read from the mermaid diagram between the node-graph markers of README.md."""
    text = (ROOT / "README.md").read_text()
    block = text[text.index("<!-- node-graph:begin -->") : text.index("<!-- node-graph:end -->")]
    shapes = {}  # a diagram id: the names it stands for (topics, services, actions)
    for ident, label in re.findall(r'^\s*(\w+)\s*(?:\(\[|\{\{|\[\[)"([^"]+)"', block, re.M):
        shapes[ident] = set(label.split("<br>"))
    graph = {node: {role: set() for role, _ in CALLS.values()} for node in NODES}
    for left, arrow, right in re.findall(r"^\s*([\w &]+?)\s*(-->|===|-\.->)\s*([\w &]+?)\s*$", block, re.M):
        left, right = [s.strip() for s in left.split("&")], [s.strip() for s in right.split("&")]
        for a in left:
            for b in right:
                if arrow == "-->" and a in graph:
                    graph[a]["publishes"] |= shapes[b]
                elif arrow == "-->":
                    graph[b]["subscribes"] |= shapes[a]
                elif arrow == "===":
                    graph[a]["serves"] |= shapes[b]
                else:
                    graph[a]["calls"] |= shapes[b]
    return graph


def test_the_graph_is_read_from_the_code():
    graph = code_graph()
    assert "/lprf/cloud" in graph["reconstruction"]["publishes"]
    assert "/lprf/calibration/collect_laser" in graph["calibration"]["serves"]
    assert "/lprf/table/rotate" in graph["table"]["serves"] & graph["calibration"]["calls"]


def test_the_readmes_diagram_is_the_graph_of_the_code():
    code, drawn = code_graph(), readme_graph()
    for node in NODES:
        for role in code[node]:
            assert drawn[node][role] == code[node][role], (
                node,
                role,
                "drawn but not in the code:",
                drawn[node][role] - code[node][role],
                "in the code, not drawn:",
                code[node][role] - drawn[node][role],
            )


def test_the_rviz_config_shows_topics_the_nodes_publish_in_the_table_frame():
    config = yaml.safe_load((ROOT / "src" / "lprf_bringup" / "config" / "lprf.rviz").read_text())
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == names.TABLE_FRAME
    displays = {topic["Value"]: (cls, topic) for cls, topic in rviz_displays(config) if topic}
    published = set().union(*(roles["publishes"] for roles in code_graph().values()))
    assert set(displays) <= published, set(displays) - published
    assert displays["/lprf/cloud"][0] == displays["/lprf/scan"][0] == "rviz_default_plugins/PointCloud2"
    assert displays["/lprf/image_raw"][0] == "rviz_default_plugins/Image"
    assert "rviz_default_plugins/TF" in [cls for cls, _ in rviz_displays(config)]
    # A reliable subscriber does not match the sensor-data (best effort) publishers; the scan is latched.
    for topic in ("/lprf/cloud", "/lprf/image_raw"):
        assert displays[topic][1]["Reliability Policy"] == "Best Effort", topic
    assert displays["/lprf/scan"][1]["Durability Policy"] == "Transient Local"
    assert '["config/lprf.rviz"]' in (ROOT / "src" / "lprf_bringup" / "setup.py").read_text()


def rviz_displays(config):
    for display in config["Visualization Manager"]["Displays"]:
        yield display["Class"], display.get("Topic", {})
