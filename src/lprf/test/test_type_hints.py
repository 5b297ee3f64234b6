"""Every public function and method of the cores (the modules other than nodes, command lines and the
bringup tooling) annotates its parameters and its return: the cores are the offline Python API."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[3] / "src"
# Thin ROS or command-line layers over the cores, and the bringup package's tooling.
NOT_CORES = {"node.py", "composed.py", "cli.py", "node_main.py", "testing.py", "__init__.py", "setup.py"}


def core_modules() -> list:
    return sorted(
        path
        for path in SRC.glob("*/*/**/*.py")
        if path.name not in NOT_CORES
        and "test" not in path.relative_to(SRC).parts[1:-1]
        and path.relative_to(SRC).parts[0] != "lprf_bringup"
    )


def unannotated(function: ast.FunctionDef) -> list:
    """The parameters (and '->' for the return) left without a hint."""
    args = function.args
    named = [a for a in args.posonlyargs + args.args + args.kwonlyargs if a.arg not in ("self", "cls")]
    named += [a for a in (args.vararg, args.kwarg) if a is not None]
    missing = [a.arg for a in named if a.annotation is None]
    if function.returns is None and function.name != "__init__":
        missing.append("->")
    return missing


def public_functions(tree: ast.Module):
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield f"{node.name}.{item.name}", item


def test_every_public_core_function_is_annotated():
    problems = []
    for path in core_modules():
        for name, function in public_functions(ast.parse(path.read_text())):
            if name.split(".")[-1].startswith("_") and name.split(".")[-1] not in ("__init__", "__call__"):
                continue
            missing = unannotated(function)
            if missing:
                problems.append(f"{path.relative_to(SRC)}: {name}({', '.join(missing)})")
    assert not problems, f"{len(problems)} public core function(s) without type hints:\n" + "\n".join(problems)


def test_the_check_sees_the_cores():
    modules = {p.relative_to(SRC).as_posix() for p in core_modules()}
    assert {"lprf/lprf/geometry.py", "lprf/lprf/bag/storage.py", "lprf_sim/lprf_sim/render.py"} <= modules
    assert not any(m.endswith(("/node.py", "/cli.py")) or m.startswith("lprf_bringup/") for m in modules)
