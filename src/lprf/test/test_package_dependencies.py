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
    "numpy": "python3-numpy", "scipy": "python3-scipy", "cv2": "python3-opencv", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "serial": "python3-serial", "mcap": "python3-mcap",
    "zstandard": "python3-zstandard", "mcap_ros2": "python3-mcap-ros2-support", "foxglove": "foxglove-sdk", "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis", "rosbags": "python3-rosbags", "websockets": "python3-websockets",
    "pypylon": "pypylon", "setuptools": "python3-setuptools",
}
# Imported only where present, each behind a check that says what is missing (an optional extra).
OPTIONAL = {"pypylon"}
BASE = "lprf"
# Declared though never imported: the nodes lprf_bringup's profiles start by module name.
RUN_BY_NAME = {"lprf_bringup": {"lprf_camera", "lprf_table", "lprf_tracker"}}


def python_packages():
    return sorted(p.parent.name for p in SRC.glob("*/package.xml")
                  if (p.parent / "setup.py").exists())


def declared(package: str) -> dict:
    root = ET.parse(SRC / package / "package.xml").getroot()
    run = {e.text.strip() for e in root if e.tag in ("depend", "exec_depend")}
    return {"run": run, "test": run | {e.text.strip() for e in root if e.tag == "test_depend"}}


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
            missing.append(f"{package}: {where} imports {name}; declare <{tag}>{key}</{tag}> in src/{package}/package.xml")
    return missing


def test_every_import_is_declared_in_package_xml():
    problems = []
    for package in python_packages():
        deps = declared(package)
        problems += undeclared(package, code_files(package), deps["run"])
        problems += undeclared(package, sorted((SRC / package / "test").rglob("*.py")), deps["test"])
    assert not problems, "\n".join(problems)


def test_nothing_is_declared_that_is_not_imported():
    unused = []
    for package in python_packages():
        files = [*code_files(package), *sorted((SRC / package / "test").rglob("*.py"))]
        used = {key_of(name) for name in imports(files)} | RUN_BY_NAME.get(package, set())
        unused += [f"{package}: {key} is declared in package.xml but nothing imports it"
                   for key in sorted(declared(package)["test"] - used)]
    assert not unused, "\n".join(unused)


def test_no_import_cycle_between_packages_and_the_base_imports_none():
    ours = set(python_packages())
    graph = {p: sorted(n for n in imports(code_files(p)) if n in ours and n != p) for p in ours}
    assert graph[BASE] == [], f"the base package {BASE} imports {graph[BASE]}: move that code into a package above it"
    cycles = []

    def visit(package, path):
        for dep in graph[package]:
            if dep in path:
                cycles.append(" -> ".join([*path[path.index(dep):], dep]))
            else:
                visit(dep, [*path, dep])

    for package in sorted(ours):
        visit(package, [package])
    assert not cycles, "import cycles between packages:\n" + "\n".join(sorted(set(cycles)))


def test_the_checker_sees_an_undeclared_import(tmp_path):
    """The check itself can fail: a file importing scipy and lprf_table, where only numpy is declared."""
    source = tmp_path / "mod.py"
    source.write_text("import os\nimport numpy\nimport scipy.ndimage\nfrom lprf_table.mars8 import Mars8\n"
                      "from . import sibling\n")
    missing = undeclared("lprf_x", [source], {"python3-numpy"})
    assert len(missing) == 2 and "imports scipy; declare <exec_depend>python3-scipy" in missing[0] \
        and "imports lprf_table; declare <exec_depend>lprf_table" in missing[1], missing
