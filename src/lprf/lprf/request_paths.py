"""The allowed_roots parameter of a node whose requests name paths: what lprf.allowed_paths checks them
against. Read-only: a caller on the graph cannot widen it."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .allowed_paths import PARAMETER, check_within, resolved
from .errors import LprfError


class RequestPaths:
    """The folders a node's requests may name: those of its allowed_roots parameter (resolved at start) and
    its own (`own()`: e.g. its output folder, which may change while it runs)."""

    def __init__(self, node: Node, own: Callable[[], Iterable[str]], own_text: str) -> None:
        description = (
            f"folders that paths in requests may lie in, besides {own_text} (resolved at start; `..` and "
            "symlinks that lead out are refused)"
        )
        try:
            node.declare_parameter(
                PARAMETER, Parameter.Type.STRING_ARRAY, ParameterDescriptor(description=description, read_only=True)
            )
        except InvalidParameterTypeException as exc:
            raise LprfError(
                f"{PARAMETER} must be a list of folders, e.g. -p {PARAMETER}:='[/data/scans]' ({exc})"
            ) from None
        given = node.get_parameter_or(PARAMETER).value or []  # declared without a value when none is given
        self.roots = [resolved(root) for root in given if root]
        self.own = own

    def check(self, path: str | Path, what: str) -> Path:
        """`path` resolved, or an LprfError that says why it is refused (lprf.allowed_paths.check_within)."""
        return check_within(path, [*self.roots, *self.own()], what)
