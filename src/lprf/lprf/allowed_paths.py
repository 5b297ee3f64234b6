"""Who may read and write where: a path that comes in a service or action request must lie under one of the
node's allowed roots, after `..` and every symlink on the way are resolved, so that a caller on the graph
cannot make a node read or overwrite files of its user elsewhere (docs/security.md)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from .errors import LprfError

PARAMETER = "allowed_roots"
NAME_MAX = 255  # bytes of one file name on Linux, macOS and Windows file systems
PATH_MAX = 4096  # bytes of a whole path on Linux (macOS: 1024, where the kernel's own error then says so)


def resolved(path: str | Path) -> Path:
    """The path as the file system will take it: absolute, with `..` and symlinks (also of the missing part's
    parents that exist) resolved."""
    return Path(os.path.realpath(os.fspath(path)))


def check_within(path: str | Path, roots: Iterable[str | Path], what: str) -> Path:
    """`path` resolved, when it lies under one of `roots` (folders; a root need not exist yet); otherwise an
    LprfError that names the path, where it leads and the roots, and how to widen them. `what` names the
    request field for the message."""
    text = os.fspath(path)
    if not text:
        raise LprfError(f"{what}: the path is empty")
    if "\x00" in text:
        raise LprfError(f"{what} {text!r}: a path cannot hold a NUL character")
    folders = [resolved(root) for root in roots if os.fspath(root)]
    target = resolved(text)
    if any(len(os.fsencode(part)) > NAME_MAX for part in target.parts):
        raise LprfError(f"{what}: a name in '{text}' is longer than {NAME_MAX} bytes, more than a file system takes")
    if len(os.fsencode(str(target))) >= PATH_MAX:
        raise LprfError(f"{what}: the path leads to one of {PATH_MAX} bytes or more, more than the system takes")
    if any(target == folder or target.is_relative_to(folder) for folder in folders):
        return target
    leads = f" (it leads to {target})" if target != Path(os.path.abspath(text)) else ""
    allowed = ", ".join(str(f) for f in folders) or "none is set"
    raise LprfError(
        f"{what} '{text}'{leads} is outside the folders this node may read and write ({allowed}): give a path "
        f"under one of them, or start the node with that folder in its {PARAMETER} parameter"
    )
