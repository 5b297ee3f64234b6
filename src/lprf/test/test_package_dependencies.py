"""Every package's package.xml declares exactly what its code imports, and no two packages import each
other, however indirectly: read from the sources (ast), not from what happens to be installed."""

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
SRC = ROOT / "src"

# Import names that are not ROS package names, and the rosdep key that provides each.
THIRD_PARTY_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "cv2": "python3-opencv",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "serial": "python3-serial",
    "mcap": "python3-mcap",
    "zstandard": "python3-zstandard",
    "mcap_ros2": "python3-mcap-ros2-support",
    "foxglove": "foxglove-sdk",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "rosbags": "python3-rosbags",
    "websockets": "python3-websockets",
    "pypylon": "pypylon",
    "setuptools": "python3-setuptools",
}
# Imported only where present, each behind a check that says what is missing (an optional extra).
OPTIONAL = {"pypylon"}
BASE = "lprf"
# Needed at run time, never imported by name: message packages the bags and the live view load from a
# type name ("lprf_interfaces/msg/LaserLine").
LOADED_BY_TYPE_NAME = {"lprf": {"lprf_interfaces"}}


def started_by_profiles() -> set:
    """The packages whose modules lprf_bringup's profiles start (`module:` of a node, `-m` of a helper)."""
    import yaml

    found = set()
    for path in (SRC / "lprf_bringup" / "lprf_bringup" / "profiles").glob("*.yaml"):
        profile = yaml.safe_load(path.read_text())
        if "nodes" not in profile:
            continue
        found |= {node["module"].split(".")[0] for node in profile["nodes"].values()}
        for helper in (profile.get("helpers") or {}).values():
            command = helper["command"]
            found |= {command[i + 1].split(".")[0] for i, word in enumerate(command[:-1]) if word == "-m"}
    return found


def used_without_import(package: str) -> set:
    return LOADED_BY_TYPE_NAME.get(package, set()) | (started_by_profiles() if package == "lprf_bringup" else set())


def python_packages():
    return sorted(p.parent.name for p in SRC.glob("*/package.xml") if (p.parent / "setup.py").exists())


def declared(package: str) -> dict:
    """{"run": exec (and plain) dependencies, "test": those and the test dependencies, "test_only": the latter}."""
    root = ET.parse(SRC / package / "package.xml").getroot()
    run = {e.text.strip() for e in root if e.tag in ("depend", "exec_depend")}
    test_only = {e.text.strip() for e in root if e.tag == "test_depend"}
    return {"run": run, "test": run | test_only, "test_only": test_only - run}


def imports(files) -> dict:
    """Top-level module name -> the first file importing it (absolute imports only)."""
    found = {}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                found.setdefault(name.split(".")[0], path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)
    return found


def code_files(package: str) -> list:
    folder = SRC / package
    return [*folder.joinpath(package).rglob("*.py"), *folder.joinpath("launch").glob("*.py")]


def key_of(name: str) -> str | None:
    """The rosdep key (or ROS package) an import needs; None for the standard library."""
    if name in sys.stdlib_module_names or name == "__future__":
        return None
    return THIRD_PARTY_KEYS.get(name, name)


def undeclared(package: str, files, declared_keys) -> list:
    missing = []
    for name, where in imports(files).items():
        key = key_of(name)
        if key is None or name == package or name in OPTIONAL:
            continue
        if key not in declared_keys:
            tag = "test_depend" if "test" in Path(where).parts[:3] else "exec_depend"
            missing.append(
                f"{package}: {where} imports {name}; declare <{tag}>{key}</{tag}> in src/{package}/package.xml"
            )
    return missing


def test_every_import_is_declared_in_package_xml():
    problems = []
    for package in python_packages():
        deps = declared(package)
        problems += undeclared(package, code_files(package), deps["run"])
        problems += undeclared(package, sorted((SRC / package / "test").rglob("*.py")), deps["test"])
    assert not problems, "\n".join(problems)


def unused(package: str, code, tests, deps) -> list:
    """Declared but not needed: an exec dependency that the package's code does not use, a test
    dependency that its tests do not."""
    by_code = {key_of(name) for name in imports(code)} | used_without_import(package)
    by_tests = {key_of(name) for name in imports(tests)}
    return [
        f"{package}: <exec_depend>{key}</exec_depend>, but its code does not import it"
        + (" (only its tests do: make it a test_depend)" if key in by_tests else "")
        for key in sorted(deps["run"] - by_code)
    ] + [
        f"{package}: <test_depend>{key}</test_depend>, but its tests do not import it"
        for key in sorted(deps["test_only"] - by_tests)
    ]


def test_nothing_is_declared_that_is_not_needed():
    problems = []
    for package in python_packages():
        problems += unused(
            package, code_files(package), sorted((SRC / package / "test").rglob("*.py")), declared(package)
        )
    assert not problems, "\n".join(problems)


def cycles(graph: dict) -> list:
    """Every cycle of a package -> packages it imports graph, as 'a -> b -> a'."""
    found = set()

    def visit(package, path):
        for dep in graph.get(package, ()):
            if dep in path:
                found.add(" -> ".join([*path[path.index(dep) :], dep]))
            else:
                visit(dep, [*path, dep])

    for package in sorted(graph):
        visit(package, [package])
    return sorted(found)


def test_every_package_the_profiles_start_is_declared_by_lprf_bringup():
    """lprf up starts their modules without importing them: no import shows the dependency."""
    missing = started_by_profiles() - declared("lprf_bringup")["run"]
    assert not missing, f"lprf_bringup/package.xml: add <exec_depend> for {sorted(missing)}"


def test_no_import_cycle_between_packages_and_the_base_imports_none():
    """From the code's imports; the `lprf` command's discovery of `lprf_*.cli` modules names none."""
    ours = set(python_packages())
    graph = {p: sorted(n for n in imports(code_files(p)) if n in ours and n != p) for p in ours}
    assert graph[BASE] == [], f"the base package {BASE} imports {graph[BASE]}: move that code into a package above it"
    assert not cycles(graph), "import cycles between packages:\n" + "\n".join(cycles(graph))


def test_the_checker_sees_an_undeclared_import(tmp_path):
    """The check itself can fail: a file importing scipy and lprf_table, where only numpy is declared."""
    source = tmp_path / "mod.py"
    source.write_text(
        "import os\nimport numpy\nimport scipy.ndimage\nfrom lprf_table.mars8 import Mars8\nfrom . import sibling\n"
    )
    missing = undeclared("lprf_x", [source], {"python3-numpy"})
    assert (
        len(missing) == 2
        and "imports scipy; declare <exec_depend>python3-scipy" in missing[0]
        and "imports lprf_table; declare <exec_depend>lprf_table" in missing[1]
    ), missing


def test_the_checker_sees_unneeded_declarations_and_cycles(tmp_path):
    code, tests = tmp_path / "code.py", tmp_path / "test_code.py"
    code.write_text("import numpy\n")
    tests.write_text("import yaml\nimport numpy\n")
    deps = {"run": {"python3-numpy", "python3-yaml", "python3-scipy"}, "test_only": {"python3-hypothesis"}}
    problems = unused("lprf_x", [code], [tests], deps)
    assert problems == [
        "lprf_x: <exec_depend>python3-scipy</exec_depend>, but its code does not import it",
        "lprf_x: <exec_depend>python3-yaml</exec_depend>, but its code does not import it (only its "
        "tests do: make it a test_depend)",
        "lprf_x: <test_depend>python3-hypothesis</test_depend>, but its tests do not import it",
    ], problems
    assert cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [
        "a -> b -> c -> a",
        "b -> c -> a -> b",
        "c -> a -> b -> c",
    ]
    assert cycles({"a": ["b"], "b": [], "c": ["a", "b"]}) == []
    assert {
        "lprf_camera",
        "lprf_table",
        "lprf_tracker",
        "lprf_calibration",
        "lprf_reconstruction",
        "lprf_inspection",
    } <= started_by_profiles()
