"""The `lprf` command: one entry point; each package adds its subcommands through a `register` function
in its `cli` module. Works offline on files, without a running ROS graph."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import pkgutil
import sys

from lprf.errors import LprfError

# The base package's own command groups, which other packages' commands extend (`lprf bag ...`).
BASE_COMMAND_MODULES = ("lprf.bag.cli",)


def command_modules() -> list:
    """The modules that add subcommands: the base package's, then the `cli` module of every lprf_*
    package on the path, in name order. A package joins the command by having one; nothing here names it."""
    packages = sorted({m.name for m in pkgutil.iter_modules() if m.name.startswith("lprf_") and m.ispkg})
    return [*BASE_COMMAND_MODULES, *(f"{name}.cli" for name in packages if importlib.util.find_spec(f"{name}.cli"))]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lprf", description="Laser plane range finder tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in command_modules():
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except LprfError as exc:  # bad input: a clear message and exit code 2, never a traceback
        print(f"lprf: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
