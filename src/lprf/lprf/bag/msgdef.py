"""Message definitions in the form rosbag2 stores them as MCAP `ros2msg` schemas: the type's .msg text,
then each type it uses, separated by a line of 80 '=' and `MSG: pkg/Type`."""

from __future__ import annotations

import os
import re
from pathlib import Path

from lprf.errors import LprfError

PRIMITIVES = {
    "bool",
    "byte",
    "char",
    "float32",
    "float64",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "string",
    "wstring",
    "time",
    "duration",
}
SEPARATOR = "=" * 80


def split_type(type_name: str) -> tuple[str, str]:
    """'sensor_msgs/msg/Image' or 'sensor_msgs/Image' -> ('sensor_msgs', 'Image')."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise LprfError(f"'{type_name}' is not a message type name like sensor_msgs/msg/Image")


def find_msg_file(package: str, name: str) -> Path:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        path = Path(prefix) / "share" / package / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    raise LprfError(
        f"the definition of {package}/msg/{name} was not found under AMENT_PREFIX_PATH; "
        "is the package installed and the environment (tools/env.sh) sourced?"
    )


def _field_types(text: str, package: str):
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1]:
            continue  # constants and malformed lines
        base = re.sub(r"(\[.*\]|<=\d+)$", "", parts[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        if base == "Header":
            yield "std_msgs", "Header"
        elif "/" in base:
            yield split_type(base)
        else:
            yield package, base


def schema_text(type_name: str) -> str:
    package, name = split_type(type_name)
    main = find_msg_file(package, name).read_text()
    seen, order, pending = set(), [], list(_field_types(main, package))
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = find_msg_file(*dep).read_text()
        order.append((dep, text))
        pending.extend(_field_types(text, dep[0]))
    parts = [main.rstrip("\n")]
    for (pkg, dep_name), text in order:
        parts.append(f"{SEPARATOR}\nMSG: {pkg}/{dep_name}\n{text.rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


def fields_of(schema: str) -> dict[str, list[str]]:
    """A ros2msg schema's definitions by type ("" for the schema's own type, "pkg/Type" for each it uses),
    without comments, blank lines and spacing: two schemas of the same fields give the same, whatever their
    comments say and in whichever order they list the types used (rosbag2 lists them depth first, sorted;
    lprf breadth first)."""
    blocks, current = {"": []}, ""
    for line in schema.splitlines():
        if line.strip() == SEPARATOR:
            continue
        if line.startswith("MSG: "):
            current = line.removeprefix("MSG: ").strip().replace("/msg/", "/")
            blocks[current] = []
            continue
        text = " ".join(line.split("#", 1)[0].split())
        if text:
            blocks[current].append(text)
    return blocks
