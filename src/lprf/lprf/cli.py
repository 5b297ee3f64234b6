"""The `lprf` command: one entry point; each package adds its subcommands through a `register` function
in its `cli` module. Works offline on files, without a running ROS graph."""
from __future__ import annotations

import argparse
import importlib
import sys

from lprf.errors import LprfError

# Modules that contribute subcommands: each has register(subparsers); groups first, then their extensions.
COMMAND_MODULES = ("lprf.bringup", "lprf.demo", "lprf.bag.cli", "lprf.live_view", "lprf_camera.cli", "lprf_tracker.cli", "lprf_table.cli", "lprf_calibration.cli",
                   "lprf_reconstruction.cli")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lprf", description="Laser plane range finder tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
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
