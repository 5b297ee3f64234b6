"""How every lprf node process runs: a configuration error is one clear line on stderr and exit code 2
(no traceback); SIGINT/SIGTERM end it cleanly."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

from lprf.errors import LprfError

# How long a node waits for a peer's service or action to appear: discovery takes seconds on a loaded
# machine, just after the peers start.
DISCOVERY_S = 15.0


def run_node(node_class, name: str, threads: int = 3, args=None) -> int:
    return run_nodes(lambda: [node_class()], name, threads, args)


def run_nodes(make_nodes, name: str, threads: int = 3, args=None) -> int:
    """Several nodes in one process (composition): `make_nodes()` builds them once rclpy is up. One thread
    spins them with rclpy's single-threaded executor; more, with its multi-threaded one (for nodes whose
    callbacks wait on other callbacks, e.g. a service that calls a service)."""
    rclpy.init(args=args)
    try:
        nodes = make_nodes()
    except (LprfError, RCLError) as exc:
        # RCLError: the middleware refused the node, e.g. DDS-Security asked of a Fast DDS built without it.
        text = str(exc) if isinstance(exc, LprfError) else cannot_create_node(str(exc), os.environ)
        print(f"{name}: error: {text}", file=sys.stderr)  # where ROS nodes log, and lprf up reads
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor() if threads <= 1 else MultiThreadedExecutor(num_threads=threads)
    for node in nodes:
        executor.add_node(node)
    try:
        with quiet_after_shutdown():
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


@contextmanager
def quiet_after_shutdown(context: Context | None = None) -> Iterator[None]:
    """Ends the block quietly on rclpy's RCLError (or InvalidHandle: an entity destroyed on the way out) once
    `context` (default: rclpy's global one) is shut down: SIGINT/SIGTERM shut it while a call was under way
    (the executor making its next wait set, a publish), the clean end it looks like. While the context is
    valid, the error is raised."""
    try:
        yield
    except (RCLError, InvalidHandle):
        if context.ok() if context is not None else rclpy.ok():
            raise


def cannot_create_node(reason: str, environ) -> str:
    """rcl's refusal to create a node, on one line, with what to do when DDS-Security was asked for."""
    text = " ".join(reason.split()).split(", at /")[0]  # rcl appends source locations
    if str(environ.get("ROS_SECURITY_ENABLE", "")).lower() == "true":
        text += (
            " (ROS_SECURITY_ENABLE=true: the Fast DDS of the pinned ROS 2 wheels carries no DDS-Security plugins; "
            "unset ROS_SECURITY_ENABLE, or run the node set on a ROS 2 install whose Fast DDS has them, with an "
            "SROS2 keystore: docs/security.md)"
        )
    return f"cannot create the node: {text}"
